"""Figures (matplotlib, Agg backend): references now, run comparisons later."""

from __future__ import annotations

import textwrap
from collections.abc import Collection
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.ticker import LogFormatter, MaxNLocator

from mpc.reference.feasibility import FeasibilityReport, demand
from mpc.reference.trajectory import Trajectory
from mpc.vehicle import SAV, SAV_LIMITS, ActuatorLimits
from testbed.output.atomic import save_figure


def plot_reference(
    traj: Trajectory,
    report: FeasibilityReport,
    out: str | Path,
    title: str = "",
    points: tuple[np.ndarray, np.ndarray] | None = None,
    limits: ActuatorLimits = SAV_LIMITS,
) -> Path:
    """Path coloured by speed, and along s the curvature, speed, accelerations, steering and
    steering rate, one unit per axis, each with the limits it is checked against (the
    operating envelope, mpc.envelope) in its legend."""
    d = demand(traj)
    s = d.s_m
    fig = plt.figure(figsize=(15, 9), constrained_layout=True)
    gs = fig.add_gridspec(5, 2, width_ratios=[1.0, 1.15])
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

    # One quantity's unit per axis, each line and limit in its legend.
    from mpc.reference.feasibility import DEFAULT_ENVELOPE as env

    ax_k = fig.add_subplot(gs[0, 1])
    ax_k.plot(s, traj.kappa, color="tab:blue", label="curvature κ")
    ax_k.axhline(env.kappa_max_1pm, color="tab:blue", ls=":", lw=1,
                 label=f"envelope |κ| ≤ {env.kappa_max_1pm:.3g} 1/m")
    ax_k.axhline(-env.kappa_max_1pm, color="tab:blue", ls=":", lw=1)
    ax_k.set_ylabel("κ (1/m)")

    ax_v = fig.add_subplot(gs[1, 1], sharex=ax_k)
    ax_v.plot(s, d.v_mps, color="tab:green", label="speed v_r")
    ax_v.axhspan(limits.v_min_mps, limits.v_max_mps, color="tab:green", alpha=0.08,
                 label=f"identified range {limits.v_min_mps:g}-{limits.v_max_mps:g} m/s")
    ax_v.set_ylabel("v (m/s)")

    ax_a = fig.add_subplot(gs[2, 1], sharex=ax_k)
    ax_a.plot(s, d.a_mps2, color="tab:orange", label="acceleration a")
    ax_a.plot(s, d.a_lat_mps2, color="tab:purple", alpha=0.7, label="lateral v² κ")
    ax_a.axhline(env.a_max_mps2, color="tab:orange", ls=":", lw=1,
                 label=f"|a| ≤ {env.a_max_mps2:g} m/s²")
    ax_a.axhline(-env.a_max_mps2, color="tab:orange", ls=":", lw=1)
    for sign in (1, -1):
        ax_a.axhline(sign * env.a_lat_max_mps2, color="tab:purple", ls="--", lw=0.9,
                     label=f"|v² κ| ≤ {env.a_lat_max_mps2:g} m/s²" if sign > 0 else None)
    ax_a.set_ylabel("a (m/s²)")

    ax_d = fig.add_subplot(gs[3, 1], sharex=ax_k)
    ax_d.plot(s, d.delta_rad, color="tab:red", label="atan(Lκ), kinematic")
    ax_d.plot(s, d.delta_identified_rad, color="tab:red", ls="--", alpha=0.6,
              label="identified steady steering")
    lim = limits.delta_max_rad
    edge = max(lim * 1.2, np.abs(d.delta_identified_rad).max() * 1.05)
    ax_d.axhspan(lim, edge, color="tab:red", alpha=0.1,
                 label=f"beyond the steering limit ±{lim:g} rad")
    ax_d.axhspan(-edge, -lim, color="tab:red", alpha=0.1)
    ax_d.set_ylabel("δ (rad)")

    ax_w = fig.add_subplot(gs[4, 1], sharex=ax_k)
    ax_w.plot(s, d.w_delta_radps, color="tab:brown", label="steering rate w_δ")
    ax_w.axhline(env.w_max_radps, color="tab:brown", ls=":", lw=1,
                 label=f"envelope |w_δ| ≤ {env.w_max_radps:g} rad/s")
    ax_w.axhline(-env.w_max_radps, color="tab:brown", ls=":", lw=1)
    ax_w.set_ylabel("w_δ (rad/s)")
    ax_w.set_xlabel("arc length s (m)")
    for a in (ax_k, ax_v, ax_a, ax_d, ax_w):
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    for a in (ax_k, ax_v, ax_a, ax_d):
        a.tick_params(labelbottom=False)
    verdict = "feasible" if report.feasible else "INFEASIBLE: " + report.violations[0].quantity
    laps = f" ({traj.laps} laps; one lap drawn)" if traj.laps > 1 else ""
    fig.suptitle(
        f"{traj.total_length_m:.1f} m, {traj.duration_s:.1f} s{laps}, {verdict}", fontsize=11
    )
    out = Path(out)
    try:
        save_figure(fig, out, dpi=110)
    finally:
        plt.close(fig)
    return out


