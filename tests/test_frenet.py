"""mpc.frenet.FrenetTracker: following a car along the reference, one projection per pose."""

from __future__ import annotations

import numpy as np
import pytest

from mpc.frenet import FrenetError, FrenetTracker
from mpc.reference.generators import Segment, from_segments
from mpc.reference.trajectory import Trajectory
from testbed.references.scenarios import scenario


@pytest.fixture
def counted(monkeypatch):
    """The number of projections computed (Trajectory.project calls)."""
    calls = [0]
    real = Trajectory.project

    def project(self, *a, **k):
        calls[0] += 1
        return real(self, *a, **k)

    monkeypatch.setattr(Trajectory, "project", project)
    return calls


@pytest.mark.parametrize("name", ["paper", "lemniscate", "hairpin", "gipsa-track",
                                  "lane-change"])
def test_the_compiled_projection_is_its_oracle(name):
    """Trajectory.project (the kernel mpc.reference.project_compiled) against its numpy oracle
    (tests/oracles/projection.py), on closed and open paths: 300 poses up to 0.3 m off the
    path, with the previous point as the hint, with a hint 3 m away (the window misses: the
    global search), with none, and past the path's ends; the same point to 1e-12 (the same
    operations in the same order: measured exact), and the same FrenetError where the pose
    has no projection."""
    from tests.oracles import projection

    traj = scenario(name).trajectory()
    rng = np.random.default_rng(11)
    span = traj.length_m
    s = np.sort(rng.uniform(-0.2 * span if not traj.closed else 0.0, 1.2 * span, 300))
    r = traj.sample(np.clip(s, 0.0, span) if not traj.closed else s)
    off = rng.uniform(-0.3, 0.3, s.shape)
    x = r.x_m - off * np.sin(r.psi_rad)
    y = r.y_m + off * np.cos(r.psi_rad)
    psi = r.psi_rad + rng.uniform(-0.5, 0.5, s.shape)
    errors = 0
    prev = None
    for i in range(len(s)):
        for hint in (prev, None, float(s[i]) + 3.0):
            try:
                a = projection.project(traj, float(x[i]), float(y[i]), float(psi[i]), hint)
            except FrenetError as exc:
                with pytest.raises(FrenetError) as got:
                    traj.project(float(x[i]), float(y[i]), float(psi[i]), hint, 1.0)
                assert str(got.value) == str(exc)
                errors += 1
                continue
            b = traj.project(float(x[i]), float(y[i]), float(psi[i]), hint, 1.0)
            np.testing.assert_allclose(
                [b.s_m, b.e_y_m, b.e_psi_rad, b.kappa_1pm],
                [a.s_m, a.e_y_m, a.e_psi_rad, a.kappa_1pm], rtol=1e-12, atol=1e-12)
            if hint is prev:
                prev = a.s_m
    assert errors < len(s)  # most poses project


def test_the_same_pose_is_projected_once(counted):
    traj = from_segments([Segment.straight(10.0, 1.0)])
    tr = FrenetTracker(traj)
    a = tr.track(2.0, 0.1, 0.05)
    b = tr.track(2.0, 0.1, 0.05)
    assert b is a and counted[0] == 1
    c = tr.track(2.1, 0.1, 0.05)
    assert counted[0] == 2 and c.s_m == pytest.approx(2.1, abs=1e-12)
    tr.reset()
    tr.track(2.1, 0.1, 0.05)
    assert counted[0] == 3 and tr.s_m == pytest.approx(2.1, abs=1e-12)


def test_the_tracker_stays_on_its_pass_where_a_path_crosses_itself():
    """The figure eight crosses itself at its centre: a global search could jump to the
    other branch there, the hint keeps the car on its own (s increases steadily)."""
    traj = scenario("lemniscate").trajectory()
    tr = FrenetTracker(traj)
    s = np.linspace(0.0, traj.length_m, 400)
    r = traj.sample(s)
    found = [tr.track(float(x), float(y), float(p)).s_m for x, y, p in
             zip(r.x_m, r.y_m, r.psi_rad, strict=True)]
    np.testing.assert_allclose(found, s, atol=1e-6)


def test_a_pose_with_no_projection_keeps_the_hint():
    traj = from_segments([Segment.arc(3.0, np.pi / 2, 1.0)])  # radius 1.91 m
    tr = FrenetTracker(traj)
    tr.track(0.5, 0.0, 0.0)
    s = tr.s_m
    centre = traj.sample(s)
    k = centre.kappa_1pm
    n = np.array([-np.sin(centre.psi_rad), np.cos(centre.psi_rad)])
    beyond = np.array([centre.x_m, centre.y_m]) + 1.5 / k * n  # past the centre of curvature
    with pytest.raises(FrenetError):
        tr.track(float(beyond[0]), float(beyond[1]), 0.0)
    assert tr.s_m == s


def test_a_compensated_period_projects_each_pose_once(counted):
    """Runner, compensator and inner controller: the car's pose and the predicted pose, one
    projection each per period (the runner shares the compensator's tracker of the measured
    pose; the compensator shares its inner controller's tracker of the predicted pose)."""
    from testbed.experiment import Experiment, prepare

    setup = prepare(Experiment(scenario="lane-change", controllers=("lpv",), plant="sav",
                               duration_s=2.0))
    runner = setup.runner()
    counted[0] = 0
    runs = runner.run()
    steps = len(runs["lpv"].rows)
    assert steps == 20 and counted[0] == 2 * steps
