"""The plant's own steady turn (testbed.plant.steady_turn): where a run that starts in a curve
starts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from testbed.perturb import Perturbation
from testbed.plant import Plant

KAPPA, V = 1 / 1.5, 1.0  # the `circle` scenario's turn


def _held(plant: Plant, st, periods: int, centre: tuple[float, float]) -> tuple[float, float]:
    """Hold the steering and the drive's set point: the largest relative change of the
    curvature r / v and the largest radius error (m) about ``centre``."""
    dk, dr = 0.0, 0.0
    for _ in range(periods):
        st = plant.step(0.0, 0.0)
        dk = max(dk, abs(st.yaw_rate_radps / st.v_mps / KAPPA - 1.0))
        dr = max(dr, abs(math.hypot(st.x_m - centre[0], st.y_m - centre[1]) - 1 / KAPPA))
    return dk, dr


@pytest.mark.parametrize("pert", [None, Perturbation(tyre_stiffness=0.6),
                                  Perturbation(mass=1.3)])
def test_a_car_placed_in_its_steady_turn_stays_in_it(pert):
    """Placed in its own steady turn (found on it), the car holds the circle with the steering
    and the drive's set point held: over 3 s its curvature stays within 0.2 % and its radius
    within 5 mm (the search stops within 0.1 % of the curvature and 0.2 % of the speed, and the
    car's slow modes settle on); its rear axle moves along the heading asked, not its chassis.
    Placed by hand at the linear model's angle with no slip, the same car leaves the circle by
    7-8 cm (measured), which is what the search is for."""
    plant = Plant("sav", perturbation=pert)
    turn = plant.steady_turn(KAPPA, V)
    # An understeering car: more than the kinematic angle, within the servo's limit, and its
    # rear axle slides outward (course inside the heading: negative slip in a left turn).
    assert turn.found and math.atan(plant.wheelbase_m * KAPPA) < turn.delta_rad < 0.7
    assert turn.slip_rad < 0.0
    x, y, psi = 1.0, 2.0, 0.5
    centre = (x - math.sin(psi) / KAPPA, y + math.cos(psi) / KAPPA)
    st = plant.reset_turn(x, y, psi, turn)
    assert (st.x_m, st.y_m) == pytest.approx((x, y), abs=1e-9)
    assert st.psi_rad == pytest.approx(psi - turn.slip_rad, abs=1e-9)
    assert st.delta_rad == pytest.approx(turn.delta_rad, abs=1e-9)
    assert plant.rear_slip_rad() == pytest.approx(turn.slip_rad, abs=1e-9)
    dk, dr = _held(plant, st, 30, centre)
    assert dk < 2e-3 and dr < 5e-3
    by_hand = plant.reset(x, y, psi, V, plant.steady_steering_rad(KAPPA, V), yaw_rate=V * KAPPA)
    assert _held(plant, by_hand, 30, centre)[1] > 0.03


def test_softer_tyres_and_more_mass_settle_at_more_steering():
    """The car's own turn: more understeer (tyres x0.8, mass x1.3) needs more steering, and
    the ``ideal`` plant the kinematic atan(L kappa) (to its contact's own slip, 1 %)."""
    nominal = Plant("sav").steady_turn(KAPPA, V).delta_rad
    assert Plant("sav", perturbation=Perturbation(tyre_stiffness=0.8)).steady_turn(
        KAPPA, V).delta_rad > nominal
    assert Plant("sav", perturbation=Perturbation(mass=1.3)).steady_turn(
        KAPPA, V).delta_rad > nominal
    ideal = Plant("ideal")
    assert ideal.steady_turn(KAPPA, V).delta_rad == pytest.approx(
        math.atan(ideal.wheelbase_m * KAPPA), rel=1e-2)


def test_a_turn_the_car_cannot_hold_says_why_and_a_straight_has_none():
    """4 1/m at 1 m/s is beyond the steering (the plant holds about 2 1/m at its 0.7 rad
    limit: testbed.plant.steady_map); 1 1/m at 2 m/s asks 4 m/s^2, more than the drive holds
    the speed in. A straight, or a car at rest, has no turn to find. Found or not, a turn is
    searched once per car in a process."""
    plant = Plant("sav")
    tight = plant.steady_turn(4.0, 1.0)
    assert not tight.found and "steering's limit" in tight.why
    assert tight.describe() == {"steady_turn": False, "curvature_1pm": 4.0, "v_mps": 1.0,
                                "why": tight.why}
    assert "drive" in plant.steady_turn(1.0, 2.0).why
    assert plant.steady_turn(0.0, 1.0) is None and plant.steady_turn(1e-4, 1.0) is None
    assert plant.steady_turn(KAPPA, 0.0) is None
    assert Plant("sav").steady_turn(4.0, 1.0) is tight
    with pytest.raises(ValueError, match="no steady turn"):
        plant.reset_turn(0.0, 0.0, 0.0, tight)


def test_a_delay_shares_the_turn_and_a_patch_is_left_out():
    """The turn is the car's: 0.3 s more steering delay finds the same one (every entry of the
    delay lines is the held set point), and a low-friction patch under the search's circle
    does not enter it."""
    nominal = Plant("sav").steady_turn(KAPPA, V)
    assert Plant("sav", perturbation=Perturbation(delay_s=0.3)).steady_turn(KAPPA, V) is nominal
    from testbed.plant import car

    car._TURNS.clear()
    patched = Plant("sav")
    patched.set_patch(0.0, 0.0, 1.0, 0.0, 50.0, 0.1)
    turn = patched.steady_turn(KAPPA, V)
    assert turn.delta_rad == pytest.approx(nominal.delta_rad, abs=1e-12)
    assert patched._k_patch[4] == 50.0  # restored


def test_a_run_on_the_circle_starts_in_the_cars_own_turn():
    """`circle` (1/1.5 1/m from its first metre): every controller's plant starts in the
    perturbed car's own steady turn, and summary.json says which (docs/contract.md, ``start``);
    a straight start says none."""
    from testbed.experiment import Experiment, prepare

    setup = prepare(Experiment(scenario="circle", controllers=("pure-pursuit",),
                               perturb={"tyre_stiffness": 0.8}, duration_s=0.2))
    runner = setup.runner()
    runs = runner.run()
    turn = Plant("sav", perturbation=Perturbation(tyre_stiffness=0.8)).steady_turn(KAPPA, V)
    first = runs["pure-pursuit"].rows[0]
    assert first.delta_rad == pytest.approx(turn.delta_rad, abs=1e-9)
    start = setup.summary(runs, 0.0)["start"]
    assert start["steady_turn"] and start["delta_rad"] == turn.delta_rad
    assert np.isfinite(start["slip_rad"])
    assert prepare(Experiment(scenario="paper", controllers=("pure-pursuit",))).start is None
