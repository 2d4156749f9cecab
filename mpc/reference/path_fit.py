"""From path points to a reference's tables: checks, the smoothing spline, arc-length tables.

:func:`from_path` and :func:`from_timed_path` build a
:class:`mpc.reference.trajectory.Trajectory` from points (their docstrings say what they do):

1. :func:`fit_path` checks the points (finite, no repeats, at least 6, at least
   :data:`MIN_PATH_LENGTH_M` and at most :data:`MAX_PATH_LENGTH_M` long), closes the path only
   when its last point repeats its first within :data:`CLOSE_TOL_M`, and fits the quintic
   smoothing spline (:mod:`mpc.reference.smoothing`);
2. :func:`tables_from_spline` tabulates the spline on a uniform arc-length grid (position,
   heading, curvature and its derivative from the spline's derivatives), refusing cusps;
3. the speed: per point, carried by arc length (:func:`from_path`), or the time law of
   time-stamped samples, a jerk-penalised quintic within their noise
   (:func:`from_timed_path`, checked against the stamps to :data:`TIMING_TOL_S`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import cumulative_simpson
from scipy.interpolate import splev

from mpc.reference.smoothing import SmoothingError, smooth_law, smooth_path
from mpc.reference.trajectory import DEFAULT_DS_M, Trajectory, TrajectoryError

# The ends of a path coincide (it is a loop) when they are this close, m: a repeated first point,
# as closed polylines are usually written, survives rounding and --scale at this tolerance,
# while any real gap between the ends of an open path is larger.
CLOSE_TOL_M = 1e-3
MIN_PATH_LENGTH_M = 1.0  # four car lengths: shorter paths are refused, not tracked
# The longest path (one lap) tabulated: 2 km is a 30 km circuit at 1:15, 400,000 table points
# at 5 mm. Beyond that the tables would take gigabytes (millimetres read as metres, say).
MAX_PATH_LENGTH_M = 2000.0
# A time law may differ from the stamps it is fitted to by at most one control period: more,
# and it is not the reference the file asked for (it was re-timed to stay smooth).
TIMING_TOL_S = 0.1
# Faster than this between two samples is a broken file, not a car (50 times the identified
# range's top): a jump of the stamps, refused before any law is fitted through it.
MAX_SAMPLE_SPEED_MPS = 100.0
TIMING_V_FLOOR_MPS = 0.5  # the identified speed range's lower end
# Largest mismatch (rad) between the heading's change over one table cell and the curvature's
# integral over it, far above the interpolation's error (1e-9 rad) and far below a reversal.
CUSP_TOL_RAD = 0.1


@dataclass(frozen=True)
class PathFit:
    """A smoothing spline through path points: its parameter u (chord length, 0 at the first
    point) at the points, whether it is closed, the points' speeds, and the points."""

    tck: tuple
    u: NDArray
    closed: bool
    v: NDArray | float | None
    x: NDArray
    y: NDArray

    def deviation(self) -> float:
        return _deviation(self.tck, self.u, self.x, self.y)


def fit_path(
    x: ArrayLike,
    y: ArrayLike,
    v: ArrayLike | float | None,
    closed: bool | None,
    smoothing_m: float,
) -> PathFit:
    """Validate points and fit the quintic (periodic when closed) smoothing spline."""
    xa = np.asarray(x, dtype=float).ravel()
    ya = np.asarray(y, dtype=float).ravel()
    if xa.shape != ya.shape:
        raise TrajectoryError("x and y must have the same length")
    if not (np.all(np.isfinite(xa)) and np.all(np.isfinite(ya))):
        raise TrajectoryError("path points must be finite")
    vv: NDArray | float | None
    if v is None or np.ndim(v) == 0:
        vv = None if v is None else float(v)
    else:
        vv = np.asarray(v, dtype=float).ravel()
        if vv.shape != xa.shape:
            raise TrajectoryError("v must be a constant or have one value per point")
    with np.errstate(over="ignore", invalid="ignore"):
        seg = np.hypot(np.diff(xa), np.diff(ya))
    if not np.all(np.isfinite(seg)):
        raise TrajectoryError("path points are too large to measure (over 1e150 m apart)")
    if len(xa) >= 2 and np.any(seg == 0.0):
        i = int(np.argmax(seg == 0.0)) + 1
        raise TrajectoryError(f"point {i} repeats point {i - 1}")
    x_pts, y_pts = xa, ya
    if len(xa) >= 3 and np.hypot(xa[-1] - xa[0], ya[-1] - ya[0]) <= CLOSE_TOL_M:
        if closed is None:
            closed = True
        if closed:  # the last point repeats the first: drop it
            xa, ya, seg = xa[:-1], ya[:-1], seg[:-1]
            if isinstance(vv, np.ndarray):
                vv = vv[:-1]
    closed = bool(closed)
    if len(xa) < 6:
        raise TrajectoryError(f"at least 6 path points are needed, got {len(xa)}")
    gap = float(np.hypot(xa[-1] - xa[0], ya[-1] - ya[0]))
    u = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(u[-1] + (gap if closed else 0.0))
    if length < MIN_PATH_LENGTH_M:
        raise TrajectoryError(
            f"the path is {length:.3g} m long; at least {MIN_PATH_LENGTH_M} m is needed")
    if length > MAX_PATH_LENGTH_M:
        raise TrajectoryError(
            f"the path is {length:.3g} m long; at most {MAX_PATH_LENGTH_M:g} m is accepted (a "
            f"full-size track needs --scale, e.g. 0.0667 for 1:15; millimetres need 0.001)")
    xs, ys, us = xa, ya, u
    if closed:
        xs, ys = np.append(xa, xa[0]), np.append(ya, ya[0])
        us = np.append(u, u[-1] + gap)
        if isinstance(vv, np.ndarray):
            vv = np.append(vv, vv[0])
    try:
        fit = smooth_path(xs, ys, us, closed, smoothing_m)
    except SmoothingError as exc:
        raise TrajectoryError(f"the path cannot be smoothed: {exc}") from None
    return PathFit(fit.tck, us, closed, vv, x_pts, y_pts)


