"""The NMPC benchmark (the paper's section 5): CasADi + IPOPT on the Cartesian kinematic model.

The same problem as the LPV MPC, solved as a nonlinear program:

- **Model:** eq. (2) (:func:`mpc.models.kinematic_casadi`), discretised with one RK4 step per
  control period T_s, over the same horizon N. Multiple shooting: the states X_0..X_N and inputs
  U_0..U_{N-1} are all decision variables, and X_0 equals the measurement.
- **Reference:** the same points as the LPV MPC's (:func:`mpc.reference.horizon.path_horizon`):
  r_j = (x_r, y_r, psi_r, v_r, delta_r) at s_j, with delta_r = atan(L kappa), the steady
  steering of eq. (2).
- **Errors:**
  - e_y,j = -sin(psi_r) (x - x_r) + cos(psi_r) (y - y_r), the lateral error about the
    reference normal, linear in (x, y);
  - e_psi,j = psi - psi_r, with psi unwrapped against the reference;
  - the speed and steering errors.
- **Cost:** the LPV MPC's weights mapped to physical units through the scaling S. The state
  weight on (e_y, e_psi, e_v, e_delta) is S^-1 Q S^-1 (Q acts on scaled errors). The input
  weight on (a, w_delta) is T_s^2 R (R acts on eq. 11's u = T_s (a, w_delta)). So the two
  controllers minimise the same number for the same plan.
- **Constraints:** the same input box, Delta-u (including the first move from the last applied
  input) and error box |e_j| <= e_max for j = 1..N. The error box is soft or hard as in the LPV
  MPC (``MPCParams.soft_error_box``), with the same slacks and weights in scaled units. There
  are no terminal ingredients, as in the paper.
- **Solver:** built once with ``expand=True`` (SX, fast) by default, silent. The measurement and
  the reference are parameters. The warm start is the shifted previous primal and dual solution.
  The solve time is IPOPT's own wall time; the step time covers the whole step. IPOPT's return
  status is mapped to :class:`mpc.controller.Status`. A failed solve falls back to the shifted
  plan, then a stop, and is counted, never raised.
"""

from __future__ import annotations

import math
import time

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
from mpc.models import kinematic_casadi
from mpc.params import TABLE1, MPCParams
from mpc.reference.feasibility import check_consistency
from mpc.reference.horizon import path_horizon
from mpc.reference.trajectory import Trajectory

NXC = 5  # x, y, psi, v, delta

_IPOPT_STATUS = {
    "Solve_Succeeded": Status.OPTIMAL,
    "Solved_To_Acceptable_Level": Status.INACCURATE,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Maximum_Iterations_Exceeded": Status.MAX_ITERATIONS,
    "Maximum_CpuTime_Exceeded": Status.MAX_ITERATIONS,
    "Maximum_WallTime_Exceeded": Status.MAX_ITERATIONS,
}


def ipopt_status(return_status: str) -> Status:
    return _IPOPT_STATUS.get(return_status, Status.FAILED)


def physical_weights(params: MPCParams) -> tuple[NDArray, NDArray]:
    """Q on (e_y, e_psi, e_v, e_delta) in SI and R on (a, w_delta): S^-1 Q S^-1 and T_s^2 R."""
    s = np.asarray(params.scaling)
    return np.diag(np.asarray(params.q) / s**2), np.diag(np.asarray(params.r) * params.ts**2)


def rk4_casadi(f, x, u, dt):
    k1 = f(x, u)
    k2 = f(x + 0.5 * dt * k1, u)
    k3 = f(x + 0.5 * dt * k2, u)
    k4 = f(x + dt * k3, u)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


