"""The delay and understeer compensator around a controller."""

from __future__ import annotations

import numpy as np
import pytest

from mpc.compensation import DelayUndersteerCompensator
from mpc.controller import Command, Fallback, State, Status, StepResult
from mpc.generators import Segment, from_segments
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


def test_predicted_wheel_angle_follows_the_servo(arc):
    """The wheel follows the set point sent, 0.184 s late, through a 65 ms first-order lag.

    One command of w = 1 rad/s at t = 0 ramps the set point from 0 to 0.1 rad over [0, 0.1] s.
    Predicted at t = 0.1 over 0.3 s, the wheel angle at t = 0.4 s is the lag's closed-form
    response to that ramp delayed by 0.184 s, starting from the measured 0 rad.
    """
    spy = Spy(Command(0.0, 1.0))
    tau, delay = 0.065, 0.184
    comp = DelayUndersteerCompensator(spy, arc, delay_s=0.3, understeer=False,
                                      steer_delay_s=delay, servo_tau_s=tau)
    st = State(0.0, 0.0, 0.0, 1.0, 0.0)
    comp.step(0.0, st)
    spy.cmd = Command(0.0, 0.0)
    comp.step(0.1, st)
    t0, t1, t = delay, delay + 0.1, 0.4  # the ramp reaches the servo over [t0, t1]
    k = 1.0
    # Ramp response of y' = (u - y)/tau from y(t0) = 0 (the wheel is still at 0 until t0, as
    # measured at t = 0.1 < t0), then the decay toward the held 0.1 rad after t1.
    y1 = k * ((t1 - t0) - tau * (1.0 - np.exp(-(t1 - t0) / tau)))
    expected = 0.1 + (y1 - 0.1) * np.exp(-(t - t1) / tau)
    # RK4 in 25 ms steps across the input's two kinks (not on the step grid): 1e-4 rad, 0.1 %.
    assert spy.seen[-1].delta_rad == pytest.approx(expected, abs=1e-4)


def _steady_turn(radius: float, speed: float):
    """Steady state of the identified single-track model (VEHICLE.md, linear tyres, no
    differential) whose rear axle runs on a circle of ``radius`` at ``speed``: (delta, v_x,
    v_y, r). Solved here from the force and moment balances, independently of the code."""
    from scipy.optimize import fsolve

    p = SAV

    def eqs(z):
        delta, vy, r = z
        vx = np.sqrt(speed**2 - (vy - p.l_r_m * r) ** 2)
        cf, cr = (float(c) for c in SAV.cornering_stiffness(vx))  # C(v_x), as identified
        fyf = cf * (delta - np.arctan2(vy + p.l_f_m * r, vx))
        fyr = -cr * np.arctan2(vy - p.l_r_m * r, vx)
        return [fyr + fyf * np.cos(delta) - p.mass_kg * r * vx,
                p.l_f_m * fyf * np.cos(delta) - p.l_r_m * fyr, r * radius - speed]

    delta, vy, r = fsolve(eqs, [0.3, 0.0, speed / radius], xtol=1e-13)
    vx = float(np.sqrt(speed**2 - (vy - p.l_r_m * r) ** 2))
    return float(delta), vx, float(vy), float(r)


def test_steady_turn_is_predicted_on_the_arc_with_its_course(arc):
    """A car in the identified steady turn on the arc (kappa = 1, 1 m/s) stays on it over the
    prediction: the pose handed on is on the arc (e_y ~ 0), its heading is the rear axle's
    course, i.e. the path tangent (e_psi ~ 0), not the body heading psi = tangent + alpha_r.
    The steering handed on is the wheel angle less the identified understeer offset, and a steady
    arc adds no feed-forward."""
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
    k_us = float(SAV.understeer_gradient(1.0))
    # The wheel already sits at its set point, so it holds it: exact up to rounding.
    assert seen.delta_rad == pytest.approx(delta - k_us, abs=1e-12)
    assert abs(cmd.w_delta_radps) < 1e-6
    assert np.isfinite(cmd.a_mps2)


