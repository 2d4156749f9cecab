"""`testbed run`: the lockstep run from the command line, and its result folder.

In order, so that nothing is lost and nothing is clobbered:

1. the reference is loaded and checked (exit 2 on anything wrong with it);
2. the result folder is claimed and probed (testbed.outdir: exit 2 if it cannot be used, or is
   another run's);
3. the controllers and plants are built; ``summary.json`` is written at once, saying the run
   has not finished, and each controller's CSV is appended to as the run goes
   (testbed.livelog), so that even a killed run leaves its rows;
4. the run; the first signal (SIGINT, SIGTERM, SIGHUP) ends it at the current period, any later
   one only sets a flag (testbed.signals);
5. ``summary.json`` first, then the CSVs and ``reference.csv``, then the figures and the replay.
   Each file is written whole or not at all (testbed.atomic); a file that cannot be written is
   reported in one line and the others are still written.
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from pathlib import Path

from testbed.atomic import WriteError

EXIT_OK, EXIT_LOST = 0, 1
NOT_FINISHED = ("the run stopped before it wrote its results (the process was killed?); the "
                "CSVs hold the rows up to then, and `testbed summarize DIR` rebuilds this "
                "summary from them")


def _fmt(v, scale=1.0, digits=4):
    return "-" if v is None else f"{v * scale:.{digits}g}"


RUN_COLUMNS = ("controller", "status", "e_y rms/max (cm)", "e_psi rms/max (rad)",
               "v err rms/max (m/s)", "solve med/p95/max (ms)", "step med/p95/max (ms)",
               "fail", "miss", "da (m/s²), dw (rad/s)")


def _ratio_baseline(names: list[str]) -> str | None:
    """The controller the others' times are divided by: ``lpv``, else the first LPV variant."""
    if "lpv" in names:
        return "lpv"
    return next((n for n in names if n.startswith("lpv")), None)


def print_run_table(summary: dict) -> None:
    """The run's table (every column with its unit), what the counters count, and the time
    ratios to the LPV MPC (the paper's headline figure is the NMPC / LPV MPC ratio)."""
    rows = []
    for n, c in summary["controllers"].items():
        ey, ep, ev = c["lateral_error_m"], c["heading_error_rad"], c["speed_error_mps"]
        so, st = c["solve_time_ms"], c["step_time_ms"]
        sm = c.get("command_smoothness", {})
        rows.append([
            n, c["status"], f"{_fmt(ey['rms'], 100, 3)}/{_fmt(ey['max'], 100, 3)}",
            f"{_fmt(ep['rms'], 1, 3)}/{_fmt(ep['max'], 1, 3)}",
            f"{_fmt(ev['rms'], 1, 3)}/{_fmt(ev['max'], 1, 3)}",
            f"{_fmt(so['median'], 1, 3)}/{_fmt(so['p95'], 1, 3)}/{_fmt(so['max'], 1, 3)}",
            f"{_fmt(st['median'], 1, 3)}/{_fmt(st['p95'], 1, 3)}/{_fmt(st['max'], 1, 3)}",
            str(c["solver_failures"]), str(c["deadline_misses"]),
            f"{_fmt(sm.get('a_change_rms_max_mps2'), 1, 2)}, "
            f"{_fmt(sm.get('w_change_rms_max_radps'), 1, 2)}",
        ])
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(RUN_COLUMNS)]

    def line(cells):
        return "  ".join(c.ljust(w) if i < 2 else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths, strict=True))).rstrip()

    print(line(RUN_COLUMNS))
    for r, c in zip(rows, summary["controllers"].values(), strict=True):
        print(line(r))
        if c.get("error"):
            print(f"{'':{widths[0]}s}  {c['error']}")
    ts_ms = 1e3 * summary.get("control_period_s", 0.1)
    print(textwrap.fill(
        f"fail: steps whose solve returned no usable solution (a fallback was applied); miss: "
        f"steps whose whole controller step took longer than the {ts_ms:g} ms control period; "
        f"da, dw: the largest RMS over 2 s of the per-period change of a and w_delta", 100))
    names = list(summary["controllers"])
    base = _ratio_baseline(names)
    if base is None or len(names) < 2:
        return
    b = summary["controllers"][base]
    for n in names:
        if n == base:
            continue
        c = summary["controllers"][n]
        parts = []
        for key, what in (("solve_time_ms", "solve"), ("step_time_ms", "step")):
            num, den = c[key], b[key]
            if (c["steps"] and b["steps"] and den["median"] and den["mean"]
                    and num["median"] is not None):
                parts.append(f"{what} {num['median'] / den['median']:.3g}x "
                             f"(means {num['mean'] / den['mean']:.3g}x)")
        if parts:
            paper = ("; the paper: NMPC / LPV MPC optimisation time 7x (means)"
                     if n.startswith("nmpc") else "")
            print(f"{n} / {base} time, medians: {', '.join(parts)}{paper}")


