"""Identified parameters of the GIPSA-lab scaled autonomous vehicle (SAV, 1:15).

Every figure comes from ``shared/VEHICLE.md`` (read from the public SAV simulator of
CHRONOS-MPC, MIT licence); the ones marked *assumed* are not given there. SI units throughout,
angles in radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class VehicleParams:
    """Geometry, mass and tyre model of the SAV (VEHICLE.md, "Geometry and mass", "Tyres")."""

    wheelbase_m: float = 0.174
    l_f_m: float = 0.0691  # CoG to front axle
    l_r_m: float = 0.1049  # CoG to rear axle
    track_m: float = 0.087
    mass_kg: float = 1.1934
    yaw_inertia_kgm2: float = 0.005718
    wheel_radius_m: float = 0.03182
    cog_height_m: float = 0.03  # assumed
    mu: float = 1.0
    # Axle cornering stiffness polynomials C(v) = c2 v^2 + c1 v + c0 in N/rad, v in m/s.
    c_front: tuple[float, float, float] = (-0.49419, 6.31218, -1.99372)
    c_rear: tuple[float, float, float] = (2.73754, 9.21180, -3.19282)
    # Longitudinal slip stiffness per rear wheel, N.
    c_slip: tuple[float, float, float] = (0.011206, 4.21318, -0.72273)
    # Speed range over which the stiffness polynomials were identified.
    v_identified_mps: tuple[float, float] = (0.5, 2.0)

    def cornering_stiffness(self, v_mps: ArrayLike) -> tuple[NDArray, NDArray]:
        """Front and rear axle cornering stiffness (N/rad) at speed ``v_mps``.

        The polynomials are evaluated with v clipped to the identified range: outside it they
        are extrapolations (they turn negative below about 0.33 m/s).
        """
        v = np.clip(np.asarray(v_mps, dtype=float), *self.v_identified_mps)
        cf = np.polyval(self.c_front, v)
        cr = np.polyval(self.c_rear, v)
        return cf, cr

    def stiffness_at(self, v_mps: float) -> tuple[float, float]:
        """:meth:`cornering_stiffness` for one speed, in plain floats: the same clip and the
        same Horner evaluation as ``np.polyval``, so the same values to the last bit, without
        numpy's per-call overhead (the control step calls it)."""
        v = min(max(v_mps, self.v_identified_mps[0]), self.v_identified_mps[1])
        (a, b, c), (d, e, f) = self.c_front, self.c_rear
        return (a * v + b) * v + c, (d * v + e) * v + f

    def understeer_gradient_at(self, v_mps: float) -> float:
        """:meth:`understeer_gradient` for one speed, in plain floats (same values)."""
        cf, cr = self.stiffness_at(v_mps)
        return self.mass_kg / self.wheelbase_m * (self.l_r_m / cf - self.l_f_m / cr)

    def understeer_gradient(self, v_mps: ArrayLike) -> NDArray:
        """Understeer gradient K_us(v) = m/L (l_r/C_f - l_f/C_r), rad/(m/s^2).

        Steady-state cornering of the linear single-track model needs the steering angle
        delta = L kappa + K_us a_y; the SAV has K_us ~ 0.13 rad/(m/s^2) at 1 m/s.
        """
        cf, cr = self.cornering_stiffness(v_mps)
        return self.mass_kg / self.wheelbase_m * (self.l_r_m / cf - self.l_f_m / cr)

    def steady_state_steering(self, kappa_1pm: ArrayLike, v_mps: ArrayLike) -> NDArray:
        """Steering angle (rad) the identified car needs to hold curvature ``kappa`` at ``v``.

        Kinematic part atan(L kappa) (eq. 2 in steady state) plus the understeer K_us v^2 kappa.
        """
        kappa = np.asarray(kappa_1pm, dtype=float)
        v = np.asarray(v_mps, dtype=float)
        return np.arctan(self.wheelbase_m * kappa) + self.understeer_gradient(v) * v**2 * kappa

    def rear_slip_angle(self, kappa_1pm: ArrayLike, v_mps: ArrayLike) -> NDArray:
        """Steady-state slip angle (rad) of the rear axle holding curvature ``kappa`` at ``v``.

        The rear tyres carry F_yr = m v^2 kappa l_f / L, so they slip at alpha_r = F_yr / C_r(v).
        The rear axle then travels at psi - alpha_r: with e_y held at zero, the body heading
        stays alpha_r off the path tangent. No controller removes that heading error; the
        kinematic model (eq. 2) has alpha_r = 0.
        """
        kappa = np.asarray(kappa_1pm, dtype=float)
        v = np.asarray(v_mps, dtype=float)
        _, cr = self.cornering_stiffness(v)
        return self.mass_kg * v**2 * kappa * self.l_f_m / (self.wheelbase_m * cr)


