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

Feed-forward. In offset mode, with ``r`` the body offset rotated into the world,
``omega`` and ``alpha`` the leader's yaw rate and yaw acceleration and ``z x`` the
planar cross product with e_z, the offset point's exact derivatives are

    v_ref = v_L + omega z x r
    a_ref = a_L + alpha z x r - omega**2 r      (angular-acceleration and centripetal terms)

In eq. 5 mode the feed-forward is the leader's own (v_L, a_L). The leash direction d
rotates at whatever rate the follower moves around the leader; eq. 5 is neutral along
the circle of radius L, so feeding that rotation forward only removes the damping of
the motion along it. Both forms were measured on an S-shaped lap at 0.5 m/s (issue 11):
the exact rotation ``d_dot = (I - d d^T)(v_F - v_L)/|x_F - x_L|`` raised the eq. 5
follower's max y error from 1.4 to 2.4 cm, the leader's rotation ``omega z x d`` to
2.7 cm (and the default scenario's x error from 1.5 to 1.9 cm); so neither is used.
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

    Offset mode: velocity and acceleration feed-forward include the leader's turning,
    ``v_L + omega z x r`` and ``a_L + alpha z x r - omega**2 r`` (module docstring);
    eq. 5 mode: the leader's (v_L, a_L). ``leader_yaw_accel_radps2`` is alpha.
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
        return FormationReference(
            x_m=xl + L * direction[0],
            y_m=yl + L * direction[1],
            z_m=params.height_m,
            yaw_rad=leader_yaw_rad,
            vx_mps=vxl,
            vy_mps=vyl,
            yaw_rate_radps=w,
            direction=direction,
            ax_mps2=axl,
            ay_mps2=ayl,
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
