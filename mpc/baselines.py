"""Classic tracking baselines beside the MPCs: pure pursuit, Stanley and an LQR on the LPV model.

They answer a reader's first question about any MPC comparison: how much better than a classic
tracker is it? Each follows the controller interface of :mod:`mpc.controller` (built as
``Class(reference, params)``, ``reset(state)``, ``step(t_s, state) -> (Command, StepResult)``),
so the testbed runs them in lockstep with the MPCs on identical plants, wrapped in the same
delay and understeer compensation (:mod:`mpc.compensation.compensator`).

Common to all three
===================
- **Limits** are the MPC's (``params``, eq. 11 units converted at the boundary):
  |a| <= a_max = u_max[0] / T_s (1 m/s^2), |w_delta| <= w_max = u_max[1] / T_s (3 rad/s), the
  per-period change of a at most du_max[0] / T_s (0.5 m/s^2), |delta| <= delta_max (0.7 rad).
  A command the law would put beyond a limit is clipped, and the step says so in its
  ``message`` ("saturated: a, w_delta, delta"); the runner counts every step at a limit
  (``saturated_steps`` in summary.json).
- **Steering** (pure pursuit, Stanley): the law gives a wheel angle delta*; the command is the
  rate that reaches it in one period, w_delta = (delta* - delta) / T_s, clipped. That is the
  kinematic model's deadbeat steering, the model the MPCs also predict with; the compensator
  hands the controller the steering expected when the command takes effect.
- **Speed** (pure pursuit, Stanley): a PI loop with feed-forward of the reference's
  acceleration, a = (v_r(s + v T_s) - v_r(s)) / T_s + k_p e_v + k_i int e_v dt, e_v = v_r - v,
  the integral frozen while a is clipped (anti-windup).
- **Status**: no optimisation is solved; ``solve_time_ms`` is the time to evaluate the law (its
  projection excluded) and the status ``optimal`` means the law was evaluated. A pose with no
  projection on the reference is ``failed`` with the shared fallback (mpc.controller).

The gains were chosen by measurement on the built-in scenarios (``python
scripts/tune_baselines.py``, docs/baselines.md): the values below minimise the mean over the
scenarios of max |e_y| on the ``sav`` plant with its compensation.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mpc.controller import (
    Command,
    Fallback,
    MeasuredState,
    PlanFallback,
    Status,
    StepResult,
    fallback_step,
)
from mpc.frenet import FrenetError, FrenetTracker
from mpc.models import Scaling, lpv_zoh, scheduling_rho2
from mpc.params import MPCParams
from mpc.reference.trajectory import FrenetPoint, Trajectory


@dataclass(frozen=True)
class SpeedGains:
    """The PI speed loop's gains: k_p (1/s) and k_i (1/s^2)."""

    k_p: float = 3.0
    k_i: float = 0.3


