"""The integrated longitudinal/lateral LPV MPC (the paper's section 4, eqs. 16-23).

At each control step, from the measured pose and speed:

1. **Frenet projection** (eqs. 3-4): s_bar, e_y and e_psi, and z0 = S^-1 (e_y, e_psi, v, delta)
   (eq. 12).
2. **Horizon along the path.** s_j+1 = s_j + T_s v_r(s_j), the reference speed advancing the
   car's own projection. The state has no along-track error, so the reference is followed in
   space at its speed profile. The reference state is z_ref,j = S^-1 (0, 0, v_r(s_j),
   L kappa(s_j)); L kappa is the steady-state steering of the LPV model.
3. **Scheduling** (eqs. 22-23): rho1_j = v_r(s_j), and
   rho2_j = kappa(s_j) cos(e_psi0) / (1 - kappa(s_j) e_y0), with the errors frozen at the
   measurement. With ``reschedule`` the plan is solved once more with rho from the predicted
   speeds and errors.
4. **Prediction and QP** (eqs. 13-14, 17-21). The predictions z_j+1 = A_z(rho_j) z_j + B_z u_j are
   condensed into z = Phi z0 + Gamma U. The cost is
   sum_{j<N} (e_j' Q e_j + u_j' R u_j) + e_N' P(rho_N) e_N, with e_j = z_j - z_ref,j.
   The constraints (eq. 17) are:
   - |e_j| <= e_max for j = 1..N;
   - |u_j| <= u_max;
   - |u_j - u_j-1| <= du_max, including the first move from the last applied input;
   - e_N' Pset(rho_N) e_N <= 1 (:mod:`mpc.lpv.terminal`), exactly (Clarabel, DAQP) or as a polytope
     inside it (OSQP).
5. **Output.** The first input in physical units, (a, w_delta) = u_0 / T_s (:mod:`mpc.models`).

The structure is built once; each step only fills in numbers, warm started from the shifted
previous plan. A failed or infeasible solve never raises. The controller applies the next input
of the previous plan (``Fallback.SHIFTED``). Once that plan is used up it brakes gently with the
steering held (``Fallback.STOP``). The result says which, and the runner counts it.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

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
from mpc.kernels import MPC_KERNELS
from mpc.lpv import qp_build
from mpc.lpv.prediction import Condensed, PredictionModel, scaled_system
from mpc.lpv.terminal import TerminalIngredients, synthesize
from mpc.models import NU, NX, Scaling, scheduling_rho2
from mpc.params import TABLE1, MPCParams
from mpc.qp.backends import BACKENDS, Ellipsoid, QPProblem, QPSolution, make_backend
from mpc.reference import horizon_compiled
from mpc.reference.feasibility import check_consistency
from mpc.reference.trajectory import Trajectory

TERMINAL_SETS = ("exact", "polytope", "none")

# The 24-cell: 24 vertices on the unit sphere of R^4, so this polytope lies inside the unit
# ball (|w_i| <= 1/sqrt 2 and |+-w_1 +-w_2 +-w_3 +-w_4| <= sqrt 2); its inradius is 1/sqrt 2.
_F24 = np.vstack([
    np.eye(4),
    np.array([[1, a, b, c] for a in (1, -1) for b in (1, -1) for c in (1, -1)], dtype=float),
])
_H24 = np.concatenate([np.full(4, 1 / math.sqrt(2)), np.full(8, math.sqrt(2))])
# Placeholders for the one-call build's unused arguments (the kernel's signature wants arrays).
_NO_Y = np.zeros((3, NX, NX))
_NO_BOX = np.zeros(2)
_NOT_PD = "the terminal set's Y(rho_N) is not positive definite"


class Schedule(NamedTuple):
    """The scheduling parameters over the horizon (eqs. 22-23), entries j = 0..N: the reference
    speed v_r (m/s) and curvature kappa (1/m) at s_j, rho1 = v_r and rho2."""

    v_r: NDArray
    kappa: NDArray
    rho1: NDArray
    rho2: NDArray
    s_m: NDArray | None = None  # the arc lengths s_j (m): the curvature offsets' (mean)


class TerminalAt(NamedTuple):
    """The terminal ingredients at rho_N: cost P (eq. 21), set matrix Pset and Y = Pset^-1
    (None without a certificate)."""

    P: NDArray | None
    Pset: NDArray | None
    Y: NDArray | None


class Plan(NamedTuple):
    """What a step keeps of its QP to read the solution: the condensed predictions, z_ref,0..N
    and the terminal set's matrix (None: no terminal set)."""

    prediction: Condensed
    z_ref: NDArray
    Pset: NDArray | None


