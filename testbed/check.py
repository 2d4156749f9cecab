"""``testbed.check_controller``: the plug-in interface's rules, checked on a factory before any
run, each failure named by its rule (scikit-learn's ``check_estimator`` is the model).

    from testbed import check_controller
    check_controller("mytracker:make")          # or the factory itself

The rules (docs/controllers.md), in the order they are checked:

=====================  ===========================================================================
rule                   what is checked
=====================  ===========================================================================
``factory``            ``factory(reference, params)`` returns an object with ``reset`` and ``step``
``reset twice``        ``reset(state)`` may be called twice in a row, and again after steps
``contract``           every ``step`` returns ``(Command, StepResult)`` with finite numbers of the
                       right types, and never raises or exits (testbed.controllers.CheckedController
                       enforces the same during a run)
``repeatable``         after ``reset`` the same states give the same commands, to the bit
``no clock``           the commands do not change when the clocks of the ``time`` module read
                       other times (the runner owns time: ``t_s`` is the only clock a
                       controller may read; its own step time it may measure)
``own state``          two instances stepped in turn give the commands one instance gives alone
                       (no global or class-level state shared between them)
``inputs untouched``   neither the reference's arrays, the parameters nor the states given to
                       ``step`` are changed (the plug-in is given copies: a check never
                       changes the process's own reference)
=====================  ===========================================================================

The states are those a pure-pursuit car meets on short stretches of built-in references (the
``ideal`` plant, ``duration_s`` each), replayed in order: the checks do not depend on how well
the controller tracks, only on how it behaves. A failure raises :class:`ControllerCheckError`
naming the rule, the reference and the step; a pass returns the rules checked.
"""

from __future__ import annotations

import contextlib
import copy
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import fields, is_dataclass

import numpy as np

#: The references whose states the checks replay (a lane change and a hairpin: straight,
#: turning both ways, speeding up and slowing down).
REFERENCES = ("lane-change", "hairpin")
RULES = ("factory", "reset twice", "contract", "repeatable", "no clock", "own state",
         "inputs untouched")


class ControllerCheckError(AssertionError):
    """A plug-in controller breaks a rule of the interface; ``rule`` says which."""

    def __init__(self, rule: str, detail: str) -> None:
        super().__init__(f"rule {rule!r}: {detail}")
        self.rule = rule


def check_controller(factory: Callable | str, references: tuple[str, ...] = REFERENCES,
                     duration_s: float = 4.0, params=None) -> list[str]:
    """Check ``factory`` (a callable ``factory(reference, params)``, or its ``module:callable``
    or entry point name) against the rules of the module docstring, on the states of each of
    ``references`` (built-in scenario names) for ``duration_s`` seconds; ``params`` as the run
    gives them (default the tuned set). Returns the rules passed; raises
    :class:`ControllerCheckError` at the first one broken."""
    from mpc.params import TUNED
    from testbed.controllers import plugin_factory

    make = plugin_factory(factory) if isinstance(factory, str) else factory
    if not callable(make):
        raise ControllerCheckError("factory", f"{type(make).__name__} is not callable")
    params = TUNED if params is None else params
    for name in references:
        traj, states = _states(name, duration_s)
        _check_reference(make, traj, params, states, name)
    return list(RULES)


def _states(scenario: str, duration_s: float) -> tuple:
    """The reference and the states pure pursuit meets on it (ideal plant), one per period."""
    from testbed.experiment import Experiment, prepare

    setup = prepare(Experiment(scenario=scenario, controllers=("pure-pursuit",), plant="ideal",
                               duration_s=duration_s))
    ctrl, seen = setup.controllers["pure-pursuit"], []
    step = ctrl.step

    def recording(t_s, state):
        seen.append((t_s, state))
        return step(t_s, state)

    ctrl.step = recording
    setup.runner().run()
    return setup.trajectory, seen


def _check_reference(make: Callable, shared_traj, params, states: list, where: str) -> None:
    # The plug-in gets its own copies: the scenario's reference is shared by the process
    # (cached), and a plug-in that writes into it would change every later run's.
    traj, params = copy.deepcopy(shared_traj), copy.deepcopy(params)
    before = _fingerprint(traj), _fingerprint(params)
    first = _build(make, traj, params, where)
    for _ in range(2):
        _reset(first, states[0][1], where)
    # Every drive sees the same replayed clocks, so that a controller reading them is still
    # repeatable and is caught by the clock rule, not taken for a random one.
    with _replayed_clocks(1.0e6, 1000.0):
        alone = _drive(first, states, where)
    _reset(first, states[0][1], where)
    _reset(first, states[0][1], where)  # after steps, twice
    with _replayed_clocks(1.0e6, 1000.0):
        again = _drive(first, states, where)
    _same("repeatable", alone, again, where, "after reset, the same states gave")
    _reset(first, states[0][1], where)
    with _replayed_clocks(7.0e8, 37.0):
        clocked = _drive(first, states, where)
    _same("no clock", alone, clocked, where, "with the time module's clocks elsewhere, it gave")
    a, b = _build(make, traj, params, where), _build(make, traj, params, where)
    _reset(a, states[0][1], where)
    _reset(b, states[0][1], where)
    with _replayed_clocks(1.0e6, 500.0):  # two calls a step: each instance sees the same
        in_turn = _drive_pair(a, b, states, where)
    _same("own state", alone, in_turn[0], where, "stepped in turn with a second instance, it gave")
    _same("own state", alone, in_turn[1], where, "a second instance, stepped in turn, gave")
    if (_fingerprint(traj), _fingerprint(params)) != before:
        what = "reference" if _fingerprint(traj) != before[0] else "parameters"
        raise ControllerCheckError("inputs untouched", f"on {where}: the {what} it was built "
                                   "with was changed")


