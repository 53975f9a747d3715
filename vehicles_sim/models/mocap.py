"""OptiTrack-like motion capture: noisy, late, sometimes missing samples of true poses.

A frame is exposed at ``t_exposure_s`` (the sample's stamp, mid-exposure, as Motive's
timestamps are) and reaches the workstation ``latency_s`` plus a jitter later. Frames
can be dropped (occlusion) and, rarely, be an outlier (a marker swap), which the GCS's
estimator must gate out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from gcs.core.frames import quat_multiply, quat_normalize
from vehicles_sim.models.noise import normal_stream, uniform_stream


@dataclass(frozen=True, kw_only=True)
class MocapParams:
    rate_hz: float
    position_noise_m: float
    attitude_noise_rad: float
    latency_s: float
    jitter_s: float
    dropout_probability: float
    outlier_probability: float
    outlier_m: float


class MocapSample(NamedTuple):
    """Immutable, and a NamedTuple rather than a frozen dataclass: one is built per body
    per frame, and a frozen dataclass's __init__ costs four times as much."""

    body: str
    seq: int
    t_exposure_s: float
    t_arrival_s: float
    position_m: tuple[float, float, float]
    quaternion_wxyz: tuple[float, float, float, float]
    tracking_valid: bool = True


class MocapModel:
    """Samples true poses into :class:`MocapSample` s. Deterministic for a given rng."""

    def __init__(self, params: MocapParams, *, rng: np.random.Generator) -> None:
        self.params = params
        self._uniform = uniform_stream(rng)
        self._normal = normal_stream(rng)
        self._seq = 0
        self.dropped = 0
        self.outliers = 0

    @property
    def period_s(self) -> float:
        return 1.0 / self.params.rate_hz

    def frame(
        self,
        t_s: float,
        bodies: dict[str, tuple[tuple[float, float, float], tuple[float, float, float, float]]],
    ) -> list[MocapSample]:
        """One frame exposed at ``t_s`` of every body (name -> (position, wxyz)); all
        reach the workstation together, as a NatNet frame packet does. Dropped
        (occluded) bodies are missing from the list."""
        arrival = t_s + self.params.latency_s + self.params.jitter_s * self._uniform.take()
        out = []
        for body, (pos, q) in bodies.items():
            s = self._sample(body, t_s, pos, q, arrival)
            if s is not None:
                out.append(s)
        return out

    def sample(
        self,
        body: str,
        t_s: float,
        position_m: tuple[float, float, float],
        quaternion_wxyz: tuple[float, float, float, float],
    ) -> MocapSample | None:
        """One frame of one body exposed at ``t_s``; None when the frame is dropped."""
        arrival = t_s + self.params.latency_s + self.params.jitter_s * self._uniform.take()
        return self._sample(body, t_s, position_m, quaternion_wxyz, arrival)

    def _sample(self, body, t_s, position_m, quaternion_wxyz, arrival: float) -> MocapSample | None:
        p = self.params
        self._seq += 1
        # The same number of draws per sample whatever happens, so that a change of one
        # probability does not reshuffle every later sample.
        u_drop, u_out = self._uniform.take_n(2)
        n = self._normal.take_n(6)
        if u_drop < p.dropout_probability:
            self.dropped += 1
            return None
        px = position_m[0] + p.position_noise_m * n[0]
        py = position_m[1] + p.position_noise_m * n[1]
        pz = position_m[2] + p.position_noise_m * n[2]
        if u_out < p.outlier_probability:
            self.outliers += 1
            px += p.outlier_m
        a = p.attitude_noise_rad
        # Small rotation (rotation vector a*n[3:]) applied in the body frame.
        rx, ry, rz = 0.5 * a * n[3], 0.5 * a * n[4], 0.5 * a * n[5]
        dq = (math.sqrt(max(0.0, 1.0 - rx * rx - ry * ry - rz * rz)), rx, ry, rz)
        q = quat_normalize(quat_multiply(quaternion_wxyz, dq))
        return MocapSample(body, self._seq, t_s, arrival, (px, py, pz), q)
