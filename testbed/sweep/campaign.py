"""A campaign file (TOML) and the cells it expands to: one Experiment each, with its hash.

The file, read with the standard library's ``tomllib``; each factor takes one value or a list
of values to sweep, and the grid is the product of them all::

    scenarios   = ["lane-change", "chicane"]     # built-in scenarios, and/or
    [[trajectories]]                              # reference files, one table each
    file = "examples/hairpin.csv"                 # relative to the campaign file
    speed = 1.0                                   # and the file's options (scalars):
                                                  # speed_profile, scale, laps, smoothing,
                                                  # safety, closed, rest, lower_speed
    controllers = ["lpv", "nmpc"]   # run in lockstep in every cell (one row each)
    plant       = ["sav"]           # presets
    params      = ["tuned", "short.toml"]  # presets, or parameter files (testbed.params_file)
    [parameters]                    # parameter fields inline, each a value or a list: a grid
    horizon = [5, 10, 20]           # (a vector field's list of lists: r = [[50, 20], [50, 50]])
    latency     = ["none"]          # none | measured | milliseconds
    duration_s  = [20.0]            # absent: each reference's own duration with slack
    compensation = [true]
    seeds       = [0, 1]            # or: repeats = 2 (seeds 0, 1)
    [perturb]                       # testbed run --perturb keys, each a list: a grid
    tyre_stiffness = [0.6, 0.8, 1.0, 1.2, 1.4]
    [[perturbations]]               # or a design: one table per set of faults (scalars),
    [[perturbations]]               # each crossed with the rest; an empty one is the nominal
    mass = 1.3                      # car (its column ``perturbation`` names the set)
    [sample]                        # Monte Carlo: n draws per grid cell
    n = 20
    seed = 0                        # of the draws (default 0)
    delay_s = {uniform = [0.0, 0.05]}
    mass = {normal = [1.0, 0.1]}    # draws are clipped into the key's --perturb range

A mistake (a TOML syntax error, an unknown key, a wrong type, a value out of range, a file
that cannot be read or a reference the car cannot drive) is an InputError of one line naming
the file, the line and the key, before any run starts.

Each cell is an :class:`~testbed.experiment.Experiment` and its factors (the columns of
``results.csv``); its hash covers the experiment, the reference file's content and the Monte
Carlo draw, so that a resumed campaign recognises the runs it has (the code that made a record
is the record's own: testbed.sweep.identity). A reference file's ``reference`` factor is its
path as the campaign gives it with its options, and a short label unique among them names it
in the figures.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from testbed.limits import DURATION_S, SEED, latency_problem
from testbed.output.csvio import MAX_FILE_BYTES, InputError, read_bounded
from testbed.output.tomlio import KeyLines as _Where
from testbed.output.tomlio import read_toml
from testbed.plant_names import DEFAULT_PLANT, PLANT_PRESETS
from testbed.references.options import FILE_OPTIONS, reference_option_problem

MAX_CELLS = 100_000
CELLS_JSON_BYTES = MAX_CELLS * 4096  # cells.json's reader bound: a cell is under 1 KB there
MAX_SAMPLES = 10_000
TOP_KEYS = {"name", "scenarios", "trajectories", "controllers", "plant", "params", "latency",
            "duration_s", "compensation", "seeds", "repeats", "perturb", "perturbations",
            "sample", "compensate_plugins", "isolate_plugins", "parameters"}
# A [[trajectories]] table: its file and the options that shape it (the command line's,
# testbed.references.options.FILE_OPTIONS, with the bounds of testbed.limits).
TRAJECTORY_KEYS = {"file", *FILE_OPTIONS}


@dataclass(frozen=True)
class Cell:
    """One run of a campaign: the experiment, its factors (column name -> value), its hash, and
    the reference file's bytes (None for a scenario) for workers that cannot see the file."""

    experiment: Any  # testbed.experiment.Experiment
    factors: dict[str, Any]
    hash: str
    reference_bytes: bytes | None = None
    isolate_plugins: bool = True  # plug-ins in processes of their own (testbed.isolation)

    def payload(self) -> dict:
        """What a worker needs (plain data: it crosses process and machine boundaries). A
        reference file is named by its SHA-256: its bytes reach each worker once
        (testbed.sweep.cluster.ReferenceStore)."""
        return {"experiment": self.experiment.to_dict(), "hash": self.hash,
                "reference_sha256": None if self.reference_bytes is None
                else hashlib.sha256(self.reference_bytes).hexdigest(),
                "isolate_plugins": self.isolate_plugins}


