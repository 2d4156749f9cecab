"""The car's low-level layer: what turns the MPC's (a, w_delta) into servo and wheel commands.

As on the real SAV (VEHICLE.md, "Actuators"), the controller sends at 10 Hz an acceleration
a (m/s^2) and a steering rate w_delta (rad/s). Between ticks, at every physics step:

- **Steering.** The set point delta_sp integrates w_delta, with the rate limit w_max and the
  angle limit delta_max. The servo receives it after an input delay of 0.184 s. The servo is
  second order (natural frequency 49.06 rad/s, damping 1.744), integrated exactly per step
  (zero-order hold), with the same rate and angle limits on its output. The bicycle angle is
  shared between the two front wheels by Ackermann geometry.
- **Drive.** The speed set point v_sp integrates a (limited to a_max, kept in [0, v_top]). The
  ESC receives it after an input delay of 0.134 s. A software differential splits it between
  the rear wheels as omega_sp = v_sp/R (1 -/+ (w/2) kappa), with kappa = tan(delta)/L. Each wheel
  has a PI speed loop with feed-forward that drives a DC motor. The wheel torque is
  tau = G K (V - K G omega) / R_a, with |V| <= V_supply. That bounds both the torque and the
  speed. There is no reverse: once a wheel stops, the ESC gives no negative current. The time
  a motor spends at the supply voltage is counted (:attr:`DriveESC.limited_s`): in a turn at
  speed the outer wheel, which the differential spins faster, gets there first, and its
  torque falls short; the differential's yaw moment goes with it (tests/test_plant.py).

The ``ideal`` preset keeps the limits but has no delays and no servo dynamics: the wheels follow
delta_sp at once.

These classes hold the parameters and the state; each physics step is computed by the compiled
kernel :mod:`testbed.plant.lowlevel_compiled` (its plain Python twin is the tests' oracle,
tests/oracles/plant.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class DelayLine:
    """A pure delay of ``n`` samples (a ring buffer); ``n = 0`` passes values through.

    The buffer and its index are numpy arrays, updated in place by the compiled low level
    (testbed.plant.lowlevel_compiled)."""

    def __init__(self, n: int, value: float = 0.0) -> None:
        self.n = int(n)
        self.buf = np.full(max(self.n, 1), float(value))
        self.index = np.zeros(1, dtype=np.int64)

    def reset(self, value: float) -> None:
        self.buf[:] = float(value)
        self.index[0] = 0


def ackermann(delta: float, wheelbase: float, track: float) -> tuple[float, float]:
    """Left and right front wheel angles (rad) for the bicycle angle ``delta``.

    tan(delta_l) = L tan(delta) / (L - (w/2) tan(delta)), and with + for the right wheel. The
    inner wheel turns more, so both wheels roll about the same centre on the rear axle line.
    """
    t = math.tan(delta)
    h = 0.5 * track * t
    return math.atan2(wheelbase * t, wheelbase - h), math.atan2(wheelbase * t, wheelbase + h)


def bicycle_angle(delta_l: float, delta_r: float) -> float:
    """The bicycle angle of two Ackermann wheel angles: cot(delta) = (cot(d_l) + cot(d_r)) / 2."""
    tl, tr = math.tan(delta_l), math.tan(delta_r)
    s = tl + tr
    if abs(s) < 1e-12:
        return 0.0
    return math.atan(2.0 * tl * tr / s)


@dataclass(frozen=True)
class ServoParams:
    wn_radps: float
    zeta: float
    delay_s: float
    delta_max_rad: float
    w_max_radps: float


def expm_small(m: np.ndarray) -> np.ndarray:
    """The matrix exponential of a small square matrix: Taylor's series on m / 2^k (norm at
    most 1/2, so 30 terms are far past double precision) squared k times. For the servo's
    3x3 zero-order hold it agrees with scipy.linalg.expm to 1e-14 relative (tests/
    test_plant.py), without importing scipy.linalg (0.2 s of a run's start-up)."""
    m = np.asarray(m, dtype=float)
    norm = float(np.max(np.sum(np.abs(m), axis=1)))
    k = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    a = m / 2.0**k
    term = np.eye(len(a))
    out = term.copy()
    for i in range(1, 30):
        term = term @ a / i
        out += term
    for _ in range(k):
        out = out @ out
    return out


class SteeringServo:
    """Steering set point, input delay and second-order servo (module docstring)."""

    def __init__(
        self, p: ServoParams, dt: float, dynamics: bool = True, extra_delay_s: float = 0.0
    ) -> None:
        self.p = p
        self.dt = dt
        self.dynamics = dynamics
        a = np.array([[0.0, 1.0], [-p.wn_radps**2, -2.0 * p.zeta * p.wn_radps]])
        b = np.array([[0.0], [p.wn_radps**2]])
        m = np.zeros((3, 3))
        m[:2, :2], m[:2, 2:] = a * dt, b * dt
        e = expm_small(m)
        # Exact zero-order-hold discretisation, kept as plain floats for the per-step update.
        self._ad = e[:2, :2].tolist()
        self._bd = e[:2, 2].tolist()
        delay = (p.delay_s if dynamics else 0.0) + extra_delay_s
        self._delay = DelayLine(round(delay / dt))
        self.x = np.zeros(3)  # set point, angle (rad), rate (rad/s): one array, shared
        self.reset(0.0)

    # The state lives in ``x`` (and the delay line) so that the compiled kernel advances it.
    setpoint = property(lambda self: float(self.x[0]))
    delta = property(lambda self: float(self.x[1]))
    rate = property(lambda self: float(self.x[2]))

    def reset(self, delta: float) -> None:
        self.x[:] = (float(delta), float(delta), 0.0)
        self._delay.reset(delta)

    def kernel_params(self) -> np.ndarray:
        """The numbers the compiled kernel needs (testbed.plant.lowlevel_compiled)."""
        (a00, a01), (a10, a11) = self._ad
        b0, b1 = self._bd
        p = self.p
        return np.array([p.w_max_radps, p.delta_max_rad, a00, a01, a10, a11, b0, b1,
                         1.0 if self.dynamics else 0.0, self.dt, float(self._delay.n)])


@dataclass(frozen=True)
class DriveParams:
    wheel_radius_m: float
    wheelbase_m: float
    track_m: float
    motor_R_ohm: float
    motor_K_vs: float
    gear_ratio: float
    wheel_viscous_nms: float  # gear^2 * motor viscous friction, at the wheel
    supply_V: float
    kp_vs: float
    ki_v: float
    delay_s: float
    a_max_mps2: float

    @property
    def top_speed_mps(self) -> float:
        """No-load speed at full voltage: back EMF and viscous friction balance the drive."""
        gk = self.gear_ratio * self.motor_K_vs
        w = gk * self.supply_V / (gk * gk + self.wheel_viscous_nms * self.motor_R_ohm)
        return w * self.wheel_radius_m

    @property
    def stall_torque_nm(self) -> float:
        return self.gear_ratio * self.motor_K_vs * self.supply_V / self.motor_R_ohm


class DriveESC:
    """Speed set point, input delay, differential and PI speed loops on DC motors."""

    def __init__(
        self, p: DriveParams, dt: float, delay: bool = True, extra_delay_s: float = 0.0
    ) -> None:
        self.p = p
        self.dt = dt
        self._gk = p.gear_ratio * p.motor_K_vs
        # Volts per rad/s that hold a wheel speed against back EMF and viscous friction.
        self._ff = self._gk + p.wheel_viscous_nms * p.motor_R_ohm / self._gk
        self._v_top = p.top_speed_mps
        self._delay = DelayLine(round(((p.delay_s if delay else 0.0) + extra_delay_s) / dt))
        # Set point (m/s), the two PI integrators (V), and the time (s) since the reset in
        # which a motor was at the supply voltage (its torque short of what its loop asks: at
        # speed, the outer wheel of a turn first): one array, shared with the kernel.
        self.x = np.zeros(4)
        self.reset(0.0)

    setpoint = property(lambda self: float(self.x[0]))

    def reset(self, v: float) -> None:
        self.x[:] = (float(v), 0.0, 0.0, 0.0)
        self._delay.reset(v)

    @property
    def limited_s(self) -> float:
        """The time (s) since the reset in which a motor was at the supply voltage."""
        return float(self.x[3])

    def kernel_params(self) -> np.ndarray:
        """The numbers the compiled kernel needs (testbed.plant.lowlevel_compiled)."""
        p = self.p
        return np.array([p.a_max_mps2, self._v_top, p.wheelbase_m, p.track_m, p.wheel_radius_m,
                         self._ff, p.kp_vs, p.ki_v, p.supply_V, self._gk, p.motor_R_ohm,
                         self.dt, float(self._delay.n)])
