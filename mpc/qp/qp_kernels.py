"""Compiled (numba) loops of the QP backends' bookkeeping around the solver: filling DAQP's
workspace from a problem, finding the violated lazy rows, the terminal ellipsoid's cutting
plane, and a point's worst violation.

Each is a few lines of numpy in principle (``mpc.qp.backends`` says what); at this size (about 100
rows of 24) numpy's per-call overhead is most of the time, so they are plain loops, compiled
as :mod:`mpc.kernels` kernels, loaded when a backend is built. The numbers are the
same as numpy's: copies, clips and sums of at most 24 products.
"""

from __future__ import annotations

import numpy as np

from mpc.kernels import MPC_KERNELS


@MPC_KERNELS.kernel(
    "i8(f8[:, ::1], f8[::1], f8[::1], f8[::1], f8[::1], i8, i8, f8, f8[:, ::1], f8[::1], "
    "f8[::1])")
def fill_daqp(C, lo, up, lb, ub, lazy_start, lazy_stop, inf, A, bl, bu):
    """The eager rows of C (every row outside [lazy_start, lazy_stop)) into A's first rows,
    their bounds and the input box into bl and bu (clipped to +-inf, DAQP's infinity); the
    rows after them (lazy slots and cuts) zero with infinite bounds. Returns the eager count."""
    n = C.shape[1]
    for i in range(n):
        bl[i] = max(lb[i], -inf)
        bu[i] = min(ub[i], inf)
    k = 0
    for r in range(C.shape[0]):
        if lazy_start <= r < lazy_stop:
            continue
        for q in range(n):
            A[k, q] = C[r, q]
        bl[n + k] = max(lo[r], -inf)
        bu[n + k] = min(up[r], inf)
        k += 1
    for r in range(k, A.shape[0]):
        for q in range(n):
            A[r, q] = 0.0
        bl[n + r] = -inf
        bu[n + r] = inf
    return k


@MPC_KERNELS.kernel(
    "none(f8[:, ::1], f8[::1], f8[::1], i8[::1], i8, f8, f8[:, ::1], f8[::1], f8[::1])")
def put_rows(C, lo, up, rows, first, inf, A, bl, bu):
    """Rows ``rows`` of C with their bounds into A's rows from ``first`` on."""
    n = C.shape[1]
    for j in range(rows.shape[0]):
        r = rows[j]
        for q in range(n):
            A[first + j, q] = C[r, q]
        bl[n + first + j] = max(lo[r], -inf)
        bu[n + first + j] = min(up[r], inf)


@MPC_KERNELS.kernel("i8(f8[:, ::1], f8[::1], f8[::1], f8[::1], i8, i8, f8, i8[::1], f8[::1])")
def violated_rows(C, lo, up, x, start, stop, tol, out, amount):
    """The rows r in [start, stop) with C[r] x above up[r] + tol or below lo[r] - tol, into
    ``out``, by how much into ``amount``; returns how many."""
    k = 0
    for r in range(start, stop):
        v = 0.0
        for q in range(C.shape[1]):
            v += C[r, q] * x[q]
        d = max(v - up[r], lo[r] - v)
        if d > tol:
            out[k] = r
            amount[k] = d
            k += 1
    return k


@MPC_KERNELS.kernel("i8(f8[:, ::1], f8[::1], f8[::1], f8[::1], i8[::1], f8, i8[::1])")
def active_rows(C, lo, up, x, rows, tol, out):
    """Those of ``rows`` that hold with equality at x (to tol), into ``out``; how many."""
    k = 0
    for j in range(rows.shape[0]):
        r = rows[j]
        v = 0.0
        for q in range(C.shape[1]):
            v += C[r, q] * x[q]
        if abs(v - up[r]) <= tol or abs(v - lo[r]) <= tol:
            out[k] = r
            k += 1
    return k


@MPC_KERNELS.kernel("f8(f8[::1], f8[::1], f8[:, ::1], f8[::1], f8[::1], f8[::1])")
def max_violation(lb, ub, C, lo, up, x):
    """The largest violation of lb <= x <= ub and lo <= C x <= up (0 when none; infinite for
    a point that is not finite)."""
    worst = 0.0
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return np.inf
        worst = max(worst, lb[i] - x[i], x[i] - ub[i])
    for r in range(C.shape[0]):
        v = 0.0
        for q in range(C.shape[1]):
            v += C[r, q] * x[q]
        worst = max(worst, lo[r] - v, v - up[r])
    return worst


@MPC_KERNELS.kernel("f8(f8[:, ::1], f8[::1], f8[:, ::1], f8[::1], f8, f8[:, ::1], f8[::1], i8, i8)")
def ellipsoid_cut(T, c, M, x, tol, A, bu, row, n):
    """(c + T x)' M (c + T x), and when it exceeds 1 + tol the supporting hyperplane at the
    radial projection e_b of e = c + T x onto the boundary, g' (c + T x) <= 1 with g = M e_b,
    written as row ``row`` of A with its upper bound (DAQP's bu, offset by the n simple
    bounds). Returns the value before the cut."""
    nx = c.shape[0]
    e = np.empty(nx)
    for r in range(nx):
        acc = c[r]
        for q in range(x.shape[0]):
            acc += T[r, q] * x[q]
        e[r] = acc
    val = 0.0
    for r in range(nx):
        for q in range(nx):
            val += e[r] * M[r, q] * e[q]
    if val > 1.0 + tol and row >= 0:
        s = 1.0 / np.sqrt(val)
        g = np.zeros(nx)
        for r in range(nx):
            for q in range(nx):
                g[q] += e[r] * s * M[r, q]
        gc = 0.0
        for r in range(nx):
            gc += g[r] * c[r]
        for q in range(x.shape[0]):
            acc = 0.0
            for r in range(nx):
                acc += g[r] * T[r, q]
            A[row, q] = acc
        bu[n + row] = 1.0 - gc
    return val



__all__ = ["active_rows", "ellipsoid_cut", "fill_daqp", "max_violation", "put_rows",
           "violated_rows"]
