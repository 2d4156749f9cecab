"""The plant's own steady turn on a curvature, found on the plant: where a run that starts in a
curve starts.

A car placed by hand in a curve (its wheels at the linear model's steady angle, all rolling at
v, the rear axle moving along the heading) is not in a steady turn. It has no rear slip, no
split of the rear wheels' speeds, no roll, and VEHICLE.md's atan(L kappa) + K_us v^2 kappa is
the single-track model linearised for small slip angles, not the four-wheel plant: on `circle`
(1/1.5 1/m at 1 m/s) it sets 0.205 rad where the plant holds the turn with 0.194. The car then
leaves the reference in its first second whatever the controller does, and a controller that
corrects it chatters in the run's first window (docs/robustness.md).

:func:`settle` drives the plant at the speed with the steering held and finds, by the secant
method from the linear model's angle, the held angle whose settled curvature r / v is the one
asked. It keeps the plant's whole state then (MuJoCo's, the servo's and the drive's) relative
to the rear axle's pose: :meth:`testbed.plant.Plant.reset_turn` places it at a start pose with
the rear axle's course (not its heading) along the reference, as it is in the turn. It takes
two or three holds, 5-6 s of physics (measured 0.03-0.04 s of CPU), once per car, curvature and
speed in a process (:meth:`testbed.plant.Plant.steady_turn` keeps it).

In a held turn every entry of the servo's and the drive's delay lines is the held set point,
so the state does not depend on the delays: a car with more steering delay shares it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from testbed.plant.errors import PlantDiverged

# How long the first angle is held (from the placed car) and each correction after it (from
# the last turn, close by), and over how much of the end the curvature is averaged. The lateral
# mode's time constant is m v / (C_f + C_r), at most 0.3 s (1 m/s, tyres x0.6): 1.5 s brings a
# small correction within 1 % (testbed.plant.steady_map measures its map with these).
FIRST_HOLD_S, HOLD_S, AVERAGE_S = 3.0, 1.5, 0.3
SPEED_GAIN_PER_S = 2.0  # the acceleration command that holds the speed: a = k (v_set - v)
# Settled when the curvature is the one asked within this share and the speed within this one:
# 1e-3 of the circle's curvature is 0.2 mrad of steering, a tenth of the servo's resolution
# the controllers can see.
CURVATURE_TOLERANCE, SPEED_TOLERANCE = 1e-3, 2e-3
MAX_TRIES = 8
# Below this yaw rate (rad/s) a start is a straight's: the car is placed straight.
YAW_RATE_MIN_RADPS = 1e-3


@dataclass(frozen=True)
class SteadyTurn:
    """The plant's steady turn on ``kappa_1pm`` (1/m) at ``v_mps`` (m/s): its steering
    ``delta_rad`` (rad, the bicycle angle), yaw rate ``yaw_rate_radps`` and the rear axle's
    slip ``slip_rad`` (its course minus the heading). ``state``: the plant's state there (Plant
    keeps its layout private), None where the turn was not found; ``why`` then says why."""

    kappa_1pm: float
    v_mps: float
    delta_rad: float
    yaw_rate_radps: float
    slip_rad: float
    state: dict | None
    why: str = ""

    @property
    def found(self) -> bool:
        return self.state is not None

    def describe(self) -> dict:
        """The summary's ``start`` block (docs/contract.md)."""
        out = {"steady_turn": self.found, "curvature_1pm": self.kappa_1pm, "v_mps": self.v_mps}
        if self.found:
            out.update(delta_rad=self.delta_rad, yaw_rate_radps=self.yaw_rate_radps,
                       slip_rad=self.slip_rad)
        else:
            out["why"] = self.why
        return out


