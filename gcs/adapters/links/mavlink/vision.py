"""Forwarding mocap poses to the autopilot's estimator: VISION_POSITION_ESTIMATE and ODOMETRY.

Apart from :mod:`.link` because it is the other data flow of a link (mocap -> the
autopilot's EKF, at the mocap rate) beside setpoints (controller -> the autopilot's
controllers, at the station rate), with its own ordering rule: an ArduPilot gets its EKF
origin before the first pose. The encoding is :mod:`.codec`'s; a pose with a
non-finite value is not sent (counted as a rejected setpoint). :class:`VisionForwarding`
is a base of :class:`~.link.MavlinkLink`, so a pose costs no call more than before.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from gcs.adapters.links.mavlink import codec
from gcs.adapters.links.mavlink.ardupilot import ArduPilotSetup


class VisionForwarding:
    """The pose senders of :class:`~.link.MavlinkLink` (its base; see the module docstring).

    The link provides ``_send`` (one message; returns the send time in ns, 0 when not
    sent), ``_reject_setpoint``, ``_is_ardupilot()``, ``passive`` and ``_ardupilot``;
    this sets ``last_vision_ns``."""

    _send: Callable[[Any], int]
    _reject_setpoint: Callable[[str, str], bool]
    _is_ardupilot: Callable[[], bool]
    _ardupilot: ArduPilotSetup
    passive: bool
    last_vision_ns: int

    def send_vision_pose(
        self,
        t_ns: int,
        position_m: Sequence[float],
        quaternion_wxyz: Sequence[float],
        *,
        position_variance_m2: float | None = None,
        angle_variance_rad2: float | None = None,
        reset_counter: int = 0,
    ) -> bool:
        """VISION_POSITION_ESTIMATE of a mocap pose (ENU position, ENU/FLU wxyz) taken at
        ``t_ns`` (mid-exposure, monotonic). Without variances the covariance is sent as
        "unknown", so the autopilot uses its own noise parameters. An ArduPilot gets
        its EKF origin first."""
        if not self._ardupilot.origin_sent and self._is_ardupilot() and not self.passive:
            self._ardupilot.send_origin()
        try:
            msg = codec.vision_position_estimate_message(
                t_ns,
                position_m,
                quaternion_wxyz,
                position_variance_m2=position_variance_m2,
                angle_variance_rad2=angle_variance_rad2,
                reset_counter=reset_counter,
            )
        except codec.CodecError as exc:
            return self._reject_setpoint("vision pose", str(exc))
        t = self._send(msg)
        if t:
            self.last_vision_ns = t
        return bool(t)

    def send_odometry(
        self,
        t_ns: int,
        position_m: Sequence[float],
        quaternion_wxyz: Sequence[float],
        velocity_mps: Sequence[float] | None = None,
        body_rates_flu_radps: Sequence[float] | None = None,
        **options: Any,
    ) -> bool:
        """ODOMETRY of a mocap pose (see :func:`.codec.odometry_message` for the frames
        and the keyword options)."""
        try:
            msg = codec.odometry_message(t_ns, position_m, quaternion_wxyz, velocity_mps, body_rates_flu_radps, **options)
        except codec.CodecError as exc:
            return self._reject_setpoint("odometry", str(exc))
        t = self._send(msg)
        if t:
            self.last_vision_ns = t
        return bool(t)