def _spline_derivs(tck: tuple, u: NDArray, order: int) -> list[tuple[NDArray, NDArray]]:
    return [tuple(np.asarray(c) for c in splev(u, tck, der=d)) for d in range(1, order + 1)]


def _curvature_from_derivs(
    d1: tuple[NDArray, NDArray], d2: tuple[NDArray, NDArray], d3: tuple[NDArray, NDArray]
) -> tuple[NDArray, NDArray]:
    """kappa and dkappa/ds of a parametric curve from its first three parameter derivatives."""
    (x1, y1), (x2, y2), (x3, y3) = d1, d2, d3
    sp2 = x1 * x1 + y1 * y1
    sp = np.sqrt(sp2)
    cross = x1 * y2 - y1 * x2
    kappa = cross / sp**3
    dkappa_du = (x1 * y3 - y1 * x3) / sp**3 - 3.0 * cross * (x1 * x2 + y1 * y2) / sp**5
    return kappa, dkappa_du / sp


def tables_from_spline(
    tck: tuple, u_end: float, closed: bool, ds_m: float
) -> tuple[Trajectory, NDArray]:
    """Tabulate a parametric spline on a uniform arc-length grid; also return u at the grid."""
    nf = max(int(np.ceil(u_end / (0.25 * ds_m))), 64)
    uf = np.linspace(0.0, u_end, nf + 1)
    (x1, y1), = _spline_derivs(tck, uf, 1)
    speed_u = np.hypot(x1, y1)
    if np.any(speed_u < 1e-9):
        raise TrajectoryError(
            "the smoothed path has a cusp (zero tangent); smooth less or fix the points"
        )
    s_f = cumulative_simpson(speed_u, x=uf, initial=0.0)
    length = float(s_f[-1])
    n = max(int(np.ceil(length / ds_m)), 4)
    ds = length / n
    s_grid = np.arange(n + 1) * ds
    u_grid = np.interp(s_grid, s_f, uf)
    # Polish u(s) with two Newton steps on s(u) - s = 0 (ds/du = |r'(u)|).
    for _ in range(2):
        s_at = np.interp(u_grid, uf, s_f)
        (gx, gy), = _spline_derivs(tck, u_grid, 1)
        u_grid = u_grid - (s_at - s_grid) / np.hypot(gx, gy)
    u_grid = np.clip(u_grid, 0.0, u_end)
    px, py = (np.asarray(c) for c in splev(u_grid, tck))
    d1, d2, d3 = _spline_derivs(tck, u_grid, 3)
    psi = np.unwrap(np.arctan2(d1[1], d1[0]))
    kappa, dkappa = _curvature_from_derivs(d1, d2, d3)
    # The heading must turn as the curvature says (dpsi/ds = kappa). Where it does not, the
    # tangent flipped between two grid points: the path reverses on itself (a cusp), which no
    # car drives and whose curvature can even read zero (out and back along one line).
    miss = np.abs(np.diff(psi) - 0.5 * (kappa[1:] + kappa[:-1]) * ds)
    if np.any(miss > CUSP_TOL_RAD):
        j = int(np.argmax(miss))
        raise TrajectoryError(
            f"the path reverses on itself near s = {j * ds:.2f} m (its heading turns by "
            f"{abs(psi[j + 1] - psi[j]):.2f} rad in {1e3 * ds:.0f} mm, which its curvature does "
            f"not explain): a cusp, not a drivable path")
    if closed:
        px[-1], py[-1] = px[0], py[0]
        kappa[-1], dkappa[-1] = kappa[0], dkappa[0]
    ones = np.ones_like(px)
    traj = Trajectory(
        ds_m=ds,
        x=px,
        y=py,
        psi=psi,
        kappa=kappa,
        dkappa=dkappa,
        v=ones,
        dv=np.zeros_like(px),
        t=s_grid.copy(),
        closed=closed,
    )
    return traj, u_grid