@dataclass(frozen=True)
class ActuatorLimits:
    """Limits of the real car's actuators and of the range it is used in (VEHICLE.md, "Actuators").

    ``delta_max_rad`` is the steering angle limit; ``w_delta_max_radps`` the steering rate
    (assumed 3 rad/s); ``a_max_mps2`` the acceleration bound of the identification grids;
    ``v_min_mps``/``v_max_mps`` the identified speed range; ``a_lat_max_mps2`` a lateral
    acceleration bound (assumed: the real car runs its 0.4 m radius corners at 1.25 m/s, about
    4 m/s^2). ``headroom`` is the fraction of the steering angle, steering rate and acceleration
    limits a reference may use, leaving the rest for feedback.
    """

    delta_max_rad: float = 0.7
    w_delta_max_radps: float = 3.0
    a_max_mps2: float = 1.0
    v_min_mps: float = 0.5
    v_max_mps: float = 2.0
    a_lat_max_mps2: float = 4.0
    headroom: float = 0.85


@dataclass(frozen=True)
class ActuatorModel:
    """What the controllers' compensation (mpc.compensation.compensator) knows of the actuators'
    dynamics (VEHICLE.md, "Actuators"; the plant's own figures are in the MJCF, and
    tests/test_plant.py pins these to them).

    - ``steer_delay_s``: the steering servo's input delay (MJCF ``servo_delay_s``);
    - ``servo_wn_radps``, ``servo_zeta``: the servo's second-order model (VEHICLE.md, MJCF
      ``servo_wn_radps``, ``servo_zeta``);
    - ``servo_tau_s``: the servo's lag as one time constant: the slow pole of its second-order
      response, 1 / (w_n (zeta - sqrt(zeta^2 - 1))) = 0.0647 s for the MJCF's w_n = 49.06
      rad/s and zeta = 1.744, rounded to 65 ms;
    - ``drive_delay_s``: the drive's input delay (MJCF ``drive_delay_s``);
    - ``drive_tau_s``: the ESC speed loop's lag as one time constant, fitted to open-loop
      acceleration steps on the `sav` plant (scripts/tuning_scan.py --actuators; the MJCF has
      the loop's gains, not this figure).
    """

    steer_delay_s: float = 0.184
    servo_wn_radps: float = 49.06
    servo_zeta: float = 1.744
    servo_tau_s: float = 0.065
    drive_delay_s: float = 0.134
    drive_tau_s: float = 0.19

    @property
    def servo_ramp_lag_s(self) -> float:
        """How far the servo's output trails a ramping set point once settled: 2 zeta / w_n
        (0.0711 s), the first moment of its second-order response."""
        return 2.0 * self.servo_zeta / self.servo_wn_radps

    @property
    def steer_lag_s(self) -> float:
        """From a steering command to the wheel, for a ramp: the input delay and the servo's
        ramp lag (0.255 s), the actuators' part of the compensator's horizon."""
        return self.steer_delay_s + self.servo_ramp_lag_s


SAV = VehicleParams()
SAV_LIMITS = ActuatorLimits()
SAV_ACTUATORS = ActuatorModel()
