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
    """Unit leader->follower direction used (eq5); carry it into the next call."""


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
) -> FormationReference:
    """The follower's reference x_RF, psi_RF (eq. 5) and its feed-forward.

    The velocity feed-forward is the leader's velocity (eq5: the leash point moves with
    the leader; the rotation of the leash direction is left to feedback) or the rigid
    body velocity of the offset point (offset mode); likewise the acceleration
    feed-forward is the leader's (plus the centripetal term of the offset point).
    """
    xl, yl = leader_xy_m
    vxl, vyl = leader_velocity_mps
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
            yaw_rate_radps=leader_yaw_rate_radps,
            direction=direction,
            ax_mps2=leader_accel_mps2[0],
            ay_mps2=leader_accel_mps2[1],
        )
    c, s = math.cos(leader_yaw_rad), math.sin(leader_yaw_rad)
    fx, fy = params.offset_m
    ox = c * fx - s * fy
    oy = s * fx + c * fy
    w = leader_yaw_rate_radps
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
        ax_mps2=leader_accel_mps2[0] - w * w * ox,
        ay_mps2=leader_accel_mps2[1] - w * w * oy,
    )