class _Bar:
    """Simulated time out of the reference's duration, on stderr (tqdm; off on a pipe)."""

    def __init__(self, total_s: float, desc: str, ts: float) -> None:
        from tqdm import tqdm

        self._ts = ts
        self._t = tqdm(total=round(total_s, 1), desc=desc, file=sys.stderr, leave=False,
                       disable=None, mininterval=0.5,
                       bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s "
                                  "simulated [{elapsed}<{remaining}]")

    def update(self, k: int) -> None:
        t = round(k * self._ts, 1)
        if t > self._t.total:  # a car still short of the end, in the run's slack
            self._t.total = t
        self._t.update(t - self._t.n)

    def close(self) -> None:
        self._t.close()


def progress_bar(total_s: float, names: list[str], ts: float):
    """A progress bar for runs that last more than a few seconds."""
    if total_s * len(names) < 20.0:
        return None
    return _Bar(total_s, ",".join(names), ts)


def _warn(message: str) -> None:
    print(f"testbed run: warning: {message}", file=sys.stderr)


def run_command(args: argparse.Namespace) -> int:
    """`testbed run` (module docstring); returns the exit code."""
    from testbed.controllers import parse_controllers
    from testbed.outdir import claim
    from testbed.perturb import parse as parse_perturb
    from testbed.reference_options import reference_for

    names = parse_controllers(args.controllers)
    pert = parse_perturb(args.perturb)
    traj, name, source, bounds = reference_for(args)
    with claim(args.out, name, args.overwrite) as folder:
        return _run_in(folder.path, args, names, pert, traj, name, source, bounds)


