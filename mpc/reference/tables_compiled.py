"""A reference's tables evaluated, compiled (numba): the one implementation of eq. (1) along
arc length, cubic Hermite interpolation of the tables and the time law, that everything reads.

:class:`mpc.reference.trajectory.Trajectory` evaluates through these kernels (``sample``,
``heading``, ``time_at``, ``s_at_time``, ``speed_curvature``), and so do the LPV MPC's horizon
(:mod:`mpc.reference.horizon_compiled`) and the compensator; their readable numpy twin is the
tests' oracle (tests/oracles/reference.py), held to the bit.

- ``_cell``, ``_hermite``: the grid cell of an arc length and the cubic Hermite interpolant
  of a table with its derivative table (per metre); ``_heading``: psi_r at one arc length;
- :func:`sample_into`: x, y, psi (continuous over laps), kappa, dkappa/ds, v, the time law's
  acceleration and t at many arc lengths; past an open path's ends the reference runs on
  straight along its end tangent at its end speed (and stays at an end at rest);
- :func:`headings_into`: psi alone;
- ``_time_at``, ``_s_at_time``: the time law t(s) and its exact inverse s(t), one value
  (constant acceleration over each cell, finite at rest), and :func:`s_at_times_into`;
- ``_speed_curvature``: v, kappa and dkappa/ds at one arc length (zero curvature and the end
  speed past an open path's ends); ``_speed_max``: the highest speed on a stretch.

The Python functions at the end take a :class:`Trajectory` and hand the kernels its tables.
A NaN arc length or time, or an infinite one on a closed path (which has no cell), is refused
with a ValueError rather than read out of the tables.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc.kernels import MPC_KERNELS


@MPC_KERNELS.kernel()
def _cell(s, ds, n):
    """Grid cell and fraction of s >= 0 (int() truncates: the floor, for s >= 0)."""
    q = s / ds
    i = min(int(q), n - 1)
    return i, q - i


@MPC_KERNELS.kernel()
def _hermite(f, df, ds, i, tau):
    """Cubic Hermite interpolation on a uniform grid: values f, derivatives df (per metre)."""
    t2 = tau * tau
    t3 = t2 * tau
    return ((2 * t3 - 3 * t2 + 1) * f[i] + (t3 - 2 * t2 + tau) * ds * df[i]
            + (-2 * t3 + 3 * t2) * f[i + 1] + (t3 - t2) * ds * df[i + 1])


@MPC_KERNELS.kernel()
def _heading(s, psi, kappa, ds, length, closed):
    """psi_r at one arc length: continuous over laps, the end tangent's past an open end."""
    sw = s % length if closed else min(max(s, 0.0), length)
    i, tau = _cell(sw, ds, len(psi) - 1)
    p = _hermite(psi, kappa, ds, i, tau)
    if closed:
        p = p + math.floor(s / length) * (psi[-1] - psi[0])
    return p


@MPC_KERNELS.kernel()
def _cell_time(t_tab, v, cell_acc, ds, i, tau):
    """Time law at fraction tau of cell i: constant acceleration a_i over the cell, so
    x = v_i t + a_i t^2 / 2 and t = 2 x / (v_i + sqrt(v_i^2 + 2 a_i x)), finite at rest."""
    x = tau * ds
    vi = v[i]
    root = math.sqrt(max(vi * vi + 2.0 * cell_acc[i] * x, 0.0))
    den = vi + root
    return t_tab[i] + (2.0 * x / den if den > 0.0 else 0.0)


@MPC_KERNELS.kernel("f8(f8, f8[::1], f8[::1], f8[::1], f8[::1], f8, f8, b1)")
def _time_at(s, t_tab, v, dv, cell_acc, ds, length, closed):
    """Trajectory.time_at(s) for one s (sample's t_s)."""
    n = len(v) - 1
    if closed:
        sw = s % length
        beyond = 0.0
    else:
        sw = min(max(s, 0.0), length)
        beyond = s - sw
    i, tau = _cell(sw, ds, n)
    t = _cell_time(t_tab, v, cell_acc, ds, i, tau)
    if closed:
        t = t + math.floor(s / length) * t_tab[-1]
    elif beyond != 0.0:
        vh = _hermite(v, dv, ds, i, tau)
        if vh > 0.0:
            t = t + beyond / vh
    return t