def _hold(plant, delta: float, hold_s: float, v: float) -> tuple[float, float, float]:
    """Ramp the steering to ``delta`` at the servo's rate and hold it for ``hold_s``, the speed
    held at ``v``: (curvature, its change over the averaging window, speed), both averaged
    over the window's end."""
    ts = plant.control_period_s
    n = round(hold_s / ts)
    avg = max(round(AVERAGE_S / ts), 2)
    w_max, a_max = plant.w_delta_max_radps, plant.a_max_mps2
    ks, vs = [], []
    st = plant.state()
    for i in range(n):
        w = min(max((delta - plant.servo.setpoint) / ts, -w_max), w_max)
        a = min(max(SPEED_GAIN_PER_S * (v - st.v_mps), -a_max), a_max)
        st = plant.step(a, w)
        if i >= n - avg:
            ks.append(st.yaw_rate_radps / max(st.v_mps, 1e-6))
            vs.append(st.v_mps)
    return float(np.mean(ks)), ks[-1] - ks[0], float(np.mean(vs))


def settle(plant, kappa_1pm: float, v_mps: float, delta0_rad: float) -> SteadyTurn:
    """Find ``plant``'s steady turn on ``kappa_1pm`` at ``v_mps`` from the angle
    ``delta0_rad`` (module docstring); the plant is left in it, at wherever the search drove.
    A turn the car cannot hold (beyond its steering, its grip or its drive) comes back with
    ``state=None`` and the reason."""
    lim = plant.delta_max_rad
    k_goal, v = float(kappa_1pm), float(v_mps)

    def failed(why: str) -> SteadyTurn:
        return SteadyTurn(k_goal, v, math.nan, math.nan, math.nan, None, why)

    d = min(max(float(delta0_rad), -lim), lim)
    plant.reset(0.0, 0.0, 0.0, v, d, yaw_rate=v * k_goal)
    tries: list[tuple[float, float]] = []
    try:
        for n in range(MAX_TRIES):
            k, drift, v_mean = _hold(plant, d, FIRST_HOLD_S if n == 0 else HOLD_S, v)
            if not math.isfinite(k) or k * k_goal <= 0.0:
                return failed(f"the car slid out of the turn at {d:.3f} rad")
            if abs(v_mean - v) > 10 * SPEED_TOLERANCE * v:
                return failed(f"the drive does not hold {v:.2f} m/s in this turn")
            tries.append((d, k))
            if (abs(k - k_goal) <= CURVATURE_TOLERANCE * abs(k_goal)
                    and abs(drift) <= CURVATURE_TOLERANCE * abs(k_goal)
                    and abs(v_mean - v) <= SPEED_TOLERANCE * v):
                st = plant.state()
                return SteadyTurn(k_goal, v, st.delta_rad, st.yaw_rate_radps,
                                  plant.rear_slip_rad(), plant.capture())
            if len(tries) == 1 or tries[-1][1] == tries[-2][1]:
                d_next = d * k_goal / k  # curvature about proportional to the angle
            else:
                (d0, k0), (d1, k1) = tries[-2], tries[-1]
                d_next = d1 + (k_goal - k1) * (d1 - d0) / (k1 - k0)
            if abs(d) >= lim and abs(d_next) >= lim:
                return failed(f"the steering's limit {lim:.2f} rad holds {abs(k):.3f} 1/m "
                              f"at {v:.2f} m/s")
            d = min(max(d_next, -lim), lim)
    except PlantDiverged as exc:
        return failed(f"the car spun while it turned ({exc})")
    return failed(f"the turn did not settle in {MAX_TRIES} tries")


def car_key(perturbation) -> tuple:
    """What of a perturbation moves the steady turns: the car, not its sensors or delays (the
    nominal car's key is empty, however it is spelt)."""
    if perturbation is None:
        return ()
    keep = ("mass", "inertia", "tyre_stiffness", "friction")
    return tuple((f.name, getattr(perturbation, f.name)) for f in fields(perturbation)
                 if f.name in keep and getattr(perturbation, f.name) != 1.0)


__all__ = ["YAW_RATE_MIN_RADPS", "SteadyTurn", "car_key", "settle"]