def _run_in(out: Path, args, names, pert, traj, name, source, bounds) -> int:
    import numpy as np

    from mpc.params import PRESETS, InconsistentParametersError
    from testbed.controllers import build_controllers, describe
    from testbed.csvio import InputError
    from testbed.livelog import LiveLog
    from testbed.plant import Plant
    from testbed.results import build_summary, write_json_atomic, write_reference
    from testbed.runner import CSV_COLUMNS, Clock, RunConfig, Runner, default_duration_s
    from testbed.signals import STOP

    lost_y, lost_psi = bounds
    params = PRESETS[args.params]
    try:
        controllers = build_controllers(
            names, traj, params, plant=None if args.no_compensation else args.plant,
            solver_max_iter=pert.solver_max_iter)
    except InconsistentParametersError as exc:
        raise InputError(f"{source}: {exc}") from None
    probe = Plant(args.plant)
    duration = args.duration if args.duration is not None else default_duration_s(traj)
    config = RunConfig(duration_s=duration, latency=args.latency, lost_e_y_m=lost_y,
                       lost_e_psi_rad=lost_psi, a_max_mps2=probe.a_max_mps2,
                       w_max_radps=probe.w_delta_max_radps,
                       fixed_duration=args.duration is not None, noise=pert.noise,
                       seed=args.seed, offset_m=pert.offset_m)

    def make_plant():
        plant = Plant(args.plant, seed=args.seed, perturbation=pert if pert.any else None)
        if pert.patch != 1.0:
            s = 0.4 * traj.total_length_m
            r = traj.sample(s)
            plant.set_patch(float(r.x_m), float(r.y_m), float(np.cos(r.psi_rad)),
                            float(np.sin(r.psi_rad)), 1.0, pert.patch)
        return plant

    runner = Runner(traj, controllers, make_plant, config)
    clock = Clock()

    def summary_now() -> dict:
        s = build_summary(name, traj, source, runner.runs, config, args.plant, probe.dt,
                          probe.control_period_s, clock.elapsed_s, args.seed,
                          soft_error_box=params.e_max[:3])
        for n, c in s["controllers"].items():
            c["description"] = describe(n)
        s["params"] = args.params
        s["perturb"] = pert.changes()
        s["compensation"] = None if args.no_compensation else args.plant
        return s

    # The folder says what it is from the start: a run killed from here on leaves a summary
    # that says so, and its rows.
    first = summary_now()
    for c in first["controllers"].values():
        c["status"], c["error"] = "interrupted", NOT_FINISHED
    write_json_atomic(out / "summary.json", first)
    write_reference(out, traj)
    live = LiveLog(out, names, CSV_COLUMNS)

    latency = args.latency if isinstance(args.latency, str) else f"{args.latency:g} ms"
    settings = [f"{args.plant} plant", f"parameters {args.params}", f"latency {latency}",
                f"seed {args.seed}", "perturb " + (args.perturb if pert.any else "none")]
    if args.no_compensation:
        settings.append("no compensation")
    limit = (f"{duration:.1f} s simulated" if args.duration is not None else
             f"the reference's {traj.duration_s:.1f} s, at most {duration:.1f} s simulated")
    print(f"running {','.join(names)} on {name} ({'; '.join(settings)}), {limit}; results in "
          f"{out}", flush=True)
    # The bar comes after the header, and counts the reference's time (the slack beyond it is
    # for a car that lags behind).
    bar = progress_bar(duration if args.duration is not None else traj.duration_s, names,
                       probe.control_period_s)

    def progress(k: int, n: int) -> None:
        if STOP.requested:
            raise KeyboardInterrupt  # the signal came while a solver held it
        live.update(runner.runs)
        if bar:
            bar.update(k)

    try:
        runs = runner.run(progress=progress)
    except Exception as exc:  # a bug in the loop itself: keep what was logged, say what failed
        runs = runner.runs
        for r in runs.values():
            if r.status == "running":
                r.status, r.error = "failed", f"the run stopped: {exc!r}"
    finally:
        STOP.hold()  # from here on, a signal only sets the flag: the folder gets written
        if bar:
            bar.close()
        live.close()
    return _write_folder(out, args, runs, traj, name, summary_now(), clock)


def _write_folder(out: Path, args, runs, traj, name: str, summary: dict, clock) -> int:
    """The results, most precious first; every file is attempted."""
    from testbed.results import write_figures_and_replay, write_json_atomic, write_logs
    from testbed.signals import STOP

    problems: list[str] = []
    try:
        write_json_atomic(out / "summary.json", summary)
    except WriteError as exc:
        problems.append(str(exc))
    problems += write_logs(out, runs)
    if STOP.requested:
        problems.append("figures and replay skipped: stopped while the results were written")
    elif not problems:
        problems += write_figures_and_replay(out, traj, runs, title=f"{name}, {args.plant} plant",
                                             plots=not args.no_plots,
                                             replay=not args.no_replay,
                                             bounds=summary["bounds"])
    else:
        problems.append("figures and replay skipped: the results could not all be written")
    print_run_table(summary)
    print(f"results in {out} ({clock.elapsed_s:.1f} s)")
    for p in problems:
        _warn(p)
    bad = [n for n, c in summary["controllers"].items() if c["status"] != "completed"]
    if any(c["status"] == "interrupted" for c in summary["controllers"].values()):
        print("testbed run: interrupted; the results so far are written", file=sys.stderr)
    write_failed = any(not p.startswith(("figures", "replay")) for p in problems)
    return EXIT_LOST if bad or write_failed else EXIT_OK


__all__ = ["print_run_table", "progress_bar", "run_command"]
