"""LMI synthesis of the PDC gains and its independent check (Li & Zhu 2022, eq. 17-20).

:func:`synthesize` -- PDC gains ``K_i = Y_i Q^-1`` from the LMIs of Theorem 2 (eq. 17,
quadratic stability), Theorem 3 (eq. 19, poles in the disk of eq. 18) or Theorem 4
(eq. 20, both), solved with cvxpy + Clarabel; :func:`synthesize_single`, the one-gain
baseline from the same LMIs at the centre of the premise box; :func:`verify_design`,
which re-checks any (Q, K_i) against the theorem with numpy alone, independently of the
solver; :class:`FuzzyDesign`, the verified result, and :func:`gains_document`, its
``tandem.gains.v1`` JSON form.

Apart from the T-S model (:mod:`gcs.core.control.fuzzy_model`) and the PDC law
(:mod:`gcs.core.control.fuzzy_pdc`) because it runs offline, once per airframe (about a
second of cvxpy + Clarabel, imported lazily so the simulated autopilot that only flies
the gains never pays for it), while the law runs every attitude tick.
``gcs.core.control.fuzzy`` re-exports it.

Pure core: no sockets, threads, files or clocks (``time.perf_counter`` only measures how
long a synthesis took). Rule indices are 0-based everywhere, including error messages.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
import warnings

import numpy as np

from gcs.core.control.fuzzy_model import N_INPUTS, N_RULES, N_STATES, TSFuzzyModel

__all__ = [
    "FuzzyDesign",
    "InfeasibleDesign",
    "Verification",
    "gains_document",
    "synthesize",
    "synthesize_single",
    "verify_design",
]

_EQ_OF_THEOREM = {2: "17", 3: "19", 4: "20"}
_Q_TOL = 1e-6
"""Slack on lambda_min(Q) >= 1, for the solver tolerance."""
# Clarabel's default 1e-8 gap/feasibility tolerances stall one step short on some disks
# ("AlmostSolved" at a 1.3e-8 relative gap: Q spans 1..~1e3 in the Schur gain-bound
# block); 1e-7 is still far inside the margin/2 that verify_design checks with numpy.
_CLARABEL_TOL = {"tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7, "tol_feas": 1e-7}


class InfeasibleDesign(Exception):
    """No verified gain set: the solver failed or its answer did not pass verification.

    ``condition`` names what failed (e.g. ``"Theorem 4 (eq. 20)"`` or
    ``"LMI eq. 19 vertex 3"``); ``status`` is the solver's status, or
    ``"verification_failed"`` when the solver's answer did not check out.
    """

    def __init__(self, message: str, *, condition: str, status: str) -> None:
        super().__init__(message)
        self.condition = condition
        self.status = status


@dataclasses.dataclass(frozen=True)
class Verification:
    """What :func:`verify_design` measured on a candidate (Q, K_i)."""

    min_lmi_margin: float
    """min over the theorem's LMIs of -(max eigenvalue)."""
    lambda_min_Q: float
    vertex_poles: np.ndarray
    """(8, 6) complex closed-loop poles of A_i + B_i K_i, sorted by real part."""
    max_pole_distance: float
    """max over vertices and poles of |s + disk_q|."""
    lmis_checked: int
    """How many LMI matrices were evaluated (Theorem 4: 8 + 28 + 8 = 44)."""


@dataclasses.dataclass(frozen=True, eq=False)
class FuzzyDesign:
    """A verified PDC gain set (eq. 13) with the numbers that certify it."""

    model: TSFuzzyModel
    theorem: int
    gains: np.ndarray
    """(8, 3, 6) K_i, torque N m per unit of state error; u = sum h_i K_i x."""
    Q: np.ndarray
    """(6, 6) common Lyapunov matrix (Q = P^-1), normalised Q >= I."""
    solver: str
    status: str
    solve_s: float
    """Wall time of the whole synthesize() call, cvxpy compile included, s."""
    min_lmi_margin: float
    lambda_min_Q: float
    disk_q: float
    disk_r: float
    gain_bound: float
    vertex_poles: np.ndarray
    """(8, 6) complex closed-loop poles of A_i + B_i K_i."""
    max_pole_distance: float
    """max over vertices and poles of |s + disk_q|; < disk_r for Theorems 3 and 4."""
    design: str = "fuzzy"
    """``"fuzzy"``: one K_i per rule (eq. 13-20); ``"single"``: the baseline, one gain from
    the centre vertex alone (:func:`synthesize_single`), the same K at every rule."""


