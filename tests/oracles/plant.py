"""The plant's tyre forces and low level in plain Python: the oracle of
testbed.plant.tyres_compiled and testbed.plant.lowlevel_compiled.

The plant runs the compiled kernels (each physics step's tyre forces, servo and drive); these
are the same formulas in plain floats, over the same state (the servo's and drive's arrays,
their delay lines, MuJoCo's data), so that tests/test_plant.py can hold the kernels to them.
:func:`substep` is a whole physics step of :class:`testbed.plant.car.Plant` written with them.
"""

from __future__ import annotations

import math

import mujoco

from testbed.plant.car import Plant
from testbed.plant.lowlevel import DelayLine, DriveESC, SteeringServo, ackermann
from testbed.plant.tyres import TyreParams


def _poly(c: tuple[float, float, float], v: float) -> float:
    return (c[0] * v + c[1]) * v + c[2]


def wheel_force(p: TyreParams, front: bool, vx: float, vy: float, ax: float, ay: float,
                omega: float, f_z: float) -> tuple[float, float]:
    """World-frame horizontal force (N) on one wheel's contact patch (testbed.plant.tyres'
    docstring): (vx, vy) the wheel centre's velocity, (ax, ay) the horizontal part of its
    spin axis, omega its spin (rad/s), f_z its normal load (N)."""
    n = math.hypot(ax, ay)
    if n < 1e-9 or f_z <= 0.0:
        return 0.0, 0.0
    fx, fy = ay / n, -ax / n
    v_long = vx * fx + vy * fy
    v_lat = -vx * fy + vy * fx
    speed = abs(v_long)
    v_den = max(speed, p.v_blend_mps)
    lo, hi = p.v_identified_mps
    v_s = min(max(speed, lo), hi)
    c_axle = _poly(p.c_front if front else p.c_rear, v_s)
    f_lat = 0.5 * p.stiffness_scale * c_axle * -math.atan2(v_lat, v_den)
    f_long = p.stiffness_scale * _poly(p.c_slip, v_s) * (omega * p.wheel_radius_m - v_long) / v_den
    f_max = p.mu * p.friction_scale * f_z
    norm = math.hypot(f_lat, f_long)
    if norm > f_max:
        f_lat *= f_max / norm
        f_long *= f_max / norm
    return f_long * fx - f_lat * fy, f_long * fy + f_lat * fx


def apply_tyres(plant: Plant) -> None:
    """The four wheels' tyre forces at their contact patches, as xfrc_applied (with the
    plant's low-friction patch, if any)."""
    d = plant.data
    qv = d.qvel.tolist()
    xpos, xmat, xipos = d.xpos.tolist(), d.xmat.tolist(), d.xipos.tolist()
    f_z = d.sensordata[plant._touch].tolist()
    c = plant._chassis
    r = xmat[c]
    wx, wy, wz = qv[3], qv[4], qv[5]  # free joint: angular velocity in the body frame
    ox = r[0] * wx + r[1] * wy + r[2] * wz
    oy = r[3] * wx + r[4] * wy + r[5] * wz
    oz = r[6] * wx + r[7] * wy + r[8] * wz
    cx, cy, cz = xpos[c]
    out = []
    for k in range(4):
        b = int(plant._wheel_body[k])
        px, py, pz = xpos[b]
        rx, ry, rz = px - cx, py - cy, pz - cz
        vx = qv[0] + oy * rz - oz * ry
        vy = qv[1] + oz * rx - ox * rz
        m = xmat[b]
        fz = f_z[k]
        if plant._patch is not None:
            pcx, pcy, ptx, pty, hw, sc = plant._patch
            if abs((px - pcx) * ptx + (py - pcy) * pty) < hw:
                fz *= sc
        fx, fy = wheel_force(plant.tyres, k < 2, vx, vy, m[1], m[4],
                             qv[int(plant._spin_dof[k])], fz)
        ix, iy, iz = xipos[b]
        ax, ay, az = px - ix, py - iy, pz - plant.wheel_radius_m - iz
        out.append((fx, fy, 0.0, -az * fy, az * fx, ax * fy - ay * fx))
    d.xfrc_applied[plant._wheel_body] = out


