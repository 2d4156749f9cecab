"""A reference's tables evaluated in numpy and plain Python: the oracle of their kernels.

The package evaluates a reference through :mod:`mpc.reference.tables_compiled`
(``Trajectory.sample``, ``heading``, ``time_at``, ``s_at_time``, ``speed_curvature``); these are
the same cubic Hermite interpolation and time law written with numpy arrays (and plain floats
for one arc length), so that tests/test_reference.py can hold the kernels to them: the same
operations in the same order, equal to the last bit (numpy's own cos and sin past an open
path's ends aside, which may differ from libm's in the last bit).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc.reference.trajectory import ReferenceSample, Trajectory


def hermite(f: NDArray, df: NDArray, h: float, i: NDArray, tau: NDArray) -> NDArray:
    """Cubic Hermite interpolation on a uniform grid: values f, derivatives df (per metre)."""
    t2 = tau * tau
    t3 = t2 * tau
    return ((2 * t3 - 3 * t2 + 1) * f[i] + (t3 - 2 * t2 + tau) * h * df[i]
            + (-2 * t3 + 3 * t2) * f[i + 1] + (t3 - t2) * h * df[i + 1])


def locate(traj: Trajectory, s: ArrayLike) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Grid index, fraction, wrapped s and the part of s beyond the ends (open paths)."""
    s = np.asarray(s, dtype=float)
    n = len(traj.x) - 1
    if traj.closed:
        sw = np.mod(s, traj.length_m)
        beyond = np.zeros_like(sw)
    else:
        sw = np.clip(s, 0.0, traj.length_m)
        beyond = s - sw
    q = sw / traj.ds_m
    i = np.minimum(np.floor(q).astype(np.intp), n - 1)
    return i, q - i, sw, beyond


def _psi(traj: Trajectory, s_arr: NDArray, i: NDArray, tau: NDArray) -> NDArray:
    psi = hermite(traj.psi, traj.kappa, traj.ds_m, i, tau)
    if traj.closed:
        psi = psi + np.floor(s_arr / traj.length_m) * (traj.psi[-1] - traj.psi[0])
    return psi


def _cell_time(traj: Trajectory, i: NDArray, tau: NDArray) -> NDArray:
    x = tau * traj.ds_m
    vi = traj.v[i]
    root = np.sqrt(np.maximum(vi * vi + 2.0 * traj._cell_acc[i] * x, 0.0))
    den = vi + root
    with np.errstate(divide="ignore", invalid="ignore"):
        dt = np.where(den > 0.0, 2.0 * x / np.where(den > 0.0, den, 1.0), 0.0)
    return traj.t[i] + dt


def sample(traj: Trajectory, s: ArrayLike) -> ReferenceSample:
    """Trajectory.sample: every reference quantity at arc length(s) s (m)."""
    s_arr = np.asarray(s, dtype=float)
    i, tau, _, beyond = locate(traj, s_arr)
    h = traj.ds_m
    psi = _psi(traj, s_arr, i, tau)
    kappa = hermite(traj.kappa, traj.dkappa, h, i, tau)
    dkappa = (1 - tau) * traj.dkappa[i] + tau * traj.dkappa[i + 1]
    x = hermite(traj.x, traj._cos_psi, h, i, tau)
    y = hermite(traj.y, traj._sin_psi, h, i, tau)
    v = hermite(traj.v, traj.dv, h, i, tau)
    acc = (1 - tau) * traj._acc[i] + tau * traj._acc[i + 1]
    t = _cell_time(traj, i, tau)
    if traj.closed:
        t = t + np.floor(s_arr / traj.length_m) * traj.lap_time_s
    else:
        off = beyond != 0.0
        if np.any(off):
            x = np.where(off, x + beyond * np.cos(psi), x)
            y = np.where(off, y + beyond * np.sin(psi), y)
            kappa = np.where(off, 0.0, kappa)
            dkappa = np.where(off, 0.0, dkappa)
            acc = np.where(off, 0.0, acc)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(off & (v > 0.0), t + beyond / np.where(v > 0.0, v, 1.0), t)
    return ReferenceSample(s_arr, x, y, psi, kappa, dkappa, v, acc, t)


