"""A complete plug-in controller: lateral state feedback on the Frenet errors, PI on speed.

Copy this file to start your own. The testbed builds it with ``make(reference, params)`` and
then, every control period (``params.ts`` = 0.1 s), calls ``step(t_s, state)``:

- ``reference`` is an ``mpc.reference.trajectory.Trajectory``: ``speed_curvature(s)`` gives v_r
  (m/s), kappa (1/m) and dkappa/ds at arc length s (m), ``sample(s)`` the pose there;
- ``params`` is an ``mpc.params.MPCParams``: the car's limits |a| <= u_max[0] / ts (m/s^2),
  |w_delta| <= u_max[1] / ts (rad/s), |delta| <= delta_max_rad, the wheelbase (m);
- ``state`` has x_m, y_m (rear axle, m), psi_rad, v_mps, delta_rad (and, when the plant
  measures them, yaw_rate_radps and v_y_mps; they may be None);
- ``step`` returns ``(Command(a_mps2, w_delta_radps), StepResult(...))`` and never raises,
  sleeps, prints or keeps a clock of its own: the runner owns time.

The law: delta* = atan(L kappa) - k_y e_y - k_psi e_psi (the curvature's steady steering plus
feedback on the lateral and heading errors), reached in one period by the steering rate
w = (delta* - delta) / ts; a = k_p (v_r - v) + k_i int (v_r - v) dt. Both clipped to the limits.
"""

from __future__ import annotations

import math
import time

from mpc.controller import Command, Fallback, Status, StepResult
from mpc.frenet import FrenetError, FrenetTracker


class LateralFeedback:
    """State feedback on (e_y, e_psi) with the curvature's feed-forward; PI speed loop."""

    def __init__(self, reference, params, k_y_1pm: float = 1.5, k_psi: float = 1.2,
                 k_p: float = 1.5, k_i: float = 0.3) -> None:
        self.reference, self.params = reference, params
        self.k_y, self.k_psi, self.k_p, self.k_i = k_y_1pm, k_psi, k_p, k_i
        self.tracker = FrenetTracker(reference)  # the Frenet projection, near the last one
        self.a_max = params.u_max[0] / params.ts
        self.w_max = params.u_max[1] / params.ts
        self.reset(None)

    def reset(self, state) -> None:
        self.tracker.reset()
        self.integral = 0.0

    def step(self, t_s: float, state) -> tuple[Command, StepResult]:
        t0 = time.perf_counter()
        ts, L = self.params.ts, self.params.wheelbase_m
        try:
            fp = self.tracker.track(state.x_m, state.y_m, state.psi_rad)
        except FrenetError as exc:  # no projection: brake with the wheel held, and say so
            ms = 1e3 * (time.perf_counter() - t0)
            return Command(-0.5 * self.a_max, 0.0), StepResult(
                status=Status.FAILED, fallback=Fallback.STOP, solve_time_ms=0.0,
                step_time_ms=ms, iterations=0, s_m=math.nan, e_y_m=math.nan,
                e_psi_rad=math.nan, v_ref_mps=math.nan, message=str(exc))
        v_r, kappa, _ = self.reference.speed_curvature(fp.s_m)
        e_v = v_r - state.v_mps
        a = self.k_p * e_v + self.k_i * self.integral
        if abs(a) < self.a_max:
            self.integral += e_v * ts  # anti-windup: no integration while saturated
        a = max(-self.a_max, min(self.a_max, a))
        delta_star = math.atan(L * kappa) - self.k_y * fp.e_y_m - self.k_psi * fp.e_psi_rad
        delta_star = max(-self.params.delta_max_rad, min(self.params.delta_max_rad, delta_star))
        w = max(-self.w_max, min(self.w_max, (delta_star - state.delta_rad) / ts))
        ms = 1e3 * (time.perf_counter() - t0)
        return Command(a, w), StepResult(
            status=Status.OPTIMAL, fallback=Fallback.NONE, solve_time_ms=ms, step_time_ms=ms,
            iterations=0, s_m=fp.s_m, e_y_m=fp.e_y_m, e_psi_rad=fp.e_psi_rad, v_ref_mps=v_r)


def make(reference, params) -> LateralFeedback:
    """The factory the testbed calls: ``--controllers sav_plugin_example.controller:make``,
    or ``example-feedback`` once this package is installed (its entry point)."""
    return LateralFeedback(reference, params)
