"""Readable twins of the compensation's compiled kernels: the tests' oracles.

The package runs the compiled kernels (mpc.compensation.single_track,
mpc.compensation.compensation_compiled); these are the same equations written plainly, in numpy and
scipy where that reads better, so that a test can hold each kernel to them. They are not imported by
the package.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from mpc.vehicle import VehicleParams


# ------------------------------------------------------------------ the single-track model
def lateral(vp: VehicleParams, vy: float, r: float, vx: float, d: float, thf: float,
            thr: float, v_min: float = 0.3) -> tuple[float, float]:
    """(dv_y/dt, dr/dt) of mpc.compensation.single_track's model: linear tyres per axle, scaled, and
    the rear differential's yaw moment."""
    vxc = max(vx, v_min)
    vc = min(max(vxc, vp.v_identified_mps[0]), vp.v_identified_mps[1])
    cf, cr = (float(c) for c in vp.cornering_stiffness(vc))
    cs = float(np.polyval(vp.c_slip, vc))
    alpha_f = d - math.atan2(vy + vp.l_f_m * r, vxc)
    alpha_r = -math.atan2(vy - vp.l_r_m * r, vxc)
    fyf, fyr = thf * cf * alpha_f, thr * cr * alpha_r
    t_r = 0.5 * vp.track_m
    m_diff = 2.0 * thr * cs * t_r**2 * (math.tan(d) / vp.wheelbase_m - r / vxc)
    vy_dot = (fyr + fyf * math.cos(d)) / vp.mass_kg - r * vx
    r_dot = (vp.l_f_m * fyf * math.cos(d) - vp.l_r_m * fyr + m_diff) / vp.yaw_inertia_kgm2
    return vy_dot, r_dot


def predict(vp: VehicleParams, s: Sequence[float], us: Sequence[float], vs: Sequence[float],
            n: int, h: float, tau_s: float, dynamic: bool, thf: float, thr: float
            ) -> np.ndarray:
    """mpc.compensation.single_track.predict: RK4 on (x, y, psi, v, v_y, r, delta), the servo input
    and the speed given on the half-step grid."""
    def f(u, p, vx, vy, rr, dd):
        dd_dot = (u - dd) / tau_s if tau_s > 0.0 else 0.0
        if not dynamic:
            return np.array([vx * math.cos(p), vx * math.sin(p), vx * math.tan(dd)
                             / vp.wheelbase_m, 0.0, 0.0, 0.0, dd_dot])
        vy_dot, r_dot = lateral(vp, vy, rr, vx, dd, thf, thr)
        vry = vy - vp.l_r_m * rr
        return np.array([vx * math.cos(p) - vry * math.sin(p),
                         vx * math.sin(p) + vry * math.cos(p), rr, 0.0, vy_dot, r_dot, dd_dot])

    x = np.array(s, dtype=float)
    for j in range(n):
        i = 2 * j

        def at(k, z):
            return f(us[k], z[2], vs[k], z[4], z[5], z[6])

        k1 = at(i, x)
        k2 = at(i + 1, x + 0.5 * h * k1)
        k3 = at(i + 1, x + 0.5 * h * k2)
        k4 = at(i + 2, x + h * k3)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[3] = vs[i + 2]
        if tau_s <= 0.0:
            x[6] = us[i + 2]
    return x


