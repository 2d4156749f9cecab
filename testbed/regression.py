"""Tracking-error regression: what the tests compare against the stored baselines.

For each built-in scenario and each of ``lpv``, ``nmpc`` and the baselines, on the MuJoCo
``sav`` plant with the testbed's defaults (the tuned parameters and the plant's compensation),
one run gives:
- the end status;
- the RMS and max of e_y, e_psi and the speed error.

The baselines (``tests/baselines/tracking.json``) hold these with a band per metric. A band
comes from measured spread: three times the spread of the same metric across variants that
solve the same problem, with floors of 5 % of the value and of FLOORS. For ``lpv`` the variants
are its two exact-ellipsoid QP backends (DAQP, Clarabel); for ``nmpc`` it is with and without
``expand``. Runs repeat
bit-identically, so repeated runs add no spread. The baselines also keep a hash of each part
of what they are made from (:func:`inputs`: the parameters, the car's figures, the compensation,
the cases, the MJCF's text, the shipped certificate, each scenario's definition), the package
versions and the date. A changed part makes them stale, and the test names it and the script
that regenerates them. The hashes are taken over source, never over computed numbers: another
CPU or a library's patch release moves the numbers (the bands judge that), not the hashes.
"""

from __future__ import annotations

import ast
import hashlib
import inspect
import json
import textwrap
from dataclasses import asdict
from pathlib import Path
from xml.etree import ElementTree

import numpy as np

from mpc.params import TUNED, MPCParams
from mpc.reference.feasibility import demand
from testbed.controllers import BASELINES, COMPENSATION
from testbed.experiment import Experiment, params_changes, run_experiment
from testbed.plant import default_mjcf
from testbed.references.scenarios import SCENARIOS, scenario
from testbed.runner import ControllerRun, summarize

BASELINE_FILE = Path(__file__).resolve().parent.parent / "tests" / "baselines" / "tracking.json"
PLANT = "sav"
MPCS = ("lpv", "nmpc")
# The classic baselines (mpc.baselines) are held too: a change to the plant or the compensation
# shows in them as well.
CONTROLLERS = (*MPCS, *BASELINES)
# Variants that solve the same problem: the LPV MPC with both exact-ellipsoid QP backends (OSQP
# takes a polytope instead, a different QP), the NMPC with and without expand. A baseline's law
# has no variant: its bands are the floors.
VARIANTS = {"lpv": ("lpv", "lpv-clarabel"), "nmpc": ("nmpc", "nmpc-noexpand"),
            **{b: (b,) for b in BASELINES}}
METRICS = ("e_y_rms", "e_y_max", "e_psi_rms", "e_psi_max", "v_rms", "v_max", "da_2s", "dw_2s")
# Absolute floors of the bands: 1 mm, 5 mrad and 2 mm/s, about what the plant's own sensors
# and a 10 Hz sampling resolve; for the commands' smoothness (testbed.smoothness), a tenth of
# the chatter goals (0.15 m/s^2 and 0.5 rad/s per period, issue 13).
FLOORS = {"e_y_rms": 1e-3, "e_y_max": 1e-3, "e_psi_rms": 5e-3, "e_psi_max": 5e-3,
          "v_rms": 2e-3, "v_max": 2e-3, "da_2s": 0.015, "dw_2s": 0.05}
# Every built-in scenario as it is, runs of the car the controllers do not know (softer tyres
# and a heavier chassis, testbed.perturb), which the compensation's estimate must absorb, and a
# start off the path.
CASES: dict[str, tuple[str, dict]] = {
    **{name: (name, {}) for name in SCENARIOS},
    "paper+tyre_stiffness=0.8": ("paper", {"tyre_stiffness": 0.8}),
    "chicane+mass=1.3": ("chicane", {"mass": 1.3}),
    # A start 30 cm off the path: the constraints bind (steering angle and rate, the soft
    # heading box), and the unconstrained LQR on the MPC's own model, clipped afterwards, is
    # lost where the LPV MPC recovers (docs/baselines.md).
    "paper+offset_m=0.3": ("paper", {"offset_m": 0.3}),
    # Three cells of the model-error campaign (examples/model_error.toml, docs/robustness.md):
    # a lighter car, 0.3 s more steering delay (the delay estimate's range, issue 27) and tyres
    # 40 % softer on a reference with no steady turn.
    "lane-change+mass=0.7": ("lane-change", {"mass": 0.7}),
    "chicane+delay_s=0.3": ("chicane", {"delay_s": 0.3}),
    "slalom+tyre_stiffness=0.6": ("slalom", {"tyre_stiffness": 0.6}),
}
RELATIVE_FLOOR = 0.05
SPREAD_FACTOR = 3.0


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:20]


