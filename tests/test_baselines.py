"""The classic baselines (mpc.baselines): each law against its geometry or its equation, the
limits, and the LQR against an independent Riccati iteration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpc.baselines import LQRTracker, PurePursuit, SpeedGains, Stanley
from mpc.controller import State, Status
from mpc.params import TUNED
from mpc.reference.generators import Segment, from_segments
from testbed.references.scenarios import scenario

L = TUNED.wheelbase_m


def straight(v: float = 1.0):
    return from_segments([Segment.straight(20.0, v)], source="straight")


def on_reference(traj, s: float, v: float, delta: float = 0.0, offset_m: float = 0.0,
                 dpsi: float = 0.0) -> State:
    r = traj.sample(s)
    psi = float(r.psi_rad)
    return State(float(r.x_m) - offset_m * math.sin(psi), float(r.y_m) + offset_m * math.cos(psi),
                 psi + dpsi, v, delta)


def test_pure_pursuit_holds_a_circle_exactly():
    """On a circle, the arc through the goal point tangent to the heading is the circle itself:
    delta* = atan(L / R), so a car already steering that angle gets no steering rate. The
    tolerance is the reference table's interpolation (Hermite on a 5 mm grid: ~1e-6 m)."""
    traj = scenario("circle").trajectory()  # R = 1.5 m
    pp = PurePursuit(traj, TUNED)
    st = on_reference(traj, 3.0, 1.0, delta=math.atan(L / 1.5))
    cmd, res = pp.step(0.0, st)
    assert res.status is Status.OPTIMAL and res.message == ""
    assert abs(cmd.w_delta_radps) * TUNED.ts < 1e-5  # delta* - delta, rad


def test_pure_pursuit_lookahead_is_scheduled_on_speed():
    pp = PurePursuit(straight(), TUNED, l0_m=0.1, k_v_s=0.2, l_min_m=0.05, l_max_m=0.4)
    assert pp.lookahead_m(0.0) == pytest.approx(0.1)
    assert pp.lookahead_m(1.0) == pytest.approx(0.3)
    assert pp.lookahead_m(5.0) == pytest.approx(0.4)  # capped


def test_pure_pursuit_turns_back_towards_the_path():
    traj = straight()
    pp = PurePursuit(traj, TUNED)
    cmd, _ = pp.step(0.0, on_reference(traj, 5.0, 1.0, offset_m=0.02))  # left of the path
    assert cmd.w_delta_radps < 0.0  # steer right


def test_stanley_law_on_a_straight_line():
    """delta* = -e_psi - atan(k e_f / (v_soft + v)) with no curvature; the front axle is as
    far off a straight path as the rear one when the heading is along it."""
    traj = straight()
    st = Stanley(traj, TUNED, k_1ps=2.0, v_soft_mps=0.3)
    cmd, _ = st.step(0.0, on_reference(traj, 5.0, 1.0, offset_m=0.05))
    expected = -math.atan(2.0 * 0.05 / 1.3)
    # 1e-6 rad: the front axle's projection on the table's Hermite interpolation (~1e-7 m)
    assert cmd.w_delta_radps * TUNED.ts == pytest.approx(expected, abs=1e-6)


def test_steering_is_clipped_and_says_so():
    traj = straight()
    pp = PurePursuit(traj, TUNED)
    cmd, res = pp.step(0.0, on_reference(traj, 5.0, 1.0, dpsi=0.8))
    w_max = TUNED.u_max[1] / TUNED.ts
    assert cmd.w_delta_radps == pytest.approx(-w_max)
    assert "w_delta" in res.message and res.message.startswith("saturated:")


def test_speed_loop_clips_and_does_not_wind_up():
    traj = straight(v=1.5)
    pp = PurePursuit(traj, TUNED, speed=SpeedGains(k_p=10.0, k_i=5.0))
    a_max, da_max = TUNED.u_max[0] / TUNED.ts, TUNED.du_max[0] / TUNED.ts
    cmds = [pp.step(0.1 * k, on_reference(traj, 5.0, 0.2))[0].a_mps2 for k in range(4)]
    # The change per period is limited first, then the box.
    np.testing.assert_allclose(cmds, [da_max, 2 * da_max, a_max, a_max])
    assert pp._integral == 0.0  # clipped throughout: nothing integrated


