"""Identified tyre forces of the SAV, applied at each wheel by the ``sav`` plant preset.

Per wheel, in its own frame, with forward direction f and lateral direction l (axle x normal),
the wheel centre's velocity gives v_long = v.f and v_lat = v.l, and the spin omega with radius R:

- slip angle   alpha = -atan2(v_lat, v_den)                 (VEHICLE.md: alpha_f, alpha_r)
- slip ratio   sigma = (omega R - v_long) / v_den            (VEHICLE.md: sigma = omega R/v_x - 1)
- forces       F_lat = C_axle(v)/2 * alpha,  F_long = C_s(v) * sigma

Here v_den = max(|v_long|, v_blend). The identified formulas divide by v_x. Below v_blend they
become linear in the slip velocities, i.e. viscous: F_lat = -C/(2 v_blend) v_lat, and likewise
for the longitudinal force. That is well posed at rest, so the plant starts from rest, stops and
creeps. The stiffness polynomials C(v) are evaluated with v clipped to the identified range
0.5-2 m/s; they turn negative below about 0.3 m/s. Each axle's cornering stiffness is shared
equally by its two wheels. All four wheels use the longitudinal slip stiffness: the front wheels
roll freely, so their sigma stays near zero.

The force (F_long, F_lat) is kept inside the friction circle mu F_z. F_z is the wheel's normal
load from MuJoCo's contact, taken from the previous physics step. A wheel off the ground carries
no force.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class TyreParams:
    c_front: tuple[float, float, float]  # axle cornering stiffness polynomial, N/rad
    c_rear: tuple[float, float, float]
    c_slip: tuple[float, float, float]  # longitudinal slip stiffness per wheel, N
    v_identified_mps: tuple[float, float]
    v_blend_mps: float
    mu: float
    wheel_radius_m: float
    stiffness_scale: float = 1.0  # perturbations (issue 8) scale both stiffnesses
    friction_scale: float = 1.0


def _poly(c: tuple[float, float, float], v: float) -> float:
    return (c[0] * v + c[1]) * v + c[2]


def wheel_force(
    p: TyreParams,
    front: bool,
    vx: float,
    vy: float,
    ax: float,
    ay: float,
    omega: float,
    f_z: float,
) -> tuple[float, float]:
    """World-frame horizontal force (N) on one wheel's contact patch (module docstring).

    (vx, vy): world velocity of the wheel centre (m/s); (ax, ay): horizontal part of its spin
    axis in the world frame; omega: spin (rad/s, positive rolls forward); f_z: normal load (N).
    Plain floats: this runs four times per physics step.
    """
    # Forward direction: axle x up, on the (flat) ground plane; lateral = up x forward.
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
