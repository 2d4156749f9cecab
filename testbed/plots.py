"""Figures (matplotlib, Agg backend): references now, run comparisons later."""

from __future__ import annotations

import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection

from mpc.feasibility import FeasibilityReport, demand
from mpc.reference import Trajectory
from mpc.vehicle import SAV_LIMITS, ActuatorLimits


def plot_reference(
    traj: Trajectory,
    report: FeasibilityReport,
    out: str | Path,
    title: str = "",
    points: tuple[np.ndarray, np.ndarray] | None = None,
    limits: ActuatorLimits = SAV_LIMITS,
) -> Path:
    """Path coloured by speed, and curvature, speed, steering demand along s, with the limits."""
    d = demand(traj)
    s = d.s_m
    fig = plt.figure(figsize=(12, 7.5), constrained_layout=True)
    gs = fig.add_gridspec(3, 2, width_ratios=[1.1, 1.0])
    ax_path = fig.add_subplot(gs[:, 0])
    xy = np.column_stack([traj.x, traj.y])
    segs = np.stack([xy[:-1], xy[1:]], axis=1)
    lc = LineCollection(segs, cmap="viridis", linewidths=2.5)
    lc.set_array(0.5 * (traj.v[:-1] + traj.v[1:]))
    ax_path.add_collection(lc)
    if points is not None:
        ax_path.plot(points[0], points[1], ".", ms=2, color="0.6", label="given points", zorder=0)
        ax_path.legend(loc="best")
    ax_path.plot(traj.x[0], traj.y[0], "o", color="tab:green", ms=8, label="start")
    ax_path.annotate("start", (traj.x[0], traj.y[0]), textcoords="offset points", xytext=(6, 6))
    ax_path.autoscale()
    ax_path.set_aspect("equal")
    ax_path.set_xlabel("x (m)")
    ax_path.set_ylabel("y (m)")
    fig.colorbar(lc, ax=ax_path, label="reference speed v_r (m/s)", shrink=0.6)
    ax_path.set_title(textwrap.fill(title or traj.source, 60), fontsize=10)

    ax_k = fig.add_subplot(gs[0, 1])
    ax_k.plot(s, traj.kappa, color="tab:blue")
    ax_k.set_ylabel("curvature κ (1/m)")
    ax_k.grid(alpha=0.3)

    ax_v = fig.add_subplot(gs[1, 1], sharex=ax_k)
    ax_v.plot(s, d.v_mps, color="tab:green", label="speed v_r (m/s)")
    ax_v.plot(s, d.a_mps2, color="tab:orange", label="acceleration (m/s²)")
    ax_v.plot(s, d.a_lat_mps2, color="tab:purple", alpha=0.7, label="lateral acc. (m/s²)")
    for lim in (limits.v_min_mps, limits.v_max_mps):
        ax_v.axhline(lim, color="tab:green", ls=":", lw=1)
    ax_v.set_ylabel("speed, accelerations")
    ax_v.legend(fontsize=8, loc="upper right")
    ax_v.grid(alpha=0.3)

    ax_d = fig.add_subplot(gs[2, 1], sharex=ax_k)
    ax_d.plot(s, d.delta_rad, color="tab:red", label="steering atan(Lκ) (rad)")
    ax_d.plot(s, d.delta_identified_rad, color="tab:red", ls="--", alpha=0.6,
              label="identified steady-state steering (rad)")
    ax_d.plot(s, d.w_delta_radps, color="tab:brown", alpha=0.7, label="steering rate (rad/s)")
    lim = limits.delta_max_rad
    ax_d.axhspan(lim, max(lim * 1.2, np.abs(d.delta_identified_rad).max() * 1.05),
                 color="tab:red", alpha=0.1)
    ax_d.axhspan(-max(lim * 1.2, np.abs(d.delta_identified_rad).max() * 1.05), -lim,
                 color="tab:red", alpha=0.1)
    ax_d.set_ylabel("steering demand")
    ax_d.set_xlabel("arc length s (m)")
    ax_d.legend(fontsize=8, loc="upper right")
    ax_d.grid(alpha=0.3)
    verdict = "feasible" if report.feasible else "INFEASIBLE: " + report.violations[0].quantity
    laps = f" ({traj.laps} laps; one lap drawn)" if traj.laps > 1 else ""
    fig.suptitle(
        f"{traj.total_length_m:.1f} m, {traj.duration_s:.1f} s{laps}, {verdict}", fontsize=11
    )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