def _lmi_blocks(
    a_mat: np.ndarray, b_mat: np.ndarray, q_mat: np.ndarray, y_mat: np.ndarray, *, theorem: int,
    disk_q: float, disk_r: float,
) -> list[tuple[str, np.ndarray]]:
    """Every LMI matrix of the theorem at a numeric (Q, Y_i), each labelled for messages."""
    n = a_mat.shape[0]
    s = [a_mat[i] @ q_mat + b_mat[i] @ y_mat[i] for i in range(n)]
    out: list[tuple[str, np.ndarray]] = []
    if theorem in (2, 4):
        for i in range(n):
            out.append((f"LMI eq. 17 vertex {i}", s[i] + s[i].T))
        for i, j in itertools.combinations(range(n), 2):
            g = a_mat[i] @ q_mat + b_mat[i] @ y_mat[j] + a_mat[j] @ q_mat + b_mat[j] @ y_mat[i]
            out.append((f"LMI eq. 17 pair ({i}, {j})", g + g.T))
    if theorem in (3, 4):
        for i in range(n):
            off = disk_q * q_mat + s[i]
            out.append(
                (f"LMI eq. 19 vertex {i}", np.block([[-disk_r * q_mat, off.T], [off, -disk_r * q_mat]]))
            )
    return out


def verify_design(
    model: TSFuzzyModel,
    *,
    theorem: int,
    Q: np.ndarray,
    gains: np.ndarray,
    disk_q: float,
    disk_r: float,
    gain_bound: float,
    margin: float,
    vertices: tuple[np.ndarray, np.ndarray] | None = None,
) -> Verification:
    """Check a candidate (Q, K_i) against the theorem with numpy alone; raise if it fails.

    With ``Y_i = K_i Q``: every LMI of the theorem (eq. 17 vertices and pairs i<j, eq. 19
    vertices, or both for eq. 20) must have max eigenvalue <= -margin/2;
    ``lambda_min(Q) >= 1 - 1e-6`` (the normalisation); every ``||K_i||_2 <= gain_bound``
    (to solver tolerance, on the gains themselves); and every vertex closed loop
    ``A_i + B_i K_i`` must have its poles strictly inside the disk ``|s + q| < r``
    (Theorems 3, 4) or in the open left half plane (Theorem 2).

    With one B for all rules (as in this model) each eq. 17 pair LMI is the sum of two
    vertex LMIs, so it cannot fail alone; it is checked all the same, as the theorem
    states it. Raises :class:`InfeasibleDesign` naming the first condition that fails.
    ``vertices`` (A: (8, 6, 6), B: (8, 6, 3)) replaces the model's vertex systems (the
    single-gain baseline checks its centre system in every slot).
    """
    q_mat = 0.5 * (np.asarray(Q, dtype=float) + np.asarray(Q, dtype=float).T)
    k_mat = np.asarray(gains, dtype=float)
    if q_mat.shape != (N_STATES, N_STATES) or k_mat.shape != (N_RULES, N_INPUTS, N_STATES):
        raise ValueError(f"Q must be (6, 6) and gains (8, 3, 6), got {q_mat.shape}, {k_mat.shape}")

    def fail(condition: str, detail: str) -> InfeasibleDesign:
        return InfeasibleDesign(
            f"verification: {condition} {detail}", condition=condition, status="verification_failed"
        )

    if not (np.all(np.isfinite(q_mat)) and np.all(np.isfinite(k_mat))):
        raise fail("finite solution", "Q or gains contain NaN/inf")
    lambda_min_q = float(np.linalg.eigvalsh(q_mat)[0])
    # Q >= I is the normalisation the gain bound's Schur form relies on; to solver tolerance.
    if not lambda_min_q >= 1.0 - _Q_TOL:
        raise fail("lambda_min(Q)", f"{lambda_min_q:+.6g} < 1 - {_Q_TOL:g}")

    a_mat, b_mat = model.vertices() if vertices is None else vertices
    # Poles before LMIs: a passing eq. 19 LMI implies them, so checked after it they could
    # never fail; checked first they give the plainer message for a wrong gain set.
    poles = np.empty((N_RULES, N_STATES), dtype=complex)
    for i in range(N_RULES):
        poles[i] = eig = _sorted_poles(a_mat[i], b_mat[i], k_mat[i])
        if theorem == 2:
            worst = float(np.max(eig.real))
            if not worst < 0.0:
                raise fail(f"closed-loop poles vertex {i}", f"max real part {worst:+.3g} >= 0")
        else:
            dist = float(np.max(np.abs(eig + disk_q)))
            if not dist < disk_r:
                raise fail(f"closed-loop poles vertex {i}", f"|s + q| = {dist:.6g} >= r = {disk_r:g}")

    y_mat = k_mat @ q_mat
    min_margin = math.inf
    blocks = _lmi_blocks(a_mat, b_mat, q_mat, y_mat, theorem=theorem, disk_q=disk_q, disk_r=disk_r)
    for label, lmi in blocks:
        top = float(np.linalg.eigvalsh(0.5 * (lmi + lmi.T))[-1])
        if top > -0.5 * margin:
            raise fail(label, f"max eigenvalue {top:+.3g} > -margin/2 ({-0.5 * margin:.3g})")
        min_margin = min(min_margin, -top)

    # The gains themselves, not Y_i = K_i Q: ||K_i|| is what the actuators see. A relative
    # slack covers solver tolerance.
    for i in range(N_RULES):
        k_norm = float(np.linalg.norm(k_mat[i], 2))
        if k_norm > gain_bound * (1.0 + 1e-6) + 1e-9:
            raise fail(f"gain bound vertex {i}", f"||K_i|| {k_norm:.6g} > {gain_bound:g}")

    return Verification(
        min_lmi_margin=float(min_margin),
        lambda_min_Q=lambda_min_q,
        vertex_poles=poles,
        max_pole_distance=float(np.max(np.abs(poles + disk_q))),
        lmis_checked=len(blocks),
    )


