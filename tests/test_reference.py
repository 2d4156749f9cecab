"""Reference trajectories: analytic geometry, time law, Frenet projection (eqs. 1, 3-4)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import fresnel

from mpc.reference.generators import Segment, from_segments
from mpc.reference.path_fit import from_path, from_timed_path
from mpc.reference.trajectory import FrenetError, Trajectory, TrajectoryError, wrap_angle

R = 1.5


def circle(r: float = R, laps: int = 1) -> Trajectory:
    t = Trajectory.from_curvature(
        lambda s: np.full_like(s, 1.0 / r), np.zeros_like, 2 * np.pi * r, 1.0, y0=-r, closed=True
    )
    return t.with_laps(laps)


def clothoid(a: float = 1.0, length: float = 2.0) -> Trajectory:
    """kappa = s / a^2; x, y are Fresnel integrals."""
    return Trajectory.from_curvature(
        lambda s: s / a**2, lambda s: np.full_like(s, 1.0 / a**2), length, 1.0
    )


def s_bend() -> Trajectory:
    S, A = Segment.straight, Segment.arc
    return from_segments([S(1.0, 1.0), A(1.0, 1.2, 1.0), A(0.8, -1.5, 1.0), S(1.0, 1.0)])


# Tables are integrated by Simpson's rule at 5 mm: error ~ ds^4 kappa^3, below 1e-9 m here.
GEOM_TOL = 1e-8


def test_circle_matches_analytic():
    t = circle()
    s = np.linspace(0.0, t.length_m, 1001)
    r = t.sample(s)
    np.testing.assert_allclose(np.hypot(r.x_m, r.y_m), R, atol=GEOM_TOL)
    np.testing.assert_allclose(r.psi_rad, s / R, atol=GEOM_TOL)
    np.testing.assert_allclose(r.kappa_1pm, 1.0 / R, atol=1e-12)
    assert t.length_m == pytest.approx(2 * np.pi * R, rel=1e-12)


def test_clothoid_matches_fresnel_integrals():
    a = 1.0
    t = clothoid(a)
    s = np.linspace(0.0, t.length_m, 777)
    r = t.sample(s)
    fs, fc = fresnel(s / (a * np.sqrt(np.pi)))
    np.testing.assert_allclose(r.x_m, a * np.sqrt(np.pi) * fc, atol=GEOM_TOL)
    np.testing.assert_allclose(r.y_m, a * np.sqrt(np.pi) * fs, atol=GEOM_TOL)
    np.testing.assert_allclose(r.psi_rad, s**2 / (2 * a**2), atol=GEOM_TOL)
    np.testing.assert_allclose(r.kappa_1pm, s / a**2, atol=1e-9)
    np.testing.assert_allclose(r.dkappa_1pm2, 1.0 / a**2, atol=1e-9)


def test_circle_from_points_recovers_curvature():
    """Sampled points through the quintic smoothing spline: curvature within 0.1 %."""
    th = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    t = from_path(R * np.cos(th), R * np.sin(th), 1.0, smoothing_m=1e-5, closed=True)
    assert t.closed
    # Smoothing may pull the circle in by its RMS bound, which shortens it by 2 pi times that.
    assert t.length_m == pytest.approx(2 * np.pi * R, abs=2 * np.pi * 1e-5)
    s = np.linspace(0, t.length_m, 1000)
    np.testing.assert_allclose(t.curvature(s), 1.0 / R, rtol=1e-3)
    # FITPACK keeps the RMS distance below the smoothing target; the largest is of that order.
    assert t.smoothing_deviation_m < 1e-4


def test_time_law_is_consistent():
    t = from_segments(
        [Segment.straight(5.0, 0.6), Segment.straight(5.0, 1.6), Segment.straight(5.0, 1.6)],
        accel_mps2=0.6,
    )
    s = np.linspace(0.0, t.length_m, 301)
    np.testing.assert_allclose(t.s_at_time(t.time_at(s)), s, atol=1e-9)
    # ds/dt = v: the numerical derivative of s(t) matches the speed profile.
    tt = np.linspace(0.5, t.duration_s - 0.5, 200)
    dt = 1e-4
    v_num = (t.s_at_time(tt + dt) - t.s_at_time(tt - dt)) / (2 * dt)
    np.testing.assert_allclose(v_num, t.speed(t.s_at_time(tt)), rtol=1e-5)


def test_timed_samples_give_the_time_law():
    """Eq. (1): samples of a circle travelled at a speed rising from 0.8 to 1.2 m/s."""
    tt = np.linspace(0.0, 6.0, 301)
    s_true = 0.8 * tt + 0.5 * (0.4 / 6.0) * tt**2
    x, y = R * np.sin(s_true / R), R - R * np.cos(s_true / R)
    t = from_timed_path(tt, x, y, smoothing_m=1e-6)
    s = t.s_at_time(tt[5:-5])
    np.testing.assert_allclose(s, s_true[5:-5], atol=1e-3)
    v_true = 0.8 + (0.4 / 6.0) * tt[5:-5]
    np.testing.assert_allclose(t.speed(s), v_true, atol=5e-3)


def test_laps_wrap_geometry_and_time():
    t = circle(laps=3)
    assert t.total_length_m == pytest.approx(3 * t.length_m)
    assert t.duration_s == pytest.approx(3 * t.lap_time_s)
    a, b = t.sample(1.0), t.sample(1.0 + 2 * t.length_m)
    assert float(a.x_m) == pytest.approx(float(b.x_m), abs=1e-12)
    assert float(b.t_s) == pytest.approx(float(a.t_s) + 2 * t.lap_time_s)
    # Projection keeps s unwrapped: near the end of lap 2 it stays there.
    s2 = 2 * t.length_m - 0.05
    r = t.sample(s2)
    fp = t.project(float(r.x_m), float(r.y_m), float(r.psi_rad), s_hint=s2 - 0.1)
    assert fp.s_m == pytest.approx(s2, abs=1e-9)


def test_open_path_extends_straight_beyond_its_end():
    t = s_bend()
    end = t.sample(t.length_m)
    past = t.sample(t.length_m + 0.5)
    assert float(past.x_m) == pytest.approx(float(end.x_m) + 0.5 * np.cos(float(end.psi_rad)))
    assert float(past.kappa_1pm) == 0.0


@pytest.mark.parametrize(
    "make",
    [lambda: circle(laps=2), clothoid, s_bend],
    ids=["circle", "clothoid", "s-bend"],
)
@settings(max_examples=60, deadline=None)
@given(u=st.floats(0.0, 1.0), lat=st.floats(-1.0, 1.0), dpsi=st.floats(-1.2, 1.2))
def test_projection_recovers_frenet_coordinates(make, u, lat, dpsi):
    """r(s) + e_y n(s) with |e_y| below half the smallest radius projects back to (s, e_y)."""
    t = make()
    kmax = float(np.max(np.abs(t.kappa)))
    e_y = 0.49 * lat / max(kmax, 0.5)
    s = u * t.total_length_m if t.closed else 0.02 + u * (t.length_m - 0.04)
    r = t.sample(s)
    psi_r = float(r.psi_rad)
    x = float(r.x_m) - e_y * np.sin(psi_r)
    y = float(r.y_m) + e_y * np.cos(psi_r)
    fp = t.project(x, y, psi_r + dpsi, s_hint=s + 0.15)
    assert fp.s_m == pytest.approx(s, abs=1e-6)
    assert fp.e_y_m == pytest.approx(e_y, abs=1e-6)
    assert fp.e_psi_rad == pytest.approx(dpsi, abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(u=st.floats(0.0, 1.0), lat=st.floats(-1.0, 1.0))
def test_global_search_without_hint(u, lat):
    """With no hint (or a hopeless one) the global search finds the point on a circle."""
    t = circle()
    s = u * t.length_m * 0.999
    e_y = 0.49 * R * lat
    r = t.sample(s)
    x = float(r.x_m) - e_y * np.sin(float(r.psi_rad))
    y = float(r.y_m) + e_y * np.cos(float(r.psi_rad))
    for hint in (None, s + 0.5 * t.length_m):
        fp = t.project(x, y, float(r.psi_rad), s_hint=hint)
        assert float(wrap_angle(2 * np.pi * (fp.s_m - s) / t.length_m)) == pytest.approx(
            0.0, abs=1e-6
        )
        assert fp.e_y_m == pytest.approx(e_y, abs=1e-6)


def test_heading_error_wraps():
    t = circle()
    r = t.sample(0.3)
    fp = t.project(float(r.x_m), float(r.y_m), float(r.psi_rad) + 2 * np.pi + 0.1, s_hint=0.3)
    assert fp.e_psi_rad == pytest.approx(0.1, abs=1e-9)


def test_projection_refuses_the_centre_of_curvature():
    """Assumption 2: 1 - kappa e_y > 0. At the centre of a circle every point is closest and
    1 - kappa e_y = 0: refused. (A point past the centre projects, correctly, onto the far side.)
    """
    t = circle()  # centred on the origin
    with pytest.raises(FrenetError, match="Assumption 2"):
        t.project(0.0, 0.0, 0.0, s_hint=0.0)
    fp = t.project(0.0, 0.2 * R, 0.0, s_hint=0.2)
    assert fp.s_m == pytest.approx(0.5 * t.length_m, abs=1e-9)
    assert fp.e_y_m == pytest.approx(0.8 * R, abs=1e-9)


def test_window_miss_falls_back_to_global_search():
    """A jump well past the search window (a reset, a glitch) is still projected correctly."""
    t = s_bend()
    s_true = t.length_m - 0.3
    r = t.sample(s_true)
    fp = t.project(float(r.x_m), float(r.y_m), float(r.psi_rad), s_hint=0.1, window_m=0.5)
    assert fp.s_m == pytest.approx(s_true, abs=1e-9)


@pytest.mark.parametrize(
    ("x", "y", "match"),
    [
        ([0, 1, 1, 2, 3, 4, 5], [0, 0, 0, 0, 0, 0, 0], "repeats"),
        ([0, 1, 2], [0, 0, 0], "at least 6"),
        ([0, 1, np.nan, 3, 4, 5], [0, 0, 0, 0, 0, 0], "finite"),
    ],
)
def test_bad_points_are_refused(x, y, match):
    with pytest.raises(TrajectoryError, match=match):
        from_path(x, y, 1.0)


def test_time_must_increase():
    with pytest.raises(TrajectoryError, match="not increasing"):
        from_timed_path([0, 1, 2, 2, 3, 4], [0, 1, 2, 3, 4, 5], [0] * 6)


@pytest.mark.parametrize("name", ["paper", "circle", "lemniscate"])
def test_heading_alone_equals_the_sampled_heading(name):
    """Trajectory.heading (the LPV MPC's mean curvature needs only psi) returns exactly what
    sample() does, on open and closed paths, across laps and past the ends."""
    from testbed.references.scenarios import scenario

    t = scenario(name).trajectory()
    s = np.linspace(-1.0, 1.5 * t.total_length_m, 2001)
    assert np.array_equal(t.heading(s), t.sample(s).psi_rad)


# ------------------------------------------------------------- issue 12: honest smoothing
def chicane_points(spacing: float = 0.05):
    """A clothoid double chicane that starts and ends with 3 m straights, sampled as points."""
    from mpc.reference.generators import Segment

    S, A = Segment.straight, Segment.arc
    d = np.pi / 180
    segs = [S(3.0, 1.2), A(1.5, 40 * d, 1.2), A(1.5, -80 * d, 1.2), A(1.5, 40 * d, 1.2),
            S(2.0, 1.2), A(1.5, -40 * d, 1.2), A(1.5, 80 * d, 1.2), A(1.5, -40 * d, 1.2),
            S(3.0, 1.2)]
    t = from_segments(segs, kappa_blend_m=1.0)
    r = t.sample(np.arange(0.0, t.length_m, spacing))
    return t, r.x_m, r.y_m


@pytest.mark.parametrize("spacing", [0.02, 0.05, 0.33])
def test_ends_of_an_open_path_keep_the_datas_heading_and_curvature(spacing):
    """A path that starts and ends straight: |kappa| < 0.01 1/m and the heading within
    0.005 rad at both ends (it was -0.34 1/m and 0.1 rad off with a free end)."""
    _, x, y = chicane_points(spacing)
    t = from_path(x, y, 1.2)
    assert abs(t.kappa[0]) < 0.01 and abs(t.kappa[-1]) < 0.01
    end_heading = np.arctan2(y[-1] - y[-2], x[-1] - x[-2])
    assert abs(t.psi[0] - 0.0) < 0.005 and abs(wrap_angle(t.psi[-1] - end_heading)) < 0.005


def test_ends_on_a_curve_keep_the_datas_curvature():
    """A path that starts and ends on an arc of 2 m radius: the ends keep 0.5 1/m."""
    th = np.linspace(0.0, 2.0, 200)
    t = from_path(2 * np.cos(th), 2 * np.sin(th), 1.0)
    assert t.kappa[0] == pytest.approx(0.5, abs=0.01)
    assert t.kappa[-1] == pytest.approx(0.5, abs=0.01)


def test_near_ends_do_not_close_a_path():
    """A 340 degree turn of 1.5 m radius, points 0.3 m apart: its ends are 0.72 m apart, within
    three spacings, and it was closed into a loop with a corner it does not have. Now a path is
    closed only when told, or when its last point repeats its first."""
    th = np.arange(0, np.deg2rad(340), 0.3 / 1.5)
    x, y = 1.5 * np.sin(th), 1.5 * (1 - np.cos(th))
    assert not from_path(x, y, 1.0).closed
    th = np.linspace(0, 2 * np.pi, 201)  # the last point repeats the first
    assert from_path(np.cos(th), np.sin(th), 1.0).closed
    assert from_path(np.cos(th[:-1]), np.sin(th[:-1]), 1.0, closed=True).closed
    assert not from_path(np.cos(th[:-3]), np.sin(th[:-3]), 1.0).closed


def test_a_path_out_and_back_along_one_line_is_refused():
    x = np.concatenate([np.linspace(0, 5, 51), np.linspace(5, 0, 51)[1:]])
    with pytest.raises(TrajectoryError, match="cusp"):
        from_path(x, np.zeros_like(x), 1.0)


def test_the_time_law_keeps_within_the_data():
    """A 0.5 m/s hold, then a ramp: smoothing dipped it to 0.497 m/s (below the identified
    range); now the speed stays within the samples' own interval speeds."""
    tt = np.arange(0, 20, 0.1)
    v = np.where(tt < 5, 0.5, np.where(tt < 10, 0.5 + 0.2 * (tt - 5), 1.5))
    s = np.concatenate([[0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.1)])
    t = from_timed_path(tt, s, np.zeros_like(tt))
    assert t.v.min() >= 0.5 - 1e-12 and t.v.max() <= 1.5 + 1e-12


def test_a_time_law_that_waits_at_its_ends_starts_and_stops_at_rest():
    t_s = np.arange(0.0, 8.0, 0.05)
    v = np.clip(np.minimum(t_s - 1.0, 7.0 - t_s), 0.0, 1.0)  # wait, ramp, ramp down, wait
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.05)])
    t = from_timed_path(t_s, s, 0.1 * np.sin(s))
    assert t.v[0] == 0.0 and t.v[-1] == 0.0 and t.v[1:-1].min() > 0.0
    assert np.isfinite(t.duration_s) and t.duration_s == pytest.approx(6.0, abs=0.1)


