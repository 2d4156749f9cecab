"""Smoothing measured or sampled path points into a quintic spline with C2 curvature.

The path is a parametric curve r(u) = (x(u), y(u)), u the chord length along the points. Each
coordinate is a quintic B-spline on uniform knots (one interval per point spacing, at most
:data:`MAX_INTERVALS`), fitted as a penalised spline (Eilers and Marx 1996):

    minimise  sum_i |r_i - r(u_i)|^2  +  lambda sum_j |Delta^3 c_j|^2

where c are the B-spline coefficients and Delta^3 their third difference, which on uniform knots
is the discrete form of the integral of |r'''|^2. A quintic is C4, so the curvature
kappa = (x'y'' - y'x'') / |r'|^3 is C2 (the paper's Assumption 1). Closed paths use periodic
B-splines and a periodic penalty.

**Ends.** The third-difference penalty leaves the spline free to be any quadratic where the
data end: at the ends of an open path the heading and the curvature are those the points near
the end have, not the value a free end or a boundary condition imposes (a path that starts
straight stays straight).

**How much.** lambda is the largest whose RMS distance from the points to the spline stays
within ``rms_bound_m`` (what ``--smoothing`` sets; bisection on log lambda, the distance growing
with lambda), the condition FITPACK's smoothing splines meet too. FITPACK meets it by dropping
knots, which leaves the curvature free to wander between the few it keeps and at the free ends
(a path that starts straight gets a phantom turn there); the penalty spends it on the curvature's
variation alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import sparse
from scipy.interpolate import BSpline
from scipy.sparse.linalg import splu

DEGREE = 5
MAX_INTERVALS = 4000  # knot intervals of a fitted coordinate (the fit costs O(intervals))
REST_PAD = 5  # samples at rest beyond a rest end of a time law (smooth_law)


class SmoothingError(ValueError):
    """The points cannot be smoothed (too few, degenerate)."""


@dataclass(frozen=True)
class SmoothedPath:
    """The fitted spline: ``tck`` as :func:`scipy.interpolate.splev` takes it, on u in
    [u0, u1]; the RMS distance to the points, and lambda."""

    tck: tuple
    u0: float
    u1: float
    closed: bool
    rms_m: float
    lam: float


def _basis(u: NDArray, u0: float, u1: float, m: int, closed: bool
           ) -> tuple[NDArray, sparse.csr_matrix, int]:
    """Uniform knots for ``m`` intervals on [u0, u1], the design matrix at u and the number of
    coefficients (m periodic, m + 5 open)."""
    h = (u1 - u0) / m
    t = u0 + h * np.arange(-DEGREE, m + DEGREE + 1)
    t[DEGREE], t[DEGREE + m] = u0, u1  # exactly, so that rounding leaves no point outside
    uu = np.clip(u, u0, u1) if not closed else u0 + np.mod(u - u0, u1 - u0)
    b = BSpline.design_matrix(uu, t, DEGREE, extrapolate=False).tocsr()
    if not closed:
        return t, b, m + DEGREE
    # Periodic: coefficient j and j + m are the same.
    b = b.tocoo()
    cols = np.mod(b.col, m)
    return t, sparse.csr_matrix((b.data, (b.row, cols)), shape=(len(u), m)), m


def _penalty(n: int, closed: bool) -> sparse.csr_matrix:
    """D3' D3, the third-difference penalty on n coefficients (periodic when closed)."""
    w = np.array([-1.0, 3.0, -3.0, 1.0])
    if closed:
        rows = np.repeat(np.arange(n), 4)
        cols = (np.arange(n)[:, None] + np.arange(4)[None, :]).ravel() % n
        d = sparse.csr_matrix((np.tile(w, n), (rows, cols)), shape=(n, n))
    else:
        d = sparse.diags(list(w), [0, 1, 2, 3], shape=(n - 3, n))
    return (d.T @ d).tocsc()


@dataclass(frozen=True)
class EndCondition:
    """What the points near one end of an open path say there: position (m), heading (rad),
    curvature (1/m) and the parameter speed |dr/du| (about 1 for the chord length)."""

    x: float
    y: float
    psi: float
    kappa: float
    speed: float