def _closest(tck: tuple, u: NDArray, x: NDArray, y: NDArray) -> tuple[NDArray, NDArray]:
    """Each point's parameter on the spline, refined from its own (a local Newton search of
    the closest point), and its distance to the spline there, m."""
    uu = u[: len(x)].copy()
    for _ in range(5):
        sx, sy = (np.asarray(c) for c in splev(uu, tck))
        (dx, dy), (ddx, ddy) = _spline_derivs(tck, uu, 2)
        ex, ey = sx - x, sy - y
        g = ex * dx + ey * dy
        hss = dx * dx + dy * dy + ex * ddx + ey * ddy
        uu = uu - g / np.where(hss > 1e-12, hss, 1e-12)
    sx, sy = (np.asarray(c) for c in splev(uu, tck))
    return uu, np.hypot(sx - x, sy - y)


def _deviation(tck: tuple, u: NDArray, x: NDArray, y: NDArray) -> float:
    """Largest distance from the given points to the smoothed path, m.

    Each point is compared with the closest point of the spline near its own parameter (a
    local Newton refinement of the parameter), not merely with the spline at that parameter.
    """
    return float(np.max(_closest(tck, u, x, y)[1]))


def from_path(x: ArrayLike, y: ArrayLike, v: ArrayLike | float | None = None, *,
              closed: bool | None = None, smoothing_m: float = 0.005, source: str = "path",
              ds_m: float = DEFAULT_DS_M) -> Trajectory:
    """Build from path points ``x, y`` (m) with a speed ``v`` (m/s): constant or per point.

    The points are smoothed by a quintic smoothing spline whose RMS distance to them is at
    most ``smoothing_m`` (FITPACK's smoothing condition); the largest distance is kept in
    ``smoothing_deviation_m``. The path is closed when ``closed`` says so or, with
    ``closed=None``, when its last point repeats its first within
    :data:`mpc.reference.path_fit.CLOSE_TOL_M` (that point is then dropped); never because the ends
    are merely near. The smoothing (:mod:`mpc.reference.smoothing`) leaves the ends of an open path
    the heading and curvature of the points near them. A per-point speed is carried to the
    smoothed path by the points' arc length, linearly, so it never leaves the range of the
    data.
    """
    if v is None:
        raise TrajectoryError("a speed is needed: give v (constant or per point)")
    fit = fit_path(x, y, v, closed, smoothing_m)
    traj, u_grid = tables_from_spline(fit.tck, fit.u[-1], fit.closed, ds_m)
    s_pts = np.interp(fit.u, u_grid, np.arange(len(u_grid)) * traj.ds_m)
    if np.ndim(fit.v) == 0:
        v_grid = np.full_like(traj.x, float(fit.v))
    else:
        v_grid = np.interp(np.arange(len(traj.x)) * traj.ds_m, s_pts, fit.v)
    out = replace(traj, source=source, smoothing_deviation_m=fit.deviation())
    return out.with_speed_profile(v_grid)


LAW_BOUND_FLOOR_M = 1e-6  # a file's positions in micrometres: its rounding, not its noise


def _law_bound(s: NDArray, smoothing_m: float) -> float:
    """The RMS distance (m) the time law may keep from the samples' arc lengths ``s``: their
    own noise, as the third differences show it (robust: the median absolute third
    difference / 0.6745 / sqrt(20), since the third difference of white noise of deviation
    sigma has deviation sqrt(20) sigma), between LAW_BOUND_FLOOR_M and ``smoothing_m``. A
    clean file keeps its law (and its jerk) within micrometres; a logged one is smoothed
    within its noise, never more than the path."""
    d3 = np.diff(s, 3)
    if len(d3) == 0:
        return smoothing_m
    sigma = float(np.median(np.abs(d3))) / 0.6745 / np.sqrt(20.0)
    return float(np.clip(sigma, LAW_BOUND_FLOOR_M, smoothing_m))