def test_horizon_adds_the_tyre_lag():
    """D(v) = delay + m v / (C_f + C_r), against VEHICLE.md's printed stiffnesses: C_f + C_r =
    1.04 + 2.10 N/rad at 0.5 m/s and 8.65 + 26.18 at 2 m/s. They are rounded to 0.01 N/rad, so
    the sum is known to 0.01, which moves m v / C by (m v / C^2) 0.01: 6e-4 s and 2e-5 s."""
    comp = DelayUndersteerCompensator(Spy(), from_segments([Segment.straight(5.0, 1.0)]),
                                      delay_s=0.28)
    m = SAV.mass_kg
    assert comp.horizon_s(0.5) - 0.28 == pytest.approx(m * 0.5 / (1.04 + 2.10), abs=6e-4)
    assert comp.horizon_s(2.0) - 0.28 == pytest.approx(m * 2.0 / (8.65 + 26.18), abs=2e-5)
    off = DelayUndersteerCompensator(Spy(), from_segments([Segment.straight(5.0, 1.0)]),
                                     delay_s=0.28, tyre_lag=False)
    assert off.horizon_s(1.0) == 0.28


def test_plain_float_tyre_figures_are_the_numpy_ones():
    """VehicleParams' plain-float stiffness and understeer gradient (the compensator's hot path)
    equal the numpy versions exactly, inside and outside the identified speed range."""
    for v in np.linspace(0.1, 2.5, 97):
        cf, cr = SAV.cornering_stiffness(v)
        assert SAV.stiffness_at(float(v)) == (float(cf), float(cr))
        assert SAV.understeer_gradient_at(float(v)) == float(SAV.understeer_gradient(v))


