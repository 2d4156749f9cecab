"""The reference over a prediction horizon, shared by the LPV MPC and the NMPC.

Starting at the car's projection s_0 = s_bar, the horizon's points are where the reference's time
law takes it over the next periods: s_j = s(t(s_0) + j T_s) (:meth:`Trajectory.s_at_time`), with
the reference speed v_r(s_j) and curvature kappa(s_j) there. The reference is followed in space at
its speed profile: neither controller's state has an along-track error. Using the time law rather
than stepping s_{j+1} = s_j + T_s v_r(s_j) makes the horizon exact where the speed changes, and
lets it leave a start at rest (where v_r(s_0) = 0 would hold the stepped horizon still).

When rescheduling from a plan, the predicted speeds advance it instead: s_{j+1} = s_j + T_s v_j.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mpc.reference.trajectory import Trajectory


def path_horizon(
    traj: Trajectory, s0: float, n: int, ts: float, speeds: NDArray | None = None
) -> tuple[NDArray, NDArray, NDArray]:
    """Arc lengths s_0..s_n (m), and v_r (m/s) and kappa (1/m) there."""
    if speeds is None:
        t0 = float(traj.time_at(s0))
        s = traj.s_at_time(t0 + ts * np.arange(n + 1))
        s[0] = s0
        s = np.maximum.accumulate(s)
    else:
        s = np.empty(n + 1)
        s[0] = s0
        for j in range(n):
            s[j + 1] = s[j] + ts * max(float(speeds[j]), 0.0)
    v = np.empty(n + 1)
    k = np.empty(n + 1)
    for j in range(n + 1):
        v[j], k[j], _ = traj.speed_curvature(float(s[j]))
    return s, v, k
