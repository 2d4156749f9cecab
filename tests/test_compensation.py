"""The delay and understeer compensator around a controller."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from mpc.compensation.compensator import DelayUndersteerCompensator
from mpc.controller import Command, Fallback, State, Status, StepResult
from mpc.reference.generators import Segment, from_segments
from mpc.vehicle import SAV

FIXED = Command(0.2, 0.5)


class Spy:
    """Records the states it sees and returns a fixed command."""

    name = "spy"

    def __init__(self, cmd=FIXED):
        self.seen, self.cmd = [], cmd

    def reset(self, state=None):
        self.seen.clear()

    def step(self, t, state):
        self.seen.append(state)
        return self.cmd, StepResult(Status.OPTIMAL, Fallback.NONE, 0.1, 0.2, 1, 0, 0, 0, 1)


@pytest.fixture
def arc():
    return from_segments([Segment.straight(2.0, 1.0), Segment.arc(1.0, 2.0, 1.0),
                          Segment.straight(3.0, 1.0)])


def test_off_means_unchanged(arc):
    spy = Spy()
    comp = DelayUndersteerCompensator(spy, arc, delay_s=0.0, understeer=False, steer_delay_s=0.0)
    st = State(0.3, 0.01, 0.02, 1.0, 0.05)
    cmd, _ = comp.step(0.0, st)
    assert cmd == spy.cmd
    seen = spy.seen[0]
    assert (seen.x_m, seen.y_m, seen.psi_rad, seen.v_mps, seen.delta_rad) == (0.3, 0.01, 0.02,
                                                                               1.0, 0.05)


def test_delay_prediction_uses_the_commands_sent(arc):
    """Kinematic car, no servo: after two commands of w = 0.5 rad/s the set point is 0.1 rad,
    and a 0.2 s prediction moves the car about v * 0.2 = 0.2 m ahead."""
    spy = Spy(Command(0.0, 0.5))
    comp = DelayUndersteerCompensator(spy, arc, delay_s=0.2, understeer=False, steer_delay_s=0.0,
                                      servo_tau_s=0.0)
    st = State(0.0, 0.0, 0.0, 1.0, 0.0)
    comp.step(0.0, st)
    comp.step(0.1, st)
    comp.step(0.2, st)
    seen = spy.seen[-1]
    assert seen.delta_rad == pytest.approx(0.1, abs=1e-9)
    # The heading turns by at most v tan(0.1)/L * 0.2 s = 0.115 rad over the prediction, so
    # x falls short of v * 0.2 s = 0.2 m by at most 0.2 (1 - cos 0.115) = 1.3 mm.
    assert seen.x_m == pytest.approx(0.2, abs=2e-3)


@pytest.mark.parametrize("horizon", [0.2, 0.3])
def test_predicted_wheel_angle_follows_the_servo(arc, horizon):
    """The wheel follows the set point sent, 0.184 s late, through the servo's second-order
    response (VEHICLE.md: w_n 49.06 rad/s, zeta 1.744, poles at 6.4 and 64.7 ms), which the
    prediction models as its slow pole behind the fast pole's 6.4 ms of more delay.

    One command of w = 1 rad/s at t = 0 ramps the set point from 0 to 0.1 rad over [0, 0.1] s.
    Predicted at t = 0.1 over ``horizon``, the wheel angle is within 1e-4 rad of the exact
    second-order response (scipy's lsim, on a 10 us grid), where the slow pole alone was 4.2
    and 0.8 mrad off at 0.3 and 0.4 s (it ran ahead of the wheel by the fast pole's lag). The
    bound: the two-pole response against the lag-plus-delay one, 6e-5 rad at most over the
    ramp and after it, and RK4's 25 ms steps across the input's kinks, about 1e-5.
    """
    from scipy import signal

    from mpc.vehicle import SAV_ACTUATORS as A

    spy = Spy(Command(0.0, 1.0))
    delay = 0.184
    comp = DelayUndersteerCompensator(spy, arc, delay_s=horizon, understeer=False,
                                      steer_delay_s=delay, servo_tau_s=A.servo_tau_s)
    st = State(0.0, 0.0, 0.0, 1.0, 0.0)
    comp.step(0.0, st)
    spy.cmd = Command(0.0, 0.0)
    comp.step(0.1, st)
    t = np.linspace(0.0, 0.6, 60001)
    u = 0.1 * np.clip((t - delay) / 0.1, 0.0, 1.0)  # the set point, as the servo receives it
    wn, zeta = A.servo_wn_radps, A.servo_zeta
    _, y, _ = signal.lsim(signal.TransferFunction([wn * wn], [1.0, 2.0 * zeta * wn, wn * wn]),
                          u, t)
    exact = float(np.interp(0.1 + horizon, t, y))
    assert spy.seen[-1].delta_rad == pytest.approx(exact, abs=1e-4)


def _steady_turn(radius: float, speed: float):
    """Steady state of the identified single-track model (VEHICLE.md, linear tyres, the rear
    differential's yaw moment) whose rear axle runs on a circle of ``radius`` at ``speed``:
    (delta, v_x, v_y, r). Solved here from the force and moment balances, independently of the
    code."""
    from scipy.optimize import fsolve

    p = SAV
    t_r = 0.5 * p.track_m

    def eqs(z):
        delta, vy, r = z
        vx = np.sqrt(speed**2 - (vy - p.l_r_m * r) ** 2)
        cf, cr = (float(c) for c in SAV.cornering_stiffness(vx))  # C(v_x), as identified
        cs = float(np.polyval(p.c_slip, vx))
        fyf = cf * (delta - np.arctan2(vy + p.l_f_m * r, vx))
        fyr = -cr * np.arctan2(vy - p.l_r_m * r, vx)
        m_diff = 2.0 * cs * t_r**2 * (np.tan(delta) / p.wheelbase_m - r / vx)
        return [fyr + fyf * np.cos(delta) - p.mass_kg * r * vx,
                p.l_f_m * fyf * np.cos(delta) - p.l_r_m * fyr + m_diff, r * radius - speed]

    delta, vy, r = fsolve(eqs, [0.3, 0.0, speed / radius], xtol=1e-13)
    vx = float(np.sqrt(speed**2 - (vy - p.l_r_m * r) ** 2))
    return float(delta), vx, float(vy), float(r)


def test_steady_turn_is_predicted_on_the_arc_with_its_course(arc):
    """A car in the identified steady turn on the arc (kappa = 1, 1 m/s) stays on it over the
    prediction: the pose handed on is on the arc (e_y ~ 0), its heading is the rear axle's
    course, i.e. the path tangent (e_psi ~ 0), not the body heading psi = tangent + alpha_r.
    The steering handed on is the wheel angle less the model's understeer offset (its steady
    steering at the reference's speed minus atan(L kappa)), and a steady arc adds no
    feed-forward."""
    s0 = 2.8
    for s in (s0, s0 + 0.5):
        assert arc.speed_curvature(s)[1] == pytest.approx(1.0)
    delta, vx, vy, r = _steady_turn(1.0, 1.0)
    crab = -np.arctan2(vy - SAV.l_r_m * r, vx)  # the rear axle's slip angle
    assert 0.03 < crab < 0.1  # the identified car crabs visibly at 1 m/s in a 1 m turn
    ref = arc.sample(s0)
    spy = Spy(Command(0.0, 0.0))
    comp = DelayUndersteerCompensator(spy, arc)  # the `sav` defaults: tyres, servo, tyre lag
    st = State(float(ref.x_m), float(ref.y_m), float(ref.psi_rad) + crab, vx, delta,
               yaw_rate_radps=r, v_y_mps=vy)
    cmd, _ = comp.step(0.0, st)
    seen = spy.seen[0]
    fp = arc.project(seen.x_m, seen.y_m, seen.psi_rad)
    horizon = comp.horizon_s(vx)
    # The rear axle runs the arc at 1 m/s. RK4 (25 ms steps) integrates this rotation at 1 rad/s
    # with a local error of about (r h)^5 / 120 = 8e-11 per step, 15 steps: 1e-8 bounds it
    # (measured 5e-11).
    assert fp.s_m == pytest.approx(s0 + horizon, abs=1e-8)
    assert abs(fp.e_y_m) < 1e-8
    assert abs(fp.e_psi_rad) < 1e-8
    # The offset is the model's steady steering at the reference's 1 m/s (the tests' oracle
    # solves the balances by fsolve; Newton's 8 steps in the code agree to 1e-10 rad) less
    # atan(L kappa); the wheel already sits at its set point and holds it. The car runs its
    # rear axle, not its x axis, at 1 m/s, so what is handed on is within 1e-3 rad of atan(L).
    from tests.oracles.compensation import steady_turn

    offset = steady_turn(SAV, 1.0, 1.0, 1.0, 1.0)[0] - np.arctan(SAV.wheelbase_m)
    assert seen.delta_rad == pytest.approx(delta - offset, abs=1e-9)
    assert seen.delta_rad == pytest.approx(np.arctan(SAV.wheelbase_m), abs=1e-3)
    assert abs(cmd.w_delta_radps) < 1e-6
    assert np.isfinite(cmd.a_mps2)


class SmallAngleSpy(Spy):
    """A Spy whose model holds a curvature with L kappa (eq. 10's, as the LPV MPC's)."""

    def model_steering_rad(self, kappa_1pm):
        return SAV.wheelbase_m * kappa_1pm


def test_the_offset_is_taken_to_the_inner_models_own_steady_steering(arc):
    """An inner controller whose model holds a curve with L kappa (the LPV MPC, the LQR) is
    handed, in the identified steady turn, L kappa itself: the offset is the model's steady
    steering less the inner model's own. A kinematic one (the Spy) is handed atan(L kappa) in
    the same state, so the two differ by L kappa - atan(L kappa) (4.4 mrad at kappa = 1),
    to the 1e-3 of the rear axle's speed above (the same prediction in both)."""
    s0 = 2.8
    delta, vx, vy, r = _steady_turn(1.0, 1.0)
    crab = -np.arctan2(vy - SAV.l_r_m * r, vx)
    ref = arc.sample(s0)
    st = State(float(ref.x_m), float(ref.y_m), float(ref.psi_rad) + crab, vx, delta,
               yaw_rate_radps=r, v_y_mps=vy)
    seen = {}
    for name, spy in (("kinematic", Spy(Command(0.0, 0.0))),
                      ("small angle", SmallAngleSpy(Command(0.0, 0.0)))):
        DelayUndersteerCompensator(spy, arc).step(0.0, st)
        seen[name] = spy.seen[0].delta_rad
    L = SAV.wheelbase_m
    assert seen["small angle"] == pytest.approx(L, abs=1e-3)
    assert seen["small angle"] - seen["kinematic"] == pytest.approx(L - np.arctan(L), abs=1e-12)


def test_horizon_adds_the_course_lag():
    """D(v) = the actuators' part (the servo's input delay and its ramp lag, 2 zeta / w_n) plus
    the course's lag behind a ramping steering, which the tests' oracle computes from the model
    linearised by finite differences (tests/oracles/compensation.course_lag): the same to 1e-7 s.
    With ``tyre_lag=False`` the horizon is the actuators' part alone."""
    from mpc.vehicle import SAV_ACTUATORS
    from tests.oracles.compensation import course_lag

    assert SAV_ACTUATORS.steer_lag_s == pytest.approx(0.184 + 2 * 1.744 / 49.06)
    comp = DelayUndersteerCompensator(Spy(), from_segments([Segment.straight(5.0, 1.0)]))
    for v in (0.5, 1.0, 2.0):
        lag = course_lag(SAV, v, 1.0, 1.0)
        assert comp.horizon_s(v) == pytest.approx(SAV_ACTUATORS.steer_lag_s + lag, abs=1e-7)
    # softer tyres lag more (measured: 0.085 s at 1.5 m/s, 0.098 s with tyres x 0.75)
    assert course_lag(SAV, 1.5, 0.75, 0.75) > course_lag(SAV, 1.5, 1.0, 1.0) + 0.01
    off = DelayUndersteerCompensator(Spy(), from_segments([Segment.straight(5.0, 1.0)]),
                                     tyre_lag=False)
    assert off.horizon_s(1.0) == SAV_ACTUATORS.steer_lag_s


def test_plain_float_tyre_figures_are_the_numpy_ones():
    """VehicleParams' plain-float stiffness and understeer gradient (the compensator's hot path)
    equal the numpy versions exactly, inside and outside the identified speed range."""
    for v in np.linspace(0.1, 2.5, 97):
        cf, cr = SAV.cornering_stiffness(v)
        assert SAV.stiffness_at(float(v)) == (float(cf), float(cr))
        assert SAV.understeer_gradient_at(float(v)) == float(SAV.understeer_gradient(v))


def test_every_command_within_the_horizon_acts_at_low_speed():
    """At 0.5 m/s the horizon is at its longest (0.255 + 0.2 s): the five commands sent in it
    all act, so after a steady 1 m/s^2 the predicted speed is v + 1 m/s^2 * D(0.5) exactly (RK4
    integrates a constant acceleration exactly). A pipe sized for the horizon at 2 m/s held
    four and dropped 0.07 s of it."""
    spy = Spy(Command(1.0, 0.0))
    straight = from_segments([Segment.straight(20.0, 1.0)])
    comp = DelayUndersteerCompensator(spy, straight)
    st = State(1.0, 0.0, 0.0, 0.5, 0.0, yaw_rate_radps=0.0, v_y_mps=0.0)
    for k in range(6):
        comp.step(0.1 * k, st)
    horizon = comp.horizon_s(0.5)
    assert horizon > 0.4
    assert spy.seen[-1].v_mps == pytest.approx(0.5 + horizon, abs=1e-9)


def test_the_drive_set_point_stops_at_the_reference_s_speed_ahead():
    """An inner controller that asks 1 m/s^2 for ever, the car held at 0.5 m/s (a drive that
    gives nothing: the motors at their supply): on a 1 m/s straight the set point rises 0.1 m/s
    a period until it meets the reference's highest speed ahead plus SETPOINT_LEAD_MPS, and
    stays there; the rest of the command passes. Braking passes as the inner asks it."""
    from mpc.compensation.compensator import SETPOINT_LEAD_MPS
    from mpc.vehicle import SAV_ACTUATORS

    spy = Spy(Command(1.0, 0.2))
    straight = from_segments([Segment.straight(20.0, 1.0)])
    comp = DelayUndersteerCompensator(spy, straight, drive_delay_s=SAV_ACTUATORS.drive_delay_s)
    st = State(1.0, 0.0, 0.0, 0.5, 0.0, yaw_rate_radps=0.0, v_y_mps=0.0)
    sent = [comp.step(0.1 * k, st)[0] for k in range(12)]
    assert [c.a_mps2 for c in sent[:5]] == [1.0] * 5  # 0.5 -> 1.0 m/s
    assert comp.drive.setpoint == pytest.approx(1.0 + SETPOINT_LEAD_MPS, abs=1e-12)
    assert all(c.a_mps2 == 0.0 for c in sent[6:]) and all(c.w_delta_radps > 0 for c in sent)
    spy.cmd = Command(-0.5, 0.0)
    assert comp.step(1.2, st)[0].a_mps2 == -0.5


# --------------------------------------------------------- issue 13: drive, estimate, smoothness
def _lag(t, u, tau=0.19):
    """A first-order lag's output for input u on the fine grid t (exact for u linear between
    grid points), from rest at u[0]."""
    y = np.empty_like(t)
    y[0] = u[0]
    for i in range(1, len(t)):
        h = t[i] - t[i - 1]
        r = (u[i] - u[i - 1]) / h
        y[i] = u[i] - r * tau + (y[i - 1] - u[i - 1] + r * tau) * np.exp(-h / tau)
    return y


def test_drive_model_is_the_exact_lag_of_the_delayed_set_point():
    """A constant acceleration of 0.5 m/s^2 for 0.5 s from 1 m/s: the set point ramps to
    1.25 m/s, and the model's speed is the first-order lag of the set point delayed 0.134 s.
    The model integrates exactly for an input linear over each 5 ms step; the delayed set
    point's two kinks fall inside steps, where the linear input is off by at most
    |slope change| h / 4 = 6e-4 m/s for h = 5 ms, which moves the lag's output by at most that
    times h / tau: 2e-5 m/s, the tolerance."""
    from mpc.compensation.compensator import DriveModel

    dm = DriveModel(0.1, 0.134, 0.19)
    dm.reset(0.0, 1.0)
    for k in range(5):
        dm.advance(0.1 * k)
        dm.send(0.1 * k, 0.5)
    assert dm.setpoint == pytest.approx(1.25)
    for k in range(5, 25):
        dm.advance(0.1 * k)
        dm.send(0.1 * k, 0.0)
    t = np.linspace(0.0, 2.5, 2501)
    y = _lag(t, 1.0 + 0.5 * np.clip(t - 0.134, 0.0, 0.5))  # of the delayed set point
    dm.advance(2.4)
    assert dm.speed == pytest.approx(float(np.interp(2.4, t, y)), abs=2e-5)
    # The prediction uses the commands already sent alone: after two of them (at 0 and 0.1 s)
    # the set point holds at 1.1 m/s, and the model's speed follows its lag (the compensator
    # reads it on RK4's grid, mpc.compensation.compensation_compiled.drive_speeds).
    from mpc.compensation import compensation_compiled as cc

    dm2 = DriveModel(0.1, 0.134, 0.19)
    dm2.reset(0.0, 1.0)
    dm2.send(0.0, 0.5)
    dm2.advance(0.1)
    dm2.send(0.1, 0.5)
    grid = np.empty(19)  # 0.1 + 0.05 i, i = 0..18: to 1.0 s
    cc.drive_speeds(dm2.speed, 0.1, 0.9, dm2.sent(), dm2.delay_s, 0.1, dm2.tau_s, 0.005, 0.0,
                    0.1, 0.1, 19, grid)
    y2 = _lag(t, 1.0 + 0.5 * np.clip(t - 0.134, 0.0, 0.2))
    for i, tq in ((0, 0.1), (4, 0.3), (10, 0.6), (18, 1.0)):
        assert grid[i] == pytest.approx(float(np.interp(tq, t, y2)), abs=2e-5)


@pytest.mark.parametrize("scales", [(0.7, 0.8), (1.0, 1.0), (1.4, 1.3)])
def test_the_stiffness_estimate_learns_on_a_slalom(scales):
    """A single-track car whose axles are ``scales`` times the identified ones (the tests'
    oracle model, tests/oracles/compensation.one_period), steered through a slalom with no steady
    turn at all: the estimate, from (1, 1), finds both scales within 0.5 % after 3 s (the data
    come from the estimator's own model, so only the regression's convergence is tested), and
    on a straight afterwards it holds them."""
    from mpc.compensation.compensator import StiffnessEstimator
    from tests.oracles.compensation import line, one_period

    est = StiffnessEstimator(SAV, 0.1)
    v, vy, r = 1.2, 0.0, 0.0
    d_prev = 0.0
    for k in range(60):
        d = 0.25 * np.sin(2.0 * np.pi * 0.1 * k / 2.0)  # a 2 s slalom period
        vy, r = one_period(SAV, vy, r, v, v, line(d_prev, d, 4), 0.1, 4, *scales)
        est.update(State(0.0, 0.0, 0.0, v, float(d), yaw_rate_radps=r, v_y_mps=vy))
        d_prev = d
        if k == 30:
            np.testing.assert_allclose(est.scales, scales, rtol=5e-3)
    np.testing.assert_allclose(est.scales, scales, rtol=1e-4)
    before = est.scales.copy()
    for _ in range(40):  # the straight: the car settles, the scales stay
        vy, r = one_period(SAV, vy, r, v, v, line(d_prev, 0.0, 4), 0.1, 4, *scales)
        d_prev = 0.0
        est.update(State(0.0, 0.0, 0.0, v, 0.0, yaw_rate_radps=r, v_y_mps=vy))
    np.testing.assert_allclose(est.scales, before, rtol=1e-6)


@pytest.mark.parametrize("from_start", [False, True])
def test_the_known_tyres_oracle_takes_over_at_the_first_sample_or_the_start(from_start):
    """``tyres_known`` (a diagnostic, scripts/robustness.py) leaves the nominal model in place
    until the estimate's first sample, as the estimate would have it, and is the known scales
    exactly from then on: on a straight nothing is learnt, so nothing is known; the first
    period of a slalom's steering is the first sample. With ``tyres_known_from_start`` the
    known scales hold from the first step, on the straight too. Bad scales are refused, and
    so is the start without the scales."""
    from mpc.compensation.compensator import StiffnessEstimator
    from tests.oracles.compensation import line, one_period

    est = StiffnessEstimator(SAV, 0.1, known=(0.6, 0.7), known_from_start=from_start)
    before = (0.6, 0.7) if from_start else (1.0, 1.0)
    assert tuple(est.scales) == before
    v, vy, r, d_prev = 1.2, 0.0, 0.0, 0.0
    for _ in range(10):  # a straight: no sample
        est.update(State(0.0, 0.0, 0.0, v, 0.0, yaw_rate_radps=0.0, v_y_mps=0.0))
    assert est.samples == 0 and tuple(est.scales) == before
    for k in range(1, 20):
        d = 0.25 * np.sin(2.0 * np.pi * 0.1 * k / 2.0)
        vy, r = one_period(SAV, vy, r, v, v, line(d_prev, d, 4), 0.1, 4, 0.6, 0.7)
        est.update(State(0.0, 0.0, 0.0, v, float(d), yaw_rate_radps=r, v_y_mps=vy))
        d_prev = d
        assert tuple(est.scales) == ((0.6, 0.7) if est.samples else before)
    assert est.samples > 0
    for bad in ((0.1, 1.0), (1.0,), 5.0):
        with pytest.raises(ValueError, match="tyres_known"):
            StiffnessEstimator(SAV, 0.1, known=bad, known_from_start=from_start)
    with pytest.raises(ValueError, match="tyres_known_from_start needs tyres_known"):
        StiffnessEstimator(SAV, 0.1, known_from_start=True)


def test_the_stiffness_estimate_does_not_walk_on_a_noisy_straight():
    """On a straight with the sensors' noise of ``--perturb noise=1`` (10 mrad/s on the yaw
    rate, 10 mm/s on v_y, 2 mrad on the wheel angle), 60 s of periods carry no information on
    the tyres, and the straight's gate (|r| < 0.1 rad/s, wheel angle moving < 0.01 rad, the
    reference asking no yaw rate) keeps the estimate at 1. Without it the estimate walked to
    the bound of 3 within 4 s (measured: (2.28, 3.0) after 40 periods): noise on the
    regression's inputs biases it. At noise=2 the
    gate lets 6 % of the periods through, and the estimate walks again (docs/robustness.md)."""
    from mpc.compensation.compensator import StiffnessEstimator

    rng = np.random.default_rng(0)
    est = StiffnessEstimator(SAV, 0.1)
    for _ in range(600):
        est.update(State(0.0, 0.0, 0.0, 1.5 + 0.01 * rng.normal(), 0.002 * rng.normal(),
                         yaw_rate_radps=0.01 * rng.normal(), v_y_mps=0.01 * rng.normal()))
    np.testing.assert_allclose(est.scales, (1.0, 1.0), atol=1e-12)
    assert est.samples == 0


def test_the_stiffness_estimate_learns_in_a_gentle_turn_the_reference_names():
    """A long, gentle turn (the yaw rate 0.07 rad/s, below the straight's gate of 0.1 rad/s)
    on a car with tyres x1.4: the measurements alone do not open the gate, so the estimate
    learns nothing (the first corners of a 1:15 oval cost 0.42 cm that way). With the yaw rate
    the reference asks there (v kappa) it learns the turn: the model's steady yaw rate at the
    wheel angle held, with the scales learnt, is the car's to 0.5 % (the regression's own
    settling after 30 periods; measured 0.002 %)."""
    from mpc.compensation import single_track as st
    from mpc.compensation.compensator import StiffnessEstimator

    P = st.pack(SAV)
    v, d = 1.8, 0.012
    r, vy = st.steady_yaw(d, v, 1.4, 1.4, P)
    assert 0.05 < r < 0.1
    meas = State(0.0, 0.0, 0.0, v, d, yaw_rate_radps=r, v_y_mps=vy)
    for r_ref, learns in ((0.0, False), (r, True)):
        est = StiffnessEstimator(SAV, 0.1)
        for _ in range(30):
            est.update(meas, r_ref)
        assert (est.samples > 0) is learns
        r_model, _ = st.steady_yaw(d, v, *(float(z) for z in est.scales), P)
        if learns:
            assert r_model == pytest.approx(r, rel=5e-3)
        else:
            np.testing.assert_allclose(est.scales, (1.0, 1.0), atol=1e-12)


@pytest.mark.parametrize("scales", [(0.6, 0.6), (1.4, 1.3), (0.8, 1.2)])
@pytest.mark.parametrize("d, v", [(0.19, 1.0), (0.05, 1.8), (0.4, 0.7)])
def test_a_start_in_a_steady_turn_reads_the_cars_tyres_at_once(scales, d, v):
    """The compensator's first measurement, of a car in its steady turn (the tests' model's,
    at wheel angle d and speed v): the estimate reads the car's tyres from it before the first
    command, both scales within 2 % and the model's yaw rate at that angle within 1 % of the
    car's (one sample against the prior of (1, 1): measured at most 1.2 % and 0.52 %, at the
    gentle turn, 1.8 m/s). Its updates are relinearised (STEADY_ITERATIONS): one linearised
    step from 1 reads 0.46 for tyres x0.6 on the plant. A first measurement on a straight
    reads nothing."""
    from mpc.compensation import single_track as st
    from mpc.compensation.compensator import StiffnessEstimator
    from tests.oracles.compensation import steady_yaw

    P = st.pack(SAV)
    r, vy = steady_yaw(SAV, d, v, *scales)
    est = StiffnessEstimator(SAV, 0.1)
    est.update(State(0.0, 0.0, 0.0, v, d, yaw_rate_radps=r, v_y_mps=vy), r)
    assert est.samples == 1
    np.testing.assert_allclose(est.scales, scales, rtol=2e-2)
    assert st.steady_yaw(d, v, *(float(z) for z in est.scales), P)[0] == pytest.approx(
        r, rel=1e-2)
    straight = StiffnessEstimator(SAV, 0.1)
    straight.update(State(0.0, 0.0, 0.0, v, 0.001, yaw_rate_radps=0.01, v_y_mps=0.0), 0.0)
    assert straight.samples == 0 and tuple(straight.scales) == (1.0, 1.0)


@pytest.mark.parametrize("extra", [0.0, 0.03, 0.08, 0.3, 0.45, 0.6])
def test_the_delay_estimate_finds_an_extra_latency(extra):
    """The plant's own servo (testbed.plant.lowlevel: delay, second order, limits) driven by
    random set points within its rate limit: the estimate reads its delay within 2 ms (the
    candidates are 10 ms apart and a parabola through the least-error three refines them; the
    error curve is not quite a parabola), up to 0.5 s beyond the nominal. Beyond that it reads
    its longest candidate and says the delay is beyond its range."""
    from mpc.compensation.compensator import DelayEstimator
    from testbed.plant.lowlevel import ServoParams, SteeringServo
    from tests.oracles.plant import servo_step

    servo = SteeringServo(ServoParams(49.06, 1.744, 0.184, 0.7, 3.0), 0.002,
                          extra_delay_s=extra)
    est = DelayEstimator(0.1, 0.184)
    est.reset(0.0)
    sp, rng = 0.0, np.random.default_rng(1)
    for k in range(300):
        w = float(np.clip(rng.normal(0.0, 1.0), -2.5, 2.5))  # within the 3 rad/s rate limit
        if abs(sp + w * 0.1) > 0.5:  # and off the angle limit
            w = float(np.clip(-sp / 0.1, -2.5, 2.5))
        est.record(0.1 * k, sp, w)
        for _ in range(50):
            servo_step(servo, w)
        sp = min(max(sp + w * 0.1, -0.7), 0.7)
        est.update(0.1 * (k + 1), servo.delta, 0.7)
    if extra <= 0.49:
        assert est.delay_s == pytest.approx(0.184 + extra, abs=2e-3)
        assert not est.beyond_range and est.settled
    else:
        assert est.delay_s == pytest.approx(max(est.candidates))
        assert est.beyond_range


def test_the_delay_estimate_waits_for_the_wheel_with_the_least_delay_consistent():
    """A set point ramping from a held turn, the servo 0.45 s slower than nominal: from the
    third moving period on (``min_samples``), while the wheel has not moved, every candidate
    at least as long as the wait fits it exactly, and the estimate is the shortest of them.
    It rises with the wait, never past the truth, and reads the truth within 2 ms once the
    wheel answers (the candidates are 10 ms apart; the parabola through the least-error three
    refines them, on the plateau's edge by up to one step: the 0.02 s band). While it rises it
    is not ``settled``
    (the tyre estimate's push trusts the servo's path only when it is)."""
    from mpc.compensation.compensator import DelayEstimator
    from testbed.plant.lowlevel import ServoParams, SteeringServo
    from tests.oracles.plant import servo_step

    truth, start = 0.184 + 0.45, 0.0294  # a wheel held in a turn: rounding differs by candidate
    servo = SteeringServo(ServoParams(49.06, 1.744, 0.184, 0.7, 3.0), 0.002, extra_delay_s=0.45)
    servo.reset(start)
    est = DelayEstimator(0.1, 0.184)
    est.reset(start)
    sp = start
    for k in range(10):
        est.record(0.1 * k, sp, 0.5)
        for _ in range(50):
            servo_step(servo, 0.5)
        sp += 0.05
        t = 0.1 * (k + 1)
        est.update(t, servo.delta, 0.7)
        if k + 1 < est.min_samples:
            assert est.delay_s == 0.184 and not est.settled
        elif abs(servo.delta - start) < 1e-9:  # still: the wait is the least delay consistent
            assert t <= est.delay_s <= t + 0.02 and est.delay_s < truth
            assert not est.settled  # it rose by a period's wait: the tyres' push waits
    assert servo.delta > start + 0.1
    assert est.delay_s == pytest.approx(truth, abs=2e-3) and not est.beyond_range


def test_the_delays_oracle_knows_it_from_the_nominal_cars_answer_on():
    """``known`` (DelayEstimator's oracle for diagnostics, the compensation's
    ``delay_known_s``): on the ramp of the test above, with the servo 0.3 s slower, the
    estimate is the estimator's own until the nominal delay (0.184 s) has passed since the set
    point first moved, the truth from then on (the first period at least 0.184 s after the
    move: 0.2 s), and settled from the period after."""
    from mpc.compensation.compensator import DelayEstimator
    from testbed.plant.lowlevel import ServoParams, SteeringServo
    from tests.oracles.plant import servo_step

    truth = 0.184 + 0.3
    servo = SteeringServo(ServoParams(49.06, 1.744, 0.184, 0.7, 3.0), 0.002, extra_delay_s=0.3)
    own, oracle = DelayEstimator(0.1, 0.184), DelayEstimator(0.1, 0.184, known=truth)
    for est in (own, oracle):
        est.reset(0.0)
    sp, seen = 0.0, []
    for k in range(8):
        for est in (own, oracle):
            est.record(0.1 * k, sp, 0.5)
        for _ in range(50):
            servo_step(servo, 0.5)
        sp += 0.05
        for est in (own, oracle):
            est.update(0.1 * (k + 1), servo.delta, 0.7)
        seen.append((oracle.delay_s, oracle.settled, own.delay_s))
    assert seen[0][0] == seen[0][2] == 0.184  # 0.1 s after the move: nothing to tell yet
    assert [d for d, _, _ in seen[1:]] == [truth] * 7
    assert not seen[1][1] and all(s for _, s, _ in seen[2:])
    assert seen[1][2] < truth  # the estimator alone knows only the wait then


def test_the_single_track_kernels_are_the_oracles():
    """mpc.compensation.single_track's kernels against their readable twins
    (tests/oracles/compensation) on random states, tyres and inputs: the model's derivative (through
    predict and one_period), the prediction (dynamic and kinematic, with and without the servo's
    lag), the steady states and the course lag. The same operations in the same order agree to
    1e-12; the steady states, solved by Newton in the kernel and by scipy's fsolve in the oracle, to
    1e-10; the course lag, linearised in closed form and by finite differences, to 1e-7."""
    from mpc.compensation import single_track as st
    from tests.oracles import compensation as ref

    P = st.pack(SAV)
    rng = np.random.default_rng(7)
    for _ in range(20):
        thf, thr = rng.uniform(0.6, 1.5, 2)
        v = float(rng.uniform(0.4, 2.2))
        vy, r, d0, d1 = rng.normal(0, 0.05), rng.normal(0, 1.0), *rng.uniform(-0.4, 0.4, 2)
        path = np.array(ref.line(d0, d1, 4)) + rng.normal(0, 0.01, 9)
        assert st.one_period(vy, r, v, v * 1.02, path, 0.1, 4, thf, thr, P) == \
            pytest.approx(ref.one_period(SAV, vy, r, v, v * 1.02, path, 0.1, 4, thf, thr),
                          rel=1e-12, abs=1e-12)
        n, h = 12, 0.025
        us, vs = rng.uniform(-0.4, 0.4, 2 * n + 1), v + rng.uniform(0, 0.1, 2 * n + 1)
        s0 = np.array([0.1, -0.2, 0.3, v, vy, r, d0])
        for dynamic, tau in ((True, 0.065), (False, 0.065), (True, 0.0)):
            np.testing.assert_allclose(st.predict(s0, us, vs, n, h, tau, dynamic, thf, thr, P),
                                       ref.predict(SAV, s0, us, vs, n, h, tau, dynamic, thf,
                                                   thr), rtol=1e-12, atol=1e-12)
        # Steady turns the car can steer (|delta| <= 0.7 rad, the steering limit): beyond it
        # the kernel's Newton is not required to converge (the compensator clips there).
        while True:
            kappa = float(rng.uniform(-2.5, 2.5))
            with warnings.catch_warnings():  # fsolve's, on the turns out of reach
                warnings.simplefilter("ignore", RuntimeWarning)
                want = ref.steady_turn(SAV, kappa, v, thf, thr)
            if abs(want[0]) <= 0.7:
                break
        np.testing.assert_allclose(st.steady_turn(kappa, v, thf, thr, P), want, atol=1e-10)
        np.testing.assert_allclose(st.steady_yaw(d0, v, thf, thr, P),
                                   ref.steady_yaw(SAV, d0, v, thf, thr), atol=1e-10)
        assert st.course_lag(v, thf, thr, P) == pytest.approx(
            ref.course_lag(SAV, min(max(v, 0.5), 2.0), thf, thr), abs=1e-7)


def test_the_differential_cuts_the_understeer():
    """With the rear differential's yaw moment the identified car needs 7 to 12 % less
    understeer steering than K_us v^2 kappa (the steady-turn fit without it read the nominal
    car's tyres as 1.10: docs/tuning.md, section 9)."""
    from mpc.compensation import single_track as st

    P = st.pack(SAV)
    for v, kappa in ((0.7, 1.4), (1.0, 1.0), (1.5, 0.5), (1.8, 0.9)):
        d, _ = st.steady_turn(kappa, v, 1.0, 1.0, P)
        linear = SAV.understeer_gradient_at(v) * v * v * kappa
        assert 0.85 < (d - np.arctan(SAV.wheelbase_m * kappa)) / linear < 0.95


def test_the_compensators_kernels_are_the_oracles():
    """mpc.compensation.compensation_compiled against tests/oracles/compensation on random
    histories: the servo's input on a grid, the drive's lag (to 1e-12: LLVM's exp against libm's),
    the delay estimator's errors and its tie rule, and one RLS update of the two tyre scales (to
    1e-10 relative: the 2 x 2 algebra in closed form against numpy's, eigenvalues included),
    with its push in closed form against a bisection; a straight's covariance cap."""
    from mpc.compensation import compensation_compiled as cc
    from mpc.compensation import single_track as st
    from tests.oracles import compensation as ref

    rng = np.random.default_rng(11)
    hist = [(0.1 * k, float(rng.uniform(-0.3, 0.3)), float(rng.normal(0, 1.0)))
            for k in range(8)]
    out = np.empty(15)
    cc.ramp_inputs(0.5, 0.05, 15, np.array(hist), 0.184, 0.1, -0.7, 0.7, 0.0, out)
    want = [ref.ramp_input(hist, 0.5 + 0.025 * i - 0.184, 0.1, -0.7, 0.7, 0.0)
            for i in range(15)]
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-15)
    sent = np.array([(0.1 * k, 1.0 + 0.05 * k, float(rng.normal(0, 0.5))) for k in range(6)])
    t_out, y_out = np.empty(200), np.empty(200)
    y, k = cc.drive_run(1.1, 0.3, 0.8, sent, 0.134, 0.1, 0.19, 0.005, t_out, y_out)
    y_ref, rows = ref.drive_run(1.1, 0.3, 0.8, sent, 0.134, 0.1, 0.19, 0.005)
    assert y == pytest.approx(y_ref, rel=1e-12) and k == len(rows)
    np.testing.assert_allclose(y_out[:k], [r[1] for r in rows], rtol=1e-12)
    from mpc.compensation.compensator import DelayEstimator

    est = DelayEstimator(0.1, 0.184)
    sp, err = est._sp.copy(), np.zeros(len(est.candidates))
    sp_list, err_ref = list(sp), err.copy()
    for _ in range(30):
        new, meas = float(rng.uniform(-0.3, 0.3)), float(rng.uniform(-0.3, 0.3))
        assert cc.delay_update(sp, new, est._w, err, 0.98, meas) == \
            ref.delay_update(sp_list, new, est._w, err_ref, 0.98, meas)
    np.testing.assert_allclose(err, err_ref, rtol=1e-12)
    P = st.pack(SAV)
    path = np.empty(9)
    for _ in range(3):
        # A set point ramping over 41 grid points (0.5 s), as the compensator's: the two
        # poles in series, in closed form, against scipy's lsim of the transfer function
        # (exact for an input linear between its samples): to its integration's 1e-9.
        us = np.cumsum(rng.uniform(-0.02, 0.03, 41))
        d0, d1 = rng.uniform(-0.4, 0.4, 2)
        miss = cc.servo_path(us, d0, d1, 0.0125, 0.0064, 0.0647, path)
        want, want_miss = ref.servo_path(us, d0, d1, 0.0125, 0.0064, 0.0647, 9)
        np.testing.assert_allclose(path, want, rtol=0, atol=1e-9)
        assert miss == pytest.approx(want_miss, abs=1e-9)
    assert cc.servo_path(path, 0.1, 0.3, 1.0, 0.0, 0.0, path) == 0.0  # no servo: the line
    np.testing.assert_allclose(path, np.linspace(0.1, 0.3, 9), rtol=1e-15)
    out, shares = np.empty(3), []
    for k in range(30):
        last = (0.01 * rng.normal(), 0.8 * rng.normal(), 1.2)
        now = (0.01 * rng.normal(), 0.8 * rng.normal(), 1.25)
        ds = np.array(ref.line(*(0.2 * rng.normal(size=2)), 4)) + rng.normal(0, 0.01, 9)
        th, cov = rng.uniform(0.7, 1.3, 2), np.diag(rng.uniform(0.01, 0.3, 2))
        th_ref, cov_ref = th.copy(), cov.copy()
        # The first ten without the push; then bounds from none to wide, the push on or off
        # by the covariance's largest eigenvalue against push_var.
        bounds = (np.full(2, np.inf) if k < 10
                  else np.array([1.0, 0.1]) * 10.0 ** rng.uniform(-4, -1))
        push_var = 0.15 if k < 25 else 1.0
        ok = cc.stiffness_update(*last, *now, ds, 0.1, 4, th, cov, 0.995, 1e-4, 10.0, 0.2,
                                 1 / 3, 3.0, P, 1e-6, bounds, push_var, out)
        ok_ref, s_ref = ref.stiffness_update(last, now, ds, SAV, 0.1, 4, th_ref, cov_ref,
                                             0.995, 1e-4, 10.0, 0.2, 1 / 3, 3.0, 1e-6, bounds,
                                             push_var)
        assert ok == ok_ref
        # The share to the bisection's 60 halvings, the scales to 1e-10 relative (1e-8 where
        # the push moved them: a share's rounding moves the scales by it times the step).
        assert out[2] == pytest.approx(s_ref, abs=1e-12)
        np.testing.assert_allclose(th, th_ref, rtol=1e-10 if s_ref == 0.0 else 1e-8)
        np.testing.assert_allclose(cov, cov_ref, rtol=1e-9, atol=1e-14)
        shares.append(s_ref)
    assert all(s == 0.0 for s in shares[:10] + shares[25:])
    assert any(0.0 < s < 1.0 for s in shares) and 1.0 in shares and 0.0 in shares[10:25]
    for _ in range(10):
        # A steady turn's sample (the car's state when the compensator starts in a turn):
        # Newton's steady state against scipy's, 1e-12 apart, through six relinearisations.
        d, v = rng.uniform(0.03, 0.5), rng.uniform(0.6, 1.9)
        r, vy = st.steady_yaw(d, v, *rng.uniform(0.5, 1.6, 2), P)
        th, cov = rng.uniform(0.7, 1.3, 2), np.diag(rng.uniform(0.01, 0.3, 2))
        th_ref, cov_ref = th.copy(), cov.copy()
        ok = cc.steady_update(vy, r, v, d, th, cov, 0.995, 1e-4, 10.0, 0.2, 1 / 3, 3.0, 6, P)
        assert ok == ref.steady_update(vy, r, v, d, SAV, th_ref, cov_ref, 0.995, 1e-4, 10.0,
                                       0.2, 1 / 3, 3.0, 6)
        np.testing.assert_allclose(th, th_ref, rtol=1e-8)
        np.testing.assert_allclose(cov, cov_ref, rtol=1e-7, atol=1e-14)
    for k in range(20):
        # The shortest of the tied delays, and a series' range: ties at the start, the middle
        # and the end, and none.
        err = rng.uniform(0.0, 1.0, 25)
        err[[3, 17, 24][k % 3] if k < 15 else 0] = -1.0
        if k % 4 == 0:
            err[20] = -1.0 + 1e-13  # within the tie of 1e-12 of the least
        assert cc.first_least(err, 1e-12) == ref.first_least(err, 1e-12)
        assert cc.span(err) == ref.span(err)
        # A record's median: odd and even counts (the record filling up), ties, one value.
        rec = np.round(err[: [1, 2, 9, 24, 25][k % 5]], 1 if k % 2 else 12)
        assert cc.median(np.ascontiguousarray(rec)) == ref.median(rec)
    for k in range(20):
        # A straight's period: the covariance forgets, its eigenvalues capped (closed form
        # against numpy's eigh, to 1e-12 of the prior), with both eigenvalues below the cap,
        # one above or both, and a diagonal one.
        a = rng.normal(size=(2, 2))
        cov = np.ascontiguousarray(0.25 * rng.uniform(0.1, 1.5) * (a @ a.T) if k < 19
                                   else np.diag([0.3, 0.05]))
        cov_ref = cov.copy()
        cc.forget_capped(cov, 0.995, 0.2)
        ref.forget_capped(cov_ref, 0.995, 0.2)
        np.testing.assert_allclose(cov, cov_ref, rtol=0, atol=1e-12 * 0.2)


def test_with_step_time_is_dataclasses_replace():
    """StepResult.with_step_time (the compensator's fast path) gives what dataclasses.replace
    gives, field for field, a new frozen object, the original unchanged."""
    import dataclasses

    from mpc.controller import Fallback, Status, StepResult

    r = StepResult(Status.INACCURATE, Fallback.SHIFTED, 0.1, 0.2, 3, 1.0, 0.01, 0.02, 1.5,
                   predicted_states=np.arange(8.0).reshape(2, 4), terminal_value=0.5,
                   message="m")
    a, b = r.with_step_time(7.0), dataclasses.replace(r, step_time_ms=7.0)
    assert type(a) is StepResult and a is not r and r.step_time_ms == 0.2
    for f in dataclasses.fields(StepResult):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        assert np.array_equal(va, vb) if isinstance(vb, np.ndarray) else va == vb, f.name
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.step_time_ms = 1.0


def test_each_built_in_is_compensated_to_its_own_model():
    """The LPV MPC and the LQR (eq. 10, small angle) get the offset to L kappa; the NMPC and
    pure pursuit (eq. 2) to atan(L kappa)."""
    from testbed.controllers import build_controllers
    from testbed.references.scenarios import scenario

    traj = scenario("circle").trajectory()
    built = build_controllers(["lpv", "lqr", "nmpc", "pure-pursuit"], traj, plant="sav")
    L = SAV.wheelbase_m
    for name, want in (("lpv", 2.0 * L), ("lqr", 2.0 * L), ("nmpc", np.arctan(2.0 * L)),
                       ("pure-pursuit", np.arctan(2.0 * L))):
        assert built[name]._model_steering(2.0) == pytest.approx(want, abs=1e-15), name


def _first_turn(servo_path: bool = True, rate_radps: float = 0.7, ramp_s: float = 0.4,
                tyres: float = 1.0, dd_sent_min_rad: float | None = None, noise: float = 0.0,
                push: bool = True, dither_radps: float = 0.0, delay_s: float = 0.0,
                known: tuple[float, float] | None = None
                ) -> list[tuple[float, float, int, int]]:
    """The tyre estimate (theta_f, theta_r, samples, pushes) after each of 30 periods of a
    steering ramp from a straight (1 m/s, ``rate_radps`` for ``ramp_s`` from t = 1 s, then
    held), through the compensation, on the plant with its tyres scaled by ``tyres``.
    ``servo_path`` False feeds the estimator the straight line between measurements;
    ``dd_sent_min_rad`` replaces the estimator's gate on the servo's input; ``noise`` is the
    sensors' (testbed.perturb, seed 0); ``push`` False turns the estimate's push off;
    ``dither_radps`` adds a steering rate of alternating sign each period (a controller's
    corrections on the straight, which tell the delay estimate the servo's delay);
    ``delay_s`` the plant's extra actuator delay (testbed.perturb); ``known`` the tyres'
    oracle (the compensation's ``tyres_known``)."""
    from mpc.compensation.compensator import DelayUndersteerCompensator
    from testbed.controllers import COMPENSATION
    from testbed.perturb import Perturbation, add_noise
    from testbed.plant import Plant
    from testbed.references.scenarios import scenario

    class Ramp:
        name = "ramp"

        def reset(self, state=None):
            pass

        def step(self, t, state):
            # t is the horizon's end: ~0.35 s on.
            w = rate_radps if 1.0 <= t - 0.35 < 1.0 + ramp_s else 0.0
            w += dither_radps * (-1.0) ** round(10.0 * t)
            return Command(0.0, w), StepResult(Status.OPTIMAL, Fallback.NONE, 0.0, 0.0, 0, 0.0,
                                               0.0, 0.0, 1.0)

    comp = DelayUndersteerCompensator(Ramp(), scenario("lane-change").trajectory(),
                                      **COMPENSATION["sav"], tyres_known=known)
    if not servo_path:
        comp._servo_inputs = lambda t: None
    if dd_sent_min_rad is not None:
        comp.estimator.dd_sent_min = dd_sent_min_rad
    if not push:
        comp.estimator.push_var = math.inf
    plant = Plant("sav", perturbation=Perturbation(tyre_stiffness=tyres, delay_s=delay_s))
    rng = np.random.default_rng(0)
    st = plant.reset(0.0, 0.0, 0.0, 1.0)
    comp.reset(add_noise(st, noise, rng))
    out = []
    for k in range(30):
        cmd, _ = comp.step(0.1 * k, add_noise(st, noise, rng))
        st = plant.step(cmd.a_mps2, cmd.w_delta_radps)
        est = comp.estimator
        out.append((float(est.scales[0]), float(est.scales[1]), est.samples, est.pushes))
    return out


def _first_turn_estimates(servo_path: bool) -> list[float]:
    """The tyre estimate (one figure, theta) after each period of :func:`_first_turn`'s ramp
    on the nominal plant."""
    return [math.sqrt(f * r) for f, r, *_ in _first_turn(servo_path)]


def test_the_first_turn_from_a_straight_reads_the_nominal_tyres():
    """The estimator's model runs from one measurement to the next along the wheel angle's
    path through the servo (compensation_compiled.servo_path), not along the straight line
    between the two: a ramp's first period moves the wheel late (the servo's lag), and the
    line, half-way at mid-period, turned the model more than the car and read softer tyres.
    On the nominal plant the estimate stays within 3 % of 1 in every period of the turn
    (measured: 0.98 to 1.00; the plant is not quite the model: it settles at 0.99); with the
    line it read 0.905 in the ramp's first period (0.83 in `lane-change`'s closed loop)."""
    shaped = _first_turn_estimates(True)
    assert min(shaped) > 0.97 and max(shaped) < 1.03
    assert min(_first_turn_estimates(False)) < 0.92


def test_a_turn_is_learnt_from_the_period_the_servo_is_driven():
    """A gentle turn's start (a ramp of 0.08 rad/s from a straight, the wheel moving 8 mrad a
    period, less than the gate's 0.01 rad, and the yaw rate under 0.1 rad/s for half a second)
    on a car with tyres x0.6. The set points the servo received (noise-free) open the gate the
    first period they move: the estimate learns at once, and by the period the measurements
    alone would first have opened the gate it reads both axles within 3 % of 0.6 (measured
    0.587, 0.607: the plant is not quite the model). With the gate on the set points off, it
    learns nothing for 5 periods (measured: the first sample at period 18 against 13)."""
    gated = _first_turn(rate_radps=0.08, ramp_s=2.0, tyres=0.6)
    blind = _first_turn(rate_radps=0.08, ramp_s=2.0, tyres=0.6, dd_sent_min_rad=math.inf)
    first_gated = next(k for k, (_, _, n, _) in enumerate(gated) if n)
    first_blind = next(k for k, (_, _, n, _) in enumerate(blind) if n)
    assert first_blind - first_gated >= 4
    assert all((f, r) == (1.0, 1.0) for f, r, *_ in blind[:first_blind])
    np.testing.assert_allclose(gated[first_blind][:2], (0.6, 0.6), rtol=0.03)


def test_the_push_floor_is_the_records_robust_sigma():
    """The push's floor (StiffnessEstimator._push_bounds) is RESIDUAL_SIGMAS robust standard
    deviations of the residual record, ROBUST_SIGMA (a normal's sigma over its median absolute
    value) times the median |residual|, plus ``model_error`` of the period's change, never below
    the trusted noise. Five periods of 40 mrad/s among 45 of 2 mrad/s (a wrong car's gentle
    steering, recorded as a straight's, among the noise) leave it at the noise's: the RMS would
    have been 12.8 mrad/s, and the floor 38. The record forgets after RESIDUAL_MEMORY periods."""
    from mpc.compensation.compensator import (
        RESIDUAL_MEMORY,
        RESIDUAL_SIGMAS,
        ROBUST_SIGMA,
        StiffnessEstimator,
    )

    est = StiffnessEstimator(SAV, 0.1)
    for k in range(45):
        est._record((-1) ** k * 0.002, (-1) ** k * 0.0002)
    for _ in range(5):
        est._record(0.04, 0.004)
    est._push_bounds(0.1, 0.01, servo_settled=True)
    np.testing.assert_allclose(est._bounds, (0.03 * 0.1 + RESIDUAL_SIGMAS * ROBUST_SIGMA * 0.002,
                                             0.03 * 0.01 + RESIDUAL_SIGMAS * ROBUST_SIGMA * 2e-4),
                               rtol=1e-12)
    for _ in range(RESIDUAL_MEMORY):
        est._record(1e-3, 1e-4)
    est._push_bounds(0.0, 0.0, servo_settled=True)
    np.testing.assert_allclose(est._bounds, (RESIDUAL_SIGMAS * ROBUST_SIGMA * 1e-3,
                                             RESIDUAL_SIGMAS * ROBUST_SIGMA * 1e-4), rtol=1e-12)
    for _ in range(RESIDUAL_MEMORY):
        est._record(0.0, 0.0)
    est._push_bounds(0.0, 0.0, servo_settled=True)  # a still record: the trusted noise
    np.testing.assert_allclose(est._bounds, (est.trust, est.trust / est.vy_weight), rtol=1e-12)


def test_the_known_tyres_oracle_waits_for_the_cars_answer():
    """The sharp ramp (0.7 rad/s) from a straight on a car with tyres x0.6, the oracle
    ``tyres_known`` in the estimate's place. The ramp's first sample is a period learnt from
    the set points alone: the wheel, behind the servo's 0.18 s delay, has not moved, and the car
    has shown nothing of its tyres. The oracle leaves the estimate's own scales in place there
    (exactly those of the run without it: 0.99994, 1.00003), and is the known scales exactly
    from the next period on, the wheel's first move. Knowing the tyres a period before that is
    knowledge no estimate can have: on `chicane` with tyres x0.6 it made 0.31 cm of max e_y,
    against 0.47 from the car's answer on (docs/robustness.md)."""
    run, own = _first_turn(tyres=0.6, known=(0.6, 0.6)), _first_turn(tyres=0.6)
    first = next(k for k, (_, _, n, _) in enumerate(run) if n)
    assert run[: first + 1] == own[: first + 1]
    assert all(tuple(x[:2]) == (0.6, 0.6) for x in run[first + 1:])


def test_no_tyre_is_learnt_from_a_wheel_the_servo_model_does_not_foretell(monkeypatch):
    """The sharp ramp (0.7 rad/s) on the nominal car with 0.3 s more steering delay than the
    compensation's model. Until the wheel answers, the set points sent, read with the delay
    estimated then (the least consistent with the wait), say the wheel should move; it does
    not, and the model's wheel misses the measured one by 17 mrad a period. Those periods are
    not learnt (StiffnessEstimator._servo_missed): the one-figure estimate stays within 1 % of
    1 (measured 0.996), where learning them read 0.82 (the yaw of a wheel that had not moved,
    taken for soft tyres; on `lemniscate` the steering chattered when the estimate came
    back). On the car with tyres x0.6 and the same delay the periods after the wheel's answer
    are learnt: within 2 % of 0.6 by the run's end (measured 0.596, 0.595). Without the delay
    nothing is left out: the estimate's samples are those of the run without the gate."""
    import mpc.compensation.compensator as comp

    def theta(run):
        return [math.sqrt(f * r) for f, r, *_ in run]

    gated = _first_turn(delay_s=0.3)
    soft = _first_turn(delay_s=0.3, tyres=0.6)
    plain = _first_turn()
    monkeypatch.setattr(comp, "SERVO_MISS_MIN_RAD", math.inf)
    ungated = _first_turn(delay_s=0.3)
    assert min(theta(gated)) > 0.99
    assert min(theta(ungated)) < 0.85
    np.testing.assert_allclose(soft[-1][:2], (0.6, 0.6), rtol=0.02)
    assert plain[-1][2] == _first_turn()[-1][2] == 18


def test_a_first_sample_is_pushed_past_its_prior_by_what_the_model_cannot_explain():
    """The gentle ramp of the test above on tyres x0.6, after a straight on which the steering
    corrects by 0.5 mrad a period (a dither of 5 mrad/s: below the gate's 2 mrad, and enough for
    the delay estimate to settle on the servo's delay). Its first sample, weighed against the
    prior alone, moves the front scale only to 0.96: the prior holds it back. The push takes it
    on until what the model leaves unexplained is within the model's own error (3 % of the
    period's change) and the floor (0.5 mrad/s, or 3 robust sigmas of the residuals recorded on
    the straight before): measured 0.616 (the plant is not quite the model: it settles at 0.59),
    so within 0.05 of 0.6, where without the push it is 0.96. On the nominal car's sharp ramp
    (0.7 rad/s) the first period, its wheel at 0.9 mrad, leaves 0.68 mrad/s of yaw rate
    unexplained (more than the floor; 85 % of the yaw rate measured) and is pushed: the front
    reads 0.92 for a period, and the one-figure estimate stays within 4 % of 1 (measured 0.966;
    without the push 0.98). Nothing is pushed with the sensors' noise at ``noise=1``, where the
    floor is the noise's, nor while the servo's delay is not settled (DelayEstimator.settled): a
    residual may then be the delay's. Without the dither the delay estimate is not settled at
    the turn's first sample, which is not pushed (its front scale 0.96); it is pushed later,
    after the estimate has settled: twice (the first push's residuals do not raise the robust
    floor; with the RMS, they held the second back), and both scales are within 2 % of the
    plant's by the end (measured 0.596, 0.600)."""
    pushed = _first_turn(rate_radps=0.08, ramp_s=2.0, tyres=0.6, dither_radps=0.005)
    held = _first_turn(rate_radps=0.08, ramp_s=2.0, tyres=0.6, dither_radps=0.005, push=False)
    first = next(k for k, (_, _, n, _) in enumerate(pushed) if n)
    assert next(k for k, (_, _, n, _) in enumerate(held) if n) == first
    assert pushed[first][3] == 1 and held[-1][3] == 0
    assert abs(pushed[first][0] - 0.6) < 0.05 and held[first][0] > 0.9
    nominal = _first_turn(dither_radps=0.005)
    assert min(math.sqrt(f * r) for f, r, *_ in nominal) > 0.96 and nominal[-1][3] == 1
    noisy = _first_turn(rate_radps=0.08, ramp_s=2.0, tyres=0.6, noise=1.0, dither_radps=0.005)
    assert noisy[-1][2] > 0 and noisy[-1][3] == 0
    undithered = _first_turn(rate_radps=0.08, ramp_s=2.0, tyres=0.6)
    assert undithered[first][3] == 0 and undithered[first][0] > 0.9
    assert undithered[-1][3] >= 1
    np.testing.assert_allclose(undithered[-1][:2], (0.6, 0.6), rtol=0.02)
    from mpc.compensation.compensator import RESIDUAL_MIN, StiffnessEstimator
    from mpc.vehicle import SAV

    est = StiffnessEstimator(SAV, 0.1)
    for _ in range(RESIDUAL_MIN):
        est._record(1e-4, 1e-5)
    est._push_bounds(0.1, 0.01, servo_settled=True)
    assert np.isfinite(est._bounds).all()
    est._push_bounds(0.1, 0.01, servo_settled=False)
    assert np.isinf(est._bounds).all()
