"""Wind: a steady mean plus first-order Gauss-Markov (Dryden-like) gusts.

The paper's fuzzy robust attitude controller (section 3.1) exists to reject "wind
perturbations"; this is the disturbance the simulation feeds into the drag term of
eq. 2 (``- D (v - v_wind)``, see :mod:`vehicles_sim.models.quadrotor`).

Each world ENU axis i carries an independent gust ``g_i`` with stationary standard
deviation ``sigma_i`` and correlation time ``tau`` (autocorrelation
``sigma_i^2 exp(-|lag| / tau)``, the first-order shaping filter of a Dryden spectrum).
It is discretised exactly, so the statistics do not depend on the step::

    a = exp(-dt / tau)
    g_i[k+1] = a g_i[k] + sigma_i sqrt(1 - a^2) n_i[k],   n_i ~ N(0, 1)

The gust starts from its stationary distribution, so there is no start-up transient.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["WindModel", "WindParams"]

Vec3 = tuple[float, float, float]

# Normals are drawn from the generator in blocks: one vectorised draw amortised over
# many steps is far cheaper than a generator call (~1 us or more) per step.
_BLOCK_STEPS = 4096


@dataclass(frozen=True, kw_only=True)
class WindParams:
    """Wind statistics (world ENU)."""

    mean_mps: Vec3 = (0.0, 0.0, 0.0)
    """Steady wind velocity (the air's velocity, not the direction it comes from)."""
    gust_std_mps: Vec3 = (0.0, 0.0, 0.0)
    """Stationary standard deviation of the gust on each axis."""
    gust_time_constant_s: float = 1.5
    """Correlation time tau of the gusts."""

    def __post_init__(self) -> None:
        # Accept any 3-sequence (config lists) but store hashable float tuples.
        for name in ("mean_mps", "gust_std_mps"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        if len(self.mean_mps) != 3 or not all(math.isfinite(m) for m in self.mean_mps):
            raise ValueError("mean_mps must be three finite values")
        std = self.gust_std_mps
        if len(std) != 3 or not all(math.isfinite(s) and s >= 0.0 for s in std):
            raise ValueError("gust_std_mps must be three finite values >= 0")
        if not (self.gust_time_constant_s > 0.0 and math.isfinite(self.gust_time_constant_s)):
            raise ValueError("gust_time_constant_s must be finite and > 0")


class WindModel:
    """Mean wind plus Gauss-Markov gusts; deterministic for a given generator seed.

    The model draws normals from ``rng`` in blocks of ``3 * 4096``, so give it a
    generator of its own (e.g. one child of ``np.random.SeedSequence.spawn``) rather
    than one shared with other components. With all gust deviations zero it never
    touches the generator and returns ``mean_mps`` exactly.
    """

    __slots__ = (
        "params", "_rng", "_buf", "_i", "_calm",
        "_mx", "_my", "_mz", "_sx", "_sy", "_sz",
        "_gx", "_gy", "_gz", "_dt", "_a", "_bx", "_by", "_bz",
    )

    def __init__(self, params: WindParams, *, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self._mx, self._my, self._mz = (float(m) for m in params.mean_mps)
        self._sx, self._sy, self._sz = (float(s) for s in params.gust_std_mps)
        self._calm = self._sx == 0.0 and self._sy == 0.0 and self._sz == 0.0
        self._buf: list[float] = []
        self._i = 0
        self._dt = -1.0
        self._a = self._bx = self._by = self._bz = 0.0
        if self._calm:
            self._gx = self._gy = self._gz = 0.0
        else:
            self._refill()
            n, i = self._buf, self._i
            self._gx, self._gy, self._gz = self._sx * n[i], self._sy * n[i + 1], self._sz * n[i + 2]
            self._i = i + 3

    def _refill(self) -> None:
        # tolist(): indexing a Python list of floats is several times cheaper than
        # indexing a numpy array element by element.
        self._buf = self._rng.standard_normal(3 * _BLOCK_STEPS).tolist()
        self._i = 0

    @property
    def wind_mps(self) -> Vec3:
        """The current wind velocity (world ENU, m/s) without advancing."""
        return (self._mx + self._gx, self._my + self._gy, self._mz + self._gz)

    def step(self, dt_s: float) -> Vec3:
        """Advance the gusts by ``dt_s`` seconds and return the wind velocity now
        (world ENU, m/s)."""
        if self._calm:
            return (self._mx, self._my, self._mz)
        if dt_s != self._dt:
            if not (dt_s > 0.0 and math.isfinite(dt_s)):
                raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
            a = math.exp(-dt_s / self.params.gust_time_constant_s)
            c = math.sqrt(1.0 - a * a)
            self._a, self._bx, self._by, self._bz = a, self._sx * c, self._sy * c, self._sz * c
            self._dt = dt_s
        i = self._i
        if i + 3 > len(self._buf):
            self._refill()
            i = 0
        n = self._buf
        a = self._a
        gx = a * self._gx + self._bx * n[i]
        gy = a * self._gy + self._by * n[i + 1]
        gz = a * self._gz + self._bz * n[i + 2]
        self._i = i + 3
        self._gx, self._gy, self._gz = gx, gy, gz
        return (self._mx + gx, self._my + gy, self._mz + gz)
