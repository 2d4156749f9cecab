"""Feasibility of references against the SAV's limits, and lowering the speed to fit."""

from __future__ import annotations

import numpy as np
import pytest

from mpc.reference.feasibility import InfeasibleReferenceError, check_feasibility, limit_speed
from mpc.reference.generators import Segment, from_segments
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
    assert any(v.quantity == "curvature" for v in rep.violations)
    with pytest.raises(InfeasibleReferenceError, match=r"at any speed: curvature"):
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


# -------------------------------------------------------------- issue 12: speed profiles
def test_fastest_profile_uses_the_limits_and_keeps_them():
    """A straight from rest to rest: it accelerates at the safety fraction of a_max, cruises at
    the cap, brakes the same way, and its acceleration changes per period stay in the jerk
    bound of the envelope."""
    from mpc.reference.feasibility import DEFAULT_ENVELOPE as E
    from mpc.reference.feasibility import demand, speed_profile
    from mpc.reference.trajectory import Trajectory

    path = Trajectory.from_curvature(np.zeros_like, np.zeros_like, 20.0, 1.0)
    t = speed_profile(path, 1.5, rest_start=True, rest_end=True, safety=0.9)
    d = demand(t)
    assert t.v[0] == 0.0 and t.v[-1] == 0.0 and np.isfinite(t.duration_s)
    assert t.v.max() == pytest.approx(1.5, abs=1e-6)
    assert np.abs(d.a_mps2).max() == pytest.approx(0.9 * E.a_max_mps2, rel=0.02)
    assert np.abs(d.da_mps2).max() <= E.da_max_mps2
    rep = check_feasibility(t)
    assert rep.feasible and rep.rest_start_m > 0 and rep.rest_end_m > 0


def test_fastest_profile_brakes_into_a_corner():
    from mpc.reference.feasibility import speed_profile

    t = speed_profile(hairpin(0.8, 1.0), 1.8, safety=0.7)
    d_lat = np.abs(t.v**2 * t.kappa)
    assert d_lat.max() <= 0.7 * SAV_LIMITS.a_lat_max_mps2 + 1e-9  # 2.8 m/s^2
    assert t.v[0] == pytest.approx(1.8, abs=1e-6) and t.v.min() < 1.6
    assert check_feasibility(t).feasible


def test_a_corner_too_tight_at_any_speed_is_named():
    from mpc.reference.feasibility import speed_profile

    with pytest.raises(InfeasibleReferenceError, match=r"curvature .* at s = "):
        speed_profile(hairpin(0.2, 0.6), 1.0)


def test_rest_is_allowed_only_at_the_ends():
    from mpc.reference.feasibility import rest_phases
    from mpc.reference.trajectory import Trajectory, TrajectoryError

    def speed(s):
        return 0.2 + np.abs(s - 5.0) / 5.0  # 0.2 m/s in the middle: not a rest

    t = Trajectory.from_curvature(np.zeros_like, np.zeros_like, 10.0, speed)
    rep = check_feasibility(t)
    assert not rest_phases(t, 0.5).any()
    assert any(v.quantity == "speed" and v.worst < 0.5 for v in rep.violations)
    with pytest.raises(TrajectoryError, match="ends of an open path"):
        Trajectory.from_curvature(np.zeros_like, np.zeros_like, 10.0,
                                  lambda s: np.abs(s - 5.0))
