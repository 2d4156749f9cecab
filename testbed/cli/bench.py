"""``testbed bench``: every controller and LPV backend timed on the same recorded states.

1. Runs the scenario once with ``lpv`` on the chosen plant and records the measured states.
2. Replays those states, in order, through each controller. Each controller keeps its own warm
   start, as it would in a loop. The controllers are interleaved in blocks of
   :data:`BLOCK` states (each controller steps through a block, then the next controller
   through the same block, in an order that rotates every pass), so that a change of the
   machine's load touches them all alike.
3. Repeats this ``repeats`` times with freshly built controllers; the first ``WARMUP`` steps of
   each pass are left out, and the very first step after a build is reported on its own
   (``first_step_ms``: compiled code is warmed when a controller is built, never in its loop).
   With the delay compensator around a controller, its inner controller's own step is timed
   too (``inner_step_ms``).
4. Reports the median, p95 and max of the solve time and of the step's wall and CPU time (the
   process's CPU time around the call: a busy machine's waits are in the wall time only), and
   each median's ratio to the fastest; the machine's load average before and after.
"""

from __future__ import annotations

from collections.abc import Callable

from mpc.controller import Controller, MeasuredState
from mpc.params import TUNED, MPCParams
from mpc.threads import one_thread
from testbed.controllers import CONTROLLERS, build_controllers
from testbed.experiment import Experiment, prepare
from testbed.output.provenance import machine_load
from testbed.stats import time_stats

WARMUP = 10
MIN_TIMED = 10  # fewer timed steps per pass make no statistics
DEFAULT_CONTROLLERS = tuple(CONTROLLERS)  # every built-in one


def record_states(scenario: str, plant: str, duration_s: float,
                  progress: Callable[[int, int], None] | None = None) -> list:
    """The states ``lpv`` meets on the scenario, one per control period, whole: as the plant
    gave them, with the measured yaw rate and lateral velocity that the compensation's
    estimators and prediction read (a pose alone would time a step that skips them).
    ``progress(k, n)``: called after each of the run's n periods."""
    exp = Experiment(scenario=scenario, controllers=("lpv",), plant=plant,
                     duration_s=duration_s)
    setup = prepare(exp)
    ctrl, seen = setup.controllers["lpv"], []
    step = ctrl.step

    def recording(t_s, state):
        seen.append(state)
        return step(t_s, state)

    ctrl.step = recording
    setup.runner().run(progress=progress)
    return seen


BLOCK = 50  # states per block of the interleaving


def time_on_states(
    makers: dict[str, Callable[[], Controller]], states: list[MeasuredState], repeats: int,
    ts: float, tick: Callable[[int], None] | None = None,
) -> dict[str, dict]:
    """Replay ``states`` through fresh controllers from ``makers``, interleaved in blocks,
    ``repeats`` times (module docstring): per controller the solve, step (wall) and step CPU
    time statistics (the first WARMUP steps of each pass left out), the first step's time after
    a build, and the count of unusable solves. ``tick(n)``: called after each block with its
    n steps (of ``repeats * len(states) * len(makers)``)."""
    import time

    names = list(makers)
    acc = {n: {"solve": [], "step": [], "cpu": [], "first": [], "inner": [], "fails": 0}
           for n in names}
    timing = [False]  # the inner steps are recorded only for the timed states

    def clocked(inner_step, out: list):
        def step(t_s, state):
            t0 = time.perf_counter()
            r = inner_step(t_s, state)
            if timing[0]:
                out.append(1e3 * (time.perf_counter() - t0))
            return r
        return step

    for rep in range(repeats):
        _time_pass(rep, names, makers, states, acc, ts, timing, clocked, tick)
    return {n: {"solve_time_ms": time_stats(a["solve"]), "step_time_ms": time_stats(a["step"]),
                "step_cpu_ms": time_stats(a["cpu"]),
                "first_step_ms": time_stats(a["first"]),
                "inner_step_ms": time_stats(a["inner"]) if a["inner"] else None,
                "failures": a["fails"]}
            for n, a in acc.items()}