def end_condition(x: NDArray, y: NDArray, u: NDArray, at_start: bool) -> EndCondition:
    """The end's position, heading and curvature from a polynomial fitted to the points within
    max(5 spacings, 0.5 m) of it (at least 6, at most half the points): cubic from 8 points,
    quadratic below, so that a curvature changing linearly is read without bias."""
    n = len(u)
    spacing = float(np.median(np.diff(u)))
    reach = max(5.0 * spacing, 0.5)
    d = u - u[0] if at_start else u[-1] - u
    k = int(np.clip(np.count_nonzero(d <= reach), 6, max(n // 2, 6)))
    k = min(k, n)
    sel = slice(0, k) if at_start else slice(n - k, n)
    ue = u[0] if at_start else u[-1]
    du = u[sel] - ue
    deg = 3 if k >= 8 else 2
    px, py = np.polyfit(du, x[sel], deg), np.polyfit(du, y[sel], deg)
    x0, y0 = np.polyval(px, 0.0), np.polyval(py, 0.0)
    dx, dy = np.polyval(np.polyder(px), 0.0), np.polyval(np.polyder(py), 0.0)
    ddx, ddy = np.polyval(np.polyder(px, 2), 0.0), np.polyval(np.polyder(py, 2), 0.0)
    g = float(np.hypot(dx, dy))
    if not g > 0.0:
        raise SmoothingError("the points near an end do not move")
    return EndCondition(float(x0), float(y0), float(np.arctan2(dy, dx)),
                        float((dx * ddy - dy * ddx) / g**3), g)


def _end_rows(t: NDArray, n: int, u_e: float, at_start: bool, ec: EndCondition
              ) -> tuple[sparse.csr_matrix, NDArray]:
    """Five linear constraints on (cx, cy) that give the spline the end condition at u_e:
    position, r' = speed (cos psi, sin psi), and the normal part of r'' equal to
    kappa speed^2, which makes the curvature kappa."""
    j0 = 0 if at_start else n - DEGREE - 1  # the DEGREE + 1 basis functions alive at u_e
    local = BSpline(t[j0 : j0 + 2 * DEGREE + 2], np.eye(DEGREE + 1), DEGREE, extrapolate=True)
    b0, b1, b2 = (np.asarray(local(u_e, nu)) for nu in (0, 1, 2))
    sn, cs = np.sin(ec.psi), np.cos(ec.psi)
    cols = np.arange(j0, j0 + DEGREE + 1)
    rows = np.zeros((5, 2 * n))
    rows[0, cols] = b0
    rows[1, n + cols] = b0
    rows[2, cols], rows[2, n + cols] = -sn * b1, cs * b1
    rows[3, cols], rows[3, n + cols] = cs * b1, sn * b1
    rows[4, cols], rows[4, n + cols] = -sn * b2, cs * b2
    rhs = np.array([ec.x, ec.y, 0.0, ec.speed, ec.kappa * ec.speed**2])
    return sparse.csr_matrix(rows), rhs


def _largest_lambda(fit, target: float) -> tuple[tuple, float]:
    """The fit of the largest lambda (log10, in [-15, 35]) whose RMS residual, the last item
    of ``fit(log_lam)``, stays within ``target``: bisection on log10 lambda, the residual
    growing monotonically with it. Returns (the fit, its log10 lambda)."""
    lo, hi = -15.0, 35.0
    best = fit(lo)
    if best[-1] < target:
        top = fit(hi)
        if top[-1] <= target:
            return top, hi
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            cand = fit(mid)
            if cand[-1] <= target:
                lo, best = mid, cand
            else:
                hi = mid
            if hi - lo < 0.02:
                break
    return best, lo


def smooth_path(x: NDArray, y: NDArray, u: NDArray, closed: bool, rms_bound_m: float
                ) -> SmoothedPath:
    """Fit the penalised quintic spline of the module docstring through (x_i, y_i) at u_i.

    For a closed path, u runs from 0 at the first point to the loop's length at a repeat of the
    first point, which the arrays include. An open path's ends are held to the end conditions
    its points give (:func:`end_condition`), as equality constraints.
    """
    u = np.asarray(u, dtype=float)
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    u0, u1 = float(u[0]), float(u[-1])
    if not (u1 > u0) or len(u) < DEGREE + 1:
        raise SmoothingError(f"at least {DEGREE + 1} distinct points are needed")
    data = slice(0, len(u) - 1) if closed else slice(0, len(u))  # the repeat adds nothing
    ud, xd, yd = u[data], x[data], y[data]
    m = int(min(max(len(ud) - (0 if closed else 1), DEGREE + 1), MAX_INTERVALS))
    t, b, n = _basis(ud, u0, u1, m, closed)
    btb = (b.T @ b).tocsc()
    pen = _penalty(n, closed)
    # lambda in units that make the two terms comparable whatever the point count.
    unit = float(btb.diagonal().mean()) / float(pen.diagonal().mean())
    rhs = np.concatenate([b.T @ xd, b.T @ yd])
    if closed:
        cons, cval = None, None
    else:
        r0, v0 = _end_rows(t, n, u0, True, end_condition(xd, yd, ud, True))
        r1, v1 = _end_rows(t, n, u1, False, end_condition(xd, yd, ud, False))
        cons, cval = sparse.vstack([r0, r1]).tocsr(), np.concatenate([v0, v1])

    def fit(log_lam: float) -> tuple[NDArray, NDArray, float]:
        a = btb + (unit * 10.0**log_lam) * pen
        h = sparse.block_diag([a, a])
        if cons is None:
            kkt, r = h, rhs
        else:
            kkt = sparse.bmat([[h, cons.T], [cons, None]])
            r = np.concatenate([rhs, cval])
        z = splu(kkt.tocsc()).solve(r)
        cx, cy = z[:n], z[n : 2 * n]
        rx, ry = b @ cx - xd, b @ cy - yd
        return cx, cy, float(np.sqrt(np.mean(rx * rx + ry * ry)))

    (cx, cy, rms), lo = _largest_lambda(fit, rms_bound_m)
    if closed:
        cx = np.concatenate([cx, cx[:DEGREE]])
        cy = np.concatenate([cy, cy[:DEGREE]])
    return SmoothedPath((t, [cx, cy], DEGREE), u0, u1, closed, rms, 10.0**lo * unit)


def smooth_law(t: NDArray, s: NDArray, rest_start: bool, rest_end: bool, rms_bound_m: float
               ) -> BSpline:
    """The time law s(t) (s, m) through time-stamped arc lengths: the penalised quintic spline
    of the module docstring in one dimension, its penalty the discrete integral of the
    jerk's square (the third derivative of s).

    The first and last samples are held exactly (the path's ends), and a rest end has speed
    0 there exactly: the law starts from or stops at rest where the file does, and it is
    fitted as if at rest for a few samples beyond (``REST_PAD``), so that its penalty covers
    the step from rest too. A moving end is free: the penalty leaves it the speed and
    acceleration its samples have.

    lambda is the largest whose RMS distance to the samples stays within ``rms_bound_m``, as
    for the path: the law is as smooth as the samples allow, and adds no jerk that the
    samples do not have (a clipped or a natural cubic law steps the acceleration where the
    speed settles). Raises :class:`SmoothingError` for fewer than six samples.
    """
    t = np.asarray(t, dtype=float)
    s = np.asarray(s, dtype=float)
    t0, t1 = float(t[0]), float(t[-1])
    if not (t1 > t0) or len(t) < DEGREE + 1:
        raise SmoothingError(f"at least {DEGREE + 1} time-stamped samples are needed")
    # A rest end continues at rest beyond it (REST_PAD samples at the median spacing), so
    # that the jerk penalty sees the law leave the rest too: it leaves it as gently as the
    # samples allow, not with a step of acceleration at the first stamp.
    dt = float(np.median(np.diff(t)))
    pad = dt * np.arange(1, REST_PAD + 1)
    if rest_start:
        t, s = np.concatenate([t0 - pad[::-1], t]), np.concatenate([np.full(REST_PAD, s[0]), s])
    if rest_end:
        t, s = np.concatenate([t, t1 + pad]), np.concatenate([s, np.full(REST_PAD, s[-1])])
    m = int(min(max(len(t) - 1, DEGREE + 1), MAX_INTERVALS))
    knots, b, n = _basis(t, float(t[0]), float(t[-1]), m, False)
    btb = (b.T @ b).tocsc()
    pen = _penalty(n, False)
    unit = float(btb.diagonal().mean()) / float(pen.diagonal().mean())
    rhs = b.T @ s
    rows, vals = [], []
    for te, value, rest in ((t0, s[0], rest_start), (t1, s[-1], rest_end)):
        for nu in (0, 1) if rest else (0,):
            rows.append(_basis_row(knots, n, te, nu))
            vals.append(value if nu == 0 else 0.0)

    def fit(log_lam: float) -> tuple[NDArray, float]:
        cons = sparse.csr_matrix(np.array(rows))
        kkt = sparse.bmat([[btb + (unit * 10.0**log_lam) * pen, cons.T], [cons, None]])
        c = splu(kkt.tocsc()).solve(np.concatenate([rhs, vals]))[:n]
        r = b @ c - s
        return c, float(np.sqrt(np.mean(r * r)))

    (c, _), _ = _largest_lambda(fit, rms_bound_m)
    return BSpline(knots, c, DEGREE, extrapolate=False)


def _basis_row(knots: NDArray, n: int, x: float, nu: int) -> NDArray:
    """The ``nu``-th derivative at ``x`` of each of the n B-splines of degree DEGREE on
    ``knots`` (only the DEGREE + 1 alive at x are not zero)."""
    j = int(np.clip(np.searchsorted(knots, x, side="right") - 1, DEGREE, n - 1))
    local = BSpline(knots[j - DEGREE : j + DEGREE + 2], np.eye(DEGREE + 1), DEGREE,
                    extrapolate=True)
    row = np.zeros(n)
    row[j - DEGREE : j + 1] = np.asarray(local(x, nu))
    return row
