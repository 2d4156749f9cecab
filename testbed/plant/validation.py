"""Plant validation: open-loop experiments on the MuJoCo plant and independent reference models.

The reference models are written here from the equations alone, sharing no code with the plant:
- the kinematic single-track model (the paper's eq. 2);
- the SAV dynamic bicycle of VEHICLE.md, with the identified speed-scheduled linear tyres.

Both are integrated with scipy. ``tests/test_plant.py`` asserts the agreement and
``scripts/validate_plant.py`` draws it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from mpc.vehicle import SAV, VehicleParams
from testbed.plant.car import Plant, VehicleState


@dataclass(frozen=True)
class Trace:
    """Plant states once per control period, as arrays (units as in VehicleState)."""

    t: NDArray
    x: NDArray
    y: NDArray
    psi: NDArray
    v: NDArray
    delta: NDArray
    r: NDArray
    v_y: NDArray
    v_x_cog: NDArray
    wheel_speed: NDArray  # (n, 4): fl, fr, rl, rr

    @classmethod
    def of(cls, states: list[VehicleState]) -> Trace:
        cols = [
            np.array([getattr(s, f) for s in states])
            for f in ("t_s", "x_m", "y_m", "psi_rad", "v_mps", "delta_rad",
                      "yaw_rate_radps", "v_y_mps", "v_x_cog_mps")
        ]
        return cls(*cols, np.array([s.wheel_speed_radps for s in states]))


def run_openloop(
    plant: Plant, commands: NDArray, v0: float = 0.0, x0: float = 0.0, y0: float = 0.0,
    psi0: float = 0.0,
) -> Trace:
    """Reset at (x0, y0, psi0, v0) and hold each row (a, w_delta) for one control period."""
    states = [plant.reset(x0, y0, psi0, v0)]
    for a, w in commands:
        states.append(plant.step(float(a), float(w)))
    return Trace.of(states)


def kinematic_model(
    t: NDArray, commands: NDArray, x0: NDArray, wheelbase: float, dt: float
) -> NDArray:
    """Eq. (2), x = (x, y, psi, v, delta), with (a, w_delta) held per period; states at t."""

    def f(tt, s):
        k = min(int(tt / dt), len(commands) - 1)
        a, w = commands[k]
        return [s[3] * np.cos(s[2]), s[3] * np.sin(s[2]), s[3] / wheelbase * np.tan(s[4]), a, w]

    sol = solve_ivp(f, (t[0], t[-1]), x0, t_eval=t, max_step=dt / 4, rtol=1e-9, atol=1e-11)
    return sol.y.T


def bicycle_model(
    t: NDArray,
    delta: Callable[[float], float],
    v_x: Callable[[float], float],
    rear_spin: Callable[[float], tuple[float, float]] | None = None,
    p: VehicleParams = SAV,
) -> tuple[NDArray, NDArray]:
    """Lateral velocity and yaw rate of the SAV's dynamic bicycle (VEHICLE.md), from rest.

    alpha_f = delta - atan2(v_y + l_f r, v_x), alpha_r = -atan2(v_y - l_r r, v_x),
    F_yf = C_f(v_x) alpha_f, F_yr = C_r(v_x) alpha_r,
    m dv_y/dt = F_yr + F_yf cos(delta) - m r v_x,
    I_z dr/dt = l_f F_yf cos(delta) - l_r F_yr + t_r (F_x,rr - F_x,rl),
    with F_x = C_s(v_x) sigma per rear wheel, sigma = omega R / v_w - 1, where v_w = v_x -/+ r t_r
    is the wheel's own forward speed and omega its spin, from ``rear_spin(t)`` (left, right).
    The speed v_x(t) is prescribed (the drive holds it), so the longitudinal equation is left
    out. Without ``rear_spin`` the differential yaw moment is left out too.
    """
    half = 0.5 * p.track_m
    r_w = p.wheel_radius_m

    def f(tt, s):
        vy, r = s
        vx, d = v_x(tt), delta(tt)
        cf, cr = p.cornering_stiffness(vx)
        a_f = d - np.arctan2(vy + p.l_f_m * r, vx)
        a_r = -np.arctan2(vy - p.l_r_m * r, vx)
        fyf, fyr = cf * a_f, cr * a_r
        m_diff = 0.0
        if rear_spin is not None:
            wl, wr = rear_spin(tt)
            cs = float(np.polyval(p.c_slip, np.clip(vx, *p.v_identified_mps)))
            fxl = cs * (wl * r_w / (vx - r * half) - 1.0)
            fxr = cs * (wr * r_w / (vx + r * half) - 1.0)
            m_diff = half * (fxr - fxl)
        return [
            (fyr + fyf * np.cos(d)) / p.mass_kg - r * vx,
            (p.l_f_m * fyf * np.cos(d) - p.l_r_m * fyr + m_diff) / p.yaw_inertia_kgm2,
        ]

    sol = solve_ivp(f, (t[0], t[-1]), [0.0, 0.0], t_eval=t, max_step=0.005, rtol=1e-8,
                    atol=1e-10)
    return sol.y[0], sol.y[1]


@dataclass(frozen=True)
class StepResponse:
    """A steering step at constant speed on the plant, against the dynamic bicycle."""

    speed_mps: float
    trace: Trace
    r_model: NDArray
    v_y_model: NDArray
    settle_from_s: float  # compare from here: after the servo delay and the rise


def steering_step(
    speed_mps: float, delta_rad: float = 0.1, duration_s: float = 4.0, preset: str = "sav"
) -> StepResponse:
    """Hold speed, command a steering step of ``delta_rad`` (one period at delta/0.1 s)."""
    plant = Plant(preset)
    n = round(duration_s / plant.control_period_s)
    cmds = np.zeros((n, 2))
    cmds[0, 1] = delta_rad / plant.control_period_s
    trace = run_openloop(plant, cmds, v0=speed_mps)
    # The bicycle sees the plant's own measured steering angle, speed and rear wheel spins
    # (linear in between samples), as a model fitted to logged data would.
    ws = trace.wheel_speed
    vy_m, r_m = bicycle_model(
        trace.t,
        lambda tt: float(np.interp(tt, trace.t, trace.delta)),
        lambda tt: float(np.interp(tt, trace.t, trace.v_x_cog)),
        lambda tt: (float(np.interp(tt, trace.t, ws[:, 2])),
                    float(np.interp(tt, trace.t, ws[:, 3]))),
    )
    delay = float(plant.model.numeric("servo_delay_s").data[0])
    return StepResponse(speed_mps, trace, r_m, vy_m, settle_from_s=delay + 1.0)
