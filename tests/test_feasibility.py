"""Feasibility of references against the SAV's limits, and lowering the speed to fit."""

from __future__ import annotations

import numpy as np
import pytest

from mpc.feasibility import InfeasibleReferenceError, check_feasibility, limit_speed
from mpc.generators import Segment, from_segments
from mpc.vehicle import SAV, SAV_LIMITS


def hairpin(radius: float, v: float):
    S, A = Segment.straight, Segment.arc
    return from_segments(
        [S(3.0, v), A(radius, np.pi, v), S(3.0, v)], kappa_blend_m=min(0.5, radius)
    )


def test_fast_hairpin_is_refused_with_the_arc_length():
    t = hairpin(1.0, 3.0)
    rep = check_feasibility(t)
    assert not rep.feasible
    by_name = {v.quantity: v for v in rep.violations}
    assert by_name["speed"].s_first_m == pytest.approx(0.0)
    lat = by_name["lateral acceleration"]
    # 3^2 / 1 = 9 m/s^2 on the arc, which starts at s = 3 m (minus half the curvature blend).
    assert lat.worst == pytest.approx(9.0, rel=1e-3)
    assert 2.7 <= lat.s_first_m <= 3.3
    assert "s = " in lat.message()
    with pytest.raises(InfeasibleReferenceError, match=r"lateral acceleration|speed"):
        rep.raise_if_infeasible()


def test_lowering_the_speed_makes_it_feasible_and_only_lowers():
    t = hairpin(1.0, 3.0)
    fixed = limit_speed(t)
    assert check_feasibility(fixed).feasible
    assert np.all(fixed.v <= np.maximum(t.v, SAV_LIMITS.v_min_mps) + 1e-12)
    assert np.all(np.abs(fixed.v**2 * fixed.kappa) <= SAV_LIMITS.a_lat_max_mps2)


def test_too_tight_for_the_steering_cannot_be_fixed():
    """R = 0.15 m needs atan(0.174/0.15) = 0.86 rad > 0.7 rad at any speed."""
    t = hairpin(0.15, 0.6)
    rep = check_feasibility(t)
    assert any(v.quantity.startswith("steering angle") for v in rep.violations)
    with pytest.raises(InfeasibleReferenceError, match="steering angle"):
        limit_speed(t)


def test_understeer_warning_and_cap():
    """The identified car needs more steering than atan(L kappa): warned, and capped on request."""
    # 3.8 m/s^2 on R = 0.45 m: kinematically fine, the identified car needs 0.74 rad. Below
    # about 0.7 m/s it needs 0.61 rad, so a cap exists (at R = 0.4 m none does: the understeer
    # gradient grows as the speed falls, as on the GIPSA track's tightest corner).
    t = hairpin(0.45, 1.3)
    rep = check_feasibility(t)
    assert rep.feasible
    assert rep.warnings and rep.max_identified_steering_rad > SAV_LIMITS.delta_max_rad
    capped = limit_speed(t, identified_steering=True)
    dd = SAV.steady_state_steering(capped.kappa, capped.v)
    assert np.max(np.abs(dd)) <= SAV_LIMITS.delta_max_rad


def test_understeer_gradient_matches_vehicle_md():
    """VEHICLE.md: about 0.13 rad/(m/s^2) at 1 m/s."""
    assert float(SAV.understeer_gradient(1.0)) == pytest.approx(0.13, abs=0.01)