@dataclass
class Campaign:
    path: Path
    text: str
    cells: list[Cell]
    controllers: tuple[str, ...]
    factors: list[str] = field(default_factory=list)  # the swept ones (more than one value)
    name: str = ""
    labels: dict[str, dict[str, str]] = field(default_factory=dict)  # factor: value: short


def _as_list(v: Any) -> list:
    return list(v) if isinstance(v, list) else [v]


# What a TOML value of each type is called in a message ("1.5 is not a whole number").
KIND_WORDS = {int: "a whole number", float: "a number", str: "a text", bool: "true or false",
              dict: "a table", list: "a list"}


def _typed(where: _Where, key: str, values: list, kinds: tuple, table: str = "",
           check=None) -> list:
    if not values:
        raise where.error(key, "an empty list sweeps nothing", table)
    if len({json.dumps(v) for v in values}) < len(values):
        raise where.error(key, "a value is given twice (the cell would run twice)", table)
    for v in values:
        if (isinstance(v, bool) and bool not in kinds) or not isinstance(v, kinds):
            names = " or ".join(KIND_WORDS.get(k, k.__name__) for k in kinds)
            raise where.error(key, f"{v!r} is not {names}", table)
        if check is not None:
            problem = check(v)
            if problem:
                raise where.error(key, problem, table)
    return values


