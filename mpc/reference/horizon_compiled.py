"""The reference over the LPV MPC's horizon, compiled (numba): the horizon of
:func:`mpc.reference.horizon.path_horizon`, by the time law (:func:`lpv_horizon`, every step) or by
a plan's speeds (:func:`lpv_horizon_speeds`, a rescheduled step's second pass), and the mean
curvature of ``LPVMPC._horizon``, in one call each (their numpy twin is the tests' oracle,
tests/oracles/lpv_qp.py).

It reads the reference's tables through the kernels of :mod:`mpc.reference.tables_compiled`
(the cell, the Hermite interpolant, the time law and its inverse), the ones
:class:`mpc.reference.trajectory.Trajectory` evaluates with, without numpy's per-call cost on
eleven points. Compiled as :mod:`mpc.kernels` kernels and loaded when the controller is built.
"""

from __future__ import annotations

from mpc.kernels import MPC_KERNELS
from mpc.reference.tables_compiled import _cell, _heading, _hermite, _s_at_time, _time_at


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
            v_out[j] = _hermite(v, dv, ds, i, tau)
            k_out[j] = _hermite(kappa, dkappa, ds, i, tau)
        if mean:
            p = _heading(sj, psi, kappa, ds, length, closed)
            if j > 0:
                dsj = sj - s[j - 1]
                if dsj > 1e-9:
                    k_out[j - 1] = (p - prev_psi) / dsj
            prev_psi = p


__all__ = ["lpv_horizon", "lpv_horizon_speeds"]
