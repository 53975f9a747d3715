"""The simulated UAV, pure: one class for the in-process simulation and the UAV process.

:class:`SimUav` is the quadrotor (Newton-Euler, eq. 2-3) with its motors, the wind,
IMU and barometer noise, and the PX4-like :class:`~vehicles_sim.autopilot.commander.Autopilot`
(modes, failsafes, vision-aided estimate, position control, the T-S fuzzy attitude
loop and mixer). It is stepped by an explicit clock: :meth:`SimUav.step` advances one
physics step of ``1 / rates.physics_hz`` from ``t0_s``, running the autopilot on the
steps that begin an attitude tick. ``tandem simulate`` steps it on the simulated clock,
``python -m vehicles_sim uav`` on the wall clock; what flies is the same code.
"""

from __future__ import annotations

import numpy as np

from gcs.config import Config, Follower, params_from
from gcs.core.control.fuzzy import FuzzyAttitudeController, FuzzyDesign, design_for
from gcs.core.control.position import PositionPIDParams
from gcs.core.control.trajectory import Path
from gcs.core.estimation import EstimatorParams
from gcs.core.frames import wrap_pi
from vehicles_sim.autopilot.commander import Autopilot
from vehicles_sim.autopilot.px4_params import Params
from vehicles_sim.models.noise import normal_stream
from vehicles_sim.models.quadrotor import Quadrotor
from vehicles_sim.models.wind import WindModel
from vehicles_sim.params import quadrotor_params, wind_params

BARO_NOISE_M = 0.02
"""Standard deviation of the barometric height (m)."""


def follower(cfg: Config, name: str) -> Follower:
    for f in cfg.team.followers:
        if f.name == name:
            return f
    raise KeyError(f"team.followers: no follower named {name!r} (have {[f.name for f in cfg.team.followers]})")


def autopilot_params(cfg: Config, f: Follower) -> Params:
    """The autopilot's parameter set: PX4's defaults, this vehicle's sysid and hover
    thrust, then ``[sim.uav] params`` (a :class:`~vehicles_sim.autopilot.px4_params.ParamError`
    names a bad one)."""
    believed = quadrotor_params(cfg.uav.airframe)
    return Params(
        defaults={"MAV_SYS_ID": f.sysid, "MPC_THR_HOVER": round(believed.hover_thrust_fraction, 4)},
        overrides=cfg.sim.uav.params,
    )


class SimUav:
    """Step signature: ``step() -> ticked`` (one physics step; True when the autopilot
    ran at its start). Inputs between steps go to :attr:`ap` (setpoints, commands,
    vision), each stamped with the caller's clock."""

    def __init__(
        self,
        cfg: Config,
        name: str,
        *,
        t0_s: float,
        seed: np.random.SeedSequence | None = None,
        design: FuzzyDesign | None = None,
        params: Params | None = None,
    ) -> None:
        f = follower(cfg, name)
        self.name = name
        self.follower = f
        r = cfg.rates
        self.dt_s = 1.0 / r.physics_hz
        self.n_att = round(r.physics_hz / r.attitude_hz)
        self.t0_s = t0_s
        self.k = 0
        plant = quadrotor_params(
            cfg.uav.airframe, mass_scale=cfg.sim.plant_mass_scale, inertia_scale=cfg.sim.plant_inertia_scale
        )
        # The autopilot flies the airframe it believes in; the plant may differ (robustness runs).
        believed = quadrotor_params(cfg.uav.airframe)
        path = Path.from_waypoints(cfg.trajectory.waypoints_m, spacing_m=cfg.trajectory.spacing_m)
        self.quad = Quadrotor(plant, position_m=(f.start_m[0], f.start_m[1], 0.0), yaw_rad=path.heading_at(0.0))
        # Each vehicle's own noise streams: a process seeds from (seed, sysid); the
        # in-process simulation passes children of its one seed.
        seed = seed if seed is not None else np.random.SeedSequence([cfg.sim.seed, f.sysid])
        rng_wind, rng_noise = (np.random.default_rng(s) for s in seed.spawn(2))
        self.wind = WindModel(wind_params(cfg), rng=rng_wind)
        self._noise = normal_stream(rng_noise)
        self.imu_rate_sd = cfg.sim.imu_rate_noise_radps
        self.imu_att_sd = cfg.sim.imu_attitude_noise_rad
        self.ap = Autopilot(
            airframe=believed,
            attitude=FuzzyAttitudeController(design or design_for(cfg)),
            position=params_from(cfg.uav.position, PositionPIDParams),
            estimation=params_from(cfg.estimation, EstimatorParams),
            params=params if params is not None else autopilot_params(cfg, f),
            t_s=t0_s,
        )
        self.motor_cmd = (0.0, 0.0, 0.0, 0.0)

    @property
    def t_s(self) -> float:
        """The time of the next step's start on the caller's clock."""
        return self.t0_s + self.k * self.dt_s

    @property
    def tick_due(self) -> bool:
        """The next :meth:`step` begins with an autopilot tick."""
        return self.k % self.n_att == 0

    def skip_to(self, k: int) -> None:
        """Resume at step ``k`` without replaying the steps before it (a stalled process
        restarts its clock rather than fast-forward the physics)."""
        self.k = k - (k % self.n_att)

    def step(self) -> bool:
        q = self.quad
        ticked = self.k % self.n_att == 0
        if ticked:
            # Seven draws per tick, in this order: attitude, rates, barometer.
            n0, n1, n2, n3, n4, n5, n6 = self._noise.take_n(7)
            roll, pitch, yaw = q.rpy_rad()
            p, qq, rr = q.rates_radps
            att, rate = self.imu_att_sd, self.imu_rate_sd
            self.motor_cmd = self.ap.update(
                self.t_s,
                rpy_rad=(roll + att * n0, pitch + att * n1, wrap_pi(yaw + att * n2)),
                rates_radps=(p + rate * n3, qq + rate * n4, rr + rate * n5),
                baro_alt_m=q.position_m[2] + BARO_NOISE_M * n6,
                ground_contact=q.landed,
            )
        q.step(self.dt_s, self.motor_cmd, self.wind.step(self.dt_s))
        self.k += 1
        return ticked
