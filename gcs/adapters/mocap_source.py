"""The pure half of ``tandem mocap-bridge`` (:mod:`gcs.processes.mocap_bridge`): a mocap
system's rigid body into tandem's ENU frame, and the bookkeeping of frame and body rates
that the bridge reports and warns about. No sockets, threads or clocks: times come in as
arguments (``time.monotonic_ns()`` of this host), so it is tested on its own.

Axes: a Z-up stream (Vicon, Qualisys, Motive set to Z-up) is taken as ENU already; a
Y-up stream (Motive's default) goes through :func:`gcs.core.frames.motive_yup_to_enu`:
the lab's x axis is kept, Motive's y (up) becomes z, and Motive's z becomes -y, the one
proper rotation (+90 deg about x) that keeps x and puts z up. A body's orientation is
remapped by the same rotation on both sides (Motive defines a rigid body's axes to
coincide with its world axes at creation), so a turn about Motive's up axis by psi is a
yaw of psi in ENU.

Bad poses: a rigid body whose position is not finite or whose quaternion cannot be
normalised (zero, NaN, infinite) raises :class:`BadPose`; the bridge drops that body for
that frame, counts it (:meth:`RateBook.drop`, a status warning) and keeps running.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence

from gcs.core.frames import motive_yup_to_enu, quat_motive_yup_to_enu, quat_normalize

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

_WINDOW_NS = 1_000_000_000
"""Rates are counted over the last second."""


class BadPose(ValueError):
    """A streamed pose that cannot be used: a non-finite position, or a quaternion that
    cannot be normalised."""


def pose_to_enu(position_m: Sequence[float], quaternion_wxyz: Sequence[float], up_axis: str) -> tuple[Vec3, Quat]:
    """One rigid body's pose as streamed (``up_axis`` "y" or "z") in ENU, quaternion
    ``(w, x, y, z)`` normalised. Raises :class:`BadPose` for a pose that cannot be used
    (a NaN must never reach the estimator, nor an exception end the bridge)."""
    if up_axis not in ("y", "z"):
        raise ValueError(f"up_axis must be 'y' or 'z', got {up_axis!r}")
    p = (float(position_m[0]), float(position_m[1]), float(position_m[2]))
    if not all(math.isfinite(c) for c in p):
        raise BadPose(f"non-finite position {p!r}")
    q = tuple(float(c) for c in quaternion_wxyz)
    try:
        if up_axis == "y":
            return motive_yup_to_enu(p), quat_motive_yup_to_enu(q)
        return p, quat_normalize(q)
    except ValueError as exc:  # zero, NaN or infinite quaternion
        raise BadPose(str(exc)) from None


class RateBook:
    """Frame times and, per vehicle, the receipt and exposure times of its tracked poses
    over the last second; from them the figures of ``MocapBridgeStatus``.

    Step signature: ``frame(t_rx_ns, tracked)`` per frame, with ``tracked`` the vehicles
    whose rigid body the frame carried mapped to its exposure time (ns); ``drop(vehicle,
    t_rx_ns, reason)`` for a body's pose that was dropped (:class:`BadPose`);
    ``report(now_ns) -> dict`` with ``rate_hz``, ``body_rate_hz``, ``body_age_s``,
    ``missing`` and ``warnings`` (poses dropped in the last second, and the rate band ``[rate_min_hz, rate_max_hz]`` is judged once a whole
    window has passed since ``t_start_ns``, so start-up is not a warning)."""

    def __init__(self, vehicles: Sequence[str], *, rate_min_hz: float, rate_max_hz: float, t_start_ns: int) -> None:
        self.vehicles = list(vehicles)
        self.rate_min_hz = rate_min_hz
        self.rate_max_hz = rate_max_hz
        self.t_start_ns = t_start_ns
        self.frames = 0
        self._frames: deque[int] = deque()
        self._body: dict[str, deque[int]] = {v: deque() for v in self.vehicles}
        self._exposure: dict[str, int] = {}
        self.dropped: dict[str, int] = {v: 0 for v in self.vehicles}
        """Per vehicle: poses dropped since the start (:class:`BadPose`)."""
        self._dropped: dict[str, deque[int]] = {v: deque() for v in self.vehicles}
        self._drop_reason: dict[str, str] = {}

    def drop(self, vehicle: str, t_rx_ns: int, reason: str) -> None:
        """A pose of ``vehicle``'s body that the bridge dropped for ``reason``."""
        q = self._dropped.get(vehicle)
        if q is None:
            return
        self.dropped[vehicle] += 1
        q.append(t_rx_ns)
        self._drop_reason[vehicle] = reason

    def frame(self, t_rx_ns: int, tracked: Mapping[str, int]) -> None:
        self.frames += 1
        self._frames.append(t_rx_ns)
        for v, t_exp in tracked.items():
            q = self._body.get(v)
            if q is None:
                continue
            q.append(t_rx_ns)
            self._exposure[v] = t_exp
        self._trim(t_rx_ns)

    def _trim(self, now_ns: int) -> None:
        old = now_ns - _WINDOW_NS
        for q in (self._frames, *self._body.values(), *self._dropped.values()):
            while q and q[0] <= old:
                q.popleft()

    def last_frame_ns(self) -> int | None:
        return self._frames[-1] if self._frames else None

    def report(self, now_ns: int) -> dict:
        self._trim(now_ns)
        span_s = min(_WINDOW_NS, max(now_ns - self.t_start_ns, 1)) / 1e9
        rate = len(self._frames) / span_s
        body_rate = {v: len(q) / span_s for v, q in self._body.items()}
        age = {v: max(0.0, (now_ns - t) / 1e9) for v, t in self._exposure.items()}
        missing = [v for v in self.vehicles if not self._body[v]]
        warnings = [f"{v} not tracked in the last second" for v in missing]
        warnings += [f"{v}: {len(q)} pose(s) dropped in the last second ({self.dropped[v]} in all): "
                     f"{self._drop_reason[v]}" for v, q in self._dropped.items() if q]
        if now_ns - self.t_start_ns >= _WINDOW_NS:
            band = f"[{self.rate_min_hz:g}, {self.rate_max_hz:g}] Hz"
            if not self.rate_min_hz <= rate <= self.rate_max_hz:
                warnings.append(f"frame rate {rate:.1f} Hz outside {band}")
            for v, r in body_rate.items():
                if v not in missing and not self.rate_min_hz <= r <= self.rate_max_hz:
                    warnings.append(f"{v} at {r:.1f} Hz outside {band}")
        return {"rate_hz": rate, "body_rate_hz": body_rate, "body_age_s": age, "missing": missing,
                "warnings": warnings}
