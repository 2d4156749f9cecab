"""Delay and understeer compensation around any controller (``DelayUndersteerCompensator``).

Both the LPV MPC and the NMPC predict with the kinematic model (eq. 2): a command acts at once,
and the rear axle travels along its heading. The identified car (VEHICLE.md) does neither. The
wrapper below changes nothing in the controllers' method, and it wraps either one the same way.
It hands the inner controller the state that the kinematic model should start from, so that
the inner controller's command is right when it takes effect:

- **Prediction over the delay (a Smith predictor).** A command sent now is felt only ``D(v)``
  seconds later. During that time the car moves under commands already sent, and those are
  known. The wrapper predicts the measured state over ``D(v)`` with them:
  - the wheel angle follows the steering set points already sent, after the servo's 0.184 s
    input delay, through its slow pole (time constant 65 ms; the fast pole, 6 ms, is
    neglected);
  - the speed follows the drive's own model (:class:`DriveModel`): the accelerations sent
    integrate into a speed set point, which reaches the wheels 0.134 s later through the speed
    loop's 0.19 s lag; the speed is exact at every RK4 stage (piecewise, not integrated);
  - the body moves as the identified single-track model: linear tyres C_f(v), C_r(v) scaled by
    the estimated stiffness theta (below), and the body equations of VEHICLE.md without the
    differential's yaw moment. It starts from the measured yaw rate and lateral velocity when
    the state carries them (the real car's gyro and motion capture), and from their steady
    state for the measured steering otherwise.
- **The speed the inner controller acts on** is a Smith predictor of the drive: the set point,
  which its acceleration moves at once, plus the measured speed's offset from the drive
  model's (a disturbance estimate, which makes the speed loop offset-free), corrected by the
  reference's own change between the time the wheels will follow the set point and the
  horizon. The older prediction, in which each acceleration acted D(v) after it was sent (up
  to 0.47 s at 0.5 m/s, where the drive takes 0.134 s plus its lag), made the near-deadbeat
  speed loop oscillate (docs/tuning.md); ``drive_delay_s=None`` restores it.
  The horizon is ``D(v) = delay_s + m v / (theta (C_f(v) + C_r(v)))``. ``delay_s`` models the
  actuators: 0.184 s of input delay, the servo's 65 ms and about 30 ms more, chosen by
  measurement (docs/tuning.md). The second term is the time constant of the tyres' lateral
  response, from 0.19 s at 0.5 m/s down to 0.07 s at 2 m/s. The kinematic model has no such
  term: its course turns the moment δ does.
- **Understeer.** The identified car needs delta_ss(kappa, v) = atan(L kappa) + K_us(v) v^2
  kappa to hold a curvature (mpc.vehicle); the kinematic model expects atan(L kappa). The
  wrapper removes the offset d_us = delta_ss - atan(L kappa) of the reference at the predicted
  position from the predicted steering, so the inner controller sees the steering of the
  kinematic car it models. It then adds the offset's rate of change, d_us(ahead) - d_us(now)
  over T_s, to the steering-rate command as feed-forward.
- **What it estimates.** It knows only the nominal model (VEHICLE.md) and the sensors (pose,
  speed, steering angle, yaw rate, lateral velocity), never the plant's true parameters, and
  estimates online what a real car changes:
  - (``estimate_understeer``) the scale theta of both cornering stiffnesses, from the steady
    turns the car measures (:class:`UndersteerEstimator`); the understeer offset, the rear
    slip, the tyres' lag and the prediction's tyre forces follow it;
  - (``estimate_delay``) the steering's input delay, from the set points sent and the wheel
    angle measured (:class:`DelayEstimator`); the prediction, its horizon and the drive's delay
    follow it (a latency on the command link delays both actuators).
- **Course, not body heading.** The rear axle of the real car crabs: in a steady turn it
  travels at psi - alpha_r, with alpha_r = m v^2 kappa l_f / (L C_r(v)), and more during
  transients. The wrapper reports the predicted direction of the rear axle's velocity as the
  heading, so that the Frenet model's e_y' = v sin(e_psi) holds for the real car. Logged
  errors are unaffected: the testbed measures e_psi from the body heading.

With ``understeer=False`` the prediction uses the kinematic model itself (no tyres, no tyre
lag, no offset, course = heading). With ``delay_s = 0``, ``steer_delay_s = 0`` and
``understeer = False`` the wrapper passes everything through unchanged (tested).
"""

from __future__ import annotations

import math
import time
from bisect import bisect_right
from collections import deque

import numpy as np
from numpy.typing import NDArray

from mpc import compensation_compiled, horizon_compiled
from mpc.controller import Command, Controller, MeasuredState, State, StepResult
from mpc.frenet import FrenetError, FrenetTracker
from mpc.native import MPC_KERNELS
from mpc.reference import Trajectory
from mpc.vehicle import SAV, SAV_ACTUATORS, VehicleParams