# --------------------------------------------------------------------------- runs
# Where the run's summary does not say (older result folders): testbed.runner's lost-track
# bounds and mpc.params' soft error box.
DEFAULT_BOUNDS = {"lost_e_y_m": 0.5, "lost_e_psi_rad": 1.0, "soft_e_y_m": 0.1,
                  "soft_e_psi_rad": 0.5, "soft_v_mps": 0.1}
ENDED_BADLY = ("lost", "failed")


def _colour(i: int) -> str:
    """Controller ``i``'s colour, the replay's too (testbed.figures.replay.CAR_COLOURS)."""
    from testbed.figures.replay import CAR_COLOURS

    return CAR_COLOURS[i % len(CAR_COLOURS)]


#: Controller i's line style: a controller that lies exactly on another still shows, as
#: dashes over its line (lpv and nmpc often agree to a millimetre).
LINE_STYLES = ("-", (0, (5, 2)), (0, (1, 1.5)), "-.", (0, (8, 2, 1, 2, 1, 2)))


def _style(i: int) -> dict:
    """Colour, line style and width of controller ``i``: the later ones a little thinner, so
    that the first shows around them."""
    return {"color": _colour(i), "ls": LINE_STYLES[i % len(LINE_STYLES)],
            "lw": max(1.3 - 0.12 * i, 0.8)}


def _cols(rows: list[tuple]) -> dict[str, np.ndarray]:
    from testbed.runner import CSV_COLUMNS

    return {c: np.array([r[i] for r in rows], dtype=float)
            for i, c in enumerate(CSV_COLUMNS) if c != "status"}


def _peaks(data: dict[str, dict[str, np.ndarray]], n: int, apart_m: float) -> list[tuple]:
    """Up to ``n`` places (x, y, |e_y|) of the largest lateral errors of any controller, at
    least ``apart_m`` from each other."""
    cand = []
    for d in data.values():
        cand += list(zip(np.abs(d["e_y_m"]), d["x_m"], d["y_m"], strict=True))
    cand.sort(reverse=True)
    out: list[tuple] = []
    for e, x, y in cand:
        if all(np.hypot(x - px, y - py) >= apart_m for px, py, _ in out):
            out.append((x, y, e))
        if len(out) == n:
            break
    return out


