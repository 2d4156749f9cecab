"""The plant's own steady turns (testbed.plant.steady_map): measured on the plant, against the
identified single-track model where its small-angle assumptions hold, and against a separate
long run where they do not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from testbed.perturb import Perturbation
from testbed.plant import Plant
from testbed.plant.steady_map import SteadyMap, authority, steady_map


def _rising(m: SteadyMap, v: float) -> tuple[np.ndarray, np.ndarray]:
    """The oracle's reading of the map at ``v``: the row linear between the grid's speeds
    (clipped), from angle 0, up to its largest curvature."""
    vs = m.speeds_mps
    v = min(max(float(v), vs[0]), vs[-1])
    i = min(int(np.searchsorted(vs, v, side="right")) - 1, vs.size - 2)
    f = (v - vs[i]) / (vs[i + 1] - vs[i])
    row = (1.0 - f) * m.curvature_1pm[i] + f * m.curvature_1pm[i + 1]
    k = np.concatenate(([0.0], np.where(np.isfinite(row), row, -np.inf)))
    d = np.concatenate(([0.0], m.angles_rad))
    j = int(np.argmax(k))
    return d[: j + 1], np.maximum.accumulate(k[: j + 1])


def steering_rad(m: SteadyMap, kappa: float, v: float) -> float:
    """authority()'s steady angle, one sample: NaN beyond the capacity."""
    d, k = _rising(m, v)
    if abs(kappa) > k[-1]:
        return math.nan
    return math.copysign(float(np.interp(abs(kappa), k, d)), kappa)


def share(m: SteadyMap, kappa: float, v: float) -> float:
    """authority()'s share, one sample: the curvature over the row's largest."""
    cap = _rising(m, v)[1][-1]
    return math.nan if cap <= 0.0 else abs(kappa) / cap


def _long_turn(tyres: float, v: float, delta: float, seconds: float = 8.0) -> float:
    """The curvature a separate run settles into: from a reset straight at ``delta`` (no warm
    start), held ``seconds``, the speed held as the map holds it."""
    p = Plant("sav", perturbation=Perturbation(tyre_stiffness=tyres))
    st = p.reset(0.0, 0.0, 0.0, v, delta)
    for _ in range(round(seconds / p.control_period_s)):
        st = p.step(min(max(2.0 * (v - st.v_mps), -1.0), 1.0), 0.0)
    return st.yaw_rate_radps / st.v_mps


def test_small_angles_hold_what_the_single_track_model_holds():
    """At 0.1 and 0.2 rad the slip angles are small and the four-wheel plant is the
    identified single-track model with the differential (mpc.compensation.single_track): the
    same steady curvature to 0.5 % (measured: within 0.1 %) from 0.6 to 1.8 m/s. (At 0.5 m/s
    the inner wheels run below the identified range's 0.5 m/s, where the plant clips each
    wheel's stiffness polynomial and the model the car's: 0.8-1.6 % apart; at 2 m/s the
    drive gives out from 0.3 rad.)"""
    from mpc.compensation import single_track
    from mpc.kernels import MPC_KERNELS
    from mpc.vehicle import SAV

    MPC_KERNELS.load()
    P = single_track.pack(SAV)
    m = steady_map("sav")
    for i, v in enumerate(m.speeds_mps):
        if not 0.6 <= v <= 1.8:
            continue
        for j, d in enumerate(m.angles_rad[:2]):
            r, _ = single_track.steady_yaw(float(d), float(v), 1.0, 1.0, P)
            assert m.curvature_1pm[i, j] == pytest.approx(r / v, rel=0.005), (v, d)


def test_large_angles_on_soft_tyres_hold_less_than_the_model_and_what_a_long_run_holds():
    """Tyres x0.6 at 0.7 m/s: 0.6 rad holds what a separate 8 s run holds (1 %: the map's
    1.5 s from the previous angle against 8 s from a straight), at least 10 % less than the
    single-track model (1.65 1/m: measured 1.42), and 0.7 rad hardly more than 0.6 does."""
    from mpc.compensation import single_track
    from mpc.kernels import MPC_KERNELS
    from mpc.vehicle import SAV

    MPC_KERNELS.load()
    m = steady_map("sav", Perturbation(tyre_stiffness=0.6))
    i = list(m.speeds_mps).index(0.7)
    j6, j7 = list(m.angles_rad).index(0.6), list(m.angles_rad).index(0.7)
    k6 = m.curvature_1pm[i, j6]
    assert k6 == pytest.approx(_long_turn(0.6, 0.7, 0.6), rel=0.01)
    r, _ = single_track.steady_yaw(0.6, 0.7, 0.6, 0.6, single_track.pack(SAV))
    assert k6 < 0.9 * r / 0.7
    assert m.curvature_1pm[i, j7] < 1.05 * k6


