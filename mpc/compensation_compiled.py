"""The compensator's prediction compiled (numba): its RK4 loop, the servo's input and the
drive model's speed on RK4's grid (``mpc.compensation``; the readable Python there is the
reference that tests/test_compensation.py compares these with, to 1e-12).

- :func:`rk4` is ``DelayUndersteerCompensator._predict``'s RK4 loop on its 7 states (x, y,
  psi, v, v_y, r, delta), with the speed given at every stage;
- :func:`ramp_inputs` is ``_ramp_input`` at each grid time (the set point the servo receives,
  ramping at the rate sent over each period, clipped to the angle limit);
- :func:`drive_run` is ``DriveModel._run`` (the lag's exact response to an input linear over
  each 5 ms step) and :func:`drive_speeds` ``DriveModel.predict`` read at the grid times.

Compiled as :mod:`mpc.native` kernels
and loaded when the compensator is built.
"""

from __future__ import annotations

import math

import numpy as np

from mpc.native import MPC_KERNELS


@MPC_KERNELS.kernel()
def _rhs(u, p, vx, vy_, rr, dd, tau_s, dynamic, L, lf, lr, m, iz, v_lo, v_hi, fa, fb, fc, ra,
         rb, rc, vmin):
    """DelayUndersteerCompensator._predict's f (its docstring), with acc = 0."""
    dd_dot = (u - dd) / tau_s if tau_s > 0.0 else 0.0
    c, sn = math.cos(p), math.sin(p)
    if not dynamic:
        rr = vx * math.tan(dd) / L
        return vx * c, vx * sn, rr, 0.0, 0.0, 0.0, dd_dot
    vxc = max(vx, vmin)
    vc = min(max(vxc, v_lo), v_hi)
    fyf = ((fa * vc + fb) * vc + fc) * (dd - math.atan2(vy_ + lf * rr, vxc))
    fyr = -((ra * vc + rb) * vc + rc) * math.atan2(vy_ - lr * rr, vxc)
    vry = vy_ - lr * rr
    cd = math.cos(dd)
    return (vx * c - vry * sn, vx * sn + vry * c, rr, 0.0, (fyr + fyf * cd) / m - rr * vx,
            (lf * fyf * cd - lr * fyr) / iz, dd_dot)


@MPC_KERNELS.kernel(
    "f8[::1](f8[::1], f8[::1], f8[::1], i8, f8, f8, b1, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, "
    "f8, f8, f8, f8)")
def rk4(s, us, vs, n, h, tau_s, dynamic, L, lf, lr, m, iz, v_lo, v_hi, fa, fb, fc, ra, rb, rc,
        vmin):
    """The RK4 loop of DelayUndersteerCompensator._predict (the readable reference beside it),
    on its 7 states (x, y, psi, v, v_y, r, delta)."""
    s = s.copy()
    hh = 0.5 * h
    for j in range(n):
        i = 2 * j
        p0, y0, r0, d0 = s[2], s[4], s[5], s[6]
        k1 = _rhs(us[i], p0, vs[i], y0, r0, d0, tau_s, dynamic, L, lf, lr, m, iz, v_lo, v_hi,
                  fa, fb, fc, ra, rb, rc, vmin)
        k2 = _rhs(us[i + 1], p0 + hh * k1[2], vs[i + 1], y0 + hh * k1[4], r0 + hh * k1[5],
                  d0 + hh * k1[6], tau_s, dynamic, L, lf, lr, m, iz, v_lo, v_hi, fa, fb, fc,
                  ra, rb, rc, vmin)
        k3 = _rhs(us[i + 1], p0 + hh * k2[2], vs[i + 1], y0 + hh * k2[4], r0 + hh * k2[5],
                  d0 + hh * k2[6], tau_s, dynamic, L, lf, lr, m, iz, v_lo, v_hi, fa, fb, fc,
                  ra, rb, rc, vmin)
        k4 = _rhs(us[i + 2], p0 + h * k3[2], vs[i + 2], y0 + h * k3[4], r0 + h * k3[5],
                  d0 + h * k3[6], tau_s, dynamic, L, lf, lr, m, iz, v_lo, v_hi, fa, fb, fc,
                  ra, rb, rc, vmin)
        for q in range(7):
            s[q] = s[q] + h / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])
        s[3] = vs[i + 2]
        if tau_s <= 0.0:  # no servo lag: the wheel is at its input
            s[6] = us[i + 2]
    return s


