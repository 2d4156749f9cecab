"""The lockstep runner with a fake plant and fake controllers (no MuJoCo)."""

from __future__ import annotations

import numpy as np
import pytest

from mpc.controller import Command, Fallback, State, Status, StepResult
from mpc.models import kinematic_rk4
from mpc.reference.generators import Segment, from_segments
from testbed.runner import CSV_COLUMNS, RunConfig, Runner, summarize


class FakePlant:
    """Eq. (2) with RK4 per period; records the delays it was given."""

    control_period_s = 0.1

    def __init__(self) -> None:
        self.delays: list[float] = []
        self.cmd = (0.0, 0.0)

    def reset(self, x, y, psi, v, delta):
        self.x = np.array([x, y, psi, v, delta])
        return State(*self.x)

    def apply(self, a, w):
        self.cmd = (a, w)

    def step(self, a=None, w=None, delay_s=0.0):
        self.delays.append(delay_s)
        if delay_s:
            self.x = kinematic_rk4(self.x, self.cmd, 0.174, delay_s)
        if a is not None:
            self.cmd = (a, w)
        self.x = kinematic_rk4(self.x, self.cmd, 0.174, 0.1 - delay_s)
        return State(*self.x)


def _result(step_ms: float = 1.0, status: Status = Status.OPTIMAL) -> StepResult:
    return StepResult(status, Fallback.NONE, 0.5, step_ms, 3, 0.0, 0.0, 0.0, 1.0)