def riccati_by_iteration(A, B, Q, R, S=None, n: int = 20000):
    """The gain of the LQR with cost x'Qx + u'Ru + 2 x'Su by value iteration."""
    S = np.zeros((A.shape[0], B.shape[1])) if S is None else S
    P = Q.copy()
    for _ in range(n):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + S.T)
        P_new = Q + A.T @ P @ A - (A.T @ P @ B + S) @ K
        if np.max(np.abs(P_new - P)) <= 1e-12 * np.max(np.abs(P)):
            return K
        P = P_new
    raise AssertionError("the iteration did not converge")


@pytest.mark.parametrize("rho", [(0.5, 0.0), (1.0, 0.5), (2.0, -1.4), (0.1, 2.0)])
def test_lqr_gain_against_the_riccati_iteration(rho):
    """scipy's Schur solution against the value iteration (to its 1e-12 relative stopping
    point): the same gain, and a stable closed loop on the scaled LPV model. The state is the
    scaled error and the last input's deviation, the cost the MPC's own with its weight R_du
    on the input's change, written here from the stage cost: (z, u_prev) -> z'Qz + u'Ru +
    (u - u_prev)' R_du (u - u_prev). With R_du = 0 the gain is the plain LQR's on (Q, R), and
    the last input does not enter it."""
    from mpc.models import Scaling, lpv_zoh

    a, b = lpv_zoh(rho[0], rho[1], TUNED.ts, L)
    sc = Scaling(TUNED.scaling)
    A, B = sc.A(a), sc.B(b)
    Q, R = np.diag(TUNED.q), np.diag(TUNED.r)
    plain = LQRTracker(straight(), TUNED.with_(r_du=(0.0, 0.0))).gain(*rho)
    np.testing.assert_allclose(plain[:, :4], riccati_by_iteration(A, B, Q, R), rtol=1e-6,
                               atol=1e-9)
    np.testing.assert_allclose(plain[:, 4:], 0.0, atol=1e-12)
    Rd = np.diag(TUNED.r_du)
    Aa = np.zeros((6, 6))
    Aa[:4, :4] = A
    Ba = np.vstack([B, np.eye(2)])
    Qa = np.zeros((6, 6))
    Qa[:4, :4], Qa[4:, 4:] = Q, Rd
    Sa = np.vstack([np.zeros((4, 2)), -Rd])
    K = LQRTracker(straight(), TUNED).gain(*rho)
    np.testing.assert_allclose(K, riccati_by_iteration(Aa, Ba, Qa, R + Rd, Sa), rtol=1e-6,
                               atol=1e-9)
    assert max(abs(np.linalg.eigvals(Aa - Ba @ K))) < 1.0


def test_lqr_holds_a_steady_turn():
    """On a circle at its speed and steady steering L kappa, u_ff = 0 and the error is zero:
    no command (to the reference's interpolation)."""
    traj = scenario("circle").trajectory()
    lqr = LQRTracker(traj, TUNED)
    cmd, res = lqr.step(0.0, on_reference(traj, 3.0, 1.0, delta=L / 1.5))
    assert res.status is Status.OPTIMAL
    # On the circle's constant-curvature part u_ff and the error are zero to round-off
    # (measured: 0 and 2e-16); 1e-9 leaves room for the table's interpolation of kappa.
    assert abs(cmd.a_mps2) < 1e-9 and abs(cmd.w_delta_radps) < 1e-9


def test_no_projection_is_a_counted_failure_with_the_stop():
    traj = scenario("circle").trajectory()
    r = traj.sample(0.0)  # the circle's centre has no projection (1 - kappa e_y = 0)
    cx = float(r.x_m) - 1.5 * math.sin(float(r.psi_rad))
    cy = float(r.y_m) + 1.5 * math.cos(float(r.psi_rad))
    for ctrl in (PurePursuit(traj, TUNED), Stanley(traj, TUNED), LQRTracker(traj, TUNED)):
        ctrl.reset()
        cmd, res = ctrl.step(0.0, State(cx, cy, 0.0, 1.0, 0.0))
        assert res.status is Status.FAILED and res.fallback.value == "stop"
        assert cmd.a_mps2 < 0.0
