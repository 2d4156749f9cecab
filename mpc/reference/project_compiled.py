"""The projection of a pose onto the reference (eqs. 3-4): the kernel behind
:meth:`mpc.reference.trajectory.Trajectory.project`.

The closest table point within the hint's window (a 2 cm stride; the whole path when the
minimum falls on the window's edge), then Newton's method on (p - r(s)) . t(s) = 0 over the
trajectory's cubic Hermite tables. Every period projects the car's pose and the predicted one;
written in numpy it took 20-35 us a pose (about 40 numpy calls), so it is a compiled
:mod:`mpc.kernels` kernel. Its numpy twin is the tests' oracle (tests/oracles/projection.py).
It takes the trajectory's tables, not the Trajectory: mpc.reference.trajectory imports this module.
"""

from __future__ import annotations

import math

import numpy as np

from mpc.kernels import MPC_KERNELS


@MPC_KERNELS.kernel()
def _point_at(s, X, Y, PSI, K, DK, ds, length, closed):
    """x, y, psi, kappa at one arc length (unwrapped over laps; straight on past an open
    path's ends)."""
    n = X.shape[0] - 1
    turn = 0.0
    if closed:
        sw, beyond = s % length, 0.0
        turn = math.floor(s / length) * (PSI[-1] - PSI[0])
    else:
        sw = min(max(s, 0.0), length)
        beyond = s - sw
    q = sw / ds
    i = min(int(q), n - 1)
    tau = q - i
    t2 = tau * tau
    t3 = t2 * tau
    h00, h10, h01, h11 = (2 * t3 - 3 * t2 + 1, (t3 - 2 * t2 + tau) * ds, -2 * t3 + 3 * t2,
                          (t3 - t2) * ds)
    p0, p1 = PSI[i], PSI[i + 1]
    k0, k1 = K[i], K[i + 1]
    psi = h00 * p0 + h10 * k0 + h01 * p1 + h11 * k1 + turn
    kappa = h00 * k0 + h10 * DK[i] + h01 * k1 + h11 * DK[i + 1]
    c0, c1, s0, s1 = math.cos(p0), math.cos(p1), math.sin(p0), math.sin(p1)
    x = h00 * X[i] + h10 * c0 + h01 * X[i + 1] + h11 * c1
    y = h00 * Y[i] + h10 * s0 + h01 * Y[i + 1] + h11 * s1
    if beyond != 0.0:
        x += beyond * math.cos(psi)
        y += beyond * math.sin(psi)
        kappa = 0.0
    return x, y, psi, kappa


@MPC_KERNELS.kernel()
def _window(px, py, s_hint, window_m, X, Y, ds, closed):
    """The closest grid point near the hint (a 2 cm stride), or -1.0 where the minimum
    falls on the window's edge."""
    n = X.shape[0] - 1
    stride = max(int(0.02 / ds), 1)
    jh = round(s_hint / ds)
    w = max(int(window_m / ds) // stride, 2) * stride
    count = 0
    best, best_k, best_j = np.inf, -1, 0
    for j in range(jh - w, jh + w + 1, stride):
        if not closed and (j < 0 or j > n):
            continue
        jj = j % n if closed else j
        d2 = (X[jj] - px) ** 2 + (Y[jj] - py) ** 2
        if d2 < best:
            best, best_k, best_j = d2, count, j
        count += 1
    if not closed and count < 3:
        return -1.0, False
    interior = 0 < best_k < count - 1
    at_open_end = (not closed) and (best_j == 0 or best_j == n)
    if not interior and not at_open_end:
        return -1.0, False
    return best_j * ds, True


@MPC_KERNELS.kernel(
    "Tuple((b1, f8, f8, f8, f8))(f8, f8, f8, b1, f8, f8, f8[::1], f8[::1], f8[::1], f8[::1], "
    "f8[::1], f8, f8, b1, f8)")
def project(x, y, psi, has_hint, s_hint, window_m, X, Y, PSI, K, DK, ds, length, closed,
            min_denom):
    """(ok, s, e_y, e_psi, kappa) of the pose (m, m, rad) on the tables; ok False where
    1 - kappa e_y <= min_denom at the point found (Assumption 2)."""
    found = False
    s0 = 0.0
    if has_hint:
        s0, found = _window(x, y, s_hint, window_m, X, Y, ds, closed)
    if not found:
        best, k = np.inf, 0
        for i in range(X.shape[0]):
            d2 = (X[i] - x) ** 2 + (Y[i] - y) ** 2
            if d2 < best:
                best, k = d2, i
        s0 = k * ds
        if closed and has_hint:
            s0 += length * round((s_hint - s0) / length)
    s = s0
    if closed:
        lo, hi = -np.inf, np.inf
    else:
        lo, hi = -length, 2.0 * length
    for _ in range(20):
        rx, ry, rpsi, rk = _point_at(s, X, Y, PSI, K, DK, ds, length, closed)
        c, sn = math.cos(rpsi), math.sin(rpsi)
        dx, dy = x - rx, y - ry
        e_y = -dx * sn + dy * c
        denom = 1.0 - rk * e_y
        if denom <= min_denom:
            break
        step = (dx * c + dy * sn) / denom
        s = min(max(s + step, lo), hi)
        if abs(step) < 1e-12:
            break
    rx, ry, rpsi, rk = _point_at(s, X, Y, PSI, K, DK, ds, length, closed)
    e_y = -(x - rx) * math.sin(rpsi) + (y - ry) * math.cos(rpsi)
    if 1.0 - rk * e_y <= min_denom:
        return False, s, e_y, 0.0, rk
    e_psi = (psi - rpsi + math.pi) % (2.0 * math.pi) - math.pi
    return True, s, e_y, e_psi, rk


__all__ = ["project"]
