"""The identified single-track model the compensation predicts and estimates with (VEHICLE.md).

The car's lateral dynamics in its body frame, with forward speed v_x, lateral velocity v_y, yaw
rate r and wheel angle delta (VEHICLE.md, "Tyres"; ``simNLPVCalpha.m``):

- slip angles alpha_f = delta - atan2(v_y + l_f r, v_x), alpha_r = -atan2(v_y - l_r r, v_x);
- lateral forces F_yf = theta_f C_f(v) alpha_f and F_yr = theta_r C_r(v) alpha_r, with the
  identified axle stiffness polynomials C(v) evaluated at v clipped to the identified range
  (0.5-2 m/s), each scaled by its own estimate theta (1: the identified tyres);
- the **rear software differential's yaw moment** (VEHICLE.md, "Drive": it splits the speed
  between the rear wheels as omega = v/R (1 -/+ t_r kappa_delta), kappa_delta = tan(delta)/L).
  When the car turns less than kappa_delta, the outer rear wheel runs faster than the ground
  under it and the inner one slower, each by t_r (kappa_delta - r/v_x) of slip ratio, so the
  slip stiffness C_s(v) (per wheel, scaled by theta_r) pushes the outer wheel and brakes the
  inner one: M_d = 2 theta_r C_s(v) t_r^2 (tan(delta)/L - r/v_x), with t_r half the track;
- m dv_y/dt = F_yr + F_yf cos(delta) - m r v_x and I_z dr/dt = l_f F_yf cos(delta) -
  l_r F_yr + M_d (the yaw row of VEHICLE.md, t_r (F_x,rr - F_x,rl) being M_d).

Without M_d the model reads the nominal car as about 10 % stiffer than it is (its understeer is
9 to 12 % smaller than K_us v^2 kappa); with it, the transient estimate of the tyres reads 0.99
on the nominal car (docs/tuning.md, section 9).

Below ``v_min`` (0.3 m/s) the stiffness polynomials turn negative and the slip angles blow up:
the forces use v_x clipped there, as the prediction does.

Every function here is a compiled kernel (mpc.kernels), the code that runs; their readable
twins are the tests' oracles (tests/oracles/compensation.py). Parameters travel as one array,
:func:`pack`'s, so that a kernel call takes the car as one argument.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from mpc.kernels import MPC_KERNELS
from mpc.vehicle import VehicleParams

# Below this speed the linear tyre model is far outside its identified range (its stiffness
# polynomials turn negative at about 0.3 m/s): the forces use v_x clipped here.
V_DYNAMIC_MIN_MPS = 0.3

# The layout of pack()'s array.
L_, LF, LR, M, IZ, TR2, VLO, VHI, VMIN = range(9)
CF, CR, CS = 9, 12, 15  # each a polynomial (c2, c1, c0)
N_PARAMS = 18


def pack(vp: VehicleParams, v_min_mps: float = V_DYNAMIC_MIN_MPS) -> NDArray:
    """The car's figures as the kernels take them (the layout above)."""
    return np.array([vp.wheelbase_m, vp.l_f_m, vp.l_r_m, vp.mass_kg, vp.yaw_inertia_kgm2,
                     (0.5 * vp.track_m) ** 2, *vp.v_identified_mps, v_min_mps, *vp.c_front,
                     *vp.c_rear, *vp.c_slip], dtype=float)


@MPC_KERNELS.kernel()
def _poly(P, i, v):
    return (P[i] * v + P[i + 1]) * v + P[i + 2]


@MPC_KERNELS.kernel()
def _lateral(vy, r, vx, d, thf, thr, P):
    """(dv_y/dt, dr/dt) of the model (module docstring) at forward speed vx (m/s)."""
    vxc = max(vx, P[VMIN])
    vc = min(max(vxc, P[VLO]), P[VHI])
    fyf = thf * _poly(P, CF, vc) * (d - math.atan2(vy + P[LF] * r, vxc))
    fyr = -thr * _poly(P, CR, vc) * math.atan2(vy - P[LR] * r, vxc)
    md = 2.0 * thr * _poly(P, CS, vc) * P[TR2] * (math.tan(d) / P[L_] - r / vxc)
    cd = math.cos(d)
    return (fyr + fyf * cd) / P[M] - r * vx, (P[LF] * fyf * cd - P[LR] * fyr + md) / P[IZ]


