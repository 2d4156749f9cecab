"""The lockstep loop: every controller on its own copy of the plant, advanced together.

Each controller gets its own plant, built by the same factory and reset to the same state at the
start of the reference, so the only difference between two runs is the controller. Every
control period (0.1 s), for each controller still running:

1. The runner reads its plant's state, and computes the tracking errors itself: s, e_y, e_psi
   and v_r by its own Frenet projection, not from what the controller reports.
2. The controller computes a command from the time and the state.
3. The command is applied with the chosen latency, and the plant advances one period.
4. One log row is written.

A controller stops when:
- it reaches the end of the reference (``completed``), or survives a duration the user set;
- it leaves the Frenet model's validity region (``lost``): |e_y| or |e_psi| beyond the
  scenario's bounds, or no projection at all;
- its controller or its plant raises (``failed``, with the message);
- the run's default duration (the reference's, plus slack) ends before it reaches the end
  (``lost``: a car that stalls or falls far behind has not tracked the reference).

The others go on. The runner owns the clock and the log; it knows nothing of MuJoCo and is
tested with a fake plant and a fake controller.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np

from mpc.controller import Command, Controller
from mpc.frenet import FrenetError, FrenetTracker
from mpc.reference.trajectory import Trajectory
from mpc.threads import one_thread
from testbed.controllers import ContractError, checked_plugin
from testbed.output.provenance import machine_load
from testbed.perturb import add_noise
from testbed.smoothness import command_smoothness
from testbed.stats import error_stats, time_stats


class LogRow(NamedTuple):
    """One control period of one controller, as its CSV has it (SI units): the state the
    controller saw (before noise), the runner's own Frenet errors, the command, the
    controller's solve time and solver status, and the step's wall and CPU time as the runner
    measured them around the controller's step (``step_time_ms``: time.perf_counter, which
    decides the deadline misses and ``--latency measured``; ``step_cpu_ms``: the thread's CPU
    time, with the numerical libraries held to one thread, so that it holds all of the step's
    work; a busy machine's waits are in the wall time only). ``solve_time_ms`` is the
    controller's own figure, checked to be a finite time."""

    t_s: float
    x_m: float
    y_m: float
    psi_rad: float
    v_mps: float
    delta_rad: float
    s_m: float
    e_y_m: float
    e_psi_rad: float
    v_ref_mps: float
    a_mps2: float
    w_delta_radps: float
    solve_time_ms: float
    step_time_ms: float
    step_cpu_ms: float
    status: str


CSV_COLUMNS = LogRow._fields


class RunStatus(enum.StrEnum):
    """How a controller's run ended (docs/contract.md, ``status``); a StrEnum, so it is its
    own value in JSON and text."""

    RUNNING = "running"
    COMPLETED = "completed"
    LOST = "lost"
    FAILED = "failed"
    INTERRUPTED = "interrupted"


class PlantLike(Protocol):
    control_period_s: float

    def reset(self, x: float, y: float, psi: float, v: float, delta: float): ...
    # Optional: steady_steering_rad(kappa, v) -> float, and then reset(..., yaw_rate=...);
    # steady_turn(kappa, v) -> SteadyTurn | None and reset_turn(x, y, psi, turn) (Plant's).

    def step(self, a_mps2: float, w_delta_radps: float, delay_s: float = 0.0): ...

    def apply(self, a_mps2: float, w_delta_radps: float) -> None: ...


# A reference that ends at rest is completed by a car standing still (below STOP_SPEED_MPS)
# within STOP_TOLERANCE_M of its end: half the lateral error box of Table 1, and about the
# standstill resolution of the rear wheels' speed loop.
STOP_TOLERANCE_M = 0.05
STOP_SPEED_MPS = 0.02


def default_duration_s(traj: Trajectory) -> float:
    """A run's default length (s): the reference's duration, with slack for a car that lags
    behind its time law (25 % and 2 s)."""
    return 1.25 * traj.duration_s + 2.0


@dataclass(frozen=True)
class RunConfig:
    """How a run goes: its length, the latency model and the limits it checks."""

    duration_s: float
    latency: str | float = "none"  # "none", "measured", or a fixed delay in ms
    # True when the user set the duration: surviving it is completing. Otherwise a controller
    # completes only by reaching the end of the reference, and one that has not by then is lost.
    fixed_duration: bool = False
    noise: float = 0.0  # sensor noise scale (testbed.perturb), on what controllers see
    seed: int = 0
    offset_m: float = 0.0  # initial lateral offset from the reference
    lost_e_y_m: float = 0.5
    lost_e_psi_rad: float = 1.0
    a_max_mps2: float = 1.0
    w_max_radps: float = 3.0


