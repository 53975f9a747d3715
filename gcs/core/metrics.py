"""Tracking errors over the cooperative phase and the ``tandem.metrics.v1`` object.

Definitions (ARCHITECTURE.md, as the paper's Figs. 9-11 measure them):

- UGV lateral: signed cross-track distance of the rear-axle point to the planned path.
- UGV longitudinal: arc length of the time-parameterised reference minus the arc length
  of the closest path point.
- UAV x, y: UAV position minus the formation reference x_RF (eq. 5, or the leader-frame
  offset) in world x and y, from the same source as the positions (truth in
  simulation). The reference is computed here from the paper's definition
  (:func:`scoring_reference`), not by the controller's ``formation_reference``: a wrong
  eq. 5 in the controller must show in the score, not cancel out of it.
- UAV along / cross: UAV position minus the *leader-frame* nominal point, resolved on
  the UGV's heading (along > 0 ahead, cross > 0 to the left). In offset mode that point
  is x_RF itself; in eq. 5 mode it is L behind the UGV on its heading. Eq. 5's x/y error
  is radial by construction (x_RF lies on the UGV->UAV line), so a follower lagging or
  swinging *around* the UGV scores zero there; along/cross show it.
- UAV z: height minus the commanded height; yaw: wrapped UAV yaw minus UGV heading;
  roll, pitch: absolute angles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gcs.core.control.formation import FormationParams
from gcs.core.control.trajectory import Path
from gcs.core.frames import wrap_pi

SCHEMA = "tandem.metrics.v1"

# The paper's own figures (section 4, Figs. 9-11): UGV errors under 0.1 m, UAV x/y under
# 0.08/0.09 m, height within 0.1 m, yaw within 10 deg, roll/pitch within 5 deg.
PAPER_BOUNDS: dict[tuple[str, str], float] = {
    ("ugv", "lateral_max_m"): 0.1,
    ("ugv", "longitudinal_max_m"): 0.1,
    ("uav", "x_max_m"): 0.08,
    ("uav", "y_max_m"): 0.09,
    ("uav", "z_max_m"): 0.1,
    ("uav", "yaw_max_deg"): 10.0,
    ("uav", "roll_max_deg"): 5.0,
    ("uav", "pitch_max_deg"): 5.0,
}


# Below this planar UGV-UAV distance the eq. 5 direction is undefined (the UAV right
# above the UGV); the last direction is kept, or with none, the one behind the UGV.
_DEGENERATE_M = 1e-3


def scoring_reference(
    params: FormationParams,
    *,
    leader_xy_m: tuple[float, float],
    leader_yaw_rad: float,
    follower_xy_m: tuple[float, float],
    previous_direction: tuple[float, float] | None,
) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
    """(x_RF, the leader-frame nominal point, the eq. 5 direction used), all world m.

    eq. 5: ``x_RF = x_L + L (x_F - x_L) / ||x_F - x_L||``; nominal point
    ``x_L - L (cos psi_L, sin psi_L)``. Offset: ``x_RF = x_L + R(psi_L) (f, l)``, which is
    also the nominal point. Written apart from the controller's code on purpose.
    """
    xl, yl = leader_xy_m
    c, s = math.cos(leader_yaw_rad), math.sin(leader_yaw_rad)
    if params.mode == "eq5":
        L = params.distance_m
        dx, dy = follower_xy_m[0] - xl, follower_xy_m[1] - yl
        dist = math.hypot(dx, dy)
        if dist > _DEGENERATE_M:
            u = (dx / dist, dy / dist)
        else:
            u = previous_direction if previous_direction is not None else (-c, -s)
        return (xl + L * u[0], yl + L * u[1]), (xl - L * c, yl - L * s), u
    f, left = params.offset_m
    point = (xl + c * f - s * left, yl + s * f + c * left)
    return point, point, (-c, -s)


@dataclass(slots=True)
class Series:
    """Time series for the report; one row per GCS cycle of the cooperative phase."""

    t_s: list[float] = field(default_factory=list)
    ugv_xy: list[tuple[float, float]] = field(default_factory=list)
    ugv_lateral_m: list[float] = field(default_factory=list)
    ugv_longitudinal_m: list[float] = field(default_factory=list)
    ugv_yaw_rad: list[float] = field(default_factory=list)
    uav: dict[str, dict[str, list]] = field(default_factory=dict)


class MetricsAccumulator:
    """Call :meth:`add` once per GCS cycle during the cooperative phase."""

    def __init__(self, path: Path, followers: dict[str, FormationParams], *, source: str = "truth") -> None:
        self.path = path
        self.followers = followers
        self.source = source
        self.series = Series()
        for name in followers:
            self.series.uav[name] = {
                k: [] for k in ("xyz", "ref_xy", "ex", "ey", "ez", "e_along", "e_cross", "eyaw", "yaw", "roll", "pitch")
            }
        self._s_hint: float | None = None
        self._dirs: dict[str, tuple[float, float] | None] = {n: None for n in followers}

    def add(
        self,
        t_s: float,
        *,
        ugv_xy_m: tuple[float, float],
        ugv_yaw_rad: float,
        ugv_velocity_mps: tuple[float, float],
        ugv_yaw_rate_radps: float,
        s_ref_m: float,
        uavs: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]],
    ) -> None:
        """``uavs``: name -> (position m, (roll, pitch, yaw) rad).

        The UGV's velocity and yaw rate are accepted for the callers' sake but not used:
        the scoring reference is a position, and the feed-forward is the controller's."""
        proj = self.path.project(ugv_xy_m[0], ugv_xy_m[1], s_hint_m=self._s_hint)
        self._s_hint = proj.s_m
        s = self.series
        s.t_s.append(t_s)
        s.ugv_xy.append(ugv_xy_m)
        s.ugv_lateral_m.append(proj.lateral_m)
        s.ugv_longitudinal_m.append(s_ref_m - proj.s_m)
        s.ugv_yaw_rad.append(ugv_yaw_rad)
        for name, (pos, rpy) in uavs.items():
            params = self.followers[name]
            ref, nominal, self._dirs[name] = scoring_reference(
                params,
                leader_xy_m=ugv_xy_m,
                leader_yaw_rad=ugv_yaw_rad,
                follower_xy_m=(pos[0], pos[1]),
                previous_direction=self._dirs[name],
            )
            c, sn = math.cos(ugv_yaw_rad), math.sin(ugv_yaw_rad)
            nx, ny = pos[0] - nominal[0], pos[1] - nominal[1]
            u = s.uav[name]
            u["xyz"].append(pos)
            u["ref_xy"].append(ref)
            u["ex"].append(pos[0] - ref[0])
            u["ey"].append(pos[1] - ref[1])
            u["ez"].append(pos[2] - params.height_m)
            u["e_along"].append(c * nx + sn * ny)
            u["e_cross"].append(-sn * nx + c * ny)
            u["eyaw"].append(wrap_pi(rpy[2] - ugv_yaw_rad))
            u["yaw"].append(rpy[2])
            u["roll"].append(rpy[0])
            u["pitch"].append(rpy[1])

    def summary(self) -> dict:
        """The ``ugv`` and ``uav`` parts of the metrics object (worst follower in ``uav``;
        each follower under ``followers``)."""
        s = self.series

        def mx(v: list[float]) -> float:
            return float(np.max(np.abs(v))) if v else math.nan

        def rms(v: list[float]) -> float:
            return float(np.sqrt(np.mean(np.square(v)))) if v else math.nan

        ugv = {
            "lateral_max_m": mx(s.ugv_lateral_m),
            "lateral_rms_m": rms(s.ugv_lateral_m),
            "longitudinal_max_m": mx(s.ugv_longitudinal_m),
            "longitudinal_rms_m": rms(s.ugv_longitudinal_m),
        }
        per: dict[str, dict] = {}
        for name, u in s.uav.items():
            exy = np.hypot(u["ex"], u["ey"]) if u["ex"] else []
            per[name] = {
                "x_max_m": mx(u["ex"]),
                "y_max_m": mx(u["ey"]),
                "z_max_m": mx(u["ez"]),
                "xy_rms_m": rms(list(exy)),
                "along_max_m": mx(u["e_along"]),
                "cross_max_m": mx(u["e_cross"]),
                "yaw_max_deg": math.degrees(mx(u["eyaw"])),
                "roll_max_deg": math.degrees(mx(u["roll"])),
                "pitch_max_deg": math.degrees(mx(u["pitch"])),
            }
        keys = ("x_max_m", "y_max_m", "z_max_m", "xy_rms_m", "along_max_m", "cross_max_m", "yaw_max_deg",
                "roll_max_deg", "pitch_max_deg")
        worst = {k: max((p[k] for p in per.values()), default=math.nan) for k in keys}
        return {"ugv": ugv, "uav": worst, "followers": per}


