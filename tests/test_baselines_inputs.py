"""The regression baselines' staleness check (testbed.regression.inputs): what it hashes.

It must fail when what the baselines are made from changes (the MJCF's text, a scenario's
definition, a parameter preset, the compensation's settings) and must not when only the form
changes (comments, docstrings, layout). It hashes source, never computed numbers, so another
CPU or a library's patch release cannot make it fail (issue 26): that is the bands' job.
"""

from __future__ import annotations

import dataclasses
import math

import pytest

import testbed.regression as regression
from testbed.references.scenarios import SCENARIOS

DEG = math.pi / 180.0
CURRENT = {"inputs": regression.inputs()}


def test_current_inputs_are_not_stale():
    assert regression.stale_inputs(CURRENT) == []


def test_a_missing_or_extra_part_is_stale():
    parts = dict(CURRENT["inputs"])
    del parts["mjcf"]
    parts["scenario gone"] = "0" * 20
    assert regression.stale_inputs({"inputs": parts}) == ["mjcf", "scenario gone"]




def test_an_mjcf_change_is_stale(tmp_path, monkeypatch):
    # The first attribute value of the model, whatever it is, changed by one character.
    text = regression.default_mjcf().read_text()
    i = text.index('="', text.index("<mujoco")) + 2
    changed = tmp_path / "car.xml"
    changed.write_text(text[:i] + "x" + text[i:])
    monkeypatch.setattr(regression, "default_mjcf", lambda: changed)
    assert regression.stale_inputs(CURRENT) == ["mjcf"]


def test_an_mjcf_comment_is_not_stale(tmp_path, monkeypatch):
    text = regression.default_mjcf().read_text()
    i = text.index(">", text.index("<mujoco")) + 1
    changed = tmp_path / "car.xml"
    changed.write_text(text[:i] + "\n<!-- a remark that changes no physics -->" + text[i:])
    monkeypatch.setattr(regression, "default_mjcf", lambda: changed)
    assert regression.stale_inputs(CURRENT) == []


def _chicane_radius_1_6():
    from mpc.reference.generators import Segment, from_segments

    S, A = Segment.straight, Segment.arc
    v, r = 1.2, 1.6
    segs = [S(3.0, v), A(r, 40 * DEG, v), A(r, -80 * DEG, v), A(r, 40 * DEG, v), S(2.0, v),
            A(r, -40 * DEG, v), A(r, 80 * DEG, v), A(r, -40 * DEG, v), S(3.0, v)]
    return from_segments(segs, kappa_blend_m=1.0, source="chicane")


def _chicane_restyled():
    """The built-in chicane's builder with another docstring, comments and layout."""
    from mpc.reference.generators import Segment, from_segments

    # the same segments, written otherwise
    S, A = Segment.straight, Segment.arc
    v, r = 1.2, 1.5
    segs = [S(3.0, v),
            A(r, 40 * DEG, v), A(r, -80 * DEG, v), A(r, 40 * DEG, v),  # first S-bend
            S(2.0, v),
            A(r, -40 * DEG, v), A(r, 80 * DEG, v), A(r, -40 * DEG, v),
            S(3.0, v)]
    return from_segments(segs,
                         kappa_blend_m=1.0,
                         source="chicane")


@pytest.mark.parametrize("change, stale", [
    ({"builder": _chicane_radius_1_6}, ["scenario chicane"]),
    ({"lost_e_y_m": 0.4}, ["scenario chicane"]),
    ({"builder": _chicane_restyled}, []),
    ({"description": "another description"}, []),
])
def test_a_scenario_change_is_stale_and_its_form_is_not(monkeypatch, change, stale):
    monkeypatch.setitem(SCENARIOS, "chicane", dataclasses.replace(SCENARIOS["chicane"], **change))
    assert regression.stale_inputs(CURRENT) == stale


def test_a_scenario_data_file_is_part_of_it(tmp_path, monkeypatch):
    import testbed.references.scenarios as scenarios

    real = scenarios._data_path

    def edited(name):
        if name != "gipsa_track.csv":
            return real(name)
        path = tmp_path / name
        path.write_bytes(real(name).read_bytes() + b"0.0,0.0\n")
        return path

    monkeypatch.setattr(scenarios, "_data_path", edited)
    assert regression.stale_inputs(CURRENT) == ["scenario gipsa-track"]


@pytest.mark.parametrize("attr, value, stale", [
    ("TUNED", dataclasses.replace(regression.TUNED, horizon=12), "parameters"),
    ("TUNED", dataclasses.replace(regression.TUNED, r_du=(0.0, 49.0)), "parameters"),
    ("COMPENSATION", {**regression.COMPENSATION,
                      "sav": {**regression.COMPENSATION["sav"], "delay_s": 0.3}},
     "compensation"),
    ("CASES", {**regression.CASES, "paper+mass=1.2": ("paper", {"mass": 1.2})}, "cases"),
])
def test_a_preset_compensation_or_case_change_is_stale(monkeypatch, attr, value, stale):
    monkeypatch.setattr(regression, attr, value)
    assert stale in regression.stale_inputs(CURRENT)


def test_the_hashes_cover_no_computed_numbers(monkeypatch):
    """The scenarios' trajectories are never built: the parts are read from source alone, so
    no library's arithmetic can move them."""
    monkeypatch.setattr(type(SCENARIOS["paper"]), "trajectory",
                        lambda self: pytest.fail("inputs() built a trajectory"))
    assert regression.inputs() == CURRENT["inputs"]
