"""Vehicle models of the paper: Cartesian kinematic (eq. 2), Frenet (eq. 5), LPV (eqs. 8-11),
scaling (eqs. 12-15).

States and inputs
=================

=========  =========  ======  ==================================================================
symbol     model      unit    meaning
=========  =========  ======  ==================================================================
x, y       eq. 2      m       position of the rear axle midpoint
psi        eq. 2      rad     heading
s          eq. 5      m       arc length of the projection on the reference
e_y        5, 10      m       lateral error, positive to the left of the reference
e_psi      5, 10      rad     heading error psi - psi_r(s)
v          2, 5, 10   m/s     speed
delta      2, 5, 10   rad     steering angle (bicycle)
a          input      m/s^2   longitudinal acceleration
w_delta    input      rad/s   steering rate
=========  =========  ======  ==================================================================

Input units of the LPV model
============================
Eq. (11) writes B with ones, no T_s: its input is the change of v and delta over one period,
u = T_s (a, w_delta). So Table 1's u_max = (0.1, 0.3) and R = (50, 1) are in those per-step
units, and the physical command is (a, w_delta) = u / T_s: u_max means a_max = 1 m/s^2 and
w_max = 3 rad/s, exactly the car's limits in VEHICLE.md. Equivalently, in physical inputs, B is
multiplied by T_s (``lpv_B(ts) @ (a, w) == B_eq11 @ u``). The MPC works in eq. (11)'s units and
converts at its boundary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc.kernels import MPC_KERNELS

NX, NU = 4, 2  # LPV state (e_y, e_psi, v, delta) and input sizes
STATE_NAMES = ("e_y_m", "e_psi_rad", "v_mps", "delta_rad")
INPUT_NAMES = ("a_mps2", "w_delta_radps")


# ----------------------------------------------------------------------- eq. (2)
def kinematic_rhs(x: ArrayLike, u: ArrayLike, wheelbase: float) -> NDArray:
    """Eq. (2): d/dt (x, y, psi, v, delta) for inputs (a, w_delta)."""
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    v, psi, delta = x[..., 3], x[..., 2], x[..., 4]
    return np.stack(
        [v * np.cos(psi), v * np.sin(psi), v / wheelbase * np.tan(delta), u[..., 0], u[..., 1]],
        axis=-1,
    )


def kinematic_rk4(x: ArrayLike, u: ArrayLike, wheelbase: float, dt: float) -> NDArray:
    """One classical Runge-Kutta step of eq. (2) with the input held."""
    k1 = kinematic_rhs(x, u, wheelbase)
    k2 = kinematic_rhs(np.asarray(x) + 0.5 * dt * k1, u, wheelbase)
    k3 = kinematic_rhs(np.asarray(x) + 0.5 * dt * k2, u, wheelbase)
    k4 = kinematic_rhs(np.asarray(x) + dt * k3, u, wheelbase)
    return np.asarray(x) + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def kinematic_casadi(wheelbase: float):
    """Eq. (2) as a CasADi Function f(x[5], u[2]) -> dx[5] (for the NMPC)."""
    import casadi as ca

    x = ca.SX.sym("x", 5)
    u = ca.SX.sym("u", 2)
    rhs = ca.vertcat(
        x[3] * ca.cos(x[2]),
        x[3] * ca.sin(x[2]),
        x[3] / wheelbase * ca.tan(x[4]),
        u[0],
        u[1],
    )
    return ca.Function("kinematic", [x, u], [rhs], ["x", "u"], ["dx"])


# ----------------------------------------------------------------------- eq. (5)
def frenet_rhs(
    s: float, e_y: float, e_psi: float, v: float, delta: float, a: float, w: float,
    kappa: float, wheelbase: float,
) -> NDArray:
    """Eq. (5): d/dt (s, e_y, e_psi, v, delta), with kappa = kappa(s)."""
    den = 1.0 - kappa * e_y
    sdot = v * np.cos(e_psi) / den
    return np.array([
        sdot,
        v * np.sin(e_psi),
        v * (np.tan(delta) / wheelbase - kappa * np.cos(e_psi) / den),
        a,
        w,
    ])


# ------------------------------------------------------------------- eqs. (8)-(11)
def scheduling_rho2(kappa: ArrayLike, e_y: ArrayLike, e_psi: ArrayLike) -> NDArray:
    """Eq. (9) with the errors frozen (eq. 23): rho_2 = kappa cos(e_psi) / (1 - kappa e_y),
    broadcast over its arguments (the kernel :func:`rho2_frozen` computes it)."""
    k, ey, ep = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (kappa, e_y, e_psi)))
    out = np.empty(k.shape)
    _rho2_into(np.array(k.reshape(-1)), np.array(ey.reshape(-1)), np.array(ep.reshape(-1)),
               out.reshape(-1))
    return out


@MPC_KERNELS.kernel()
def rho2_frozen(kappa, e_y, cos_e_psi):
    """Eq. (9) at one point, with cos(e_psi) given (the horizon shares one)."""
    return kappa * cos_e_psi / (1.0 - kappa * e_y)


@MPC_KERNELS.kernel("none(f8[::1], f8[::1], f8[::1], f8[::1])")
def _rho2_into(kappa, e_y, e_psi, out):
    for j in range(kappa.shape[0]):
        out[j] = rho2_frozen(kappa[j], e_y[j], math.cos(e_psi[j]))


@MPC_KERNELS.kernel(
    "UniTuple(f8[:, :, ::1], 2)(f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], "
    "f8[:, ::1])")
def lpv_euler(r1, r2, a0, a1, a2, b):
    """Eq. (11) at each rho_j = (r1[j], r2[j]): A_j = A0 + A1 rho1_j + A2 rho2_j and B_j = B,
    for the affine terms given (scaled by eq. 13 or not)."""
    n, nx, nu = r1.shape[0], a0.shape[0], b.shape[1]
    A = np.empty((n, nx, nx))
    B = np.empty((n, nx, nu))
    for j in range(n):
        for r in range(nx):
            for q in range(nx):
                A[j, r, q] = a0[r, q] + r1[j] * a1[r, q] + r2[j] * a2[r, q]
            for q in range(nu):
                B[j, r, q] = b[r, q]
    return A, B


def lpv_affine_terms(ts: float, wheelbase: float) -> tuple[NDArray, NDArray, NDArray]:
    """A0, A1, A2 of eq. (11), A(rho) = A0 + A1 rho1 + A2 rho2 (the Euler discretisation of
    eq. 10); mpc.lpv.prediction scales them and is the one place that evaluates A(rho)."""
    a0 = np.eye(NX)
    a1 = np.zeros((NX, NX))
    a1[0, 1] = ts
    a1[1, 3] = ts / wheelbase
    a2 = np.zeros((NX, NX))
    a2[1, 2] = -ts
    return a0, a1, a2


def lpv_zoh(
    rho1: ArrayLike, rho2: ArrayLike, ts: float, wheelbase: float,
    scaling: ArrayLike | None = None,
) -> tuple[NDArray, NDArray]:
    """Exact zero-order-hold discretisation of eq. (10) with rho frozen over the period.

    A_c(rho) is nilpotent of order 3 (only e_y and e_psi have dynamics, driven by v and delta),
    so the matrix exponential is a finite sum: A = I + A_c T + A_c^2 T^2 / 2, and
    B = (T + A_c T^2 / 2 + A_c^2 T^3 / 6) B_c. Eq. (11) is its first-order (Euler) truncation.
    B is returned in eq. (11)'s input units (input u = T (a, w_delta)), so it reduces to B_EQ11
    when rho = 0. With ``scaling`` (the diagonal of S, eq. 12) it returns the scaled
    A_z = S^-1 A S and B_z = S^-1 B of eqs. (13)-(14) instead. Vectorised: shapes (..., 4, 4)
    and (..., 4, 2). Computed by the compiled kernel :func:`zoh_scaled` (its numpy twin is
    the tests' oracle, tests/oracles/lpv_qp.py).
    """
    r1 = np.asarray(rho1, dtype=float)
    r2 = np.asarray(rho2, dtype=float)
    shape = np.broadcast(r1, r2).shape
    s = _UNSCALED if scaling is None else np.ascontiguousarray(scaling, dtype=float)
    # Fresh, writable 1-D copies: the kernel's signature wants C-contiguous float64 arrays
    # (a broadcast view is read-only).
    a, b = zoh_scaled(np.array(np.broadcast_to(r1, shape).reshape(-1)),
                       np.array(np.broadcast_to(r2, shape).reshape(-1)), float(ts),
                       float(wheelbase), s)
    return a.reshape(*shape, NX, NX), b.reshape(*shape, NX, NU)


_UNSCALED = np.ones(NX)


@MPC_KERNELS.kernel("UniTuple(f8[:, :, ::1], 2)(f8[::1], f8[::1], f8, f8, f8[::1])")
def zoh_scaled(r1, r2, ts, wheelbase, sc):
    """:func:`lpv_zoh` at each rho_j = (r1[j], r2[j]), then S^-1 A S and S^-1 B (eqs. 10,
    13-14; ``sc`` the diagonal of S)."""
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


# B of eq. (11): the input is the per-period change of v and delta.
B_EQ11 = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


def lpv_B(ts: float) -> NDArray:
    """B for physical inputs (a, w_delta): eq. (11)'s B multiplied by the control period."""
    return ts * B_EQ11


# ------------------------------------------------------------------- eqs. (12)-(15)
@dataclass(frozen=True)
class Scaling:
    """x = S z (eq. 12): z = S^-1 x are the scaled states the MPC and the LMIs work in."""

    s: tuple[float, float, float, float]

    @property
    def S(self) -> NDArray:
        return np.diag(self.s)

    def to_scaled(self, x: ArrayLike) -> NDArray:
        return np.asarray(x, dtype=float) / np.asarray(self.s)

    def to_physical(self, z: ArrayLike) -> NDArray:
        return np.asarray(z, dtype=float) * np.asarray(self.s)

    def A(self, a: NDArray) -> NDArray:
        """Eq. (13)-(14): A_z = S^-1 A S (also for stacks of A)."""
        s = np.asarray(self.s)
        return a * s[None, :] / s[:, None]

    def B(self, b: NDArray) -> NDArray:
        """Eq. (13)-(14): B_z = S^-1 B."""
        return b / np.asarray(self.s)[:, None]
