"""A reference's scalar evaluation in plain Python: the oracle of its compiled kernels.

The package evaluates one arc length through :mod:`mpc.reference.horizon_compiled`
(``Trajectory.speed_curvature``); this is the same cubic Hermite interpolation of the tables,
written with plain floats, so that tests/test_reference.py can hold the kernel to it (the same
operations in the same order: equal to the last bit).
"""

from __future__ import annotations

from mpc.reference.trajectory import Trajectory


def hermite_cell(s: float, h: float, n: int) -> tuple[int, float, float, float, float, float]:
    """Cell index, fraction and the four cubic Hermite weights at one arc length (plain floats;
    the derivative weights are multiplied by the step h)."""
    q = s / h
    i = min(int(q), n - 1)
    tau = q - i
    t2 = tau * tau
    t3 = t2 * tau
    return (i, tau, 2 * t3 - 3 * t2 + 1, (t3 - 2 * t2 + tau) * h, -2 * t3 + 3 * t2,
            (t3 - t2) * h)


def speed_curvature(traj: Trajectory, s: float) -> tuple[float, float, float]:
    """v_r (m/s), kappa (1/m) and dkappa/ds (1/m^2) at one arc length s (m): lapping on a
    closed path, the end speed and zero curvature past an open one's ends."""
    n = len(traj.x) - 1
    length = traj.length_m
    if traj.closed:
        sw = s % length
    else:
        if s > length or s < 0.0:
            return float(traj.v[-1] if s > 0 else traj.v[0]), 0.0, 0.0
        sw = s
    i, tau, h00, h10, h01, h11 = hermite_cell(sw, traj.ds_m, n)
    v = h00 * traj.v[i] + h10 * traj.dv[i] + h01 * traj.v[i + 1] + h11 * traj.dv[i + 1]
    dk0, dk1 = float(traj.dkappa[i]), float(traj.dkappa[i + 1])
    k = h00 * traj.kappa[i] + h10 * dk0 + h01 * traj.kappa[i + 1] + h11 * dk1
    return float(v), float(k), (1.0 - tau) * dk0 + tau * dk1
