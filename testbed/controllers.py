"""The controller names the command line takes, and how each is built."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from mpc.controller import Command, Status, StepResult
from mpc.params import TABLE1, InconsistentParametersError, MPCParams
from mpc.vehicle import SAV_ACTUATORS
from testbed.isolation import PluginProcessEnded
from testbed.isolation import short_repr as _short
from testbed.suggest import unknown

if TYPE_CHECKING:
    from mpc.controller import Controller
    from mpc.reference.trajectory import Trajectory

# The solvers are imported when a controller is built, not when the names are listed: the
# command line's parser (and `testbed --help`) reads this module.

# name -> (description, needs terminal ingredients, factory); a factory takes the reference,
# the parameters, the terminal ingredients and a solver iteration budget (None: the default).
_Factory = Callable[["Trajectory", MPCParams, object, "int | None"], "Controller"]


def _lpv(**kw) -> _Factory:
    def make(t, p, ing, max_iter):
        from mpc.lpv.controller import LPVMPC

        opts = {"max_iter": max_iter} if max_iter is not None else None
        return LPVMPC(t, p, ing, backend_options=opts, **kw)

    return make


def _nmpc(**kw) -> _Factory:
    def make(t, p, ing, max_iter):
        from mpc.nmpc.ipopt import NMPC  # CasADi is imported only when an NMPC is built

        return NMPC(t, p, **({"max_iter": max_iter} if max_iter is not None else {}), **kw)

    return make


def _rti() -> _Factory:
    def make(t, p, ing, max_iter):
        from mpc.nmpc.rti import NMPCRTI

        opts = {"max_iter": max_iter} if max_iter is not None else None
        return NMPCRTI(t, p, backend_options=opts)

    return make


def _baseline(cls: str) -> _Factory:
    def make(t, p, ing, max_iter):
        from mpc import baselines

        return getattr(baselines, cls)(t, p)

    return make


CONTROLLERS: dict[str, tuple[str, bool, _Factory]] = {
    "lpv": ("LPV MPC, DAQP, exact terminal ellipsoid (default)", True, _lpv()),
    "lpv-daqp-polytope": ("LPV MPC, DAQP, terminal polytope", True,
                          _lpv(terminal_set="polytope", name="lpv-daqp-polytope")),
    "lpv-clarabel": ("LPV MPC, Clarabel, exact terminal ellipsoid", True,
                     _lpv(backend="clarabel")),
    "lpv-osqp": ("LPV MPC, OSQP, terminal polytope", True, _lpv(backend="osqp")),
    "lpv-resched": ("LPV MPC, DAQP, rescheduled once from the plan", True,
                    _lpv(reschedule=True, name="lpv-resched")),
    "nmpc": ("NMPC, CasADi + IPOPT, expand=True", False, _nmpc()),
    "nmpc-noexpand": ("NMPC, CasADi + IPOPT, expand=False", False, _nmpc(expand=False)),
    "nmpc-rti": ("NMPC, real-time iteration (Gauss-Newton SQP, DAQP)", False, _rti()),
    "pure-pursuit": ("baseline: pure pursuit, look-ahead scheduled on speed, PI speed loop",
                     False, _baseline("PurePursuit")),
    "stanley": ("baseline: Stanley (front axle), PI speed loop", False, _baseline("Stanley")),
    "lqr": ("baseline: LQR on the LPV error model at each period's rho, unconstrained",
            False, _baseline("LQRTracker")),
}
# The NMPCs, which a parameter file's [nmpc] table tunes apart (testbed.params_file).
NMPC_NAMES = ("nmpc", "nmpc-noexpand", "nmpc-rti")
# The classic trackers (mpc.baselines), in every benchmark table beside the MPCs.
BASELINES = ("pure-pursuit", "stanley", "lqr")


def describe(name: str) -> str:
    """A controller's one-line description: the built-in's, a plug-in's origin."""
    entry = CONTROLLERS.get(name)
    if entry:
        return entry[0]
    ep = plugin_entry_points().get(name)
    if ep is not None:
        return f"plug-in {ep.value} (entry point of {_dist_name(ep)})"
    return f"plug-in {name}" if ":" in name else name


class UnbuiltController:
    """Stands in for a controller that could not be built (no terminal certificate, a solver
    that failed to load): the runner marks it ``failed`` with ``build_error`` before the first
    period and runs the others."""

    def __init__(self, name: str, error: str) -> None:
        self.name = name
        self.build_error = error

    def reset(self, state=None) -> None:
        pass

    def step(self, t_s, state):
        raise RuntimeError(self.build_error)