def metrics_document(
    acc: MetricsAccumulator,
    *,
    completed: bool,
    sim_time_s: float,
    wall_time_s: float,
    failsafes: list[dict],
) -> dict:
    """The run's ``tandem.metrics.v1`` object (ARCHITECTURE.md)."""
    summ = acc.summary()
    return {
        "schema": SCHEMA,
        "completed": bool(completed),
        "source": acc.source,
        "sim_time_s": round(sim_time_s, 6),
        "wall_time_s": round(wall_time_s, 6),
        "realtime_factor": round(sim_time_s / wall_time_s, 3) if wall_time_s > 0 else 0.0,
        "ugv": summ["ugv"],
        "uav": summ["uav"],
        "followers": summ["followers"],
        "failsafes": list(failsafes),
    }


def _fmt(v: object) -> str:
    return f"{v:.4f}" if isinstance(v, float) else str(v)


def metrics_table(metrics: dict) -> str:
    """Human-readable table of a metrics object, the paper's bounds beside the figures."""
    bounds = PAPER_BOUNDS
    lines = [f"{'metric':<28}{'value':>10}  {'paper':>8}"]
    for group in ("ugv", "uav"):
        for k, v in metrics[group].items():
            b = bounds.get((group, k))
            lines.append(f"{group + '.' + k:<28}{_fmt(v):>10}  {('<= ' + str(b)) if b else '':>8}")
    lines.append(f"{'completed':<28}{str(metrics['completed']):>10}")
    lines.append(f"{'sim_time_s':<28}{_fmt(metrics['sim_time_s']):>10}")
    lines.append(f"{'realtime_factor':<28}{_fmt(metrics['realtime_factor']):>10}")
    lines.append(f"{'failsafes':<28}{len(metrics['failsafes']):>10}")
    return "\n".join(lines)
