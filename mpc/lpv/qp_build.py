"""The LPV MPC's condensed QP, compiled (numba): eq. (14) stacked and the cost of eqs. (18)-(21).

The code that builds every step's QP; its numpy twin is the tests' oracle
(tests/oracles/lpv_qp.py: condense, cost, terminal_at, constraints), which tests/test_lpv_mpc.py
holds this to 1e-12 relative (the sums run in another order than BLAS's). It writes into
arrays the controller allocates once:

- ``Phi`` (N, 4, 4), ``G`` (4N, 2N) and ``c`` = Phi z_0 - z_ref,1..N (the errors with U = 0);
- ``Hu`` = 2 (Gs' diag(q) Gs + Gn' P Gn + diag(R) + D' diag(r_du) D), symmetric, and
  ``fu`` = 2 (Gs' (q c_s) + Gn' P c_N) - 2 r_du u_prev on the first move, both by a backward
  recursion over the stages in O(N^2) (the oracle forms the products);
- :func:`terminal_at`, :func:`reference_states` (with :func:`curvature_offsets`) and
  :func:`qp_rows`: the terminal ingredients at rho_N, the reference states and eq. (17)'s
  rows (the oracle's to 1e-12 relative; P
  through a 4x4 inverse of a matrix whose condition number is about 3e4, so to 1e-10 there);
- :func:`lpv_step_qp`: all of one step's QP (horizon, rho, model, the above) in one call, and
  :func:`plan_states`: the plan's states and terminal value from the solution.

Compiled as :mod:`mpc.kernels` kernels
and loaded when the controller is built, so no
compilation happens in a control loop.
"""

from __future__ import annotations

import math

import numpy as np

from mpc.kernels import MPC_KERNELS
from mpc.models import lpv_euler, rho2_frozen, zoh_scaled
from mpc.reference.horizon_compiled import lpv_horizon
from mpc.reference.tables_compiled import _heading


@MPC_KERNELS.kernel(
    "none(f8[:, :, ::1], f8[:, :, ::1], f8[::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[::1], "
    "f8[:, ::1], f8[::1], f8[::1], f8[:, :, ::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[::1])")