def _sorted_poles(a_mat: np.ndarray, b_mat: np.ndarray, k_mat: np.ndarray) -> np.ndarray:
    """Closed-loop poles of ``A + B K``, sorted by real part, then imaginary part."""
    eig = np.linalg.eigvals(a_mat + b_mat @ k_mat)
    return eig[np.lexsort((eig.imag, eig.real))]


def _rule_classes(a_mat: np.ndarray, b_mat: np.ndarray) -> list[int]:
    """Representative rule of each rule's class of identical vertex systems (A_i, B_i)."""
    rep: list[int] = []
    for i in range(a_mat.shape[0]):
        for k in sorted(set(rep)):
            if np.array_equal(a_mat[i], a_mat[k]) and np.array_equal(b_mat[i], b_mat[k]):
                rep.append(k)
                break
        else:
            rep.append(i)
    return rep


def synthesize(
    model: TSFuzzyModel,
    *,
    theorem: int = 4,
    disk_q: float,
    disk_r: float,
    gain_bound: float,
    margin: float = 1e-3,
    solver: str = "CLARABEL",
) -> FuzzyDesign:
    """PDC gains K_i = Y_i Q^-1 from Theorem 2 (eq. 17), 3 (eq. 19) or 4 (eq. 20).

    Strictness is imposed as ``LMI <= -margin I``. The LMIs are homogeneous in (Q, Y_i),
    so ``Q >= I`` fixes the scale. ``[[Q, Y_i^T], [Y_i, kappa I]] >= 0`` is, by the Schur
    complement, ``K_i Q K_i^T <= kappa I``, so with ``Q >= I`` it gives
    ``||K_i||_2^2 <= kappa``. kappa is minimised (the smallest gains that meet the design)
    and the minimum must satisfy ``kappa <= gain_bound**2``, so ``gain_bound`` bounds
    ``||K_i||_2`` (N m per rad). The bound is checked on the minimum rather than posed as
    a constraint: the two are equivalent, and a loose ``kappa <= gain_bound**2`` (e.g.
    9e4 against a minimum of ~84) left Clarabel at "optimal_inaccurate". (Bounding ``||Y_i||`` instead, as an earlier version did, bounds ``K_i Q``:
    with the spread of Q that bound was ~50 times the gains and constrained nothing.) The disk is
    centred at (-disk_q, 0) with radius disk_r (eq. 18); Theorem 2 does not use it but the
    poles are still reported against it. Theorem 2 alone asks only for stability, so
    smallest gains leave its poles just left of the imaginary axis: use 3 or 4 to fly.

    Rules with identical vertex systems (here ``i`` and ``i ^ 4``, since ``r`` does not
    enter A) get one shared Y: the problem is invariant under swapping such rules and
    convex, so averaging any solution over the swap is again a solution with the same
    kappa -- nothing is lost, and the solve is about half as large. The shared-Y cross
    terms within a class equal twice a vertex LMI and are dropped. The result is then
    checked against the full 8-rule LMI set by :func:`verify_design`.

    Any solver status other than "optimal" (including "optimal_inaccurate") and any
    failed verification raises :class:`InfeasibleDesign`; bad arguments raise ValueError.
    """
    t_start = _start_clock()
    disk_q, disk_r, gain_bound, margin = _checked_design_args(theorem, disk_q, disk_r, gain_bound, margin)
    a_all, b_all = model.vertices()
    rep = _rule_classes(a_all, b_all)
    classes = sorted(set(rep))
    return _synthesized(
        model, a_all[classes], b_all[classes], [classes.index(c) for c in rep], design="fuzzy",
        t_start=t_start, theorem=theorem, disk_q=disk_q, disk_r=disk_r, gain_bound=gain_bound,
        margin=margin, solver=solver,
    )