def _leaves_rest(d: NDArray) -> int:
    """The sample at which a car waiting at its first position leaves it, from each sample's
    distance ``d`` to that position (m): the waiting samples are within CLOSE_TOL_M of it
    (a logged car at rest jitters), and the car leaves at the last of them from which the
    distance only grows. A smooth start creeps less than CLOSE_TOL_M in its first stamps:
    those are already its law, not a wait (the law would otherwise start late, and make up
    for it with a step of acceleration). 0 when the first sample already moves."""
    near = d <= CLOSE_TOL_M
    if near.all():
        return 0
    k = int(np.argmin(near))  # the first sample beyond the tolerance
    if k == 0:
        return 0
    k -= 1
    while k > 0 and d[k - 1] < d[k]:
        k -= 1
    return k


def from_timed_path(t: ArrayLike, x: ArrayLike, y: ArrayLike, *, smoothing_m: float = 0.005,
                    source: str = "timed path", ds_m: float = DEFAULT_DS_M) -> Trajectory:
    """Build from time-stamped samples (t, x, y) (s, m, m): the paper's eq. (1).

    Leading samples at the first position (within :data:`mpc.reference.path_fit.CLOSE_TOL_M`) mean
    the car waits there: the reference starts from rest; trailing samples at the last
    position mean it stops at the end. The moving samples' path is smoothed as in
    :func:`from_path` (always open); each sample's arc length s_i is that of its closest
    point on the smoothed path, and the time law s(t) is the jerk-penalised quintic spline
    through (t_i, s_i) of :func:`mpc.reference.smoothing.smooth_law`, within the samples' own
    noise (:func:`_law_bound`, at most ``smoothing_m`` RMS): its speed is exactly 0 at a rest
    end, within the samples' speed range elsewhere, and it adds no jerk the samples do not
    have (tests/test_reference.py compares it with the samples' finite differences).
    """
    t_arr = np.asarray(t, dtype=float).ravel()
    xa = np.asarray(x, dtype=float).ravel()
    ya = np.asarray(y, dtype=float).ravel()
    if not (t_arr.shape == xa.shape == ya.shape):
        raise TrajectoryError("t, x and y must have the same length")
    if not np.all(np.isfinite(t_arr)):
        raise TrajectoryError("time stamps must be finite")
    if np.any(np.diff(t_arr) <= 0):
        i = int(np.argmax(np.diff(t_arr) <= 0)) + 1
        raise TrajectoryError(f"time is not increasing at sample {i}")
    i0 = _leaves_rest(np.hypot(xa - xa[0], ya - ya[0]))
    i1 = len(xa) - _leaves_rest(np.hypot(xa - xa[-1], ya - ya[-1])[::-1])
    rest_start, rest_end = i0 > 0, i1 < len(xa)
    t_m, x_m, y_m = t_arr[i0:i1], xa[i0:i1], ya[i0:i1]
    fit = fit_path(x_m, y_m, None, False, smoothing_m)
    traj, u_grid = tables_from_spline(fit.tck, fit.u[-1], False, ds_m)
    s_grid = np.arange(len(traj.x)) * traj.ds_m
    # Each sample's arc length is that of its closest point on the smoothed path: the
    # spline's parameter at a sample drifts along the path by millimetres where the path is
    # smoothed, which a time law would read as centimetres per second of speed.
    u_near = np.clip(_closest(fit.tck, fit.u, fit.x, fit.y)[0], 0.0, fit.u[-1])
    u_near[0], u_near[-1] = 0.0, fit.u[-1]
    s_pts = np.maximum.accumulate(np.interp(u_near, u_grid, s_grid))
    t0 = t_m - t_m[0]
    if not (t0[-1] < 1e9 and np.min(np.diff(t0)) > 1e-9 * t0[-1]):
        raise TrajectoryError(
            f"the time stamps span {t0[-1]:.3g} s with gaps down to {np.min(np.diff(t0)):.3g} "
            f"s: too ill-posed to smooth (give seconds, from 1e-9 of the span to 1e9 s)")
    tf = np.linspace(0.0, t0[-1], max(20 * len(t0), 2000))
    vd = np.diff(fit.u) / np.diff(t0)  # the points' own chord speeds
    if vd.max() > MAX_SAMPLE_SPEED_MPS:
        k = int(np.argmax(vd))
        jump_m, gap_s = fit.u[k + 1] - fit.u[k], t0[k + 1] - t0[k]
        raise TrajectoryError(
            f"the time stamps cannot be followed: after t = {t_m[k]:.7g} s they ask for "
            f"{vd[k]:.3g} m/s (a jump of {jump_m:.3g} m in {gap_s:.3g} s); at most "
            f"{MAX_SAMPLE_SPEED_MPS:g} m/s is taken for a time law")
    try:
        bound = _law_bound(s_pts, smoothing_m)
        law = smooth_law(t0, s_pts, rest_start, rest_end, bound)
        vf = law.derivative()(tf)
        # A free end whose law reaches 0 or below is a start from (or stop at) rest without
        # waiting samples (s = a t^2 / 2 from the first stamp), if the samples there are
        # slow: its first chord speed is a third of the next one's, not a law ringing at a
        # jump of the stamps elsewhere.
        slow = 0.5 * float(np.median(vd))
        start0 = not rest_start and vf[0] <= 0.0 and vd[0] < slow
        end0 = not rest_end and vf[-1] <= 0.0 and vd[-1] < slow
        if start0 or end0:
            rest_start, rest_end = rest_start or start0, rest_end or end0
            law = smooth_law(t0, s_pts, rest_start, rest_end, bound)
            vf = law.derivative()(tf)
    except SmoothingError as exc:
        raise TrajectoryError(f"the time law cannot be smoothed: {exc}") from None
    sf = law(tf)
    # Within the samples' own speed range (0 at a rest end): at a step of the samples'
    # acceleration, which a law with a continuous one cannot follow, it rings by a hair
    # (0.9 mm/s below a 0.5 m/s hold before a ramp, which the identified range would
    # refuse). Cut there only: elsewhere the law stays inside by itself.
    vf = np.clip(vf, 0.0 if rest_start or rest_end else vd.min(), vd.max())
    sf = np.maximum.accumulate(np.clip(sf, 0.0, s_pts[-1]))  # s(t), never back
    # Leaving a rest as gently as the samples do, the law may touch 0 within its first
    # interval (a hair below, clipped): that is still the rest. Anywhere else 0 is a stop.
    inner = (tf > (t0[1] if rest_start else 0.0)) & (tf < (t0[-2] if rest_end else t0[-1]))
    inner[[0, -1]] = False
    if np.any(inner & (vf <= 0.0)):
        k = int(np.argmax(inner & (vf <= 0.0)))
        raise TrajectoryError(
            f"the time law stops or reverses near t = {tf[k] + t_m[0]:.3f} s "
            f"(speed {vf[k]:.3f} m/s); the reference speed must stay positive but at a "
            f"start from rest or a stop at the end")
    v_grid = np.interp(s_grid, sf, vf)
    if rest_start:
        v_grid[0] = 0.0
    if rest_end:
        v_grid[-1] = 0.0
    out = replace(traj, source=source, smoothing_deviation_m=fit.deviation())
    out = out.with_speed_profile(v_grid)
    # The table's time from the law itself: where the law leaves a rest with no step of
    # acceleration, v ~ s^(2/3) there, and the table's own rule (constant acceleration per
    # cell) would misplace the first cells' times by a third.
    moving = np.concatenate([[True], np.diff(sf) > 0.0])
    out = replace(out, t=np.interp(s_grid, sf[moving], tf[moving]))
    # How far the law is from each sample at its stamp: the law is smoothed and kept
    # within the data's speeds, and the rescaling above may stretch it; a law that strays
    # is refused, not silently driven. The gap is measured along the path and expressed
    # as time at the local speed (at least TIMING_V_FLOOR: near a stop, time is not a
    # well-posed measure of a position error).
    s_tab = np.arange(len(out.t)) * out.ds_m
    s_law = np.interp(t0, out.t - out.t[0], s_tab)
    v_pts = np.maximum(np.interp(s_pts, s_tab, out.v), TIMING_V_FLOOR_MPS)
    gap = np.abs(s_law - s_pts) / v_pts
    dev = float(np.max(gap))
    if not dev <= TIMING_TOL_S:
        k = int(np.argmax(gap))
        raise TrajectoryError(
            f"the time stamps cannot be followed smoothly: at t = {t_m[k]:.3f} s the "
            f"smoothed time law is {abs(s_law[k] - s_pts[k]):.3g} m ({dev:.3g} s) off the "
            f"sample (at most {TIMING_TOL_S} s); the stamps ask for up to {vd.max():.3g} "
            f"m/s between two samples")
    return replace(out, timing_deviation_s=dev)


__all__ = ["CLOSE_TOL_M", "CUSP_TOL_RAD", "MAX_PATH_LENGTH_M", "MIN_PATH_LENGTH_M", "TIMING_TOL_S",
           "PathFit", "fit_path", "from_path", "from_timed_path", "tables_from_spline"]
