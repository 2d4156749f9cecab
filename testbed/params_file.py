"""Parameter files (TOML): a preset and the fields of :class:`mpc.params.MPCParams` it changes.

``testbed run``, ``certify`` and ``bench`` take ``--params FILE.toml`` beside the two preset
names, and a campaign takes the same files, or the same fields inline (docs/tuning.md)::

    base = "tuned"                 # the preset it starts from: tuned (default) or table1
    horizon = 20                   # N, prediction periods of T_s = 0.1 s
    r = [50.0, 20.0]               # R on eq. (11)'s inputs u = T_s (a, w_delta)
    [nmpc]                         # the NMPC's (and its RTI's) own horizon and weights
    horizon = 20

The fields and their units are docs/lpv_mpc.md's (:data:`FIELDS`). A field changed at the top
level is every controller's (the LPV MPC's and the LQR's model and cost, every controller's
limits, the NMPC's too); ``[nmpc]`` changes the NMPC and ``nmpc-rti`` alone, on top of that.

A mistake is refused before any work, in one line naming the file, the line and the key: a
TOML syntax error, an unknown key, a value of the wrong type or shape, one outside its range
(a weight below zero, a horizon of 0, an input bound beyond the car's limits), or parameters
inconsistent with the state and input limits (eqs. 24-25, :func:`mpc.envelope.envelope_for`).
The same table checks a campaign's inline fields and a recorded experiment's
``params_changes`` (:func:`field_problem`), so every door refuses the same values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mpc.vehicle import SAV_LIMITS
from testbed.output.csvio import InputError
from testbed.output.tomlio import KeyLines, read_toml

MAX_HORIZON = 200  # periods (20 s at 0.1 s): beyond any reference's look-ahead worth planning


@dataclass(frozen=True)
class Field:
    """One settable field: its kind ("int", "float", "vector", "choice", "bool"), the vector's
    length, the open or closed bounds of each number, the choices, and its unit for messages."""

    kind: str
    length: int = 0
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    choices: tuple[str, ...] = ()
    unit: str = ""


def _car_input_max() -> tuple[float, float]:
    """The car's input limits in eq. (11)'s units (T_s a_max, T_s w_max): 0.1 and 0.3."""
    from mpc.params import TABLE1

    return (TABLE1.ts * SAV_LIMITS.a_max_mps2, TABLE1.ts * SAV_LIMITS.w_delta_max_radps)


# The fields a file may set (docs/lpv_mpc.md's units). The sampling period, the scaling, the
# state limits and the wheelbase are the car's and the model's, not a tuning choice.
FIELDS: dict[str, Field] = {
    "horizon": Field("int", low=1, high=MAX_HORIZON, unit="periods"),
    "q": Field("vector", 4, low=0.0, unit="on the scaled errors (e_y/0.01, e_psi, v/0.01, delta)"),
    "r": Field("vector", 2, low=0.0, low_open=True, unit="on eq. 11's u = T_s (a, w_delta)"),
    "r_du": Field("vector", 2, low=0.0, unit="on u's change per period, eq. 11 units"),
    "alpha": Field("float", low=0.0, high=1.0, low_open=True, unit="terminal decrease rate"),
    "e_max": Field("vector", 4, low=0.0, low_open=True, unit="m, rad, m/s, rad"),
    "u_max": Field("vector", 2, low=0.0, low_open=True, unit="eq. 11 units, T_s (a, w_delta)"),
    "du_max": Field("vector", 2, low=0.0, low_open=True, unit="eq. 11 units per period"),
    "gamma": Field("float", low=0.0, low_open=True, unit="terminal cost scale, P = gamma Y^-1"),
    "discretisation": Field("choice", choices=("euler", "zoh")),
    "curvature": Field("choice", choices=("point", "mean")),
    "soft_error_box": Field("bool"),
    "steering_room": Field("bool"),
    "slack_weights": Field("vector", 2, low=0.0, low_open=True, unit="w1, w2 (scaled units)"),
}
# What an [nmpc] table may set: the NMPC's own horizon and weights.
NMPC_FIELDS = ("horizon", "q", "r", "r_du")


def _number_problem(x: Any, f: Field, integer: bool) -> str | None:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or (integer and
                                                                 not isinstance(x, int)):
        return f"{x!r} is not {'a whole number' if integer else 'a number'}"
    if not math.isfinite(x):
        return f"{x!r} is not finite"
    below = x <= f.low if f.low_open else x < f.low
    if not (below or x > f.high):
        return None
    if math.isinf(f.high):
        return f"{x!r} must be {'above' if f.low_open else 'at least'} {f.low:g}"
    return f"{x!r} is outside {'(' if f.low_open else '['}{f.low:g}, {f.high:g}]"


def field_problem(name: str, value: Any, nmpc: bool = False) -> str | None:
    """Why ``value`` cannot be field ``name`` (None: it can). JSON and TOML lists are vectors;
    whole numbers are accepted where a real number is asked."""
    names = NMPC_FIELDS if nmpc else FIELDS
    if name not in names:
        return f"unknown parameter; the parameters are {', '.join(names)}"
    f = FIELDS[name]
    unit = f" ({f.unit})" if f.unit else ""
    if f.kind == "int" or f.kind == "float":
        why = _number_problem(value, f, f.kind == "int")
        return None if why is None else why + unit
    if f.kind == "choice":
        return None if value in f.choices else (
            f"{value!r} is not one of {', '.join(f.choices)}")
    if f.kind == "bool":
        return None if isinstance(value, bool) else f"{value!r} is not true or false"
    if not isinstance(value, (list, tuple)) or len(value) != f.length:
        return f"{value!r} is not a list of {f.length} numbers{unit}"
    for x in value:
        why = _number_problem(x, f, False)
        if why:
            return why + unit
    if name == "u_max":
        car = _car_input_max()
        for i, (x, lim) in enumerate(zip(value, car, strict=True)):
            if x > lim + 1e-12:
                return (f"{value!r}: entry {i} is beyond the car's limit {lim:g} (eq. 11 units: "
                        f"T_s a_max = {car[0]:g}, T_s w_max = {car[1]:g})")
    return None


def as_value(name: str, value: Any) -> Any:
    """A checked value in MPCParams's own types (tuples of floats, floats, ints)."""
    f = FIELDS[name]
    if f.kind == "vector":
        return tuple(float(x) for x in value)
    if f.kind == "float":
        return float(value)
    return value