def _start_clock() -> float:
    # Deferred so that importing the controller (e.g. in the simulated autopilot) does not
    # pay for cvxpy; the clock starts after it, as importing a library is not a solve.
    import cvxpy  # noqa: F401

    return time.perf_counter()


def _checked_design_args(
    theorem: int, disk_q: float, disk_r: float, gain_bound: float, margin: float
) -> tuple[float, float, float, float]:
    if theorem not in _EQ_OF_THEOREM:
        raise ValueError(f"theorem must be 2, 3 or 4, got {theorem!r}")
    disk_q, disk_r, gain_bound, margin = (float(v) for v in (disk_q, disk_r, gain_bound, margin))
    if not (math.isfinite(disk_r) and disk_r > 0.0):
        raise ValueError(f"disk_r must be finite and > 0, got {disk_r}")
    if not (math.isfinite(disk_q) and disk_q > disk_r):
        raise ValueError(
            f"disk_q must exceed disk_r so the disk lies in the left half plane, got q={disk_q}, r={disk_r}"
        )
    if not (math.isfinite(gain_bound) and gain_bound > 0.0):
        raise ValueError(f"gain_bound must be finite and > 0, got {gain_bound}")
    if not (math.isfinite(margin) and margin > 0.0):
        raise ValueError(f"margin must be finite and > 0, got {margin}")
    return disk_q, disk_r, gain_bound, margin


