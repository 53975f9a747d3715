"""Leader-follower formation reference (section 3, eq. 5).

The UGV leads; each UAV follows at a reference computed online from the leader's pose
and, in the paper's mode, from the follower's own position:

    x_RF(t) = x_L(t) + L(t) (x_F(t) - x_L(t)) / ||x_F(t) - x_L(t)||      (eq. 5)
    psi_RF(t) = psi_L(t)

so the follower is kept at distance L from the leader along the line it is already on:
a leash, which trails behind a moving leader without being told where "behind" is.
When the follower is (almost) exactly above the leader the direction is undefined; the
last good direction is kept, and with none yet, the one behind the leader's heading.

The second mode is a fixed offset in the leader's body frame (x forward, y left).

Feed-forward. With ``r`` the leader->reference vector, ``omega`` and ``alpha`` the
leader's yaw rate and yaw acceleration and ``z x`` the planar cross product with e_z:

    v_ref = v_L + omega z x r
    a_ref = a_L + alpha z x r - omega**2 r      (angular-acceleration and centripetal terms)

In offset mode r is the body offset rotated into the world, and these are the offset
point's exact derivatives. In eq. 5 mode r = L d, and the leash direction d is taken
to rotate with the leader (``d_dot = omega z x d``). Eq. 5 is neutral along the circle
of radius L: its exact derivative, ``d_dot = (I - d d^T)(v_F - v_L) / |x_F - x_L|``,
is the follower's own motion around the leader, and feeding it forward only removes
the damping of that motion. Measured on the default scenario (issue 11): with the
leader's feed-forward alone the follower kept its *world* bearing while the UGV turned
~55 deg, ending almost beside it (along/cross error 27/31 cm from the point L behind);
with the leash rotating with the leader, 4.5/16 cm, for a radial x error of 1.9 instead
of 1.5 cm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

# Below this planar distance the eq. 5 direction is numerically meaningless.
_DEGENERATE_M = 1e-3


@dataclass(frozen=True, kw_only=True)
class FormationParams:
    mode: Literal["eq5", "offset"]
    distance_m: float
    """L of eq. 5 (mode eq5)."""
    offset_m: tuple[float, float]
    """(forward, left) in the leader's frame (mode offset)."""
    height_m: float
    """Commanded height above the ground plane (z of the reference)."""


class FormationReference(NamedTuple):
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    vx_mps: float
    vy_mps: float
    yaw_rate_radps: float
    direction: tuple[float, float]
    """Unit leader->follower direction used (eq5); carry it into the next call."""
    ax_mps2: float = 0.0
    ay_mps2: float = 0.0
    """Acceleration feed-forward, world ENU, m/s^2."""


def formation_reference(
    params: FormationParams,
    *,
    leader_xy_m: tuple[float, float],
    leader_yaw_rad: float,
    leader_velocity_mps: tuple[float, float],
    leader_yaw_rate_radps: float,
    follower_xy_m: tuple[float, float],
    previous_direction: tuple[float, float] | None = None,
    leader_accel_mps2: tuple[float, float] = (0.0, 0.0),
    leader_yaw_accel_radps2: float = 0.0,
) -> FormationReference:
    """The follower's reference x_RF, psi_RF (eq. 5) and its feed-forward.

    Velocity and acceleration feed-forward include the leader's turning,
    ``v_L + omega z x r`` and ``a_L + alpha z x r - omega**2 r``, with r the offset point
    or ``L d`` (eq. 5; the leash rotating with the leader, see the module docstring).
    ``leader_yaw_accel_radps2`` is alpha.
    """
    xl, yl = leader_xy_m
    vxl, vyl = leader_velocity_mps
    w = leader_yaw_rate_radps
    alpha = leader_yaw_accel_radps2
    axl, ayl = leader_accel_mps2
    if params.mode == "eq5":
        dx = follower_xy_m[0] - xl
        dy = follower_xy_m[1] - yl
        dist = math.hypot(dx, dy)
        if dist > _DEGENERATE_M:
            direction = (dx / dist, dy / dist)
        elif previous_direction is not None:
            direction = previous_direction
        else:
            direction = (-math.cos(leader_yaw_rad), -math.sin(leader_yaw_rad))
        L = params.distance_m
        rx, ry = L * direction[0], L * direction[1]
        # Positional, in the fields' order (x, y, z, yaw, vx, vy, yaw rate, direction,
        # ax, ay): built every cycle per follower.
        return FormationReference(
            xl + rx, yl + ry, params.height_m, leader_yaw_rad, vxl - w * ry, vyl + w * rx, w, direction,
            axl - alpha * ry - w * w * rx, ayl + alpha * rx - w * w * ry,
        )
    c, s = math.cos(leader_yaw_rad), math.sin(leader_yaw_rad)
    fx, fy = params.offset_m
    ox = c * fx - s * fy
    oy = s * fx + c * fy
    norm = math.hypot(ox, oy)
    return FormationReference(
        x_m=xl + ox,
        y_m=yl + oy,
        z_m=params.height_m,
        yaw_rad=leader_yaw_rad,
        vx_mps=vxl - w * oy,
        vy_mps=vyl + w * ox,
        yaw_rate_radps=w,
        direction=(ox / norm, oy / norm) if norm > _DEGENERATE_M else (-c, -s),
        ax_mps2=axl - alpha * oy - w * w * ox,
        ay_mps2=ayl + alpha * ox - w * w * oy,
    )