def condensed_qp(A, B, z0, zref, qs, P, Rbar, HDu, r_du0, u_prev, Phi, G, c, Hu, fu):
    n_h = A.shape[0]
    nx = A.shape[1]
    nu = B.shape[2]
    n = n_h * nu
    # Phi_j = A_j ... A_0; block row j of G: [A_j .. A_1 B_0, ..., B_j, 0 ...]
    for r in range(nx):
        for q in range(nx):
            Phi[0, r, q] = A[0, r, q]
    G[:, :] = 0.0
    for r in range(nx):
        for q in range(nu):
            G[r, q] = B[0, r, q]
    for j in range(1, n_h):
        for r in range(nx):
            for q in range(nx):
                acc = 0.0
                for m in range(nx):
                    acc += A[j, r, m] * Phi[j - 1, m, q]
                Phi[j, r, q] = acc
            for q in range(j * nu):
                acc = 0.0
                for m in range(nx):
                    acc += A[j, r, m] * G[(j - 1) * nx + m, q]
                G[j * nx + r, q] = acc
            for q in range(nu):
                G[j * nx + r, j * nu + q] = B[j, r, q]
    for j in range(n_h):
        for r in range(nx):
            acc = 0.0
            for m in range(nx):
                acc += Phi[j, r, m] * z0[m]
            c[j * nx + r] = acc - zref[j + 1, r]
    # Hu and fu by a backward recursion over the stages, O(N^2) (summed stage by stage, as
    # Hu = Gs' diag(q) Gs + Gn' P Gn was, they cost O(N^3): 0.8 ms at N = 40, 7.7 at 80).
    # With T_k,i = A_k ... A_i+1 (identity for k = i) and W_k the weight of block k (diag(q)
    # at the stages, P at the last), the block of input i and input l <= i is
    #   H_il = sum_{k>=i} G_ki' W_k G_kl = B_i' S_i G_il,   since G_kl = T_k,i G_il,
    # where S_i = sum_{k>=i} T_k,i' W_k T_k,i: S_N-1 = P, S_i = W_i + A_i+1' S_i+1 A_i+1;
    # and fu's block i is 2 B_i' lam_i, lam_N-1 = P c_N-1, lam_i = W_i c_i + A_i+1' lam_i+1.
    S = np.empty((nx, nx))
    S2 = np.empty((nx, nx))
    tmp = np.empty((nx, nx))
    lam = np.empty(nx)
    lam2 = np.empty(nx)
    SG = np.empty((nx, n))
    last = (n_h - 1) * nx
    for r in range(nx):
        acc = 0.0
        for q in range(nx):
            S[r, q] = P[r, q]
            acc += P[r, q] * c[last + q]
        lam[r] = acc
    for i in range(n_h - 1, -1, -1):
        row = i * nx
        if i < n_h - 1:
            Ai = A[i + 1]
            for r in range(nx):  # tmp = A_i+1' S
                for q in range(nx):
                    acc = 0.0
                    for m in range(nx):
                        acc += Ai[m, r] * S[m, q]
                    tmp[r, q] = acc
            for r in range(nx):  # S = W_i + tmp A_i+1, lam = W_i c_i + A_i+1' lam
                for q in range(nx):
                    acc = 0.0
                    for m in range(nx):
                        acc += tmp[r, m] * Ai[m, q]
                    S2[r, q] = acc
                S2[r, r] += qs[row + r]
                acc = qs[row + r] * c[row + r]
                for m in range(nx):
                    acc += Ai[m, r] * lam[m]
                lam2[r] = acc
            for r in range(nx):
                lam[r] = lam2[r]
                for q in range(nx):
                    S[r, q] = S2[r, q]
        ncol = (i + 1) * nu  # G's block row i reaches inputs 0..i
        for r in range(nx):
            for q in range(ncol):
                acc = 0.0
                for m in range(nx):
                    acc += S[r, m] * G[row + m, q]
                SG[r, q] = acc
        for al in range(nu):
            a = i * nu + al
            for q in range(ncol):
                acc = 0.0
                for r in range(nx):
                    acc += B[i, r, al] * SG[r, q]
                Hu[a, q] = acc
            acc = 0.0
            for r in range(nx):
                acc += B[i, r, al] * lam[r]
            fu[a] = 2.0 * acc
    # Hu = 2 (H + diag(R) + HDu), its upper triangle the lower's (symmetric exactly)
    for a in range(n):
        for b in range(a + 1):
            v = Hu[a, b] + HDu[a, b]
            if a == b:
                v += Rbar[a]
            Hu[a, b] = 2.0 * v
            Hu[b, a] = 2.0 * v
    for q in range(nu):
        fu[q] -= 2.0 * r_du0[q] * u_prev[q]