# Below this speed the linear tyre model is far outside its identified range (its stiffness
# polynomials turn negative at about 0.3 m/s) and its slip angles blow up: the prediction uses
# the kinematic model there.
V_DYNAMIC_MIN_MPS = 0.3
# RK4 step of the prediction (s). The fastest mode it integrates is the yaw mode at 2 m/s,
# about 29 rad/s: 0.025 s puts it at 0.7 of RK4's stability bound of 2.8, well inside it.
DT_PREDICT_S = 0.025
# RK4 steps of the stiffness estimator's one-period prediction.
ESTIMATE_STEPS = 4
# How much longer than nominal the drive's delay may become (the delay estimator's range).
DRIVE_DELAY_ROOM_S = 0.15
# Step of the drive model's exact lag integration (s): its input is linear over each step.
DRIVE_STEP_S = 0.005
_NO_OUT = np.empty(0)  # drive_run without its (time, speed) record


class DriveModel:
    """The drive as the car's low level makes it: the commanded acceleration integrates into a
    speed set point (kept >= 0), which reaches the wheels ``delay_s`` later (VEHICLE.md: about
    0.134 s) through a first-order lag of ``tau_s`` (the ESC's speed loop; 0.19 s, identified
    from the car's response to acceleration steps: 0.22 s at 0.5 m/s to 0.18 s at 2 m/s,
    `python scripts/tuning_scan.py --actuators`, docs/tuning.md).

    It keeps the set point the controller has sent and the model's own speed, advanced by the
    lag's exact response to an input linear over each :data:`DRIVE_STEP_S` (5 ms; the delayed
    set point's kinks inside a step cost at most 2e-5 m/s), and
    predicts the model's speed over a horizon from the set points already sent: a command not
    yet sent cannot act before ``delay_s``.
    """

    def __init__(self, ts: float, delay_s: float = SAV_ACTUATORS.drive_delay_s,
                 tau_s: float = SAV_ACTUATORS.drive_tau_s, compiled: bool = True) -> None:
        if delay_s < 0.0 or tau_s <= 0.0:
            raise ValueError("the drive's delay must be >= 0 and its lag > 0")
        self.ts, self.delay_s, self.tau_s = float(ts), float(delay_s), float(tau_s)
        # advance() and the compensator's prediction through mpc.compensation_compiled;
        # compiled=False runs _run, the readable reference.
        self.compiled = compiled
        if compiled:
            MPC_KERNELS.load()
        self._decay = math.exp(-DRIVE_STEP_S / self.tau_s)
        self.reset(0.0, 0.0)

    def reset(self, t_s: float, v_mps: float) -> None:
        """At rest in a steady speed ``v_mps``: set point, delayed input and speed all there."""
        self.setpoint = float(v_mps)
        self.speed = float(v_mps)
        self._t = float(t_s)
        # (time sent, set point then, acceleration sent), newest last
        self._sent: deque[tuple[float, float, float]] = deque(
            [(t_s - self.delay_s - self.ts, self.setpoint, 0.0)],
            maxlen=math.ceil((self.delay_s + DRIVE_DELAY_ROOM_S) / self.ts) + 2)

    def send(self, t_s: float, a_mps2: float) -> None:
        """The command sent at ``t_s``: the set point ramps at a over the next period."""
        self._sent.append((t_s, self.setpoint, a_mps2))
        self.setpoint = max(self.setpoint + a_mps2 * self.ts, 0.0)

    def _input(self, tau: float) -> float:
        """The set point the wheels' loop receives at ``tau``: the one of ``delay_s`` before."""
        tq = tau - self.delay_s
        for tk, spk, ak in reversed(self._sent):
            if tq >= tk - 1e-12:
                return max(spk + ak * min(tq - tk, self.ts), 0.0)
        return self._sent[0][1]

    def _run(self, y: float, t0: float, t1: float, out: list | None = None) -> float:
        """The lag's output from y at t0 to t1; with ``out``, (time, speed) at each step."""
        h, tau = DRIVE_STEP_S, self.tau_s
        t, u0 = t0, self._input(t0)
        while t < t1 - 1e-12:
            dt = min(h, t1 - t)
            u1 = self._input(t + dt)
            r = (u1 - u0) / dt
            decay = self._decay if dt == h else math.exp(-dt / tau)
            y = u1 - r * tau + (y - u0 + r * tau) * decay
            t, u0 = t + dt, u1
            if out is not None:
                out.append((t, y))
        return y

    def sent(self) -> NDArray:
        """The set points sent, as rows (time sent, set point then, acceleration), oldest
        first: the compiled kernels' form of the history."""
        return np.array(self._sent, dtype=float)

    def advance(self, t_s: float) -> None:
        """Bring the model's speed to ``t_s``."""
        if t_s > self._t:
            if self.compiled:
                self.speed = compensation_compiled.drive_run(
                    self.speed, self._t, t_s, self.sent(), self.delay_s, self.ts, self.tau_s,
                    DRIVE_STEP_S, _NO_OUT, _NO_OUT)[0]
            else:
                self.speed = self._run(self.speed, self._t, t_s)
            self._t = t_s

    def predict(self, t_s: float, horizon_s: float):
        """The model's speed over [t_s, t_s + horizon_s] (a function of time, linear between
        steps) from the commands already sent; later ones are not known, so the set point
        holds."""
        pts = [(t_s, self.speed)]
        self._run(self.speed, t_s, t_s + horizon_s, pts)
        times = [p[0] for p in pts]
        speeds = [p[1] for p in pts]

        def at(tau: float) -> float:
            k = min(max(bisect_right(times, tau) - 1, 0), len(times) - 2)
            if k < 0:
                return speeds[0]
            f = (tau - times[k]) / (times[k + 1] - times[k])
            return speeds[k] + min(max(f, 0.0), 1.0) * (speeds[k + 1] - speeds[k])

        return at if len(times) > 1 else (lambda tau: speeds[0])


