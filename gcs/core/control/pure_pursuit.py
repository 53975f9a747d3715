"""Pure pursuit lateral control of the UGV (Li & Zhu 2022, section 3.2, eq. 22).

Geometry (as in PythonRobotics ``PathTracking/pure_pursuit``). Put the rear axle
at E = (x, y) with heading psi. Pick the target point G on the path at the look-ahead
distance L_d from E. With the rear wheels rolling without slip (eq. 1), the car
drives a circular arc through E tangent to its heading; the arc that also passes
through G has its centre on the rear-axle normal and, by the isosceles triangle
E-centre-G,

    R = L_d / (2 sin(alpha)),

where alpha is the angle from the car's heading to the line E->G. A bicycle of
wheelbase l follows radius R with front-wheel angle tan(delta) = l / R, hence eq. 22:

    delta = atan(2 l sin(alpha) / L_d).

The look-ahead grows with speed, L_d = k |v| + L_0, clamped to
[L_0, lookahead_max_m]: a longer look-ahead is smoother and more tolerant of steering
lag, a shorter one cuts corners less.

G is the exact intersection of the circle |P - E| = L_d with the path: the first
crossing ahead of the closest path point (see :meth:`Path.circle_target`), so it moves
continuously instead of hopping from vertex to vertex. Past the path's end the path
is extended along its final tangent, so the car keeps aiming straight at the end.

Two cases outside eq. 22's assumptions are handled explicitly:

* the circle does not reach the path (the car is more than L_d off it): G is the
  closest path point, which is continuous with the tangent-circle case;
* G is behind the car (alpha beyond +-90 deg): sin(alpha) is replaced by +-1, i.e.
  turn towards G as hard as the formula allows at 90 deg, instead of the weaker
  (and at 180 deg zero) steering sin(alpha) would give while driving away.

Forward driving only; a reversing car would need the geometry mirrored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from gcs.core.control.trajectory import Path

__all__ = ["PurePursuit", "PurePursuitParams", "PursuitCommand"]


@dataclass(frozen=True, kw_only=True)
class PurePursuitParams:
    """Tuning of :class:`PurePursuit`; defaults fit a QCar-like car (Quanser QCar)."""

    wheelbase_m: float = 0.256
    """l in eq. 22: rear axle to front axle."""
    lookahead_gain_s: float = 0.25
    """k in L_d = k |v| + L_0 (seconds of travel)."""
    lookahead_min_m: float = 0.2
    """L_0, the look-ahead at standstill and the lower clamp."""
    lookahead_max_m: float = 0.8
    """Upper clamp of L_d."""
    steer_limit_rad: float = 0.5
    """Front-wheel angle limit; the command is clipped to +-this."""
    search_window_m: float = 0.5
    """Arc length either side of the previous closest point searched each call."""

    def __post_init__(self) -> None:
        checks = (
            ("wheelbase_m", self.wheelbase_m > 0.0),
            ("lookahead_gain_s", self.lookahead_gain_s >= 0.0),
            ("lookahead_min_m", self.lookahead_min_m > 0.0),
            ("lookahead_max_m", self.lookahead_max_m >= self.lookahead_min_m),
            ("steer_limit_rad", 0.0 < self.steer_limit_rad < math.pi / 2),
            ("search_window_m", self.search_window_m > 0.0),
        )
        for name, ok in checks:
            value = getattr(self, name)
            if not (math.isfinite(value) and ok):
                raise ValueError(f"PurePursuitParams.{name} = {value!r} is out of range")


class PursuitCommand(NamedTuple):
    """One pure pursuit output (a NamedTuple: built every tick, cheap to construct)."""

    steer_rad: float
    """Front-wheel angle command, eq. 22, clipped to the limit; positive turns left."""
    lookahead_m: float
    """L_d = k |v| + L_0, clamped (the circle radius used for the target)."""
    target_x_m: float
    """World x of the target point G (NaN when the input was invalid)."""
    target_y_m: float
    """World y of the target point G (NaN when the input was invalid)."""
    s_closest_m: float
    """Arc length of the path point closest to the rear axle."""
    lateral_m: float
    """Signed cross-track error of the rear axle, positive left of the path (NaN if invalid)."""
    valid: bool
    """False when the inputs were non-finite and steer_rad is the neutral 0.0."""


class PurePursuit:
    """Eq. 22 on a fixed :class:`Path`, keeping the last projection as a search hint.

    One call per control tick::

        cmd = pursuit.update(t_s, x_m=x, y_m=y, yaw_rad=psi, speed_mps=v)

    where (x, y) is the rear-axle midpoint (the paper's [x_r, y_r], eq. 1).
    """

    __slots__ = ("_params", "_path", "_s_hint_m")

    def __init__(self, params: PurePursuitParams, path: Path) -> None:
        self._params = params
        self._path = path
        self._s_hint_m: float | None = None

    @property
    def params(self) -> PurePursuitParams:
        return self._params

    @property
    def path(self) -> Path:
        return self._path

    def reset(self) -> None:
        """Forget the projection hint (the next call searches the whole path)."""
        self._s_hint_m = None

    def update(
        self,
        t_s: float,
        *,
        x_m: float,
        y_m: float,
        yaw_rad: float,
        speed_mps: float,
    ) -> PursuitCommand:
        """Steering command for the rear-axle pose (x_m, y_m, yaw_rad) at speed speed_mps.

        ``t_s`` is accepted for the controllers' common ``update(t_s, ...)`` signature;
        pure pursuit is static apart from the projection hint.

        Non-finite inputs (a mocap dropout, a NaN estimate) give steer_rad 0.0 with
        valid False: there is no geometry to pursue, 0 is the neutral wheel angle, and
        a NaN must never reach an actuator, where it would turn into an arbitrary
        angle. The hint is kept, so the next valid pose resumes the local search.
        """
        if not (math.isfinite(x_m) and math.isfinite(y_m) and math.isfinite(yaw_rad) and math.isfinite(speed_mps)):
            return PursuitCommand(0.0, self._params.lookahead_min_m, math.nan, math.nan, math.nan, math.nan, False)
        p = self._params
        path = self._path
        lookahead = p.lookahead_gain_s * abs(speed_mps) + p.lookahead_min_m
        if lookahead > p.lookahead_max_m:
            lookahead = p.lookahead_max_m

        proj = path.project(x_m, y_m, s_hint_m=self._s_hint_m, window_m=p.search_window_m)
        self._s_hint_m = proj.s_m
        tx, ty, _, _ = path.circle_target(x_m, y_m, lookahead, start=proj)

        dx = tx - x_m
        dy = ty - y_m
        c = math.cos(yaw_rad)
        s = math.sin(yaw_rad)
        ahead = c * dx + s * dy
        left = c * dy - s * dx
        dist = math.sqrt(dx * dx + dy * dy)
        if dist < 1e-9:
            # On the target (only possible exactly on a path end): nothing to turn to.
            steer = 0.0
        else:
            sin_alpha = left / dist
            if ahead < 0.0:
                sin_alpha = 1.0 if left >= 0.0 else -1.0
            # Eq. 22; dist equals L_d whenever the circle reaches the path.
            steer = math.atan(2.0 * p.wheelbase_m * sin_alpha / dist)
            lim = p.steer_limit_rad
            if steer > lim:
                steer = lim
            elif steer < -lim:
                steer = -lim
        return PursuitCommand(steer, lookahead, tx, ty, proj.s_m, proj.lateral_m, True)
