"""config/aggressive.toml in process: the rates reach the premise ranges, and there the
onboard law is the fuzzy blend of eq. 13, measurably not one (centre) gain."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

import vehicles_sim.uav
from gcs.config import load_config
from gcs.core.control.fuzzy import FuzzyAttitudeController, design_for
from vehicles_sim.inprocess import simulate
from helpers import pure_python_marks

# Records the attitude law by patching vehicles_sim.uav's FuzzyAttitudeController: no
# effect on a compiled uav.py, so pure Python only (every test here reads that recording).
pytestmark = pure_python_marks("records the attitude law by patching vehicles_sim.uav")

AGGRESSIVE = pathlib.Path(__file__).resolve().parents[2] / "config" / "aggressive.toml"


class _Recording(FuzzyAttitudeController):
    """The autopilot's own attitude law, every call's inputs and output kept."""

    calls: list = []

    def update(self, rpy_rad, rates_radps, rpy_ref_rad, yaw_rate_ref_radps=0.0):
        u = super().update(rpy_rad, rates_radps, rpy_ref_rad, yaw_rate_ref_radps)
        _Recording.calls.append((*rpy_rad, *rates_radps, *rpy_ref_rad, yaw_rate_ref_radps, *u))
        return u


@pytest.fixture(scope="module")
def aggressive_run():
    cfg = load_config(AGGRESSIVE)
    _Recording.calls = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(vehicles_sim.uav, "FuzzyAttitudeController", _Recording)
        res = simulate(cfg, seed=1)
    return cfg, res, np.array(_Recording.calls)


def test_aggressive_scenario_completes_with_rates_over_half_the_premise_bounds(aggressive_run):
    cfg, res, calls = aggressive_run
    assert res.completed, res.metrics["failsafes"]
    assert cfg.uav.attitude.design == "fuzzy"
    assert len(calls) > 2000, "the attitude law was not called through FuzzyAttitudeController"
    peak = np.abs(calls[:, 3:6]).max(axis=0)
    bounds = np.array(cfg.uav.attitude.rate_bounds_radps)
    assert np.all(peak >= 0.5 * bounds), (peak, bounds)
    # Feasible for the airframe: the tilt stays inside what the position loop may ask.
    tilt_max_deg = np.degrees(cfg.uav.position.tilt_max_rad)
    assert res.metrics["uav"]["roll_max_deg"] < tilt_max_deg and res.metrics["uav"]["pitch_max_deg"] < tilt_max_deg


def test_aggressive_flight_uses_the_membership_blend_not_the_centre_gain(aggressive_run):
    """Every torque the autopilot applied is sum_i h_i(p, q, r) K_i x (eq. 12-13, the
    memberships from TSFuzzyModel), and in this flight that differs from the centre
    rule's gain K(0.5, 0.5, 0.5) x by a real amount: replacing the blend by the centre
    gain (in the law or in the design) fails here."""
    cfg, _res, calls = aggressive_run
    design = design_for(cfg)
    model, gains = design.model, np.asarray(design.gains)
    k_centre = gains.mean(axis=0)  # the multilinear blend at m = 0.5 on every premise
    err = np.empty((len(calls), 6))
    err[:, 0:2] = calls[:, 0:2] - calls[:, 6:8]
    err[:, 2] = (calls[:, 2] - calls[:, 8] + np.pi) % (2 * np.pi) - np.pi
    err[:, 3:5] = calls[:, 3:5]
    err[:, 5] = calls[:, 5] - calls[:, 9]
    u = calls[:, 10:13]
    h = np.array([model.memberships(*rates) for rates in calls[:, 3:6]])
    u_eq13 = np.einsum("ni,ijk,nk->nj", h, gains, err)
    assert np.max(np.abs(u - u_eq13)) < 1e-9
    gap = np.abs(u - err @ k_centre.T).max(axis=1)
    # Measured (seed 1): up to 1.8e-3 N m, > 2e-4 N m on a fifth of the calls; small beside
    # the torques' p95 of 0.07-0.14 N m (this airframe's rate couplings are weak), but
    # the centre gain gives exactly 0.
    assert gap.max() > 1e-3, gap.max()
    assert np.mean(gap > 2e-4) > 0.1, np.mean(gap > 2e-4)
