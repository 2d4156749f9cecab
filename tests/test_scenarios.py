"""Built-in scenarios: feasible, C2 curvature, and the paper scenario's shape (issue 2)."""

from __future__ import annotations

import numpy as np
import pytest

from mpc.reference.feasibility import check_feasibility
from mpc.vehicle import SAV_LIMITS
from testbed.references.scenarios import SCENARIOS, UnknownScenarioError, scenario

NAMES = list(SCENARIOS)


def test_at_least_eight_scenarios():
    assert len(SCENARIOS) >= 8
    for required in ("paper", "gipsa-track", "circle", "lemniscate", "lane-change", "slalom",
                     "hairpin", "spielberg"):
        assert required in SCENARIOS


@pytest.mark.parametrize("name", NAMES)
def test_scenario_is_feasible(name):
    report = check_feasibility(scenario(name).trajectory())
    assert report.feasible, [v.message() for v in report.violations]


def _max_step(f: np.ndarray, k: int) -> float:
    return float(np.max(np.abs(f[k:] - f[:-k])))


@pytest.mark.parametrize("name", NAMES)
def test_curvature_and_two_derivatives_are_continuous(name):
    """kappa, dkappa/ds and d2kappa/ds2 have no jumps (Assumption 1: kappa in C2).

    On a uniform grid the largest increment of a continuous (Lipschitz) function doubles when
    the step doubles, while a jump's stays the same: so the ratio of the largest increment over
    two table steps to that over one is 2 for a continuous function and 1 at a jump. We require
    at least 1.5 (measured: 1.96 to 2.00 on every scenario). Closed paths are checked across
    the seam too.
    """
    t = scenario(name).trajectory()
    d2 = np.gradient(t.dkappa, t.ds_m)
    for label, f in (("kappa", t.kappa), ("dkappa/ds", t.dkappa), ("d2kappa/ds2", d2)):
        if t.closed:
            f = np.concatenate([f, f[1:4]])
        one = _max_step(f, 1)
        if one < 1e-9 * max(1.0, float(np.max(np.abs(f)))):
            continue  # constant (circle)
        ratio = _max_step(f, 2) / one
        assert ratio >= 1.5, f"{label} of {name} jumps (increment ratio {ratio:.2f})"


def test_paper_scenario_shape():
    """Section 5 in spirit: 60-90 s, speed changes within 0.5-2 m/s, left and right turns."""
    t = scenario("paper").trajectory()
    assert 60.0 <= t.duration_s <= 90.0
    assert t.v.min() >= SAV_LIMITS.v_min_mps - 1e-9 and t.v.max() <= SAV_LIMITS.v_max_mps + 1e-9
    assert t.v.max() - t.v.min() >= 1.0
    radii = 1.0 / np.abs(t.kappa[np.abs(t.kappa) > 0.2])
    assert t.kappa.max() > 0.2 and t.kappa.min() < -0.2  # both directions
    assert radii.max() / radii.min() > 3.0  # several radii


def test_gipsa_track_is_two_laps_of_the_measured_track():
    t = scenario("gipsa-track").trajectory()
    assert t.closed and t.laps == 2
    assert t.length_m == pytest.approx(20.7, abs=0.1)  # tracks/README: 20.7 m
    # 5 mm RMS smoothing of a mm-noisy measurement: the largest distance sits in the tightest
    # corner, which smoothing cuts (measured 20 mm); five times the RMS bound holds it.
    assert t.smoothing_deviation_m < 5 * 0.005
    assert t.v.max() == pytest.approx(1.25)


def test_unknown_scenario_lists_the_names():
    with pytest.raises(UnknownScenarioError, match="paper"):
        scenario("nope")