class ScriptedClock:
    """The runner's clock in these tests: it moves only when a controller says its step took
    so long (Straight.step_ms), so deadlines and measured latency do not depend on this
    machine."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class Straight:
    """Holds the wheel straight; a = 0. Its step takes ``step_ms`` on the scripted clock."""

    name = "straight"
    clock: ScriptedClock | None = None

    def __init__(self, step_ms: float = 1.0, fail_from: int | None = None,
                 raise_at: int | None = None, steer: float = 0.0) -> None:
        self.k = 0
        self.step_ms, self.fail_from = step_ms, fail_from
        self.raise_at, self.steer = raise_at, steer

    def reset(self, state):
        self.k = 0

    def step(self, t, state):
        self.k += 1
        if self.clock is not None:
            self.clock.now += self.step_ms / 1e3
        if self.raise_at is not None and self.k >= self.raise_at:
            raise RuntimeError("boom")
        bad = self.fail_from is not None and self.k >= self.fail_from
        return Command(0.0, self.steer), _result(self.step_ms,
                                                  Status.INFEASIBLE if bad else Status.OPTIMAL)


@pytest.fixture
def straight_ref():
    return from_segments([Segment.straight(3.0, 1.0)])  # 3 s at 1 m/s


def run(traj, controllers, **cfg):
    config = RunConfig(duration_s=cfg.pop("duration_s", 5.0), **cfg)
    r = Runner(traj, controllers, FakePlant, config)
    if all(type(c) is Straight for c in controllers.values()):  # their steps' times
        r.clock = ScriptedClock()
        for c in controllers.values():
            c.clock = r.clock
    return r, r.run()


def test_completes_at_the_end_of_the_reference(straight_ref):
    _, runs = run(straight_ref, {"a": Straight()})
    assert runs["a"].status == "completed"
    assert len(runs["a"].rows) == pytest.approx(31, abs=1)  # 3 m at 1 m/s, one row per 0.1 s
    row = runs["a"].rows[10]
    assert len(row) == len(CSV_COLUMNS)
    assert row.t_s == pytest.approx(1.0) and row.s_m == pytest.approx(1.0, abs=1e-6)


def test_each_controller_has_its_own_plant_and_the_others_go_on(straight_ref):
    _, runs = run(straight_ref, {"ok": Straight(), "boom": Straight(raise_at=5),
                                 "off": Straight(steer=0.5)})
    assert runs["ok"].status == "completed"
    assert runs["boom"].status == "failed" and "boom" in runs["boom"].error
    assert len(runs["boom"].rows) == 4
    assert runs["off"].status == "lost" and "beyond the bounds" in runs["off"].error


def test_failures_deadlines_and_violations_are_counted(straight_ref):
    _, runs = run(straight_ref, {"a": Straight(step_ms=150.0, fail_from=10)})
    s = summarize(runs["a"])
    n = s["steps"]
    assert s["solver_failures"] == n - 9
    assert s["deadline_misses"] == n
    assert s["constraint_violations"] == 0
    assert runs["a"].rows[-1][-1] == "infeasible"


def test_steps_at_a_limit_are_counted_as_saturated(straight_ref):
    """A command at the limit (to 1e-6) is saturated, not a violation; beyond it, both."""

    class AtLimit(Straight):
        def __init__(self, w):
            super().__init__()
            self.w = w

        def step(self, t, state):
            return Command(0.0, self.w), _result()

    # A small steering-rate limit, so that none of the cars leaves the path in the second.
    _, runs = run(straight_ref, {"at": AtLimit(0.01), "in": AtLimit(0.0099),
                                 "over": AtLimit(0.0101)},
                  duration_s=1.0, fixed_duration=True, w_max_radps=0.01)
    at, inside, over = (summarize(runs[n]) for n in ("at", "in", "over"))
    assert at["saturated_steps"] == at["steps"] == 10 and at["constraint_violations"] == 0
    assert inside["saturated_steps"] == 0
    assert over["saturated_steps"] == over["constraint_violations"] == over["steps"]


def test_a_stalled_car_does_not_complete(straight_ref):
    class Brake(Straight):
        def step(self, t, state):
            return Command(-1.0, 0.0), _result()

    _, runs = run(straight_ref, {"a": Brake()})
    assert runs["a"].status == "lost" and "did not reach the end" in runs["a"].error
    _, runs = run(straight_ref, {"a": Brake()}, fixed_duration=True, duration_s=2.0)
    assert runs["a"].status == "completed"


@pytest.mark.parametrize(("latency", "expect"), [("none", 0.0), ("measured", 0.04), (25.0, 0.025)])
def test_latency_delays_the_command_within_the_period(straight_ref, latency, expect):
    r, _ = run(straight_ref, {"a": Straight(step_ms=40.0)}, latency=latency)
    delays = r.plants["a"].delays
    assert delays[0] == pytest.approx(expect)
    assert all(d == pytest.approx(expect) for d in delays)


def test_latency_of_more_than_a_period_carries_over(straight_ref):
    r, _runs = run(straight_ref, {"a": Straight(step_ms=150.0)}, latency="measured")
    d = r.plants["a"].delays
    assert d[0] == 0.0  # nothing new arrives in the first period: the previous command holds
    assert d[1] == pytest.approx(0.05)  # the first command lands 0.15 s after t = 0


def test_interrupt_keeps_the_rows(straight_ref):
    r = Runner(straight_ref, {"a": Straight()}, FakePlant, RunConfig(duration_s=5.0))

    def stop(k, n):
        if k == 7:
            raise KeyboardInterrupt

    runs = r.run(progress=stop)
    assert runs["a"].status == "interrupted" and len(runs["a"].rows) == 7
    assert summarize(runs["a"])["status"] == "interrupted"


class InterruptedInsideC(Straight):
    """Raises what a signal's KeyboardInterrupt becomes when it lands in a Python function
    that C code called (measured: casadi's DM.__array__ inside IPOPT's step, 1 in 40 random
    SIGINT/SIGTERM/SIGHUP during a paper run): a SystemError caused by it."""

    def __init__(self, at: int) -> None:
        super().__init__()
        self.at = at

    def step(self, t, state):
        if self.k + 1 == self.at:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as ki:
                raise SystemError("<function DM.__array__> returned a result with an "
                                  "exception set") from ki
        return super().step(t, state)


def test_a_stop_that_a_library_turned_into_another_exception_is_still_a_stop(straight_ref):
    """The run ends interrupted with the rows so far, not with the controller failed; an
    exception without a KeyboardInterrupt behind it is still a failure."""
    runs = Runner(straight_ref, {"a": InterruptedInsideC(at=5), "b": Straight()}, FakePlant,
                  RunConfig(duration_s=5.0)).run()
    assert runs["a"].status == "interrupted" and runs["b"].status == "interrupted"
    assert len(runs["a"].rows) == 4
    _, runs = run(straight_ref, {"a": Straight(raise_at=3)})
    assert runs["a"].status == "failed" and "boom" in runs["a"].error


class SteadyPlant(FakePlant):
    """A FakePlant that knows the kinematic steady turn and records how it was reset."""

    def steady_steering_rad(self, kappa, v):
        return float(np.arctan(0.174 * kappa))

    def reset(self, x, y, psi, v, delta, yaw_rate=0.0):
        self.reset_args = (x, y, psi, v, delta, yaw_rate)
        return super().reset(x, y, psi, v, delta)


def test_a_run_that_starts_in_a_curve_starts_in_its_steady_turn():
    """On a circle (kappa = 1/1.5 from s = 0) a plant that knows its steady steering starts with
    it and turns at v kappa; a plant that does not starts with the wheels straight."""
    circle = from_segments([Segment.arc(1.5, 3.0, 1.0)], kappa_blend_m=0.0)
    v, kappa, _ = circle.speed_curvature(0.0)
    assert kappa == pytest.approx(1 / 1.5)
    r = Runner(circle, {"a": Straight()}, SteadyPlant, RunConfig(duration_s=0.2))
    r.run()
    *_, delta, yaw = r.plants["a"].reset_args
    assert delta == pytest.approx(np.arctan(0.174 / 1.5))
    assert yaw == pytest.approx(v * kappa)
    r = Runner(circle, {"a": Straight()}, FakePlant, RunConfig(duration_s=0.2))
    assert r.start_state()[4:] == (0.0, 0.0)


# ---------------------------------------------------------------------- timing (issue 30)
class Busy(Straight):
    """Does real numerical work in its step, timed by its own wall clock from its first line to
    its last, so that the runner's CPU window around the call holds only the call beyond it;
    records how many threads the BLAS libraries had while it ran."""

    def __init__(self) -> None:
        super().__init__()
        self.blas_threads: set[int] = set()
        self.a = np.random.default_rng(0).standard_normal((120, 120))

    def step(self, t, state):
        import time

        from threadpoolctl import threadpool_info

        t0 = time.perf_counter()
        self.blas_threads |= {p["num_threads"] for p in threadpool_info()
                              if p["user_api"] == "blas"}
        for _ in range(20):
            np.linalg.solve(self.a + 200.0 * np.eye(120), np.ones(120))
        cmd, res = super().step(t, state)
        return cmd, res.with_step_time(1e3 * (time.perf_counter() - t0))


def test_each_step_has_its_cpu_time_and_blas_runs_on_one_thread(straight_ref):
    """The runner's step_cpu_ms (time.thread_time around the step) is finite, positive and at
    most the step's wall time (since issue 33 the runner's own perf_counter, read around the
    CPU clock's window): one thread cannot use more CPU than the time that passed. The
    tolerance, 0.05 ms, is the clocks' granularity and a clock read, ten times over; a step
    in which the thread was preempted between the two clocks may be charged a switch (0.068
    ms, in one run with two CPU hogs beside it, when the wall time was the controller's), so
    the rule is held in 90 % of the steps and at the median. While the controllers run, BLAS
    has one thread (mpc.threads), whatever it had before."""
    from threadpoolctl import threadpool_info

    before = {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}
    ctrl = Busy()
    _, runs = run(straight_ref, {"a": ctrl})
    rows = runs["a"].rows
    cpu = np.array([r.step_cpu_ms for r in rows])
    wall = np.array([r.step_time_ms for r in rows])
    assert np.all(np.isfinite(cpu)) and np.all(cpu > 0.0)
    within = cpu <= wall + 0.05
    assert within.mean() >= 0.9 and np.median(cpu - wall) <= 0.05, (cpu - wall)
    assert ctrl.blas_threads == {1}
    after = {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}
    assert after == before  # restored when the run ends
    s = summarize(runs["a"])
    assert s["step_cpu_ms"]["median"] == pytest.approx(float(np.median(cpu)))


def test_the_load_is_recorded_at_the_start_and_the_end(straight_ref):
    from testbed.output.provenance import load_note

    r, _ = run(straight_ref, {"a": Straight()})
    assert r.load["cpus"] >= 1
    for k in ("start", "end"):
        assert len(r.load[k]) == 3 and all(np.isfinite(r.load[k])) and min(r.load[k]) >= 0.0
    # The note: only when the 1-minute load exceeded the CPUs, at the start or the end.
    quiet = {"cpus": 2, "start": [1.9, 5.0, 5.0], "end": [2.0, 9.0, 9.0]}
    assert load_note(quiet) is None
    busy = load_note({**quiet, "end": [3.14, 1.0, 1.0]})
    assert "(3.1) exceeded its 2 CPUs" in busy and "--latency measured" in busy