def heading(traj: Trajectory, s: ArrayLike) -> NDArray:
    """Trajectory.heading: psi_r(s), continuous over laps."""
    s_arr = np.asarray(s, dtype=float)
    i, tau, _, _ = locate(traj, s_arr)
    return _psi(traj, s_arr, i, tau)


def s_at_time(traj: Trajectory, t: ArrayLike) -> NDArray:
    """Trajectory.s_at_time: the time law's exact inverse s(t) (m)."""
    t_arr = np.maximum(np.asarray(t, dtype=float), 0.0)
    lap_t = traj.lap_time_s
    if traj.closed:
        lap = np.floor(t_arr / lap_t)
        tl = t_arr - lap * lap_t
    else:
        lap = np.zeros_like(t_arr)
        tl = np.minimum(t_arr, lap_t)
    j = np.clip(np.searchsorted(traj.t, tl, side="right") - 1, 0, len(traj.t) - 2)
    dt = tl - traj.t[j]
    x = traj.v[j] * dt + 0.5 * traj._cell_acc[j] * dt * dt
    s_loc = j * traj.ds_m + np.clip(x, 0.0, traj.ds_m)
    if not traj.closed:
        s_loc = s_loc + traj.v[-1] * np.maximum(t_arr - lap_t, 0.0)
    return s_loc + lap * traj.length_m


def hermite_cell(s: float, h: float, n: int) -> tuple[int, float, float, float, float, float]:
    """Cell index, fraction and the four cubic Hermite weights at one arc length (plain floats;
    the derivative weights are multiplied by the step h)."""
    q = s / h
    i = min(int(q), n - 1)
    tau = q - i
    t2 = tau * tau
    t3 = t2 * tau
    return (i, tau, 2 * t3 - 3 * t2 + 1, (t3 - 2 * t2 + tau) * h, -2 * t3 + 3 * t2,
            (t3 - t2) * h)


def speed_curvature(traj: Trajectory, s: float) -> tuple[float, float, float]:
    """v_r (m/s), kappa (1/m) and dkappa/ds (1/m^2) at one arc length s (m): lapping on a
    closed path, the end speed and zero curvature past an open one's ends."""
    n = len(traj.x) - 1
    length = traj.length_m
    if traj.closed:
        sw = s % length
    else:
        if s > length or s < 0.0:
            return float(traj.v[-1] if s > 0 else traj.v[0]), 0.0, 0.0
        sw = s
    i, tau, h00, h10, h01, h11 = hermite_cell(sw, traj.ds_m, n)
    v = h00 * traj.v[i] + h10 * traj.dv[i] + h01 * traj.v[i + 1] + h11 * traj.dv[i + 1]
    dk0, dk1 = float(traj.dkappa[i]), float(traj.dkappa[i + 1])
    k = h00 * traj.kappa[i] + h10 * dk0 + h01 * traj.kappa[i + 1] + h11 * dk1
    return float(v), float(k), (1.0 - tau) * dk0 + tau * dk1


def speed_max(traj: Trajectory, s0: float, s1: float) -> float:
    """The highest v_r (m/s) on [s0, s1] (m): at both ends and every table point between (on a
    closed path the points lap; past an open one's ends there are none)."""
    n = len(traj.v) - 1
    k0, k1 = math.ceil(s0 / traj.ds_m), math.floor(s1 / traj.ds_m)
    if not traj.closed:
        k0, k1 = max(k0, 0), min(k1, n)
    knots = [float(traj.v[k % n] if traj.closed else traj.v[k]) for k in range(k0, k1 + 1)]
    return max([speed_curvature(traj, s0)[0], speed_curvature(traj, s1)[0], *knots])
