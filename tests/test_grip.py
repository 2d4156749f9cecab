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


# ------------------------------------------------------------------ the steering it asks
def test_the_circle_asks_the_identified_steady_steering():
    """`circle` (1.5 m at 1 m/s): the nominal `sav` plant's steady steering is VEHICLE.md's
    atan(L kappa) + K_us(v) v^2 kappa, the same number mpc.vehicle gives (same formula, to
    the table's interpolation of kappa, 1e-3); the `ideal` plant's is atan(L kappa)."""
    import math

    from mpc.vehicle import SAV
    from testbed.grip import steering_demand
    from testbed.plant import Plant

    traj = scenario("circle").trajectory()
    sav, ideal = Plant("sav"), Plant("ideal")
    st = steering_demand(traj, sav.steady_steering_demand_rad, sav.servo.p.delta_max_rad)
    want = float(SAV.steady_state_steering(1 / 1.5, 1.0))
    assert st["demand_rad"] == pytest.approx(want, rel=1e-3)
    assert st["limit_rad"] == 0.7 and st["share"] == pytest.approx(want / 0.7, rel=1e-3)
    assert st["warning"] is None
    kin = steering_demand(traj, ideal.steady_steering_demand_rad, 0.7)
    assert kin["demand_rad"] == pytest.approx(math.atan(SAV.wheelbase_m / 1.5), rel=1e-3)


@pytest.mark.parametrize("change, factor", [({"tyre_stiffness": 0.6}, 1 / 0.6),
                                            ({"tyre_stiffness": 1.4}, 1 / 1.4)])
def test_softer_tyres_ask_more_steering(change, factor):
    """The understeer part scales as m / C (testbed.plant: the car's own steady turn): tyres
    x0.6 ask 1/0.6 of the nominal car's understeer angle on top of the kinematic one."""
    import math

    from testbed.grip import steering_demand
    from testbed.perturb import Perturbation
    from testbed.plant import Plant

    traj = scenario("circle").trajectory()
    kin = math.atan(0.174 / 1.5)
    nom = steering_demand(traj, Plant("sav").steady_steering_demand_rad, 0.7)["demand_rad"]
    car = Plant("sav", perturbation=Perturbation(**change))
    got = steering_demand(traj, car.steady_steering_demand_rad, 0.7)["demand_rad"]
    # The same formula scaled: equal up to the rounding of a few operations.
    assert got - kin == pytest.approx(factor * (nom - kin), rel=1e-9)


def test_a_reference_beyond_the_steering_is_said_and_run(tmp_path, capsys):
    """`gipsa-track` asks 98 % of the nominal car's steering in its tightest corner (curvature
    2.45 1/m at 0.5 m/s); with tyres x0.8 it asks 108 %: said on stderr, recorded, run."""
    out = tmp_path / "run"
    code, _, err = run_cli(capsys, "run", "--scenario", "gipsa-track", "--duration", "1",
                           "--controllers", "pure-pursuit", "--perturb", "tyre_stiffness=0.8",
                           "--no-plots", "--no-replay", "--out", str(out))
    assert code in (0, 1)
    assert "warning: the reference asks 0.76 rad of steady steering" in err and "108%" in err
    assert "no controller holds that curve at that speed" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["steering"]["share"] == pytest.approx(1.08, abs=0.01) and s["steering"]["warning"]