def _time_pass(rep: int, names: list[str], makers: dict, states: list, acc: dict, ts: float,
               timing: list, clocked: Callable, tick: Callable[[int], None] | None) -> None:
    """One pass of :func:`time_on_states`: fresh controllers, the blocks in rotated order."""
    ctrls = {n: makers[n]() for n in names}
    for n, ctrl in ctrls.items():
        inner = getattr(ctrl, "inner", None)  # a compensator's own controller
        if inner is not None:
            inner.step = clocked(inner.step, acc[n]["inner"])
    order = names[rep % len(names):] + names[:rep % len(names)]
    # One thread, as in a run (testbed.runner): CPU time is then all of a step's work. Set
    # after the build, whose solvers may have loaded libraries of their own.
    with one_thread(fresh=True):
        _time_blocks(order, ctrls, states, acc, ts, timing, tick)


def _time_blocks(order: list[str], ctrls: dict, states: list, acc: dict, ts: float,
                 timing: list, tick: Callable[[int], None] | None) -> None:
    import time

    for b0 in range(0, len(states), BLOCK):
        for n in order:
            ctrl, a = ctrls[n], acc[n]
            for k in range(b0, min(b0 + BLOCK, len(states))):
                timing[0] = k >= WARMUP
                # The bench's own clocks, as the runner's: a controller's word on its step
                # time is not taken (its solve time is its own figure).
                w0, c0 = time.perf_counter(), time.thread_time()
                _, res = ctrl.step(k * ts, states[k])
                cpu = time.thread_time() - c0
                wall_ms = 1e3 * (time.perf_counter() - w0)
                a["fails"] += not res.status.usable
                if k == 0:
                    a["first"].append(wall_ms)
                if k >= WARMUP:
                    a["solve"].append(res.solve_time_ms)
                    a["step"].append(wall_ms)
                    a["cpu"].append(1e3 * cpu)
            if tick is not None:  # outside the timed steps
                tick(min(b0 + BLOCK, len(states)) - b0)


def bench(
    scenario: str, names: list[str], plant: str, repeats: int, duration_s: float,
    progress: Callable[[str], None] | None = None, params: MPCParams = TUNED,
    nmpc_params: MPCParams | None = None, bars: bool = False,
) -> tuple[dict, int]:
    """Time the named controllers on the recorded states; returns (results, state count).
    ``results`` has one entry per controller and ``"load"``: the load averages (1, 5, 15
    minutes) before and after. The states are the tuned LPV MPC's run; the controllers timed
    on them have ``params`` (the NMPCs ``nmpc_params``, default the same). ``progress``: told
    each phase in a line; ``bars``: progress bars on stderr (off on a pipe) while the states
    are recorded and while they are timed."""
    from testbed.output.console import steps_progress
    from testbed.references.scenarios import scenario as get_scenario

    traj = get_scenario(scenario).trajectory()
    _enough_states(round(duration_s / params.ts), duration_s)  # before any work is done
    if progress:
        progress(f"recording the states: lpv on {scenario}, {duration_s:.1f} s simulated")
    bar = steps_progress(round(duration_s / params.ts), "recording", "periods") if bars else None
    try:
        states = record_states(scenario, plant, duration_s,
                               progress=(lambda k, n: bar.update(1)) if bar else None)
    finally:
        if bar:
            bar.close()
    _enough_states(len(states), duration_s)  # a car lost early records fewer
    if progress:
        progress(f"timing {', '.join(names)} on {len(states)} states x {repeats} passes, "
                 f"interleaved in blocks of {BLOCK} states")
    load = machine_load()
    bar = (steps_progress(repeats * len(states) * len(names), "timing", "steps") if bars
           else None)
    try:
        out = time_on_states(
            {n: (lambda n=n: build_controllers([n], traj, params, plant=plant,
                                               nmpc_params=nmpc_params)[n]) for n in names},
            states, repeats, params.ts, tick=bar.update if bar else None)
    finally:
        if bar:
            bar.close()
    load = machine_load(load)
    out["load"] = {"before": load["start"], "after": load["end"], "cpus": load["cpus"]}
    return out, len(states)


