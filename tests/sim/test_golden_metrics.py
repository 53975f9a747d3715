"""Golden metrics: ``tandem simulate --seed 1`` on config/default.toml gives the stored
figures to 1e-9, so that no speed-up (or any other change meant to keep the results)
moves a result unnoticed.

The reference, tests/sim/golden/default_seed1.json, is every value of the metrics
object (metrics.json, ``--json``) except the two wall-clock figures. It changes only
with a deliberate control or scenario change, whose commit says why; regenerate it
then, from the repository root, with::

    .venv/bin/python -m tests.sim.test_golden_metrics --regenerate

and commit the new file with that change.
"""

from __future__ import annotations

import json
import math
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]
GOLDEN = pathlib.Path(__file__).resolve().parent / "golden" / "default_seed1.json"
CONFIG = ROOT / "config" / "default.toml"
TOLERANCE = 1e-9
"""Relative and absolute: a float may differ by 1e-9 of itself or 1e-9 outright."""
WALL_CLOCK_KEYS = frozenset({"wall_time_s", "realtime_factor"})
"""How fast the machine was, not what the simulation computed."""


def simulate_metrics() -> dict:
    """The metrics object of ``tandem simulate --seed 1 --json`` (a real CLI run)."""
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "simulate", "--config", str(CONFIG), "--seed", "1", "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)


def flatten(doc, prefix: str = "") -> dict[str, object]:
    """Dotted key -> leaf value (lists indexed), without the wall-clock figures."""
    out: dict[str, object] = {}
    if isinstance(doc, dict):
        for k, v in doc.items():
            if not prefix and k in WALL_CLOCK_KEYS:
                continue
            out.update(flatten(v, f"{prefix}{k}."))
    elif isinstance(doc, list):
        out[prefix + "len"] = len(doc)
        for i, v in enumerate(doc):
            out.update(flatten(v, f"{prefix}{i}."))
    else:
        out[prefix.rstrip(".")] = doc
    return out


def differences(got: dict, want: dict) -> list[str]:
    """What differs between two flattened documents, one line per key."""
    lines = []
    for key in sorted(set(got) | set(want)):
        if key not in got or key not in want:
            lines.append(f"{key}: {'missing' if key not in got else 'not in the reference'}")
            continue
        g, w = got[key], want[key]
        if isinstance(w, float) and isinstance(g, (int, float)) and not isinstance(g, bool):
            if not math.isclose(g, w, rel_tol=TOLERANCE, abs_tol=TOLERANCE):
                lines.append(f"{key}: {g!r} != reference {w!r} (diff {g - w:+.3e})")
        elif g != w or type(g) is not type(w):
            lines.append(f"{key}: {g!r} != reference {w!r}")
    return lines


def test_default_seed1_metrics_equal_the_reference() -> None:
    want = json.loads(GOLDEN.read_text())
    got = flatten(simulate_metrics())
    assert want, "empty reference"
    diff = differences(got, want)
    assert not diff, (
        "tandem simulate --seed 1 moved from tests/sim/golden/default_seed1.json:\n  " + "\n  ".join(diff)
        + "\nIf this is a deliberate control change, regenerate it (see this file's docstring)"
        " and say why in the commit."
    )


def test_the_comparison_catches_a_change_beyond_the_tolerance() -> None:
    """The check itself: within 1e-9 (absolute for small values, relative for large)
    passes, 2e-9 fails, and so do a flipped bool, a missing key and a new one."""
    want = {"uav.x_max_m": 0.02, "sim_time_s": 25.0, "completed": True, "failsafes.len": 0}
    assert differences(dict(want), want) == []
    assert differences({**want, "uav.x_max_m": 0.02 + 0.9e-9}, want) == []
    assert differences({**want, "uav.x_max_m": 0.02 + 2e-9}, want)
    assert differences({**want, "sim_time_s": 25.0 * (1 + 0.9e-9)}, want) == []
    assert differences({**want, "sim_time_s": 25.0 * (1 + 2e-9)}, want)
    assert differences({**want, "completed": False}, want)
    assert differences({"completed": True, "failsafes.len": 0}, want)
    assert differences({**want, "uav.new_m": 1.0}, want)
    assert "wall_time_s" not in flatten({"wall_time_s": 1.0, "uav": {"wall_time_s": 2.0}})


def regenerate() -> None:
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    flat = flatten(simulate_metrics())
    GOLDEN.write_text(json.dumps(flat, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN.relative_to(ROOT)} ({len(flat)} values)")


if __name__ == "__main__":
    if sys.argv[1:] != ["--regenerate"]:
        sys.exit("usage: python -m tests.sim.test_golden_metrics --regenerate")
    regenerate()
