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
  - the speed integrates the accelerations sent during the last ``D`` seconds;
  - the body moves as the identified single-track model: linear tyres C_f(v), C_r(v), and the
    body equations of VEHICLE.md without the differential's yaw moment. It starts from the
    measured yaw rate and lateral velocity when the state carries them (the real car's gyro
    and motion capture), and from their steady state for the measured steering otherwise.
  The horizon is ``D(v) = delay_s + m v / (C_f(v) + C_r(v))``. ``delay_s`` models the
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
from collections import deque
from dataclasses import replace

from mpc.controller import Command, Controller, MeasuredState, State, StepResult
from mpc.reference import Trajectory
from mpc.vehicle import SAV, VehicleParams

# Below this speed the linear tyre model is far outside its identified range (its stiffness
# polynomials turn negative at about 0.3 m/s) and its slip angles blow up: the prediction uses
# the kinematic model there.
V_DYNAMIC_MIN_MPS = 0.3
# RK4 step of the prediction (s). The fastest mode it integrates is the yaw mode at 2 m/s,
# about 29 rad/s: 0.025 s puts it at 0.7 of RK4's stability bound of 2.8, well inside it.
DT_PREDICT_S = 0.025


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
        steer_delay_s: float = 0.184,
        servo_tau_s: float = 0.065,
        tyre_lag: bool = True,
    ) -> None:
        if min(delay_s, steer_delay_s, servo_tau_s) < 0.0:
            raise ValueError("delays and time constants must be >= 0")
        self.inner = inner
        self.name = inner.name
        self.traj = traj
        self.ts = ts
        self.delay_s = float(delay_s)
        self.understeer = understeer
        self.vehicle = vehicle
        self.delta_max = delta_max_rad
        self.w_max = w_max_radps
        self.steer_delay_s = float(steer_delay_s)
        self.servo_tau_s = float(servo_tau_s)
        self.tyre_lag = tyre_lag and understeer
        # Commands sent within the longest horizon act in the prediction. D(v) is longest at
        # the low end of the identified range (the tyre lag m v / (C_f + C_r) falls with v),
        # but take the largest over the range rather than rely on that.
        v_lo, v_hi = vehicle.v_identified_mps
        d_max = max(self.horizon_s(v_lo + (v_hi - v_lo) * i / 32) for i in range(33))
        self._n_pipe = max(math.ceil(d_max / ts - 1e-9), 1)
        # Set points sent: enough periods to cover the steering delay.
        self._n_hist = math.ceil(self.steer_delay_s / ts) + 2
        self.reset()

    def reset(self, state: MeasuredState | None = None) -> None:
        self._pipe: deque[Command] = deque(maxlen=self._n_pipe)
        # (time sent, steering set point then, rate sent): the servo input's history.
        self._hist: deque[tuple[float, float, float]] = deque(maxlen=self._n_hist)
        self._sp: float | None = None if state is None else float(state.delta_rad)
        self._s_hint: float | None = None
        self.inner.reset(state)

    # ------------------------------------------------------------------ reference terms
    def _offset(self, s: float) -> float:
        """d_us at arc length s: identified steady-state steering minus atan(L kappa)."""
        if not self.understeer:
            return 0.0
        v, k, _ = self.traj.speed_curvature(s)
        return self.vehicle.understeer_gradient_at(v) * v * v * k


    def horizon_s(self, v_mps: float) -> float:
        """Prediction horizon D(v) (s): ``delay_s`` plus the tyres' lateral time constant."""
        if not self.tyre_lag:
            return self.delay_s
        vp = self.vehicle
        v = min(max(v_mps, vp.v_identified_mps[0]), vp.v_identified_mps[1])
        cf, cr = vp.stiffness_at(v)
        return self.delay_s + vp.mass_kg * v / (cf + cr)

    # ------------------------------------------------------------------ prediction
    def _servo_input(self, tau: float) -> float:
        """The set point the servo receives at time ``tau``: the one sent steer_delay_s before.

        The set point ramps at the rate sent over each period; after the last one sent it holds.
        """
        tq = tau - self.steer_delay_s
        for tk, spk, wk in reversed(self._hist):
            if tq >= tk - 1e-12:
                u = spk + wk * min(tq - tk, self.ts)
                return min(max(u, -self.delta_max), self.delta_max)
        return self._hist[0][1] if self._hist else float(self._sp or 0.0)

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
            k_us = vp.understeer_gradient_at(v) if self.understeer else 0.0
            kap = math.tan(d) / (L + k_us * v * v)
            r = v * kap
            slip = 0.0
            if self.understeer:
                slip = float(vp.rear_slip_angle(kap, v))
            vy = lr * r - v * math.tan(slip)
        # Accelerations: each command acts ``horizon`` after it was sent, for one period.
        cmds = list(self._pipe)
        a_spans = []
        for i, c in enumerate(cmds):
            end = horizon - (len(cmds) - 1 - i) * self.ts
            if end > 0.0:
                a_spans.append((t + max(end - self.ts, 0.0), t + end, c.a_mps2))
        if a_spans:
            # The spans are half-open; the newest one also covers the horizon's end, where
            # RK4's last stage evaluates.
            t0, t1, a = a_spans[-1]
            a_spans[-1] = (t0, t1 + 1e-9, a)
        tau_s = self.servo_tau_s

        def accel(tau: float) -> float:
            for t0, t1, a in a_spans:
                if t0 <= tau < t1:
                    return a
            return 0.0

        # Locals for the hot loop: C(v) = (a v + b) v + c, as VehicleParams.stiffness_at.
        (fa, fb, fc), (ra, rb, rc) = vp.c_front, vp.c_rear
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
        # Inputs on RK4's half-step grid, looked up once: t + i h / 2, i = 0..2n.
        grid = [t + 0.5 * h * i for i in range(2 * n + 1)]
        us = [self._servo_input(g) for g in grid]
        accs = [accel(g) for g in grid]
        # RK4, written out: the stages need only (psi, v_x, v_y, r, delta), not the position.
        for j in range(n):
            i = 2 * j
            _, _, p0, v0, y0, r0, d0 = s
            k1 = f(us[i], accs[i], p0, v0, y0, r0, d0)
            hh = 0.5 * h
            k2 = f(us[i + 1], accs[i + 1], p0 + hh * k1[2], v0 + hh * k1[3], y0 + hh * k1[4],
                   r0 + hh * k1[5], d0 + hh * k1[6])
            k3 = f(us[i + 1], accs[i + 1], p0 + hh * k2[2], v0 + hh * k2[3], y0 + hh * k2[4],
                   r0 + hh * k2[5], d0 + hh * k2[6])
            k4 = f(us[i + 2], accs[i + 2], p0 + h * k3[2], v0 + h * k3[3], y0 + h * k3[4],
                   r0 + h * k3[5], d0 + h * k3[6])
            s = tuple(a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                      for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True))
            if tau_s <= 0.0:  # no servo lag: the wheel is at its input
                s = (*s[:6], us[i + 2])
        x, y, psi, v, vy, r, d = s
        course = psi + math.atan2(vy - lr * r, max(v, V_DYNAMIC_MIN_MPS)) if dynamic else psi
        d = min(max(d, -self.delta_max), self.delta_max)
        return State(x, y, course, max(v, 0.0), d)

    # ------------------------------------------------------------------ step
    def step(self, t_s: float, state: MeasuredState) -> tuple[Command, StepResult]:
        t0 = time.perf_counter()
        if self._sp is None:
            self._sp = float(state.delta_rad)
        if not self._hist:
            # Before the first command the set point has been where the wheel is.
            self._hist.append((t_s - self.steer_delay_s - self.ts, self._sp, 0.0))
        horizon = self.horizon_s(state.v_mps)
        pred = self._predict(t_s, state, horizon)
        s = None
        if self.understeer:
            try:
                s = self.traj.project(pred.x_m, pred.y_m, pred.psi_rad, self._s_hint).s_m
                self._s_hint = s
            except ValueError:
                s = None
        off = self._offset(s) if s is not None else 0.0
        # The inner controller sees a kinematic car: steering without the understeer offset.
        seen = replace(pred, delta_rad=pred.delta_rad - off)
        cmd, res = self.inner.step(t_s + horizon, seen)
        w = cmd.w_delta_radps
        if s is not None:
            v_r = self.traj.speed_curvature(s)[0]
            w += (self._offset(s + v_r * self.ts) - off) / self.ts
        # The feed-forward must not push the command past the steering-rate limit.
        out = Command(cmd.a_mps2, min(max(w, -self.w_max), self.w_max))
        self._pipe.append(out)
        self._hist.append((t_s, self._sp, out.w_delta_radps))
        # The low level integrates the rate into its set point and clips it to the angle limit.
        self._sp = min(max(self._sp + out.w_delta_radps * self.ts, -self.delta_max),
                       self.delta_max)
        # The step time covers the whole wrapped step; the solve time stays the inner one's.
        res = replace(res, step_time_ms=1e3 * (time.perf_counter() - t0))
        return out, res