class UndersteerEstimator:
    """Online estimate of the car's cornering stiffness, as one scale theta on both axles'
    identified polynomials, from what the car measures (steering angle, yaw rate, lateral
    velocity, speed).

    ``mode="steady"`` (the default, :meth:`_update_steady`): in a steady turn the single-track
    model needs delta = atan(L r / v) + K_us(v) v r, and K_us scales as 1/theta; theta is fitted
    by least squares with forgetting to the quasi-steady samples of turns with |kappa| up to
    ``kappa_fit`` (1 1/m), from a prior theta = 1.

    ``mode="dynamic"``: each period the single-track model (the linear tyres scaled by theta)
    is run from the previous measurement to this one, with the steering angle and the speed
    moving linearly in between (RK4, :data:`ESTIMATE_STEPS` steps), and its yaw rate and
    lateral velocity compared with those measured; their sensitivity to theta (a finite
    difference) makes that a linear regression, solved recursively (RLS) with forgetting
    (``forget`` per period) from theta = 1 with variance ``prior_var``. It learns from the first
    steering, but the transients hold what the single-track model leaves out, and it read 1.19
    on the nominal car where the steady fit reads 1.10 (docs/tuning.md, section 8).

    theta is kept in [1/3, 3] in both.
    """

    def __init__(self, vehicle: VehicleParams, ts: float, enabled: bool = True,
                 mode: str = "steady", forget: float = 0.995, prior_var: float = 0.05,
                 vy_weight: float = 3.0, noise_radps: float = 0.01,
                 steady_forget: float = 0.99, prior: float = 10.0, a_y_min: float = 0.5,
                 dr_max: float = 0.15, dd_max: float = 0.02, kappa_fit: float = 1.0) -> None:
        if mode not in ("steady", "dynamic"):
            raise ValueError(f"mode must be 'steady' or 'dynamic', not {mode!r}")
        self.vehicle, self.ts, self.enabled, self.mode = vehicle, ts, enabled, mode
        self.forget, self.prior_var, self.vy_weight = forget, prior_var, vy_weight
        self.noise2 = noise_radps**2
        self.steady_forget, self.a_y_min, self.dr_max, self.dd_max = (
            steady_forget, a_y_min, dr_max, dd_max)
        self.kappa_fit = kappa_fit
        x_gate = float(vehicle.understeer_gradient_at(1.0)) * a_y_min
        self._w0 = prior * x_gate * x_gate
        self.reset()

    def reset(self) -> None:
        self.theta = 1.0
        self._p = self.prior_var
        self._sxx = self._sxy = 0.0
        self._last: tuple[float, float, float, float] | None = None
        self.samples = 0

    def _update_steady(self, vy: float, r: float, v: float, d: float,
                       last: tuple[float, float, float, float]) -> None:
        """In a steady turn the model needs delta = atan(L r / v) + K_us(v) v r, and
        K_us = m/L (l_r / C_f - l_f / C_r) scales as 1/theta: with y = delta - atan(L r / v)
        and x = K_us,nominal(v) v r, y = x / theta. A scalar least-squares fit with forgetting
        and a prior theta = 1 worth ``prior`` samples at the gate, on quasi-steady samples:
        lateral acceleration above ``a_y_min`` and the yaw rate and steering nearly constant
        over the period (a transient's lag between delta and r would bias it)."""
        vp = self.vehicle
        if abs(v * r) < self.a_y_min or v > vp.v_identified_mps[1]:
            return
        if abs(r / v) > self.kappa_fit:
            # A tight turn: what the single-track model misses (the differential's yaw moment,
            # the four wheels' geometry) does not scale alike at every radius, and samples
            # from the GIPSA track's 0.39 m corner or `hairpin`'s 0.5 m one pulled the scale
            # for the gentler turns (docs/tuning.md).
            return
        if abs(r - last[1]) > self.dr_max * abs(r) or abs(d - last[3]) > self.dd_max:
            return
        x = vp.understeer_gradient_at(v) * v * r
        y = d - math.atan(vp.wheelbase_m * r / v)
        f = self.steady_forget
        self._sxx = f * self._sxx + x * x
        self._sxy = f * self._sxy + x * y
        phi = (self._w0 + self._sxy) / (self._w0 + self._sxx)
        self.theta = min(max(1.0 / max(phi, 1e-9), 1.0 / 3.0), 3.0)
        self.samples += 1

    @property
    def phi(self) -> float:
        """1 / theta: the factor on the nominal understeer gradient and rear slip."""
        return 1.0 / self.theta

    def _step(self, theta: float, vy: float, r: float, v0: float, v1: float, d0: float,
              d1: float) -> tuple[float, float]:
        """(v_y, r) one period on, the model with stiffness scale theta (RK4)."""
        vp = self.vehicle
        lf, lr, m, iz = vp.l_f_m, vp.l_r_m, vp.mass_kg, vp.yaw_inertia_kgm2
        n = ESTIMATE_STEPS
        h = self.ts / n

        def f(tau: float, vy_: float, rr: float) -> tuple[float, float]:
            fr = tau / self.ts
            vx = max(v0 + (v1 - v0) * fr, V_DYNAMIC_MIN_MPS)
            dd = d0 + (d1 - d0) * fr
            cf, cr = vp.stiffness_at(vx)
            fyf = theta * cf * (dd - math.atan2(vy_ + lf * rr, vx))
            fyr = -theta * cr * math.atan2(vy_ - lr * rr, vx)
            cd = math.cos(dd)
            return (fyr + fyf * cd) / m - rr * vx, (lf * fyf * cd - lr * fyr) / iz

        tau = 0.0
        for _ in range(n):
            a1 = f(tau, vy, r)
            a2 = f(tau + 0.5 * h, vy + 0.5 * h * a1[0], r + 0.5 * h * a1[1])
            a3 = f(tau + 0.5 * h, vy + 0.5 * h * a2[0], r + 0.5 * h * a2[1])
            a4 = f(tau + h, vy + h * a3[0], r + h * a3[1])
            vy += h / 6.0 * (a1[0] + 2 * a2[0] + 2 * a3[0] + a4[0])
            r += h / 6.0 * (a1[1] + 2 * a2[1] + 2 * a3[1] + a4[1])
            tau += h
        return vy, r

    def update(self, st: MeasuredState) -> None:
        r = getattr(st, "yaw_rate_radps", None)
        vy = getattr(st, "v_y_mps", None)
        if not self.enabled or r is None or vy is None or not (math.isfinite(r)
                                                               and math.isfinite(vy)):
            return
        v, d = st.v_mps, st.delta_rad
        last, self._last = self._last, (vy, r, v, d)
        lo, _ = self.vehicle.v_identified_mps
        if last is None or min(v, last[2]) < lo:
            return
        if self.mode == "steady":
            self._update_steady(vy, r, v, d, last)
            return
        vy0, r0, v0, d0 = last
        th = self.theta
        p_vy, p_r = self._step(th, vy0, r0, v0, v, d0, d)
        eps = 1e-3
        q_vy, q_r = self._step(th * (1.0 + eps), vy0, r0, v0, v, d0, d)
        g = ((q_r - p_r) / (th * eps), self.vy_weight * (q_vy - p_vy) / (th * eps))
        e = (r - p_r, self.vy_weight * (vy - p_vy))
        # RLS on theta for the two residuals, each of variance noise2.
        lam = self.forget
        p = self._p / lam
        gg = g[0] * g[0] + g[1] * g[1]
        k = p / (self.noise2 + p * gg)
        self.theta = min(max(th + k * (g[0] * e[0] + g[1] * e[1]), 1.0 / 3.0), 3.0)
        self._p = min(p - k * p * gg, self.prior_var)
        self.samples += 1


