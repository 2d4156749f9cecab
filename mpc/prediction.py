"""The LPV MPC's prediction model over the horizon and its condensing (eqs. 11, 13-14).

The discretisation is chosen here, once, from ``params.discretisation``, for both the
controller's predictions (:mod:`mpc.lpv_mpc`) and the terminal synthesis and check
(:mod:`mpc.terminal`), so that the certificate is for the model the controller predicts with:

- ``"euler"``: eq. (11) as printed, A(rho) = A0 + A1 rho1 + A2 rho2, B = B_eq11, scaled by eq.
  (13): A_z = S^-1 A S, B_z = S^-1 B (:func:`scaled_system`);
- ``"zoh"``: the exact discretisation of eq. (10) with rho frozen over the period
  (:func:`mpc.models.lpv_zoh`), scaled the same way.

Condensing (eq. 14 stacked over the horizon): with z_j+1 = A_z(rho_j) z_j + B_z(rho_j) u_j,

    z_j+1 = Phi_j z_0 + Gamma_j U,   Phi_j = A_j ... A_0,
    Gamma_j = [A_j ... A_1 B_0, ..., A_j B_j-1, B_j, 0, ..., 0],

so that the stacked predictions are z_1..N = Phi z_0 + G U (G the block rows Gamma_j).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc.models import B_EQ11, NU, NX, Scaling, lpv_affine_terms, lpv_zoh
from mpc.native import MPC_KERNELS
from mpc.params import MPCParams


def scaled_system(params: MPCParams) -> tuple[tuple[NDArray, NDArray, NDArray], NDArray]:
    """(A0_z, A1_z, A2_z) and B_z of the scaled error dynamics (eqs. 11, 13-14)."""
    sc = Scaling(params.scaling)
    a0, a1, a2 = lpv_affine_terms(params.ts, params.wheelbase_m)
    return (sc.A(a0), sc.A(a1), sc.A(a2)), sc.B(B_EQ11)


class PredictionModel:
    """A_z(rho), B_z(rho) of the model the MPC predicts with (module docstring), with the
    numbers that do not depend on rho computed once (the controller calls it every step).

    With ``compiled``, :meth:`at` on a horizon's 1-D rho runs :func:`_zoh_scaled` (compiled)
    for the ZOH model: the same formula as :func:`mpc.models.lpv_zoh` and the scaling, in plain
    loops (tests/test_lpv_mpc.py holds it to 1e-12 against this numpy reference)."""

    def __init__(self, params: MPCParams, compiled: bool = False) -> None:
        self.discretisation = params.discretisation
        self._ts, self._wheelbase = params.ts, params.wheelbase_m
        self._sc = Scaling(params.scaling)
        self._s = np.asarray(params.scaling, dtype=float)
        (self._a0, self._a1, self._a2), self._bz = scaled_system(params)
        self.compiled = compiled
        if compiled and self.discretisation == "zoh":
            MPC_KERNELS.load()  # now, not in a loop

    def at(self, rho1: ArrayLike, rho2: ArrayLike) -> tuple[NDArray, NDArray]:
        """A_z(rho) and B_z(rho), vectorised over rho: shapes (..., 4, 4) and (..., 4, 2)."""
        r1 = np.asarray(rho1, dtype=float)
        r2 = np.asarray(rho2, dtype=float)
        if (self.compiled and self.discretisation == "zoh" and r1.ndim == 1
                and r1.shape == r2.shape):
            return _zoh_scaled(np.ascontiguousarray(r1), np.ascontiguousarray(r2), self._ts,
                               self._wheelbase, self._s)
        if self.discretisation == "zoh":
            a, b = lpv_zoh(r1, r2, self._ts, self._wheelbase)
            return self._sc.A(a), self._sc.B(b)
        shape = np.broadcast(r1, r2).shape
        a = np.broadcast_to(self._a0, (*shape, NX, NX)).copy()
        a += r1[..., None, None] * self._a1
        a += r2[..., None, None] * self._a2
        return a, np.broadcast_to(self._bz, (*shape, NX, NU))


@MPC_KERNELS.kernel("UniTuple(f8[:, :, ::1], 2)(f8[::1], f8[::1], f8, f8, f8[::1])")
def _zoh_scaled(r1, r2, ts, wheelbase, sc):
    """lpv_zoh's A and B over a horizon, then S^-1 A S and S^-1 B (eqs. 10, 13-14)."""
    n = r1.shape[0]
    A = np.empty((n, NX, NX))
    B = np.empty((n, NX, NU))
    ac = np.zeros((NX, NX))
    for j in range(n):
        ac[0, 1] = r1[j]
        ac[1, 2] = -r2[j]
        ac[1, 3] = r1[j] / wheelbase
        for r in range(NX):
            for q in range(NX):
                acc = 0.0
                for m in range(NX):
                    acc += ac[r, m] * ac[m, q]
                eye = 1.0 if r == q else 0.0
                a = eye + ts * ac[r, q] + 0.5 * ts**2 * acc
                A[j, r, q] = a * sc[q] / sc[r]
                if q >= 2:  # (I + T/2 Ac + T^2/6 Ac^2) B_EQ11: B_EQ11 picks columns 2 and 3
                    bb = eye + 0.5 * ts * ac[r, q] + ts**2 / 6.0 * acc
                    B[j, r, q - 2] = bb / sc[r]
    return A, B


def prediction_model(params: MPCParams, rho1: ArrayLike, rho2: ArrayLike
                     ) -> tuple[NDArray, NDArray]:
    """A_z(rho), B_z(rho) of ``params``'s prediction model (:class:`PredictionModel`)."""
    return PredictionModel(params).at(rho1, rho2)


@dataclass(frozen=True)
class Condensed:
    """The predictions z_1..z_N = Phi z_0 + G U over the horizon (module docstring).

    ``Phi``: (N, 4, 4), the block rows Phi_j; ``G``: (4N, 2N); ``free``: Phi z_0 stacked
    (4N,), the predictions with U = 0."""

    Phi: NDArray
    G: NDArray
    free: NDArray

    def states(self, z0: NDArray, U: NDArray) -> NDArray:
        """The predicted scaled states z_0..z_N, shape (N + 1, 4), for the inputs U."""
        z = (self.Phi @ z0).reshape(-1) + self.G @ U
        return np.vstack([z0, z.reshape(-1, NX)])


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


__all__ = ["Condensed", "PredictionModel", "condense", "prediction_model", "scaled_system"]