def describe_changes(base: str, changes: dict, nmpc: dict | None = None) -> str:
    """A parameter set's short name: the preset, and what differs from it."""
    def text(v):
        if isinstance(v, bool):
            return "true" if v else "false"  # as the file writes it
        return "/".join(f"{x:g}" for x in v) if isinstance(v, (list, tuple)) else (
            f"{v:g}" if isinstance(v, float) else str(v))
    parts = [f"{k}={text(v)}" for k, v in changes.items()]
    parts += [f"nmpc.{k}={text(v)}" for k, v in (nmpc or {}).items()]
    return base if not parts else f"{base}+{','.join(parts)}"


@dataclass(frozen=True)
class ParamsFile:
    """A parameter file as read: its path, the preset it starts from, the fields it changes
    (the controllers' and the NMPC's own) and the line of each key, for messages."""

    path: Path
    base: str
    changes: dict[str, Any]
    nmpc_changes: dict[str, Any]
    lines: KeyLines | None = None

    def where(self, key: str | None = None) -> str:
        """``FILE:LINE: KEY`` (or as much of it as is known) for a message; ``nmpc.KEY`` is
        the [nmpc] table's."""
        if not key:
            return str(self.path)
        table, _, name = key.rpartition(".")
        n = self.lines.line(name, table) if self.lines is not None else None
        return f"{self.path}:{n}: {key}" if n else f"{self.path}: {key}"