class _Baseline:
    """What the three share: projection, limits, speed loop, result (module docstring)."""

    name = "baseline"

    def __init__(self, traj: Trajectory, params: MPCParams,
                 speed: SpeedGains = SpeedGains()) -> None:
        self.traj, self.params, self.speed = traj, params, speed
        self.tracker = FrenetTracker(traj)
        ts = params.ts
        self.ts = ts
        self.a_max, self.w_max = params.u_max[0] / ts, params.u_max[1] / ts
        self.da_max = params.du_max[0] / ts  # per period, m/s^2
        self.dw_max = params.du_max[1] / ts  # per period, rad/s
        self.delta_max = params.delta_max_rad
        self._fb = PlanFallback(np.array([self.a_max, self.w_max]),
                                np.array([self.da_max, self.dw_max]))
        self.reset()

    def reset(self, state: MeasuredState | None = None) -> None:
        self.tracker.reset()
        self._fb.reset()
        self._integral = 0.0  # of the speed error, m
        self._extra_reset()

    def _extra_reset(self) -> None:
        pass

    def _accel(self, s: float, v: float, v_r: float) -> tuple[float, bool]:
        """The PI speed loop with feed-forward (module docstring); (a, clipped)."""
        ts, g = self.ts, self.speed
        v_ahead = self.traj.speed_curvature(s + max(v, 0.0) * ts)[0]
        e_v = v_r - v
        a = (v_ahead - v_r) / ts + g.k_p * e_v + g.k_i * (self._integral + e_v * ts)
        a, clipped = self._clip(a, 0)
        if not clipped:  # anti-windup: the integral moves only while the loop is not clipped
            self._integral += e_v * ts
        return a, clipped

    def _clip(self, u: float, i: int) -> tuple[float, bool]:
        """Input ``i`` (0: a, 1: w_delta) into its box and within its per-period change of the
        last applied one; (the value, whether it was clipped)."""
        u_max, du_max = (self.a_max, self.da_max) if i == 0 else (self.w_max, self.dw_max)
        prev = float(self._fb.u_prev[i])
        lo, hi = max(-u_max, prev - du_max), min(u_max, prev + du_max)
        return min(max(u, lo), hi), not lo <= u <= hi

    def _rate(self, delta_star: float, delta: float) -> tuple[float, list[str]]:
        """The steering rate reaching delta* in one period, clipped; what was clipped."""
        sat = []
        if abs(delta_star) > self.delta_max:
            sat.append("delta")
            delta_star = math.copysign(self.delta_max, delta_star)
        w, clipped = self._clip((delta_star - delta) / self.ts, 1)
        if clipped:
            sat.append("w_delta")
        return w, sat

    def _law(self, state: MeasuredState, fp: FrenetPoint, v_r: float
             ) -> tuple[float, float, list[str]]:
        """(a, w_delta, saturated) of one period; the subclass's control law."""
        raise NotImplementedError

    def step(self, t_s: float, state: MeasuredState) -> tuple[Command, StepResult]:
        t0 = time.perf_counter()
        try:
            fp = self.tracker.track(state.x_m, state.y_m, state.psi_rad)
        except FrenetError as exc:
            return fallback_step(self._fb, t0, Status.FAILED, 0.0, 0, math.nan, math.nan,
                                 math.nan, math.nan, str(exc))
        v_r = self.traj.speed_curvature(fp.s_m)[0]
        t1 = time.perf_counter()
        try:
            a, w, sat = self._law(state, fp, v_r)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            return fallback_step(self._fb, t0, Status.FAILED, 1e3 * (time.perf_counter() - t1),
                                 0, fp.s_m, fp.e_y_m, fp.e_psi_rad, v_r,
                                 f"{type(exc).__name__}: {exc}")
        solve_ms = 1e3 * (time.perf_counter() - t1)
        self._fb.accept(np.array([[a, w]]))
        res = StepResult(
            status=Status.OPTIMAL, fallback=Fallback.NONE, solve_time_ms=solve_ms,
            step_time_ms=1e3 * (time.perf_counter() - t0), iterations=0, s_m=fp.s_m,
            e_y_m=fp.e_y_m, e_psi_rad=fp.e_psi_rad, v_ref_mps=v_r,
            message=f"saturated: {', '.join(sat)}" if sat else "",
        )
        return Command(a, w), res


