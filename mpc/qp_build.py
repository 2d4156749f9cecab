"""The LPV MPC's condensed QP, compiled (numba): eq. (14) stacked and the cost of eqs. (18)-(21).

The same quantities as :func:`mpc.prediction.condense` and ``LPVMPC._cost`` (the readable
numpy reference, which tests/test_lpv_mpc.py compares this with to 1e-12 relative: the sums
run in another order than BLAS's), written into arrays the controller allocates once:

- ``Phi`` (N, 4, 4), ``G`` (4N, 2N) and ``c`` = Phi z_0 - z_ref,1..N (the errors with U = 0);
- ``Hu`` = 2 (Gs' diag(q) Gs + Gn' P Gn + diag(R) + D' diag(r_du) D), symmetric, and
  ``fu`` = 2 (Gs' (q c_s) + Gn' P c_N) - 2 r_du u_prev on the first move.

Compiled with ``cache=True`` and warmed when the controller is built (:func:`warm`), so no
compilation happens in a control loop.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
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
    ns = (n_h - 1) * nx  # the stage rows; the last nx are the terminal error
    # Hu = Gs' diag(qs) Gs + Gn' P Gn + diag(Rbar) (+ HDu), then 2 Hu, symmetrised
    PG = np.zeros((nx, n))
    for r in range(nx):
        for q in range(n):
            acc = 0.0
            for m in range(nx):
                acc += P[r, m] * G[ns + m, q]
            PG[r, q] = acc
    Pc = np.zeros(nx)
    for r in range(nx):
        acc = 0.0
        for m in range(nx):
            acc += P[r, m] * c[ns + m]
        Pc[r] = acc
    for a in range(n):
        for b in range(a, n):
            acc = 0.0
            for r in range(ns):
                acc += G[r, a] * qs[r] * G[r, b]
            for r in range(nx):
                acc += G[ns + r, a] * PG[r, b]
            if a == b:
                acc += Rbar[a]
            acc += HDu[a, b]
            Hu[a, b] = 2.0 * acc
            Hu[b, a] = 2.0 * acc
        acc = 0.0
        for r in range(ns):
            acc += G[r, a] * qs[r] * c[r]
        for r in range(nx):
            acc += G[ns + r, a] * Pc[r]
        fu[a] = 2.0 * acc
    for q in range(nu):
        fu[q] -= 2.0 * r_du0[q] * u_prev[q]


def warm(n_h: int = 2) -> None:
    """Compile (or load from the disk cache) before any control loop runs."""
    nx, nu = 4, 2
    condensed_qp(np.zeros((n_h, nx, nx)), np.zeros((n_h, nx, nu)), np.zeros(nx),
                 np.zeros((n_h + 1, nx)), np.zeros(nx * (n_h - 1)), np.eye(nx),
                 np.zeros(nu * n_h), np.zeros((nu * n_h, nu * n_h)), np.zeros(nu),
                 np.zeros(nu), np.zeros((n_h, nx, nx)), np.zeros((nx * n_h, nu * n_h)),
                 np.zeros(nx * n_h), np.zeros((nu * n_h, nu * n_h)), np.zeros(nu * n_h))


__all__ = ["condensed_qp", "warm"]