class NMPC:
    """CasADi + IPOPT NMPC on eq. (2) (module docstring). Controller name ``nmpc``."""

    def __init__(
        self,
        traj: Trajectory,
        params: MPCParams = TABLE1,
        expand: bool = True,
        max_iter: int = 200,
        max_wall_s: float | None = None,
        name: str | None = None,
    ) -> None:
        import casadi as ca

        self.traj = traj
        self.tracker = FrenetTracker(traj)  # the compensator may share it (mpc.frenet)
        self.params = params
        check_consistency(traj, params)
        self.name = name or ("nmpc" if expand else "nmpc-noexpand")
        # The steering angle (rad) the car needs beyond this model's in the turn ahead, its
        # understeer: the plant's compensation sets it each step, and the steering's room
        # (MPCParams.steering_room) leaves it for the car. 0 without the compensation.
        self.steering_offset_rad = 0.0
        n = params.horizon
        ts = params.ts
        self._n = n
        L = params.wheelbase_m
        f = kinematic_casadi(L)
        X = ca.MX.sym("X", NXC, n + 1)
        U = ca.MX.sym("U", 2, n)
        soft = bool(params.soft_error_box)
        self._soft = soft
        ns = 4 if soft else 0
        self._ns = ns
        eps = ca.MX.sym("eps", ns)  # slacks of the error box, scaled units as in the LPV MPC
        sc = np.asarray(params.scaling)
        # x0, reference r_0..r_N, u_prev, the understeer angle the car needs beyond this
        # model's (steering_offset_rad)
        P = ca.MX.sym("P", NXC + NXC * (n + 1) + 3)
        x0 = P[:NXC]
        ref = ca.reshape(P[NXC : NXC + NXC * (n + 1)], NXC, n + 1)
        u_prev = P[-3:-1]
        offset = P[-1]
        Qp, Rp = physical_weights(params)
        Rdu = np.diag(np.asarray(params.r_du) * ts**2)  # eq. 11 units to (a, w_delta)
        cost = 0
        g = [X[:, 0] - x0]
        lbg = [np.zeros(NXC)]
        ubg = [np.zeros(NXC)]
        emax = np.asarray(params.e_max)
        du = np.asarray(params.du_max) / ts
        for j in range(n):
            g.append(X[:, j + 1] - rk4_casadi(f, X[:, j], U[:, j], ts))
            lbg.append(np.zeros(NXC))
            ubg.append(np.zeros(NXC))
            prev = u_prev if j == 0 else U[:, j - 1]
            g.append(U[:, j] - prev)
            lbg.append(-du)
            ubg.append(du)
            cost += ca.mtimes([U[:, j].T, Rp, U[:, j]])
            if np.any(np.asarray(params.r_du)):  # the same input-change weight as the LPV MPC
                cost += ca.mtimes([(U[:, j] - prev).T, Rdu, U[:, j] - prev])
        for j in range(1, n + 1):
            xr, yr, pr, vr, dr = (ref[i, j] for i in range(NXC))
            e = ca.vertcat(
                -ca.sin(pr) * (X[0, j] - xr) + ca.cos(pr) * (X[1, j] - yr),
                X[2, j] - pr,
                X[3, j] - vr,
                X[4, j] - dr,
            )
            # Q on every stage j = 1..N: no terminal ingredients, as in the paper.
            cost += ca.mtimes([e.T, Qp, e])
            if params.steering_room:
                # The steering's own room as the LPV MPC's (MPCParams.steering_room): |delta_j -
                # delta_r,j| <= delta_max - |delta_r,j + offset|. The bound depends on the
                # reference (a parameter), so it moves into g: e - box <= 0 <= e + box.
                box = ca.vertcat(*emax[:3],
                                 ca.fmax(emax[3], params.delta_max_rad - ca.fabs(dr + offset)))
                hi, lo, hi_max, lo_min = e - box, e + box, np.zeros(4), np.zeros(4)
            else:
                hi, lo, hi_max, lo_min = e, e, emax, -emax
            if soft:  # |e| <= e_max + S eps, the LPV MPC's soft box in physical units
                g += [hi - sc * eps, lo + sc * eps]
                lbg += [np.full(4, -np.inf), lo_min]
                ubg += [hi_max, np.full(4, np.inf)]
            elif params.steering_room:
                g += [hi, lo]
                lbg += [np.full(4, -np.inf), lo_min]
                ubg += [hi_max, np.full(4, np.inf)]
            else:
                g.append(e)
                lbg.append(-emax)
                ubg.append(emax)
        if soft:
            w1, w2 = params.slack_weights
            cost += w1 * ca.sum1(eps) + w2 * ca.sumsqr(eps)
        w = ca.veccat(X, U, eps) if soft else ca.veccat(X, U)
        nlp = {"x": w, "f": cost, "g": ca.vertcat(*g), "p": P}
        opts = {
            "expand": expand,
            "print_time": False,
            # Without it casadi (3.8) leaves t_wall_total out of the stats, and the solve time
            # would be the whole step's: with it, the solve time is IPOPT's own.
            "record_time": True,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": max_iter,
            "ipopt.linear_solver": "mumps",
            "ipopt.tol": 1e-8,
            "ipopt.acceptable_tol": 1e-5,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-9,
            "ipopt.warm_start_mult_bound_push": 1e-9,
            "ipopt.mu_init": 1e-4,
        }
        if max_wall_s is not None:
            opts["ipopt.max_wall_time"] = float(max_wall_s)
        self._solver = ca.nlpsol("nmpc", "ipopt", nlp, opts)
        self._lbg = np.concatenate(lbg)
        self._ubg = np.concatenate(ubg)
        nw = NXC * (n + 1) + 2 * n + ns
        self._nw = nw
        umax = np.asarray(params.u_max) / ts
        lbx = np.full(nw, -np.inf)
        ubx = np.full(nw, np.inf)
        k0, k1 = NXC * (n + 1), NXC * (n + 1) + 2 * n
        lbx[k0:k1] = np.tile(-umax, n)
        ubx[k0:k1] = np.tile(umax, n)
        lbx[k1:] = 0.0
        self._lbx, self._ubx = lbx, ubx
        self._umax, self._du = umax, du
        self.reset()

    def reset(self, state: MeasuredState | None = None) -> None:
        self.tracker.reset()
        self._w: NDArray | None = None
        self._lam_x: NDArray | None = None
        self._lam_g: NDArray | None = None
        self._fb = PlanFallback(self._umax, self._du)  # physical units

    def _reference(self, s0: float) -> tuple[NDArray, NDArray]:
        p = self.params
        s, v, k = path_horizon(self.traj, s0, self._n, p.ts)
        r = self.traj.sample(s)
        ref = np.vstack([r.x_m, r.y_m, r.psi_rad, v, np.arctan(p.wheelbase_m * k)])
        return ref, v

    def step(self, t_s: float, state: MeasuredState) -> tuple[Command, StepResult]:
        t0 = time.perf_counter()
        n = self._n
        try:
            fp = self.tracker.track(state.x_m, state.y_m, state.psi_rad)
        except FrenetError as exc:
            return self._fallback(t0, Status.FAILED, 0.0, 0, math.nan, math.nan, math.nan,
                                  math.nan, str(exc))
        ref, v_r = self._reference(fp.s_m)
        # psi unwrapped against the reference heading, so e_psi is small and continuous.
        psi = float(ref[2, 0]) + fp.e_psi_rad
        x0 = np.array([state.x_m, state.y_m, psi, state.v_mps, state.delta_rad])
        p = np.concatenate([x0, ref.T.reshape(-1), self._fb.u_prev, [self.steering_offset_rad]])
        w0 = self._initial_guess(x0, ref)
        args = {"x0": w0, "p": p, "lbx": self._lbx, "ubx": self._ubx, "lbg": self._lbg,
                "ubg": self._ubg}
        if self._lam_g is not None:
            args["lam_x0"], args["lam_g0"] = self._shifted_duals()
        try:
            sol = self._solver(**args)
            stats = self._solver.stats()
            status = ipopt_status(stats.get("return_status", ""))
            solve_ms = 1e3 * float(stats.get("t_wall_total", time.perf_counter() - t0))
            iters = int(stats.get("iter_count", 0))
            message = str(stats.get("return_status", ""))
        except RuntimeError as exc:
            status, solve_ms, iters, message = Status.FAILED, 0.0, 0, str(exc)
        if not status.usable:
            self._lam_g = self._lam_x = None
            return self._fallback(t0, status, solve_ms, iters, fp.s_m, fp.e_y_m, fp.e_psi_rad,
                                  float(v_r[0]), message)
        w = np.array(sol["x"]).ravel()
        self._w = w
        self._lam_x = np.array(sol["lam_x"]).ravel()
        self._lam_g = np.array(sol["lam_g"]).ravel()
        X = w[: NXC * (n + 1)].reshape(n + 1, NXC)
        Umat = w[NXC * (n + 1) : NXC * (n + 1) + 2 * n].reshape(n, 2)
        u0 = self._fb.accept(Umat)
        res = StepResult(
            status=status,
            fallback=Fallback.NONE,
            solve_time_ms=solve_ms,
            step_time_ms=(time.perf_counter() - t0) * 1e3,
            iterations=iters,
            s_m=fp.s_m,
            e_y_m=fp.e_y_m,
            e_psi_rad=fp.e_psi_rad,
            v_ref_mps=float(v_r[0]),
            predicted_states=X,
            predicted_inputs=Umat,
            message=message,
        )
        return Command(float(u0[0]), float(u0[1])), res

    def _initial_guess(self, x0: NDArray, ref: NDArray) -> NDArray:
        """The previous solution shifted by one period; the reference on the first step."""
        n = self._n
        if self._w is None:
            X = ref.T.copy()
            X[0] = x0
            U = np.zeros((n, 2))
        else:
            Xp = self._w[: NXC * (n + 1)].reshape(n + 1, NXC)
            Up = self._w[NXC * (n + 1) : NXC * (n + 1) + 2 * n].reshape(n, 2)
            X = np.vstack([Xp[1:], Xp[-1:]])
            X[0] = x0
            U = np.vstack([Up[1:], Up[-1:]])
        return np.concatenate([X.reshape(-1), U.reshape(-1), np.zeros(self._ns)])

    def _shifted_duals(self) -> tuple[NDArray, NDArray]:
        """The previous multipliers moved one stage on, the last stage repeated.

        g is laid out as: the initial condition (5); then per stage, the dynamics (5) and
        Delta-u (2); then per stage, the error box (4, or 8 with the soft box). x is laid out as
        X (5 per stage), then U (2 per stage), then the slacks (kept).
        """
        n = self._n

        def shift(block: NDArray, width: int) -> NDArray:
            b = block.reshape(-1, width)
            return np.vstack([b[1:], b[-1:]]).reshape(-1)

        lg = self._lam_g
        i0, i1 = NXC, NXC + 7 * n
        lam_g = np.concatenate([lg[:i0], shift(lg[i0:i1], 7),
                                shift(lg[i1:], 8 if self._soft else 4)])
        lx = self._lam_x
        k, k2 = NXC * (n + 1), NXC * (n + 1) + 2 * n
        lam_x = np.concatenate([shift(lx[:k], NXC), shift(lx[k:k2], 2), lx[k2:]])
        return lam_x, lam_g

    def _fallback(self, t0, status, solve_ms, iters, s, e_y, e_psi, v_ref, message):
        self._w = None  # the next solve starts from the reference again
        return fallback_step(self._fb, t0, status, solve_ms, iters, s, e_y, e_psi, v_ref, message)