def test_time_law_from_rest_is_finite_and_exact():
    """v = sqrt(2 a s): t = sqrt(2 s / a), which a quadrature of 1 / v cannot give."""
    a = 0.5
    t = Trajectory.from_curvature(np.zeros_like, np.zeros_like, 4.0,
                                  lambda s: np.sqrt(2 * a * s))
    s = np.array([0.0, 0.01, 1.0, 4.0])
    np.testing.assert_allclose(t.time_at(s), np.sqrt(2 * s / a), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(t.s_at_time(np.sqrt(2 * s / a)), s, atol=1e-9)
    assert float(t.sample(0.0).a_mps2) == pytest.approx(a, rel=1e-6)


def test_cumulative_simpson_is_scipys_bit_for_bit():
    """mpc.reference.trajectory.cumulative_simpson (here so that a reference does not import
    scipy.integrate) against scipy.integrate.cumulative_simpson for equal intervals: the
    same arithmetic in the same order, so the same bits, odd and even lengths from 3 on."""
    from scipy.integrate import cumulative_simpson as scipy_cs

    from mpc.reference.trajectory import cumulative_simpson

    rng = np.random.default_rng(2)
    for n in (3, 4, 5, 6, 11, 1000, 20001):
        f = rng.normal(size=n)
        dx = float(rng.uniform(1e-3, 1.0))
        np.testing.assert_array_equal(cumulative_simpson(f, dx, 0.25),
                                      scipy_cs(f, dx=dx, initial=0.25))
    with pytest.raises(ValueError):
        cumulative_simpson(np.ones(2), 0.1)


@pytest.mark.parametrize("name", ["closed", "open", "rest"])
def test_speed_curvature_is_its_oracle_to_the_bit(name):
    """Trajectory.speed_curvature (the compiled kernel) against its plain-Python twin
    (tests/oracles/reference.py) at random arc lengths over laps and past an open path's ends:
    the same operations in the same order, so equal to the last bit."""
    from tests.oracles.reference import speed_curvature as oracle

    tt = np.linspace(0.0, 8.0, 81)
    traj = {
        "closed": circle(laps=2),
        "open": s_bend(),
        "rest": from_timed_path(tt, tt**2 / 8, 0.3 * np.sin(tt**2 / 8)),  # from rest, braking
    }[name]
    rng = np.random.default_rng(7)
    for s in rng.uniform(-1.0, traj.total_length_m + 2.0, 400):
        assert traj.speed_curvature(float(s)) == oracle(traj, float(s))


@pytest.mark.parametrize("name", ["closed", "open", "rest"])
def test_speed_max_is_its_oracle_and_the_dense_max(name):
    """mpc.reference.tables_compiled.speed_max against its twin (tests/oracles/reference.py),
    to the bit, on random stretches over laps and past an open path's ends; and against the
    largest of 50 samples per table cell, which it may miss by the interpolant's departure
    between two table points: at most ds^2 max|v''| / 8, v'' measured on those samples (the
    reference from rest has its largest near the start, where v = sqrt(2 a s) bends)."""
    from mpc.reference.tables_compiled import speed_max
    from tests.oracles.reference import speed_max as oracle

    tt = np.linspace(0.0, 8.0, 81)
    traj = {"closed": circle(laps=2), "open": s_bend(),
            "rest": from_timed_path(tt, tt**2 / 8, 0.3 * np.sin(tt**2 / 8))}[name]
    rng = np.random.default_rng(3)
    for s0 in rng.uniform(-0.5, traj.total_length_m + 0.5, 40):
        s1 = s0 + float(rng.uniform(0.0, 1.0))
        got = speed_max(traj, s0, s1)
        assert got == oracle(traj, s0, s1)
        ss = np.linspace(s0, s1, max(int(50 * (s1 - s0) / traj.ds_m), 3))
        vs = np.array([traj.speed_curvature(float(s))[0] for s in ss])
        curv = np.abs(np.gradient(np.gradient(vs, ss), ss)).max() if ss[1] > ss[0] else 0.0
        assert vs.max() - (traj.ds_m**2 * curv / 8 + 1e-12) <= got <= vs.max() + 1e-12


def _kinds() -> dict[str, Trajectory]:
    """References of every kind the tables take: closed over laps, open, from rest and
    braking to rest (a time law with zero speeds), and a built-in circuit."""
    from testbed.references.circuits import stop_and_go
    from testbed.references.scenarios import scenario

    tt = np.linspace(0.0, 8.0, 81)
    return {
        "circle, 2 laps": circle(laps=2),
        "s-bend": s_bend(),
        "clothoid": clothoid(),
        "from rest": from_timed_path(tt, tt**2 / 8, 0.3 * np.sin(tt**2 / 8)),
        "stop-and-go": from_timed_path(*stop_and_go()),
        "gipsa-track": scenario("gipsa-track").trajectory(),
    }


@pytest.mark.parametrize("name", list(_kinds()))
def test_sample_heading_and_time_law_are_their_oracle_to_the_bit(name):
    """Trajectory.sample, heading and s_at_time (compiled kernels) against their numpy twins
    (tests/oracles/reference.py) on random arc lengths and times, from before the start to
    past the end and over laps: the same operations in the same order, so equal to the last
    bit; past an open path's ends x and y add beyond * cos(psi), where numpy's cos and libm's
    may differ in the last bit (1e-15 m)."""
    from tests.oracles import reference as oracle

    traj = _kinds()[name]
    rng = np.random.default_rng(3)
    s = rng.uniform(-1.0, traj.total_length_m + 2.0, 2000)
    got, want = traj.sample(s), oracle.sample(traj, s)
    inside = (s >= 0.0) & (s <= traj.total_length_m) | traj.closed
    for field in ("psi_rad", "kappa_1pm", "dkappa_1pm2", "v_mps", "a_mps2", "t_s"):
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field), err_msg=field)
    for field in ("x_m", "y_m"):
        a, b = getattr(got, field), getattr(want, field)
        np.testing.assert_array_equal(a[inside], b[inside], err_msg=field)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=field)
    np.testing.assert_array_equal(traj.heading(s), oracle.heading(traj, s))
    t = rng.uniform(-1.0, traj.duration_s + 3.0, 2000)
    np.testing.assert_array_equal(traj.s_at_time(t), oracle.s_at_time(traj, t))
    # shapes and scalars as numpy gives them: a scalar in, a numpy scalar out
    assert isinstance(traj.sample(0.3).t_s, np.float64) and np.ndim(traj.s_at_time(1.0)) == 0
    assert traj.sample(s.reshape(40, 50)).v_mps.shape == (40, 50)
    assert traj.time_at(0.25) == oracle.sample(traj, 0.25).t_s