def load_params_file(path: Path) -> ParamsFile:
    """Read and check a parameter file (module docstring); an InputError on any mistake."""
    from mpc.params import PRESETS

    path = Path(path)
    text, doc = read_toml(path)
    lines = KeyLines(path, text)
    pf = ParamsFile(path, "tuned", {}, {}, lines)

    def fail(key: str, why: str) -> InputError:
        return InputError(f"{pf.where(key)}: {why}")

    base = doc.get("base", "tuned")
    if base not in PRESETS:
        raise fail("base", f"{base!r} is not a preset; choose from {', '.join(PRESETS)}")
    changes, nmpc = {}, {}
    for k, v in doc.items():
        if k in ("base", "nmpc"):
            continue
        why = field_problem(k, v)
        if why:
            raise fail(k, why if k in FIELDS else why + ", base and an [nmpc] table")
        changes[k] = as_value(k, v)
    table = doc.get("nmpc", {})
    if not isinstance(table, dict):
        raise fail("nmpc", "must be a table: [nmpc] with " + ", ".join(NMPC_FIELDS))
    for k, v in table.items():
        why = field_problem(k, v, nmpc=True)
        if why:
            raise fail(f"nmpc.{k}", why)
        nmpc[k] = as_value(k, v)
    pf = ParamsFile(path, base, changes, nmpc, lines)
    try:
        build_params(base, changes, nmpc)
    except InputError as exc:
        keys = [k for k in ("e_max", "u_max", "du_max", "alpha") if k in changes]
        raise InputError(f"{pf.where(keys[0] if keys else None)}: {exc}") from None
    return pf


def build_params(base: str, changes: dict, nmpc: dict | None = None):
    """(the controllers' parameters, the NMPC's) of a preset and its changes, checked for
    consistency (eqs. 24-25); an InputError says why they cannot be used."""
    from mpc.envelope import EnvelopeError, envelope_for
    from mpc.params import PRESETS

    preset = PRESETS[base]
    name = describe_changes(base, changes)
    params = preset.with_(**changes, name=name) if changes else preset
    try:
        envelope_for(params)
    except EnvelopeError as exc:
        raise InputError(f"inconsistent parameters (eqs. 24-25): {exc}") from None
    nmpc_params = params.with_(**nmpc, name=describe_changes(base, changes, nmpc)) if nmpc \
        else params
    return params, nmpc_params


def params_option(text: str) -> ParamsFile:
    """``--params``: a preset's name, or a parameter file (``.toml``) read and checked now; as
    a ParamsFile either way (a preset's has no path and no changes)."""
    from mpc.params import PRESETS

    if text in PRESETS:
        return ParamsFile(Path(), text, {}, {})
    if not text.endswith(".toml"):
        raise InputError(f"--params {text}: neither a preset ({', '.join(PRESETS)}) nor a "
                         ".toml parameter file")
    return load_params_file(Path(text))


def check_before_run(pf: ParamsFile, traj, controllers, note=None) -> None:
    """What a run with a parameter file needs, checked before any work: the parameters
    consistent with this reference (eqs. 24-25, :func:`mpc.reference.feasibility
    .check_consistency`) and, when an LPV MPC is among ``controllers``, their terminal
    certificate (loaded, or computed with ``note`` told the progress). An InputError naming
    the file says why not. A preset needs none of it here: its certificate ships."""
    from mpc.lpv.terminal import TerminalSynthesisError
    from mpc.params import InconsistentParametersError
    from mpc.reference.feasibility import check_consistency
    from testbed.controllers import CONTROLLERS
    from testbed.terminal_cache import load_certificate

    if not pf.changes and not pf.nmpc_changes:
        return
    params, _ = build_params(pf.base, pf.changes, pf.nmpc_changes)
    box_key = next((k for k in ("e_max", "u_max", "du_max") if k in pf.changes), None)
    try:
        check_consistency(traj, params)
    except InconsistentParametersError as exc:
        raise InputError(f"{pf.where(box_key)}: {exc}") from None
    if any(CONTROLLERS[n][1] for n in controllers if n in CONTROLLERS):
        try:
            load_certificate(params, note=note)
        except TerminalSynthesisError as exc:
            raise InputError(f"{pf.where()}: the LPV MPC cannot run these parameters: "
                             f"{exc}") from None


__all__ = ["FIELDS", "NMPC_FIELDS", "ParamsFile", "as_value", "build_params",
           "check_before_run", "describe_changes", "field_problem", "load_params_file",
           "params_option"]