def _bounds(ax, data_max: float, lines: list[tuple[float, str, str]], unit: str,
            scale: float = 1.0) -> None:
    """Symmetric y-limits from the data, the bounds drawn where they fit (within 2.5 times the
    data's range), the others named in a corner as off scale."""
    data_max = max(data_max, 1e-9)
    shown = [b for b in lines if b[0] <= 2.5 * data_max]
    top = max([1.25 * data_max] + [1.08 * b[0] for b in shown])
    ax.set_ylim(-top * scale, top * scale)
    for value, label, style in shown:
        ax.axhline(value * scale, color="k", ls=style, lw=0.9, label=label)
        ax.axhline(-value * scale, color="k", ls=style, lw=0.9)
    off = [f"{label} ±{value * scale:g} {unit}" for value, label, _ in lines
           if value > 2.5 * data_max]
    if off:
        ax.text(0.01, 0.97, "off scale: " + "; ".join(off), transform=ax.transAxes, fontsize=7.5,
                va="top", color="0.3", bbox={"fc": "white", "ec": "0.8", "alpha": 0.8})


def _mark_ends(ax, data, statuses, y_key=None, scale=1.0):
    """A dashed vertical line, in the car's colour, where a car was declared lost or failed."""
    for i, (n, d) in enumerate(data.items()):
        st = statuses.get(n, ("completed", ""))[0]
        if st in ENDED_BADLY and len(d["t_s"]):
            ax.axvline(d["t_s"][-1], color=_colour(i), ls="--", lw=1)
            ax.annotate(f"{n} {st}", (d["t_s"][-1], 0.05 + 0.1 * i),
                        xycoords=("data", "axes fraction"), xytext=(-3, 0),
                        textcoords="offset points", fontsize=7.5, ha="right",
                        color=_colour(i))


class _PlainLogFormatter(LogFormatter):
    """matplotlib's choice of which log ticks to label, written as plain numbers (0.01, 0.5,
    10) instead of its default mathtext (10^-2), whose parser took about 0.2 s of a run's
    1.4-1.9 s of figures."""

    def _num_to_string(self, x, vmin, vmax):
        return f"{x:g}"


def _plain_log(axis) -> None:
    axis.set_major_formatter(_PlainLogFormatter())
    axis.set_minor_formatter(_PlainLogFormatter(labelOnlyBase=False, minor_thresholds=(1, 0.4)))


def _finish_stack(ax, ylabels: tuple[str, ...], title: str, data: dict, statuses: dict) -> None:
    """A stack of time plots sharing t: each axis's label, grid, legend and end marks, the
    time axis at the bottom and the title on top."""
    for a, label in zip(ax, ylabels, strict=True):
        a.set_ylabel(label)
    ax[-1].set_xlabel("t (s)")
    for a in ax:
        a.grid(alpha=0.3)
        _outside_legend(a)
        _mark_ends(a, data, statuses)
    # The figure's title, not the top axis's: with the legends beside the axes, a long title
    # (a perturbed run's) centred on the axis ran off the figure's left edge.
    ax[0].figure.suptitle(title, fontsize=11)


def _outside_legend(a) -> None:
    """The axis's legend beside it, on the right: inside, it hid data (the 0.3 rad steering
    peak at 68-72 s on `paper`)."""
    a.legend(fontsize=7.5, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)


#: The run's figures, each ``figures/<name>.png``, in the order plot_run draws them.
FIGURES = ("paths", "inputs", "speed_steering", "errors", "solve_time", "solve_time_hist")