def _json(value) -> bytes:
    # Floats print as their shortest repr, the same on every machine: these are values typed
    # into the source, not computed.
    return json.dumps(value, sort_keys=True).encode()


def _body(fn) -> list[ast.stmt]:
    """A function's body as Python reads it, without its docstring: comments and layout are
    not in the syntax tree either, and none of the three changes what the function does."""
    body = ast.parse(textwrap.dedent(inspect.getsource(fn))).body[0].body
    first = body[0] if body else None
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
            and isinstance(first.value.value, str):
        body = body[1:]
    return body


def _canonical(node) -> str:
    """A syntax tree as text that every Python version writes alike: ``ast.dump`` is not (3.13
    leaves out empty fields, 3.12 added fields to some nodes), so fields that are None or empty
    are left out here, and constants are written by their repr."""
    if isinstance(node, ast.AST):
        fields = ((k, getattr(node, k, None)) for k in node._fields)
        inner = ",".join(f"{k}={_canonical(v)}" for k, v in fields if v not in (None, []))
        return f"{type(node).__name__}({inner})"
    if isinstance(node, list):
        return "[" + ",".join(_canonical(v) for v in node) + "]"
    return repr(node)


def _scenario_definition(s) -> bytes:
    """A built-in scenario as it is written: its builder's body (:func:`_body`), its loss
    bounds, and the bytes of every data file (testbed/data) the builder names."""
    from testbed.references.scenarios import _data_path

    body = _body(s.builder)
    parts = [_canonical(body).encode(),
             _json([s.lost_e_y_m, s.lost_e_psi_rad])]
    for node in (n for stmt in body for n in ast.walk(stmt)):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and node.value.endswith(".csv") and _data_path(node.value).is_file():
            parts.append(node.value.encode() + b"\0" + _data_path(node.value).read_bytes())
    return b"\0".join(parts)


def inputs() -> dict[str, str]:
    """What the baselines are made from, part by part, each as a hash of its source: the
    parameter preset, the car's nominal figures, the compensation's settings, the regression
    cases, the MJCF as canonical XML, the shipped terminal certificate and each built-in
    scenario's definition (:func:`_scenario_definition`). No part is a number computed by a
    library: a patch release of numpy or another CPU leaves every hash as it is, and the bands
    alone say whether the numbers moved."""
    from mpc.vehicle import SAV, SAV_ACTUATORS, SAV_LIMITS
    from testbed.terminal_cache import shipped_path

    parts = {
        "parameters": _json(asdict(TUNED)),
        "vehicle": _json([asdict(SAV), asdict(SAV_LIMITS), asdict(SAV_ACTUATORS)]),
        "compensation": _json(COMPENSATION),
        "cases": _json(CASES),
        # Canonical XML (C14N 2.0): no comments, no layout, attributes in one order.
        "mjcf": ElementTree.canonicalize(from_file=default_mjcf(), strip_text=True).encode(),
        "certificate": shipped_path(TUNED).read_bytes(),
        **{f"scenario {name}": _scenario_definition(s) for name, s in SCENARIOS.items()},
    }
    return {k: _digest(v) for k, v in parts.items()}


def stale_inputs(doc: dict) -> list[str]:
    """The parts of :func:`inputs` that differ from those the baselines ``doc`` were made
    from (those it lacks or has in excess included); empty when they are current."""
    now, then = inputs(), doc.get("inputs", {})
    return sorted(k for k in now.keys() | then.keys() if now.get(k) != then.get(k))