def load_campaign(path: Path) -> Campaign:
    """Read, check and expand a campaign file (module docstring); an InputError on any mistake."""
    from mpc.params import PRESETS
    from testbed.controllers import UnknownControllerError, parse_controllers
    from testbed.experiment import Experiment, build_reference
    from testbed.perturb import LIMITS, Perturbation, fault_problem
    from testbed.references.scenarios import SCENARIOS

    path = Path(path)
    text, doc = read_toml(path)
    where = _Where(path, text)
    unknown = sorted(set(doc) - TOP_KEYS)
    if unknown:
        raise where.error(unknown[0], f"unknown key; the keys are {', '.join(sorted(TOP_KEYS))}")

    name = doc.get("name", path.stem)
    if not isinstance(name, str):
        raise where.error("name", "must be a string")
    # ---------------------------------------------------------------- references
    # (experiment fields, the file's bytes, factors, the [[trajectories]] table's index)
    references: list[tuple[dict, bytes | None, dict, int]] = []
    if "scenarios" in doc:
        for sc in _typed(where, "scenarios", _as_list(doc["scenarios"]), (str,),
                         check=lambda s: None if s in SCENARIOS else
                         f"unknown scenario {s!r}; choose from {', '.join(SCENARIOS)}"):
            references.append(({"scenario": sc}, None, {"reference": sc}, 0))
    trajs = doc.get("trajectories", [])
    if "trajectories" in doc and not (isinstance(trajs, list)
                                      and all(isinstance(t, dict) for t in trajs) and trajs):
        raise where.error("trajectories", "must be tables: [[trajectories]] with file = ...")
    for i, t in enumerate(trajs):
        bad = sorted(set(t) - TRAJECTORY_KEYS)
        if bad:
            raise where.error(bad[0], "unknown key; the keys are "
                              f"{', '.join(sorted(TRAJECTORY_KEYS))}", "trajectories", i)
        if not isinstance(t.get("file"), str):
            raise where.error("file", "each [[trajectories]] needs file = \"PATH\"",
                              "trajectories", i)
        f = Path(t["file"])
        f = f if f.is_absolute() else path.parent / f
        try:
            content = read_bounded(f, MAX_FILE_BYTES)
        except InputError as exc:
            raise where.error("file", str(exc), "trajectories", i) from None
        opts = {k: v for k, v in t.items() if k != "file"}
        for k, v in opts.items():
            problem = reference_option_problem(k, v)
            if problem:
                raise where.error(k, problem, "trajectories", i)
        for fields_, other, _fac, j in references:
            if other == content and fields_.get("reference_options") == opts:
                raise where.error("file", f"the same reference as [[trajectories]] number "
                                  f"{j + 1} (the same bytes and options): its cells would run "
                                  "twice", "trajectories", i)
        references.append(({"trajectory": str(f), "reference_options": opts}, content,
                           {"reference": reference_name(t["file"], opts)}, i))
    if not references:
        raise where.error("scenarios", "give scenarios = [...] and/or [[trajectories]]")
    # ---------------------------------------------------------------- other factors
    names = _typed(where, "controllers", _as_list(doc.get("controllers", ["lpv", "nmpc"])),
                   (str,))
    try:
        controllers = tuple(parse_controllers(",".join(names)))
    except UnknownControllerError as exc:  # an unknown or repeated name
        raise where.error("controllers", str(exc.args[0]).split(": ", 1)[-1]) from None
    plants = _typed(where, "plant", _as_list(doc.get("plant", DEFAULT_PLANT)), (str,),
                    check=lambda p: None if p in PLANT_PRESETS else
                    f"choose {' or '.join(PLANT_PRESETS)}")
    params = _parameter_sets(where, path, doc, PRESETS)
    latencies = _typed(where, "latency", _as_list(doc.get("latency", "none")), (str, int, float),
                       check=latency_problem)
    durations: list = ["default"]
    if "duration_s" in doc:
        durations = _typed(where, "duration_s", _as_list(doc["duration_s"]), (int, float),
                           check=DURATION_S.problem)
    comps = _typed(where, "compensation", _as_list(doc.get("compensation", True)), (bool,))
    wrap_plugins = doc.get("compensate_plugins", False)  # docs/controllers.md; not a factor
    if not isinstance(wrap_plugins, bool):
        raise where.error("compensate_plugins", "must be true or false")
    # How a plug-in runs, not what the cell is: not in the cell's hash (testbed.isolation).
    isolate = doc.get("isolate_plugins", True)
    if not isinstance(isolate, bool):
        raise where.error("isolate_plugins", "must be true or false")
    if "seeds" in doc and "repeats" in doc:
        raise where.error("repeats", "give seeds or repeats, not both")
    if "repeats" in doc:
        r = doc["repeats"]
        if isinstance(r, bool) or not isinstance(r, int) or not 1 <= r <= MAX_SAMPLES:
            raise where.error("repeats", f"must be an integer in [1, {MAX_SAMPLES}]")
        seeds = list(range(r))
    else:
        seeds = _typed(where, "seeds", _as_list(doc.get("seeds", 0)), (int,), check=SEED.problem)
    # ---------------------------------------------------------------- faults
    pert = doc.get("perturb", {})
    if not isinstance(pert, dict):
        raise where.error("perturb", "must be a table: [perturb]")
    keys = [f for f in Perturbation.__dataclass_fields__]
    grid: dict[str, list] = {}
    for k, v in pert.items():
        if k not in keys:
            raise where.error(k, f"unknown fault; choose from {', '.join(keys)}", "perturb")
        kinds = (int,) if k == "solver_max_iter" else (int, float)
        grid[k] = _typed(where, k, _as_list(v), kinds, "perturb",
                         check=lambda v, k=k: fault_problem(k, v))
    sets = _perturbation_sets(where, doc, keys, grid)
    sample = doc.get("sample", {})
    if not isinstance(sample, dict):
        raise where.error("sample", "must be a table: [sample]")
    draws: dict[str, tuple[str, float, float]] = {}
    n_draws, draw_seed = 1, 0
    for k, v in sample.items():
        if k == "n":
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_SAMPLES:
                raise where.error("n", f"must be an integer in [1, {MAX_SAMPLES}]", "sample")
            n_draws = v
        elif k == "seed":
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2**32:
                raise where.error("seed", "must be an integer in [0, 2^32)", "sample")
            draw_seed = v
        elif k in keys and k != "solver_max_iter":
            if k in grid or any(k in fs for _, fs in sets):
                raise where.error(k, "is both in [perturb] or [[perturbations]] and [sample]",
                                  "sample")
            draws[k] = _distribution(where, k, v, LIMITS[k])
        else:
            raise where.error(k, "unknown key; give n, seed and faults as {uniform = [lo, hi]} "
                                 "or {normal = [mean, sd]}", "sample")
    if "n" in sample and not draws:
        raise where.error("n", "draws of what? add a fault, e.g. mass = {uniform = [0.9, 1.1]}",
                          "sample")
    # ---------------------------------------------------------------- expansion
    sizes = [len(references), len(plants), len(params), len(latencies), len(durations),
             len(comps), len(seeds), n_draws, len(sets), *map(len, grid.values())]
    total = math.prod(sizes)
    if total > MAX_CELLS:
        raise InputError(f"{path}: the campaign has {total} runs; at most {MAX_CELLS} are "
                         "accepted (split it)")
    # The references are checked once each, before anything runs.
    for fields_, content, _fac, idx in references:
        probe = Experiment(controllers=controllers, **fields_)
        try:
            build_reference(probe)
        except InputError as exc:
            if content is None:
                raise where.error("scenarios", str(exc)) from None
            raise where.error("file", str(exc), "trajectories", idx) from None
    rng = np.random.default_rng(draw_seed)
    sampled = [{k: _draw(rng, d, LIMITS[k]) for k, d in draws.items()} for _ in range(n_draws)]
    swept = [k for k, n in zip(["reference", "plant", "params", "latency", "duration_s",
                                "compensation", "seed", "sample", "perturbation"], sizes[:9],
                               strict=True)
             if n > 1 and (k != "params" or len({lab for (lab, _), _ in params}) > 1)]
    swept += list(dict.fromkeys(k for _, inline in params for k in inline))
    swept += [k for k, v in grid.items() if len(v) > 1] + sorted(draws)
    set_keys = sorted({k for _, fs in sets for k in fs})
    cells = []
    for (fields_, content, fac, _idx), plant, par, lat, dur, comp, seed, (j, drawn), \
            (label, fset), *vals in itertools.product(
                references, plants, params, latencies, durations, comps, seeds,
                enumerate(sampled), sets, *grid.values()):
        faults = {**fset, **dict(zip(grid, vals, strict=True)), **drawn}
        (par_label, par_fields), par_inline = par
        exp = Experiment(**fields_, controllers=controllers, plant=plant, **par_fields,
                         compensation=comp, latency=lat,
                         duration_s=None if dur == "default" else float(dur),
                         perturb={k: v for k, v in faults.items()
                                  if v != getattr(Perturbation(), k)}, seed=seed,
                         compensate_plugins=wrap_plugins)
        factors = {**fac, "plant": plant, "params": par_label, **par_inline, "latency": lat,
                   "duration_s": "" if dur == "default" else float(dur), "compensation": comp,
                   "seed": seed, "sample": j if draws else "",
                   **({"perturbation": label} if len(sets) > 1 or sets[0][1] else {}),
                   **{k: faults.get(k, "") for k in [*set_keys, *grid, *sorted(draws)]}}
        # The draw's index is part of the cell: two draws clipped to one value are two runs.
        cells.append(Cell(exp, factors, cell_hash(exp, content, j if draws else None),
                          content, isolate_plugins=isolate))
    # One run per hash: a factor that lists a value twice would make two cells of one run.
    seen: dict[str, Cell] = {}
    for c in cells:
        if c.hash in seen:
            what = ", ".join(f"{k} {v}" for k, v in c.factors.items() if v != "")
            raise InputError(f"{path}: two cells are the same run ({what}): a list gives a "
                             "value twice")
        seen[c.hash] = c
    labels = short_labels([fac["reference"] for _, _, fac, _ in references])
    return Campaign(path, text, cells, controllers, swept, name,
                    {"reference": labels} if any(k != v for k, v in labels.items()) else {})