@MPC_KERNELS.kernel()
def _rhs(u, p, vx, vy, rr, dd, tau_s, dynamic, thf, thr, P):
    """The prediction's derivative of (x, y, psi, v, v_y, r, delta) at servo input u: the wheel
    follows u through the servo's lag tau_s; the body moves as the model (``dynamic``) or as
    the kinematic car (eq. 2) below v_min. The speed is given, not integrated."""
    dd_dot = (u - dd) / tau_s if tau_s > 0.0 else 0.0
    c, sn = math.cos(p), math.sin(p)
    if not dynamic:
        return vx * c, vx * sn, vx * math.tan(dd) / P[L_], 0.0, 0.0, 0.0, dd_dot
    vy_dot, r_dot = _lateral(vy, rr, vx, dd, thf, thr, P)
    vry = vy - P[LR] * rr  # the rear axle's lateral velocity: it travels along its course
    return vx * c - vry * sn, vx * sn + vry * c, rr, 0.0, vy_dot, r_dot, dd_dot


@MPC_KERNELS.kernel("f8[::1](f8[::1], f8[::1], f8[::1], i8, f8, f8, b1, f8, f8, f8[::1])")
def predict(s, us, vs, n, h, tau_s, dynamic, thf, thr, P):
    """RK4 in ``n`` steps of ``h`` of (x, y, psi, v, v_y, r, delta) from ``s``, with the servo's
    input ``us`` and the speed ``vs`` given on RK4's half-step grid (2 n + 1 points): the
    compensator's prediction over its horizon (mpc.compensation.compensator)."""
    s = s.copy()
    hh = 0.5 * h
    for j in range(n):
        i = 2 * j
        p0, y0, r0, d0 = s[2], s[4], s[5], s[6]
        k1 = _rhs(us[i], p0, vs[i], y0, r0, d0, tau_s, dynamic, thf, thr, P)
        k2 = _rhs(us[i + 1], p0 + hh * k1[2], vs[i + 1], y0 + hh * k1[4], r0 + hh * k1[5],
                  d0 + hh * k1[6], tau_s, dynamic, thf, thr, P)
        k3 = _rhs(us[i + 1], p0 + hh * k2[2], vs[i + 1], y0 + hh * k2[4], r0 + hh * k2[5],
                  d0 + hh * k2[6], tau_s, dynamic, thf, thr, P)
        k4 = _rhs(us[i + 2], p0 + h * k3[2], vs[i + 2], y0 + h * k3[4], r0 + h * k3[5],
                  d0 + h * k3[6], tau_s, dynamic, thf, thr, P)
        for q in range(7):
            s[q] = s[q] + h / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])
        s[3] = vs[i + 2]
        if tau_s <= 0.0:  # no servo lag: the wheel is at its input
            s[6] = us[i + 2]
    return s


@MPC_KERNELS.kernel("Tuple((f8, f8))(f8, f8, f8, f8, f8[::1], f8, i8, f8, f8, f8[::1])")
def one_period(vy, r, v0, v1, ds, ts, n, thf, thr, P):
    """(v_y, r) after ``ts`` of the model (RK4, ``n`` steps) from (vy, r), with the speed
    moving linearly from v0 to v1 and the wheel angle ``ds`` given on RK4's half-step grid
    (2 n + 1 points: the servo's path between two measurements,
    mpc.compensation.compensation_compiled.servo_path): what the estimator compares with the
    next measurement."""
    h = ts / n
    tau = 0.0
    for j in range(n):
        i = 2 * j
        a1 = _lateral(vy, r, max(v0 + (v1 - v0) * tau / ts, P[VMIN]), ds[i], thf, thr, P)
        tm = tau + 0.5 * h
        vm = max(v0 + (v1 - v0) * tm / ts, P[VMIN])
        a2 = _lateral(vy + 0.5 * h * a1[0], r + 0.5 * h * a1[1], vm, ds[i + 1], thf, thr, P)
        a3 = _lateral(vy + 0.5 * h * a2[0], r + 0.5 * h * a2[1], vm, ds[i + 1], thf, thr, P)
        te = tau + h
        a4 = _lateral(vy + h * a3[0], r + h * a3[1], max(v0 + (v1 - v0) * te / ts, P[VMIN]),
                      ds[i + 2], thf, thr, P)
        vy += h / 6.0 * (a1[0] + 2.0 * a2[0] + 2.0 * a3[0] + a4[0])
        r += h / 6.0 * (a1[1] + 2.0 * a2[1] + 2.0 * a3[1] + a4[1])
        tau = te
    return vy, r


@MPC_KERNELS.kernel()
def _newton2(f1, f2, a1, a2, b1, b2, h):
    """One Newton step on two unknowns from the residuals (f1, f2) and their finite
    differences (a: first unknown moved by h, b: the second)."""
    j11, j21, j12, j22 = (a1 - f1) / h, (a2 - f2) / h, (b1 - f1) / h, (b2 - f2) / h
    det = j11 * j22 - j12 * j21
    if det == 0.0:
        return 0.0, 0.0
    return (f1 * j22 - f2 * j12) / det, (j11 * f2 - j21 * f1) / det