def test_softer_tyres_and_more_mass_hold_less():
    """Every speed's tightest turn: tyres x0.6 < x0.8 < nominal < x1.4, and mass x1.3 below
    nominal (the car's understeer grows as m / C)."""
    caps = {}
    for key, pert in [("0.6", Perturbation(tyre_stiffness=0.6)),
                      ("0.8", Perturbation(tyre_stiffness=0.8)), ("1", None),
                      ("1.4", Perturbation(tyre_stiffness=1.4)), ("m1.3", Perturbation(mass=1.3))]:
        m = steady_map("sav", pert)
        caps[key] = np.array([m.capacity_1pm(v) for v in (0.5, 0.7, 1.0, 1.4)])
    assert np.all(caps["0.6"] < caps["0.8"]) and np.all(caps["0.8"] < caps["1"])
    assert np.all(caps["1"] < caps["1.4"]) and np.all(caps["m1.3"] < caps["1"])


def test_the_map_is_measured_once_per_car():
    """The same car gives the same map (kept); the sensors' noise and the delays do not
    change the car's steady turns, so they share it; the tyres do not."""
    a = steady_map("sav", Perturbation(tyre_stiffness=0.8))
    assert steady_map("sav", Perturbation(tyre_stiffness=0.8, noise=1.0, delay_s=0.3)) is a
    assert steady_map("sav", Perturbation(tyre_stiffness=0.9)) is not a


def test_the_ideal_plant_is_the_kinematic_model():
    """`ideal` holds tan(delta) / L exactly; its authority at full lock is tan(0.7) / L."""
    m = steady_map("ideal")
    assert np.allclose(m.curvature_1pm, np.tan(m.angles_rad)[None, :] / 0.174, rtol=1e-12)
    share, d = authority(m, [0.5, -2.0, 6.0], 1.0)
    cap = math.tan(0.7) / 0.174
    assert share == pytest.approx([0.5 / cap, 2.0 / cap, 6.0 / cap], rel=1e-12)
    assert np.isfinite(d[:2]).all() and math.isnan(d[2]) and d[1] < 0.0
    # Between the grid's angles the steady angle is linear in curvature: within the chord
    # error of tan over 0.1 rad (below 1 % up to 0.7 rad).
    assert abs(d[0]) == pytest.approx(math.atan(0.5 * 0.174), rel=0.01)


def test_the_vectorised_authority_is_its_one_sample_oracle():
    """authority() over arrays gives the oracle's share and steering_rad sample by sample
    (one reading of the map, written twice), beyond the grid's speeds too; capacity_1pm is
    the oracle's largest curvature."""
    m = steady_map("sav", Perturbation(tyre_stiffness=0.6))
    rng = np.random.default_rng(0)
    k, v = rng.uniform(-3.0, 3.0, 400), rng.uniform(0.3, 2.3, 400)
    got, d = authority(m, k, v)
    assert got == pytest.approx([share(m, a, b) for a, b in zip(k, v, strict=True)], rel=1e-12)
    want = np.array([steering_rad(m, a, b) for a, b in zip(k, v, strict=True)])
    assert np.array_equal(np.isnan(d), np.isnan(want))
    assert d[~np.isnan(d)] == pytest.approx(want[~np.isnan(want)], rel=1e-12, abs=1e-15)
    for vv in (0.3, 0.65, 1.0, 2.3):
        assert m.capacity_1pm(vv) == pytest.approx(_rising(m, vv)[1][-1], rel=1e-12)


def test_a_synthetic_map_saturates_and_extrapolates_as_documented():
    """A row that rises then falls ends at its peak (more steering turns the car no more);
    an unmeasured tail is extrapolated from the last two measured angles."""
    from testbed.plant.steady_map import _extrapolate_tails

    d = np.array([0.2, 0.4, 0.6])
    k = np.array([[1.0, 1.5, 1.4], [1.0, 2.0, np.nan]])
    _extrapolate_tails(k, d)
    assert k[1, 2] == pytest.approx(3.0)
    m = SteadyMap(np.array([1.0, 2.0]), d, k)
    assert m.capacity_1pm(1.0) == pytest.approx(1.5) and m.capacity_1pm(2.0) == pytest.approx(3.0)
    sh, d = authority(m, [1.25, 1.6, 3.0], 1.0)
    assert d[0] == pytest.approx(0.3) and math.isnan(d[1]) and sh[2] == pytest.approx(2.0)
