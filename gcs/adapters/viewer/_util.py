"""Small pieces the viewer's parts share: a ring of rows and a GIL hand-over."""

from __future__ import annotations

import time

import numpy as np


def yield_gil() -> None:
    """Let a thread that waits for the GIL (the control loop) run now."""
    time.sleep(0)


class Ring:
    """Fixed-capacity ring of float64 rows; :meth:`rows` returns them oldest first."""

    def __init__(self, capacity: int, width: int) -> None:
        self._buf = np.full((capacity, width), np.nan)
        self._next = 0
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def append(self, row: tuple[float, ...] | list[float]) -> None:
        self._buf[self._next] = row
        self._next = (self._next + 1) % len(self._buf)
        self._count = min(self._count + 1, len(self._buf))

    def rows(self) -> np.ndarray:
        if self._count < len(self._buf):
            return self._buf[: self._count].copy()
        return np.concatenate((self._buf[self._next :], self._buf[: self._next]))

    def clear(self) -> None:
        self._next = self._count = 0