@dataclass
class ControllerRun:
    """One controller's run: its log rows, its end status and its counters."""

    name: str
    rows: list[LogRow] = field(default_factory=list)
    status: RunStatus = RunStatus.RUNNING
    error: str = ""
    solver_failures: int = 0
    deadline_misses: int = 0
    constraint_violations: int = 0
    saturated_steps: int = 0  # commands at an actuator limit (a or w_delta), within 1e-6
    # The plant's drive: the time (s) a rear motor has spent at its supply voltage, at each row
    # (cumulative; testbed.plant.lowlevel.DriveESC.limited_s).
    drive_limited_s: list[float] = field(default_factory=list)
    estimates: dict = field(default_factory=dict)  # what the controller estimated, at the end
    tracker: FrenetTracker | None = None  # the plant's true pose, for the log (mpc.frenet)
    _pending: list[tuple[float, Command]] = field(default_factory=list)
    _held: Command = field(default_factory=lambda: Command(0.0, 0.0))


def _latency_s(config: RunConfig, step_ms: float) -> float:
    """The computation delay of a command: none, the step's wall time ``step_ms`` as the
    runner measured it (``measured``), or the fixed number of milliseconds."""
    if config.latency == "none":
        return 0.0
    if config.latency == "measured":
        return step_ms / 1e3
    return float(config.latency) / 1e3


