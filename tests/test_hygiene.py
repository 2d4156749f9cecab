"""The suite itself: no test depends on wall-clock speed.

A test that counted OSQP's iterations kept OSQP's 50 ms wall-clock cap and failed 3 times out of
3 beside three CPU-bound processes. These checks read the tests' source: a timeout may only be
the hang guard (tests.conftest.HANG_GUARD_S, far above any run), no assertion may read a
clock, and hypothesis runs without deadlines.
"""

from __future__ import annotations

import ast
from pathlib import Path

import hypothesis

TESTS = sorted(Path(__file__).resolve().parent.glob("*.py"))
CLOCKS = {"perf_counter", "perf_counter_ns", "monotonic", "time", "time_ns", "process_time"}


def _trees():
    for p in TESTS:
        yield p, ast.parse(p.read_text(), filename=str(p))


def test_timeouts_are_only_the_hang_guard():
    bad = []
    for p, tree in _trees():
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                for kw in node.keywords:
                    if kw.arg in ("timeout", "time_limit", "time_limit_s", "deadline"):
                        ok = ((isinstance(kw.value, ast.Name) and kw.value.id == "HANG_GUARD_S")
                              or (isinstance(kw.value, ast.Constant) and kw.value.value is None))
                        if not ok:
                            bad.append(f"{p.name}:{node.lineno} {kw.arg}=")
    assert not bad, bad


def test_no_assertion_reads_a_clock():
    bad = []
    for p, tree in _trees():
        for node in ast.walk(tree):
            if isinstance(node, ast.Assert):
                for sub in ast.walk(node):
                    if isinstance(sub, ast.Attribute) and sub.attr in CLOCKS:
                        bad.append(f"{p.name}:{node.lineno}")
    assert not bad, bad


def test_hypothesis_has_no_deadline():
    assert hypothesis.settings.default.deadline is None


# The car's identified figures (mpc.vehicle: VehicleParams and ActuatorModel), each typed once.
# A number token equal to one of them elsewhere in the code is a second source that can drift
# (strings and comments may quote them).
VEHICLE_FIGURES = {"0.174", "0.0691", "0.1049", "0.087", "0.03182", "0.184", "0.065", "0.134",
                   "0.19"}


def test_the_cars_figures_are_typed_once():
    import tokenize

    repo = Path(__file__).resolve().parents[1]
    bad = []
    for folder in ("mpc", "testbed", "scripts"):
        for p in sorted((repo / folder).rglob("*.py")):
            if p == repo / "mpc" / "vehicle.py":
                continue
            with open(p, "rb") as f:
                for tok in tokenize.tokenize(f.readline):
                    if tok.type == tokenize.NUMBER and tok.string in VEHICLE_FIGURES:
                        bad.append(f"{p.relative_to(repo)}:{tok.start[0]} {tok.string}")
    assert not bad, bad
    # and the one source is what the parameters and the replay use
    from mpc.params import PRESETS
    from mpc.vehicle import SAV
    from testbed.replay import GEOMETRY

    assert all(p.wheelbase_m == SAV.wheelbase_m for p in PRESETS.values())
    assert GEOMETRY["wheelbase_m"] == SAV.wheelbase_m
