"""The LPV MPC's model, horizon and QP build in numpy: the oracle of mpc.models (zoh_scaled,
lpv_euler, rho2_frozen), mpc.reference.horizon_compiled (both routes) and mpc.lpv.qp_build.

The package builds each step's QP in compiled kernels; these are the same equations written
with numpy arrays, piece by piece (the reference states, the terminal ingredients at rho_N,
the condensing, the cost and the constraints), so that tests/test_lpv_mpc.py can hold the
kernels to them. :class:`OracleLPVMPC` is the controller with its build replaced by these.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc.lpv.controller import _F24, _H24, _NOT_PD, LPVMPC, Plan, Schedule, TerminalAt
from mpc.lpv.prediction import Condensed, scaled_system
from mpc.models import B_EQ11, NU, NX, Scaling
from mpc.qp.backends import Ellipsoid, QPProblem
from mpc.reference.horizon import path_horizon


# ------------------------------------------------------------------------ eqs. (10), (13)
def lpv_zoh(rho1: ArrayLike, rho2: ArrayLike, ts: float, wheelbase: float
            ) -> tuple[NDArray, NDArray]:
    """mpc.models.lpv_zoh (unscaled): A = I + A_c T + A_c^2 T^2 / 2 and
    B = (I + A_c T / 2 + A_c^2 T^2 / 6) B_EQ11, vectorised over rho."""
    r1 = np.asarray(rho1, dtype=float)
    r2 = np.asarray(rho2, dtype=float)
    shape = np.broadcast(r1, r2).shape
    ac = np.zeros((*shape, NX, NX))
    ac[..., 0, 1] = r1
    ac[..., 1, 2] = -r2
    ac[..., 1, 3] = r1 / wheelbase
    ac2 = ac @ ac
    eye = np.broadcast_to(np.eye(NX), ac.shape)
    a = eye + ts * ac + 0.5 * ts**2 * ac2
    b = (eye + 0.5 * ts * ac + ts**2 / 6.0 * ac2) @ B_EQ11
    return a, b


def euler(rho1: ArrayLike, rho2: ArrayLike, params) -> tuple[NDArray, NDArray]:
    """Eq. (11) scaled (eq. 13): A_z = A0_z + A1_z rho1 + A2_z rho2, B_z, vectorised."""
    (a0, a1, a2), bz = scaled_system(params)
    r1 = np.asarray(rho1, dtype=float)
    r2 = np.asarray(rho2, dtype=float)
    shape = np.broadcast(r1, r2).shape
    a = np.broadcast_to(a0, (*shape, NX, NX)).copy()
    a += r1[..., None, None] * a1
    a += r2[..., None, None] * a2
    return a, np.broadcast_to(bz, (*shape, NX, NU))


def scheduling_rho2(kappa: ArrayLike, e_y: ArrayLike, e_psi: ArrayLike) -> NDArray:
    """Eq. (9) with the errors frozen (eq. 23)."""
    k = np.asarray(kappa, dtype=float)
    return k * np.cos(e_psi) / (1.0 - k * e_y)


def condense(A: NDArray, B: NDArray, z0: NDArray) -> Condensed:
    """Eq. (14) stacked over the horizon: A (N, 4, 4) and B (N, 4, 2), the model at each
    rho_j, from the scaled state z0."""
    n_h = A.shape[0]
    Phi = np.empty((n_h, NX, NX))
    Gam = np.zeros((n_h, NX, n_h * NU))  # block row j: z_{j+1} = Phi_j z0 + Gam_j U
    Phi[0] = A[0]
    Gam[0, :, :NU] = B[0]
    for j in range(1, n_h):
        Phi[j] = A[j] @ Phi[j - 1]
        Gam[j, :, : j * NU] = A[j] @ Gam[j - 1, :, : j * NU]
        Gam[j, :, j * NU : (j + 1) * NU] = B[j]
    return Condensed(Phi, Gam.reshape(n_h * NX, n_h * NU), (Phi @ z0).reshape(-1))


# ------------------------------------------------------------------------ the pieces
def horizon(mpc: LPVMPC, s0: float, speeds: NDArray | None = None
            ) -> tuple[NDArray, NDArray, NDArray]:
    """LPVMPC._horizon: the time law's horizon (or, with ``speeds``, the one a plan's
    speeds step) and, with ``curvature == "mean"``, each period's mean curvature."""
    s, v, k = path_horizon(mpc.traj, s0, mpc.params.horizon, mpc.params.ts, speeds)
    if mpc.params.curvature == "mean":
        ds = np.diff(s)
        dpsi = np.diff(mpc.traj.heading(s))
        moving = ds > 1e-9
        k[:-1][moving] = dpsi[moving] / ds[moving]
    return s, v, k