def _build(make: Callable, traj, params, where: str):
    try:
        ctrl = make(traj, params)
    except (Exception, SystemExit) as exc:
        raise ControllerCheckError("factory", f"on {where}: factory(reference, params) raised "
                                   f"{type(exc).__name__}: {exc}") from None
    missing = [m for m in ("reset", "step") if not callable(getattr(ctrl, m, None))]
    if missing:
        raise ControllerCheckError("factory", f"factory(reference, params) returned "
                                   f"{type(ctrl).__name__}, which has no {' or '.join(missing)}")
    return ctrl


def _reset(ctrl, state, where: str) -> None:
    try:
        ctrl.reset(state)
    except (Exception, SystemExit) as exc:
        raise ControllerCheckError("reset twice", f"on {where}: reset(state) raised "
                                   f"{type(exc).__name__}: {exc}") from None


def _step(ctrl, k: int, t_s: float, state, where: str) -> tuple[float, float]:
    from testbed.controllers import CheckedController, ContractError

    seen = copy.deepcopy(state)
    try:
        cmd, _ = CheckedController(ctrl, "plug-in").step(t_s, state)
    except ContractError as exc:
        raise ControllerCheckError("contract", f"on {where}, step {k} (t = {t_s:g} s): "
                                   f"{exc}") from None
    except Exception as exc:  # a plug-in's own error, reported
        raise ControllerCheckError("contract", f"on {where}, step {k} (t = {t_s:g} s): step "
                                   f"raised {type(exc).__name__}: {exc}") from None
    if _fingerprint(state) != _fingerprint(seen):
        raise ControllerCheckError("inputs untouched", f"on {where}, step {k}: step changed "
                                   "the state it was given")
    return cmd.a_mps2, cmd.w_delta_radps


def _drive(ctrl, states: list, where: str) -> list[tuple[float, float]]:
    return [_step(ctrl, k, t, copy.deepcopy(s), where) for k, (t, s) in enumerate(states)]


def _drive_pair(a, b, states: list, where: str) -> tuple[list, list]:
    out_a, out_b = [], []
    for k, (t, s) in enumerate(states):
        out_a.append(_step(a, k, t, copy.deepcopy(s), where))
        out_b.append(_step(b, k, t, copy.deepcopy(s), where))
    return out_a, out_b


def _same(rule: str, want: list, got: list, where: str, what: str) -> None:
    for k, (x, y) in enumerate(zip(want, got, strict=True)):
        if x != y and not all(math.isnan(p) and math.isnan(q) for p, q in zip(x, y, strict=True)):
            raise ControllerCheckError(rule, f"on {where}, step {k}: {what} (a, w_delta) = "
                                       f"{y}, against {x} alone")


@contextlib.contextmanager
def _replayed_clocks(start_s: float, step_s: float) -> Iterator[None]:
    """The ``time`` module's clocks replaced by one that starts at ``start_s`` and moves
    ``step_s`` on at every call: the same sequence each time it is entered, and times no run
    would give. A controller that reads them (its step time aside) is caught by comparing
    two such sequences."""
    names = ("time", "monotonic", "perf_counter", "process_time", "thread_time")
    saved = {n: getattr(time, n) for n in (*names, *(n + "_ns" for n in names))}
    ticks = [start_s]

    def clock() -> float:
        ticks[0] += step_s
        return ticks[0]

    try:
        for n in names:
            setattr(time, n, clock)
            setattr(time, n + "_ns", lambda: int(clock() * 1e9))
        yield
    finally:
        for n, f in saved.items():
            setattr(time, n, f)


def _fingerprint(obj, depth: int = 0) -> object:
    """A comparable copy of what ``obj`` holds: its arrays' bytes, its fields' values."""
    if isinstance(obj, np.ndarray):
        return ("array", obj.shape, obj.dtype.str, obj.tobytes())
    if depth > 3:
        return repr(obj)
    if is_dataclass(obj) and not isinstance(obj, type):
        return tuple((f.name, _fingerprint(getattr(obj, f.name), depth + 1)) for f in fields(obj))
    if isinstance(obj, list | tuple):
        return tuple(_fingerprint(x, depth + 1) for x in obj)
    if isinstance(obj, dict):
        return tuple((k, _fingerprint(v, depth + 1)) for k, v in obj.items())
    if isinstance(obj, float) and math.isnan(obj):
        return "nan"
    if hasattr(obj, "__dict__") and not isinstance(obj, type):
        return tuple((k, _fingerprint(v, depth + 1)) for k, v in sorted(vars(obj).items()))
    return obj


__all__ = ["REFERENCES", "RULES", "ControllerCheckError", "check_controller"]
