"""Latency tracing across processes, for ``tandem bench``.

With ``TANDEM_TRACE_DIR`` set, each process keeps (in memory, bounded) the points of
the mocap -> setpoint path it sees — a frame published, a cycle's commands sent, a
command received — stamped with ``time.monotonic_ns()`` (one clock for all processes
on a host), and writes them to ``<dir>/<node>.jsonl`` when it closes. Without it,
every call is a cheap no-op: nothing is recorded on the hot path of a normal run.
"""

from __future__ import annotations

import json
import os
import pathlib

ENV = "TANDEM_TRACE_DIR"
_MAX_POINTS = 500_000


class Trace:
    def __init__(self, node: str) -> None:
        d = os.environ.get(ENV)
        self.enabled = bool(d)
        self._path = pathlib.Path(d) / f"{node}.jsonl" if d else None
        self._points: list[tuple] = []

    def __call__(self, kind: str, *values: int) -> None:
        if self.enabled and len(self._points) < _MAX_POINTS:
            self._points.append((kind, *values))

    def close(self) -> None:
        if self._path is None or not self._points:
            return
        self._path.parent.mkdir(parents=True, exist_ok=True)
        with open(self._path, "w", encoding="utf-8") as f:
            for p in self._points:
                f.write(json.dumps(p) + "\n")
        self._points = []


def load(trace_dir: str | pathlib.Path) -> dict[str, list[list]]:
    """Every node's trace points by node name."""
    out: dict[str, list[list]] = {}
    for p in pathlib.Path(trace_dir).glob("*.jsonl"):
        out[p.stem] = [json.loads(line) for line in p.read_text().splitlines() if line]
    return out