def _solve_lmis(
    a_c: np.ndarray, b_c: np.ndarray, *, theorem: int, disk_q: float, disk_r: float, gain_bound: float,
    margin: float, solver: str,
) -> tuple[np.ndarray, list[np.ndarray], str]:
    """(Q, [K_c], status) of the theorem's LMIs over the vertex systems ``a_c, b_c`` (one Y
    per vertex), kappa minimised; raises :class:`InfeasibleDesign` (see :func:`synthesize`)."""
    import cvxpy as cp

    n = a_c.shape[0]
    q_var = cp.Variable((N_STATES, N_STATES), symmetric=True)
    y_var = [cp.Variable((N_INPUTS, N_STATES)) for _ in range(n)]
    kappa = cp.Variable()
    eye6, eye3 = np.eye(N_STATES), np.eye(N_INPUTS)
    s = [a_c[i] @ q_var + b_c[i] @ y_var[i] for i in range(n)]
    cons = [q_var >> eye6]
    if theorem in (2, 4):
        cons += [s[i] + s[i].T << -margin * eye6 for i in range(n)]
        for i, j in itertools.combinations(range(n), 2):
            g = a_c[i] @ q_var + b_c[i] @ y_var[j] + a_c[j] @ q_var + b_c[j] @ y_var[i]
            cons.append(g + g.T << -margin * eye6)
    if theorem in (3, 4):
        for i in range(n):
            off = disk_q * q_var + s[i]
            cons.append(
                cp.bmat([[-disk_r * q_var, off.T], [off, -disk_r * q_var]])
                << -margin * np.eye(2 * N_STATES)
            )
    # [[Q, Y_i^T], [Y_i, kappa I]] >= 0  <=>  K_i Q K_i^T <= kappa I (Schur complement),
    # and with Q >= I that gives ||K_i||^2 <= kappa: the bound is on the gains themselves.
    for i in range(n):
        cons.append(cp.bmat([[q_var, y_var[i].T], [y_var[i], kappa * eye3]]) >> 0)
    problem = cp.Problem(cp.Minimize(kappa), cons)

    eq = _EQ_OF_THEOREM[theorem]
    setting = f"disk q={disk_q:g}, r={disk_r:g}, gain bound {gain_bound:g}"
    # Chordal decomposition only splits these small dense cones into more cones: off, the
    # same answer comes ~40 % sooner.
    options = (
        {"chordal_decomposition_enable": False, **_CLARABEL_TOL} if solver.upper() == "CLARABEL" else {}
    )
    try:
        # cvxpy warns "Solution may be inaccurate" for optimal_inaccurate; that status is
        # a failure here and is reported as one, so the warning would only be noise.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=solver, **options)
        status = str(problem.status)
    except (cp.error.SolverError, ValueError, ArithmeticError) as exc:
        # Clarabel ends a clearly infeasible design (e.g. a disk far beyond the gain bound)
        # with NumericalError more often than with a certificate; cvxpy raises for that.
        raise InfeasibleDesign(
            f"Theorem {theorem} (eq. {eq}): solver status 'solver_error' for {setting} "
            f"({solver} stopped with neither a solution nor an infeasibility certificate)",
            condition=f"Theorem {theorem} (eq. {eq})",
            status="solver_error",
        ) from exc
    if status != cp.OPTIMAL or q_var.value is None or any(y.value is None for y in y_var):
        raise InfeasibleDesign(
            f"Theorem {theorem} (eq. {eq}): solver status '{status}' for {setting}",
            condition=f"Theorem {theorem} (eq. {eq})",
            status=status,
        )

    kappa_min = float(kappa.value)  # type: ignore[arg-type]  # solved: not None
    if not kappa_min <= gain_bound**2 * (1.0 + 1e-6):
        raise InfeasibleDesign(
            f"Theorem {theorem} (eq. {eq}): the gain bound needs sqrt(kappa) = "
            f"{math.sqrt(max(kappa_min, 0.0)):.4g} > gain_bound {gain_bound:g} for {setting}",
            condition="gain bound",
            status="infeasible",
        )
    q_val = 0.5 * (q_var.value + q_var.value.T)  # type: ignore[union-attr]
    k_class = [np.linalg.solve(q_val, y.value.T).T for y in y_var]  # type: ignore[union-attr]  # Y Q^-1, Q symmetric
    return q_val, k_class, status


