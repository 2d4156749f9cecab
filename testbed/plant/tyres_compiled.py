"""The tyre forces of :mod:`testbed.plant.tyres`, compiled (numba), for the `sav` plant's hot path.

The code of the tyre model of :mod:`testbed.plant.tyres` (its plain Python twin is the tests'
oracle, tests/oracles/plant.py, which tests/test_plant.py compares this with), for the four
wheels at once, reading MuJoCo's arrays in place and writing ``xfrc_applied``. It is
an :mod:`mpc.kernels` kernel (compiled ahead of time into an extension module kept in the
user's cache) and loaded when a plant is built, so that no compilation ever
happens inside the control loop.

Measured (scripts/plant_speed.py): see BENCHMARKS.md; the forces agree with the reference to
round-off (1e-12 N relative, tests/test_plant.py).
"""

from __future__ import annotations

import math

from testbed.plant.kernels import PLANT_KERNELS


@PLANT_KERNELS.kernel()
def _poly(c0: float, c1: float, c2: float, v: float) -> float:
    return (c0 * v + c1) * v + c2


@PLANT_KERNELS.kernel(
    "none(f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], i8, i8[::1], i8[::1], "
    "f8[:, ::1], f8[::1], f8[::1], f8[:, ::1])")
def apply_tyres(qv, xpos, xmat, xipos, f_z, chassis, bodies, spins, poly, lims, patch, out):
    """Write the four wheels' tyre forces into ``out`` (xfrc_applied, rows ``bodies``).

    ``poly``: (3, 3) front, rear and slip polynomials; ``lims``: v_lo, v_hi, v_blend, mu *
    friction scale, stiffness scale, wheel radius; ``patch``: cx, cy, tx, ty, half width,
    scale (half width < 0: no patch). Units and formulas: testbed.plant.tyres.
    """
    v_lo, v_hi, v_blend, mu, scale, rad = lims[0], lims[1], lims[2], lims[3], lims[4], lims[5]
    c = chassis
    wx, wy, wz = qv[3], qv[4], qv[5]  # free joint: angular velocity in the body frame
    ox = xmat[c, 0] * wx + xmat[c, 1] * wy + xmat[c, 2] * wz
    oy = xmat[c, 3] * wx + xmat[c, 4] * wy + xmat[c, 5] * wz
    oz = xmat[c, 6] * wx + xmat[c, 7] * wy + xmat[c, 8] * wz
    cx, cy, cz = xpos[c, 0], xpos[c, 1], xpos[c, 2]
    for k in range(4):
        b = bodies[k]
        px, py, pz = xpos[b, 0], xpos[b, 1], xpos[b, 2]
        rx, ry, rz = px - cx, py - cy, pz - cz
        vx = qv[0] + oy * rz - oz * ry
        vy = qv[1] + oz * rx - ox * rz
        fz = f_z[k]
        if patch[4] >= 0.0 and abs((px - patch[0]) * patch[2] + (py - patch[1]) * patch[3]) \
                < patch[4]:
            fz *= patch[5]
        ax, ay = xmat[b, 1], xmat[b, 4]
        n = math.hypot(ax, ay)
        fwx = 0.0
        fwy = 0.0
        if n >= 1e-9 and fz > 0.0:
            fx, fy = ay / n, -ax / n
            v_long = vx * fx + vy * fy
            v_lat = -vx * fy + vy * fx
            speed = abs(v_long)
            v_den = max(speed, v_blend)
            v_s = min(max(speed, v_lo), v_hi)
            row = 0 if k < 2 else 1
            c_axle = _poly(poly[row, 0], poly[row, 1], poly[row, 2], v_s)
            f_lat = 0.5 * scale * c_axle * -math.atan2(v_lat, v_den)
            f_long = (scale * _poly(poly[2, 0], poly[2, 1], poly[2, 2], v_s)
                      * (qv[spins[k]] * rad - v_long) / v_den)
            f_max = mu * fz
            norm = math.hypot(f_lat, f_long)
            if norm > f_max:
                f_lat *= f_max / norm
                f_long *= f_max / norm
            fwx = f_long * fx - f_lat * fy
            fwy = f_long * fy + f_lat * fx
        # Torque of the force at the contact patch (R below the centre) about the CoM.
        tx, ty, tz = px - xipos[b, 0], py - xipos[b, 1], pz - rad - xipos[b, 2]
        out[b, 0] = fwx
        out[b, 1] = fwy
        out[b, 2] = 0.0
        out[b, 3] = -tz * fwy
        out[b, 4] = tz * fwx
        out[b, 5] = tx * fwy - ty * fwx



__all__ = ["apply_tyres"]
