"""``testbed bench``: every controller and LPV backend timed on the same recorded states.

1. Runs the scenario once with ``lpv`` on the chosen plant and records the measured states.
2. Replays those states, in order, through each controller. Each controller keeps its own warm
   start, as it would in a loop.
3. Repeats this ``repeats`` times; the first ``WARMUP`` steps of each pass are left out.
4. Reports the median, p95 and max of the solve time and of the step time, and each median's
   ratio to the fastest. Everything is measured in one run on one machine.
"""

from __future__ import annotations

from collections.abc import Callable

from mpc.controller import Controller, State
from mpc.params import TUNED
from testbed.controllers import build_controllers
from testbed.experiment import Experiment, run_experiment
from testbed.stats import time_stats

WARMUP = 10
MIN_TIMED = 10  # fewer timed steps per pass make no statistics
DEFAULT_CONTROLLERS = ("lpv", "lpv-daqp-polytope", "lpv-clarabel", "lpv-osqp", "lpv-resched",
                       "nmpc", "nmpc-noexpand", "nmpc-rti")


def record_states(scenario: str, plant: str, duration_s: float) -> list[State]:
    """The states ``lpv`` meets on the scenario, one per control period."""
    exp = Experiment(scenario=scenario, controllers=("lpv",), plant=plant,
                     duration_s=duration_s)
    _, runs = run_experiment(exp)
    return [State(r.x_m, r.y_m, r.psi_rad, r.v_mps, r.delta_rad) for r in runs["lpv"].rows]


def time_on_states(
    make: Callable[[], Controller], states: list[State], repeats: int, ts: float,
) -> dict:
    """Replay ``states`` in order through a fresh controller from ``make``, ``repeats`` times:
    the solve and step time statistics (the first WARMUP steps of each pass left out) and the
    count of unusable solves."""
    solve, step, fails = [], [], 0
    for _ in range(repeats):
        ctrl = make()
        for k, st in enumerate(states):
            _, res = ctrl.step(k * ts, st)
            fails += not res.status.usable
            if k >= WARMUP:
                solve.append(res.solve_time_ms)
                step.append(res.step_time_ms)
    return {"solve_time_ms": time_stats(solve), "step_time_ms": time_stats(step),
            "failures": fails}


def bench(
    scenario: str, names: list[str], plant: str, repeats: int, duration_s: float,
    progress: Callable[[str], None] | None = None,
) -> tuple[dict, int]:
    """Time each named controller on the recorded states; returns (results, state count)."""
    from testbed.scenarios import scenario as get_scenario

    traj = get_scenario(scenario).trajectory()
    states = record_states(scenario, plant, duration_s)
    if len(states) < WARMUP + MIN_TIMED:
        from testbed.csvio import InputError

        raise InputError(
            f"--duration {duration_s:g}: {len(states)} states recorded; the bench needs at least "
            f"{WARMUP + MIN_TIMED} ({WARMUP} warm-up steps and {MIN_TIMED} timed ones, "
            f"{(WARMUP + MIN_TIMED) * TUNED.ts:g} s)")
    out = {}
    for name in names:
        if progress:
            progress(name)
        out[name] = time_on_states(
            lambda n=name: build_controllers([n], traj, TUNED, plant=plant)[n], states,
            repeats, TUNED.ts)
    return out, len(states)


def table(results: dict) -> str:
    fs = min(v["solve_time_ms"]["median"] for v in results.values())
    ft = min(v["step_time_ms"]["median"] for v in results.values())
    lines = [f"{'controller':18s} {'solve med':>9s} {'p95':>8s} {'max':>8s} {'x fastest':>9s} "
             f"{'step med':>9s} {'p95':>8s} {'max':>8s} {'x fastest':>9s} {'fails':>5s}"]
    for n, v in results.items():
        s, t = v["solve_time_ms"], v["step_time_ms"]
        lines.append(f"{n:18s} {s['median']:9.4f} {s['p95']:8.4f} {s['max']:8.3f} "
                     f"{s['median'] / fs:9.1f} {t['median']:9.4f} {t['p95']:8.4f} "
                     f"{t['max']:8.3f} {t['median'] / ft:9.1f} {v['failures']:5d}")
    return "\n".join(lines)