class UnknownControllerError(KeyError):
    """A name or plug-in that cannot be used: exit 2 with this one line."""

    def __str__(self) -> str:
        return str(self.args[0])


# ------------------------------------------------------------------ plug-ins (docs/controllers.md)
ENTRY_POINT_GROUP = "testbed.controllers"
_entry_points: dict | None = None
_left_out: dict[str, str] = {}  # installed names that cannot be used, with why
_resolved: dict[str, Callable] = {}


def _dist_name(ep) -> str:
    dist = getattr(ep, "dist", None)
    return dist.name if dist is not None else "an installed package"


def plugin_entry_points() -> dict:
    """The installed packages' controllers (entry-point group ``testbed.controllers``) by
    name. Left out (:func:`left_out_entry_points` says why): a name a built-in controller has
    (not theirs to take), and one that cannot name a controller's files or reads as
    ``module:callable``, which ``--controllers`` would refuse or import instead."""
    global _entry_points
    if _entry_points is None:
        from importlib.metadata import entry_points

        from testbed.output.outdir import CONTROLLER_NAME

        eps = {}
        _left_out.clear()
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            if ep.name in CONTROLLERS:
                _left_out[ep.name] = "a built-in controller's name"
            elif not CONTROLLER_NAME.match(ep.name) or ":" in ep.name:
                _left_out[ep.name] = ("not a name --controllers takes (letters, digits and "
                                      "_+-. only, at most 128)")
            elif ep.name not in eps:
                eps[ep.name] = ep
        _entry_points = eps
    return _entry_points


def left_out_entry_points() -> dict[str, str]:
    """The installed entry points :func:`plugin_entry_points` leaves out, with why."""
    plugin_entry_points()
    return dict(_left_out)


def _load_path(spec: str, cwd: bool = True) -> object:
    """``module:callable`` (the attribute may be dotted) imported, with the current folder
    importable as a script's own folder is (``cwd``), so a file beside the user's command
    works. A name recorded in a result folder is imported with ``cwd=False``: a folder
    received from someone else must not be able to ship the module it names."""
    import importlib
    import os
    import sys

    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise UnknownControllerError(f"--controllers: {spec!r} is not module:callable")
    here = os.getcwd()
    if cwd and here not in sys.path:
        sys.path.append(here)  # last: an installed package of the same name still wins
    try:
        obj = importlib.import_module(module)
    except (Exception, SystemExit) as exc:  # the user's module's error, said in one line
        hint = ""
        if module.endswith(".py") or "/" in module:
            hint = (" (give the module's name, not its file: mytracker:make for mytracker.py "
                    "in the current folder)")
        raise UnknownControllerError(
            f"--controllers: cannot import {module!r} for {spec!r}: "
            f"{type(exc).__name__}: {exc}{hint}") from None
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise UnknownControllerError(
                f"--controllers: {module!r} has no {attr!r} (from {spec!r})") from None
    return obj


def plugin_factory(name: str, cwd: bool = True) -> Callable:
    """The factory of a plug-in controller (an import path or an entry point's name), checked:
    callable as ``factory(reference, params)``. UnknownControllerError (exit 2) otherwise.
    ``cwd``: whether the current folder is importable for an import path (_load_path)."""
    import inspect

    if name in _resolved:
        return _resolved[name]
    if ":" in name:
        factory = _load_path(name, cwd)
        where = name
    else:
        ep = plugin_entry_points().get(name)
        if ep is None:
            known = [*CONTROLLERS, *plugin_entry_points()]
            raise UnknownControllerError(
                f"--controllers: {unknown('controller', name, known)}, or give a plug-in as "
                "module:callable")
        try:
            factory = ep.load()
        except (Exception, SystemExit) as exc:
            raise UnknownControllerError(
                f"--controllers: the entry point {name!r} ({ep.value}, from {_dist_name(ep)}) "
                f"cannot be loaded: {type(exc).__name__}: {exc}") from None
        where = f"{name} ({ep.value})"
    if not callable(factory):
        raise UnknownControllerError(
            f"--controllers: {where} is a {type(factory).__name__}, not a callable factory")
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        sig = None  # a builtin without a signature: its call will tell
    if sig is not None:
        try:
            sig.bind(object(), object())
        except TypeError as exc:
            raise UnknownControllerError(
                f"--controllers: {where} must take (reference, params), but its signature "
                f"{sig} does not ({exc})") from None
    _resolved[name] = factory
    return factory