def reference(mpc: LPVMPC, sched: Schedule) -> NDArray:
    """z_ref,0..N = S^-1 (b, 0, v_r, L kappa) (eq. 15), with b the lateral offset between the
    path and the model's reference, which turns at a constant rate over each period, where the
    curvature is each period's mean (0 otherwise): the sum over the periods before stage j of
    int (psi_r - psi_lin) ds by Simpson's rule (qp_build.curvature_offsets)."""
    p = mpc.params
    z_ref = np.zeros((p.horizon + 1, NX))
    z_ref[:, 2] = sched.v_r / p.scaling[2]
    z_ref[:, 3] = p.wheelbase_m * sched.kappa / p.scaling[3]
    if p.curvature == "mean" and sched.s_m is not None:
        s = np.asarray(sched.s_m, dtype=float)
        ends = mpc.traj.heading(s)
        mids = mpc.traj.heading(0.5 * (s[1:] + s[:-1]))
        gain = (2.0 / 3.0) * np.diff(s) * (mids - 0.5 * (ends[1:] + ends[:-1]))
        z_ref[1:, 0] = np.cumsum(gain) / p.scaling[0]
    return z_ref


def terminal_at(mpc: LPVMPC, rho_n: NDArray) -> TerminalAt:
    """The terminal cost P(rho_N) (eq. 21) and set matrix Pset(rho_N), rho_N clipped into the
    certified box."""
    Y = Pset = P = None
    if mpc.terminal is not None:
        rho_n = mpc.terminal.box.clip(rho_n)
        Y = mpc.terminal.Y_at(rho_n)
        if np.any(np.linalg.eigvalsh(Y) <= 0.0):
            raise np.linalg.LinAlgError(_NOT_PD)
        Pset = np.linalg.inv(Y)
        P = mpc.terminal.gamma * Pset
    if mpc._terminal_P is not None:
        P = mpc._terminal_P
    return TerminalAt(P=P, Pset=Pset, Y=Y)


def cost(mpc: LPVMPC, pred: Condensed, c: NDArray, P: NDArray) -> tuple[NDArray, NDArray]:
    """Eqs. (18)-(21) in U (and the slacks): 0.5 x' H x + f' x, the constant dropped."""
    n = mpc._n
    G = pred.G
    Gs, Gn = G[:-NX], G[-NX:]
    cs, cn = c[:-NX], c[-NX:]
    qs = mpc._qs_t
    Hu = Gs.T @ (qs[:, None] * Gs) + Gn.T @ P @ Gn
    Hu[np.diag_indices(n)] += mpc._Rbar
    fu = 2.0 * (Gs.T @ (qs * cs) + Gn.T @ (P @ cn))
    if mpc._HDu is not None:
        Hu += mpc._HDu
        fu[:NU] -= 2.0 * mpc._r_du0 * mpc._u_prev
    Hu = 2.0 * Hu
    Hu = 0.5 * (Hu + Hu.T)
    if not mpc._soft:
        return Hu, fu
    H = np.zeros((mpc._nv, mpc._nv))
    H[:n, :n] = Hu
    H[n:, n:] = np.diag(mpc._slack_h)
    return H, np.concatenate([fu, mpc._slack_f])


def error_box(mpc: LPVMPC, kappa: NDArray) -> NDArray:
    """The error box of stages 1..N, scaled, stage after stage: e_max, and with
    ``steering_room`` the steering's row |L kappa_j + e_delta,j + offset| <= delta_max (the
    offset: the car's understeer angle, ``steering_offset_rad``) wherever that is wider
    (``kappa`` of stages 0..N)."""
    p = mpc.params
    box = np.tile(p.e_max_scaled, (p.horizon, 1))
    if p.steering_room:
        car = p.wheelbase_m * np.asarray(kappa)[1:] + mpc.steering_offset_rad
        room = (p.delta_max_rad - np.abs(car)) / p.scaling[3]
        box[:, 3] = np.maximum(box[:, 3], room)
    return box.reshape(-1)