@MPC_KERNELS.kernel("b1(f8[:, ::1], f8[:, ::1])")
def spd_inverse(Y, out):
    """Y^-1 of a symmetric positive definite Y into ``out``, through Y = L L' (Cholesky) and
    L^-1 (plain loops: numba's np.linalg would import scipy.linalg, 0.2 s of start-up).
    Returns False, ``out`` untouched, when a pivot is not positive (Y not positive definite)."""
    n = Y.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        d = Y[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        L[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            acc = Y[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / L[j, j]
    Li = np.zeros((n, n))  # L^-1, lower triangular
    for j in range(n):
        Li[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            acc = 0.0
            for k in range(j, i):
                acc -= L[i, k] * Li[k, j]
            Li[i, j] = acc / L[i, i]
    for a in range(n):  # Y^-1 = L^-T L^-1
        for b in range(a, n):
            acc = 0.0
            for k in range(b, n):
                acc += Li[k, a] * Li[k, b]
            out[a, b] = acc
            out[b, a] = acc
    return True


@MPC_KERNELS.kernel("none(f8[:, :, ::1], f8, f8, f8[:, ::1])")
def affine_in_rho(Ms, rho1, rho2, out):
    """out = M0 + rho1 M1 + rho2 M2, written into out: the terminal ingredients' affine
    dependence on rho (Y(rho) and W(rho), mpc.lpv.terminal), the one implementation of it."""
    for a in range(out.shape[0]):
        for b in range(out.shape[1]):
            out[a, b] = Ms[0, a, b] + rho1 * Ms[1, a, b] + rho2 * Ms[2, a, b]


@MPC_KERNELS.kernel(
    "b1(f8[:, :, ::1], f8, f8[::1], f8[::1], f8, f8, f8[:, ::1], f8[:, ::1], f8[:, ::1])")
def terminal_at(Ys, gamma, rho_lo, rho_hi, rho1, rho2, Y, Pset, P):
    """The terminal ingredients at rho_N: rho_N clipped into the certified box,
    Y = Y0 + rho1 Y1 + rho2 Y2, Pset = Y^-1 (eq. 17's set) and P = gamma Pset (eq. 21),
    written into Y, Pset, P.
    Returns False when Y is not positive definite (then Pset and P are not written)."""
    r1 = min(max(rho1, rho_lo[0]), rho_hi[0])
    r2 = min(max(rho2, rho_lo[1]), rho_hi[1])
    affine_in_rho(Ys, r1, r2, Y)
    nx = Y.shape[0]
    if not spd_inverse(Y, Pset):
        return False
    for a in range(nx):
        for b in range(nx):
            P[a, b] = gamma * Pset[a, b]
    return True


@MPC_KERNELS.kernel("none(f8[::1], f8[::1], f8, f8, f8, f8[:, ::1])")
def reference_states(v_r, kappa, wheelbase, s_v, s_d, zref):
    """The reference states z_ref,j = S^-1 (0, 0, v_r, L kappa) (eq. 15) into zref (with a
    period's mean curvature, :func:`curvature_offsets` then writes the lateral entries)."""
    for j in range(zref.shape[0]):
        zref[j, 0] = 0.0
        zref[j, 1] = 0.0
        zref[j, 2] = v_r[j] / s_v
        zref[j, 3] = wheelbase * kappa[j] / s_d


@MPC_KERNELS.kernel("none(f8[::1], f8[::1], f8[::1], f8, f8, b1, f8, f8[:, ::1])")
def curvature_offsets(s, psi, kappa, ds, length, closed, s_y, zref):
    """The lateral error's reference at stages 1..N (zref[j, 0], scaled by ``s_y``) where
    each period's curvature is frozen at its mean (``MPCParams.curvature == "mean"``): the
    lateral offset b_j between the model's reference, which turns at a constant rate over
    each period, and the path, whose curvature changes within it.

    The mean turns the model's reference heading by exactly the path's turn over
    [s_j, s_j+1], but not along it: the path's heading psi_r(s) departs from the straight
    line psi_lin(s) between its two ends. The model's lateral error (e_y' = v e_psi) then
    gains int (psi_r - psi_lin) ds more than the car's over the period, whatever the car
    does (to first order), and that gain adds up over the stages:
    b_j = sum_i<j int_[s_i, s_i+1] (psi_r - psi_lin) ds, by Simpson's rule,
    (2/3) (s_i+1 - s_i) (psi_r(mid) - (psi_r(s_i) + psi_r(s_i+1)) / 2), exact for a
    curvature linear in s (a clothoid: -(kappa_i+1 - kappa_i) ds^2 / 12 a period, 0.8 mm at
    a change of 1 1/m over 0.1 m). A car on the path then has the model's e_y_j = b_j, which
    is the reference the cost and the rows measure it against. Where the curvature is
    constant b stays 0."""
    b = 0.0
    p0 = _heading(s[0], psi, kappa, ds, length, closed)
    zref[0, 0] = 0.0
    for j in range(s.shape[0] - 1):
        p1 = _heading(s[j + 1], psi, kappa, ds, length, closed)
        pm = _heading(0.5 * (s[j] + s[j + 1]), psi, kappa, ds, length, closed)
        b += (2.0 / 3.0) * (s[j + 1] - s[j]) * (pm - 0.5 * (p0 + p1))
        zref[j + 1, 0] = b / s_y
        p0 = p1


@MPC_KERNELS.kernel("none(f8[::1], f8, f8, f8, f8[::1], f8[::1], f8[::1])")
def stage_box(kappa, wheelbase, room, offset, emax, sc, emax_t):
    """The error box of stages 1..N into ``emax_t`` (scaled, stage after stage): ``emax``, and
    with ``room`` > 0 the steering's row widened, where that is wider, to the steering's own
    room at each stage: the car's wheel angle L kappa_j + e_delta,j + ``offset`` (the angle
    the car needs beyond the model's, its understeer, rad) within |.| <= room, as
    |e_delta,j| <= room - |L kappa_j + offset| (``kappa`` of stages 0..N)."""
    nx = emax.shape[0]
    n_h = emax_t.shape[0] // nx
    for j in range(n_h):
        for r in range(nx):
            emax_t[j * nx + r] = emax[r]
        if room > 0.0:
            wide = (room - abs(wheelbase * kappa[j + 1] + offset)) / sc[3]
            if wide > emax[3]:
                emax_t[j * nx + 3] = wide


@MPC_KERNELS.kernel(
    "none(f8[:, ::1], f8[::1], f8[::1], f8[::1], f8[::1], b1, i8, f8[:, ::1], f8[::1], f8[::1])")
def qp_rows(G, c, emax_t, du_t, u_prev, soft, n, C, lo, up):
    """Eq. (17)'s rows (the terminal set's aside), into C (whose Delta-u rows
    and slack columns are constant), lo and up: first the input-change rows |u_j - u_j-1| <=
    du_max around the last input, then the error box, as e <= e_max (+ slack) and -e <= e_max
    (+ slack) when soft, as -e_max <= e <= e_max otherwise."""
    ne = c.shape[0]
    nu = u_prev.shape[0]
    for i in range(n):
        lo[i] = -du_t[i]
        up[i] = du_t[i]
    for i in range(nu):
        lo[i] += u_prev[i]
        up[i] += u_prev[i]
    for r in range(ne):
        for q in range(n):
            C[n + r, q] = G[r, q]
    if soft:
        for r in range(ne):
            for q in range(n):
                C[n + ne + r, q] = -G[r, q]
            lo[n + r] = -np.inf
            up[n + r] = emax_t[r] - c[r]
            lo[n + ne + r] = -np.inf
            up[n + ne + r] = emax_t[r] + c[r]
    else:
        for r in range(ne):
            lo[n + r] = -emax_t[r] - c[r]
            up[n + r] = emax_t[r] - c[r]


@MPC_KERNELS.kernel(
    "b1(f8, f8, f8, f8[::1], f8[::1], i8, f8, f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], "
    "f8[::1], f8[::1], f8, f8, b1, b1, b1, f8, f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], "
    "f8[:, ::1], b1, f8[:, :, ::1], f8, f8[::1], f8[::1], f8[:, ::1], f8[::1], f8[::1], "
    "f8[:, ::1], f8[::1], f8[::1], f8[::1], f8, f8[::1], f8[::1], b1, f8[::1], f8[::1], "
    "f8[::1], f8[::1], "
    "f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, :, ::1], f8[:, ::1], f8[::1], "
    "f8[:, ::1], f8[::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[::1], f8[::1], f8[:, ::1])")
def lpv_step_qp(s0, e_y, e_psi, z0, u_prev,
                n_h, ts, t_tab, v, dv, kappa, dkappa, psi, cell_acc, ds, length, closed,
                mean, zoh, wheelbase, sc, a0, a1, a2, bz,
                has_term, Ys, gamma, rho_lo, rho_hi, P_fixed,
                qs, Rbar, HDu, r_du0, emax_t, emax, room, offset, du_t, soft,
                s_out, v_out, k_out, rho2, zref, Y, Pset, P, Phi, G, c, Hu, fu, H, f, C, lo,
                up, T):
    """One step's whole QP (``LPVMPC._schedule`` then ``_build``) in one call: the horizon
    and rho (eqs. 22-23, errors frozen), A_z, B_z (eqs. 11, 13-14; Euler from the affine
    terms, or ZOH), z_ref (eq. 15), the terminal ingredients at rho_N (or the fixed P when
    ``has_term`` is False), the condensed cost (eqs. 18-21) into H and f's first n entries, the
    rows into C, lo, up and the terminal error's rows of G into T. The pieces are the
    functions above and :func:`mpc.reference.horizon_compiled.lpv_horizon`, each tested against its
    numpy reference. Returns False when the terminal set's Y(rho_N) is not positive
    definite."""
    lpv_horizon(s0, n_h, ts, t_tab, v, dv, kappa, dkappa, psi, cell_acc, ds, length, closed,
                mean, s_out, v_out, k_out)
    if room > 0.0:
        stage_box(k_out, wheelbase, room, offset[0], emax, sc, emax_t)
    ce = math.cos(e_psi)
    for j in range(n_h + 1):
        rho2[j] = rho2_frozen(k_out[j], e_y, ce)
    nx = a0.shape[0]
    if zoh:
        A, B = zoh_scaled(v_out[:n_h].copy(), rho2[:n_h].copy(), ts, wheelbase, sc)
    else:
        A, B = lpv_euler(v_out[:n_h].copy(), rho2[:n_h].copy(), a0, a1, a2, bz)
    reference_states(v_out, k_out, wheelbase, sc[2], sc[3], zref)
    if mean:
        curvature_offsets(s_out, psi, kappa, ds, length, closed, sc[0], zref)
    if has_term:
        if not terminal_at(Ys, gamma, rho_lo, rho_hi, v_out[n_h], rho2[n_h], Y, Pset, P):
            return False
    else:
        for r in range(nx):
            for q in range(nx):
                P[r, q] = P_fixed[r, q]
    condensed_qp(A, B, z0, zref, qs, P, Rbar, HDu, r_du0, u_prev, Phi, G, c, Hu, fu)
    n = Hu.shape[0]
    qp_rows(G, c, emax_t, du_t, u_prev, soft, n, C, lo, up)
    for a in range(n):
        f[a] = fu[a]
        for b in range(n):
            H[a, b] = Hu[a, b]
    ne = c.shape[0]
    for r in range(nx):
        for q in range(n):
            T[r, q] = G[ne - nx + r, q]
    return True


@MPC_KERNELS.kernel(
    "f8(f8[:, :, ::1], f8[:, ::1], f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], b1, f8[::1], "
    "f8[:, ::1])")
def plan_states(Phi, G, z0, U, zref, Pset, has_set, sc, z_phys):
    """The plan's states z_0..z_N = (z0, Phi_j z0 + G_j U) in physical units S z into
    ``z_phys`` (N + 1, 4), and e_N' Pset e_N with e_N = z_N - z_ref,N (``has_set``; NaN
    otherwise): ``Condensed.states`` and ``Scaling.to_physical`` of the step's result."""
    n_h, nx = Phi.shape[0], Phi.shape[1]
    zN = np.empty(nx)
    for r in range(nx):
        z_phys[0, r] = z0[r] * sc[r]
    for j in range(n_h):
        for r in range(nx):
            acc = 0.0
            for m in range(nx):
                acc += Phi[j, r, m] * z0[m]
            for q in range(U.shape[0]):
                acc += G[j * nx + r, q] * U[q]
            z_phys[j + 1, r] = acc * sc[r]
            if j == n_h - 1:
                zN[r] = acc - zref[n_h, r]
    if not has_set:
        return np.nan
    val = 0.0
    for r in range(nx):
        for q in range(nx):
            val += zN[r] * Pset[r, q] * zN[q]
    return val



__all__ = ["condensed_qp", "curvature_offsets", "lpv_step_qp", "plan_states", "qp_rows",
           "reference_states", "spd_inverse", "stage_box", "terminal_at"]