class ContractError(RuntimeError):
    """A plug-in controller broke the interface (docs/controllers.md)."""


class _ExitCalled(BaseException):
    """``os._exit`` called by a plug-in running in this process (a BaseException, so that
    its own ``except Exception`` does not take it)."""

    def __init__(self, code: object) -> None:
        super().__init__(code)
        self.code = code


def _refuse_exit(code: object = 0) -> None:
    raise _ExitCalled(code)


def _guarded(what: str, call, *args, sys_exit_raises: bool = False):
    """``call(*args)`` of a plug-in in this process: sys.exit and os._exit become a
    ContractError (a plug-in must not end the run for everyone; os._exit ended the command
    with the plug-in's code, outside the 0/1/2 contract), and the stop signals' handlers are
    put back after it (``sys_exit_raises``: SystemExit goes on, for the factory's caller to
    say). A crash in C code still ends the process: --isolate-plugins survives that too
    (testbed.isolation)."""
    import os

    handlers = _stop_handlers()
    real_exit, os._exit = os._exit, _refuse_exit
    try:
        return call(*args)
    except SystemExit as exc:
        if sys_exit_raises:
            raise
        raise ContractError(f"{what} called sys.exit({exc.code!r})") from None
    except _ExitCalled as exc:
        raise ContractError(f"{what} called os._exit({exc.code!r})") from None
    except PluginProcessEnded as exc:
        raise ContractError(str(exc)) from None
    finally:
        os._exit = real_exit
        _restore(handlers)


MAX_REPORTED_MS = 1e9  # 11.6 days: a reported step time beyond it is not a measurement


class CheckedController:
    """A plug-in controller with its every return checked against the interface: a
    ``(Command, StepResult)`` with finite numbers. A broken return raises ContractError, which
    the runner turns into the ``failed`` status with that reason. The built-in controllers are
    not wrapped (their returns are tested)."""

    def __init__(self, inner, name: str) -> None:
        self.inner = inner
        self.name = name
        # mpc.compensation.compensator shares the inner controller's tracker when it has one.
        tracker = getattr(inner, "tracker", None)
        if tracker is not None:
            self.tracker = tracker
        est = getattr(inner, "estimates", None)
        if callable(est):
            self.estimates = est
        # The steady steering the plug-in's model holds a curve with (docs/controllers.md):
        # the compensation takes the understeer offset to it; checked like every return.
        if callable(getattr(inner, "model_steering_rad", None)):
            self.model_steering_rad = self._model_steering

    @property
    def isolated(self) -> bool:
        """Whether the plug-in runs in a process of its own (testbed.isolation)."""
        from testbed.isolation import IsolatedController

        return isinstance(self.inner, IsolatedController)

    def end_process(self) -> None:
        """End the plug-in's own process, if it runs in one: the runner does at the end of a
        run. A plug-in in this process is left as it is."""
        if self.isolated:
            self.inner.close()

    def _model_steering(self, kappa_1pm: float) -> float:
        out = _guarded("model_steering_rad", self.inner.model_steering_rad, kappa_1pm)
        try:
            d = float(out)
        except (TypeError, ValueError):
            raise ContractError(f"model_steering_rad({kappa_1pm:g}) returned "
                                f"{type(out).__name__} {_short(out)}, not a number") from None
        if not (math.isfinite(d) and abs(d) < 0.5 * math.pi):
            raise ContractError(f"model_steering_rad({kappa_1pm:g}) returned {d!r}, not a "
                                "finite angle within (-pi/2, pi/2) rad")
        return d

    def reset(self, state=None) -> None:
        _guarded("reset", self.inner.reset, state)

    def step(self, t_s, state):
        out = _guarded("step", self.inner.step, t_s, state)
        if not (isinstance(out, tuple) and len(out) == 2):
            raise ContractError(f"step returned {type(out).__name__} {_short(out)}, "
                                f"not (Command, StepResult)")
        cmd, res = out
        if not isinstance(cmd, Command):
            raise ContractError(f"step returned {type(cmd).__name__} {_short(cmd)} as its "
                                f"command, not a Command")
        if not isinstance(res, StepResult):
            raise ContractError(f"step returned {type(res).__name__} {_short(res)} as its "
                                f"result, not a StepResult")
        try:
            a, w = float(cmd.a_mps2), float(cmd.w_delta_radps)
        except (TypeError, ValueError):
            raise ContractError(f"step returned a command that is not numbers: {cmd}") from None
        if not (math.isfinite(a) and math.isfinite(w)):
            raise ContractError(f"step returned a non-finite command a={a}, w_delta={w}")
        try:
            times = float(res.solve_time_ms), float(res.step_time_ms)
            ok = isinstance(res.status, Status)
        except (TypeError, ValueError):
            times, ok = (math.nan, math.nan), False
        if not ok:
            raise ContractError(f"step returned a malformed StepResult: status {res.status!r}, "
                                f"solve_time_ms {res.solve_time_ms!r}")
        # A time is finite and not negative (the runner keeps its own clock for the deadline
        # and the latency; these are recorded, and must make statistics).
        for what, v in zip(("solve_time_ms", "step_time_ms"), times, strict=True):
            if not (math.isfinite(v) and 0.0 <= v < MAX_REPORTED_MS):
                raise ContractError(f"step returned a malformed StepResult: {what} {v!r} is "
                                    f"not a time (finite, from 0 to {MAX_REPORTED_MS:g} ms)")
        if type(cmd.a_mps2) is not float or type(cmd.w_delta_radps) is not float:
            cmd = Command(a, w)  # numpy scalars or ints: the log and the plant get floats
        return cmd, res