def _enough_states(n: int, duration_s: float) -> None:
    """InputError unless ``n`` states make statistics (WARMUP + MIN_TIMED)."""
    if n < WARMUP + MIN_TIMED:
        from testbed.output.csvio import InputError

        raise InputError(
            f"--duration {duration_s:g}: {n} states; the bench needs at least "
            f"{WARMUP + MIN_TIMED} ({WARMUP} warm-up steps and {MIN_TIMED} timed ones, "
            f"{(WARMUP + MIN_TIMED) * TUNED.ts:g} s)")


def table(results: dict) -> str:
    """The bench's table: per controller the solve, step (wall) and step CPU times with each
    median's ratio to the fastest, the inner controller's step and the first step after a
    build; then the load and what the columns are."""
    res = {n: v for n, v in results.items() if n != "load"}
    fs = min(v["solve_time_ms"]["median"] for v in res.values())
    ft = min(v["step_time_ms"]["median"] for v in res.values())
    fc = min(v["step_cpu_ms"]["median"] for v in res.values())
    lines = [f"{'controller':18s} {'solve med':>9s} {'p95':>8s} {'max':>8s} {'x fastest':>9s} "
             f"{'step med':>9s} {'p95':>8s} {'max':>8s} {'x fastest':>9s} {'cpu med':>8s} "
             f"{'p95':>8s} {'x fastest':>9s} {'inner med':>9s} {'x fastest':>9s} "
             f"{'1st step':>8s} {'fails':>5s}"]
    inner = [v["inner_step_ms"]["median"] for v in res.values() if v.get("inner_step_ms")]
    fi = min(inner) if inner else None
    for n, v in res.items():
        s, t, c = v["solve_time_ms"], v["step_time_ms"], v["step_cpu_ms"]
        im = v["inner_step_ms"]["median"] if v.get("inner_step_ms") else None
        inner_cols = (f"{im:9.4f} {im / fi:9.1f}" if im is not None else f"{'-':>9s} {'-':>9s}")
        lines.append(f"{n:18s} {s['median']:9.4f} {s['p95']:8.4f} {s['max']:8.3f} "
                     f"{s['median'] / fs:9.1f} {t['median']:9.4f} {t['p95']:8.4f} "
                     f"{t['max']:8.3f} {t['median'] / ft:9.1f} "
                     f"{c['median']:8.4f} {c['p95']:8.4f} {c['median'] / fc:9.1f} {inner_cols} "
                     f"{v['first_step_ms']['median']:8.3f} {v['failures']:5d}")
    if "load" in results:
        lb, la = results["load"]["before"], results["load"]["after"]
        cpus = results["load"].get("cpus")
        lines.append(f"load average (1 min) {lb[0]:.2f} before, {la[0]:.2f} after"
                     + (f", {cpus} CPUs" if cpus else "")
                     + "; solve, step: wall time; cpu: the step's CPU time (time.thread_time, "
                       "the numerical libraries on one thread); inner: the step of the "
                       "controller inside the delay compensator (wall); 1st step: the first "
                       "after a build (wall)")
    if "lpv" in res and "nmpc" in res:
        def ratio(key: str) -> float:
            return res["nmpc"][key]["median"] / res["lpv"][key]["median"]

        lines.append(f"nmpc / lpv step: CPU {ratio('step_cpu_ms'):.3g}x, wall "
                     f"{ratio('step_time_ms'):.3g}x (medians)")
    return "\n".join(lines)
