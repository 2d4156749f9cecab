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
    comp = DelayUndersteerCompensator(spy, arc, delay_s=0.0, understeer=False)
    st = State(0.3, 0.01, 0.02, 1.0, 0.05)
    cmd, _ = comp.step(0.0, st)
    assert cmd == spy.cmd
    seen = spy.seen[0]
    assert (seen.x_m, seen.y_m, seen.psi_rad, seen.v_mps, seen.delta_rad) == (0.3, 0.01, 0.02,
                                                                               1.0, 0.05)


def test_delay_prediction_uses_the_commands_in_the_pipe(arc):
    """After two commands of w = 0.5 rad/s, a 0.2 s prediction adds 0.5 * 0.2 = 0.1 rad to the
    steering and moves the car about v * 0.2 = 0.2 m ahead."""
    spy = Spy(Command(0.0, 0.5))
    comp = DelayUndersteerCompensator(spy, arc, delay_s=0.2, understeer=False)
    st = State(0.0, 0.0, 0.0, 1.0, 0.0)
    comp.step(0.0, st)
    comp.step(0.1, st)
    comp.step(0.2, st)
    seen = spy.seen[-1]
    assert seen.delta_rad == pytest.approx(0.1, abs=1e-9)
    # The heading turns by at most v tan(0.1)/L * 0.2 s = 0.115 rad over the prediction, so
    # x falls short of v * 0.2 s = 0.2 m by at most 0.2 (1 - cos 0.115) = 1.3 mm.
    assert seen.x_m == pytest.approx(0.2, abs=2e-3)


def test_understeer_offset_and_rear_slip_in_a_turn(arc):
    """In the arc (kappa = 1, v = 1) the inner controller sees the steering less the identified
    understeer offset, and the heading less the rear slip; the output adds no feed-forward in a
    steady arc."""
    spy = Spy(Command(0.0, 0.0))
    comp = DelayUndersteerCompensator(spy, arc, delay_s=0.0, understeer=True)
    s = 3.0
    r = arc.sample(s)
    st = State(float(r.x_m), float(r.y_m), float(r.psi_rad), 1.0, 0.3)
    cmd, _ = comp.step(0.0, st)
    k_us = float(SAV.understeer_gradient(1.0))
    assert spy.seen[0].delta_rad == pytest.approx(0.3 - k_us * 1.0, abs=1e-6)
    _, cr = SAV.cornering_stiffness(1.0)
    slip = SAV.mass_kg * SAV.l_f_m / (SAV.wheelbase_m * float(cr))
    assert spy.seen[0].psi_rad == pytest.approx(float(r.psi_rad) - slip, abs=1e-6)
    assert abs(cmd.w_delta_radps) < 1e-6
    assert np.isfinite(cmd.a_mps2)
