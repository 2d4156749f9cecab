"""The LPV MPC: models, LQR oracle, backends, terminal ingredients, closed loop (issue 4)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg

from mpc.controller import Fallback, State, Status
from mpc.lpv.controller import LPVMPC
from mpc.lpv.prediction import PredictionModel, scaled_system
from mpc.lpv.terminal import (
    ParameterBox,
    TerminalSynthesisError,
    synthesize,
    verify,
)
from mpc.models import (
    frenet_rhs,
    kinematic_casadi,
    kinematic_rhs,
    kinematic_rk4,
    lpv_B,
)
from mpc.params import TABLE1, InconsistentParametersError
from mpc.reference.feasibility import check_consistency
from mpc.reference.generators import Segment, from_segments
from testbed.references.scenarios import scenario
from tests.oracles.lpv_qp import OracleLPVMPC, condense
from tests.oracles.lpv_qp import horizon as oracle_horizon

L = TABLE1.wheelbase_m


@pytest.fixture(scope="module")
def paper():
    return scenario("paper").trajectory()


@pytest.fixture(scope="module")
def ingredients():
    return synthesize(TABLE1)


def pose_at(traj, s, e_y=0.0, e_psi=0.0, dv=0.0, d_delta=0.0) -> State:
    r = traj.sample(s)
    psi = float(r.psi_rad)
    return State(float(r.x_m) - e_y * np.sin(psi), float(r.y_m) + e_y * np.cos(psi),
                 psi + e_psi, float(r.v_mps) + dv, L * float(r.kappa_1pm) + d_delta)


# ----------------------------------------------------------------------------- models
def test_casadi_and_numpy_kinematic_models_agree():
    f = kinematic_casadi(L)
    rng = np.random.default_rng(0)
    for _ in range(50):
        x = rng.uniform([-5, -5, -3, 0, -0.7], [5, 5, 3, 2.5, 0.7])
        u = rng.uniform([-1, -3], [1, 3])
        np.testing.assert_allclose(np.array(f(x, u)).ravel(), kinematic_rhs(x, u, L),
                                   rtol=1e-12, atol=1e-12)


def test_frenet_model_agrees_with_the_cartesian_model():
    """Eq. (5) on a circle and eq. (2) integrated from the same start give the same motion."""
    from scipy.integrate import solve_ivp

    R = 2.0
    x0 = np.array([0.0, -R + 0.05, 0.03, 1.0, 0.1])  # 5 cm inside, 0.03 rad off
    u = np.array([0.2, 0.05])
    cart = solve_ivp(lambda t, x: kinematic_rhs(x, u, L), (0, 3), x0, rtol=1e-10, atol=1e-12)
    xe = cart.y[:, -1]
    # Frenet coordinates of the circle x^2 + y^2 = R^2 travelled counter-clockwise from (0, -R).
    fr = solve_ivp(lambda t, q: frenet_rhs(*q, *u, 1.0 / R, L), (0, 3),
                   [0.0, 0.05, 0.03, 1.0, 0.1], rtol=1e-10, atol=1e-12)
    s, e_y, e_psi = fr.y[0, -1], fr.y[1, -1], fr.y[2, -1]
    th = s / R - np.pi / 2
    x_f = np.array([R * np.cos(th), R * np.sin(th)]) + e_y * np.array([-np.cos(th), -np.sin(th)])
    np.testing.assert_allclose(x_f, xe[:2], atol=1e-7)
    assert (e_psi + s / R - xe[2] + np.pi) % (2 * np.pi) - np.pi == pytest.approx(0, abs=1e-7)


def test_lpv_form_matches_eq_11():
    """The model the controller predicts with (mpc.lpv.prediction, Euler as in Table 1), taken
    back to physical units (eq. 13: A = S A_z S^-1, B = S B_z), is eq. (11) as printed."""
    model = PredictionModel(TABLE1)
    mpc = LPVMPC(from_segments([Segment.straight(30.0, 1.0)]), TABLE1, terminal=None,
                 terminal_P=np.eye(4), terminal_set="none")
    assert mpc._model.discretisation == "euler"  # the controller's own model is this one
    a_z, b_z = model.at(1.5, 0.4)
    S = np.diag(TABLE1.scaling)
    a = S @ a_z @ np.linalg.inv(S)
    expected = np.eye(4)
    expected[0, 1], expected[1, 3], expected[1, 2] = 0.15, 0.15 / L, -0.04
    np.testing.assert_allclose(a, expected, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(S @ b_z, [[0, 0], [0, 0], [1, 0], [0, 1]], atol=1e-15)
    np.testing.assert_array_equal(lpv_B(0.1), 0.1 * np.array([[0, 0], [0, 0], [1, 0], [0, 1]]))
    # vectorised over the horizon, each entry the scalar model
    A, B = model.at(np.array([0.5, 1.5]), np.array([0.0, 0.4]))
    np.testing.assert_array_equal(A[1], a_z)
    np.testing.assert_array_equal(B[1], b_z)


@pytest.mark.parametrize("discretisation", ["euler", "zoh"])
def test_condensing_is_the_recursion(discretisation):
    """Eq. (14) stacked: Phi z0 + G U is z_j+1 = A_j z_j + B_j u_j applied N times
    (tolerance: round-off of ten 4x4 products)."""
    rng = np.random.default_rng(1)
    n_h = TABLE1.horizon
    model = PredictionModel(TABLE1.with_(discretisation=discretisation))
    A, B = model.at(rng.uniform(0.5, 2.0, n_h), rng.uniform(-1.0, 1.0, n_h))
    z0, U = rng.normal(size=4), rng.normal(size=2 * n_h)
    z = [z0]
    for j in range(n_h):
        z.append(A[j] @ z[-1] + B[j] @ U[2 * j : 2 * j + 2])
    np.testing.assert_allclose(condense(A, B, z0).states(z0, U), np.array(z), rtol=1e-12,
                               atol=1e-12)


def test_the_compiled_zoh_is_its_oracle():
    """mpc.models.lpv_zoh (the compiled kernel, unscaled and scaled) against the numpy oracle
    (tests/oracles/lpv_qp.lpv_zoh, then eq. 13's scaling) over the envelope and beyond, for a
    scalar rho, a horizon and a broadcast grid: to 1e-15 relative (the same operations in
    the same order: measured identical bits on 2000 random points)."""
    from mpc.models import Scaling, lpv_zoh
    from tests.oracles.lpv_qp import lpv_zoh as zoh_oracle

    rng = np.random.default_rng(3)
    sc = Scaling(TABLE1.scaling)
    for r1, r2 in ((1.3, -0.4), (rng.uniform(0, 3, 50), rng.uniform(-3, 3, 50)),
                   (rng.uniform(0, 3, (7, 1)), rng.uniform(-3, 3, (1, 5)))):
        a_ref, b_ref = zoh_oracle(r1, r2, TABLE1.ts, L)
        a, b = lpv_zoh(r1, r2, TABLE1.ts, L)
        az, bz = lpv_zoh(r1, r2, TABLE1.ts, L, TABLE1.scaling)
        assert a.shape == a_ref.shape and b.shape == b_ref.shape
        for got, want in ((a, a_ref), (b, b_ref), (az, sc.A(a_ref)), (bz, sc.B(b_ref))):
            np.testing.assert_allclose(got, want, rtol=1e-15, atol=1e-15)


def test_the_compiled_euler_model_and_rho2_are_their_oracle():
    """mpc.models.lpv_euler (through PredictionModel, Table 1's Euler) and scheduling_rho2
    (eq. 9 frozen, compiled) against the numpy oracle, scalar, over a horizon and broadcast:
    to 1e-15 relative (the same operations in the same order; libm's cos in both)."""
    from tests.oracles.lpv_qp import euler
    from tests.oracles.lpv_qp import scheduling_rho2 as rho2_oracle

    rng = np.random.default_rng(4)
    model = PredictionModel(TABLE1)
    for r1, r2 in ((1.3, -0.4), (rng.uniform(0, 3, 50), rng.uniform(-3, 3, 50)),
                   (rng.uniform(0, 3, (7, 1)), rng.uniform(-3, 3, (1, 5)))):
        for got, want in zip(model.at(r1, r2), euler(r1, r2, TABLE1), strict=True):
            assert got.shape == want.shape
            np.testing.assert_allclose(got, want, rtol=1e-15, atol=1e-15)
    from mpc.models import scheduling_rho2

    k = rng.uniform(-2.5, 2.5, 40)
    for e_y, e_psi in ((0.03, -0.1), (rng.uniform(-0.1, 0.1, 40), rng.uniform(-0.3, 0.3, 40))):
        np.testing.assert_allclose(scheduling_rho2(k, e_y, e_psi), rho2_oracle(k, e_y, e_psi),
                                   rtol=1e-15, atol=0)
    assert np.shape(scheduling_rho2(0.5, 0.0, 0.0)) == ()


def test_rk4_is_fourth_order():
    x = np.array([0, 0, 0.2, 1.0, 0.2])
    u = np.array([0.3, -0.5])
    ref = x
    for _ in range(1000):
        ref = kinematic_rk4(ref, u, L, 1e-4)
    errs = []
    for h in (0.05, 0.025):
        y = x
        for _ in range(round(0.1 / h)):
            y = kinematic_rk4(y, u, L, h)
        errs.append(np.abs(y - ref).max())
    assert errs[0] / errs[1] > 12  # 2^4 = 16 for a fourth-order method


# ----------------------------------------------------------------------- parameters
def test_table1_is_consistent_with_the_paper_scenario(paper):
    report = check_consistency(paper, TABLE1)
    assert report.speed_range_mps == pytest.approx((0.5, 2.0))


def test_inconsistent_parameters_are_refused(paper):
    with pytest.raises(InconsistentParametersError, match="steering"):
        check_consistency(paper, TABLE1.with_(e_max=(0.1, 0.5, 0.1, 0.5)))
    with pytest.raises(InconsistentParametersError, match="speed"):
        check_consistency(paper, TABLE1.with_(v_limits_mps=(0.0, 2.0)))


# ---------------------------------------------------------------- terminal ingredients
def test_lmi_result_passes_the_numpy_check(ingredients):
    c = ingredients.checks
    assert c["passed"] and c["grid_points"] >= 1000
    # Held to the true bounds, up to rounding: the synthesis's margin leaves room.
    assert c["max_decrease_eig"] <= 0.0
    assert c["max_input_ratio"] <= 1.0 and c["max_state_ratio"] <= 1.0
    assert c["du_within_limits"]
    # and an independent recheck on a finer grid agrees
    assert verify(ingredients, grid=41)["passed"]


def test_uncontrollable_box_is_refused():
    """At rho1 = v = 0 the lateral error cannot be steered: no terminal law can decrease."""
    box = ParameterBox(rho_min=(0.0, -0.5), rho_max=(1.0, 0.5), drho_max=(0.05, 0.1))
    with pytest.raises(TerminalSynthesisError):
        synthesize(TABLE1, box=box)


def test_tampered_ingredients_fail_the_check(ingredients):
    bad = replace(ingredients, Y=(3.0 * ingredients.Y[0], *ingredients.Y[1:]))
    assert not verify(bad, grid=5)["passed"]


def test_ingredients_round_trip_through_the_contract_json(ingredients):
    import json

    d = json.loads(json.dumps(ingredients.to_dict()))
    assert d["form"] == "inverse_affine" and len(d["Y"]) == 3 and d["checks"]["passed"]
    back = type(ingredients).from_dict(d, TABLE1)
    np.testing.assert_allclose(back.P_at(back.box.centre), ingredients.P_at(ingredients.box.centre))


# ----------------------------------------------------------------------------- oracle
@pytest.mark.parametrize("backend", ["daqp", "clarabel", "osqp"])
def test_unconstrained_mpc_with_dare_terminal_cost_is_lqr(backend):
    """Straight path, constant speed: the LPV model is LTI. With the DARE solution as terminal
    cost and no active constraint, the first move is the LQR gain applied to the error
    (tolerance: the solvers' accuracy, 1e-6 relative for OSQP, 1e-8 for the others)."""
    v = 1.2
    traj = from_segments([Segment.straight(30.0, v)])
    (a0, a1, _a2), bz = scaled_system(TABLE1)
    A = a0 + v * a1
    P = scipy.linalg.solve_discrete_are(A, bz, TABLE1.Q, TABLE1.R)
    K = np.linalg.solve(TABLE1.R + bz.T @ P @ bz, bz.T @ P @ A)
    opts = {"eps": 1e-10, "time_limit_s": None} if backend == "osqp" else None
    mpc = LPVMPC(traj, TABLE1, terminal=None, terminal_P=P, terminal_set="none",
                 backend=backend, backend_options=opts)
    st = pose_at(traj, 5.0, e_y=0.004, e_psi=-0.003, dv=0.002, d_delta=0.002)
    cmd, res = mpc.step(0.0, st)
    assert res.status is Status.OPTIMAL
    z0 = np.array([0.004 / 0.01, -0.003, 0.002 / 0.01, 0.002])
    u_lqr = -K @ z0
    u_mpc = np.array([cmd.a_mps2, cmd.w_delta_radps]) * TABLE1.ts
    tol = 1e-6 if backend == "osqp" else 1e-8
    np.testing.assert_allclose(u_mpc, u_lqr, rtol=tol, atol=tol * np.abs(u_lqr).max())


# ---------------------------------------------------------------------------- backends
def _random_states(traj, n, seed=1):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield pose_at(traj, rng.uniform(1.0, traj.length_m - 5.0), e_y=rng.uniform(-0.03, 0.03),
                      e_psi=rng.uniform(-0.05, 0.05), dv=rng.uniform(-0.05, 0.05),
                      d_delta=rng.uniform(-0.03, 0.03))


def _first_moves(mpc, states):
    out = []
    for st in states:
        mpc.reset()
        _, res = mpc.step(0.0, st)
        out.append(res.predicted_inputs[0] * TABLE1.ts if res.status is Status.OPTIMAL else None)
    return out


# Clarabel stops at a relative duality gap of 1e-8 (mpc/qp/backends.py). The QP's Hessian has a
# condition number of about 7e6 with Table 1's weights (lambda_min ~ 78), so the gap pins U only
# to sqrt(2 gap / lambda_min) ~ 5e-4 (measured worst 8e-4). DAQP (active set) is exact, and OSQP
# at eps 1e-12 agrees with it to 1e-8.
CLARABEL_TOL = 2e-3


@pytest.mark.parametrize(
    ("other", "tset", "tol", "soft"),
    [("osqp", "polytope", 1e-6, False), ("clarabel", "polytope", CLARABEL_TOL, True),
     ("clarabel", "exact", CLARABEL_TOL, True), ("clarabel", "exact", CLARABEL_TOL, False)],
)
def test_backends_agree_on_the_same_qp(paper, ingredients, other, tset, tol, soft):
    """The same QP (same terminal set, same error box) on 100 random states, DAQP as the
    reference: first moves within ``tol`` in eq. (11)'s input units wherever both solve. OSQP
    runs at eps 1e-12 on the hard-box QP: the soft box's large slack weights leave ADMM short
    of that accuracy within its iteration limit. At that accuracy ADMM needs more than its
    default 20,000 iterations on 14 to 16 of the 100 (which ones moves with the Hessian's last
    bits); 200,000 solve every one."""
    states = list(_random_states(paper, 100))
    params = TABLE1.with_(soft_error_box=soft)

    def make(name):
        return LPVMPC(paper, params, ingredients, backend=name, terminal_set=tset,
                      backend_options={"eps": 1e-12, "time_limit_s": None, "max_iter": 200_000}
                      if name == "osqp" else None)  # accuracy, not the 50 ms real-time cap

    ua, ub = _first_moves(make("daqp"), states), _first_moves(make(other), states)
    assert sum(x is not None for x in ua) >= 95  # the states are feasible
    both = [(x, y) for x, y in zip(ua, ub, strict=True) if x is not None and y is not None]
    assert len(both) >= 95
    worst = max(np.abs(x - y).max() for x, y in both)
    assert worst <= tol


# -------------------------------------------------------------------------- closed loop
def run_kinematic(traj, mpc, steps=None):
    r = traj.sample(0.0)
    x = np.array([float(r.x_m), float(r.y_m), float(r.psi_rad), float(r.v_mps), 0.0])
    results = []
    n = steps or int(traj.duration_s / 0.1)
    for k in range(n):
        cmd, res = mpc.step(0.1 * k, State(*x))
        x = kinematic_rk4(x, [cmd.a_mps2, cmd.w_delta_radps], L, 0.1)
        results.append(res)
    return results


def test_closed_loop_on_the_kinematic_model(paper, ingredients):
    """The `paper` scenario with eq. (2) as the plant (RK4): no infeasible step, the terminal
    constraint holds at every step (to the cutting planes' 1e-6), |e_psi| < 0.1 rad."""
    res = run_kinematic(paper, LPVMPC(paper, TABLE1, ingredients, backend="daqp"))
    assert all(r.status is Status.OPTIMAL and r.fallback is Fallback.NONE for r in res)
    assert max(r.terminal_value for r in res) <= 1.0 + 1e-6
    assert max(abs(r.e_psi_rad) for r in res) < 0.1
    assert max(abs(r.e_y_m) for r in res) < TABLE1.e_max[0]


def test_warm_start_cuts_iterations(paper, ingredients):
    """OSQP warm started from the shifted plan needs fewer iterations than a cold start on the
    same states (termination checked every iteration so that the counts are exact; no
    wall-clock cap, so that a busy machine cannot end a solve early)."""
    opts = {"check_termination": 1, "time_limit_s": None}
    warm = LPVMPC(paper, TABLE1, ingredients, backend="osqp", backend_options=opts)
    cold = LPVMPC(paper, TABLE1, ingredients, backend="osqp",
                  backend_options={**opts, "warm_starting": False})
    r = paper.sample(0.0)
    x = np.array([float(r.x_m), float(r.y_m), float(r.psi_rad), float(r.v_mps), 0.0])
    it_warm, it_cold = [], []
    for k in range(30):
        st = State(*x)
        u_prev = warm._u_prev.copy()
        cmd, rw = warm.step(0.1 * k, st)
        cold.reset()
        cold._u_prev = u_prev  # the same QP: same last input
        _, rc = cold.step(0.1 * k, st)
        assert rw.status is Status.OPTIMAL and rc.status is Status.OPTIMAL
        if k:
            it_warm.append(rw.iterations)
            it_cold.append(rc.iterations)
        x = kinematic_rk4(x, [cmd.a_mps2, cmd.w_delta_radps], L, 0.1)
    assert np.median(it_warm) < np.median(it_cold)


# ----------------------------------------------------------------------------- failures
def test_soft_error_box_solves_what_the_hard_box_cannot(paper, ingredients):
    """12 cm off the path (e_max is 10 cm): infeasible with the paper's hard box, solved with
    the soft one, whose slack then brings the error back inside."""
    st = pose_at(paper, 10.0, e_y=0.12)
    _, hard = LPVMPC(paper, TABLE1.with_(soft_error_box=False), ingredients).step(0.0, st)
    _, soft = LPVMPC(paper, TABLE1, ingredients).step(0.0, st)
    assert not hard.status.usable
    assert soft.status is Status.OPTIMAL
    assert abs(soft.predicted_states[-1, 0]) < TABLE1.e_max[0]


def test_soft_box_matches_the_hard_box_when_that_is_feasible(paper, ingredients):
    """The exact penalty: where the hard QP is feasible, the soft one has the same solution."""
    hard = LPVMPC(paper, TABLE1.with_(soft_error_box=False), ingredients)
    soft = LPVMPC(paper, TABLE1, ingredients)
    worst = 0.0
    for st in _random_states(paper, 30, seed=4):
        hard.reset()
        soft.reset()
        _, rh = hard.step(0.0, st)
        _, rs = soft.step(0.0, st)
        assert rh.status is Status.OPTIMAL and rs.status is Status.OPTIMAL
        worst = max(worst, float(np.abs(rh.predicted_inputs - rs.predicted_inputs).max()))
    assert worst < 1e-6  # DAQP's accuracy on both QPs


def test_infeasible_state_falls_back_and_never_raises(paper, ingredients):
    mpc = LPVMPC(paper, TABLE1.with_(soft_error_box=False), ingredients)
    cmd, res = mpc.step(0.0, pose_at(paper, 10.0, e_y=0.3))  # e_y beyond e_max: infeasible
    assert res.status is Status.INFEASIBLE and res.fallback is Fallback.STOP
    assert cmd.a_mps2 < 0 and cmd.w_delta_radps == 0.0
    mpc.reset()
    mpc.step(0.0, pose_at(paper, 10.0))
    _, res = mpc.step(0.1, pose_at(paper, 10.1, e_y=0.3))
    # DAQP, updated rather than set up, reports "optimal" here; the feasibility check of the
    # returned point (mpc.qp.backends.check_point) turns that into a failure.
    assert res.status in (Status.INFEASIBLE, Status.FAILED) and res.fallback is Fallback.SHIFTED
    _, res = mpc.step(0.2, State(1e3, 1e3, 0.0, 1.0, 0.0))  # far away: projection still works
    assert res.status in (Status.INFEASIBLE, Status.FAILED)


def test_mean_curvature_is_the_curvature_at_each_period_midpoint():
    """On a clothoid (kappa = c s, linear) the mean of kappa over [s_j, s_j+1] is exactly kappa
    at the midpoint: ``curvature="mean"`` schedules with it, ``"point"`` with kappa(s_j). The
    last entry (the terminal parameter's) is kappa(s_N) either way. The tolerance is the Hermite
    tables' (5 mm grid): 1e-9 1/m."""
    from mpc.params import TUNED
    from mpc.reference.trajectory import Trajectory

    c = 0.4
    clothoid = Trajectory.from_curvature(lambda s: c * s, lambda s: np.full_like(s, c), 8.0, 1.0)
    mpcs = {k: LPVMPC(clothoid, TUNED.with_(curvature=k), terminal_P=np.eye(4),
                      terminal_set="none") for k in ("point", "mean")}
    s, _, k_mean = mpcs["mean"]._horizon(1.0)
    _, _, k_point = mpcs["point"]._horizon(1.0)
    assert np.allclose(k_point, c * s, atol=1e-9)
    assert np.allclose(k_mean[:-1], c * 0.5 * (s[:-1] + s[1:]), atol=1e-9)
    assert k_mean[-1] == pytest.approx(k_point[-1])
    with pytest.raises(ValueError, match="curvature"):
        TUNED.with_(curvature="midpoint")


def test_osqp_cap_is_half_the_control_period(paper, ingredients):
    """OSQP's wall-clock cap comes from the control period (it was a literal 50 ms), and a
    caller (the tests) can remove it."""
    capped = LPVMPC(paper, TABLE1, ingredients, backend="osqp")
    assert capped._qp._time_limit == pytest.approx(0.5 * TABLE1.ts)
    free = LPVMPC(paper, TABLE1, ingredients, backend="osqp",
                  backend_options={"time_limit_s": None})
    assert free._qp._time_limit is None


@pytest.mark.parametrize("params, reschedule, tset", [
    ("table1", False, "exact"), ("tuned-like", False, "exact"), ("table1", True, "exact"),
    ("table1", False, "polytope"), ("hard-box", False, "exact")])
def test_the_compiled_qp_build_is_its_oracle(paper, ingredients, params, reschedule, tset):
    """mpc.lpv.qp_build (the one-call build, and the pieces a rescheduled step uses) against the
    numpy oracle (tests/oracles/lpv_qp.py: condense, cost, terminal_at and constraints):
    every number of the QP, the terminal ellipsoid's too, to
    1e-12 relative (the sums run in another order than BLAS's) and the ellipsoid's matrix
    Y^-1 to 1e-10 (a 4x4 inverse of condition number about 3e4, LAPACK's getri against
    numpy's gesv), and the commands, the predicted states and the terminal value to 1e-9
    (DAQP's solutions of the two QPs), over 40 steps from perturbed poses along
    `paper`; for Table 1 (Euler), for the tuned set's ZOH discretisation, mean curvature,
    input-change weight and steering room (the error box's steering row at each stage),
    with the 24-cell terminal set, with a hard error box; and
    rescheduled (two QPs a step: the first plan must survive the second build)."""
    import mpc.qp.backends as qp_mod

    p = {"table1": TABLE1, "hard-box": TABLE1.with_(soft_error_box=False),
         "tuned-like": TABLE1.with_(discretisation="zoh", curvature="mean",
                                    r_du=(0.0, 50.0), steering_room=True)}[params]
    ctrls = [cls(paper, p, terminal=ingredients, reschedule=reschedule, terminal_set=tset)
             for cls in (LPVMPC, OracleLPVMPC)]
    for ctrl in ctrls:  # an understeer angle for the steering's room to leave (tuned-like)
        ctrl.steering_offset_rad = 0.03
    seen: list[list] = [[], []]  # per controller: (step, the QP's arrays as they were)
    step = [0]
    names = ("H", "f", "C", "lo", "up")
    for i, ctrl in enumerate(ctrls):
        real = ctrl._qp.solve

        def spy(qp, x_warm=None, real=real, i=i):
            assert isinstance(qp, qp_mod.QPProblem)
            # copies: the controller fills the same arrays again at its next build
            arrays = {n: getattr(qp, n).copy() for n in names}
            assert (qp.ell is not None) == (tset == "exact")
            if qp.ell is not None:
                arrays.update({f"ell.{n}": getattr(qp.ell, n).copy() for n in "TcM"})
            seen[i].append((step[0], arrays))
            return real(qp, x_warm)
        ctrl._qp.solve = spy
    rng = np.random.default_rng(5)
    for k in range(40):
        step[0] = k
        st = pose_at(paper, 2.0 + 2.3 * k, e_y=rng.uniform(-0.03, 0.03),
                     e_psi=rng.uniform(-0.05, 0.05), dv=rng.uniform(-0.05, 0.05))
        # The same inputs to both builds: the last applied input and the previous plan.
        fb_a, fb_b = ctrls[0]._fb, ctrls[1]._fb
        fb_b.u_prev = fb_a.u_prev.copy()
        fb_b._plan = None if fb_a.plan is None else fb_a.plan.copy()
        fb_b._age = fb_a._age
        (ca, ra), (cb, rb) = (c.step(0.1 * k, st) for c in ctrls)
        assert ra.status == rb.status
        assert ca.a_mps2 == pytest.approx(cb.a_mps2, abs=1e-9)
        assert ca.w_delta_radps == pytest.approx(cb.w_delta_radps, abs=1e-9)
        # the plan read from the solution (qp_build.plan_states against Condensed.states)
        np.testing.assert_allclose(ra.predicted_states, rb.predicted_states, atol=1e-9)
        assert ra.terminal_value == pytest.approx(rb.terminal_value, abs=1e-9)
        assert ra.v_ref_mps == pytest.approx(rb.v_ref_mps, abs=1e-12)
    assert len(seen[0]) == len(seen[1]) >= 40 * (2 if reschedule else 1)
    prev = -1
    for (ka, qa), (kb, qb) in zip(*seen, strict=True):
        assert ka == kb
        if ka == prev:
            continue  # a rescheduled QP: built from the first solve's plan, not the same input
        prev = ka
        assert qa.keys() == qb.keys()
        for name in qa:
            a, b = qa[name], qb[name]
            scale = np.max(np.abs(b[np.isfinite(b)]), initial=1.0)
            tol = 1e-10 if name == "ell.M" else 1e-12
            np.testing.assert_allclose(a, b, rtol=0, atol=tol * scale, err_msg=name)


@pytest.mark.parametrize("name", ["circle", "hairpin", "stop-and-go", "lane-change"])
@pytest.mark.parametrize("curvature", ["point", "mean"])
def test_the_compiled_horizon_is_its_oracle(name, curvature):
    """mpc.reference.horizon_compiled (the time law's route, and a plan's speeds') against
    path_horizon and the mean curvature (the oracle), on
    a closed path over its laps, a braked open one, one that starts and stops at rest, and
    from before the start to past the end: to 1e-12 (the same operations, in plain floats)."""
    from mpc.reference.path_fit import from_timed_path
    from testbed.references.circuits import stop_and_go

    traj = (from_timed_path(*stop_and_go()) if name == "stop-and-go"
            else scenario(name).trajectory())
    p = TABLE1.with_(curvature=curvature)
    fast = LPVMPC(traj, p, terminal=None, terminal_P=np.eye(4), terminal_set="none")
    rng = np.random.default_rng(8)
    for s0 in np.linspace(-0.5, traj.total_length_m + 2.0, 157):
        for a, b in zip(fast._horizon(float(s0)), oracle_horizon(fast, float(s0)),
                        strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
        # a rescheduled pass: stepped by a plan's speeds (some negative: held at 0)
        speeds = rng.uniform(-0.2, 2.0, p.horizon)
        for a, b in zip(fast._horizon(float(s0), speeds),
                        oracle_horizon(fast, float(s0), speeds), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def _box_qp(seed: int, lazy: bool):
    """A strictly convex QP whose lazy rows (a box on 20 random combinations of the 6
    variables) cut off the unconstrained optimum: rows 0-1 eager, 2-21 lazy."""
    from mpc.qp.backends import QPProblem

    rng = np.random.default_rng(seed)
    n = 6
    M = rng.normal(size=(n, n))
    H = M @ M.T + n * np.eye(n)
    f = rng.normal(scale=20.0, size=n)
    C = rng.normal(size=(22, n))
    lo = np.concatenate([[-np.inf, -5.0], np.full(20, -1.0)])
    up = np.concatenate([[3.0, np.inf], np.full(20, 1.0)])
    return QPProblem(H, f, np.full(n, -10.0), np.full(n, 10.0), C, lo, up, None,
                     slice(2, 22) if lazy else None)


@pytest.mark.parametrize("form", ["daqp's", "least-distance"])
@pytest.mark.parametrize("slots", [16, 1])
def test_daqp_lazy_rows_give_the_whole_problems_optimum(slots, form):
    """DAQP without the lazy rows, adding back the violated ones, returns the optimum of the
    whole QP: the same point as DAQP given every row and as Clarabel (an interior-point
    solver, to its 1e-8 tolerances: 1e-6 on the point), on 20 random QPs whose lazy rows are
    active at the optimum; with one slot the violated rows overflow and the whole problem is
    solved instead (counted); rows added back in most solves and the backend stops leaving
    them out. The same in the least-distance form (the Hessian factorised by LAPACK), against
    DAQP's own factorisation of every row (the same active set: 1e-9)."""
    from mpc.controller import Status
    from mpc.qp.backends import ClarabelBackend, DaqpBackend

    ldp = {"ldp_min_vars": 0 if form == "least-distance" else 10**9}
    lazy_b = DaqpBackend(6, 22, False, lazy_slots=slots, **ldp)
    assert lazy_b.ldp is (form == "least-distance")
    full_b = DaqpBackend(6, 22, False, ldp_min_vars=10**9)
    active_lazy = 0
    for seed in range(20):
        qp = _box_qp(seed, lazy=True)
        a = lazy_b.solve(qp)
        b = full_b.solve(_box_qp(seed, lazy=False))
        c = ClarabelBackend(6, 22, False).solve(qp)
        assert a.status is b.status is c.status is Status.OPTIMAL
        np.testing.assert_allclose(a.x, b.x, atol=1e-9)  # active-set: the same active set
        np.testing.assert_allclose(a.x, c.x, atol=1e-6)
        v = qp.C[2:] @ a.x
        active_lazy += int(np.sum(np.isclose(np.abs(v), 1.0, atol=1e-9)))
    assert active_lazy >= 20  # the lazy rows mattered (measured: 2-5 active per QP)
    if slots == 1:
        assert lazy_b.overflows > 0
    else:
        assert lazy_b.overflows == 0
    # Every one of these QPs had to add rows back: after 20 of them DAQP gets every row.
    assert lazy_b.lazy_rows is False and full_b.lazy_rows is False
    qp = _box_qp(99, lazy=True)
    np.testing.assert_allclose(lazy_b.solve(qp).x, full_b.solve(_box_qp(99, lazy=False)).x,
                               atol=1e-9)


def test_daqp_keeps_the_lazy_rows_where_they_are_rarely_needed(paper, ingredients):
    """On `paper`'s states the error box is rarely active: after 60 steps the LPV MPC's DAQP
    still leaves its rows out (none added back in the last 20 solves)."""
    ctrl = LPVMPC(paper, TABLE1, ingredients)
    rng = np.random.default_rng(8)
    for k in range(60):
        st = pose_at(paper, 1.0 + 0.1 * k, e_y=rng.uniform(-0.005, 0.005))
        ctrl.step(0.1 * k, st)
    assert ctrl._qp.lazy_rows is True and ctrl._qp.overflows == 0


def _staged_qp(t: int, stages: int = 12):
    """min 0.5 |x|^2 - 5 x_j (j = stages - 1 - t) with the lazy rows x_i <= 1: one active
    row, one stage earlier at each problem, as a horizon moving on by a period moves its
    active rows (QPProblem.lazy_shift: row i takes row i + 1's place)."""
    from mpc.qp.backends import QPProblem

    f = np.zeros(stages)
    f[stages - 1 - t] = -5.0
    shift = np.arange(-1, stages - 1, dtype=np.int64)
    return QPProblem(np.eye(stages), f, np.full(stages, -10.0), np.full(stages, 10.0),
                     np.eye(stages), np.full(stages, -np.inf), np.ones(stages), None,
                     slice(0, stages), shift)


def test_daqp_starts_from_the_shifted_active_rows():
    """The row active at one QP, moved one stage on, starts in a slot at the next: after the
    first QP every solve is one DAQP solve (none added back), where without the shift each
    re-solves once for the row; both give x_j = 1, the whole QP's optimum."""
    from dataclasses import replace

    from mpc.qp.backends import DaqpBackend

    for shifted, rounds_after_first in ((True, 1), (False, 2)):
        b = DaqpBackend(12, 12, False)
        for t in range(8):
            qp = _staged_qp(t)
            qp = qp if shifted else replace(qp, lazy_shift=None)
            x = b.solve(qp).x
            expect = np.zeros(12)
            expect[11 - t] = 1.0
            np.testing.assert_allclose(x, expect, atol=1e-9)
            if t:
                assert b._ws.rounds == rounds_after_first


def test_daqp_tries_the_lazy_rows_again():
    """Given up on random QPs whose lazy rows are active in each, DAQP tries them again after
    LAZY_WINDOW solves with every row, and keeps them on QPs where no lazy row is active."""
    from mpc.qp.backends import LAZY_WINDOW, DaqpBackend, QPProblem

    b = DaqpBackend(6, 22, False)
    for seed in range(LAZY_WINDOW):
        b.solve(_box_qp(seed, lazy=True))
    assert b.lazy_rows is False
    for seed in range(2 * LAZY_WINDOW + 1):
        qp = _box_qp(seed, lazy=True)
        loose = QPProblem(qp.H, qp.f, qp.lb, qp.ub, qp.C,
                          np.concatenate([qp.lo[:2], np.full(20, -1e3)]),
                          np.concatenate([qp.up[:2], np.full(20, 1e3)]), None, qp.lazy)
        b.solve(loose)
        if seed == LAZY_WINDOW - 1:
            assert b.lazy_rows is True  # tried again after LAZY_WINDOW whole solves
    assert b.lazy_rows is True and b._ws.rounds == 1


def test_daqp_keeps_the_lazy_rows_at_long_horizons(paper):
    """At N = 40 inside the plant's compensation the steering-rate rows of the first stages
    are active in most steps; started from the last solves' active rows, DAQP still holds
    fewer rows than the whole problem would, and keeps leaving them out (it gave them up
    within 20 steps when it carried only the last solve's rows over)."""
    from mpc.params import TUNED
    from testbed.controllers import build_controllers

    c = build_controllers(["lpv"], paper, TUNED.with_(horizon=40), plant="sav")["lpv"]
    rng = np.random.default_rng(8)
    for k in range(120):
        c.step(0.1 * k, pose_at(paper, 1.0 + 0.1 * k, e_y=rng.uniform(-0.005, 0.005)))
    assert c.inner._qp.lazy_rows is True and c.inner._qp.overflows == 0


def test_daqp_least_distance_form_cuts_the_ellipsoid_as_daqps_own():
    """On 10 random QPs whose terminal ellipsoid (4 of 6 variables, an elongated M) mostly
    cuts off the optimum, DAQP in the least-distance form makes the same cuts as with its own
    factorisation and returns the same point (1e-8: the same active set, the factorisations
    differ by rounding), with the ellipsoid held to the cuts' tolerance (ELLIPSOID_TOL)."""
    from mpc.controller import Status
    from mpc.qp.backends import ELLIPSOID_TOL, DaqpBackend, Ellipsoid, QPProblem

    rng = np.random.default_rng(3)
    optimal = 0
    T = np.hstack([np.eye(4), np.zeros((4, 2))])
    M = np.diag([1.0, 4.0, 9.0, 0.5])
    for _ in range(10):
        A = rng.normal(size=(6, 6))
        qp = QPProblem(A @ A.T + 6 * np.eye(6), rng.normal(scale=5.0, size=6),
                       np.full(6, -10.0), np.full(6, 10.0), rng.normal(size=(2, 6)),
                       np.full(2, -50.0), np.full(2, 50.0),
                       Ellipsoid(T, rng.normal(scale=0.1, size=4), M))
        a, b = (DaqpBackend(6, 2, True, ldp_min_vars=v).solve(qp) for v in (0, 10**9))
        assert a.status is b.status and a.status.usable
        assert a.cuts == b.cuts
        np.testing.assert_allclose(a.x, b.x, atol=1e-8)
        e = qp.ell.c + T @ a.x
        # Optimal: held to the tolerance (inaccurate: the cut budget, MAX_CUTS, was spent).
        assert a.status is not Status.OPTIMAL or e @ M @ e <= 1.0 + ELLIPSOID_TOL
        optimal += a.status is Status.OPTIMAL and a.cuts > 0
    assert optimal >= 5  # measured: 6 optimal after 2-8 cuts, 1 without, 3 out of budget


def test_daqp_least_distance_form_steers_as_daqps_own(paper, ingredients):
    """Table 1 on eq. 2 (lazy rows added back in 6 of the 60 solves; the soft box) for 60 steps with
    DAQP given the least-distance form and with its own factorisation: the same commands to
    1e-6 (the same active sets; the two factorisations differ by rounding, amplified by the
    Hessian's condition number), every step optimal."""
    mpcs = [LPVMPC(paper, TABLE1, ingredients, backend="daqp",
                   backend_options={"ldp_min_vars": v}) for v in (0, 10**9)]
    assert [m._qp.ldp for m in mpcs] == [True, False]
    r = paper.sample(0.0)
    x = np.array([float(r.x_m), float(r.y_m), float(r.psi_rad), float(r.v_mps), 0.0])
    for k in range(60):
        (ca, ra), (cb, rb) = (m.step(0.1 * k, State(*x)) for m in mpcs)
        assert ra.status is rb.status is Status.OPTIMAL
        np.testing.assert_allclose([ca.a_mps2, ca.w_delta_radps],
                                   [cb.a_mps2, cb.w_delta_radps], atol=1e-6)
        x = kinematic_rk4(x, [cb.a_mps2, cb.w_delta_radps], L, 0.1)


def test_daqp_least_distance_form_refuses_an_indefinite_hessian():
    """A Hessian that is not positive definite is a failed solve with the reason in the
    least-distance form (LAPACK's Cholesky refuses it), never an exception."""
    from mpc.controller import Status
    from mpc.qp.backends import DaqpBackend, QPProblem

    qp = _box_qp(0, lazy=False)
    bad = QPProblem(-qp.H, qp.f, qp.lb, qp.ub, qp.C, qp.lo, qp.up, None, None)
    sol = DaqpBackend(6, 22, False, ldp_min_vars=0).solve(bad)
    assert sol.status is Status.FAILED and sol.x is None
    assert "positive definite" in sol.message


def test_check_point_refuses_a_point_that_is_not_finite():
    """A backend's NaN or infinite point is refused, not passed on as optimal."""
    from mpc.controller import Status
    from mpc.qp.backends import QPSolution, check_point

    qp = _box_qp(0, lazy=False)
    for bad in (np.nan, np.inf):
        x = np.zeros(6)
        x[3] = bad
        out = check_point(QPSolution(x, Status.OPTIMAL, 1, 0.0), qp)
        assert out.status is Status.FAILED and out.x is None


def test_the_compiled_spd_inverse_and_a_terminal_set_that_is_not_positive_definite(
        paper, ingredients):
    """qp_build.spd_inverse against numpy's inverse on the certificate's Y over its box (1e-10
    relative: condition numbers up to about 3e4), and refusing a matrix that is not positive
    definite; a controller whose Y(rho_N) is not positive definite (a tampered certificate)
    gets a failed step with the reason, as its oracle does, never an exception."""
    from mpc.lpv.qp_build import spd_inverse

    box = ingredients.box
    for r1 in np.linspace(box.rho_min[0], box.rho_max[0], 5):
        for r2 in np.linspace(box.rho_min[1], box.rho_max[1], 5):
            Y = ingredients.Y_at(np.array([r1, r2]))
            out = np.empty((4, 4))
            assert spd_inverse(np.ascontiguousarray(Y), out)
            ref = np.linalg.inv(Y)
            np.testing.assert_allclose(out, ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    assert not spd_inverse(-np.eye(4), np.empty((4, 4)))
    bad = replace(ingredients, Y=(-ingredients.Y[0], *ingredients.Y[1:]))
    for cls in (LPVMPC, OracleLPVMPC):
        ctrl = cls(paper, TABLE1, bad)
        _, res = ctrl.step(0.0, pose_at(paper, 5.0))
        assert res.status is Status.FAILED and res.fallback is not Fallback.NONE
        assert "not positive definite" in res.message, res.message


def test_the_steering_room_lets_a_recovery_steer_as_far_as_the_car_can(paper):
    """5 cm off `paper`'s first straight: with the paper's error box the plan may not steer
    more than e_max's 0.1 rad from the reference's steering (0 there), so its first rate is a
    third of what the unconstrained LQR on the same cost asks (which is at the 3 rad/s limit).
    With the steering's room (MPCParams.steering_room) the plan steers to 0.27 rad (measured)
    and its first rate is 2.4 rad/s; the room stays within the steering's limit of 0.7 rad."""
    from mpc.baselines import LQRTracker

    st = pose_at(paper, 1.0, e_y=0.05)
    assert paper.sample(1.0).kappa_1pm == 0.0
    lqr, _ = LQRTracker(paper, TABLE1).step(0.0, st)
    plans = {}
    for room in (False, True):
        cmd, res = LPVMPC(paper, TABLE1.with_(steering_room=room)).step(0.0, st)
        assert res.status is Status.OPTIMAL
        plans[room] = (abs(cmd.w_delta_radps), float(np.abs(res.predicted_states[:, 3]).max()))
    assert abs(lqr.w_delta_radps) == pytest.approx(3.0)
    assert plans[False][1] <= 0.1 + 1e-6 and plans[False][0] < 0.4 * abs(lqr.w_delta_radps)
    assert 0.2 < plans[True][1] <= 0.7 and plans[True][0] > 2.0


def test_the_curvature_offsets_are_the_paths_departure_from_the_models_reference():
    """qp_build.curvature_offsets on a clothoid (kappa = c s, c = 2 1/m^2): with each period's
    curvature frozen at its mean, the model's reference turns at a constant rate over the
    period, and the path's heading departs from that line by (c / 2) (s^2 - s ds) within it,
    so the model's lateral error gains -c ds^3 / 12 a period more than a car's on the path:
    b_j = -j c ds^3 / 12 at stages 0.1 m apart (1.67 mm after ten), to the heading tables'
    interpolation (1e-9 m). On an arc of constant curvature, and on a straight, nothing."""
    from mpc.lpv import qp_build
    from mpc.reference.trajectory import Trajectory

    c, ds = 2.0, 0.1
    s = np.arange(11) * ds
    for kappa, dkappa, want in ((lambda x: c * x, lambda x: c + 0.0 * x,
                                 -np.arange(11) * c * ds**3 / 12.0),
                                (lambda x: 0.8 + 0.0 * x, lambda x: 0.0 * x, np.zeros(11)),
                                (lambda x: 0.0 * x, lambda x: 0.0 * x, np.zeros(11))):
        t = Trajectory.from_curvature(kappa, dkappa, 3.0, 1.0)
        zref = np.full((11, 4), np.nan)
        qp_build.curvature_offsets(s, t.psi, t.kappa, t.ds_m, t.length_m, t.closed, 0.5, zref)
        np.testing.assert_allclose(0.5 * zref[:, 0], want, rtol=0, atol=1e-9)
        assert np.isnan(zref[:, 1:]).all()  # the other references are left to eq. (15)