class Runner:
    """Run controllers in lockstep on identical plants (module docstring)."""

    def __init__(
        self,
        traj: Trajectory,
        controllers: dict[str, Controller],
        plant_factory: Callable[[], PlantLike],
        config: RunConfig,
    ) -> None:
        self.traj = traj
        self.controllers = controllers
        self.config = config
        self.plants = {name: plant_factory() for name in controllers}
        self.runs = {name: ControllerRun(name, tracker=FrenetTracker(traj))
                     for name in controllers}
        for name, ctrl in controllers.items():
            shared = getattr(ctrl, "measured_tracker", None)  # mpc.compensation.compensator
            if shared is not None and config.noise == 0.0:
                # The controller sees the true pose: one tracker answers the log's question
                # and the controller's, and the pose is projected once (mpc.frenet).
                self.runs[name].tracker = shared
            error = getattr(ctrl, "build_error", None)  # testbed.controllers.UnbuiltController
            if error:
                self.runs[name].status, self.runs[name].error = RunStatus.FAILED, error
        # Plug-ins in processes of their own (testbed.isolation): a step's CPU time is also
        # the child's.
        self._isolated = {name: plugin.inner for name, ctrl in controllers.items()
                          if (plugin := checked_plugin(ctrl)) is not None and plugin.isolated}
        first = next(iter(self.plants.values()))
        self.ts = float(first.control_period_s)
        self.load = machine_load()
        # The wall clock of each step (s): what decides deadline misses and --latency
        # measured. A test may put a scripted clock here.
        self.clock: Callable[[], float] = time.perf_counter

    def start_state(self) -> tuple[float, float, float, float, float, float]:
        """(x, y, psi, v, delta, yaw rate) at the start: on the reference (or ``offset_m`` to its
        left), at its speed, in its steady turn when it starts in a curve.

        A plant that says which steering holds a curvature (``steady_steering_rad``) starts with
        it and turns at v kappa; otherwise the wheels start straight, as a car placed by hand.
        A plant that finds its own steady turn (:meth:`start_turn`) starts in that instead
        (:meth:`start`).
        """
        r = self.traj.sample(0.0)
        psi = float(r.psi_rad)
        off = self.config.offset_m
        v, kappa, _ = self.traj.speed_curvature(0.0)
        first = next(iter(self.plants.values()))
        steady = getattr(first, "steady_steering_rad", None)
        delta, yaw_rate = (steady(kappa, v), v * kappa) if steady is not None else (0.0, 0.0)
        return (float(r.x_m) - off * math.sin(psi), float(r.y_m) + off * math.cos(psi), psi,
                float(r.v_mps), delta, yaw_rate)

    def run(self, progress: Callable[[int, int], None] | None = None) -> dict[str, ControllerRun]:
        """Run to the end. ``progress(k, n)`` is called once per period, if given.

        A KeyboardInterrupt stops the run, marks the controllers still running ``interrupted``
        and returns what was logged, so the caller can still write it.
        """
        try:
            return self._run(progress)
        finally:
            end_processes(self.controllers)

    def _run(self, progress: Callable[[int, int], None] | None) -> dict[str, ControllerRun]:
        self.load.update(machine_load())  # in place: a Setup holds this record (testbed.experiment)
        try:
            # One thread for BLAS, LAPACK and OpenMP while the controllers run (mpc.threads):
            # their matrices are small, and a step's CPU time is then all of its work.
            with one_thread(fresh=True):
                self.start()
                n = self.periods()
                for k in range(n):
                    if not self.advance(k, n):
                        break
                    if progress is not None:
                        progress(k + 1, n)
        except KeyboardInterrupt:
            for run in self.runs.values():
                if run.status is RunStatus.RUNNING:
                    run.status = RunStatus.INTERRUPTED
                    run.error = f"interrupted ({_stop_name()})"
            self._collect_estimates()
            self.load.update(machine_load(self.load))
            return self.runs
        self._collect_estimates()
        self.load.update(machine_load(self.load))
        for run in self.runs.values():
            if run.status is RunStatus.RUNNING:
                if self.config.fixed_duration:
                    run.status = RunStatus.COMPLETED
                else:
                    s = run.rows[-1].s_m if run.rows else 0.0
                    run.status = RunStatus.LOST
                    run.error = (f"did not reach the end of the reference in "
                                 f"{self.config.duration_s:.1f} s (s = {s:.2f} of "
                                 f"{self.traj.total_length_m:.2f} m)")
        return self.runs

    def start_turn(self):
        """The plant's own steady turn at the reference's start (testbed.plant.steady_turn,
        found on the first plant: every plant is the same car), or None: a straight start, a
        plant that cannot find one, or a turn it cannot hold (then its ``why`` says why, and
        the car starts as :meth:`start_state` places it)."""
        first = next(iter(self.plants.values()))
        find = getattr(first, "steady_turn", None)
        if find is None:
            return None
        v, kappa, _ = self.traj.speed_curvature(0.0)
        return find(float(kappa), float(v))

    def start(self) -> None:
        """Reset every plant to the start state and every controller still running to it."""
        x0 = self.start_state()
        held = self.start_turn()
        held = held if held is not None and held.found else None
        self.states = {}
        # One seeded noise stream per controller, so that each run repeats bit for bit.
        self._rng = {name: np.random.default_rng([self.config.seed, i])
                     for i, name in enumerate(self.plants)}
        # A yaw rate only comes from a plant that knows steady turns; others get none.
        turn = {"yaw_rate": x0[5]} if x0[5] else {}
        for name, plant in self.plants.items():
            if held is not None:
                self.states[name] = plant.reset_turn(*x0[:3], held)
            else:
                self.states[name] = plant.reset(*x0[:5], **turn)
            run = self.runs[name]
            if run.status is RunStatus.RUNNING:
                try:
                    self.controllers[name].reset(self.states[name])
                except ContractError as exc:
                    run.status, run.error = RunStatus.FAILED, f"controller {exc}"
                except Exception as exc:  # that controller failed; the others run
                    _reraise_interrupt(exc)
                    run.status, run.error = RunStatus.FAILED, f"reset raised {exc!r}"

    def periods(self) -> int:
        """How many control periods the run's duration holds."""
        return math.ceil(self.config.duration_s / self.ts - 1e-9)

    def advance(self, k: int, n: int) -> bool:
        """Control period ``k`` of ``n`` (after :meth:`start`) for every controller still
        running: False, and nothing done, when none is."""
        # k periods, to the nanosecond: the time every controller and log row is given
        # (73 * 0.1 is 7.300000000000001 in floats; the Gymnasium environment says the same).
        t = round(k * self.ts, 9)
        active = [r for r in self.runs.values() if r.status is RunStatus.RUNNING]
        if not active:
            return False
        for run in active:
            self.states[run.name] = self._tick(run, t, self.states[run.name], k == n - 1)
        return True

    def _collect_estimates(self) -> None:
        """Controllers that estimate the car (mpc.compensation.compensator) say what they found."""
        for name, ctrl in self.controllers.items():
            est = getattr(ctrl, "estimates", None)
            if callable(est):
                try:
                    self.runs[name].estimates = dict(est())
                except Exception as exc:  # reporting must not cost the run
                    self.runs[name].estimates = {"error": repr(exc)}

    def _reached_end(self, s_m: float, v_mps: float) -> bool:
        """The end of the reference: passing it, or for a reference that stops there, standing
        within STOP_TOLERANCE_M of it (a car that tracks v_r(s) -> 0 approaches its end
        without passing it)."""
        end = self.traj.total_length_m
        if self.traj.closed or self.traj.v[-1] > 0.0:
            return s_m >= end
        return s_m >= end - STOP_TOLERANCE_M and abs(v_mps) <= STOP_SPEED_MPS

    def _tick(self, run: ControllerRun, t: float, st, last: bool):
        cfg = self.config
        plant = self.plants[run.name]
        ctrl = self.controllers[run.name]
        try:
            fp = run.tracker.track(st.x_m, st.y_m, st.psi_rad)
        except FrenetError as exc:
            run.status, run.error = RunStatus.LOST, f"t = {t:.1f} s: {exc}"
            return st
        v_ref = float(self.traj.speed_curvature(fp.s_m)[0])
        seen = add_noise(st, cfg.noise, self._rng[run.name]) if cfg.noise > 0 else st
        try:
            # The runner's own clocks around the step: its wall time decides the deadline
            # misses and --latency measured, whatever the controller says of itself (a
            # plug-in's own step_time_ms is taken on its word nowhere).
            child = self._isolated.get(run.name)
            c_child = child.cpu_s if child is not None else 0.0
            w0, c0 = self.clock(), time.thread_time()
            cmd, res = ctrl.step(t, seen)
            cpu_ms = 1e3 * (time.thread_time() - c0)
            step_ms = 1e3 * (self.clock() - w0)
            if child is not None:
                cpu_ms += 1e3 * (child.cpu_s - c_child)
        except ContractError as exc:  # a plug-in's malformed return (testbed.controllers)
            run.status, run.error = RunStatus.FAILED, f"t = {t:.1f} s: controller {exc}"
            return st
        except Exception as exc:  # a controller must not raise; if it does, it failed
            _reraise_interrupt(exc)
            run.status = RunStatus.FAILED
            run.error = f"t = {t:.1f} s: controller raised {exc!r}"
            return st
        if not res.status.usable:
            run.solver_failures += 1
        if step_ms > 1e3 * self.ts:
            run.deadline_misses += 1
        a_abs, w_abs = abs(cmd.a_mps2), abs(cmd.w_delta_radps)
        if a_abs > cfg.a_max_mps2 * (1 + 1e-6) or w_abs > cfg.w_max_radps * (1 + 1e-6):
            run.constraint_violations += 1
        if a_abs >= cfg.a_max_mps2 * (1 - 1e-6) or w_abs >= cfg.w_max_radps * (1 - 1e-6):
            run.saturated_steps += 1
        run.rows.append(LogRow(
            t, st.x_m, st.y_m, st.psi_rad, st.v_mps, st.delta_rad, fp.s_m, fp.e_y_m,
            fp.e_psi_rad, v_ref, cmd.a_mps2, cmd.w_delta_radps, res.solve_time_ms,
            step_ms, cpu_ms, res.csv_status,
        ))
        drive = getattr(plant, "drive", None)
        run.drive_limited_s.append(drive.limited_s if drive is not None else 0.0)
        if abs(fp.e_y_m) > cfg.lost_e_y_m or abs(fp.e_psi_rad) > cfg.lost_e_psi_rad:
            run.status = RunStatus.LOST
            run.error = (f"t = {t:.1f} s: e_y {fp.e_y_m:.3f} m, e_psi {fp.e_psi_rad:.3f} rad "
                         f"beyond the bounds {cfg.lost_e_y_m} m, {cfg.lost_e_psi_rad} rad")
            return st
        if self._reached_end(fp.s_m, st.v_mps):
            run.status = RunStatus.COMPLETED
            return st
        # Latency: the command takes effect delay seconds after t; earlier ones hold until then.
        run._pending.append((t + _latency_s(cfg, step_ms), cmd))
        new, offset = None, 0.0
        keep = []
        for t_eff, c in run._pending:
            if t_eff <= t + 1e-12:
                run._held = c
            elif t_eff < t + self.ts - 1e-12:
                new, offset = c, t_eff - t
            else:
                keep.append((t_eff, c))
        run._pending = keep
        try:
            plant.apply(run._held.a_mps2, run._held.w_delta_radps)
            if new is None:
                st = plant.step(None, None)
            else:
                st = plant.step(new.a_mps2, new.w_delta_radps, delay_s=offset)
                run._held = new
        except Exception as exc:
            _reraise_interrupt(exc)
            run.status, run.error = RunStatus.FAILED, f"t = {t:.1f} s: plant: {exc}"
        return st


