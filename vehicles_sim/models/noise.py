"""Gaussian noise for the simulated sensors, drawn cheaply."""

from __future__ import annotations

import numpy as np


class NormalStream:
    """Standard normals drawn in blocks: one generator call per few thousand samples
    (a call per sample would cost more than the sensor model it perturbs)."""

    def __init__(self, rng: np.random.Generator, block: int = 4096) -> None:
        self._rng = rng
        self._block = block
        self._buf: list[float] = []
        self._i = 0

    def take(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self._rng.standard_normal(self._block).tolist()
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return v
