"""The reference over a prediction horizon, shared by the LPV MPC and the NMPC.

Starting at the car's projection s_0 = s_bar, s_{j+1} = s_j + T_s v_j, where v_j is the reference
speed v_r(s_j), or a predicted speed when rescheduling. The reference is followed in space at its
speed profile: neither controller's state has an along-track error.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mpc.reference import Trajectory


def path_horizon(
    traj: Trajectory, s0: float, n: int, ts: float, speeds: NDArray | None = None
) -> tuple[NDArray, NDArray, NDArray]:
    """Arc lengths s_0..s_n (m), and v_r (m/s) and kappa (1/m) there."""
    s = np.empty(n + 1)
    v = np.empty(n + 1)
    k = np.empty(n + 1)
    sj = s0
    for j in range(n + 1):
        vj, kj, _ = traj.speed_curvature(sj)
        s[j], v[j], k[j] = sj, vj, kj
        sj += ts * (vj if speeds is None else max(float(speeds[j]), 0.0))
    return s, v, k