def reference_name(file: str, options: dict) -> str:
    """A reference file's ``reference`` factor: its path as the campaign gives it (relative to
    the campaign file) and its options, so that two files of one name, or one file with other
    options, are two values (``tracks/chicane.csv speed=1.2 speed_profile=true``)."""
    opts = " ".join(f"{k}={_option_text(v)}" for k, v in sorted(options.items()))
    return f"{Path(file).as_posix()}{' ' + opts if opts else ''}"


def _option_text(v: Any) -> str:
    return str(v).lower() if isinstance(v, bool) else str(number_text(v))


def number_text(v: Any) -> Any:
    """A float as the campaign's tables write it: 9 significant digits, and its point kept
    (``1.0``, not ``%g``'s ``1``), so that a column of floats reads as floats; anything else
    as it is."""
    if isinstance(v, float) and math.isfinite(v):
        t = f"{v:.9g}"
        return t if any(ch in t for ch in ".e") else t + ".0"
    return v


def short_labels(names: list[str]) -> dict[str, str]:
    """A short label per ``reference`` value for the figures, unique among them: a file's stem
    and, where stems repeat, its options, then its folder."""
    def stem(n: str) -> tuple[str, str, str]:
        path, _, opts = n.partition(" ")
        p = Path(path)
        return (p.stem if p.suffix else path), opts, p.parent.as_posix()

    out = {}
    parts = {n: stem(n) for n in names}
    for n, (st, opts, folder) in parts.items():
        same = [m for m, q in parts.items() if q[0] == st]
        if len(same) == 1:
            out[n] = st
            continue
        # Only the options in which the references of this stem differ.
        common = set.intersection(*(set(parts[m][1].split()) for m in same))
        with_opts = " ".join([st, *(t for t in opts.split() if t not in common)])
        if sum(" ".join([q[0], *(t for t in q[1].split() if t not in common)]) == with_opts
               for q in parts.values() if q[0] == st) == 1:
            out[n] = with_opts
        else:
            out[n] = f"{folder}/{with_opts}" if folder not in ("", ".") else n
    if len(set(out.values())) < len(out):  # still not unique: the full names
        out = {n: n for n in names}
    return out


