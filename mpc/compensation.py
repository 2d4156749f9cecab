"""Delay and understeer compensation around any controller (``DelayUndersteerCompensator``).

Two known properties of the real car (VEHICLE.md) break the kinematic model that both the LPV
MPC and the NMPC predict with. Neither is a change to the controllers' method; both wrap either
controller the same way.

- **Actuator delays.** The steering set point acts after 0.184 s, the drive after 0.134 s, and
  the servo adds a 65 ms lag: about two control periods. Commands already sent but not yet
  acting decide the next ``delay_s`` seconds. So the wrapper predicts the measured state over
  ``delay_s`` with those commands (eq. 2 with the understeer below, RK4 in 50 ms steps), and
  hands the prediction to the inner controller. Its command then takes effect when it arrives:
  a Smith-predictor-like use of the model.
- **Understeer.** The identified car needs delta_ss(kappa, v) = atan(L kappa) + K_us(v) v^2 kappa
  to hold a curvature (mpc.vehicle). The kinematic model expects atan(L kappa). The wrapper
  removes the offset d_us = delta_ss - atan(L kappa) of the reference at the predicted position
  from the measured steering: the inner controller sees the steering of the kinematic car it
  models. It adds the offset's rate of change, d_us(ahead) - d_us(now) over T_s, to the
  steering-rate command as feed-forward. In a steady turn the rear axle also crabs at the rear
  slip angle alpha_r = m v^2 kappa l_f / (L C_r(v)), so it travels at psi - alpha_r. The
  wrapper reports that direction as the heading, so that the Frenet model's e_y' = v sin(e_psi)
  holds for the real car.

With ``delay_s = 0`` and ``understeer = False`` the wrapper passes everything through
unchanged (tested).
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import replace

from mpc.controller import Command, Controller, MeasuredState, State, StepResult
from mpc.reference import Trajectory
from mpc.vehicle import SAV, VehicleParams


class DelayUndersteerCompensator:
    """Wrap ``inner`` (any Controller) with delay prediction and understeer feed-forward."""

    def __init__(
        self,
        inner: Controller,
        traj: Trajectory,
        ts: float = 0.1,
        delay_s: float = 0.2,
        understeer: bool = True,
        vehicle: VehicleParams = SAV,
        delta_max_rad: float = 0.7,
        w_max_radps: float = 3.0,
    ) -> None:
        self.inner = inner
        self.name = inner.name
        self.traj = traj
        self.ts = ts
        self.delay_s = float(delay_s)
        self.understeer = understeer
        self.vehicle = vehicle
        self.delta_max = delta_max_rad
        self.w_max = w_max_radps
        self._n_pipe = math.ceil(self.delay_s / ts - 1e-9)
        self.reset()

    def reset(self, state: MeasuredState | None = None) -> None:
        self._pipe: deque[Command] = deque(maxlen=max(self._n_pipe, 1))
        self._s_hint: float | None = None
        self.inner.reset(state)

    def _offset(self, s: float) -> float:
        """d_us at arc length s: identified steady-state steering minus atan(L kappa)."""
        if not self.understeer:
            return 0.0
        v, k, _ = self.traj.speed_curvature(s)
        vp = self.vehicle
        return float(vp.understeer_gradient(v)) * v * v * k

    def _rear_slip(self, s: float) -> float:
        """Steady-state rear slip angle (rad) of the identified car at arc length s.

        In a steady turn the rear tyres need F_yr = m v^2 kappa l_f / L, so they slip at
        alpha_r = F_yr / C_r(v). The rear axle then travels at psi - alpha_r, not along its
        heading psi as the kinematic model (and eq. 5) assume.
        """
        if not self.understeer:
            return 0.0
        v, k, _ = self.traj.speed_curvature(s)
        vp = self.vehicle
        _, c_r = vp.cornering_stiffness(v)
        return float(vp.mass_kg * v * v * k * vp.l_f_m / (vp.wheelbase_m * c_r))

    def _predict(self, st: MeasuredState) -> State:
        """The state after ``delay_s`` under the commands in the pipe (oldest first)."""
        x, y, psi, v, d = st.x_m, st.y_m, st.psi_rad, st.v_mps, st.delta_rad
        if self.delay_s <= 0.0 or not self._pipe:
            return State(x, y, psi, v, d)
        cmds = list(self._pipe)[-self._n_pipe:]
        # The command sent k periods ago acts over [t + delay - k Ts, ...]: over the next delay
        # seconds the commands still in the pipe act in order, each for one period (the oldest
        # one possibly for less).
        total = self.delay_s
        spans = []
        for i, c in enumerate(cmds):
            remaining = total - (len(cmds) - 1 - i) * self.ts
            spans.append((c, max(min(remaining, self.ts), 0.0)))
        dt_max = 0.05  # RK4 steps of at most 50 ms: the prediction spans 0.25 s
        L = self.vehicle.wheelbase_m
        # The speed moves little over the delay: one understeer gradient for the prediction.
        k_us = float(self.vehicle.understeer_gradient(v)) if self.understeer else 0.0
        def f(s, a_cmd, w_cmd):
            # Yaw rate of the understeering car: v kappa with kappa = tan(delta)/(L + K v^2)
            _, _, pp, vv, dd = s
            return (vv * math.cos(pp), vv * math.sin(pp),
                    vv * math.tan(dd) / (L + k_us * vv * vv), a_cmd, w_cmd)

        for c, span in spans:
            n = max(math.ceil(span / dt_max), 1) if span > 0 else 0
            h = span / n if n else 0.0
            u = (c.a_mps2, c.w_delta_radps)
            for _ in range(n):
                s0 = (x, y, psi, v, d)
                k1 = f(s0, *u)
                k2 = f(tuple(a + 0.5 * h * b for a, b in zip(s0, k1, strict=True)), *u)
                k3 = f(tuple(a + 0.5 * h * b for a, b in zip(s0, k2, strict=True)), *u)
                k4 = f(tuple(a + h * b for a, b in zip(s0, k3, strict=True)), *u)
                x, y, psi, v, d = (a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
                                   for a, b1, b2, b3, b4 in zip(s0, k1, k2, k3, k4, strict=True))
                d = min(max(d, -self.delta_max), self.delta_max)
                v = max(v, 0.0)
        return State(x, y, psi, v, d)

    def step(self, t_s: float, state: MeasuredState) -> tuple[Command, StepResult]:
        t0 = time.perf_counter()
        pred = self._predict(state)
        s = None
        if self.understeer:
            try:
                s = self.traj.project(pred.x_m, pred.y_m, pred.psi_rad, self._s_hint).s_m
                self._s_hint = s
            except ValueError:
                s = None
        off = self._offset(s) if s is not None else 0.0
        slip = self._rear_slip(s) if s is not None else 0.0
        # The inner controller sees a kinematic car: steering without the understeer offset,
        # and the heading of the rear axle's velocity rather than of the body.
        seen = replace(pred, delta_rad=pred.delta_rad - off, psi_rad=pred.psi_rad - slip)
        cmd, res = self.inner.step(t_s + self.delay_s, seen)
        w = cmd.w_delta_radps
        if s is not None:
            v_r = self.traj.speed_curvature(s)[0]
            w += (self._offset(s + v_r * self.ts) - off) / self.ts
        # The feed-forward must not push the command past the steering-rate limit.
        out = Command(cmd.a_mps2, min(max(w, -self.w_max), self.w_max))
        self._pipe.append(out)
        # The step time covers the whole wrapped step; the solve time stays the inner one's.
        res = replace(res, step_time_ms=1e3 * (time.perf_counter() - t0))
        return out, res
