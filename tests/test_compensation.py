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