def checked_plugin(ctrl: object) -> CheckedController | None:
    """The checked plug-in ``ctrl`` is or holds (inside the compensation), or None: a
    built-in controller."""
    for _ in range(3):  # the controller, its compensation's inner one, and so on
        if isinstance(ctrl, CheckedController):
            return ctrl
        ctrl = getattr(ctrl, "inner", None)
    return None


def _stop_handlers() -> list:
    """The handlers of the signals that stop a run (testbed.signals), as they are now."""
    import signal

    from testbed.signals import SIGNALS

    return [(sig, signal.getsignal(sig)) for sig in SIGNALS]


def _restore(handlers: list) -> None:
    """Put back the stop signals' handlers a plug-in may have changed (one that set SIGINT and
    SIGTERM to SIG_IGN in its reset made the run unstoppable). Only the main thread may."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return
    for sig, handler in handlers:
        if handler is not None and signal.getsignal(sig) is not handler:
            signal.signal(sig, handler)


def build_plugin(name: str, traj: Trajectory, params: MPCParams, isolate: bool = False):
    """Build a plug-in controller and check it has the interface's methods; UnbuiltController
    (``failed`` before the first period) when its factory raises or returns something else.
    ``isolate``: build it in a process of its own (testbed.isolation)."""
    try:
        if isolate:
            from testbed.isolation import IsolatedController

            # Pickled to the child: its own copies of the reference and the parameters.
            ctrl = IsolatedController(name, plugin_factory(name), traj, params)
            missing, kind = ctrl.missing, ctrl.kind
        else:
            # Its own copies of the reference and the parameters: the run's (and the
            # process's, for a built-in scenario) are shared by every controller, and a
            # plug-in that wrote into their arrays changed the others' runs (issue 33: lpv's
            # max e_y went from 1.6e-5 to 1.7e-12 m in the same lockstep run).
            import copy

            ctrl = _guarded("its factory", plugin_factory(name), copy.deepcopy(traj),
                            copy.deepcopy(params), sys_exit_raises=True)
            missing = [m for m in ("reset", "step") if not callable(getattr(ctrl, m, None))]
            kind = f"{type(ctrl).__name__} {_short(ctrl)}"
    except UnknownControllerError as exc:
        return UnbuiltController(name, str(exc))
    except InconsistentParametersError:
        raise
    except (PluginProcessEnded, ContractError) as exc:  # its process ended, or os._exit
        return UnbuiltController(name, f"could not be built: {exc}")
    except (Exception, SystemExit) as exc:
        return UnbuiltController(name, f"could not be built: {type(exc).__name__}: {exc}")
    if missing:
        if isolate:  # its process goes; a plug-in's own close() is not the interface's
            ctrl.close()
        return UnbuiltController(
            name, f"could not be built: its factory returned {kind}, which has no "
                  f"{' or '.join(missing)} method")
    return CheckedController(ctrl, name)


def parse_controllers(text: str, cwd: bool = True) -> list[str]:
    """The names of ``--controllers``: built-ins, entry points' names, ``module:callable``
    paths (each plug-in imported and its factory checked now, so that a bad one is exit 2
    before any work; ``cwd`` as for plugin_factory)."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UnknownControllerError("--controllers: give at least one controller")
    from testbed.output.outdir import CONTROLLER_NAME

    for n in names:
        if n not in CONTROLLERS:
            if not CONTROLLER_NAME.match(n):
                raise UnknownControllerError(
                    f"--controllers: {n!r} cannot name a controller's files (letters, digits "
                    f"and _+-.: only, at most 128)")
            plugin_factory(n, cwd)
    if len(set(names)) != len(names):
        raise UnknownControllerError(f"--controllers: a controller is named twice in {text!r}")
    return names