def end_processes(controllers: dict[str, Controller]) -> None:
    """End the processes of plug-ins that run in one (testbed.isolation), inside the
    compensation or not: their threads must not outlive the run."""
    for ctrl in controllers.values():
        plugin = checked_plugin(ctrl)
        if plugin is not None:
            plugin.end_process()


def _stop_name() -> str:
    """What stopped the run: the signal the command line received (SIGINT, SIGTERM, SIGHUP),
    or a KeyboardInterrupt raised otherwise (a program's own, Ctrl-C in a Python session)."""
    from testbed.signals import STOP

    return STOP.signal_seen or "KeyboardInterrupt"


def _reraise_interrupt(exc: BaseException) -> None:
    """A stop that a library turned into another exception is still a stop: a signal's
    KeyboardInterrupt raised inside a Python function that C code called (casadi's
    ``DM.__array__``, say) comes back as the SystemError "returned a result with an
    exception set", caused by it. Re-raise it, so that the run ends ``interrupted``, not with
    the controller ``failed``."""
    seen = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            raise KeyboardInterrupt from exc
        seen.add(id(e))
        e = e.__cause__ or e.__context__


# ---------------------------------------------------------------------- metrics
def summarize(run: ControllerRun, ts: float = 0.1) -> dict:
    """The contract's per-controller summary (docs/contract.md, summary.json); ``ts`` is the
    control period the rows are apart (for the commands' smoothness, testbed.smoothness)."""
    rows = run.rows
    col = {c: [r[i] for r in rows] for i, c in enumerate(CSV_COLUMNS)}
    out = {
        "status": str(run.status if run.status is not RunStatus.RUNNING
                      else RunStatus.INTERRUPTED),
        "steps": len(rows),
        "lateral_error_m": {**error_stats(col["e_y_m"]), **_where_max(col, run)},
        "heading_error_rad": error_stats(col["e_psi_rad"]),
        "speed_error_mps": error_stats(np.subtract(col["v_mps"], col["v_ref_mps"])),
        "solve_time_ms": time_stats(col["solve_time_ms"]),
        "step_time_ms": time_stats(col["step_time_ms"]),
        "step_cpu_ms": time_stats(col["step_cpu_ms"]),
        "solver_failures": run.solver_failures,
        "deadline_misses": run.deadline_misses,
        "constraint_violations": run.constraint_violations,
        "saturated_steps": run.saturated_steps,
        # How long a rear motor was at its supply voltage (s): its torque then falls short of
        # what its speed loop asks, and the differential's yaw moment with it.
        "drive_limited_s": run.drive_limited_s[-1] if run.drive_limited_s else 0.0,
        # How close the car came to its steering limit (0.7 rad): a run that reached it was
        # out of steering, whatever the controller.
        "steering_max_rad": float(np.max(np.abs(col["delta_rad"]))) if rows else None,
        "command_smoothness": command_smoothness(col["a_mps2"], col["w_delta_radps"], ts),
    }
    if run.estimates:
        out["estimates"] = run.estimates
    if run.error:
        out["error"] = run.error
    return out