def push(line: DelayLine, value: float) -> float:
    """Store ``value`` in the delay line and return the one stored ``n`` samples ago."""
    if line.n == 0:
        return value
    i = int(line.index[0])
    out = float(line.buf[i])
    line.buf[i] = value
    line.index[0] = (i + 1) % line.n
    return out


def servo_step(sv: SteeringServo, w_cmd: float) -> float:
    """One physics step of the steering servo with the commanded rate (rad/s): the set
    point, its delay, the second-order servo and its limits; returns delta (rad)."""
    p, dt, x = sv.p, sv.dt, sv.x
    w = min(max(w_cmd, -p.w_max_radps), p.w_max_radps)
    setpoint = min(max(float(x[0]) + w * dt, -p.delta_max_rad), p.delta_max_rad)
    x[0] = setpoint
    u = push(sv._delay, setpoint)
    delta, rate = float(x[1]), float(x[2])
    if not sv.dynamics:
        x[2] = (u - delta) / dt
        x[1] = u
        return u
    (a00, a01), (a10, a11) = sv._ad
    b0, b1 = sv._bd
    d_new = a00 * delta + a01 * rate + b0 * u
    r_new = a10 * delta + a11 * rate + b1 * u
    step_max = p.w_max_radps * dt
    d_new = min(max(d_new, delta - step_max), delta + step_max)
    r_new = min(max(r_new, -p.w_max_radps), p.w_max_radps)
    if abs(d_new) >= p.delta_max_rad:
        d_new = math.copysign(p.delta_max_rad, d_new)
        r_new = 0.0
    x[1], x[2] = d_new, r_new
    return d_new


def drive_step(dr: DriveESC, a_cmd: float, omega_l: float, omega_r: float, delta: float
               ) -> tuple[float, float]:
    """One physics step of the drive: the speed set point, its delay, the differential and
    the two PI wheel-speed loops on DC motors; returns the rear torques (N m)."""
    p, dt, x = dr.p, dr.dt, dr.x
    a = min(max(a_cmd, -p.a_max_mps2), p.a_max_mps2)
    setpoint = min(max(float(x[0]) + a * dt, 0.0), dr._v_top)
    x[0] = setpoint
    v_sp = push(dr._delay, setpoint)
    k = math.tan(delta) / p.wheelbase_m
    half = 0.5 * p.track_m * k
    w0 = v_sp / p.wheel_radius_m
    out = []
    limited = False
    for j, (w_sp, w) in enumerate(((w0 * (1.0 - half), omega_l), (w0 * (1.0 + half), omega_r))):
        err = w_sp - w
        v_unsat = dr._ff * w_sp + p.kp_vs * err + float(x[1 + j])
        volt = min(max(v_unsat, -p.supply_V), p.supply_V)
        if volt == v_unsat:  # anti-windup
            x[1 + j] += p.ki_v * err * dt
        else:
            limited = True
        if w <= 0.0:  # no reverse
            volt = max(volt, dr._gk * w)
        out.append(dr._gk * (volt - dr._gk * w) / p.motor_R_ohm)
    if limited:  # a motor at the supply voltage: its time (x[3])
        x[3] += dt
    return out[0], out[1]


def substep(plant: Plant) -> None:
    """One physics step of the plant with its held command, in plain Python."""
    m, d = plant.model, plant.data
    a_cmd, w_cmd = plant._cmd
    mujoco.mj_step1(m, d)
    if plant._sav:
        apply_tyres(plant)
    delta = servo_step(plant.servo, w_cmd)
    dl, dr = ackermann(delta, plant.wheelbase_m, plant.track_m)
    ctrl = d.ctrl
    sl, sr = plant._act_steer
    ctrl[plant._act_steer_rate[0]] = (dl - ctrl[sl]) / plant.dt  # rate feed-forward
    ctrl[plant._act_steer_rate[1]] = (dr - ctrl[sr]) / plant.dt
    ctrl[sl] = dl
    ctrl[sr] = dr
    spin = d.qvel[plant._spin_dof]
    tl, tr = drive_step(plant.drive, a_cmd, float(spin[2]), float(spin[3]), delta)
    ctrl[plant._act_drive[0]] = tl
    ctrl[plant._act_drive[1]] = tr
    mujoco.mj_step2(m, d)


class OraclePlant(Plant):
    """The plant with each physics step taken by :func:`substep`."""

    def _advance(self, n: int) -> None:
        for _ in range(n):
            substep(self)