def _ramp_input(hist, tq: float, ts: float, lo: float, hi: float, default: float) -> float:
    """The value at ``tq`` of a set point that ramps at each entry's rate (time sent, value then,
    rate) over the period after it was sent, held after the last, clipped to [lo, hi]."""
    for tk, spk, wk in reversed(hist):
        if tq >= tk - 1e-12:
            return min(max(spk + wk * min(tq - tk, ts), lo), hi)
    return hist[0][1] if hist else default


class DelayEstimator:
    """The steering's input delay, online, from the set points sent and the wheel angle the car
    measures.

    The servo is VEHICLE.md's second-order model (natural frequency ``wn``, damping ``zeta``)
    behind an input delay D. The set point is linear between the control periods (it ramps at
    the rate sent), so the model's wheel angle at a period's start is a fixed linear combination
    of the last few periods' set points, W(D) sp, whose weights (the servo's impulse response
    against the set point's hat functions, shifted by D) are computed once for each candidate
    delay (every ``step`` from ``nominal - 0.04`` to ``nominal + 0.12`` s). Each candidate
    accumulates its squared error to the measured angle with forgetting (``forget`` per period);
    the estimate is the least-error candidate, refined by a parabola through its neighbours,
    and stays the nominal delay until ``min_samples`` periods with the set point moving. The
    servo's rate and angle limits are left out, so a rate-limited stretch biases it a little.
    An extra latency on the command link delays the drive as much, so the compensation adds the
    same to both.
    """

    def __init__(self, ts: float, nominal_s: float, wn: float = 49.06, zeta: float = 1.744,
                 enabled: bool = True, step: float = 0.01, forget: float = 0.98,
                 min_samples: int = 10, memory_s: float = 0.6, compiled: bool = True) -> None:
        import numpy as np  # only here: the weights are computed once

        self.ts, self.nominal, self.enabled = ts, nominal_s, enabled
        # compiled: the set points in an array and update's arithmetic in one compiled call
        # (mpc.compensation_compiled.delay_update); False: the deque and numpy, its reference.
        self.compiled = compiled
        self.forget, self.min_samples, self.step = forget, min_samples, step
        n_lo = min(4, int(nominal_s / step))
        self.candidates = [nominal_s + step * k for k in range(-n_lo, 13)]
        # Impulse response of the servo on a fine grid: two real poles p1 p2 = wn^2.
        root = math.sqrt(zeta * zeta - 1.0)
        p1, p2 = wn * (zeta - root), wn * (zeta + root)
        tau = np.arange(0.0, memory_s, 2e-4) + 1e-4
        h = wn * wn / (p2 - p1) * (np.exp(-p1 * tau) - np.exp(-p2 * tau)) * 2e-4
        n_hist = math.ceil((memory_s + max(self.candidates)) / ts) + 2
        self._w = []
        for d in self.candidates:
            x = (tau + d) / ts  # in periods before the sample
            w = np.zeros(n_hist)
            j = np.floor(x).astype(int)
            f = x - j
            ok = j + 1 < n_hist
            np.add.at(w, j[ok], h[ok] * (1.0 - f[ok]))
            np.add.at(w, j[ok] + 1, h[ok] * f[ok])
            self._w.append(w / w.sum())
        self._w = np.array(self._w)  # (candidates, n_hist): W(D) sp for every D at once
        self._n = n_hist
        self.reset(0.0)

    def reset(self, delta: float) -> None:
        self.delay_s = self.nominal
        # The set points, newest first: an array for the compiled update, a deque for numpy.
        self._sp = (np.full(self._n, float(delta)) if self.compiled else
                    deque([delta] * self._n, maxlen=self._n))
        self._err = np.zeros(len(self.candidates))
        self._next = delta  # the set point at the next period's start
        self.samples = 0

    def record(self, t_sent: float, setpoint: float, rate: float) -> None:
        """The command sent at a period's start: the set point then, and the rate it ramps at
        (clipped to the angle limit by the caller's next set point)."""
        self._next = setpoint + rate * self.ts

    def update(self, t_s: float, delta_meas: float, lim: float) -> None:
        """At a period's start: the set point has reached ``_next`` (clipped to +-lim)."""
        if not self.enabled:
            return
        new = min(max(self._next, -lim), lim)
        if self.compiled:
            moving = compensation_compiled.delay_update(self._sp, new, self._w, self._err,
                                                        self.forget, float(delta_meas))
        else:
            sp = self._sp
            sp.appendleft(new)
            moving = abs(sp[0] - sp[1]) > 1e-6
            d = self._w @ np.fromiter(sp, dtype=float, count=self._n)  # each candidate's angle
            self._err *= self.forget
            self._err += (delta_meas - d) ** 2
        if not moving:
            return
        self.samples += 1
        if self.samples < self.min_samples:
            return
        k = int(np.argmin(self._err))
        est = self.candidates[k]
        if 0 < k < len(self._err) - 1:
            e0, e1, e2 = (float(e) for e in self._err[k - 1 : k + 2])
            den = e0 - 2.0 * e1 + e2
            if den > 0.0:
                est += 0.5 * self.step * (e0 - e2) / den
        self.delay_s = est