@MPC_KERNELS.kernel("f8(f8, f8[::1], f8[::1], f8[::1], f8, f8, b1)")
def _s_at_time(t, t_tab, v, cell_acc, ds, length, closed):
    """Trajectory.s_at_time(t) for one t."""
    t = max(t, 0.0)
    lap_t = t_tab[-1]
    if closed:
        lap = math.floor(t / lap_t)
        tl = t - lap * lap_t
    else:
        lap = 0.0
        tl = min(t, lap_t)
    j = np.searchsorted(t_tab, tl, side="right") - 1
    j = min(max(j, 0), len(t_tab) - 2)
    dt = tl - t_tab[j]
    x = v[j] * dt + 0.5 * cell_acc[j] * dt * dt
    s_loc = j * ds + min(max(x, 0.0), ds)
    if not closed:
        s_loc = s_loc + v[-1] * max(t - lap_t, 0.0)
    return s_loc + lap * length


@MPC_KERNELS.kernel("UniTuple(f8, 3)(f8, f8[::1], f8[::1], f8[::1], f8[::1], f8, f8, b1)")
def _speed_curvature(s, v, dv, kappa, dkappa, ds, length, closed):
    """Trajectory.speed_curvature: v_r, kappa and dkappa/ds at one arc length."""
    n = len(v) - 1
    if closed:
        sw = s % length
    else:
        if s > length or s < 0.0:
            return (v[-1] if s > 0 else v[0]), 0.0, 0.0
        sw = s
    i, tau = _cell(sw, ds, n)
    dk0, dk1 = dkappa[i], dkappa[i + 1]
    return (_hermite(v, dv, ds, i, tau), _hermite(kappa, dkappa, ds, i, tau),
            (1.0 - tau) * dk0 + tau * dk1)


@MPC_KERNELS.kernel("f8(f8, f8, f8[::1], f8[::1], f8[::1], f8[::1], f8, f8, b1)")
def _speed_max(s0, s1, v, dv, kappa, dkappa, ds, length, closed):
    """The reference's highest speed on [s0, s1] of its arc length: at both ends and at every
    table point between, read from the table (the interpolant between two table points
    departs from them by at most ds^2 max|v''| / 8: 1e-5 m/s at 5 mm and the campaign's
    accelerations, more near a start from rest, where v = sqrt(2 a s) bends)."""
    best = max(_speed_curvature(s0, v, dv, kappa, dkappa, ds, length, closed)[0],
               _speed_curvature(s1, v, dv, kappa, dkappa, ds, length, closed)[0])
    n = len(v) - 1
    k0, k1 = math.ceil(s0 / ds), math.floor(s1 / ds)
    if not closed:
        k0, k1 = max(k0, 0), min(k1, n)
    for k in range(k0, k1 + 1):
        best = max(best, v[k % n] if closed else v[k])
    return best


@MPC_KERNELS.kernel(
    "none(f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], "
    "f8[::1], f8[::1], f8[::1], f8[::1], f8, f8, b1, f8[:, ::1])")
def sample_into(s, x, y, psi, kappa, dkappa, v, dv, cos_psi, sin_psi, acc_tab, t_tab,
                cell_acc, ds, length, closed, out):
    """Trajectory.sample at the arc lengths s, into the rows of out: x, y, psi, kappa,
    dkappa/ds, v, acceleration (v dv/ds) and t."""
    n = len(x) - 1
    for k in range(s.shape[0]):
        sk = s[k]
        sw = sk % length if closed else min(max(sk, 0.0), length)
        beyond = 0.0 if closed else sk - sw
        i, tau = _cell(sw, ds, n)
        p = _heading(sk, psi, kappa, ds, length, closed)
        kap = _hermite(kappa, dkappa, ds, i, tau)
        dk = (1 - tau) * dkappa[i] + tau * dkappa[i + 1]
        xx = _hermite(x, cos_psi, ds, i, tau)
        yy = _hermite(y, sin_psi, ds, i, tau)
        vv = _hermite(v, dv, ds, i, tau)
        acc = (1 - tau) * acc_tab[i] + tau * acc_tab[i + 1]
        t = _time_at(sk, t_tab, v, dv, cell_acc, ds, length, closed)
        if beyond != 0.0:  # straight on along the end tangent (t: _time_at's own)
            xx = xx + beyond * math.cos(p)
            yy = yy + beyond * math.sin(p)
            kap = 0.0
            dk = 0.0
            acc = 0.0
        out[0, k] = xx
        out[1, k] = yy
        out[2, k] = p
        out[3, k] = kap
        out[4, k] = dk
        out[5, k] = vv
        out[6, k] = acc
        out[7, k] = t


