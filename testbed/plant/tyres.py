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

The forces are computed by the compiled kernel :mod:`testbed.plant.tyres_compiled` (its plain
Python twin is the tests' oracle, tests/oracles/plant.py); this module holds their parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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

    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The numbers the compiled kernel needs (testbed.plant.tyres_compiled.apply_tyres):
        the three stiffness polynomials as rows, and (v_lo, v_hi, v_blend, mu friction_scale,
        stiffness_scale, R)."""
        poly = np.array([self.c_front, self.c_rear, self.c_slip], dtype=float)
        lims = np.array([*self.v_identified_mps, self.v_blend_mps,
                         self.mu * self.friction_scale, self.stiffness_scale,
                         self.wheel_radius_m])
        return poly, lims