def constraints(mpc: LPVMPC, pred: Condensed, c: NDArray, term: TerminalAt, kappa: NDArray
                ) -> tuple[NDArray, NDArray, NDArray, Ellipsoid | None]:
    """Eq. (17) beyond the input box: |u_j - u_j-1| <= du_max from the last input, the error
    box (soft: up to its slack; :func:`error_box`) and the terminal set. Rows lo <= C x <= up,
    and the ellipsoid."""
    n_h = mpc.params.horizon
    G = pred.G
    emax, du = error_box(mpc, kappa), mpc._du_t
    du_lo, du_hi = -du, du.copy()
    du_lo[:NU] += mpc._u_prev
    du_hi[:NU] += mpc._u_prev
    n = mpc._n
    C = np.zeros((mpc._m, mpc._nv))
    C[:n, :n] = mpc._D
    ne = NX * n_h
    E = np.tile(np.eye(NX), (n_h, 1))
    if mpc._soft:
        C[n : n + ne, :n] = G
        C[n + ne : n + 2 * ne, :n] = -G
        C[n : n + ne, n:] = -E
        C[n + ne : n + 2 * ne, n:] = -E
        inf = np.full(ne, -np.inf)
        lo, up = [du_lo, inf, inf], [du_hi, emax - c, emax + c]
        row = n + 2 * ne
    else:
        C[n : n + ne, :n] = G
        lo, up = [du_lo, -emax - c], [du_hi, emax - c]
        row = n + ne
    ell = None
    Gn, cn = G[-NX:], c[-NX:]
    if mpc.terminal_set == "polytope":
        F = _F24 @ np.linalg.inv(np.linalg.cholesky(term.Y))
        C[row:, :n] = F @ Gn
        Fc = F @ cn
        lo.append(-_H24 - Fc)
        up.append(_H24 - Fc)
    elif mpc.terminal_set == "exact":
        Tn = Gn if not mpc._soft else np.hstack([Gn, np.zeros((NX, mpc._ns))])
        ell = Ellipsoid(Tn, cn, term.Pset)
    return C, np.concatenate(lo), np.concatenate(up), ell


def build(mpc: LPVMPC, z0: NDArray, sched: Schedule) -> tuple[QPProblem, Plan]:
    """The condensed QP of one step, piece by piece."""
    n_h = mpc.params.horizon
    sc = Scaling(mpc.params.scaling)
    if mpc._model.discretisation == "zoh":
        a, b = lpv_zoh(sched.rho1[:n_h], sched.rho2[:n_h], mpc.params.ts, mpc.params.wheelbase_m)
        A, B = sc.A(a), sc.B(b)
    else:
        A, B = euler(sched.rho1[:n_h], sched.rho2[:n_h], mpc.params)
    z_ref = reference(mpc, sched)
    term = terminal_at(mpc, np.array([sched.rho1[n_h], sched.rho2[n_h]]))
    pred = condense(A, B, z0)
    c = pred.free - z_ref[1:].reshape(-1)  # e_1..e_N with U = 0 (eq. 16)
    H, f = cost(mpc, pred, c, term.P)
    C, lo, up, ell = constraints(mpc, pred, c, term, sched.kappa)
    plan = Plan(pred, z_ref, term.Pset if mpc.terminal_set != "none" else None)
    return QPProblem(H, f, mpc._lb, mpc._ub, C, lo, up, ell, mpc._lazy), plan


class OracleLPVMPC(LPVMPC):
    """The LPV MPC with its horizon, QP build and plan reading in numpy (this module)."""

    def _horizon(self, s0: float, speeds: NDArray | None = None):
        return horizon(self, s0, speeds)

    def _schedule_build(self, s0, e_y, e_psi, z0):
        s, v_r, kap = horizon(self, s0)
        sched = Schedule(v_r=v_r, kappa=kap, rho1=v_r, rho2=scheduling_rho2(kap, e_y, e_psi),
                         s_m=s)
        return sched, build(self, z0, sched)

    def _build(self, z0, sched):
        return build(self, z0, sched)

    def _read_plan(self, plan: Plan, z0: NDArray, U: NDArray) -> tuple[NDArray, float]:
        z_pred = plan.prediction.states(z0, U)
        e_n = z_pred[-1] - plan.z_ref[-1]
        term = float(e_n @ plan.Pset @ e_n) if plan.Pset is not None else math.nan
        return Scaling(self.params.scaling).to_physical(z_pred), term