def test_a_nan_arc_length_is_refused_not_read_out_of_the_tables():
    """The kernels index the tables by the arc length: a NaN (or an infinity on a closed path)
    is a ValueError naming it, never a read outside the tables."""
    for traj, bad in ((circle(), np.inf), (circle(), np.nan), (s_bend(), np.nan)):
        with pytest.raises(ValueError, match="finite number"):
            traj.sample(np.array([0.1, bad]))
        with pytest.raises(ValueError, match="finite number"):
            traj.s_at_time(bad)
    assert np.isinf(s_bend().sample(np.inf).t_s)  # an open path runs on along its end tangent


# ------------------------------------------------- time-stamped files nobody here wrote
def _timed_file(path, phases, lead_rest_s=0.0, radius_m=8.0, noise_m=0.0, seed=0):
    """A time-stamped CSV of a car that follows ``phases`` of (seconds, v from, v to) with
    cosine speed ramps along an arc, every 0.1 s, written to micrometres (as a logger would),
    after ``lead_rest_s`` at rest; returns the samples' arc lengths."""
    dt, fine = 0.1, 1e-3
    tf, vf, t0 = [], [], 0.0
    for span, va, vb in phases:
        t = np.arange(0.0, span, fine)
        tf.append(t + t0)
        vf.append(va + (vb - va) * 0.5 * (1 - np.cos(np.pi * t / span)))
        t0 += span
    tf, vf = np.concatenate(tf), np.concatenate(vf)
    sf = np.concatenate([[0.0], np.cumsum(0.5 * (vf[1:] + vf[:-1]) * fine)])
    t = np.arange(0.0, t0 - dt / 2, dt)
    s = np.interp(t, tf, sf)
    n_rest = round(lead_rest_s / dt)
    s = np.concatenate([np.zeros(n_rest), s])
    t = np.arange(len(s)) * dt
    x, y = radius_m * np.sin(s / radius_m), radius_m * (1 - np.cos(s / radius_m))
    moving = np.concatenate([[False] * n_rest, np.ones(len(s) - n_rest, bool)])
    if noise_m:
        x = x + np.random.default_rng(seed).normal(0, noise_m, len(x)) * moving
        y = y + np.random.default_rng(seed + 1).normal(0, noise_m, len(y)) * moving
    path.write_text("t_s,x_m,y_m\n" + "".join(f"{a:.6f},{b:.6f},{c:.6f}\n"
                                             for a, b, c in zip(t, x, y, strict=True)))
    return t, s