class PurePursuit(_Baseline):
    """Pure pursuit on the rear axle (Coulter 1992) with the PI speed loop.

    The goal point is the reference at arc length s + L_d ahead of the car's projection, with
    the look-ahead scheduled on speed, L_d = clip(l_0 + k_v v, l_min, l_max) (m); with alpha the
    angle from the heading to the goal point and l its distance, the wheel angle is
    delta* = atan(2 L sin(alpha) / l) (the arc through the goal point tangent to the heading).
    """

    name = "pure-pursuit"

    def __init__(self, traj: Trajectory, params: MPCParams, l0_m: float = 0.1,
                 k_v_s: float = 0.2, l_min_m: float = 0.05, l_max_m: float = 1.5,
                 speed: SpeedGains = SpeedGains()) -> None:
        self.l0_m, self.k_v_s, self.l_min_m, self.l_max_m = l0_m, k_v_s, l_min_m, l_max_m
        super().__init__(traj, params, speed)

    def lookahead_m(self, v_mps: float) -> float:
        return min(max(self.l0_m + self.k_v_s * v_mps, self.l_min_m), self.l_max_m)

    def _law(self, state, fp, v_r):
        a, a_sat = self._accel(fp.s_m, state.v_mps, v_r)
        goal = self.traj.sample(fp.s_m + self.lookahead_m(max(state.v_mps, 0.0)))
        dx, dy = float(goal.x_m) - state.x_m, float(goal.y_m) - state.y_m
        dist = math.hypot(dx, dy)
        alpha = math.atan2(dy, dx) - state.psi_rad
        delta_star = math.atan2(2.0 * self.params.wheelbase_m * math.sin(alpha), dist)
        w, sat = self._rate(delta_star, state.delta_rad)
        return a, w, (["a"] if a_sat else []) + sat


class Stanley(_Baseline):
    """The Stanley controller (Thrun et al. 2006) on the front axle, with the PI speed loop.

    With e_f the front axle's lateral error (m, positive left of the reference) and e_psi the
    heading error at its projection, delta* = atan(L kappa) - e_psi - atan(k e_f / (v_soft + v))
    (the curvature's steady steering as feed-forward; k in 1/s, v_soft in m/s keeps the gain
    finite at rest).
    """

    name = "stanley"

    def __init__(self, traj: Trajectory, params: MPCParams, k_1ps: float = 8.0,
                 v_soft_mps: float = 0.1, speed: SpeedGains = SpeedGains()) -> None:
        self.k_1ps, self.v_soft_mps = k_1ps, v_soft_mps
        self.front = FrenetTracker(traj)
        super().__init__(traj, params, speed)

    def _extra_reset(self) -> None:
        self.front.reset()

    def _law(self, state, fp, v_r):
        a, a_sat = self._accel(fp.s_m, state.v_mps, v_r)
        L = self.params.wheelbase_m
        c, s = math.cos(state.psi_rad), math.sin(state.psi_rad)
        ff = self.front.track(state.x_m + L * c, state.y_m + L * s, state.psi_rad)
        v = max(state.v_mps, 0.0)
        delta_star = (math.atan(L * ff.kappa_1pm) - ff.e_psi_rad
                      - math.atan(self.k_1ps * ff.e_y_m / (self.v_soft_mps + v)))
        w, sat = self._rate(delta_star, state.delta_rad)
        return a, w, (["a"] if a_sat else []) + sat