def _parameter_sets(where: _Where, path: Path, doc: dict, presets: dict) -> list:
    """The parameter sets a campaign crosses: each ``params`` entry (a preset, or a parameter
    file relative to the campaign) with each point of the ``[parameters]`` grid, as
    ((label, Experiment fields), {swept field: its value for the factors}). A set the file's
    checks refuse (testbed.params_file) stops the campaign here, naming the key."""
    from testbed.params_file import (
        FIELDS,
        ParamsFile,
        as_value,
        build_params,
        field_problem,
        load_params_file,
    )

    bases: list[ParamsFile] = []
    labels = []
    for p in _typed(where, "params", _as_list(doc.get("params", "tuned")), (str,)):
        if p in presets:
            bases.append(ParamsFile(Path(), p, {}, {}))
            labels.append(p)
            continue
        if not p.endswith(".toml"):
            raise where.error("params", f"{p!r} is neither a preset ({', '.join(presets)}) "
                                        "nor a .toml parameter file")
        f = Path(p) if Path(p).is_absolute() else path.parent / p
        try:
            bases.append(load_params_file(f))
        except InputError as exc:
            raise where.error("params", str(exc)) from None
        labels.append(Path(p).stem)
    table = doc.get("parameters", {})
    if not isinstance(table, dict):
        raise where.error("parameters", "must be a table: [parameters] with fields as keys")
    grid: dict[str, list] = {}
    for k, v in table.items():
        if k not in FIELDS:
            raise where.error(k, f"unknown parameter; the parameters are {', '.join(FIELDS)}",
                              "parameters")
        # A vector field's one value is a list of numbers; a list of lists sweeps it.
        vector = FIELDS[k].kind == "vector"
        values = v if isinstance(v, list) and (not vector or (v and isinstance(v[0], list))) \
            else [v]
        _typed(where, k, values, (int, float, str, bool, list), "parameters",
               check=lambda x, k=k: field_problem(k, x))
        grid[k] = [as_value(k, x) for x in values]
    out = []
    for pf, label in zip(bases, labels, strict=True):
        for point in itertools.product(*grid.values()):
            inline = dict(zip(grid, point, strict=True))
            # A field at its preset's value is no change: that cell is the preset's own.
            changes = {k: v for k, v in {**pf.changes, **inline}.items()
                       if getattr(presets[pf.base], k) != v}
            try:
                build_params(pf.base, changes, pf.nmpc_changes)
            except InputError as exc:
                key = next(iter(inline), "")
                raise where.error(key or "params", f"with {label}: {exc}",
                                  "parameters" if key else "") from None
            fields_ = {"params": pf.base, "params_changes": changes,
                       "nmpc_changes": dict(pf.nmpc_changes)}
            factors = {k: ("/".join(f"{x:g}" for x in v) if isinstance(v, tuple) else v)
                       for k, v in inline.items() if len(grid[k]) > 1}
            out.append(((label, fields_), factors))
    return out


