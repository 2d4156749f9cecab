"""The LPV MPC's prediction model over the horizon and its condensing (eqs. 11, 13-14).

The discretisation is chosen here, once, from ``params.discretisation``, for both the
controller's predictions (:mod:`mpc.lpv.controller`) and the terminal synthesis and check
(:mod:`mpc.lpv.terminal`), so that the certificate is for the model the controller predicts with:

- ``"euler"``: eq. (11) as printed, A(rho) = A0 + A1 rho1 + A2 rho2, B = B_eq11, scaled by eq.
  (13): A_z = S^-1 A S, B_z = S^-1 B (:func:`scaled_system`);
- ``"zoh"``: the exact discretisation of eq. (10) with rho frozen over the period
  (:func:`mpc.models.lpv_zoh`), scaled the same way.

Condensing (eq. 14 stacked over the horizon): with z_j+1 = A_z(rho_j) z_j + B_z(rho_j) u_j,

    z_j+1 = Phi_j z_0 + Gamma_j U,   Phi_j = A_j ... A_0,
    Gamma_j = [A_j ... A_1 B_0, ..., A_j B_j-1, B_j, 0, ..., 0],

so that the stacked predictions are z_1..N = Phi z_0 + G U (G the block rows Gamma_j). The
controller condenses in the compiled kernels of :mod:`mpc.lpv.qp_build`; :class:`Condensed` holds
the result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc.models import B_EQ11, NU, NX, Scaling, lpv_affine_terms, lpv_euler, lpv_zoh
from mpc.params import MPCParams


def scaled_system(params: MPCParams) -> tuple[tuple[NDArray, NDArray, NDArray], NDArray]:
    """(A0_z, A1_z, A2_z) and B_z of the scaled error dynamics (eqs. 11, 13-14)."""
    sc = Scaling(params.scaling)
    a0, a1, a2 = lpv_affine_terms(params.ts, params.wheelbase_m)
    return (sc.A(a0), sc.A(a1), sc.A(a2)), sc.B(B_EQ11)


class PredictionModel:
    """A_z(rho), B_z(rho) of the model the MPC predicts with (module docstring), with the
    numbers that do not depend on rho computed once (the controller calls it every step):
    the compiled kernels :func:`mpc.models.lpv_euler` (eq. 11's affine terms, scaled) and
    :func:`mpc.models.lpv_zoh` (scaled in the same call)."""

    def __init__(self, params: MPCParams) -> None:
        self.discretisation = params.discretisation
        self._ts, self._wheelbase = params.ts, params.wheelbase_m
        self._s = np.asarray(params.scaling, dtype=float)
        (a0, a1, a2), bz = scaled_system(params)
        self._a0, self._a1, self._a2, self._bz = (np.ascontiguousarray(x, dtype=float)
                                                  for x in (a0, a1, a2, bz))

    def at(self, rho1: ArrayLike, rho2: ArrayLike) -> tuple[NDArray, NDArray]:
        """A_z(rho) and B_z(rho), vectorised over rho: shapes (..., 4, 4) and (..., 4, 2)."""
        r1 = np.asarray(rho1, dtype=float)
        r2 = np.asarray(rho2, dtype=float)
        if self.discretisation == "zoh":
            return lpv_zoh(r1, r2, self._ts, self._wheelbase, self._s)
        shape = np.broadcast(r1, r2).shape
        a, b = lpv_euler(np.array(np.broadcast_to(r1, shape).reshape(-1)),
                         np.array(np.broadcast_to(r2, shape).reshape(-1)), self._a0, self._a1,
                         self._a2, self._bz)
        return a.reshape(*shape, NX, NX), b.reshape(*shape, NX, NU)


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


__all__ = ["Condensed", "PredictionModel", "prediction_model", "scaled_system"]