def one_period(vp: VehicleParams, vy: float, r: float, v0: float, v1: float,
               ds: Sequence[float], ts: float, n: int, thf: float, thr: float,
               v_min: float = 0.3) -> tuple[float, float]:
    """mpc.compensation.single_track.one_period: RK4 of (v_y, r) over ts, the speed linear
    and the wheel angle ``ds`` on the half-step grid (2 n + 1 points)."""
    def f(i, tau, z):
        v = max(v0 + (v1 - v0) * tau / ts, v_min)
        return np.array(lateral(vp, z[0], z[1], v, ds[i], thf, thr))

    z, h = np.array([vy, r]), ts / n
    for j in range(n):
        t = j * h
        k1 = f(2 * j, t, z)
        k2 = f(2 * j + 1, t + h / 2, z + h / 2 * k1)
        k3 = f(2 * j + 1, t + h / 2, z + h / 2 * k2)
        k4 = f(2 * j + 2, t + h, z + h * k3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return float(z[0]), float(z[1])


def line(d0: float, d1: float, n: int) -> list[float]:
    """The wheel angle's straight path from d0 to d1 on the half-step grid of ``n`` RK4 steps."""
    return [d0 + (d1 - d0) * i / (2 * n) for i in range(2 * n + 1)]


def servo_path(us: Sequence[float], d0: float, d1: float, h: float, tau_fast: float,
               tau_slow: float, k: int) -> tuple[list[float], float]:
    """mpc.compensation.compensation_compiled.servo_path, written as the servo's transfer
    function 1 / ((1 + tau_fast s)(1 + tau_slow s)) driven from rest by the input linear
    between the grid points (scipy.signal.lsim with its first-order hold, on a grid 20 times
    finer), its last ``k`` points shifted to meet d0 and d1; and the larger of the two shifts
    (how far the model missed the measurements)."""
    from scipy import signal

    m = len(us)
    t = np.arange(m) * h
    fine = np.linspace(0.0, t[-1], 20 * (m - 1) + 1)
    u = np.interp(fine, t, us) - us[0]
    sys = signal.lti([1.0], np.polymul([tau_fast, 1.0], [tau_slow, 1.0]))
    _, y, _ = signal.lsim(sys, u, fine, interp=True)
    y = y[::20] + us[0]
    y = y[m - k:]
    a, b = d0 - y[0], d1 - y[-1]
    return [float(y[i] + a + (b - a) * i / (k - 1)) for i in range(k)], float(max(abs(a), abs(b)))


def steady_turn(vp: VehicleParams, kappa: float, v: float, thf: float, thr: float
                ) -> tuple[float, float]:
    """(delta, v_y) holding curvature kappa at v: the balances solved by scipy."""
    from scipy.optimize import fsolve

    r = v * kappa
    sol = fsolve(lambda z: lateral(vp, z[1], r, v, z[0], thf, thr),
                 [math.atan(vp.wheelbase_m * kappa), vp.l_r_m * r], xtol=1e-13)
    return float(sol[0]), float(sol[1])


def steady_yaw(vp: VehicleParams, d: float, v: float, thf: float, thr: float
               ) -> tuple[float, float]:
    """(r, v_y) the model settles into at wheel angle d and speed v."""
    from scipy.optimize import fsolve

    r0 = v * math.tan(d) / vp.wheelbase_m
    sol = fsolve(lambda z: lateral(vp, z[1], z[0], v, d, thf, thr), [r0, vp.l_r_m * r0],
                 xtol=1e-12)
    return float(sol[0]), float(sol[1])


def course_lag(vp: VehicleParams, v: float, thf: float, thr: float, eps: float = 1e-6
               ) -> float:
    """The course's ramp lag, from the model itself: linearise it numerically at straight
    running, and take -G'(0)/G(0) of wheel angle to course rate with numpy's matrices."""
    def rhs(x, d):
        return np.array(lateral(vp, x[0], x[1], v, d, thf, thr))

    z = np.zeros(2)
    A = np.column_stack([(rhs(z + eps * e, 0.0) - rhs(z - eps * e, 0.0)) / (2 * eps)
                         for e in np.eye(2)])
    B = (rhs(z, eps) - rhs(z, -eps)) / (2 * eps)
    ey = np.array([1.0, -vp.l_r_m]) / v  # course rate = r + (vy_dot - l_r r_dot) / v
    C, D = np.array([0.0, 1.0]) + ey @ A, ey @ B
    Ai = np.linalg.inv(A)
    return float(C @ Ai @ Ai @ B / (-C @ Ai @ B + D))


# ------------------------------------------------------------------ the compensator's inputs
def ramp_input(hist: Sequence[tuple[float, float, float]], tq: float, ts: float, lo: float,
               hi: float, default: float) -> float:
    """A set point ramping at each entry's rate (time sent, value then, rate) over the period
    after it was sent, held after the last, clipped to [lo, hi]."""
    for tk, spk, wk in reversed(hist):
        if tq >= tk - 1e-12:
            return min(max(spk + wk * min(tq - tk, ts), lo), hi)
    return hist[0][1] if hist else default


def drive_run(y: float, t0: float, t1: float, sent: np.ndarray, delay: float, ts: float,
              tau: float, h: float) -> tuple[float, list[tuple[float, float]]]:
    """The drive's first-order lag from y at t0 to t1, exact for its input linear over each
    step of h: the input is the set point sent ``delay`` before (kept >= 0), ramping at the
    acceleration sent. Returns y(t1) and each step's (time, speed)."""
    rows = [tuple(r) for r in sent]

    def u(tau_):
        tq = tau_ - delay
        for tk, spk, ak in reversed(rows):
            if tq >= tk - 1e-12:
                return max(spk + ak * min(tq - tk, ts), 0.0)
        return rows[0][1]

    out, t, u0 = [], t0, u(t0)
    while t < t1 - 1e-12:
        dt = min(h, t1 - t)
        u1 = u(t + dt)
        rate = (u1 - u0) / dt
        y = u1 - rate * tau + (y - u0 + rate * tau) * math.exp(-dt / tau)
        t, u0 = t + dt, u1
        out.append((t, y))
    return y, out


def delay_update(sp: list[float], new: float, w: np.ndarray, err: np.ndarray, forget: float,
                 delta_meas: float) -> bool:
    """mpc.compensation.compensation_compiled.delay_update with a list and numpy: ``sp`` (newest
    first) shifted and ``err`` updated in place."""
    moving = abs(new - sp[0]) > 1e-6
    sp.insert(0, new)
    sp.pop()
    err *= forget
    err += (delta_meas - w @ np.asarray(sp)) ** 2
    return moving


def stiffness_update(vy_r_v0: tuple[float, float, float], vy_r_v: tuple[float, float, float],
                     ds: Sequence[float], vp: VehicleParams, ts: float, n: int,
                     th: np.ndarray, cov: np.ndarray, forget: float, noise2: float,
                     vy_weight: float, prior_var: float, lo: float, hi: float,
                     trust2: float = 1.0, bounds: Sequence[float] = (np.inf, np.inf),
                     push_var: float = np.inf) -> tuple[bool, float]:
    """mpc.compensation.compensation_compiled.stiffness_update with numpy's linear algebra:
    recursive least squares on (theta_f, theta_r) along the wheel angle's path ``ds``, ``th``
    and ``cov`` updated in place, and the push: while P's largest eigenvalue is at least
    ``push_var``, the least share s of the way on to the update of noise ``trust2`` that
    leaves the (linearised) residuals within ``bounds`` (r, v_y), found by bisection. Returns
    (ok, s)."""
    vy0, r0, v0 = vy_r_v0
    vy, r, v = vy_r_v

    def model(t):
        return np.array(one_period(vp, vy0, r0, v0, v, ds, ts, n, t[0], t[1]))

    p = model(th)
    eps = 1e-3
    G = np.empty((2, 2))
    for j in range(2):
        tj = th.copy()
        tj[j] *= 1.0 + eps
        G[:, j] = (model(tj) - p)[::-1] / (th[j] * eps)  # rows: r, v_y
    W = np.diag([1.0, vy_weight])
    G = W @ G
    e = W @ (np.array([r, vy]) - p[::-1])
    P = cov / forget
    S = noise2 * np.eye(2) + G @ P @ G.T
    if not np.linalg.det(S) > 0.0:
        return False, 0.0
    K = P @ G.T @ np.linalg.inv(S)
    step = K @ e
    s = 0.0
    if np.linalg.eigvalsh(P).max() >= push_var:
        trusted = P @ G.T @ np.linalg.solve(trust2 * np.eye(2) + G @ P @ G.T, e)
        b = np.array([1.0, vy_weight]) * np.asarray(bounds, dtype=float)

        def within(x):
            return bool(np.all(np.abs(e - G @ (step + x * (trusted - step))) <= b * (1 + 1e-12)))

        if not within(0.0):
            s = 1.0
            if within(1.0):
                lo_s, hi_s = 0.0, 1.0
                for _ in range(60):
                    mid = 0.5 * (lo_s + hi_s)
                    lo_s, hi_s = (lo_s, mid) if within(mid) else (mid, hi_s)
                s = hi_s
        step = step + s * (trusted - step)
    th[:] = np.clip(th + step, lo, hi)
    P = P - K @ G @ P
    P = 0.5 * (P + P.T)
    lam, V = np.linalg.eigh(P)
    cov[:] = V @ np.diag(np.minimum(lam, prior_var)) @ V.T
    return True, s


def steady_update(vy: float, r: float, v: float, d: float, vp: VehicleParams,
                  th: np.ndarray, cov: np.ndarray, forget: float, noise2: float,
                  vy_weight: float, prior_var: float, lo: float, hi: float,
                  iterations: int) -> bool:
    """mpc.compensation.compensation_compiled.steady_update with numpy's linear algebra and
    scipy's steady state (:func:`steady_yaw`): the iterated Kalman update of (theta_f, theta_r)
    from one steady turn, ``th`` and ``cov`` updated in place."""

    def model(t):
        return np.array(steady_yaw(vp, d, v, t[0], t[1]))  # (r, v_y)

    W = np.diag([1.0, vy_weight])
    th0 = th.copy()
    P = cov / forget
    lin = th0.copy()
    eps = 1e-3
    for _ in range(iterations):
        p = model(lin)
        G = np.empty((2, 2))
        for j in range(2):
            tj = lin.copy()
            tj[j] *= 1.0 + eps
            G[:, j] = (model(tj) - p) / (lin[j] * eps)
        G = W @ G
        e = W @ (np.array([r, vy]) - p) + G @ (lin - th0)
        S = noise2 * np.eye(2) + G @ P @ G.T
        if not np.linalg.det(S) > 0.0:
            return False
        K = P @ G.T @ np.linalg.inv(S)
        lin = np.clip(th0 + K @ e, lo, hi)
    th[:] = lin
    P = P - K @ G @ P
    P = 0.5 * (P + P.T)
    lam, V = np.linalg.eigh(P)
    cov[:] = V @ np.diag(np.minimum(lam, prior_var)) @ V.T
    return True


def forget_capped(cov: np.ndarray, forget: float, prior_var: float) -> None:
    """A period with nothing to learn: cov / forget, its eigenvalues clipped to prior_var, in
    place (compensation_compiled.forget_capped)."""
    lam, V = np.linalg.eigh(cov / forget)
    cov[:] = V @ np.diag(np.minimum(lam, prior_var)) @ V.T


def first_least(err: Sequence[float], tie: float) -> int:
    """The first index within ``tie`` of the least (compensation_compiled.first_least)."""
    return int(np.argmax(np.asarray(err) <= np.min(err) + tie))


def span(a: Sequence[float]) -> float:
    """max - min (compensation_compiled.span)."""
    return float(np.max(a) - np.min(a))


def median(a: Sequence[float]) -> float:
    """The median (compensation_compiled.median)."""
    return float(np.median(a))