@MPC_KERNELS.kernel()
def _ramp(sent, tq, ts, lo, hi, default):
    """``mpc.compensation._ramp_input`` on rows (time sent, value then, rate), oldest first."""
    for k in range(sent.shape[0] - 1, -1, -1):
        tk = sent[k, 0]
        if tq >= tk - 1e-12:
            return min(max(sent[k, 1] + sent[k, 2] * min(tq - tk, ts), lo), hi)
    if sent.shape[0]:
        return sent[0, 1]
    return default


@MPC_KERNELS.kernel("none(f8, f8, i8, f8[:, ::1], f8, f8, f8, f8, f8, f8[::1])")
def ramp_inputs(t0, h, n_grid, sent, delay, ts, lo, hi, default, out):
    """The servo's input at t0 + 0.5 h i, i = 0..n_grid-1: the set point sent ``delay``
    before, into ``out``."""
    for i in range(n_grid):
        out[i] = _ramp(sent, t0 + 0.5 * h * i - delay, ts, lo, hi, default)


@MPC_KERNELS.kernel()
def _drive_input(sent, tau, delay, ts):
    """``DriveModel._input``: the set point the wheels' loop receives at ``tau`` (>= 0)."""
    v = _ramp(sent, tau - delay, ts, -np.inf, np.inf, 0.0)
    return max(v, 0.0) if tau - delay >= sent[0, 0] - 1e-12 else v


@MPC_KERNELS.kernel("Tuple((f8, i8))(f8, f8, f8, f8[:, ::1], f8, f8, f8, f8, f8[::1], f8[::1])")
def drive_run(y, t0, t1, sent, delay, ts, tau, h, out_t, out_y):
    """``DriveModel._run``: the lag's output from y at t0 to t1, each step's (time, speed)
    into out_t, out_y after the start (when they are long enough). Returns (y, count)."""
    decay_h = math.exp(-h / tau)
    t, u0 = t0, _drive_input(sent, t0, delay, ts)
    k = 0
    while t < t1 - 1e-12:
        dt = min(h, t1 - t)
        u1 = _drive_input(sent, t + dt, delay, ts)
        r = (u1 - u0) / dt
        decay = decay_h if dt == h else math.exp(-dt / tau)
        y = u1 - r * tau + (y - u0 + r * tau) * decay
        t, u0 = t + dt, u1
        if k < out_t.shape[0]:
            out_t[k] = t
            out_y[k] = y
        k += 1
    return y, k


@MPC_KERNELS.kernel("none(f8, f8, f8, f8[:, ::1], f8, f8, f8, f8, f8, f8, f8, i8, f8[::1])")
def drive_speeds(y, t0, horizon, sent, delay, ts, tau, h, d_hat, g0, gh, n_grid, out):
    """``DriveModel.predict``'s speeds (linear between its steps) at the grid times g0 + 0.5
    gh i, plus ``d_hat``, into ``out``."""
    m = math.ceil(horizon / h) + 2
    times = np.empty(m + 1)
    speeds = np.empty(m + 1)
    times[0], speeds[0] = t0, y
    _, k = drive_run(y, t0, t0 + horizon, sent, delay, ts, tau, h, times[1:], speeds[1:])
    npts = k + 1
    for i in range(n_grid):
        g = g0 + 0.5 * gh * i
        if npts < 2:
            out[i] = speeds[0] + d_hat
            continue
        # bisect_right(times, g) - 1, clipped to [0, npts - 2]
        lo_i, hi_i = 0, npts
        while lo_i < hi_i:
            mid = (lo_i + hi_i) // 2
            if g < times[mid]:
                hi_i = mid
            else:
                lo_i = mid + 1
        j = min(max(lo_i - 1, 0), npts - 2)
        f = (g - times[j]) / (times[j + 1] - times[j])
        out[i] = speeds[j] + min(max(f, 0.0), 1.0) * (speeds[j + 1] - speeds[j]) + d_hat


@MPC_KERNELS.kernel("b1(f8[::1], f8, f8[:, ::1], f8[::1], f8, f8)")
def delay_update(sp, new, w, err, forget, delta_meas):
    """DelayEstimator.update's arithmetic: ``new`` pushed into the set points ``sp`` (newest
    first, the oldest dropped), each candidate's model angle ``w[k] . sp``, its squared error
    to ``delta_meas`` added to ``err`` after forgetting; True if the set point moved."""
    n = sp.shape[0]
    for i in range(n - 1, 0, -1):
        sp[i] = sp[i - 1]
    sp[0] = new
    for k in range(w.shape[0]):
        acc = 0.0
        for j in range(n):
            acc += w[k, j] * sp[j]
        e = delta_meas - acc
        err[k] = err[k] * forget + e * e
    return abs(sp[0] - sp[1]) > 1e-6



__all__ = ["delay_update", "drive_run", "drive_speeds", "ramp_inputs", "rk4"]
