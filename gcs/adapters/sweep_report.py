"""The figure of a ``tandem sweep``: error distributions per design (top row) and the
success rate over each varied parameter (bottom row), one colour per design."""

from __future__ import annotations

import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

# The errors the paper bounds (Figs. 9-11) and the RMS that shows the typical run.
_DIST_METRICS = (
    ("uav.x_max_m", "UAV x max error [m]"),
    ("uav.y_max_m", "UAV y max error [m]"),
    ("uav.xy_rms_m", "UAV xy RMS error [m]"),
    ("ugv.lateral_max_m", "UGV lateral max error [m]"),
)
_COLOURS = {"fuzzy": "tab:blue", "single": "tab:orange"}
_BINS = 5


def render_sweep(doc: Mapping[str, Any], rows: Sequence[Mapping[str, Any]], path: str | pathlib.Path) -> pathlib.Path:
    """Write the sweep figure (PNG) for ``doc`` (``tandem.sweep.v1``) and its per-run rows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    designs = list(doc["designs"])
    vary = list(doc.get("vary", {}))
    bounds = doc.get("success_bounds", {})
    ncol = max(len(_DIST_METRICS), len(vary), 1)
    fig, axes = plt.subplots(2, ncol, figsize=(3.6 * ncol, 7.2), squeeze=False)
    by_design = {d: [r for r in rows if r["design"] == d] for d in designs}

    for ax, (key, label) in zip(axes[0], _DIST_METRICS):
        data = [np.array([float(r[key]) for r in by_design[d]]) for d in designs]
        parts = ax.boxplot(data, tick_labels=designs, patch_artist=True, showfliers=True)
        for patch, d in zip(parts["boxes"], designs):
            patch.set_facecolor(_COLOURS.get(d, "tab:gray"))
            patch.set_alpha(0.5)
        if key in bounds:
            ax.axhline(bounds[key], color="k", ls="--", lw=1, label=f"paper {bounds[key]:g}")
            ax.legend(loc="upper right", fontsize=8)
        ax.set_title(label, fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axes[0][len(_DIST_METRICS):]:
        ax.set_visible(False)

    for ax, key in zip(axes[1], vary):
        lo, hi = doc["vary"][key]
        edges = np.linspace(lo, hi, _BINS + 1) if hi > lo else np.array([lo, lo + 1e-12])
        centres = 0.5 * (edges[:-1] + edges[1:])
        for d in designs:
            x = np.array([float(r[key]) for r in by_design[d]])
            ok = np.array([bool(r["success"]) for r in by_design[d]], dtype=float)
            idx = np.clip(np.digitize(x, edges[1:-1]), 0, len(centres) - 1)
            rate = [ok[idx == b].mean() * 100 if np.any(idx == b) else np.nan for b in range(len(centres))]
            ax.plot(centres, rate, "o-", color=_COLOURS.get(d, "tab:gray"),
                    label=f"{d} ({100 * doc['designs'][d]['success_rate']:.0f} % overall)")
        ax.set_ylim(-5, 105)
        ax.set_xlabel(key)
        ax.set_ylabel("success [%]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower left")
    for ax in axes[1][len(vary):]:
        ax.set_visible(False)

    fig.suptitle(f"tandem sweep: {doc['runs']} draws x {len(designs)} designs, seed {doc['seed']} "
                 "(success: completed within the paper's error bounds)", fontsize=10)
    fig.tight_layout()
    out = pathlib.Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