@MPC_KERNELS.kernel("none(f8[::1], f8[::1], f8[::1], f8, f8, b1, f8[::1])")
def headings_into(s, psi, kappa, ds, length, closed, out):
    """Trajectory.heading at the arc lengths s, into out: continuous over laps, the end
    tangent's past an open path's ends."""
    for k in range(s.shape[0]):
        out[k] = _heading(s[k], psi, kappa, ds, length, closed)


@MPC_KERNELS.kernel("none(f8[::1], f8[::1], f8[::1], f8[::1], f8, f8, b1, f8[::1])")
def s_at_times_into(t, t_tab, v, cell_acc, ds, length, closed, out):
    """Trajectory.s_at_time at the times t, into out."""
    for k in range(t.shape[0]):
        out[k] = _s_at_time(t[k], t_tab, v, cell_acc, ds, length, closed)


def _flat(traj, a: ArrayLike, what: str) -> tuple[NDArray, tuple[int, ...]]:
    """``a`` as a contiguous 1-D float array and its shape; a NaN, or an infinity on a closed
    path, refused (the kernels index the tables by it)."""
    arr = np.asarray(a, dtype=float)
    flat = np.ascontiguousarray(arr.reshape(-1))
    bad = np.isnan(flat) if not traj.closed else ~np.isfinite(flat)
    if bad.any():
        raise ValueError(f"the reference cannot be evaluated at {what} "
                         f"{flat[np.argmax(bad)]!r} (it needs a finite number)")
    return flat, arr.shape


def _shaped(row: NDArray, shape: tuple[int, ...]):
    """A result row in the input's shape: a numpy scalar for a scalar input, as numpy's own
    element-wise functions give."""
    return row.reshape(shape)[()]


def sample(traj, s: ArrayLike) -> tuple:
    """x, y, psi, kappa, dkappa/ds, v, acceleration and t at arc length(s) s (m), each shaped
    like s (:func:`sample_into`)."""
    flat, shape = _flat(traj, s, "arc length")
    out = np.empty((8, flat.shape[0]))
    sample_into(flat, traj.x, traj.y, traj.psi, traj.kappa, traj.dkappa, traj.v, traj.dv,
                traj._cos_psi, traj._sin_psi, traj._acc, traj.t, traj._cell_acc, traj.ds_m,
                traj.length_m, traj.closed, out)
    return tuple(_shaped(row, shape) for row in out)


def headings(traj, s: ArrayLike):
    """psi_r at arc length(s) s (m), shaped like s (:func:`headings_into`)."""
    flat, shape = _flat(traj, s, "arc length")
    out = np.empty(flat.shape[0])
    headings_into(flat, traj.psi, traj.kappa, traj.ds_m, traj.length_m, traj.closed, out)
    return _shaped(out, shape)


def s_at_times(traj, t: ArrayLike):
    """s(t) (m) at time(s) t (s), shaped like t (:func:`s_at_times_into`)."""
    flat, shape = _flat(traj, t, "time")
    out = np.empty(flat.shape[0])
    s_at_times_into(flat, traj.t, traj.v, traj._cell_acc, traj.ds_m, traj.length_m,
                    traj.closed, out)
    return _shaped(out, shape)


def speed_curvature(traj, s: float) -> tuple[float, float, float]:
    """Trajectory.speed_curvature for one arc length (m), in one compiled call."""
    return _speed_curvature(float(s), traj.v, traj.dv, traj.kappa, traj.dkappa, traj.ds_m,
                            traj.length_m, traj.closed)


def speed_max(traj, s0: float, s1: float) -> float:
    """The reference's highest speed (m/s) on [s0, s1] of its arc length (m), in one compiled
    call (the compensator's set-point ceiling)."""
    return _speed_max(float(s0), float(s1), traj.v, traj.dv, traj.kappa, traj.dkappa,
                      traj.ds_m, traj.length_m, traj.closed)


def time_at(traj, s: float) -> float:
    """Trajectory.time_at for one arc length (m), in one compiled call (the compensator's)."""
    return _time_at(float(s), traj.t, traj.v, traj.dv, traj._cell_acc, traj.ds_m,
                    traj.length_m, traj.closed)


def s_at_time(traj, t: float) -> float:
    """Trajectory.s_at_time for one time (s), in one compiled call."""
    return _s_at_time(float(t), traj.t, traj.v, traj._cell_acc, traj.ds_m, traj.length_m,
                      traj.closed)


__all__ = ["headings", "headings_into", "s_at_time", "s_at_times", "s_at_times_into", "sample",
           "sample_into", "speed_curvature", "speed_max", "time_at"]
