"""The panel's text: phase, mission clock, link health and the running metrics.

:func:`health_markdown` and :func:`metrics_markdown` are pure (tested without a
browser); :class:`PanelText` holds the markdown handles and sends a text only when
it changed, so an unchanged panel costs no websocket traffic.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any


def _fmt(v: Any, spec: str = ".3f") -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        return "–" if isinstance(v, float) and not math.isfinite(v) else format(v, spec)
    return "–" if v is None else str(v)


def _flatten(d: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.extend(_flatten(v, f"{key}."))
        else:
            out.append((key, v))
    return out


def health_markdown(health: Mapping[str, Any]) -> str:
    """The link-health panel as markdown (missing keys show as a dash)."""
    lines = ["| mocap body | rate Hz | age ms |", "| --- | ---: | ---: |"]
    for body, h in sorted((health.get("mocap") or {}).items()):
        age = h.get("age_ms")
        warn = " ⚠" if isinstance(age, (int, float)) and age > 100.0 else ""
        lines.append(f"| {body}{warn} | {_fmt(h.get('rate_hz'), '.0f')} | {_fmt(age, '.0f')} |")
    lines += ["", "| UAV | heartbeat s | link | mode | armed |", "| --- | ---: | ---: | --- | --- |"]
    for name, h in sorted((health.get("mavlink") or {}).items()):
        hb = h.get("heartbeat_age_s")
        warn = " ⚠" if isinstance(hb, (int, float)) and hb > 1.5 else ""
        q = h.get("link_quality")
        q_txt = f"{100.0 * q:.0f} %" if isinstance(q, (int, float)) and math.isfinite(q) else _fmt(q)
        lines.append(f"| {name}{warn} | {_fmt(hb, '.2f')} | {q_txt} | {_fmt(h.get('mode'))} | {_fmt(h.get('armed'))} |")
    loop = health.get("loop") or {}
    alive = health.get("ugv_alive")
    lines += [
        "",
        f"UGV alive: **{_fmt(alive) if alive is not None else '–'}**  ",
        (
            f"GCS loop p99: cycle {_fmt(loop.get('cycle_p99_us'), '.0f')} µs, "
            f"jitter {_fmt(loop.get('jitter_p99_us'), '.0f')} µs"
        ),
    ]
    return "\n".join(lines)


def metrics_markdown(metrics: Mapping[str, Any]) -> str:
    """The running metrics (nested groups flattened to ``group.key``) as a table."""
    rows = _flatten(metrics)
    if not rows:
        return "*no metrics yet (they start with the cooperative phase)*"
    return "\n".join(["| metric | value |", "| --- | ---: |", *(f"| {k} | {_fmt(v)} |" for k, v in rows)])


def phase_text(phase: str) -> str:
    return f"Phase: **{phase}**"


def time_text(t_s: float) -> str:
    return f"t = {t_s:.1f} s" if math.isfinite(t_s) else "t = – s"


class PanelText:
    """Markdown handles of the panel, each updated only when its text changes.

    The handles are created by the caller in page order (viser lays the panel out in
    the order elements are added) and registered here by key."""

    def __init__(self) -> None:
        self._handles: dict[str, Any] = {}
        self._shown: dict[str, str | None] = {}

    def add(self, key: str, handle: Any, text: str) -> Any:
        self._handles[key] = handle
        self._shown[key] = text
        return handle

    def set(self, key: str, text: str) -> None:
        if self._shown[key] != text:
            self._shown[key] = text
            self._handles[key].content = text