# What each plant preset gets around every controller (mpc.compensation.compensator): the `sav` car
# has the actuator delays (mpc.vehicle.SAV_ACTUATORS: 0.184 s steering + the servo's ramp lag, the
# drive's), the identified tyres' understeer and the course's lag; `ideal` has none of them.
COMPENSATION = {"sav": {"delay_s": SAV_ACTUATORS.steer_lag_s, "understeer": True, "tyre_lag": True,
                        "drive_delay_s": SAV_ACTUATORS.drive_delay_s,
                        "drive_tau_s": SAV_ACTUATORS.drive_tau_s,
                        "estimate_understeer": True, "estimate_delay": True}, "ideal": None}


def build_controllers(
    names: list[str], traj: Trajectory, params: MPCParams = TABLE1, plant: str | None = None,
    solver_max_iter: int | None = None, compensation: dict | None = None,
    compensate_plugins: bool = False, nmpc_params: MPCParams | None = None,
    isolate_plugins: bool = False,
) -> dict[str, Controller]:
    """Build the named controllers; terminal ingredients are computed once (or cached).

    With ``plant`` ("sav" or "ideal"), each built-in controller is wrapped in the compensation
    that plant calls for (:data:`COMPENSATION`), identically for every controller, and so is
    each plug-in when ``compensate_plugins`` (the user's choice: docs/controllers.md).
    ``compensation`` overrides some of those settings (a scan's delay, say). ``nmpc_params``
    are the NMPCs' own (:data:`NMPC_NAMES`; a parameter file's ``[nmpc]`` table), ``params``
    everyone else's and theirs by default. ``isolate_plugins``: each plug-in in a process of
    its own (testbed.isolation).
    """
    from mpc.lpv.terminal import TerminalSynthesisError
    from testbed.terminal_cache import load_certificate

    ing, no_certificate = None, ""
    if any(n in CONTROLLERS and CONTROLLERS[n][1] for n in names):
        try:
            ing, _ = load_certificate(params)
        except TerminalSynthesisError as exc:
            no_certificate = f"no terminal certificate for parameters {params.name!r}: {exc}"
    comp = COMPENSATION.get(plant) if plant else None
    if comp and compensation:
        comp = {**comp, **compensation}
    out: dict[str, Controller] = {}
    for n in names:
        if n not in CONTROLLERS:
            ctrl = build_plugin(n, traj, params, isolate=isolate_plugins)
            if comp and compensate_plugins and not isinstance(ctrl, UnbuiltController):
                ctrl = wrap(ctrl, traj, params, comp)
            out[n] = ctrl
            continue
        if CONTROLLERS[n][1] and no_certificate:
            out[n] = UnbuiltController(n, no_certificate)
            continue
        own = nmpc_params if n in NMPC_NAMES and nmpc_params is not None else params
        try:
            ctrl = CONTROLLERS[n][2](traj, own, ing, solver_max_iter)
        except InconsistentParametersError:
            raise  # the reference is outside the parameters' envelope: the user's input
        except Exception as exc:  # reported as the controller's failure; the others run
            out[n] = UnbuiltController(n, f"could not be built: {type(exc).__name__}: {exc}")
            continue
        ctrl.name = n
        out[n] = wrap(ctrl, traj, params, comp) if comp else ctrl
    return out


def wrap(ctrl, traj: Trajectory, params: MPCParams, comp: dict):
    """``ctrl`` inside the delay and understeer compensation ``comp`` (:data:`COMPENSATION`'s
    settings), as every built-in controller on the ``sav`` plant is."""
    from mpc.compensation.compensator import DelayUndersteerCompensator

    return DelayUndersteerCompensator(ctrl, traj, ts=params.ts,
                                      delta_max_rad=params.delta_max_rad,
                                      w_max_radps=params.w_max_radps, **comp)