def test_every_command_within_the_horizon_acts_at_low_speed():
    """At 0.5 m/s the horizon is at its longest (0.28 + 0.19 s): the five commands sent in it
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
    from mpc.compensation import DriveModel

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
    # the set point holds at 1.1 m/s, and the model's speed follows its lag.
    dm2 = DriveModel(0.1, 0.134, 0.19)
    dm2.reset(0.0, 1.0)
    dm2.send(0.0, 0.5)
    dm2.advance(0.1)
    dm2.send(0.1, 0.5)
    pred = dm2.predict(0.1, 1.0)
    y2 = _lag(t, 1.0 + 0.5 * np.clip(t - 0.134, 0.0, 0.2))
    for tq in (0.1, 0.3, 0.6, 1.0):
        assert pred(tq) == pytest.approx(float(np.interp(tq, t, y2)), abs=2e-5)


@pytest.mark.parametrize("scale", [0.7, 1.0, 1.4])
def test_the_stiffness_estimate_finds_a_single_track_car(scale):
    """A single-track car with tyres scale times the identified ones, driven through steady
    turns: the estimate converges to scale, but for the prior's stated pull, and on a straight
    it holds."""
    from mpc.compensation import UndersteerEstimator

    est = UndersteerEstimator(SAV, 0.1)
    v, L = 1.2, SAV.wheelbase_m
    for kappa in (0.5, -0.8, 0.6):
        # the steady turn of the scaled car: delta = atan(L kappa) + K_us / scale v^2 kappa
        d = np.arctan(L * kappa) + SAV.understeer_gradient_at(v) / scale * v * v * kappa
        for _ in range(30):
            est.update(State(0.0, 0.0, 0.0, v, float(d), yaw_rate_radps=v * kappa, v_y_mps=0.0))
    # The prior theta = 1 pulls phi = 1/theta by at most w0 / (w0 + Sxx) of |1 - phi|.
    phi = 1.0 / scale
    pull = est._w0 / (est._w0 + est._sxx) * abs(1.0 - phi)
    assert abs(1.0 / est.theta - phi) <= pull + 1e-9
    assert est.theta == pytest.approx(scale, rel=0.05)
    before = est.theta
    for _ in range(50):
        est.update(State(0.0, 0.0, 0.0, v, 0.0, yaw_rate_radps=0.0, v_y_mps=0.0))
    assert est.theta == before


def test_smoothness_measures():
    """A steering rate flipping sign every period at +-1.5 rad/s changes by 3 rad/s per period,
    all of its power at the 5 Hz Nyquist rate; a 1 rad/s ramp over 1 s changes by 0.1."""
    from testbed.smoothness import change_rms_max, hf_share

    flip = 1.5 * (-1.0) ** np.arange(100)
    assert change_rms_max(flip, 0.1) == pytest.approx(3.0)
    assert hf_share(flip, 0.1) == pytest.approx(1.0)
    ramp = np.concatenate([np.zeros(20), np.linspace(0.0, 1.0, 11), np.ones(20)])
    assert change_rms_max(ramp, 0.1) == pytest.approx(np.sqrt(10 * 0.1**2 / 20))
    assert hf_share(ramp, 0.1) < 0.05
    assert change_rms_max([], 0.1) is None and hf_share([1.0, 1.0, 1.0, 1.0], 0.1) is None


@pytest.mark.parametrize("extra", [0.0, 0.03, 0.08])
def test_the_delay_estimate_finds_an_extra_latency(extra):
    """The plant's own servo (testbed.plant.lowlevel: delay, second order, limits) driven by
    random set points within its rate limit: the estimate reads its delay within 2 ms (the
    candidates are 10 ms apart and a parabola through the least-error three refines them; the
    error curve is not quite a parabola)."""
    from mpc.compensation import DelayEstimator
    from testbed.plant.lowlevel import ServoParams, SteeringServo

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
            servo.step(w)
        sp = min(max(sp + w * 0.1, -0.7), 0.7)
        est.update(0.1 * (k + 1), servo.delta, 0.7)
    assert est.delay_s == pytest.approx(0.184 + extra, abs=2e-3)


@pytest.mark.parametrize("options", [
    {"understeer": True, "tyre_lag": True, "drive_delay_s": 0.134},  # the sav plant's
    {"understeer": False, "servo_tau_s": 0.0},  # kinematic, no servo lag
])
def test_the_compiled_prediction_is_the_python_loop(arc, options, monkeypatch):
    """mpc.compensation_compiled (the servo's input and the drive model's speed on RK4's grid,
    the RK4 loop, the drive model's advance) against _predict's and DriveModel's readable
    loops (compiled=False): the state the inner controller sees, over 30 periods of varying
    commands, dynamic and kinematic, to 1e-12 (the same operations in the same order; the
    lag's exp is LLVM's, not libm's)."""
    import mpc.compensation_compiled as cc

    calls = []
    real = cc.rk4
    monkeypatch.setattr(cc, "rk4", lambda *a: calls.append(1) or real(*a))
    spies = [Spy(), Spy()]
    comps = [DelayUndersteerCompensator(sp, arc, delay_s=0.28, compiled=c, **options)
             for sp, c in zip(spies, (True, False), strict=True)]
    calls.clear()  # the warm-up at construction
    for k in range(30):
        for sp in spies:
            sp.cmd = Command(0.3 * np.sin(0.4 * k), 1.5 * np.cos(0.3 * k))
        st = State(0.1 * k, 0.02 * np.sin(k), 0.05 * np.cos(k), 1.0 + 0.02 * k,
                           0.1 * np.sin(0.5 * k), yaw_rate_radps=0.3 * np.sin(0.2 * k),
                           v_y_mps=0.01 * np.cos(k))
        for c in comps:
            c.step(0.1 * k, st)
    for a, b in zip(spies[0].seen, spies[1].seen, strict=True):
        np.testing.assert_allclose([a.x_m, a.y_m, a.psi_rad, a.v_mps, a.delta_rad],
                                   [b.x_m, b.y_m, b.psi_rad, b.v_mps, b.delta_rad],
                                   rtol=1e-12, atol=1e-12)
    assert len(spies[0].seen) == 30 and spies[0].seen[-1].x_m != 0.1 * 29  # it predicted
    assert len(calls) == 30  # the compiled loop ran, once a period, for the first only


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


def test_the_compiled_delay_update_is_the_numpy_one():
    """DelayEstimator.update compiled (mpc.compensation_compiled.delay_update) against its
    deque-and-numpy reference, fed the same set points and angles for 200 periods: the errors
    to 1e-12 relative (numpy's matrix-vector product may sum in another order; 11 terms of
    weights that sum to 1), the estimate to 1e-12 s, and it moved off the nominal."""
    from mpc.compensation import DelayEstimator

    ests = [DelayEstimator(0.1, 0.184, compiled=c) for c in (True, False)]
    rng = np.random.default_rng(3)
    for k in range(200):
        rate, angle = 0.8 * np.sin(0.3 * k), 0.25 * np.sin(0.3 * (k - 2.4)) + 0.001 * rng.normal()
        for e in ests:
            e.update(0.1 * k, angle, 0.35)
            e.record(0.1 * k, 0.25 * np.sin(0.3 * k), rate)
        np.testing.assert_allclose(ests[0]._err, ests[1]._err, rtol=1e-12, atol=1e-15)
        assert ests[0].delay_s == pytest.approx(ests[1].delay_s, abs=1e-12)
    assert ests[0].samples == ests[1].samples > 10
    assert abs(ests[0].delay_s - 0.184) > 0.005  # the data's delay is not the nominal
