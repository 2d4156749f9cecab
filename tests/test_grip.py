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
def test_the_circle_asks_its_curvature_of_the_tightest_turn_the_car_holds():
    """`circle` (1.5 m at 1 m/s): the share is 1/1.5 over the measured map's tightest turn at
    1 m/s (the table's interpolation of kappa, 1e-3); its steady angle is the map's, within
    1.5 % of VEHICLE.md's linear formula at this small slip (measured 5 % apart at 0.1-0.2
    rad: the linear K_us leaves the differential out, docs/tuning.md section 9; at 0.19 rad
    the four-wheel plant's own nonlinearity takes back most of it); `ideal`: tan(0.7) / L."""
    import math

    from mpc.vehicle import SAV
    from testbed.grip import steering_demand
    from testbed.plant.steady_map import authority, steady_map

    traj = scenario("circle").trajectory()
    m = steady_map("sav")
    st = steering_demand(traj, m, 0.7, 0.1)
    assert st["share"] == pytest.approx((1 / 1.5) / m.capacity_1pm(1.0), rel=1e-3)
    assert st["curvature_max_1pm"] == pytest.approx(m.capacity_1pm(1.0))
    assert st["demand_rad"] == pytest.approx(abs(authority(m, 1 / 1.5, 1.0)[1]), rel=1e-3)
    assert st["model_demand_rad"] == pytest.approx(float(SAV.steady_state_steering(1 / 1.5, 1.0)),
                                                   rel=1e-3)
    assert st["demand_rad"] == pytest.approx(st["model_demand_rad"], rel=0.06)
    assert st["warning"] is None and st["w_change_rms_max_radps"] < 1e-3  # a constant turn
    kin = steering_demand(traj, steady_map("ideal"), 0.7, 0.1)
    assert kin["share"] == pytest.approx((1 / 1.5) / (math.tan(0.7) / SAV.wheelbase_m),
                                         rel=1e-3)


def test_softer_tyres_and_more_mass_ask_more_of_the_steering():
    """On `paper` (its tightest turn, 1.43 1/m at 0.7 m/s): tyres x0.6 ask more of the car's
    authority than x0.8, which asks more than the nominal car, and so does mass x1.3."""
    from testbed.grip import steering_demand
    from testbed.perturb import Perturbation
    from testbed.plant.steady_map import steady_map

    traj = scenario("paper").trajectory()

    def share(pert):
        return steering_demand(traj, steady_map("sav", pert), 0.7, 0.1)["share"]

    nominal = share(None)
    assert share(Perturbation(tyre_stiffness=0.6)) > share(Perturbation(tyre_stiffness=0.8))
    assert share(Perturbation(tyre_stiffness=0.8)) > nominal
    assert share(Perturbation(mass=1.3)) > nominal > share(Perturbation(tyre_stiffness=1.4))


def test_the_share_on_a_stretch_is_that_stretch_s():
    """steering_share on part of `paper`: over the whole reference, steering_demand's share
    and where (the same samples: exact); on a stretch, the largest there, found inside it and
    never more than the whole's; beyond the ends, clipped to the reference."""
    from testbed.grip import steering_demand, steering_share
    from testbed.plant.steady_map import steady_map

    traj = scenario("paper").trajectory()
    m = steady_map("sav")
    whole = steering_demand(traj, m, 0.7, 0.1)
    assert steering_share(traj, m, 0.0, traj.total_length_m) == (whole["share"], whole["at_m"])
    assert steering_share(traj, m, -5.0, traj.total_length_m + 5.0)[0] == whole["share"]
    lo, hi = whole["at_m"] + 2.0, whole["at_m"] + 4.0  # after the tightest turn
    share, at = steering_share(traj, m, lo, hi)
    assert lo <= at <= hi and share < whole["share"]


def test_the_steering_rate_it_asks_follows_the_car():
    """The windowed change of the steady steering's rate along `gipsa-track`: on `ideal` the
    kinematic reference_demand's (1 %: the map's linear interpolation between angles 0.1 rad
    apart, the chord error of tan); on `sav` more than the kinematic car's (the understeer
    angle grows and shrinks with every turn), and more with softer tyres."""
    from testbed.grip import steering_demand
    from testbed.perturb import Perturbation
    from testbed.plant.steady_map import steady_map
    from testbed.smoothness import reference_demand

    traj = scenario("gipsa-track").trajectory()
    want = reference_demand(traj, 0.1)
    ideal = steering_demand(traj, steady_map("ideal"), 0.7, 0.1)["w_change_rms_max_radps"]
    assert ideal == pytest.approx(want["w_change_rms_max_radps"], rel=0.01)
    sav = steering_demand(traj, steady_map("sav"), 0.7, 0.1)["w_change_rms_max_radps"]
    soft = steering_demand(traj, steady_map("sav", Perturbation(tyre_stiffness=0.6)), 0.7,
                           0.1)["w_change_rms_max_radps"]
    assert soft > sav > 1.5 * ideal


def test_a_reference_beyond_the_steering_is_said_and_run(tmp_path, capsys):
    """`gipsa-track` asks 95 % of the tightest steady turn the nominal car holds (its 0.41 m
    corner at 0.5 m/s); with tyres x0.8, 112 % (curvature 1.80 1/m at 1.25 m/s, where that car
    holds 1.61): said on stderr, recorded, run."""
    out = tmp_path / "run"
    code, _, err = run_cli(capsys, "run", "--scenario", "gipsa-track", "--duration", "1",
                           "--controllers", "pure-pursuit", "--perturb", "tyre_stiffness=0.8",
                           "--no-plots", "--no-replay", "--out", str(out))
    assert code in (0, 1)
    assert "warning: the reference asks curvature 1.80 1/m at 1.25 m/s" in err
    assert "112%" in err and "no steady turn of this car follows that curve" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["steering"]["share"] == pytest.approx(1.12, abs=0.01) and s["steering"]["warning"]
    assert s["steering"]["demand_rad"] == 0.7