class LPVMPC:
    """The LPV MPC controller (module docstring).

    ``backend``: "daqp", "osqp" or "clarabel". ``terminal_set``: "exact" (the ellipsoid; not
    for OSQP), "polytope" (the 24-cell inside it) or "none" (for oracle tests only). With
    ``terminal_cost=False`` and ``terminal_P`` given, that fixed matrix is the terminal cost
    instead (oracle tests against LQR). ``reschedule`` re-solves once with the parameters of
    the predicted plan.
    """

    def __init__(
        self,
        traj: Trajectory,
        params: MPCParams = TABLE1,
        terminal: TerminalIngredients | None = None,
        backend: str = "daqp",
        terminal_set: str | None = None,
        reschedule: bool = False,
        terminal_P: NDArray | None = None,
        name: str | None = None,
        backend_options: dict | None = None,
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"unknown QP backend {backend!r}; choose one of {', '.join(BACKENDS)}")
        if terminal_set is None:
            terminal_set = "polytope" if backend == "osqp" else "exact"
        if terminal_set not in TERMINAL_SETS:
            raise ValueError(f"terminal_set must be one of {TERMINAL_SETS}")
        if terminal_set == "exact" and backend == "osqp":
            raise ValueError("OSQP cannot take the terminal ellipsoid; use terminal_set='polytope'")
        self.traj = traj
        self.tracker = FrenetTracker(traj)  # the compensator may share it (mpc.frenet)
        self.params = params
        self.feasibility = check_consistency(traj, params)
        # The terminal certificate covers the parameters' whole operating envelope
        # (mpc.envelope); testbed reads it from disk, a bare LPVMPC solves its LMIs.
        self.terminal = terminal if terminal is not None or terminal_P is not None else (
            synthesize(params)
        )
        self.backend_name = backend
        self.terminal_set = terminal_set
        self.reschedule = reschedule
        self.name = name or (f"lpv-{backend}" if backend != "daqp" else "lpv")
        self._terminal_P = terminal_P
        n_h = params.horizon
        self._n = NU * n_h  # inputs U
        self._soft = bool(params.soft_error_box)
        self._ns = NX if self._soft else 0  # slacks of the error box, one per error component
        self._nv = self._n + self._ns
        self._model = PredictionModel(params)
        self._sc = Scaling(params.scaling)
        self._q = np.asarray(params.q)
        self._R = np.asarray(params.r)
        self._emax = params.e_max_scaled
        self._umax = np.asarray(params.u_max)
        self._dumax = np.asarray(params.du_max)
        n_err = NX * n_h * (2 if self._soft else 1)  # soft: upper and lower rows apart
        m = self._n + n_err + (len(_H24) if terminal_set == "polytope" else 0)
        self._m = m
        # The Delta-u and error box rows are rarely active: DAQP leaves them out until one is
        # violated. Each eager row costs DAQP a row of A R^-1 per solve, O(N^2) each: the
        # Delta-u rows eager took 1.2 (N = 40) to 1.4 (N = 80) times the CPU of lazy ones
        # (scripts/horizon_speed.py's states, interleaved), 1.03 times at N = 10.
        self._lazy = slice(0, self._n + n_err)
        # Each lazy row's place one period later: the same constraint one stage earlier (NU
        # Delta-u rows, NX rows of each error bound per stage), none at stage 0; DAQP starts
        # from the rows active at the last solves and these (mpc.qp.backends).
        shift = np.full(m, -1, dtype=np.int64)
        blocks = [(0, NU)] + [(self._n + b * NX * n_h, NX) for b in range(n_err // (NX * n_h))]
        for start, per in blocks:
            rows = np.arange(start + per, start + per * n_h)
            shift[rows] = rows - per
        self._lazy_shift = shift
        opts = dict(backend_options or {})
        if backend == "osqp":
            # OSQP's wall-clock cap: half the control period, unless the caller sets it (None:
            # no cap, as the tests do).
            opts.setdefault("time_limit_s", 0.5 * params.ts)
        self._qp = make_backend(backend, self._nv, m, terminal_set == "exact", **opts)
        # Delta-u rows: u_j - u_{j-1}; the first row is u_0 (bounded around the last input).
        d = np.eye(self._n)
        d[NU:, :-NU] -= np.eye(self._n - NU)
        self._D = d
        self._lb = np.concatenate([np.tile(-self._umax, n_h), np.zeros(self._ns)])
        self._ub = np.concatenate([np.tile(self._umax, n_h), np.full(self._ns, np.inf)])
        self._Rbar = np.tile(self._R, n_h)
        # The input-change weight: U' D' diag(r_du) D U - 2 r_du u_prev' u_0 (+ constant).
        r_du = np.tile(np.asarray(params.r_du, dtype=float), n_h)
        self._r_du0 = np.asarray(params.r_du, dtype=float)
        self._HDu = d.T @ (r_du[:, None] * d) if np.any(r_du) else None
        w1, w2 = params.slack_weights
        self._slack_f = np.full(self._ns, w1)
        self._slack_h = np.full(self._ns, 2.0 * w2)
        self._E = np.tile(np.eye(NX), (n_h, 1))  # error row -> its slack
        # Numbers that do not change between steps, kept ready (the step is the hot path).
        self._emax_t = np.tile(self._emax, n_h)
        # The steering row's room at each stage (MPCParams.steering_room), 0: e_max's; and the
        # understeer angle the car needs beyond this model's steering, which the room leaves
        # for it (steering_offset_rad, set by the plant's compensation each step).
        self._room = float(params.delta_max_rad) if params.steering_room else 0.0
        self._offset = np.zeros(1)
        self._du_t = np.tile(self._dumax, n_h)
        self._qs_t = np.tile(self._q, n_h - 1)
        self._C = np.zeros((m, self._nv))
        self._C[: self._n, : self._n] = d
        if self._soft:
            self._C[self._n : self._n + NX * n_h, self._n :] = -self._E
            self._C[self._n + NX * n_h : self._n + 2 * NX * n_h, self._n :] = -self._E
        # The compiled build (mpc.lpv.qp_build) writes into these, allocated once.
        nx_h = NX * n_h
        self._k = {"Phi": np.empty((n_h, NX, NX)), "G": np.empty((nx_h, self._n)),
                   "c": np.empty(nx_h), "Hu": np.empty((self._n, self._n)),
                   "fu": np.empty(self._n),
                   "HDu": self._HDu if self._HDu is not None else np.zeros((self._n, self._n)),
                   "zref": np.empty((n_h + 1, NX)), "Y": np.empty((NX, NX)),
                   "Pset": np.empty((NX, NX)), "P": np.empty((NX, NX)),
                   "lo": np.empty(m), "up": np.empty(m), "T": np.zeros((NX, self._nv)),
                   "H": np.zeros((self._nv, self._nv)),
                   "f": np.concatenate([np.zeros(self._n), self._slack_f])}
        self._k["H"][self._n:, self._n:] = np.diag(self._slack_h)
        # The numbers the one-call build (qp_build.lpv_step_qp) takes, contiguous, once.
        self._scale = np.ascontiguousarray(params.scaling, dtype=float)
        (a0, a1, a2), bz = scaled_system(params)
        self._a_terms = tuple(np.ascontiguousarray(x, dtype=float) for x in (a0, a1, a2, bz))
        self._P_fixed = (np.ascontiguousarray(terminal_P, dtype=float) if terminal_P is not None
                         else _NO_Y[0])
        if self.terminal is not None:
            self._Ys = np.ascontiguousarray(np.asarray(self.terminal.Y, dtype=float))
            self._rho_box = (np.asarray(self.terminal.box.rho_min, dtype=float),
                             np.asarray(self.terminal.box.rho_max, dtype=float))
        MPC_KERNELS.load()  # the compiled kernels loaded now, not in the loop
        self._one_call = self._one_call_setup()
        self.reset()

    # --------------------------------------------------------------------- state
    def model_steering_rad(self, kappa_1pm: float) -> float:
        """The wheel angle (rad) with which this controller's model holds curvature ``kappa``
        (1/m): eq. (10)'s yaw rate v delta / L (the small-angle form of eq. 5's v tan(delta) /
        L) needs L kappa, the reference steering of z_ref (mpc.lpv.qp_build). The plant's
        compensation hands the controller the car's steering less its offset to this angle
        (mpc.compensation.compensator)."""
        return self.params.wheelbase_m * kappa_1pm

    def reset(self, state: MeasuredState | None = None) -> None:
        """Forget the warm start, the previous plan and where the car was."""
        self.tracker.reset()
        self._fb = PlanFallback(self._umax, self._dumax)  # eq. (11) units

    @property
    def _u_prev(self) -> NDArray:
        """The last applied input, eq. (11) units."""
        return self._fb.u_prev

    @_u_prev.setter
    def _u_prev(self, u: NDArray) -> None:
        self._fb.u_prev = np.asarray(u, dtype=float)

    @property
    def _plan(self) -> NDArray | None:
        """The last optimal U (stacked), eq. (11) units."""
        return None if self._fb.plan is None else self._fb.plan.reshape(-1)

    # ---------------------------------------------------------------------- step
    def step(self, t_s: float, state: MeasuredState) -> tuple[Command, StepResult]:
        t0 = time.perf_counter()
        p = self.params
        try:
            fp = self.tracker.track(state.x_m, state.y_m, state.psi_rad)
        except FrenetError as exc:
            return self._fallback(t0, Status.FAILED, 0.0, 0, math.nan, math.nan, math.nan,
                                  math.nan, str(exc))
        x0 = np.array([fp.e_y_m, fp.e_psi_rad, state.v_mps, state.delta_rad])
        z0 = self._sc.to_scaled(x0)
        built = sched = None
        try:
            sched, built = self._schedule_build(fp.s_m, fp.e_y_m, fp.e_psi_rad, z0)
            sol, plan = self._solve_once(z0, sched, built=built)
        except (ValueError, RuntimeError, np.linalg.LinAlgError) as exc:
            # A solver or linear-algebra error is a failed step, counted, never raised.
            v_ref = float(sched.v_r[0]) if sched is not None else math.nan
            return self._fallback(t0, Status.FAILED, 0.0, 0, fp.s_m, fp.e_y_m, fp.e_psi_rad,
                                  v_ref, f"{type(exc).__name__}: {exc}")
        solve_s, iters = sol.solve_time_s, sol.iterations
        if self.reschedule and sol.status.usable:
            # Step 3's second pass: rho from the predicted speeds and errors of the first plan.
            xp = self._sc.to_physical(plan.prediction.states(z0, sol.x[: self._n]))
            sched2 = self._schedule(fp.s_m, xp[:, 0], xp[:, 1], speeds=xp[:, 2])
            try:
                sol2, plan2 = self._solve_once(z0, sched2, x_warm=sol.x)
            except (ValueError, RuntimeError, np.linalg.LinAlgError):
                sol2 = None  # keep the first solution
            if sol2 is not None:
                solve_s += sol2.solve_time_s
                iters += sol2.iterations
                if sol2.status.usable:
                    sol, plan, sched = sol2, plan2, sched2
        if not sol.status.usable:
            return self._fallback(t0, sol.status, solve_s * 1e3, iters, fp.s_m, fp.e_y_m,
                                  fp.e_psi_rad, float(sched.v_r[0]), sol.message)
        U = sol.x[: self._n]
        u0 = self._fb.accept(U.reshape(-1, NU))
        x_pred, term = self._read_plan(plan, z0, U)
        cmd = Command(float(u0[0] / p.ts), float(u0[1] / p.ts))
        res = StepResult(
            status=sol.status,
            fallback=Fallback.NONE,
            solve_time_ms=solve_s * 1e3,
            step_time_ms=(time.perf_counter() - t0) * 1e3,
            iterations=iters,
            s_m=fp.s_m,
            e_y_m=fp.e_y_m,
            e_psi_rad=fp.e_psi_rad,
            v_ref_mps=float(sched.v_r[0]),
            predicted_states=x_pred,
            predicted_inputs=U.reshape(-1, NU) / p.ts,
            terminal_value=term,
            message=sol.message,
        )
        return cmd, res

    # ------------------------------------------------------------------ pieces
    def _read_plan(self, plan: Plan, z0: NDArray, U: NDArray) -> tuple[NDArray, float]:
        """The predicted physical states x_0..x_N of the plan U and its terminal value
        e_N' Pset e_N (NaN without a terminal set), in one compiled call."""
        x_pred = np.empty((self.params.horizon + 1, NX))
        pr = plan.prediction
        term = qp_build.plan_states(pr.Phi, pr.G, z0, np.ascontiguousarray(U), plan.z_ref,
                                    plan.Pset if plan.Pset is not None else self._k["P"],
                                    plan.Pset is not None, self._scale, x_pred)
        return x_pred, term

    def _horizon(self, s0: float, speeds: NDArray | None = None):
        """Arc lengths s_0..s_N along the path, with v_r and the curvature there (step 2).

        With ``params.curvature == "mean"`` entry j < N of the curvature is its mean over
        [s_j, s_j+1]: the reference heading's change over the period divided by its length.
        Frozen over the period (eq. 23), that turns the predicted reference heading by exactly
        the path's turn; kappa(s_j) alone lags it by half a period where the curvature changes.
        Entry N, for the terminal parameter, stays kappa(s_N).

        Without ``speeds`` (the time law's horizon, every step's) in one compiled call
        (:func:`mpc.reference.horizon_compiled.lpv_horizon`); with the predicted speeds of a plan (a
        rescheduled step's second pass) stepped by them
        (:func:`mpc.reference.horizon_compiled.lpv_horizon_speeds`).
        """
        t, p = self.traj, self.params
        n1 = p.horizon + 1
        s, v, k = np.empty(n1), np.empty(n1), np.empty(n1)
        mean = p.curvature == "mean"
        if speeds is None:
            horizon_compiled.lpv_horizon(
                float(s0), p.horizon, p.ts, t.t, t.v, t.dv, t.kappa, t.dkappa, t.psi,
                t._cell_acc, t.ds_m, t.length_m, t.closed, mean, s, v, k)
        else:
            horizon_compiled.lpv_horizon_speeds(
                float(s0), p.horizon, p.ts, np.ascontiguousarray(speeds, dtype=float), t.v,
                t.dv, t.kappa, t.dkappa, t.psi, t.ds_m, t.length_m, t.closed, mean, s, v, k)
        return s, v, k

    def _schedule(self, s0: float, e_y: float | NDArray, e_psi: float | NDArray,
                  speeds: NDArray | None = None) -> Schedule:
        """Eqs. (22)-(23) over the horizon from s0 (step 3): rho1_j = v_r(s_j) and rho2_j from
        the curvature there, with the errors frozen at the measurement (scalars) or, when
        rescheduling, the first plan's predicted errors (arrays, one per j)."""
        s, v_r, kap = self._horizon(s0, speeds)
        return Schedule(v_r=v_r, kappa=kap, rho1=v_r, rho2=scheduling_rho2(kap, e_y, e_psi),
                        s_m=s)

    def _solve_once(self, z0: NDArray, sched: Schedule, x_warm: NDArray | None = None,
                    built: tuple[QPProblem, Plan] | None = None) -> tuple[QPSolution, Plan]:
        """Build this step's QP (eqs. 17-21), unless ``built``, and solve it, warm started
        from the shifted previous plan (or ``x_warm``)."""
        qp, plan = built if built is not None else self._build(z0, sched)
        if x_warm is None and self._plan is not None:
            x_warm = np.concatenate([self._plan[NU:], self._plan[-NU:], np.zeros(self._ns)])
        return self._qp.solve(qp, x_warm), plan

    def _build(self, z0: NDArray, sched: Schedule) -> tuple[QPProblem, Plan]:
        """The condensed QP of one step (step 4) for any schedule (a rescheduled step's second
        pass): the model at each rho_j (eqs. 11, 13-14), then :meth:`_build_pieces`."""
        n_h = self.params.horizon
        A, B = self._model.at(sched.rho1[:n_h], sched.rho2[:n_h])
        return self._build_pieces(A, B, z0, sched)

    @property
    def steering_offset_rad(self) -> float:
        """The steering angle (rad) the car needs beyond this model's in the turn ahead (its
        understeer): the plant's compensation sets it each step, and the steering's room
        (MPCParams.steering_room) leaves it for the car. 0 without the compensation."""
        return float(self._offset[0])

    @steering_offset_rad.setter
    def steering_offset_rad(self, value: float) -> None:
        self._offset[0] = value

    def _one_call_setup(self) -> tuple:
        """What every step's :func:`mpc.lpv.qp_build.lpv_step_qp` call shares, made once: its
        arguments after (s0, e_y, e_psi, z0, u_prev), which are the reference's tables, the
        parameters and the arrays it fills (the horizon's among them), and the Schedule,
        TerminalAt and, unless the step reschedules, the QP and plan records over those arrays
        (their numbers change, the records do not). Gathering the 52 arguments took about
        3 us of each step."""
        k, p, t, m = self._k, self.params, self.traj, self._model
        n1 = p.horizon + 1
        s_h, v_h, k_h, rho2 = np.empty(n1), np.empty(n1), np.empty(n1), np.empty(n1)
        has_term = self._terminal_P is None
        Ys, gamma, (lo_r, hi_r) = ((self._Ys, self.terminal.gamma, self._rho_box) if has_term
                                   else (_NO_Y, 0.0, (_NO_BOX, _NO_BOX)))
        args = (p.horizon, p.ts, t.t, t.v, t.dv, t.kappa, t.dkappa, t.psi, t._cell_acc, t.ds_m,
                t.length_m, t.closed, p.curvature == "mean", m.discretisation == "zoh",
                p.wheelbase_m, self._scale, self._a_terms[0], self._a_terms[1],
                self._a_terms[2], self._a_terms[3], has_term, Ys, gamma, lo_r, hi_r,
                self._P_fixed, self._qs_t, self._Rbar, k["HDu"], self._r_du0,
                self._emax_t, self._emax, self._room, self._offset, self._du_t, self._soft,
                s_h, v_h, k_h,
                rho2, k["zref"], k["Y"], k["Pset"],
                k["P"], k["Phi"], k["G"], k["c"], k["Hu"], k["fu"], k["H"], k["f"], self._C,
                k["lo"], k["up"], k["T"])
        sched = Schedule(v_r=v_h, kappa=k_h, rho1=v_h, rho2=rho2, s_m=s_h)
        term = (TerminalAt(P=k["P"], Pset=k["Pset"], Y=k["Y"]) if has_term
                else TerminalAt(P=k["P"], Pset=None, Y=None))
        records = None
        if not self.reschedule and self.terminal_set != "polytope":
            # _records' QP and plan, made once; each step writes the plan's free
            # response c + z_ref (stacked) in place (the polytope's rows and the rescheduled
            # plan's copies need _records every step).
            k["c"].fill(0.0)  # read once here, before any step has written them
            k["zref"].fill(0.0)
            qp, plan = self._records(term)
            records = (qp, plan, plan.prediction.free, k["zref"][1:].reshape(-1))
        return args, sched, term, records

    def _schedule_build(self, s0: float, e_y: float, e_psi: float, z0: NDArray
                        ) -> tuple[Schedule, tuple[QPProblem, Plan]]:
        """``_schedule`` and ``_build`` (errors frozen at the measurement) in one compiled
        call (:func:`mpc.lpv.qp_build.lpv_step_qp`), into the arrays allocated once."""
        args, sched, term, records = self._one_call
        ok = qp_build.lpv_step_qp(float(s0), float(e_y), float(e_psi), z0, self._u_prev, *args)
        if not ok:
            raise np.linalg.LinAlgError(_NOT_PD)
        if records is None:
            return sched, self._records(term)
        qp, plan, free, z_ref_stacked = records
        np.add(self._k["c"], z_ref_stacked, out=free)
        return sched, (qp, plan)

    def _records(self, term: TerminalAt) -> tuple[QPProblem, Plan]:
        """The QP and plan records over the arrays the compiled build has just filled, with
        the 24-cell's rows when that is the terminal set (both builds end here)."""
        k, n = self._k, self._n
        c, G, lo, up, Pset = k["c"], k["G"], k["lo"], k["up"], term.Pset
        ell = None
        if self.terminal_set == "polytope":
            row = n + NX * self.params.horizon * (2 if self._soft else 1)
            lo[row:], up[row:] = self._polytope_rows(G, c, term, self._C, row)
        elif self.terminal_set == "exact":
            ell = Ellipsoid(k["T"], c[-NX:], Pset)
        # A rescheduled step builds a second QP while its first plan is still read: the plan
        # then gets its own copies. Otherwise the step reads them before the next build.
        Phi, z_ref = k["Phi"], k["zref"]
        if self.reschedule:
            Phi, G, z_ref = Phi.copy(), G.copy(), z_ref.copy()
            Pset = None if Pset is None else Pset.copy()
        plan = Plan(Condensed(Phi, G, c + z_ref[1:].reshape(-1)), z_ref,
                    Pset if self.terminal_set != "none" else None)
        qp = QPProblem(k["H"], k["f"], self._lb, self._ub, self._C, lo, up, ell, self._lazy,
                       self._lazy_shift)
        return qp, plan

    def _build_pieces(self, A: NDArray, B: NDArray, z0: NDArray, sched: Schedule
                      ) -> tuple[QPProblem, Plan]:
        """The reference z_ref = S^-1 (b, 0, v_r, L kappa) (eq. 15, with the lateral offsets b
        of a period's mean curvature: qp_build.curvature_offsets), the terminal ingredients
        at rho_N (eq. 21, :mod:`mpc.lpv.terminal`), the condensing (eq. 14), the cost (eqs. 18-21)
        and the rows of eq. (17) in the compiled kernels of :mod:`mpc.lpv.qp_build`, written into
        arrays allocated once."""
        k, p, n, n_h = self._k, self.params, self._n, self.params.horizon
        z_ref = k["zref"]
        qp_build.reference_states(sched.v_r, sched.kappa, p.wheelbase_m, p.scaling[2],
                                  p.scaling[3], z_ref)
        if p.curvature == "mean" and sched.s_m is not None:
            t = self.traj
            qp_build.curvature_offsets(np.ascontiguousarray(sched.s_m, dtype=float), t.psi,
                                       t.kappa, t.ds_m, t.length_m, t.closed, p.scaling[0],
                                       z_ref)
        Pset = Y = None
        if self._terminal_P is not None:
            P = self._terminal_P
        elif self.terminal is not None:
            Y, Pset, P = k["Y"], k["Pset"], k["P"]
            if not qp_build.terminal_at(self._Ys, self.terminal.gamma, *self._rho_box,
                                        float(sched.rho1[n_h]), float(sched.rho2[n_h]), Y,
                                        Pset, P):
                raise np.linalg.LinAlgError(_NOT_PD)
        else:
            P = None
        qp_build.condensed_qp(np.ascontiguousarray(A), np.ascontiguousarray(B), z0, z_ref,
                              self._qs_t, np.ascontiguousarray(P), self._Rbar, k["HDu"],
                              self._r_du0, self._u_prev, k["Phi"], k["G"], k["c"], k["Hu"],
                              k["fu"])
        c, G = k["c"], k["G"]
        C, lo, up = self._C, k["lo"], k["up"]
        if self._room > 0.0:
            qp_build.stage_box(np.ascontiguousarray(sched.kappa, dtype=float), p.wheelbase_m,
                               self._room, float(self._offset[0]), self._emax, self._scale,
                               self._emax_t)
        qp_build.qp_rows(G, c, self._emax_t, self._du_t, self._u_prev, self._soft, n, C, lo, up)
        k["H"][:n, :n] = k["Hu"]
        k["f"][:n] = k["fu"]
        k["T"][:, :n] = G[-NX:]
        return self._records(TerminalAt(P=P, Pset=Pset, Y=Y))

    def _polytope_rows(self, G: NDArray, c: NDArray, term: TerminalAt, C: NDArray, row: int
                       ) -> tuple[NDArray, NDArray]:
        """The 24-cell inside the terminal ellipsoid as rows of C from ``row`` on (written),
        with their bounds (returned): F e_N within +-h, F = F24 chol(Y)^-1."""
        n = self._n
        cy = np.linalg.cholesky(term.Y)
        F = _F24 @ np.linalg.inv(cy)
        C[row:, :n] = F @ G[-NX:]
        Fc = F @ c[-NX:]
        return -_H24 - Fc, _H24 - Fc

    def _fallback(self, t0, status, solve_ms, iters, s, e_y, e_psi, v_ref, message):
        """Shifted previous plan, then a gentle stop (never raises); eq. (11) units / T_s."""
        return fallback_step(self._fb, t0, status, solve_ms, iters, s, e_y, e_psi, v_ref, message,
                             to_physical=1.0 / self.params.ts)