class LQRTracker(_Baseline):
    """An infinite-horizon LQR on the LPV MPC's own error model and cost, rescheduled every
    period: the MPC's unconstrained core.

    At each period's rho = (v_r(s), rho_2(kappa(s), e_y, e_psi)) (eqs. 9, 22-23) it takes the
    exact zero-order hold of eq. (10) (mpc.models.lpv_zoh), scaled as the MPC is (eqs. 12-15),
    and the MPC's stage cost: the weights Q and R (Table 1 or the tuned set) and its weight
    R_du on the input's change per period (``r_du``), which makes the state the scaled error z
    and the last input's deviation u~_prev, x_a = (z - z_ref, u~_prev), with the cost
    x_a' diag(Q, R_du) x_a + u~' (R + R_du) u~ - 2 u~' R_du u~_prev. It solves that discrete
    algebraic Riccati equation (with its cross term) and applies u = u_ff + u~, u~ = -K x_a, in
    eq. (11) units, with z_ref = S^-1 (0, 0, v_r, L kappa) and u_ff the reference's own change
    of v_r and L kappa over the period. With R_du = 0 it is the plain LQR on Q and R. It has
    the MPC's model and cost, but no constraints (its command is clipped afterwards), no
    preview beyond one period and no terminal ingredients: what the MPC adds to it is what
    those buy. The scheduled speed is kept at or above ``v_floor_mps`` (0.1 m/s): at rest the
    lateral errors are not controllable and the Riccati equation has no stabilising solution.
    """

    name = "lqr"

    def __init__(self, traj: Trajectory, params: MPCParams, v_floor_mps: float = 0.1) -> None:
        from scipy.linalg import solve_discrete_are  # imported when an LQR is built

        self._dare = solve_discrete_are
        self.v_floor_mps = v_floor_mps
        self._sc = Scaling(params.scaling)
        r, r_du = np.diag(params.r), np.diag(params.r_du)
        self._Qa = np.block([[np.diag(params.q), np.zeros((4, 2))], [np.zeros((2, 4)), r_du]])
        self._Ra = r + r_du
        self._Sa = np.vstack([np.zeros((4, 2)), -r_du])
        super().__init__(traj, params)

    def _extra_reset(self) -> None:
        self._u_dev = np.zeros(2)  # the last input's deviation from its feed-forward, eq. 11

    def model_steering_rad(self, kappa_1pm: float) -> float:
        """The wheel angle (rad) with which this controller's model holds curvature ``kappa``:
        L kappa, as the LPV MPC's (:meth:`mpc.lpv.controller.LPVMPC.model_steering_rad`)."""
        return self.params.wheelbase_m * kappa_1pm

    def gain(self, rho1: float, rho2: float) -> NDArray:
        """K (2 x 6, from the scaled errors and the last input's deviation to eq. 11 inputs) of
        the LQR at rho."""
        a, b = lpv_zoh(rho1, rho2, self.ts, self.params.wheelbase_m)
        A, B = self._sc.A(a), self._sc.B(b)
        Aa = np.block([[A, np.zeros((4, 2))], [np.zeros((2, 6))]])
        Ba = np.vstack([B, np.eye(2)])
        P = self._dare(Aa, Ba, self._Qa, self._Ra, s=self._Sa)
        return np.linalg.solve(self._Ra + Ba.T @ P @ Ba, Ba.T @ P @ Aa + self._Sa.T)

    def _law(self, state, fp, v_r):
        p, ts = self.params, self.ts
        L = p.wheelbase_m
        rho1 = max(v_r, self.v_floor_mps)
        rho2 = float(scheduling_rho2(fp.kappa_1pm, fp.e_y_m, fp.e_psi_rad))
        K = self.gain(rho1, rho2)
        s_next = fp.s_m + max(state.v_mps, 0.0) * ts
        v_next, k_next, _ = self.traj.speed_curvature(s_next)
        x = np.array([fp.e_y_m, fp.e_psi_rad, state.v_mps, state.delta_rad])
        x_ref = np.array([0.0, 0.0, v_r, L * fp.kappa_1pm])
        u_ff = np.array([v_next - v_r, L * (k_next - fp.kappa_1pm)])  # eq. (11) units
        u = u_ff - K @ np.concatenate([self._sc.to_scaled(x - x_ref), self._u_dev])
        a, w = float(u[0]) / ts, float(u[1]) / ts
        if not (math.isfinite(a) and math.isfinite(w)):
            raise ArithmeticError(f"non-finite LQR command at rho = ({rho1:.3g}, {rho2:.3g})")
        (a, a_sat), (w, w_sat) = self._clip(a, 0), self._clip(w, 1)
        self._u_dev = np.array([a * ts, w * ts]) - u_ff  # what was applied, clipped
        return a, w, [n for n, c in (("a", a_sat), ("w_delta", w_sat)) if c]


__all__ = ["LQRTracker", "PurePursuit", "SpeedGains", "Stanley"]
