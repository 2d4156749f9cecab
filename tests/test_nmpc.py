"""The NMPC benchmark and its real-time-iteration variant, with eq. (2) as the plant (issue 5)."""

from __future__ import annotations

import numpy as np
import pytest

from mpc.controller import Fallback, State, Status
from mpc.models import kinematic_rk4
from mpc.nmpc.ipopt import NMPC, ipopt_status, physical_weights
from mpc.nmpc.rti import NMPCRTI
from mpc.params import TABLE1
from testbed.references.scenarios import scenario
from tests.test_lpv_mpc import pose_at

L = TABLE1.wheelbase_m
A_MAX, W_MAX = TABLE1.a_max_mps2, TABLE1.w_max_radps
DU = np.asarray(TABLE1.du_max) / TABLE1.ts


@pytest.fixture(scope="module")
def paper():
    return scenario("paper").trajectory()


def closed_loop(traj, ctrl, steps=None):
    r = traj.sample(0.0)
    x = np.array([float(r.x_m), float(r.y_m), float(r.psi_rad), float(r.v_mps), 0.0])
    res, cmds = [], []
    for k in range(steps or int(traj.duration_s / TABLE1.ts)):
        cmd, rr = ctrl.step(k * TABLE1.ts, State(*x))
        x = kinematic_rk4(x, [cmd.a_mps2, cmd.w_delta_radps], L, TABLE1.ts)
        res.append(rr)
        cmds.append((cmd.a_mps2, cmd.w_delta_radps))
    return res, np.array(cmds)


def assert_within_limits(res, cmds):
    # 1e-7: IPOPT's and DAQP's constraint tolerance on inputs of order 1
    assert np.abs(cmds[:, 0]).max() <= A_MAX + 1e-7
    assert np.abs(cmds[:, 1]).max() <= W_MAX + 1e-7
    assert np.all(np.abs(np.diff(cmds, axis=0)) <= DU + 1e-7)
    assert max(abs(r.e_y_m) for r in res) <= TABLE1.e_max[0]
    assert max(abs(r.e_psi_rad) for r in res) <= TABLE1.e_max[1]


@pytest.mark.parametrize(("make", "rms_bound"), [(NMPC, 0.005), (NMPCRTI, 0.010)],
                         ids=["nmpc", "nmpc-rti"])
def test_tracks_the_paper_scenario_on_the_kinematic_model(paper, make, rms_bound):
    """RMS lateral error under 5 mm for `nmpc` (issue 5), under twice that for `nmpc-rti`;
    every step optimal and every limit respected. (Its own model is the plant here, so both are
    far below the bounds.)"""
    res, cmds = closed_loop(paper, make(paper, TABLE1))
    assert all(r.status is Status.OPTIMAL and r.fallback is Fallback.NONE for r in res)
    rms = float(np.sqrt(np.mean([r.e_y_m**2 for r in res])))
    assert rms < rms_bound
    assert_within_limits(res, cmds)


def test_far_off_start_is_a_failure_not_an_exception(paper):
    """1 m off with the paper's hard error box (0.1 m): infeasible, reported, not raised."""
    hard = TABLE1.with_(soft_error_box=False)
    ctrl = NMPC(paper, hard)
    cmd, res = ctrl.step(0.0, pose_at(paper, 10.0, e_y=1.0))
    assert not res.status.usable and res.fallback is Fallback.STOP
    assert cmd.a_mps2 < 0.0
    rti = NMPCRTI(paper, hard)
    _, res = rti.step(0.0, pose_at(paper, 10.0, e_y=1.0))
    assert not res.status.usable


@pytest.mark.parametrize("make", [NMPC, NMPCRTI], ids=["nmpc", "nmpc-rti"])
def test_two_runs_are_identical(paper, make):
    _, a = closed_loop(paper, make(paper, TABLE1), steps=60)
    _, b = closed_loop(paper, make(paper, TABLE1), steps=60)
    assert np.array_equal(a, b)


def test_weights_are_the_lpv_weights_in_physical_units():
    """S^-1 Q S^-1 on the errors, T_s^2 R on (a, w): the LPV MPC's cost of the same plan."""
    qp, rp = physical_weights(TABLE1)
    e_phys = np.array([0.01, 0.02, 0.03, 0.04])
    u_phys = np.array([0.5, -1.0])
    z = e_phys / np.asarray(TABLE1.scaling)
    u11 = u_phys * TABLE1.ts
    assert e_phys @ qp @ e_phys == pytest.approx(z @ TABLE1.Q @ z)
    assert u_phys @ rp @ u_phys == pytest.approx(u11 @ TABLE1.R @ u11)


def test_ipopt_statuses_map_to_the_shared_enum():
    assert ipopt_status("Solve_Succeeded") is Status.OPTIMAL
    assert ipopt_status("Infeasible_Problem_Detected") is Status.INFEASIBLE
    assert ipopt_status("Maximum_Iterations_Exceeded") is Status.MAX_ITERATIONS
    assert ipopt_status("Restoration_Failed") is Status.FAILED


@pytest.mark.parametrize("make", [NMPC, NMPCRTI], ids=["nmpc", "nmpc-rti"])
def test_the_steering_room_is_the_lpv_mpcs(paper, make):
    """The same recovery as the LPV MPC's (tests/test_lpv_mpc.py, 5 cm off the first
    straight): with the paper's box the plan keeps within 0.1 rad of the reference's steering
    (IPOPT's and the QP's tolerance, 1e-6), with MPCParams.steering_room it steers further, up
    to the steering's limit and no more."""
    st = pose_at(paper, 1.0, e_y=0.05)
    reach = {}
    for room in (False, True):
        _, res = make(paper, TABLE1.with_(steering_room=room)).step(0.0, st)
        assert res.status.usable
        reach[room] = float(np.abs(res.predicted_states[:, 4]).max())  # (x, y, psi, v, delta)
    assert reach[False] <= 0.1 + 1e-6
    assert 0.2 < reach[True] <= 0.7 + 1e-6
