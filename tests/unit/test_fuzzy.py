"""T-S fuzzy model, LMI synthesis and PDC law (Li & Zhu 2022, eq. 6-20)."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from unittest import mock

import cvxpy as cp
import numpy as np
import pytest

from gcs.core.control.fuzzy import (
    FuzzyAttitudeController,
    FuzzyDesign,
    InfeasibleDesign,
    TSFuzzyModel,
    gains_document,
    design_for,
    synthesize,
    synthesize_single,
    verify_design,
)

# The project's defaults (QDrone-like inertia estimate; disk [-30, -6] rad/s).
INERTIA = (0.0110, 0.0120, 0.0210)
RATE_BOUNDS = (3.0, 3.0, 2.0)
# The smallest gains for this disk have ||K_i|| = 1.19 with sqrt(kappa) = 2.53 (the Schur
# bound is loose by Q's spread); 4 leaves room for solver noise but not for a wrong design.
DISK_Q, DISK_R, GAIN_BOUND = 18.0, 12.0, 4.0


@pytest.fixture(scope="module")
def model() -> TSFuzzyModel:
    return TSFuzzyModel.from_inertia(inertia_kgm2=INERTIA, rate_bounds_radps=RATE_BOUNDS)


@pytest.fixture(scope="module")
def design(model: TSFuzzyModel) -> FuzzyDesign:
    return synthesize(model, theorem=4, disk_q=DISK_Q, disk_r=DISK_R, gain_bound=GAIN_BOUND)


@pytest.fixture(scope="module")
def controller(design: FuzzyDesign) -> FuzzyAttitudeController:
    return FuzzyAttitudeController(design)


# --- model ---------------------------------------------------------------------------


def test_memberships_are_a_convex_combination(model: TSFuzzyModel) -> None:
    rng = np.random.default_rng(1)
    for p, q, r in rng.uniform(-6.0, 6.0, size=(200, 3)):
        h = model.memberships(p, q, r)
        assert h.shape == (8,)
        assert np.all(h >= 0.0)
        assert h.sum() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("rule", range(8))
def test_memberships_one_hot_at_rule_corner(model: TSFuzzyModel, rule: int) -> None:
    p, q, r = model.rule_premises(rule)
    # bit0 -> p, bit1 -> q, bit2 -> r; set bit = Max.
    assert (p > 0, q > 0, r > 0) == (bool(rule & 1), bool(rule & 2), bool(rule & 4))
    np.testing.assert_allclose(model.memberships(p, q, r), np.eye(8)[rule], atol=1e-15)


def test_memberships_clip_premises_into_bounds(model: TSFuzzyModel) -> None:
    np.testing.assert_allclose(model.memberships(10.0, -10.0, 5.0), np.eye(8)[0b101])
    np.testing.assert_allclose(model.memberships(4.0, 0.0, 0.0), model.memberships(3.0, 0.0, 0.0))
    # p at 3/4 of its range: M^2 = 0.75 on the p=Max rules, q and r at mid-range.
    h = model.memberships(1.5, 0.0, 0.0)
    np.testing.assert_allclose(h, [0.0625, 0.1875] * 4)


def test_vertices_match_hand_computation(model: TSFuzzyModel) -> None:
    a_mat, b_mat = model.vertices()
    assert a_mat.shape == (8, 6, 6) and b_mat.shape == (8, 6, 3)
    # Rule 5 = 0b101: p = +3, q = -3, r = +2.
    expected = np.zeros((6, 6))
    expected[0:3, 3:6] = np.eye(3)
    expected[3, 5] = (0.012 - 0.021) / 0.011 * -3.0  # +27/11: phi_ddot = (.. q) r
    expected[4, 5] = (0.021 - 0.011) / 0.012 * 3.0  # +2.5: theta_ddot = (.. p) r
    expected[5, 4] = (0.011 - 0.012) / 0.021 * 3.0  # -1/7: psi_ddot = (.. p) q, q column
    assert expected[3, 5] == pytest.approx(27 / 11)
    assert expected[5, 4] == pytest.approx(-1 / 7)
    np.testing.assert_allclose(a_mat[5], expected, rtol=1e-12)
    b_expected = np.zeros((6, 3))
    b_expected[3:, :] = np.diag([1 / 0.011, 1 / 0.012, 1 / 0.021])
    for i in range(8):
        np.testing.assert_allclose(b_mat[i], b_expected)
        # r does not enter A: rules i and i^4 share their vertex system.
        np.testing.assert_array_equal(a_mat[i], a_mat[i ^ 4])


def test_model_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError, match="inertia"):
        TSFuzzyModel.from_inertia(inertia_kgm2=(0.011, -0.012, 0.021), rate_bounds_radps=RATE_BOUNDS)
    with pytest.raises(ValueError, match="rate_bounds"):
        TSFuzzyModel.from_inertia(inertia_kgm2=INERTIA, rate_bounds_radps=(3.0, 3.0))


# --- synthesis -----------------------------------------------------------------------


def test_default_design_is_verified(design: FuzzyDesign) -> None:
    assert design.status == "optimal" and design.theorem == 4 and design.solver == "CLARABEL"
    assert design.gains.shape == (8, 3, 6) and design.vertex_poles.shape == (8, 6)
    assert design.lambda_min_Q >= 1.0 - 1e-6
    assert design.min_lmi_margin >= 0.5e-3
    assert np.all(np.abs(design.vertex_poles + DISK_Q) < DISK_R)
    assert design.max_pole_distance < DISK_R
    # Minimum damping the disk guarantees: cos(asin(r / q)).
    zeta = -design.vertex_poles.real / np.abs(design.vertex_poles)
    assert zeta.min() >= math.cos(math.asin(DISK_R / DISK_Q)) - 1e-9
    # Independent re-check, and the gain bound actually used (||K|| <= ||Y|| <= kappa).
    again = verify_design(
        design.model, theorem=4, Q=design.Q, gains=design.gains, disk_q=DISK_Q, disk_r=DISK_R,
        gain_bound=GAIN_BOUND, margin=1e-3,
    )
    assert again.min_lmi_margin == pytest.approx(design.min_lmi_margin)
    assert again.lmis_checked == 8 + 28 + 8  # eq. 17 vertices and pairs i<j, eq. 19 vertices
    # The minimised design is the smallest gain set for the disk (measured 1.19): twice the
    # gains, or a design that ignores the gain objective, fails this.
    k_norms = [float(np.linalg.norm(k, 2)) for k in design.gains]
    assert 0.8 <= max(k_norms) <= 1.5
    # The Schur form's certificate, checked independently: K_i Q K_i^T <= kappa I with
    # kappa <= GAIN_BOUND^2 implies ||K_i||^2 <= GAIN_BOUND^2 since Q >= I.
    for k in design.gains:
        assert np.linalg.eigvalsh(k @ design.Q @ k.T)[-1] <= GAIN_BOUND**2 * (1 + 1e-6)


def test_gain_bound_bounds_the_gains_not_y(design: FuzzyDesign) -> None:
    common = dict(theorem=4, disk_q=DISK_Q, disk_r=DISK_R, margin=1e-3)
    k_max = max(float(np.linalg.norm(k, 2)) for k in design.gains)
    y_max = max(float(np.linalg.norm(k @ design.Q, 2)) for k in design.gains)
    assert y_max > 10.0 * k_max  # Q's spread: a bound on Y_i = K_i Q is not one on K_i
    # A bound just above the gains passes although ||Y_i|| is far above it ...
    verify_design(design.model, Q=design.Q, gains=design.gains, gain_bound=1.01 * k_max, **common)
    # ... and one just below them fails, naming the gains.
    with pytest.raises(InfeasibleDesign, match=r"^verification: gain bound vertex 0 \|\|K_i\|\| "):
        verify_design(design.model, Q=design.Q, gains=design.gains, gain_bound=0.99 * k_max, **common)


def test_gain_bound_below_the_schur_minimum_is_infeasible(model: TSFuzzyModel) -> None:
    # sqrt(kappa) cannot go below ~2.53 for this disk: a bound of 2 has no solution.
    with pytest.raises(InfeasibleDesign) as info:
        synthesize(model, disk_q=DISK_Q, disk_r=DISK_R, gain_bound=2.0)
    assert info.value.condition == "gain bound" and info.value.status == "infeasible"
    assert "sqrt(kappa) = 2.5" in str(info.value)


def test_verification_needs_q_at_least_identity(design: FuzzyDesign) -> None:
    # Q scaled by 0.9 still satisfies the homogeneous stability LMIs (margin 0.9e-3 >
    # 0.5e-3), but not the normalisation Q >= I the gain bound relies on.
    common = dict(theorem=4, disk_q=DISK_Q, disk_r=DISK_R, gain_bound=GAIN_BOUND, margin=1e-3)
    with pytest.raises(InfeasibleDesign, match=r"lambda_min\(Q\) \+0\.9\d* < 1 - 1e-06"):
        verify_design(design.model, Q=0.9 * design.Q, gains=design.gains, **common)


def test_gains_document_round_trips(design: FuzzyDesign) -> None:
    doc = json.loads(json.dumps(gains_document(design)))
    assert set(doc) == {
        "schema", "feasible", "theorem", "solver", "solve_s", "min_lmi_margin", "lambda_min_Q",
        "disk", "max_pole_distance", "gains", "vertex_poles",
    }
    assert doc["schema"] == "tandem.gains.v1" and doc["feasible"] is True and doc["theorem"] == 4
    assert doc["disk"] == {"q": DISK_Q, "r": DISK_R}
    np.testing.assert_array_equal(np.array(doc["gains"]), design.gains)
    poles = np.array(doc["vertex_poles"])
    assert poles.shape == (8, 6, 2)
    np.testing.assert_array_equal(poles[..., 0] + 1j * poles[..., 1], design.vertex_poles)


def test_infeasible_disk_raises_quickly(model: TSFuzzyModel) -> None:
    start = time.perf_counter()
    with pytest.raises(InfeasibleDesign) as info:
        synthesize(model, disk_q=1000.0, disk_r=1.0, gain_bound=GAIN_BOUND)
    assert time.perf_counter() - start < 2.0  # "not 60 s", not a benchmark
    assert info.value.condition == "Theorem 4 (eq. 20)"
    assert info.value.status != "optimal"
    assert "q=1000, r=1, gain bound 4" in str(info.value)


def test_optimal_inaccurate_is_a_failure(model: TSFuzzyModel) -> None:
    # The real solve runs (so a usable solution exists); only the reported status lies.
    with mock.patch.object(
        cp.Problem, "status", new_callable=mock.PropertyMock, return_value="optimal_inaccurate"
    ):
        with pytest.raises(InfeasibleDesign) as info:
            synthesize(model, disk_q=DISK_Q, disk_r=DISK_R, gain_bound=GAIN_BOUND)
    assert info.value.status == "optimal_inaccurate"
    assert "solver status 'optimal_inaccurate'" in str(info.value)


def test_verification_rejects_a_wrong_solution(design: FuzzyDesign) -> None:
    common = dict(theorem=4, disk_q=DISK_Q, disk_r=DISK_R, gain_bound=GAIN_BOUND, margin=1e-3)
    # Flipped gains: unstable vertex loops.
    with pytest.raises(InfeasibleDesign) as info:
        verify_design(design.model, Q=design.Q, gains=-design.gains, **common)
    assert info.value.condition == "closed-loop poles vertex 0"
    assert info.value.status == "verification_failed"
    # 5 % more gain on one vertex: its poles stay in the disk, but Q no longer certifies it.
    nudged = design.gains.copy()
    nudged[3] *= 1.05
    with pytest.raises(InfeasibleDesign, match=r"^verification: LMI eq\. 19 vertex 3 max eigenvalue"):
        verify_design(design.model, Q=design.Q, gains=nudged, **common)
    # The right gains against a disk they were not designed for.
    with pytest.raises(InfeasibleDesign, match=r"closed-loop poles vertex \d \|s \+ q\| = [\d.]+ >= r = 4"):
        verify_design(design.model, Q=design.Q, gains=design.gains, **(common | dict(disk_r=4.0)))
    # Theorem 2 asks only for the open left half plane.
    with pytest.raises(InfeasibleDesign, match=r"closed-loop poles vertex 0 max real part \+"):
        verify_design(design.model, Q=design.Q, gains=-design.gains, **(common | dict(theorem=2)))
    with pytest.raises(InfeasibleDesign, match=r"lambda_min\(Q\)"):
        verify_design(design.model, Q=-design.Q, gains=design.gains, **common)
    with pytest.raises(InfeasibleDesign, match=r"gain bound vertex"):
        verify_design(design.model, Q=design.Q, gains=design.gains, **(common | dict(gain_bound=1.0)))
    # A margin the solution does not have.
    with pytest.raises(InfeasibleDesign, match=r"max eigenvalue .* > -margin/2"):
        verify_design(design.model, Q=design.Q, gains=design.gains, **(common | dict(margin=1.0)))


@pytest.mark.parametrize(("theorem", "n_lmis"), [(2, 8 + 28), (3, 8)])
def test_theorems_2_and_3_give_verified_designs(
    model: TSFuzzyModel, theorem: int, n_lmis: int
) -> None:
    d = synthesize(model, theorem=theorem, disk_q=DISK_Q, disk_r=DISK_R, gain_bound=GAIN_BOUND)
    assert d.theorem == theorem and d.status == "optimal"
    assert np.all(d.vertex_poles.real < 0.0)
    if theorem == 3:
        assert d.max_pole_distance < DISK_R
    check = verify_design(
        model, theorem=theorem, Q=d.Q, gains=d.gains, disk_q=DISK_Q, disk_r=DISK_R,
        gain_bound=GAIN_BOUND, margin=1e-3,
    )
    assert check.lmis_checked == n_lmis


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(theorem=1),
        dict(theorem=5),
        dict(disk_r=0.0),
        dict(disk_r=-1.0),
        dict(disk_q=12.0),  # q == r: the disk touches the imaginary axis
        dict(disk_q=5.0),
        dict(gain_bound=0.0),
        dict(disk_q=math.nan),
    ],
)
def test_bad_arguments_raise_value_error(model: TSFuzzyModel, kwargs: dict) -> None:
    args = dict(theorem=4, disk_q=DISK_Q, disk_r=DISK_R, gain_bound=GAIN_BOUND) | kwargs
    with pytest.raises(ValueError):
        synthesize(model, **args)


# --- PDC law -------------------------------------------------------------------------


def test_zero_error_gives_zero_torque(controller: FuzzyAttitudeController) -> None:
    assert controller.update((0.1, -0.2, 1.0), (0.0, 0.0, 0.4), (0.1, -0.2, 1.0), 0.4) == (0.0, 0.0, 0.0)


def test_positive_roll_error_gives_negative_roll_torque(controller: FuzzyAttitudeController) -> None:
    tau = controller.update((0.1, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert tau[0] < 0.0
    assert abs(tau[1]) < 0.1 * abs(tau[0]) and abs(tau[2]) < 0.1 * abs(tau[0])


def test_yaw_error_is_wrapped(controller: FuzzyAttitudeController) -> None:
    zero = (0.0, 0.0, 0.0)
    wrapped = controller.update((0.0, 0.0, 3.1), zero, (0.0, 0.0, -3.1))
    direct = controller.update((0.0, 0.0, 6.2 - 2 * math.pi), zero, zero)
    assert wrapped == pytest.approx(direct, abs=1e-12)
    assert abs(wrapped[2]) < 0.2  # about 0.08 rad of error, not 6.2
    assert controller.update((0.0, 0.0, 20 * math.pi + 0.1), zero, zero) == pytest.approx(
        controller.update((0.0, 0.0, 0.1), zero, zero), abs=1e-9
    )
    # (-pi, pi]: an error of exactly -pi is taken as +pi.
    assert controller.update((0.0, 0.0, 0.0), zero, (0.0, 0.0, math.pi)) == controller.update(
        (0.0, 0.0, math.pi), zero, zero
    )


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("slot", range(10))
def test_non_finite_input_gives_zero_torque(
    controller: FuzzyAttitudeController, bad: float, slot: int
) -> None:
    values = [0.1, -0.1, 0.3, 0.2, -0.2, 0.1, 0.0, 0.0, 0.0, 0.0]
    values[slot] = bad
    v = values
    assert controller.update((v[0], v[1], v[2]), (v[3], v[4], v[5]), (v[6], v[7], v[8]), v[9]) == (
        0.0, 0.0, 0.0,
    )


def test_update_matches_eq_13(design: FuzzyDesign, controller: FuzzyAttitudeController) -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        rpy, rates, ref = rng.uniform(-1.5, 1.5, 3), rng.uniform(-4.0, 4.0, 3), rng.uniform(-1.5, 1.5, 3)
        yaw_rate_ref = float(rng.uniform(-1.0, 1.0))
        x = np.r_[rpy - ref, rates - [0.0, 0.0, yaw_rate_ref]]
        h = design.model.memberships(*rates)
        expected = np.einsum("i,ijk,k->j", h, design.gains, x)
        got = controller.update(tuple(rpy), tuple(rates), tuple(ref), yaw_rate_ref)
        np.testing.assert_allclose(got, expected, atol=1e-12)
    # A gain set that depends on all three premises takes the general path.
    perturbed = dataclasses.replace(design, gains=design.gains + rng.normal(0.0, 1e-2, (8, 3, 6)))
    general = FuzzyAttitudeController(perturbed)
    rates = (1.0, -2.0, 1.5)
    x = np.array([0.1, -0.05, 0.2, *rates])
    expected = np.einsum("i,ijk,k->j", design.model.memberships(*rates), perturbed.gains, x)
    np.testing.assert_allclose(general.update((0.1, -0.05, 0.2), rates, (0.0, 0.0, 0.0)), expected)


def _simulate(
    controller: FuzzyAttitudeController,
    *,
    inertia_kgm2: tuple[float, float, float],
    rpy_ref_rad: tuple[float, float, float],
    duration_s: float = 1.2,
    dt_s: float = 0.002,
    lag_s: float = 0.02,
) -> np.ndarray:
    """Euler's equations (eq. 6 in body rates) with exact ZYX kinematics and a first-order
    torque lag; the controller runs at 1/dt_s with zero-order hold, RK4 in between."""
    jx, jy, jz = inertia_kgm2

    def deriv(s: list[float], u: tuple[float, float, float]) -> list[float]:
        phi, theta, _psi, p, q, r, tx, ty, tz = s
        sf, cf, ct, tt = math.sin(phi), math.cos(phi), math.cos(theta), math.tan(theta)
        return [
            p + (sf * q + cf * r) * tt,
            cf * q - sf * r,
            (sf * q + cf * r) / ct,
            ((jy - jz) * q * r + tx) / jx,
            ((jz - jx) * p * r + ty) / jy,
            ((jx - jy) * p * q + tz) / jz,
            (u[0] - tx) / lag_s,
            (u[1] - ty) / lag_s,
            (u[2] - tz) / lag_s,
        ]

    s = [0.0] * 9
    angles = []
    for _ in range(round(duration_s / dt_s)):
        u = controller.update((s[0], s[1], s[2]), (s[3], s[4], s[5]), rpy_ref_rad)
        k1 = deriv(s, u)
        k2 = deriv([a + 0.5 * dt_s * b for a, b in zip(s, k1)], u)
        k3 = deriv([a + 0.5 * dt_s * b for a, b in zip(s, k2)], u)
        k4 = deriv([a + dt_s * b for a, b in zip(s, k3)], u)
        s = [a + dt_s / 6 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(s, k1, k2, k3, k4)]
        angles.append(s[:3])
    return np.array(angles)


@pytest.mark.parametrize("scale", [(0.8, 0.8, 0.8), (1.2, 1.2, 1.2), (0.8, 1.2, 1.2)])
@pytest.mark.parametrize(("axis", "step_rad"), [(0, 0.2), (2, 0.5)])
def test_step_settles_with_lag_and_inertia_mismatch(
    controller: FuzzyAttitudeController, scale: tuple[float, float, float], axis: int, step_rad: float
) -> None:
    ref = [0.0, 0.0, 0.0]
    ref[axis] = step_rad
    dt_s = 0.002
    angles = _simulate(
        controller, inertia_kgm2=tuple(j * s for j, s in zip(INERTIA, scale)), rpy_ref_rad=tuple(ref),
        dt_s=dt_s,
    )
    y = angles[:, axis]
    assert y.max() <= 1.2 * step_rad
    outside = np.nonzero(np.abs(y - step_rad) > 0.05 * step_rad)[0]
    assert (outside[-1] + 1) * dt_s < 1.0  # within 5 % for good before 1 s
    others = np.delete(angles, axis, axis=1)
    assert np.abs(others).max() < 0.05 * step_rad


# --- the single-gain baseline -----------------------------------------------------------


@pytest.fixture(scope="module")
def single(model: TSFuzzyModel) -> FuzzyDesign:
    return synthesize_single(model, theorem=4, disk_q=DISK_Q, disk_r=DISK_R, gain_bound=GAIN_BOUND)


def test_single_design_is_one_gain_verified_at_the_centre(model: TSFuzzyModel, single: FuzzyDesign) -> None:
    assert single.design == "single" and single.status == "optimal"
    assert all(np.array_equal(single.gains[i], single.gains[0]) for i in range(8))
    # The centre system (no rate coupling) closed with K: poles inside the disk, by the LMI.
    a0, b0 = model.system_at(0.0, 0.0, 0.0)
    assert np.all(a0[3:6, 3:6] == 0.0)
    centre_poles = np.linalg.eigvals(a0 + b0 @ single.gains[0])
    assert np.max(np.abs(centre_poles + DISK_Q)) < DISK_R
    # The reported vertex poles are the true corners' (A_i + B K), which the centre-only
    # design does not certify: they differ from the centre's where the coupling enters.
    a_all, b_all = model.vertices()
    for i in range(8):
        expect = np.sort_complex(np.linalg.eigvals(a_all[i] + b_all[i] @ single.gains[0]))
        assert np.allclose(np.sort_complex(single.vertex_poles[i]), expect)
    assert single.max_pole_distance > np.max(np.abs(centre_poles + DISK_Q))


def test_single_controller_ignores_the_rates(single: FuzzyDesign, controller: FuzzyAttitudeController) -> None:
    """u = K x whatever the premises; the fuzzy law's gain does change with them (eq. 13)."""
    flat = FuzzyAttitudeController(single)
    err, ref = (0.1, -0.05, 0.2), (0.0, 0.0, 0.0)
    k = single.gains[0]
    for rates in [(0.0, 0.0, 0.0), (2.9, -2.9, 1.9), (-3.0, 3.0, -2.0)]:
        x = np.array([*err, *rates])
        assert flat.update(err, rates, ref) == pytest.approx(tuple(k @ x), abs=1e-12)
    # The fuzzy law at two rate corners is two different gains on the same error.
    a = np.array(controller.update(err, (0.0, 0.0, 0.0), ref))
    b = np.array(controller.update(err, (2.9, -2.9, 0.0), ref)) - np.array(
        controller.update((0.0, 0.0, 0.0), (2.9, -2.9, 0.0), ref))
    assert np.max(np.abs(a - b)) > 1e-3


def test_design_for_follows_the_config() -> None:
    from gcs.config import load_config

    cfg = load_config()
    assert cfg.uav.attitude.design == "fuzzy" and design_for(cfg).design == "fuzzy"
    import msgspec

    single_cfg = msgspec.structs.replace(
        cfg, uav=msgspec.structs.replace(cfg.uav, attitude=msgspec.structs.replace(cfg.uav.attitude, design="single"))
    )
    d = design_for(single_cfg)
    assert d.design == "single" and np.array_equal(d.gains[0], d.gains[7])
    assert not np.array_equal(design_for(cfg).gains[0], design_for(cfg).gains[7])
