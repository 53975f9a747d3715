"""The run folder: metrics.json, events.jsonl, telemetry.jsonl and report.png.

Events and telemetry are appended a line at a time and flushed as they are written, so
what happened before a crash is on disk after it; metrics.json is written atomically
(temporary file, then rename) at the end.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import time
from typing import Any, TextIO

import msgspec


def _clean(obj: Any) -> Any:
    """JSON has no NaN or infinity: write them as null rather than invalid JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def _enc_hook(obj: Any) -> Any:
    item = getattr(obj, "item", None)  # a numpy scalar: its Python number
    if callable(item):
        return item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


# msgspec writes NaN and infinity as null, as _clean does, at ~1/20 of json.dumps's cost
# (a telemetry row per GCS cycle: 33 -> 1.5 us measured on the development VM).
_ENCODER = msgspec.json.Encoder(enc_hook=_enc_hook)


def dumps(obj: Any) -> str:
    """Compact JSON, NaN and infinity as null."""
    try:
        return _ENCODER.encode(obj).decode()
    except (TypeError, OverflowError, msgspec.EncodeError):  # what msgspec does not take (e.g. float keys)
        return json.dumps(_clean(obj), separators=(",", ":"), allow_nan=False)


def event_row(t_s: float, kind: str, data: dict | None = None) -> dict:
    """One events.jsonl object: ``t_s`` and ``kind`` are the event's own and always win;
    a payload key of the same name (a failsafe's entry carries its own ``kind`` and
    ``t_s``) is kept as ``data_kind`` / ``data_t_s`` rather than overwriting them."""
    row: dict = {"t_s": round(t_s, 6), "kind": kind}
    for k, v in (data or {}).items():
        row[f"data_{k}" if k in ("t_s", "kind") else k] = v
    return row


def default_run_dir(root: str | pathlib.Path = "runs") -> pathlib.Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    p = pathlib.Path(root) / stamp
    n = 1
    while p.exists():
        n += 1
        p = pathlib.Path(root) / f"{stamp}-{n}"
    return p


class RunRecorder:
    """Writes one run folder. A context manager: files are closed on exit, also on error."""

    def __init__(self, out_dir: str | pathlib.Path, *, telemetry_every: int = 1) -> None:
        self.dir = pathlib.Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._events: TextIO = open(self.dir / "events.jsonl", "a", encoding="utf-8", buffering=1)
        try:
            self._telemetry: TextIO = open(self.dir / "telemetry.jsonl", "a", encoding="utf-8")
        except BaseException:
            self._events.close()
            raise
        self._telemetry_every = max(1, telemetry_every)
        self._n = 0

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def event(self, t_s: float, kind: str, data: dict | None = None) -> None:
        self._events.write(dumps(event_row(t_s, kind, data)) + "\n")
        self._events.flush()

    def telemetry(self, row: dict) -> None:
        self._n += 1
        if self._n % self._telemetry_every:
            return
        self._telemetry.write(dumps(row) + "\n")
        # Flush a line at a time would cost a syscall per GCS cycle; every 50 rows is
        # half a second of data at 100 Hz, which is what a crash may lose.
        if self._n % 50 == 0:
            self._telemetry.flush()

    def write_json(self, name: str, obj: Any) -> pathlib.Path:
        path = self.dir / name
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(_clean(obj), indent=2, allow_nan=False) + "\n", encoding="utf-8")
        os.replace(tmp, path)
        return path

    def close(self) -> None:
        for f in (self._events, self._telemetry):
            if not f.closed:
                f.flush()
                f.close()
