"""The grip a reference asks of the plant (testbed.grip): measured, and said when it is beyond
what the perturbed plant's friction gives; the run is run all the same."""

from __future__ import annotations

import json

import pytest

from testbed.grip import WARN_SHARE, grip_demand
from testbed.references.scenarios import scenario
from tests.conftest import run_cli

G = 9.81


def test_the_circle_asks_its_lateral_acceleration():
    """`circle`: 1.5 m radius at 1 m/s, v^2 kappa = 0.667 m/s^2 everywhere (the table's
    interpolation of kappa, to 1e-3), and no speed change."""
    g = grip_demand(scenario("circle").trajectory(), 1.0)
    assert g["a_max_mps2"] == pytest.approx(1.0 / 1.5, rel=1e-3)
    assert g["share"] == pytest.approx(g["a_max_mps2"] / G) and g["warning"] is None


@pytest.mark.parametrize("friction, warned", [(0.1, False), (0.08, True)])
def test_a_reference_beyond_80_percent_of_the_grip_is_said(friction, warned):
    """0.667 m/s^2 is 68 % of 0.1 g and 85 % of 0.08 g."""
    g = grip_demand(scenario("circle").trajectory(), 1.0, friction=friction)
    assert g["mu"] == pytest.approx(friction)
    assert (g["share"] > WARN_SHARE) == warned and (g["warning"] is not None) == warned
    if warned:
        assert "85%" in g["warning"] and "mu 0.08" in g["warning"]


def test_a_low_friction_patch_is_measured_on_its_band():
    """The patch covers 2 m of the path at 40 % of its length: on the circle the demand there is
    the circle's, against the patch's friction."""
    g = grip_demand(scenario("circle").trajectory(), 1.0, patch=0.1)
    assert g["patch_mu"] == pytest.approx(0.1)
    assert g["patch_share"] == pytest.approx(1.0 / 1.5 / (0.1 * G), rel=1e-3)
    assert g["share"] < WARN_SHARE and g["warning"] is None  # 68 %: not beyond


def test_the_run_says_it_and_records_it(tmp_path, capsys):
    out = tmp_path / "run"
    code, _, err = run_cli(capsys, "run", "--scenario", "circle", "--duration", "2",
                           "--controllers", "lpv", "--perturb", "friction=0.05", "--no-plots",
                           "--no-replay", "--out", str(out))
    assert code in (0, 1)  # run all the same; whether the car holds 136 % of its grip is not
    assert "warning: the reference asks 0.67 m/s^2" in err and "136%" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["grip"]["share"] == pytest.approx(1.36, abs=0.01) and s["grip"]["warning"]
