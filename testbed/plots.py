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


# --------------------------------------------------------------------------- runs
def _colour(i: int) -> str:
    return f"C{i % 10}"


def _cols(rows: list[tuple]) -> dict[str, np.ndarray]:
    from testbed.runner import CSV_COLUMNS

    return {c: np.array([r[i] for r in rows], dtype=float)
            for i, c in enumerate(CSV_COLUMNS) if c != "status"}


def plot_run(
    traj: Trajectory,
    runs: dict[str, list[tuple]],
    out_dir: str | Path,
    title: str = "",
    wheelbase_m: float = 0.174,
    limits: ActuatorLimits = SAV_LIMITS,
) -> list[Path]:
    """The paper's figures 3 to 5 for a run, plus a solve-time histogram; returns the files.

    ``runs`` maps each controller's name to its log rows (testbed.runner.CSV_COLUMNS).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = {n: _cols(r) for n, r in runs.items() if r}
    files = []
    suffix = f" — {title}" if title else ""

    def save(fig, name):
        p = out / name
        fig.savefig(p, dpi=100)
        plt.close(fig)
        files.append(p)

    # Fig. 5A: paths over the reference
    fig, ax = plt.subplots(figsize=(8, 7), constrained_layout=True)
    s = np.linspace(0, traj.total_length_m, max(int(traj.total_length_m / 0.02), 200))
    r = traj.sample(s)
    ax.plot(r.x_m, r.y_m, color="0.3", lw=3, alpha=0.35, label="reference")
    for i, (n, d) in enumerate(data.items()):
        ax.plot(d["x_m"], d["y_m"], color=_colour(i), lw=1.2, label=n)
    ax.plot(r.x_m[0], r.y_m[0], "o", color="tab:green", label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("paths over the reference (paper fig. 5A)" + suffix)
    ax.legend(loc="best", fontsize=8)
    save(fig, "paths.png")

    # Fig. 3A-B: inputs
    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True, constrained_layout=True)
    for i, (n, d) in enumerate(data.items()):
        ax[0].step(d["t_s"], d["a_mps2"], where="post", color=_colour(i), lw=1, label=n)
        ax[1].step(d["t_s"], d["w_delta_radps"], where="post", color=_colour(i), lw=1, label=n)
    for a, lim in ((ax[0], limits.a_max_mps2), (ax[1], limits.w_delta_max_radps)):
        a.axhline(lim, color="k", ls=":", lw=0.8)
        a.axhline(-lim, color="k", ls=":", lw=0.8)
        a.grid(alpha=0.3)
    ax[0].set_ylabel("acceleration a (m/s²)")
    ax[1].set_ylabel("steering rate w_δ (rad/s)")
    ax[1].set_xlabel("t (s)")
    ax[0].set_title("inputs (paper fig. 3A-B); dotted: limits" + suffix)
    ax[0].legend(fontsize=8, loc="upper right")
    save(fig, "inputs.png")

    # Fig. 3C-D: speed and steering against their references
    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True, constrained_layout=True)
    for i, (n, d) in enumerate(data.items()):
        ax[0].plot(d["t_s"], d["v_mps"], color=_colour(i), lw=1, label=n)
        ax[1].plot(d["t_s"], d["delta_rad"], color=_colour(i), lw=1, label=n)
    if data:
        d0 = next(iter(data.values()))
        ax[0].plot(d0["t_s"], d0["v_ref_mps"], "k--", lw=1, label="reference v_r")
        kappa = traj.curvature(d0["s_m"])
        ax[1].plot(d0["t_s"], np.arctan(wheelbase_m * kappa), "k--", lw=1,
                   label="reference atan(Lκ)")
    ax[0].set_ylabel("speed v (m/s)")
    ax[1].set_ylabel("steering angle δ (rad)")
    ax[1].set_xlabel("t (s)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="upper right")
    ax[0].set_title("speed and steering (paper fig. 3C-D)" + suffix)
    save(fig, "speed_steering.png")

    # Fig. 4: errors
    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True, constrained_layout=True)
    for i, (n, d) in enumerate(data.items()):
        ax[0].plot(d["t_s"], 100 * d["e_y_m"], color=_colour(i), lw=1, label=n)
        ax[1].plot(d["t_s"], d["e_psi_rad"], color=_colour(i), lw=1, label=n)
    ax[1].axhline(0.1, color="k", ls=":", lw=0.8, label="0.1 rad (the paper's bound)")
    ax[1].axhline(-0.1, color="k", ls=":", lw=0.8)
    ax[0].set_ylabel("lateral error e_y (cm)")
    ax[1].set_ylabel("heading error e_ψ (rad)")
    ax[1].set_xlabel("t (s)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="upper right")
    ax[0].set_title("tracking errors (paper fig. 4)" + suffix)
    save(fig, "errors.png")

    # Fig. 5B: solve time per step, and its histogram
    fig, ax = plt.subplots(figsize=(10, 4), constrained_layout=True)
    for i, (n, d) in enumerate(data.items()):
        ax.plot(d["t_s"], d["solve_time_ms"], color=_colour(i), lw=0.8, label=n)
    ax.set_yscale("log")
    ax.set_ylabel("solve time (ms, log)")
    ax.set_xlabel("t (s)")
    ax.axhline(1e3 * 0.1, color="k", ls=":", lw=0.8, label="control period 100 ms")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title("optimisation time per step (paper fig. 5B)" + suffix)
    save(fig, "solve_time.png")

    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    pos = [d["solve_time_ms"][d["solve_time_ms"] > 0] for d in data.values()]
    if any(p.size for p in pos):
        lo = min(p.min() for p in pos if p.size)
        hi = max(p.max() for p in pos if p.size)
        bins = np.geomspace(lo * 0.9, hi * 1.1, 60)
        for i, (n, p) in enumerate(zip(data, pos, strict=True)):
            if p.size:
                ax.hist(p, bins=bins, color=_colour(i), alpha=0.6,
                        label=f"{n} (median {np.median(p):.3g} ms)")
    ax.set_xscale("log")
    ax.set_xlabel("solve time (ms, log)")
    ax.set_ylabel("steps")
    ax.legend(fontsize=8)
    ax.set_title("solve-time histogram" + suffix)
    save(fig, "solve_time_hist.png")
    return files
