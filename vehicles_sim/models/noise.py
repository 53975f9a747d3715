"""Random numbers for the simulated sensors, drawn cheaply."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


class BlockStream:
    """Numbers drawn in blocks: one generator call per few thousand samples (a call per
    sample costs more than the sensor model it perturbs). Deterministic for a seed."""

    def __init__(self, draw: Callable[[int], np.ndarray], block: int = 4096) -> None:
        self._draw = draw
        self._block = block
        self._buf: list[float] = []
        self._i = 0

    def take(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self._draw(self._block).tolist()
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return v

    def take_n(self, n: int) -> list[float]:
        """The next ``n`` numbers: the same as ``n`` calls of :meth:`take`, in one."""
        i, buf = self._i, self._buf
        if i + n <= len(buf):
            self._i = i + n
            return buf[i:i + n]
        return [self.take() for _ in range(n)]


def normal_stream(rng: np.random.Generator) -> BlockStream:
    """Standard normals."""
    return BlockStream(rng.standard_normal)


def uniform_stream(rng: np.random.Generator) -> BlockStream:
    """Uniform on [0, 1)."""
    return BlockStream(rng.random)