NEWTON_STEPS = 8  # from the linear model's solution: converged to rounding in 3 to 4
# The steady turn's iterates stay within this wheel angle (rad): where the turn needs more than
# the steering's 0.7 rad, the linear model's first guess can pass pi/2, where tan(delta) in the
# differential's moment flips sign. A turn beyond it does not converge (its delta is returned
# at the bound): no car steers that far.
D_NEWTON_MAX_RAD = 1.2
D_NEWTON_STEP_RAD = 0.2  # and move at most this far per step


@MPC_KERNELS.kernel("Tuple((f8, f8))(f8, f8, f8, f8, f8[::1])")
def steady_turn(kappa, v, thf, thr, P):
    """(delta, v_y) of the model's steady turn on curvature ``kappa`` (1/m) at ``v`` (m/s):
    dv_y/dt = dr/dt = 0 with r = v kappa (Newton from the linear solution)."""
    vx = max(v, P[VMIN])
    vc = min(max(vx, P[VLO]), P[VHI])
    r = vx * kappa
    cf, cr = _poly(P, CF, vc), _poly(P, CR, vc)
    k_us = P[M] / P[L_] * (P[LR] / (thf * cf) - P[LF] / (thr * cr))
    dm = D_NEWTON_MAX_RAD
    d = min(max(math.atan(P[L_] * kappa) + k_us * vx * vx * kappa, -dm), dm)
    vy = P[LR] * r
    h = 1e-7
    for _ in range(NEWTON_STEPS):
        f1, f2 = _lateral(vy, r, vx, d, thf, thr, P)
        a1, a2 = _lateral(vy, r, vx, d + h, thf, thr, P)
        b1, b2 = _lateral(vy + h, r, vx, d, thf, thr, P)
        dd, dv = _newton2(f1, f2, a1, a2, b1, b2, h)
        d = min(max(d - min(max(dd, -D_NEWTON_STEP_RAD), D_NEWTON_STEP_RAD), -dm), dm)
        vy -= dv
    return d, vy


@MPC_KERNELS.kernel("Tuple((f8, f8))(f8, f8, f8, f8, f8[::1])")
def steady_yaw(d, v, thf, thr, P):
    """(r, v_y) of the model's steady state at wheel angle ``d`` (rad) and ``v`` (m/s): the
    turn a held steering settles into (Newton from the kinematic yaw rate)."""
    vx = max(v, P[VMIN])
    r = vx * math.tan(d) / P[L_]
    vy = P[LR] * r
    h = 1e-7
    for _ in range(NEWTON_STEPS):
        f1, f2 = _lateral(vy, r, vx, d, thf, thr, P)
        a1, a2 = _lateral(vy, r + h, vx, d, thf, thr, P)
        b1, b2 = _lateral(vy + h, r, vx, d, thf, thr, P)
        dr, dv = _newton2(f1, f2, a1, a2, b1, b2, h)
        r -= dr
        vy -= dv
    return r, vy


@MPC_KERNELS.kernel("f8(f8, f8, f8, f8[::1])")
def course_lag(v, thf, thr, P):
    """How far (s) the rear axle's course lags the steering when the steering ramps: the
    first moment -G'(0)/G(0) of the linearised model's transfer G(s) from the wheel angle to the
    course's rate (r + d/dt (v_y - l_r r)/v) at ``v``, clipped to the identified range. It is
    what the kinematic model (which turns the moment delta does) leaves out."""
    vc = min(max(v, P[VLO]), P[VHI])
    cf, cr = thf * _poly(P, CF, vc), thr * _poly(P, CR, vc)
    g = 2.0 * thr * _poly(P, CS, vc) * P[TR2]
    m, iz, lf, lr, L = P[M], P[IZ], P[LF], P[LR], P[L_]
    a11, a12 = -(cf + cr) / (m * vc), (-cf * lf + cr * lr) / (m * vc) - vc
    a21, a22 = (-lf * cf + lr * cr) / (iz * vc), (-lf * lf * cf - lr * lr * cr - g) / (iz * vc)
    b1, b2 = cf / m, (lf * cf + g / L) / iz
    # The course's rate: r + (dv_y/dt - l_r dr/dt) / v = C x + D delta.
    e1, e2 = 1.0 / vc, -lr / vc
    c1, c2 = e1 * a11 + e2 * a21, 1.0 + e1 * a12 + e2 * a22
    dd = e1 * b1 + e2 * b2
    det = a11 * a22 - a12 * a21
    # A^-1 B, then A^-1 (A^-1 B)
    x1, x2 = (a22 * b1 - a12 * b2) / det, (-a21 * b1 + a11 * b2) / det
    y1, y2 = (a22 * x1 - a12 * x2) / det, (-a21 * x1 + a11 * x2) / det
    g0 = -(c1 * x1 + c2 * x2) + dd
    return (c1 * y1 + c2 * y2) / g0


__all__ = ["N_PARAMS", "V_DYNAMIC_MIN_MPS", "course_lag", "one_period", "pack", "predict",
           "steady_turn", "steady_yaw"]