def _perturbation_sets(where: _Where, doc: dict, keys: list[str], grid: dict
                       ) -> list[tuple[str, dict]]:
    """The ``[[perturbations]]`` design: (label, faults) per table, in order; one empty set
    (the nominal car) when there is none. A label names the faults, "nominal" for none."""
    from testbed.perturb import fault_problem

    tables = doc.get("perturbations")
    if tables is None:
        return [("nominal", {})]
    if not (isinstance(tables, list) and tables and all(isinstance(t, dict) for t in tables)):
        raise where.error("perturbations", "must be tables: [[perturbations]] with faults")
    out, seen = [], set()
    for i, t in enumerate(tables):
        fs = {}
        for k, v in t.items():
            if k not in keys:
                raise where.error(k, f"unknown fault; choose from {', '.join(keys)}",
                                  "perturbations", i)
            if k in grid:
                raise where.error(k, "is both in [perturb] and [[perturbations]]",
                                  "perturbations", i)
            if isinstance(v, list):
                raise where.error(k, f"{v!r} is not a single number", "perturbations", i)
            problem = fault_problem(k, v)
            if problem:
                raise where.error(k, problem, "perturbations", i)
            fs[k] = v
        label = ",".join(f"{k}={v}" for k, v in fs.items()) or "nominal"
        key = json.dumps(fs, sort_keys=True)
        if key in seen:
            raise where.error("perturbations", f"the set {label} is given twice (the cells "
                              "would run twice)")
        seen.add(key)
        out.append((label, fs))
    return out


def certify_cells(campaign: Campaign, note=None) -> None:
    """Load or compute the terminal certificate of every parameter set the campaign's LPV
    MPCs run, once each (testbed.terminal_cache); an InputError naming the campaign and the
    set when one has none."""
    from mpc.lpv.terminal import TerminalSynthesisError
    from testbed.controllers import CONTROLLERS
    from testbed.params_file import build_params
    from testbed.terminal_cache import load_certificate

    if not any(CONTROLLERS[n][1] for n in campaign.controllers if n in CONTROLLERS):
        return
    seen, asked = set(), set()
    for cell in campaign.cells:
        e = cell.experiment
        key = json.dumps([e.params, e.params_changes, e.nmpc_changes], sort_keys=True)
        if key in asked:  # 10,000 cells of one parameter set: built once
            continue
        asked.add(key)
        params, _ = build_params(e.params, e.params_changes, e.nmpc_changes)
        if params in seen:
            continue
        seen.add(params)
        try:
            load_certificate(params, note=note)
        except TerminalSynthesisError as exc:
            raise InputError(f"{campaign.path}: parameters {params.name}: the LPV MPC cannot "
                             f"run them: {exc}") from None


def cell_hash(exp, content: bytes | None, draw: int | None = None) -> str:
    """A content hash of a cell's full description: the experiment, the reference file by its
    bytes (not its path) and the Monte Carlo draw's index. The code that ran it is its
    record's (testbed.sweep.identity): a stale record keeps its cell's hash."""
    d = exp.to_dict()
    if content is not None:
        d["trajectory"] = hashlib.sha256(content).hexdigest()
    blob = json.dumps({"experiment": d, "draw": draw}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]



def _distribution(where: _Where, key: str, v: Any, limits: tuple) -> tuple[str, float, float]:
    ok = (isinstance(v, dict) and len(v) == 1 and next(iter(v)) in ("uniform", "normal"))
    if ok:
        kind, pars = next(iter(v.items()))
        ok = (isinstance(pars, list) and len(pars) == 2
              and all(isinstance(p, int | float) and not isinstance(p, bool)
                      and math.isfinite(p) for p in pars))
    if not ok:
        raise where.error(key, "give {uniform = [lo, hi]} or {normal = [mean, sd]}", "sample")
    a, b = float(pars[0]), float(pars[1])
    lo, hi = limits
    if kind == "uniform" and not (lo <= a <= b <= hi):
        raise where.error(key, f"uniform needs {lo} <= lo <= hi <= {hi}", "sample")
    if kind == "normal" and not (lo <= a <= hi and b >= 0):
        raise where.error(key, f"normal needs a mean in [{lo}, {hi}] and sd >= 0", "sample")
    return kind, a, b


def _draw(rng: np.random.Generator, d: tuple[str, float, float], limits: tuple) -> float:
    kind, a, b = d
    x = rng.uniform(a, b) if kind == "uniform" else rng.normal(a, b)
    return float(min(max(x, limits[0]), limits[1]))


__all__ = ["Campaign", "Cell", "cell_hash", "load_campaign", "number_text", "reference_name",
           "short_labels"]
