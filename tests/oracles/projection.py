"""The Frenet projection (eqs. 3-4) in numpy: the oracle of mpc.reference.project_compiled.

The package projects through the compiled kernel
(:meth:`mpc.reference.trajectory.Trajectory.project`); this is the same search and Newton iteration
written with numpy arrays and plain floats, so that tests/test_frenet.py can hold the kernel to it
(the same operations in the same order).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from mpc.reference.trajectory import (
    FRENET_MIN_DENOM,
    FrenetError,
    FrenetPoint,
    Trajectory,
)
from tests.oracles.reference import hermite_cell


def point_at(traj: Trajectory, s: float) -> tuple[float, float, float, float]:
    """x, y, psi, kappa at one arc length (unwrapped over laps; straight on past an open
    path's ends)."""
    n = len(traj.x) - 1
    turn = 0.0
    if traj.closed:
        sw, beyond = s % traj.length_m, 0.0
        turn = math.floor(s / traj.length_m) * float(traj.psi[-1] - traj.psi[0])
    else:
        sw = min(max(s, 0.0), traj.length_m)
        beyond = s - sw
    i, _, h00, h10, h01, h11 = hermite_cell(sw, traj.ds_m, n)
    p0, p1 = float(traj.psi[i]), float(traj.psi[i + 1])
    k0, k1 = float(traj.kappa[i]), float(traj.kappa[i + 1])
    psi = h00 * p0 + h10 * k0 + h01 * p1 + h11 * k1 + turn
    kappa = h00 * k0 + h10 * float(traj.dkappa[i]) + h01 * k1 + h11 * float(traj.dkappa[i + 1])
    c0, c1, s0, s1 = math.cos(p0), math.cos(p1), math.sin(p0), math.sin(p1)
    x = h00 * float(traj.x[i]) + h10 * c0 + h01 * float(traj.x[i + 1]) + h11 * c1
    y = h00 * float(traj.y[i]) + h10 * s0 + h01 * float(traj.y[i + 1]) + h11 * s1
    if beyond != 0.0:
        x += beyond * math.cos(psi)
        y += beyond * math.sin(psi)
        kappa = 0.0
    return x, y, psi, kappa


def _grid_xy(traj: Trajectory, j: NDArray) -> tuple[NDArray, NDArray]:
    n = len(traj.x) - 1
    jj = np.mod(j, n) if traj.closed else np.clip(j, 0, n)
    return traj.x[jj], traj.y[jj]


def window_search(traj: Trajectory, p: NDArray, s_hint: float, window_m: float
                  ) -> float | None:
    """The closest table point (2 cm stride) within the hint's window; None when the minimum
    falls on the window's edge."""
    stride = max(int(0.02 / traj.ds_m), 1)
    jh = round(s_hint / traj.ds_m)
    w = max(int(window_m / traj.ds_m) // stride, 2) * stride
    j = np.arange(jh - w, jh + w + 1, stride)
    if not traj.closed:
        j = j[(j >= 0) & (j <= len(traj.x) - 1)]
        if len(j) < 3:
            return None
    gx, gy = _grid_xy(traj, j)
    k = int(np.argmin((gx - p[0]) ** 2 + (gy - p[1]) ** 2))
    interior = 0 < k < len(j) - 1
    at_open_end = not traj.closed and (j[k] == 0 or j[k] == len(traj.x) - 1)
    if not interior and not at_open_end:
        return None
    return float(j[k] * traj.ds_m)


def global_search(traj: Trajectory, p: NDArray, s_hint: float | None) -> float:
    d2 = (traj.x - p[0]) ** 2 + (traj.y - p[1]) ** 2
    s = float(np.argmin(d2) * traj.ds_m)
    if traj.closed and s_hint is not None:
        s += traj.length_m * round((s_hint - s) / traj.length_m)  # the lap nearest the hint
    return s


def project(traj: Trajectory, x: float, y: float, psi: float, s_hint: float | None = None,
            window_m: float = 1.0) -> FrenetPoint:
    """Trajectory.project's oracle: the same point, the same FrenetError."""
    p = np.array([x, y], dtype=float)
    s0 = window_search(traj, p, float(s_hint), window_m) if s_hint is not None else None
    if s0 is None:
        s0 = global_search(traj, p, s_hint)
    s = s0
    xf, yf = float(x), float(y)
    lo, hi = (-np.inf, np.inf) if traj.closed else (-traj.length_m, 2.0 * traj.length_m)
    for _ in range(20):
        rx, ry, rpsi, rk = point_at(traj, s)
        c, sn = math.cos(rpsi), math.sin(rpsi)
        dx, dy = xf - rx, yf - ry
        e_y = -dx * sn + dy * c
        denom = 1.0 - rk * e_y
        if denom <= FRENET_MIN_DENOM:
            break
        step = (dx * c + dy * sn) / denom
        s = min(max(s + step, lo), hi)
        if abs(step) < 1e-12:
            break
    rx, ry, rpsi, rk = point_at(traj, s)
    e_y = -(xf - rx) * math.sin(rpsi) + (yf - ry) * math.cos(rpsi)
    if 1.0 - rk * e_y <= FRENET_MIN_DENOM:
        raise FrenetError(
            f"pose ({x:.3f}, {y:.3f}) is beyond the centre of curvature at s = {s:.3f} m "
            f"(1 - kappa e_y = {1.0 - rk * e_y:.3f} <= 0, Assumption 2)"
        )
    e_psi = (float(psi) - rpsi + math.pi) % (2.0 * math.pi) - math.pi
    return FrenetPoint(float(s), e_y, e_psi, rk)