class DelayUndersteerCompensator:
    """Wrap ``inner`` (any Controller) with delay prediction and understeer feed-forward.

    ``delay_s`` is the base prediction horizon (s); ``tyre_lag`` adds the tyres' lateral time
    constant to it (identified tyres only). ``steer_delay_s`` and ``servo_tau_s`` are the
    steering servo's input delay and slow time constant (VEHICLE.md), through which the
    predicted wheel angle follows the set points sent.
    """

    def __init__(
        self,
        inner: Controller,
        traj: Trajectory,
        ts: float = 0.1,
        delay_s: float = 0.28,
        understeer: bool = True,
        vehicle: VehicleParams = SAV,
        delta_max_rad: float = 0.7,
        w_max_radps: float = 3.0,
        steer_delay_s: float = SAV_ACTUATORS.steer_delay_s,
        servo_tau_s: float = SAV_ACTUATORS.servo_tau_s,
        tyre_lag: bool = True,
        drive_delay_s: float | None = None,
        drive_tau_s: float = SAV_ACTUATORS.drive_tau_s,
        estimate_understeer: bool = False,
        estimator_mode: str = "steady",
        estimate_in_prediction: bool = True,
        estimate_delay: bool = False,
        compiled: bool = True,
    ) -> None:
        if min(delay_s, steer_delay_s, servo_tau_s) < 0.0:
            raise ValueError("delays and time constants must be >= 0")
        self.inner = inner
        self.name = inner.name
        self.traj = traj
        # The predicted pose's tracker is the inner controller's own (mpc.frenet): projected
        # here for the understeer terms, the inner controller reads the same point. A plug-in
        # controller without one gets its own.
        self.tracker = getattr(inner, "tracker", None) or FrenetTracker(traj)
        # The measured pose, for the reference's time now; the runner shares it when the
        # controller sees the true pose (testbed.runner).
        self.measured_tracker = FrenetTracker(traj)
        self.ts = ts
        self.delay_s = float(delay_s)
        self.understeer = understeer
        self.vehicle = vehicle
        self.delta_max = delta_max_rad
        self.w_max = w_max_radps
        self.steer_delay_s = float(steer_delay_s)
        self.servo_tau_s = float(servo_tau_s)
        self.tyre_lag = tyre_lag and understeer
        self.estimator = UndersteerEstimator(vehicle, ts, mode=estimator_mode,
                                             enabled=estimate_understeer and understeer)
        self.estimate_in_prediction = estimate_in_prediction
        self.delay_estimator = DelayEstimator(ts, self.steer_delay_s, enabled=estimate_delay,
                                              compiled=compiled)
        # The drive's own model (set point, delay, lag), or with ``drive_delay_s=None`` the
        # older prediction in which each acceleration acts ``horizon`` after it was sent.
        self.drive = None if drive_delay_s is None else DriveModel(ts, drive_delay_s, drive_tau_s,
                                                                 compiled=compiled)
        self._drive_delay = drive_delay_s
        # Commands sent within the longest horizon act in the prediction. D(v) is longest at
        # the low end of the identified range (the tyre lag m v / (C_f + C_r) falls with v),
        # but take the largest over the range rather than rely on that.
        v_lo, v_hi = vehicle.v_identified_mps
        # The longest horizon: the softest tyres the estimate allows (1/3) and the longest
        # delay it may find.
        self._theta = 1.0 / 3.0
        d_max = max(self.horizon_s(v_lo + (v_hi - v_lo) * i / 32) for i in range(33))
        d_max += max(self.delay_estimator.candidates) - self.steer_delay_s
        self._theta = 1.0
        self._n_pipe = max(math.ceil(d_max / ts - 1e-9), 1)
        # Set points sent: enough periods to cover the steering delay.
        # (enough for the longest delay the estimator may find)
        self._n_hist = math.ceil(max(self.delay_estimator.candidates) / ts) + 2
        # The prediction's lookups and RK4 loop compiled (mpc.compensation_compiled), loaded
        # now, never in a loop; compiled=False runs the readable loops in _predict.
        self.compiled = compiled
        if compiled:
            MPC_KERNELS.load()
        self.reset()

    def reset(self, state: MeasuredState | None = None) -> None:
        self._pipe: deque[Command] = deque(maxlen=self._n_pipe)
        # (time sent, steering set point then, rate sent): the servo input's history.
        self._hist: deque[tuple[float, float, float]] = deque(maxlen=self._n_hist)
        self._sp: float | None = None if state is None else float(state.delta_rad)
        self.tracker.reset()
        self._drive_ready = False
        self.measured_tracker.reset()
        self.estimator.reset()
        self._theta = 1.0
        self._delay_ready = False
        self.inner.reset(state)

    # ------------------------------------------------------------------ reference terms
    def _speed_curvature(self, s: float) -> tuple[float, float, float]:
        """Trajectory.speed_curvature, through mpc.horizon_compiled when compiled."""
        if self.compiled:
            return horizon_compiled.speed_curvature(self.traj, s)
        return self.traj.speed_curvature(s)

    def _offset(self, s: float) -> float:
        """d_us at arc length s: identified steady-state steering minus atan(L kappa)."""
        if not self.understeer:
            return 0.0
        v, k, _ = self._speed_curvature(s)
        return self.vehicle.understeer_gradient_at(v) / self._theta * v * v * k


    def horizon_s(self, v_mps: float) -> float:
        """Prediction horizon D(v) (s): ``delay_s`` plus the tyres' lateral time constant."""
        if not self.tyre_lag:
            return self.delay_s
        vp = self.vehicle
        v = min(max(v_mps, vp.v_identified_mps[0]), vp.v_identified_mps[1])
        cf, cr = vp.stiffness_at(v)
        extra = self.delay_estimator.delay_s - self.steer_delay_s
        return self.delay_s + extra + vp.mass_kg * v / (self._theta * (cf + cr))

    # ------------------------------------------------------------------ prediction
    def _servo_input(self, tau: float) -> float:
        """The set point the servo receives at time ``tau``: the one sent steer_delay_s before.

        The set point ramps at the rate sent over each period; after the last one sent it holds.
        """
        tq = tau - self.delay_estimator.delay_s
        return _ramp_input(self._hist, tq, self.ts, -self.delta_max, self.delta_max,
                           float(self._sp or 0.0))

    def _predict(self, t: float, st: MeasuredState, horizon: float) -> State:
        """The kinematic-model state ``horizon`` seconds ahead (module docstring)."""
        vp = self.vehicle
        L, lf, lr, m, iz = (vp.wheelbase_m, vp.l_f_m, vp.l_r_m, vp.mass_kg,
                            vp.yaw_inertia_kgm2)
        x, y, psi, v, d = st.x_m, st.y_m, st.psi_rad, st.v_mps, st.delta_rad
        if horizon <= 0.0 and not self.understeer:
            return State(x, y, psi, v, d)
        dynamic = self.understeer and v >= V_DYNAMIC_MIN_MPS
        v_lo, v_hi = vp.v_identified_mps
        r = getattr(st, "yaw_rate_radps", None)
        vy = getattr(st, "v_y_mps", None)
        if r is None or vy is None or not (math.isfinite(r) and math.isfinite(vy)):
            # Steady state for the measured steering: kappa = tan(delta) / (L + K_us v^2).
            k_us = vp.understeer_gradient_at(v) / self._theta if self.understeer else 0.0
            kap = math.tan(d) / (L + k_us * v * v)
            r = v * kap
            slip = 0.0
            if self.understeer:
                slip = float(vp.rear_slip_angle(kap, v)) / self._theta
            vy = lr * r - v * math.tan(slip)
        if self.drive is not None:
            # The drive model's speed over the horizon, from the set points already sent, plus
            # the measured speed's offset from the model (its disturbance estimate).
            d_hat = v - self.drive.speed
            if not self.compiled:
                drive_speeds = self.drive.predict(t, horizon)
        else:
            # Each command acts ``horizon`` after it was sent, for one period.
            cmds = list(self._pipe)
            a_spans = []
            for i, c in enumerate(cmds):
                end = horizon - (len(cmds) - 1 - i) * self.ts
                if end > 0.0:
                    a_spans.append((t + max(end - self.ts, 0.0), t + end, c.a_mps2))
        tau_s = self.servo_tau_s

        def speed(tau: float) -> float:
            """The speed at ``tau``: exact, each acceleration acting over its span (or the drive
            model's, with its disturbance estimate)."""
            if self.drive is not None:
                return drive_speeds(tau) + d_hat
            return v + sum(a * min(max(tau - t0, 0.0), t1 - t0) for t0, t1, a in a_spans)

        # Locals for the hot loop: C(v) = (a v + b) v + c, as VehicleParams.stiffness_at.
        # the estimated scale of both cornering stiffnesses
        th = self._theta if self.estimate_in_prediction else 1.0
        (fa, fb, fc), (ra, rb, rc) = ((th * c for c in vp.c_front), (th * c for c in vp.c_rear))
        cos, sin, atan2 = math.cos, math.sin, math.atan2

        def f(u: float, acc: float, p: float, vx: float, vy_: float, rr: float,
              dd: float) -> tuple:
            """Time derivative of (x, y, psi, v_x, v_y, r, delta), which does not depend on x, y,
            at servo input u and acceleration acc (module docstring)."""
            dd_dot = (u - dd) / tau_s if tau_s > 0.0 else 0.0
            c, sn = cos(p), sin(p)
            if not dynamic:
                rr = vx * math.tan(dd) / L
                return (vx * c, vx * sn, rr, acc, 0.0, 0.0, dd_dot)
            vxc = max(vx, V_DYNAMIC_MIN_MPS)
            vc = min(max(vxc, v_lo), v_hi)
            fyf = ((fa * vc + fb) * vc + fc) * (dd - atan2(vy_ + lf * rr, vxc))
            fyr = -((ra * vc + rb) * vc + rc) * atan2(vy_ - lr * rr, vxc)
            vry = vy_ - lr * rr  # lateral velocity of the rear axle
            cd = cos(dd)
            return (vx * c - vry * sn, vx * sn + vry * c, rr, acc,
                    (fyr + fyf * cd) / m - rr * vx, (lf * fyf * cd - lr * fyr) / iz, dd_dot)

        s = (x, y, psi, v, vy, r, d)
        n = max(math.ceil(horizon / DT_PREDICT_S - 1e-9), 0)
        h = horizon / n if n else 0.0
        if self.compiled:
            # The lookups and the loop below, compiled (mpc.compensation_compiled; tests hold
            # them equal to 1e-12).
            n_grid = 2 * n + 1
            us_a, vs_a = np.empty(n_grid), np.empty(n_grid)
            compensation_compiled.ramp_inputs(
                t, h, n_grid, np.array(self._hist, dtype=float).reshape(-1, 3),
                self.delay_estimator.delay_s, self.ts, -self.delta_max, self.delta_max,
                float(self._sp or 0.0), us_a)
            if self.drive is not None:
                dr = self.drive
                compensation_compiled.drive_speeds(
                    dr.speed, t, horizon, dr.sent(), dr.delay_s, dr.ts, dr.tau_s,
                    DRIVE_STEP_S, d_hat, t, h, n_grid, vs_a)
            else:
                vs_a[:] = [speed(t + 0.5 * h * i) for i in range(n_grid)]
            out = compensation_compiled.rk4(np.array(s), us_a, vs_a, n, h, tau_s, dynamic, L,
                                            lf, lr, m, iz, v_lo, v_hi, fa, fb, fc, ra, rb, rc,
                                            V_DYNAMIC_MIN_MPS)
            s = tuple(float(z) for z in out)
            n = 0  # done
        else:
            # Inputs on RK4's half-step grid, looked up once: t + i h / 2, i = 0..2n.
            grid = [t + 0.5 * h * i for i in range(2 * n + 1)]
            us = [self._servo_input(g) for g in grid]
            # The speed is known exactly at every stage (piecewise linear): RK4 would smear
            # the accelerations' steps that fall inside its steps.
            vs = [speed(g) for g in grid]
        # RK4, written out: the stages need only (psi, v_x, v_y, r, delta), not the position.
        for j in range(n):
            i = 2 * j
            _, _, p0, _, y0, r0, d0 = s
            k1 = f(us[i], 0.0, p0, vs[i], y0, r0, d0)
            hh = 0.5 * h
            k2 = f(us[i + 1], 0.0, p0 + hh * k1[2], vs[i + 1], y0 + hh * k1[4],
                   r0 + hh * k1[5], d0 + hh * k1[6])
            k3 = f(us[i + 1], 0.0, p0 + hh * k2[2], vs[i + 1], y0 + hh * k2[4],
                   r0 + hh * k2[5], d0 + hh * k2[6])
            k4 = f(us[i + 2], 0.0, p0 + h * k3[2], vs[i + 2], y0 + h * k3[4],
                   r0 + h * k3[5], d0 + h * k3[6])
            s = tuple(a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                      for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True))
            s = (s[0], s[1], s[2], vs[i + 2], *s[4:])
            if tau_s <= 0.0:  # no servo lag: the wheel is at its input
                s = (*s[:6], us[i + 2])
        x, y, psi, v, vy, r, d = s
        course = psi + math.atan2(vy - lr * r, max(v, V_DYNAMIC_MIN_MPS)) if dynamic else psi
        d = min(max(d, -self.delta_max), self.delta_max)
        return State(x, y, course, max(v, 0.0), d)

    def estimates(self) -> dict:
        """What the wrapper has estimated of the car so far (the run's summary reports it)."""
        out = {}
        if self.estimator.enabled:
            out.update(stiffness_scale=self.estimator.theta,
                       stiffness_samples=self.estimator.samples)
        if self.delay_estimator.enabled:
            out.update(steer_delay_s=self.delay_estimator.delay_s,
                       steer_delay_samples=self.delay_estimator.samples)
        return out

    def _speed_seen(self, t: float, st: MeasuredState, horizon: float, s: float | None
                    ) -> float:
        """The speed the inner controller acts on (a Smith predictor of the drive): the set
        point, which its acceleration moves at once, plus the disturbance estimate (measured
        less modelled speed). The wheels follow the set point ``delay + lag`` later, so the
        set point must lead the reference by that much; the inner controller compares it with
        the reference ``horizon`` ahead, and the reference's own change between the two times
        corrects for the difference."""
        dr = self.drive
        v_seen = dr.setpoint + (st.v_mps - dr.speed)
        if s is not None:
            # The inner controller's reference starts where the predicted pose projects (s);
            # the set point must meet the reference ``delay + lag`` after now.
            lead = dr.delay_s + dr.tau_s
            s_now = self.measured_tracker.s_m if self.measured_tracker.s_m is not None else s
            t0 = horizon_compiled.time_at(self.traj, s_now)  # Trajectory.time_at, compiled
            v_lead = self._speed_curvature(
                horizon_compiled.s_at_time(self.traj, t0 + lead))[0]
            v_seen += self._speed_curvature(s)[0] - v_lead
        return max(v_seen, 0.0)

    # ------------------------------------------------------------------ step
    def step(self, t_s: float, state: MeasuredState) -> tuple[Command, StepResult]:
        t0 = time.perf_counter()
        if self._sp is None:
            self._sp = float(state.delta_rad)
        if not self._hist:
            # Before the first command the set point has been where the wheel is.
            self._hist.append((t_s - self.steer_delay_s - self.ts, self._sp, 0.0))
        self.estimator.update(state)
        self._theta = self.estimator.theta
        if self.delay_estimator.enabled:
            if not self._delay_ready:
                self.delay_estimator.reset(state.delta_rad)
                self._delay_ready = True
            self.delay_estimator.update(t_s, state.delta_rad, self.delta_max)
            if self.drive is not None:  # a latency on the command link delays the drive too
                self.drive.delay_s = self._drive_delay + (self.delay_estimator.delay_s
                                                          - self.steer_delay_s)
        horizon = self.horizon_s(state.v_mps)
        if self.drive is not None:
            if not self._drive_ready:
                self.drive.reset(t_s, state.v_mps)
                self._drive_ready = True
            self.drive.advance(t_s)
            try:  # where the car is now, for the reference's speed the set point must lead
                self.measured_tracker.track(state.x_m, state.y_m, state.psi_rad)
            except FrenetError:
                pass  # the last arc length found stands
        pred = self._predict(t_s, state, horizon)
        s = None
        if self.understeer:
            try:
                s = self.tracker.track(pred.x_m, pred.y_m, pred.psi_rad).s_m
            except FrenetError:
                s = None
        off = self._offset(s) if s is not None else 0.0
        # The inner controller sees a kinematic car: steering without the understeer offset.
        v_seen = pred.v_mps if self.drive is None else self._speed_seen(t_s, state, horizon, s)
        seen = State(pred.x_m, pred.y_m, pred.psi_rad, v_seen, pred.delta_rad - off)
        cmd, res = self.inner.step(t_s + horizon, seen)
        w = cmd.w_delta_radps
        if s is not None:
            v_r = self._speed_curvature(s)[0]
            w += (self._offset(s + v_r * self.ts) - off) / self.ts
        # The feed-forward must not push the command past the steering-rate limit.
        out = Command(cmd.a_mps2, min(max(w, -self.w_max), self.w_max))
        self._pipe.append(out)
        if self.drive is not None:
            self.drive.send(t_s, out.a_mps2)
        self._hist.append((t_s, self._sp, out.w_delta_radps))
        self.delay_estimator.record(t_s, self._sp, out.w_delta_radps)
        # The low level integrates the rate into its set point and clips it to the angle limit.
        self._sp = min(max(self._sp + out.w_delta_radps * self.ts, -self.delta_max),
                       self.delta_max)
        # The step time covers the whole wrapped step; the solve time stays the inner one's.
        res = res.with_step_time(1e3 * (time.perf_counter() - t0))
        return out, res

