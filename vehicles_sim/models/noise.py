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


def normal_stream(rng: np.random.Generator) -> BlockStream:
    """Standard normals."""
    return BlockStream(rng.standard_normal)


def uniform_stream(rng: np.random.Generator) -> BlockStream:
    """Uniform on [0, 1)."""
    return BlockStream(rng.random)