# The stretch before the largest |e_y| over which the drive's limit is said (s): a turn's
# length at the campaign's speeds, over which a shortfall of yaw builds into that error.
BEFORE_MAX_S = 2.0


def _where_max(col: dict, run: ControllerRun) -> dict:
    """Where the largest |e_y| was: the time (s) and the car's arc length along the reference
    (m, the logged s_m), and how long a rear motor was at its supply voltage in the
    BEFORE_MAX_S before it (s). A campaign asks what the car was asked there: a limit put
    forward for a miss must hold where the miss is, not somewhere else on the lap."""
    if not col["e_y_m"]:
        return {"at_t_s": None, "at_s_m": None, "drive_limited_s": None}
    i = int(np.argmax(np.abs(np.asarray(col["e_y_m"], dtype=float))))
    t = col["t_s"]
    lim = run.drive_limited_s
    j = int(np.searchsorted(np.asarray(t, dtype=float), t[i] - BEFORE_MAX_S))
    before = (lim[i] - lim[j]) if len(lim) == len(t) else None
    return {"at_t_s": float(t[i]), "at_s_m": float(col["s_m"][i]), "drive_limited_s": before}


class Clock:
    """Wall time of a run, for the summary."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()

    @property
    def elapsed_s(self) -> float:
        return time.perf_counter() - self.t0
