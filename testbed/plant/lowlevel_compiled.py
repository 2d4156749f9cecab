"""The plant's low level between two MuJoCo half-steps, compiled (numba): servo, Ackermann, ESC.

The code of :class:`testbed.plant.lowlevel.SteeringServo`,
:func:`~testbed.plant.lowlevel.ackermann` and :class:`~testbed.plant.lowlevel.DriveESC` at every
physics step (their plain Python twin is the tests' oracle, tests/oracles/plant.py), advancing
*their* state arrays in place (``x`` and the delay lines' buffers and indices), so that resets
stay the Python objects' own. Compiled as :mod:`mpc.kernels` kernels and
loaded when a plant is built: no compilation happens inside a control loop.
"""

from __future__ import annotations

import math

from testbed.plant.kernels import PLANT_KERNELS


@PLANT_KERNELS.kernel()
def _push(buf, index, n, value):
    if n == 0:
        return value
    i = index[0]
    out = buf[i]
    buf[i] = value
    index[0] = (i + 1) % n
    return out


@PLANT_KERNELS.kernel(
    "f8(f8, f8, f8, f8, f8[::1], f8[::1], i8[::1], f8[::1], f8[::1], f8[::1], i8[::1], f8[::1], "
    "f8[::1], f8[::1], i8[::1])")
def lowlevel_step(a_cmd, w_cmd, omega_l, omega_r, sx, sbuf, sidx, sp, dx, dbuf, didx, dp,
                  geom, ctrl, act):
    """One physics step of the low level; writes the steering angles, their rates and the
    drive torques into ``ctrl`` at ``act`` (left, right angle; left, right rate; left, right
    torque). ``sp``/``dp``: SteeringServo/DriveESC.kernel_params(); ``geom``: wheelbase, track,
    dt. Returns the bicycle steering angle (rad)."""
    # --- steering servo (SteeringServo.step)
    w_max, d_max, dt = sp[0], sp[1], sp[9]
    w = min(max(w_cmd, -w_max), w_max)
    setpoint = min(max(sx[0] + w * dt, -d_max), d_max)
    sx[0] = setpoint
    u = _push(sbuf, sidx, int(sp[10]), setpoint)
    delta, rate = sx[1], sx[2]
    if sp[8] == 0.0:
        sx[2] = (u - delta) / dt
        sx[1] = u
        d_new = u
    else:
        d_new = sp[2] * delta + sp[3] * rate + sp[6] * u
        r_new = sp[4] * delta + sp[5] * rate + sp[7] * u
        step_max = w_max * dt
        d_new = min(max(d_new, delta - step_max), delta + step_max)
        r_new = min(max(r_new, -w_max), w_max)
        if abs(d_new) >= d_max:
            d_new = math.copysign(d_max, d_new)
            r_new = 0.0
        sx[1] = d_new
        sx[2] = r_new
    # --- Ackermann and the steering actuators (Plant._substep)
    wheelbase, track, pdt = geom[0], geom[1], geom[2]
    t = math.tan(d_new)
    h = 0.5 * track * t
    dl = math.atan2(wheelbase * t, wheelbase - h)
    dr = math.atan2(wheelbase * t, wheelbase + h)
    ctrl[act[2]] = (dl - ctrl[act[0]]) / pdt
    ctrl[act[3]] = (dr - ctrl[act[1]]) / pdt
    ctrl[act[0]] = dl
    ctrl[act[1]] = dr
    # --- drive (DriveESC.step)
    a_max, v_top, L, tr, rad = dp[0], dp[1], dp[2], dp[3], dp[4]
    ff, kp, ki, supply, gk, r_ohm, ddt = dp[5], dp[6], dp[7], dp[8], dp[9], dp[10], dp[11]
    a = min(max(a_cmd, -a_max), a_max)
    vset = min(max(dx[0] + a * ddt, 0.0), v_top)
    dx[0] = vset
    v_sp = _push(dbuf, didx, int(dp[12]), vset)
    k = math.tan(d_new) / L
    half = 0.5 * tr * k
    w0 = v_sp / rad
    limited = False
    for j in range(2):
        w_sp = w0 * (1.0 - half) if j == 0 else w0 * (1.0 + half)
        om = omega_l if j == 0 else omega_r
        err = w_sp - om
        v_unsat = ff * w_sp + kp * err + dx[1 + j]
        volt = min(max(v_unsat, -supply), supply)
        if volt == v_unsat:
            dx[1 + j] += ki * err * ddt
        else:
            limited = True
        if om <= 0.0:
            volt = max(volt, gk * om)
        ctrl[act[4 + j]] = gk * (volt - gk * om) / r_ohm
    if limited:  # the time a motor spent at the supply voltage (DriveESC.x[3])
        dx[3] += ddt
    return d_new



__all__ = ["lowlevel_step"]
