"""Real-time-iteration NMPC (``nmpc-rti``): one Gauss-Newton SQP step per control tick.

It solves the same problem as :class:`mpc.nmpc.ipopt.NMPC` (eq. 2 with RK4, the same weights,
reference and limits), in the way acados users would. Each tick:

1. **Guess.** The previous plan, shifted by one period, is the linearisation point (X_bar, U_bar),
   with X_bar_0 set to the measurement. The first tick uses the reference with zero inputs.
2. **Linearise.** CasADi linearises the RK4 step at every stage in one mapped call:
   X_{j+1} ~ F(X_bar_j, U_bar_j) + A_j dX_j + B_j dU_j.
3. **Condense and solve.** The deviations (dX, dU) with dX_0 = 0 are condensed into a QP in dU
   alone. The errors are affine in X (mpc.nmpc.ipopt), so this QP's Gauss-Newton Hessian is exact.
   DAQP solves it, with the LPV MPC's backend and feasibility check (:mod:`mpc.qp.backends`).
4. **Update.** The full step is taken: U = U_bar + dU and X = X_bar + dX. u_0 is applied, and the
   plan is kept for the next tick's guess.

There is one QP per tick and no line search. The cost per tick is bounded: the point of RTI.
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
from mpc.nmpc.ipopt import NXC, physical_weights, rk4_casadi
from mpc.params import TABLE1, MPCParams
from mpc.qp.backends import QPProblem, make_backend
from mpc.reference.feasibility import check_consistency
from mpc.reference.horizon import path_horizon
from mpc.reference.trajectory import Trajectory


class NMPCRTI:
    """Gauss-Newton real-time iteration on eq. (2) (module docstring)."""

    def __init__(
        self, traj: Trajectory, params: MPCParams = TABLE1, backend: str = "daqp",
        name: str = "nmpc-rti", backend_options: dict | None = None,
    ) -> None:
        import casadi as ca

        self.traj = traj
        self.tracker = FrenetTracker(traj)  # the compensator may share it (mpc.frenet)
        self.params = params
        # The understeer angle the car needs beyond this model's (mpc.nmpc.ipopt's).
        self.steering_offset_rad = 0.0
        check_consistency(traj, params)
        self.name = name
        n = params.horizon
        self._n = n
        ts = params.ts
        f = kinematic_casadi(params.wheelbase_m)
        x = ca.SX.sym("x", NXC)
        u = ca.SX.sym("u", 2)
        xn = rk4_casadi(f, x, u, ts)
        lin = ca.Function("lin", [x, u], [xn, ca.jacobian(xn, x), ca.jacobian(xn, u)])
        self._lin = lin.map(n)
        self._Q, self._R = physical_weights(params)
        self._emax = np.asarray(params.e_max)
        self._umax = np.asarray(params.u_max) / ts
        self._du = np.asarray(params.du_max) / ts
        self._nu = 2 * n
        self._soft = bool(params.soft_error_box)
        self._ns = 4 if self._soft else 0
        self._nv = self._nu + self._ns
        m = self._nu + 4 * n * (2 if self._soft else 1)  # Delta-u rows, error rows
        self._qp = make_backend(backend, self._nv, m, False, **(backend_options or {}))
        d = np.eye(self._nu)
        d[2:, :-2] -= np.eye(self._nu - 2)
        self._D = d
        rdu = np.tile(np.asarray(params.r_du, dtype=float) * ts**2, n)  # eq. 11 units to SI
        self._rdu = rdu if np.any(rdu) else None
        self._sc = np.asarray(params.scaling)
        self._w1, self._w2 = params.slack_weights
        self.reset()

    def reset(self, state: MeasuredState | None = None) -> None:
        self.tracker.reset()
        self._X: NDArray | None = None  # (N+1, 5)
        self._U: NDArray | None = None  # (N, 2)
        self._fb = PlanFallback(self._umax, self._du)

    def step(self, t_s: float, state: MeasuredState) -> tuple[Command, StepResult]:
        t0 = time.perf_counter()
        n = self._n
        p = self.params
        try:
            fp = self.tracker.track(state.x_m, state.y_m, state.psi_rad)
        except FrenetError as exc:
            return self._fallback(t0, Status.FAILED, 0.0, math.nan, math.nan, math.nan,
                                  math.nan, str(exc))
        s, v, k = path_horizon(self.traj, fp.s_m, n, p.ts)
        r = self.traj.sample(s)
        ref = np.column_stack([r.x_m, r.y_m, r.psi_rad, v, np.arctan(p.wheelbase_m * k)])
        psi = float(ref[0, 2]) + fp.e_psi_rad
        x0 = np.array([state.x_m, state.y_m, psi, state.v_mps, state.delta_rad])
        # 1. linearisation point
        if self._X is None:
            Xb, Ub = ref.copy(), np.zeros((n, 2))
        else:
            Xb = np.vstack([self._X[1:], self._X[-1:]])
            Ub = np.vstack([self._U[1:], self._U[-1:]])
        Xb[0] = x0
        # 2. linearise the RK4 step at every stage (one mapped CasADi call)
        Fx, Aj, Bj = self._lin(Xb[:-1].T, Ub.T)
        Fx = np.array(Fx).T  # (N, 5)
        Aj = np.array(Aj).reshape(NXC, n, NXC).transpose(1, 0, 2)  # (N, 5, 5)
        Bj = np.array(Bj).reshape(NXC, n, 2).transpose(1, 0, 2)  # (N, 5, 2)
        # dX_{j+1} = A_j dX_j + B_j dU_j + d_j, with dX_0 = 0 and d_j = F_j - X_bar_{j+1}
        dres = Fx - Xb[1:]
        Gam = np.zeros((n, NXC, self._nu))
        off = np.zeros((n, NXC))
        Gam[0, :, :2] = Bj[0]
        off[0] = dres[0]
        for j in range(1, n):
            Gam[j, :, : 2 * j] = Aj[j] @ Gam[j - 1, :, : 2 * j]
            Gam[j, :, 2 * j : 2 * j + 2] = Bj[j]
            off[j] = Aj[j] @ off[j - 1] + dres[j]
        # 3. errors e_j = E_j X_j - r_j (affine), cost and constraints in dU
        c, sn = np.cos(ref[1:, 2]), np.sin(ref[1:, 2])
        E = np.zeros((n, 4, NXC))
        E[:, 0, 0], E[:, 0, 1] = -sn, c
        E[:, 1, 2] = E[:, 2, 3] = E[:, 3, 4] = 1.0
        Xlin = Xb[1:] + off  # X_{1..N} at dU = 0
        e0 = np.einsum("jab,jb->ja", E, Xlin)
        e0[:, 0] -= -sn * ref[1:, 0] + c * ref[1:, 1]
        e0[:, 1:] -= ref[1:, 2:]
        Je = np.einsum("jab,jbk->jak", E, Gam).reshape(4 * n, self._nu)
        e0f = e0.reshape(-1)
        qd = np.tile(np.diag(self._Q), n)
        rd = np.tile(np.diag(self._R), n)
        ub_flat = Ub.reshape(-1)
        H = 2.0 * (Je.T @ (qd[:, None] * Je))
        H[np.diag_indices_from(H)] += 2.0 * rd
        f = 2.0 * (Je.T @ (qd * e0f) + rd * ub_flat)
        if self._rdu is not None:
            # The input-change weight of mpc.nmpc.ipopt: (D U - e)' Rdu (D U - e), U = U_bar + dU,
            # e = (u_prev, 0, ...).
            res = self._D @ ub_flat
            res[:2] -= self._fb.u_prev
            H += 2.0 * self._D.T @ (self._rdu[:, None] * self._D)
            f += 2.0 * self._D.T @ (self._rdu * res)
        H = 0.5 * (H + H.T)
        lb = np.tile(-self._umax, n) - ub_flat
        ub = np.tile(self._umax, n) - ub_flat
        du = np.tile(self._du, n)
        Dub = self._D @ ub_flat
        lo_du, up_du = -du - Dub, du - Dub
        lo_du[:2] += self._fb.u_prev
        up_du[:2] += self._fb.u_prev
        emax = np.tile(self._emax, n)
        if self.params.steering_room:
            # The steering's own room, as mpc.nmpc.ipopt's (MPCParams.steering_room).
            room = self.params.delta_max_rad - np.abs(ref[1:, 4] + self.steering_offset_rad)
            emax[3::4] = np.maximum(self._emax[3], room)
        if self._soft:
            # |e| <= e_max + S eps (the LPV MPC's soft box in physical units), eps >= 0
            ns = self._ns
            Se = np.tile(np.diag(self._sc), (n, 1))
            C = np.block([[self._D, np.zeros((self._nu, ns))], [Je, -Se], [-Je, -Se]])
            inf = np.full(4 * n, -np.inf)
            lo = np.concatenate([lo_du, inf, inf])
            up = np.concatenate([up_du, emax - e0f, emax + e0f])
            Hf = np.zeros((self._nv, self._nv))
            Hf[: self._nu, : self._nu] = H
            Hf[self._nu :, self._nu :] = 2.0 * self._w2 * np.eye(ns)
            H = Hf
            f = np.concatenate([f, np.full(ns, self._w1)])
            lb = np.concatenate([lb, np.zeros(ns)])
            ub = np.concatenate([ub, np.full(ns, np.inf)])
        else:
            C = np.vstack([self._D, Je])
            lo = np.concatenate([lo_du, -emax - e0f])
            up = np.concatenate([up_du, emax - e0f])
        try:
            sol = self._qp.solve(QPProblem(H, f, lb, ub, C, lo, up))
        except (ValueError, RuntimeError, np.linalg.LinAlgError) as exc:
            return self._fallback(t0, Status.FAILED, 0.0, fp.s_m, fp.e_y_m, fp.e_psi_rad,
                                  float(v[0]), f"{type(exc).__name__}: {exc}")
        if not sol.status.usable:
            self._X = self._U = None
            return self._fallback(t0, sol.status, sol.solve_time_s * 1e3, fp.s_m, fp.e_y_m,
                                  fp.e_psi_rad, float(v[0]), sol.message)
        dU = sol.x[: self._nu]
        # 4. full step
        U = Ub + dU.reshape(n, 2)
        X = np.vstack([x0, Xlin + (Gam @ dU).reshape(n, NXC)])
        self._X, self._U = X, U
        u0 = self._fb.accept(U)
        res = StepResult(
            status=sol.status, fallback=Fallback.NONE, solve_time_ms=sol.solve_time_s * 1e3,
            step_time_ms=(time.perf_counter() - t0) * 1e3, iterations=sol.iterations,
            s_m=fp.s_m, e_y_m=fp.e_y_m, e_psi_rad=fp.e_psi_rad, v_ref_mps=float(v[0]),
            predicted_states=X, predicted_inputs=U, message=sol.message,
        )
        return Command(float(u0[0]), float(u0[1])), res

    def _fallback(self, t0, status, solve_ms, s, e_y, e_psi, v_ref, message):
        return fallback_step(self._fb, t0, status, solve_ms, 0, s, e_y, e_psi, v_ref, message)