def metrics(summary: dict) -> dict:
    ey, ep, ev = (summary[k] for k in ("lateral_error_m", "heading_error_rad", "speed_error_mps"))
    sm = summary["command_smoothness"]
    return {"status": summary["status"], "e_y_rms": ey["rms"], "e_y_max": ey["max"],
            "e_psi_rms": ep["rms"], "e_psi_max": ep["max"], "v_rms": ev["rms"], "v_max": ev["max"],
            "da_2s": sm["a_change_rms_max_mps2"], "dw_2s": sm["w_change_rms_max_radps"]}


def run_lockstep(
    name: str, controllers: tuple[str, ...], params: MPCParams = TUNED, plant: str = PLANT,
    compensation: dict | None = None, perturbation: dict | None = None,
) -> dict[str, ControllerRun]:
    """One lockstep run of ``controllers`` on the scenario, with the testbed's defaults: the
    plant's compensation (``compensation`` overrides some of it), the default duration and the
    scenario's bounds; ``perturbation`` changes the plant alone (testbed.perturb keys). The
    regression tests and the tuning and robustness scripts run through here."""
    exp = Experiment(scenario=name, controllers=tuple(controllers), params=params.name,
                     params_changes=params_changes(params), plant=plant,
                     compensation_changes=compensation or {}, perturb=perturbation or {})
    return run_experiment(exp)[1]


def run_scenario(case: str, controllers: tuple[str, ...]) -> dict[str, dict]:
    """One lockstep run of ``controllers`` on a regression case (:data:`CASES`); the metrics of
    each."""
    name, pert = CASES[case]
    runs = run_lockstep(name, controllers, perturbation=pert)
    return {n: metrics(summarize(r)) for n, r in runs.items()}


# The paper's bound on the heading error (its Fig. 4B), for a kinematic car that does not crab.
PAPER_HEADING_RAD = 0.1


def heading_floor_rad(name: str) -> float:
    """The scenario's heading-error floor: the identified car's largest steady rear-axle slip
    along the reference (mpc.vehicle.rear_slip_angle). Keeping e_y at zero, the body must point
    that far off the path tangent; no controller can do better in a steady turn."""
    return float(np.abs(demand(scenario(name).trajectory()).rear_slip_rad).max())


def heading_limit_rad(name: str) -> float:
    """The absolute limit on max |e_psi|: the paper's 0.1 rad on top of the floor. The paper's
    e_psi is the heading of a kinematic car, whose rear axle runs along it; on the identified car
    that is the rear axle's course, which differs from the body heading by the rear slip."""
    return PAPER_HEADING_RAD + heading_floor_rad(name)


def band(values: list[float], base: float, key: str) -> float:
    spread = max(values) - min(values)
    return max(SPREAD_FACTOR * spread, RELATIVE_FLOOR * abs(base), FLOORS[key])


def make_baselines() -> dict:
    """Run every scenario with every variant and build the baseline document."""
    import datetime

    from testbed.output.provenance import environment

    out = {}
    for name in CASES:
        all_variants = tuple(v for c in CONTROLLERS for v in VARIANTS[c])
        res = run_scenario(name, all_variants)
        entry = {}
        for c in CONTROLLERS:
            base = res[c]
            bands = {}
            for k in METRICS:
                vals = [res[v][k] for v in VARIANTS[c] if res[v][k] is not None]
                bands[k] = band(vals, base[k], k) if base[k] is not None else None
            entry[c] = {"baseline": base, "band": bands,
                        "variants": {v: res[v] for v in VARIANTS[c]}}
        out[name] = entry
    return {"inputs": inputs(), "plant": PLANT, "params": TUNED.name,
            "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d"),
            "environment": {k: v for k, v in environment().items()
                            if k in ("python", "packages", "cpu", "cores")},
            "band_rule": f"{SPREAD_FACTOR} x spread across {VARIANTS}, at least "
                         f"{RELATIVE_FLOOR:.0%} of the value and {FLOORS}",
            "heading_floor_rad": {name: heading_floor_rad(name) for name in SCENARIOS},
            "scenarios": out}


def load_baselines() -> dict:
    return json.loads(BASELINE_FILE.read_text())
