"""The reference over the LPV MPC's horizon, compiled (numba): the horizon of
:func:`mpc.reference.horizon.path_horizon`, by the time law (:func:`lpv_horizon`, every step) or by
a plan's speeds (:func:`lpv_horizon_speeds`, a rescheduled step's second pass), and the mean
curvature of ``LPVMPC._horizon``, in one call each (their numpy twin is the tests' oracle,
tests/oracles/lpv_qp.py).

The same arithmetic as :meth:`mpc.reference.trajectory.Trajectory.time_at` (through ``sample``),
:meth:`~mpc.reference.trajectory.Trajectory.s_at_time`,
:meth:`~mpc.reference.trajectory.Trajectory.speed_curvature` and
:meth:`~mpc.reference.trajectory.Trajectory.heading` on the trajectory's own tables (the readable
reference, which tests/test_lpv_mpc.py compares this with), without numpy's per-call cost on eleven
points. Compiled as :mod:`mpc.kernels` kernels and loaded when the controller is built.
"""

from __future__ import annotations

import math

import numpy as np

from mpc.kernels import MPC_KERNELS


@MPC_KERNELS.kernel()
def _cell(s, ds, n):
    """Grid cell and fraction of s >= 0 (int() truncates: the floor, for s >= 0)."""
    q = s / ds
    i = min(int(q), n - 1)
    return i, q - i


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
    x = tau * ds
    vi = v[i]
    root = math.sqrt(max(vi * vi + 2.0 * cell_acc[i] * x, 0.0))
    den = vi + root
    t = t_tab[i] + (2.0 * x / den if den > 0.0 else 0.0)
    if closed:
        t = t + math.floor(s / length) * t_tab[-1]
    elif beyond != 0.0:
        t2 = tau * tau
        t3 = t2 * tau
        vh = ((2 * t3 - 3 * t2 + 1) * v[i] + (t3 - 2 * t2 + tau) * ds * dv[i]
              + (-2 * t3 + 3 * t2) * v[i + 1] + (t3 - t2) * ds * dv[i + 1])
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


@MPC_KERNELS.kernel(
    "none(f8, i8, f8, f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8, f8, "
    "b1, b1, f8[::1], f8[::1], f8[::1])")
def lpv_horizon(s0, n_h, ts, t_tab, v, dv, kappa, dkappa, psi, cell_acc, ds, length, closed,
                mean, s, v_out, k_out):
    """s_0..s_N along the time law (path_horizon), v_r and kappa there, with the mean
    curvature over each period when ``mean`` (LPVMPC._horizon); written into ``s``,
    ``v_out``, ``k_out``."""
    t0 = _time_at(s0, t_tab, v, dv, cell_acc, ds, length, closed)
    for j in range(n_h + 1):
        s[j] = _s_at_time(t0 + ts * j, t_tab, v, cell_acc, ds, length, closed)
    s[0] = s0
    for j in range(1, n_h + 1):
        s[j] = max(s[j], s[j - 1])
    _at_points(n_h, v, dv, kappa, dkappa, psi, ds, length, closed, mean, s, v_out, k_out)


@MPC_KERNELS.kernel(
    "none(f8, i8, f8, f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8, f8, b1, b1, "
    "f8[::1], f8[::1], f8[::1])")
def lpv_horizon_speeds(s0, n_h, ts, speeds, v, dv, kappa, dkappa, psi, ds, length, closed,
                       mean, s, v_out, k_out):
    """The same horizon stepped by a plan's predicted speeds instead of the time law (a
    rescheduled step's second pass): s_j+1 = s_j + T_s max(speeds_j, 0)."""
    s[0] = s0
    for j in range(n_h):
        s[j + 1] = s[j] + ts * max(speeds[j], 0.0)
    _at_points(n_h, v, dv, kappa, dkappa, psi, ds, length, closed, mean, s, v_out, k_out)


@MPC_KERNELS.kernel()
def _at_points(n_h, v, dv, kappa, dkappa, psi, ds, length, closed, mean, s, v_out, k_out):
    """v_r and kappa at s_0..s_N (Trajectory.speed_curvature), and with ``mean`` each
    period's mean curvature: the reference heading's change over [s_j, s_j+1] by its length
    (entry N stays kappa(s_N); a period that does not move keeps the point curvature)."""
    n = len(v) - 1
    turn = psi[-1] - psi[0]
    prev_psi = 0.0
    for j in range(n_h + 1):
        sj = s[j]
        if closed:
            sw = sj % length
        elif sj > length or sj < 0.0:
            v_out[j] = v[-1] if sj > 0 else v[0]
            k_out[j] = 0.0
            sw = -1.0
        else:
            sw = sj
        if sw >= 0.0:
            i, tau = _cell(sw, ds, n)
            t2 = tau * tau
            t3 = t2 * tau
            h00, h10 = 2 * t3 - 3 * t2 + 1, (t3 - 2 * t2 + tau) * ds
            h01, h11 = -2 * t3 + 3 * t2, (t3 - t2) * ds
            v_out[j] = h00 * v[i] + h10 * dv[i] + h01 * v[i + 1] + h11 * dv[i + 1]
            k_out[j] = h00 * kappa[i] + h10 * dkappa[i] + h01 * kappa[i + 1] + h11 * dkappa[i + 1]
        if mean:
            # heading(s_j): psi continuous over laps, the end tangent's beyond an open end
            sh = sj % length if closed else min(max(sj, 0.0), length)
            i, tau = _cell(sh, ds, n)
            t2 = tau * tau
            t3 = t2 * tau
            p = ((2 * t3 - 3 * t2 + 1) * psi[i] + (t3 - 2 * t2 + tau) * ds * kappa[i]
                 + (-2 * t3 + 3 * t2) * psi[i + 1] + (t3 - t2) * ds * kappa[i + 1])
            if closed:
                p = p + math.floor(sj / length) * turn
            if j > 0:
                dsj = sj - s[j - 1]
                if dsj > 1e-9:
                    k_out[j - 1] = (p - prev_psi) / dsj
            prev_psi = p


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
    t2 = tau * tau
    t3 = t2 * tau
    h00, h10 = 2 * t3 - 3 * t2 + 1, (t3 - 2 * t2 + tau) * ds
    h01, h11 = -2 * t3 + 3 * t2, (t3 - t2) * ds
    vv = h00 * v[i] + h10 * dv[i] + h01 * v[i + 1] + h11 * dv[i + 1]
    dk0, dk1 = dkappa[i], dkappa[i + 1]
    k = h00 * kappa[i] + h10 * dk0 + h01 * kappa[i + 1] + h11 * dk1
    return vv, k, (1.0 - tau) * dk0 + tau * dk1


def speed_curvature(traj, s: float) -> tuple[float, float, float]:
    """Trajectory.speed_curvature for one arc length (m), in one compiled call."""
    return _speed_curvature(float(s), traj.v, traj.dv, traj.kappa, traj.dkappa, traj.ds_m,
                            traj.length_m, traj.closed)


def time_at(traj, s: float) -> float:
    """Trajectory.time_at for one arc length (m), in one compiled call (the compensator's)."""
    return _time_at(float(s), traj.t, traj.v, traj.dv, traj._cell_acc, traj.ds_m,
                    traj.length_m, traj.closed)


def s_at_time(traj, t: float) -> float:
    """Trajectory.s_at_time for one time (s), in one compiled call."""
    return _s_at_time(float(t), traj.t, traj.v, traj._cell_acc, traj.ds_m, traj.length_m,
                      traj.closed)



__all__ = ["lpv_horizon", "lpv_horizon_speeds", "s_at_time", "speed_curvature", "time_at"]