def plot_run(
    traj: Trajectory,
    runs: dict[str, list[tuple]],
    out_dir: str | Path,
    title: str = "",
    wheelbase_m: float = SAV.wheelbase_m,
    limits: ActuatorLimits = SAV_LIMITS,
    bounds: dict[str, float] | None = None,
    statuses: dict[str, tuple[str, str]] | None = None,
    only: Collection[str] | None = None,
) -> list[Path]:
    """The paper's figures 3 to 5 for a run, plus a solve-time histogram; returns the files.
    ``only``: the names in :data:`FIGURES` to draw (default all of them).

    ``runs`` maps each controller's name to its log rows (testbed.runner.CSV_COLUMNS);
    ``bounds`` holds the lost-track bounds and the soft error box (summary.json's ``bounds``);
    ``statuses`` each controller's (status, reason), to mark where a car was lost.
    """
    from mpc.vehicle import SAV

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = {n: _cols(r) for n, r in runs.items() if r}
    b = {**DEFAULT_BOUNDS, **(bounds or {})}
    statuses = statuses or {}
    files = []
    suffix = f" — {title}" if title else ""

    def save(fig, name):
        p = out / name
        try:
            save_figure(fig, p, dpi=100)
        finally:
            plt.close(fig)
        files.append(p)

    def fig_paths() -> None:
        # Fig. 5A: paths over the reference, with zooms at the largest errors (at the track's
        # scale the lines of controllers a centimetre apart cover each other).
        s = np.linspace(0, traj.total_length_m, max(int(traj.total_length_m / 0.02), 200))
        r = traj.sample(s)
        peaks = _peaks(data, 2, apart_m=0.1 * traj.total_length_m) if data else []
        # A second zoom only where the error is comparable with the largest one.
        peaks = [p for p in peaks if p[2] >= 0.25 * peaks[0][2] and p[2] > 0]
        span = np.ptp(r.x_m), np.ptp(r.y_m)
        fig = plt.figure(figsize=(12, 7), constrained_layout=True)
        if span[0] > 2.2 * max(span[1], 1e-9):  # a long, flat track: the zooms go below it
            gs = fig.add_gridspec(2, 2, height_ratios=[1.0, 1.3])
            ax = fig.add_subplot(gs[0, :])
            zooms = ([fig.add_subplot(gs[1, :])] if len(peaks) == 1 else
                     [fig.add_subplot(gs[1, k]) for k in range(len(peaks))])
        else:
            gs = fig.add_gridspec(2, 2, width_ratios=[1.7, 1.0])
            ax = fig.add_subplot(gs[:, 0])
            zooms = ([fig.add_subplot(gs[:, 1])] if len(peaks) == 1 else
                     [fig.add_subplot(gs[k, 1]) for k in range(len(peaks))])

        def draw(a, lw_ref, lw, zoom=False):
            if zoom:  # a thin line: the offsets are what the zoom is for
                a.plot(r.x_m, r.y_m, color="k", lw=1.0, ls="--", label="reference")
            else:
                a.plot(r.x_m, r.y_m, color="0.55", lw=lw_ref, alpha=0.5, solid_capstyle="butt",
                       label="reference")
            for i, (n, d) in enumerate(data.items()):
                a.plot(d["x_m"], d["y_m"], label=n, **{**_style(i), "lw": lw * _style(i)["lw"]})
                st = statuses.get(n, ("completed", ""))[0]
                if len(d["x_m"]):
                    if st in ENDED_BADLY:
                        a.plot(d["x_m"][-1], d["y_m"][-1], "X", color="#b00020", ms=11, mec="white",
                               zorder=6, label=f"{n} {st} here")
                    else:
                        a.plot(d["x_m"][-1], d["y_m"][-1], "s", color=_colour(i), ms=5,
                               mec="k", mew=0.5, zorder=5)
            a.set_aspect("equal")

        draw(ax, 4, 1.2)
        ax.plot(r.x_m[0], r.y_m[0], ">", color="k", ms=9, zorder=6, label="start")
        ax.plot(r.x_m[-1], r.y_m[-1], "o", mfc="white", mec="k", ms=8, zorder=6,
                label="end of the reference")
        ax.plot([], [], "s", color="0.5", mec="k", mew=0.5, ms=5, label="where each car ended")
        if zooms:
            ax.plot([], [], color="k", lw=1.0, ls="--", label="reference, in the zooms")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title("paths over the reference (paper fig. 5A)" + suffix, fontsize=10)
        for k, za in enumerate(zooms):
            x, y, e = peaks[k]
            half = max(0.02, 2.5 * e)  # the error is a fifth of the window or more
            draw(za, 10, 1.5, zoom=True)
            za.set_xlim(x - half, x + half)
            za.set_ylim(y - half, y + half)
            label = "AB"[k]
            what = "the largest" if k == 0 else "the next largest"
            za.set_title(f"{label}: {what} |e_y|, {100 * e:.2f} cm ({200 * half:.0f} cm window)",
                         fontsize=9)
            za.tick_params(labelsize=7)
            za.set_xlabel("x (m)", fontsize=8)
            za.set_ylabel("y (m)", fontsize=8)
            za.xaxis.set_major_locator(MaxNLocator(4))
            za.yaxis.set_major_locator(MaxNLocator(5))
            za.grid(alpha=0.3)
            # The window is too small to see at the track's scale: circle it and letter it.
            ax.plot(x, y, "o", mfc="none", mec="k", ms=14, mew=1.2, zorder=7)
            # The letter beside the circle, on the side away from the nearer edge in y (above
            # a point at the top of a flat track, it sat on the axes' title).
            low, high = float(np.min(r.y_m)), float(np.max(r.y_m))
            up = y < 0.5 * (low + high)
            ax.annotate(label, (x, y), xytext=(9, 7 if up else -7), textcoords="offset points",
                        fontsize=10, fontweight="bold", va="bottom" if up else "top")
        fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncol=5, fontsize=8)
        save(fig, "paths.png")

    def fig_inputs() -> None:
        # Fig. 3A-B: inputs
        fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True, constrained_layout=True)
        for i, (n, d) in enumerate(data.items()):
            ax[0].step(d["t_s"], d["a_mps2"], where="post", label=n, **_style(i))
            ax[1].step(d["t_s"], d["w_delta_radps"], where="post", label=n, **_style(i))
        for a, lim in ((ax[0], limits.a_max_mps2), (ax[1], limits.w_delta_max_radps)):
            a.axhline(lim, color="k", ls=":", lw=0.8)
            a.axhline(-lim, color="k", ls=":", lw=0.8)
            a.grid(alpha=0.3)
            _mark_ends(a, data, statuses)
        ax[0].set_ylabel("acceleration a (m/s²)")
        ax[1].set_ylabel("steering rate w_δ (rad/s)")
        ax[1].set_xlabel("t (s)")
        fig.suptitle("inputs (paper fig. 3A-B); dotted: limits" + suffix, fontsize=11)
        ax[0].plot([], [], color="k", ls=":", lw=0.8, label="limits")
        _outside_legend(ax[0])
        save(fig, "inputs.png")

    def fig_speed_steering() -> None:
        # Fig. 3C-D: speed and steering against their references and limits
        fig, ax = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True, constrained_layout=True)
        for i, (n, d) in enumerate(data.items()):
            ax[0].plot(d["t_s"], d["v_mps"], label=n, **_style(i))
            ax[1].plot(d["t_s"], d["delta_rad"], label=n, **_style(i))
        if data:
            d0 = next(iter(data.values()))
            ax[0].plot(d0["t_s"], d0["v_ref_mps"], "k--", lw=1, label="reference v_r")
            kappa = traj.curvature(d0["s_m"])
            ax[1].plot(d0["t_s"], np.arctan(wheelbase_m * kappa), "k--", lw=1,
                       label="reference atan(Lκ) (kinematic, eq. 2)")
            ax[1].plot(d0["t_s"], SAV.steady_state_steering(kappa, d0["v_ref_mps"]), "k:", lw=1.2,
                       label="atan(Lκ) + K_us v² κ (the identified car's understeer)")
        ax[0].axhspan(limits.v_min_mps, limits.v_max_mps, color="tab:green", alpha=0.07,
                      label=f"identified speed range {limits.v_min_mps:g}-{limits.v_max_mps:g} m/s")
        lim = limits.delta_max_rad
        ax[1].axhline(lim, color="tab:red", ls="-", lw=0.9, label=f"steering limit ±{lim:g} rad")
        ax[1].axhline(-lim, color="tab:red", ls="-", lw=0.9)
        top = max([0.05] + [float(np.abs(d["delta_rad"]).max()) for d in data.values()])
        ax[1].set_ylim(-max(1.15 * top, 1.05 * lim if lim < 2.5 * top else 0),
                       max(1.15 * top, 1.05 * lim if lim < 2.5 * top else 0))
        ax[1].text(0.01, 0.03, "δ sits beyond atan(Lκ) in turns: the compensator steers for "
                   "the identified understeer (dotted), as the real car needs",
                   transform=ax[1].transAxes, fontsize=7.5, color="0.25",
                   bbox={"fc": "white", "ec": "0.8", "alpha": 0.85})
        _finish_stack(ax, ("speed v (m/s)", "steering angle δ (rad)"),
                      "speed and steering (paper fig. 3C-D)" + suffix, data, statuses)
        save(fig, "speed_steering.png")

    def fig_errors() -> None:
        # Fig. 4: errors, with the soft error box and the lost-track bounds
        fig, ax = plt.subplots(3, 1, figsize=(10, 8), sharex=True, constrained_layout=True)
        for i, (n, d) in enumerate(data.items()):
            ax[0].plot(d["t_s"], 100 * d["e_y_m"], label=n, **_style(i))
            ax[1].plot(d["t_s"], d["e_psi_rad"], label=n, **_style(i))
            ax[2].plot(d["t_s"], d["v_mps"] - d["v_ref_mps"], label=n, **_style(i))

        def peak(key, f=lambda d, k: d[k]):
            return max([0.0] + [float(np.abs(f(d, key)).max()) for d in data.values()
                                if len(d[key])])

        _bounds(ax[0], peak("e_y_m"), [(b["soft_e_y_m"], "soft error box", ":"),
                                       (b["lost_e_y_m"], "lost beyond", "--")], "cm", scale=100)
        _bounds(ax[1], peak("e_psi_rad"), [(0.1, "the paper's bound", "-."),
                                           (b["soft_e_psi_rad"], "soft error box", ":"),
                                           (b["lost_e_psi_rad"], "lost beyond", "--")], "rad")
        _bounds(ax[2], peak("v_mps", lambda d, k: d[k] - d["v_ref_mps"]),
                [(b["soft_v_mps"], "soft error box", ":")], "m/s")
        _finish_stack(ax, ("lateral error e_y (cm)", "heading error e_ψ (rad)",
                           "speed error v − v_r (m/s)"),
                      "tracking errors (paper fig. 4)" + suffix, data, statuses)
        save(fig, "errors.png")

    def fig_solve_time() -> None:
        # Fig. 5B: solve time per step, and its histogram
        fig, ax = plt.subplots(figsize=(10, 4), constrained_layout=True)
        for i, (n, d) in enumerate(data.items()):
            ax.plot(d["t_s"], d["solve_time_ms"], label=n, **{**_style(i), "lw": 0.8})
        ax.set_yscale("log")
        _plain_log(ax.yaxis)
        ax.set_ylabel("solve time, wall (ms, log)")
        ax.set_xlabel("t (s)")
        ax.axhline(1e3 * 0.1, color="k", ls=":", lw=0.8, label="control period 100 ms")
        ax.grid(alpha=0.3, which="both")
        _outside_legend(ax)
        fig.suptitle("optimisation time per step (paper fig. 5B)" + suffix, fontsize=11)
        save(fig, "solve_time.png")

    def fig_solve_time_hist() -> None:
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
        _plain_log(ax.xaxis)
        ax.set_xlabel("solve time, wall (ms, log)")
        ax.set_ylabel("steps")
        ax.legend(fontsize=8)
        ax.set_title("solve-time histogram" + suffix)
        save(fig, "solve_time_hist.png")

    makers = {"paths": fig_paths, "inputs": fig_inputs, "speed_steering": fig_speed_steering,
              "errors": fig_errors, "solve_time": fig_solve_time,
              "solve_time_hist": fig_solve_time_hist}
    for name in FIGURES:
        if only is None or name in only:
            makers[name]()
    return files