def _per_period_da(t, v):
    a = np.diff(v) / np.diff(t)
    return np.abs(np.diff(a))


STOP_AND_GO = {
    "stop-and-go": ([(2, 0.6, 0.6), (4, 0.6, 1.2), (5, 1.2, 1.2), (4, 1.2, 0.6), (3, 0.6, 0.6),
                     (4, 0.6, 1.2), (4, 1.2, 1.2)], 0.0),
    "rest to rest": ([(4, 0.0, 1.0), (6, 1.0, 1.0), (4, 1.0, 0.0)], 0.0),
    "waits, then goes": ([(4, 0.0, 1.2), (5, 1.2, 1.2), (4, 1.2, 0.6), (3, 0.6, 0.6),
                          (4, 0.6, 1.2), (5, 1.2, 0.0)], 0.7),
    "slow creep": ([(6, 0.0, 0.8), (8, 0.8, 0.8), (6, 0.8, 0.0)], 1.3),
}


@pytest.mark.parametrize("name", list(STOP_AND_GO))
def test_a_smooth_time_stamped_file_gets_no_jerk_it_does_not_have(tmp_path, name):
    """Issue 32: a stop-and-go file changing its acceleration by 0.04 m/s^2 per 0.1 s at most
    was refused for 0.316 m/s^2 per period: the GCV cubic law, clipped to the samples'
    speeds, stepped the acceleration where the speed settled. The law is now the
    jerk-penalised quintic through the samples within their noise. Measured: the law's
    change of acceleration per period at the file's own stamps is within 4 % of the
    samples' finite differences (1.01-1.04); 1.1 leaves room for the difference between a
    chord's mean speed and the law's speed at a stamp. The first and last table cells of a
    rest are left out: a 5 mm cell from rest is driven at one constant acceleration
    (mpc.reference.trajectory's time law), its size set by the table, not by the law."""
    from testbed.references.from_file import load_reference

    phases, lead = STOP_AND_GO[name]
    t_file, s_file = _timed_file(tmp_path / "f.csv", phases, lead)
    ref = load_reference(tmp_path / "f.csv")  # refused before
    traj = ref.trajectory
    moving = np.concatenate([[True], np.diff(s_file) > 0])
    data = _per_period_da(t_file[moving][1:], np.diff(s_file[moving]) / 0.1)
    lo = traj.t[1] if traj.v[0] == 0.0 else 0.0
    hi = traj.t[-2] if traj.v[-1] == 0.0 else traj.t[-1]
    tt = np.arange(lo, hi, 0.1)
    law = _per_period_da(tt, np.interp(tt, traj.t, traj.v))
    assert law.max() <= 1.1 * data.max(), (law.max(), data.max())
    rests = [phases[0][1] == 0.0, phases[-1][2] == 0.0]
    assert [traj.v[0] == 0.0, traj.v[-1] == 0.0] == rests  # exactly 0 where it rests
    assert traj.v[1:-1].min() > 0.0


def test_a_logged_stop_and_go_file_is_smoothed_within_its_noise(tmp_path):
    """The same file with 2 mm of position noise (finite differences of 2.6 m/s^2 per
    period): the law is smoothed to the noise, within the envelope's 0.2 m/s^2 per period."""
    from testbed.references.from_file import load_reference

    phases, lead = STOP_AND_GO["stop-and-go"]
    _timed_file(tmp_path / "f.csv", phases, lead, noise_m=0.002, seed=3)
    traj = load_reference(tmp_path / "f.csv").trajectory
    tt = np.arange(0.0, traj.t[-1], 0.1)
    assert _per_period_da(tt, np.interp(tt, traj.t, traj.v)).max() < 0.05
    assert traj.timing_deviation_s < 0.05