def _synthesized(
    model: TSFuzzyModel, a_c: np.ndarray, b_c: np.ndarray, rule_class: list[int], *, design: str,
    t_start: float, theorem: int, disk_q: float, disk_r: float, gain_bound: float, margin: float,
    solver: str, verify_vertices: tuple[np.ndarray, np.ndarray] | None = None,
) -> FuzzyDesign:
    """What both syntheses do once they have chosen the vertex systems to pose: solve the
    theorem's LMIs over ``(a_c, b_c)``, one gain each (:func:`_solve_lmis`); give rule i
    the gain of system ``rule_class[i]``; check the result with numpy alone
    (:func:`verify_design`, on ``verify_vertices`` if given, else the model's 8 vertices);
    and report the closed loops at the model's 8 true vertices whichever were verified."""
    q_val, k_c, status = _solve_lmis(
        a_c, b_c, theorem=theorem, disk_q=disk_q, disk_r=disk_r, gain_bound=gain_bound,
        margin=margin, solver=solver,
    )
    gains = np.stack([k_c[c] for c in rule_class])
    check = verify_design(
        model, theorem=theorem, Q=q_val, gains=gains, disk_q=disk_q, disk_r=disk_r,
        gain_bound=gain_bound, margin=margin, vertices=verify_vertices,
    )
    if verify_vertices is not None:
        a_all, b_all = model.vertices()
        poles = np.stack([_sorted_poles(a_all[i], b_all[i], gains[i]) for i in range(N_RULES)])
        check = dataclasses.replace(
            check, vertex_poles=poles, max_pole_distance=float(np.max(np.abs(poles + disk_q)))
        )
    for arr in (gains, q_val, check.vertex_poles):
        arr.setflags(write=False)
    return FuzzyDesign(
        model=model,
        theorem=theorem,
        gains=gains,
        Q=q_val,
        solver=solver,
        status=status,
        solve_s=time.perf_counter() - t_start,
        min_lmi_margin=check.min_lmi_margin,
        lambda_min_Q=check.lambda_min_Q,
        disk_q=disk_q,
        disk_r=disk_r,
        gain_bound=gain_bound,
        vertex_poles=check.vertex_poles,
        max_pole_distance=check.max_pole_distance,
        design=design,
    )


def synthesize_single(
    model: TSFuzzyModel,
    *,
    theorem: int = 4,
    disk_q: float,
    disk_r: float,
    gain_bound: float,
    margin: float = 1e-3,
    solver: str = "CLARABEL",
) -> FuzzyDesign:
    """The single-gain baseline: one K from the same LMIs (eq. 17/19/20) posed at the
    centre of the premise box only (p = q = r = 0, where eq. 6's rate couplings vanish),
    used at every rule, so the PDC law (eq. 13) collapses to u = K x whatever the rates.

    The LMIs, the gain bound and the pole disk are verified at the centre vertex, which is
    all this design claims; ``vertex_poles`` / ``max_pole_distance`` are the closed loops
    ``A_i + B_i K`` at the 8 true corners, which nothing guarantees (the fuzzy design's
    reason to exist): ``max_pole_distance`` may exceed ``disk_r``.
    """
    t_start = _start_clock()
    disk_q, disk_r, gain_bound, margin = _checked_design_args(theorem, disk_q, disk_r, gain_bound, margin)
    a0, b0 = model.system_at(0.0, 0.0, 0.0)
    # The centre system at every rule: verify_design's 8-vertex check is the centre's LMIs.
    return _synthesized(
        model, a0[None], b0[None], [0] * N_RULES, design="single", t_start=t_start, theorem=theorem,
        disk_q=disk_q, disk_r=disk_r, gain_bound=gain_bound, margin=margin, solver=solver,
        verify_vertices=(np.stack([a0] * N_RULES), np.stack([b0] * N_RULES)),
    )


def gains_document(design: FuzzyDesign) -> dict:
    """The design as a ``tandem.gains.v1`` JSON object (plain Python types only)."""
    return {
        "schema": "tandem.gains.v1",
        "feasible": True,
        "theorem": int(design.theorem),
        "solver": str(design.solver),
        "solve_s": float(design.solve_s),
        "min_lmi_margin": float(design.min_lmi_margin),
        "lambda_min_Q": float(design.lambda_min_Q),
        "disk": {"q": float(design.disk_q), "r": float(design.disk_r)},
        "max_pole_distance": float(design.max_pole_distance),
        "gains": [[[float(v) for v in row] for row in k] for k in design.gains],
        "vertex_poles": [[[float(s.real), float(s.imag)] for s in vp] for vp in design.vertex_poles],
    }
