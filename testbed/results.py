"""The result folder of ``testbed run`` (docs/contract.md, "Result folder").

- ``summary.json``;
- one ``<controller>.csv`` per controller (testbed.runner.CSV_COLUMNS);
- ``reference.csv`` (the reference path, for replays);
- ``figures/``;
- ``replay.html``.

Every file is written through testbed.output.atomic: to a temporary name, renamed into place, and
removed if writing fails, so a crash or a full disk never leaves a half-written file.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Protocol

import numpy as np

from mpc.reference.trajectory import Trajectory
from testbed.output.atomic import WriteError, write_csv
from testbed.output.provenance import environment, machine_load
from testbed.runner import CSV_COLUMNS, ControllerRun, RunConfig, summarize
from testbed.smoothness import reference_demand
from testbed.stats import time_stats


class FigureJobs(Protocol):
    """What :func:`write_figures_and_replay` asks of helpers that draw the figures
    (:class:`testbed.cli.figure_workers.FigureWorkers` is one)."""

    def submit(self, rows: dict[str, list], out_dir: Path, title: str, bounds: dict | None,
               statuses: dict[str, tuple[str, str]]) -> None: ...

    def collect(self) -> list[str]: ...

def build_summary(
    scenario: str, traj: Trajectory, source: str, runs: dict[str, ControllerRun],
    config: RunConfig, plant: str, physics_timestep_s: float, control_period_s: float,
    wall_s: float, seed: int, soft_error_box: tuple[float, float, float] | None = None,
    load: dict | None = None,
) -> dict:
    """The contract's summary.json (docs/contract.md). ``soft_error_box`` is the MPC's
    (e_y m, e_psi rad, speed m/s) box, drawn in the figures and the replay; ``load`` the
    runner's record of the machine's load (testbed.output.provenance.machine_load; now, if None)."""

    soft_box = {} if soft_error_box is None else dict(zip(
        ("soft_e_y_m", "soft_e_psi_rad", "soft_v_mps"), map(float, soft_error_box),
        strict=True))
    return {
        "scenario": scenario,
        "trajectory": {"source": source, "length_m": traj.total_length_m,
                       "duration_s": traj.duration_s},
        "control_period_s": control_period_s,
        "physics_timestep_s": physics_timestep_s,
        "plant": plant,
        "latency": config.latency,
        "duration_s": config.duration_s,
        "seed": seed,
        "wall_time_s": wall_s,
        "bounds": {"lost_e_y_m": config.lost_e_y_m, "lost_e_psi_rad": config.lost_e_psi_rad,
                   **soft_box},
        "reference_demand": reference_demand(traj, control_period_s),
        "controllers": {n: _with_latency(summarize(r, control_period_s), config, r)
                        for n, r in runs.items()},
        "load": dict(load) if load is not None else machine_load(),
        "environment": environment(),
    }


def _with_latency(summary: dict, config: RunConfig, run: ControllerRun) -> dict:
    """With ``--latency measured`` each command reaches the plant its step's wall time late
    (testbed.runner): what that added to the plant's delay, and the steps that overran the
    control period (their commands were applied a period or more later)."""
    if config.latency == "measured":
        summary["measured_latency"] = {
            "overruns": run.deadline_misses,
            "added_delay_ms": time_stats(r.step_time_ms for r in run.rows),
        }
    return summary


# The logs of versions before the step's CPU time (testbed.runner.LogRow.step_cpu_ms).
LEGACY_COLUMNS = tuple(c for c in CSV_COLUMNS if c != "step_cpu_ms")
USABLE = ("optimal", "inaccurate")  # mpc.controller.Status.usable, as the CSV spells it
REFERENCE_SPACING_M = 0.02
MAX_REFERENCE_ROWS = 200_000  # reference.csv is for the replay: a 4 km reference at 2 cm


def write_reference(out: Path, traj: Trajectory) -> None:
    """reference.csv: the reference path every 2 cm (at most MAX_REFERENCE_ROWS rows), for the
    replay. Written before the run, so that a killed run's folder can still be replayed."""
    n = min(max(int(traj.total_length_m / REFERENCE_SPACING_M), 200), MAX_REFERENCE_ROWS)
    s = np.linspace(0.0, traj.total_length_m, n)
    r = traj.sample(s)
    write_csv(out / "reference.csv", ("s_m", "x_m", "y_m", "psi_rad", "v_mps"),
              zip(s.tolist(), r.x_m.tolist(), r.y_m.tolist(), r.psi_rad.tolist(),
                  r.v_mps.tolist(), strict=True))


def write_logs(out: Path, runs: dict[str, ControllerRun]) -> list[str]:
    """Each controller's CSV, whole; returns the files that could not be written (each
    attempted: one failure does not cost the others)."""
    problems = []
    for name, run in runs.items():
        try:
            write_csv(out / f"{name}.csv", CSV_COLUMNS, run.rows)
        except WriteError as exc:
            problems.append(str(exc))
    return problems


def as_logged(rows: list[tuple]) -> list[tuple]:
    """``rows`` as a controller's CSV holds them: each float rounded as
    testbed.output.atomic.write_csv writes it (9 significant digits)."""
    return [tuple(float(f"{x:.9g}") if isinstance(x, float) else x for x in r) for r in rows]


def read_log(csv_path: Path) -> list[tuple]:
    """A controller's CSV as the run's log rows (testbed.runner.CSV_COLUMNS: the numbers as
    floats, the status as text); a last row cut by a kill is left out, the ones before it
    stand. A log of before the ``step_cpu_ms`` column gets NaN there."""
    from testbed.output.csvio import InputError, checked_float, read_rows

    header, rows = read_rows(csv_path)
    legacy = tuple(header) == LEGACY_COLUMNS  # no step_cpu_ms: its statistics are null
    if tuple(header) != CSV_COLUMNS and not legacy:
        raise InputError(f"{csv_path}: not a controller log (its header is not "
                         f"{','.join(CSV_COLUMNS)})")
    parsed = []
    for k, (lineno, cells) in enumerate(rows):
        if len(cells) != len(header):
            if k == len(rows) - 1 and len(cells) < len(header):
                break  # the last row, cut by a kill: the ones before it stand
            # Anywhere else it is not a cut: the rows after it would be lost without a word.
            raise InputError(f"{csv_path}:{lineno}: {len(cells)} cells where the header has "
                             f"{len(header)} (only the last row may be cut short, by a kill)")
        values = [checked_float(csv_path, lineno, c, x)
                  for c, x in zip(header[:-1], cells[:-1], strict=True)]
        if legacy:
            values.append(math.nan)  # no step_cpu_ms logged: its statistics are null
        parsed.append((*values, cells[-1]))
    return parsed


def run_title(summary: dict) -> str:
    """The figures' title of a run: its reference and plant, and what else makes it not the
    nominal run (a perturbation with its seed, a latency, no compensation, a reference beyond
    the plant's grip or steering), as the console's header says them."""
    parts = [f"{summary.get('scenario', '?')}, {summary.get('plant', '?')} plant"]
    perturb = summary.get("perturb") or {}
    if perturb:
        parts.append("perturb " + ",".join(f"{k}={v:g}" if isinstance(v, int | float) else
                                           f"{k}={v}" for k, v in perturb.items())
                     + f", seed {summary.get('seed', 0)}")
    latency = summary.get("latency", "none")
    if latency not in ("none", 0, 0.0, None):
        parts.append(f"latency {latency:g} ms" if isinstance(latency, int | float) else
                     f"latency {latency}")
    if "compensation" in summary and summary["compensation"] is None:
        parts.append("no compensation")
    # A reference that asks more than the plant gives (testbed.grip): every status shown is
    # on a reference it cannot follow.
    from testbed.output.console import beyond_plant

    parts += [f"beyond this plant's {k}" for k in beyond_plant(summary)]
    return "; ".join(parts)


def rebuild_summary(folder: Path) -> tuple[dict, list[str]]:
    """summary.json rebuilt from a result folder's CSVs (a run that was killed leaves the
    summary it wrote at its start and the rows it flushed): the statistics of each controller
    recomputed from its rows; the settings kept from the old summary. Returns the summary and
    the controllers whose status was changed."""
    from testbed.output.csvio import InputError, read_json
    from testbed.output.outdir import controller_csv

    path = folder / "summary.json"
    old = read_json(path)
    if not isinstance(old, dict) or not isinstance(old.get("controllers"), dict):
        raise InputError(f"{path}: not a run's summary (no 'controllers' object)")
    ts = old.get("control_period_s", 0.1)
    ts = ts if isinstance(ts, int | float) and 0.0 < ts < 10.0 else 0.1
    changed = []
    new = dict(old)
    new["controllers"] = {}
    for name, c in old["controllers"].items():
        c = c if isinstance(c, dict) else {}
        csv_path = controller_csv(folder, name, path)
        parsed = read_log(csv_path)
        status = str(c.get("status", "interrupted"))
        error = str(c.get("error", ""))
        if status not in ("completed", "lost", "failed"):
            t_end = parsed[-1][0] if parsed else 0.0
            status, error = "interrupted", (f"rebuilt by `testbed summarize` from {len(parsed)} "
                                            f"logged rows: the run stopped after t = {t_end:.1f} s")
            changed.append(name)
        run = ControllerRun(name=name, rows=parsed, status=status, error=error,
                            solver_failures=sum(1 for r in parsed
                                                if r[-1].split("+")[0] not in USABLE),
                            deadline_misses=sum(1 for r in parsed if r[13] > 1e3 * ts))
        summ = summarize(run, ts)
        summ = {**summ, **{k: v for k, v in c.items() if k in ("description", "estimates",
                                                               "compensated")}}
        # Counters the rows cannot tell are kept from the old summary when it had them.
        for k in ("solver_failures", "constraint_violations", "saturated_steps"):
            if k in c and status == c.get("status"):
                summ[k] = c[k]
        new["controllers"][name] = summ
    return new, changed


EXPORT_COLUMNS = ("s_m", "x_m", "y_m", "psi_rad", "kappa_1pm", "v_mps", "t_s")


def export_reference(path: Path, traj: Trajectory) -> int:
    """Write the reference exactly as a run uses it, one row per table point over all laps
    (the contract's ``testbed trajectory --export``); returns the number of rows."""
    n = round(traj.total_length_m / traj.ds_m)
    s = np.arange(n + 1) * traj.ds_m
    r = traj.sample(s)
    write_csv(path, EXPORT_COLUMNS,
              zip(s.tolist(), r.x_m.tolist(), r.y_m.tolist(), r.psi_rad.tolist(),
                  r.kappa_1pm.tolist(), r.v_mps.tolist(), r.t_s.tolist(), strict=True))
    return n + 1


# The only columns a machine changes between two runs of the same experiment.
TIMING_COLUMNS = ("solve_time_ms", "step_time_ms", "step_cpu_ms")


def _rows_without_timing(path: Path) -> list[list[str]]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    keep = [i for i, c in enumerate(rows[0]) if c not in TIMING_COLUMNS]
    return [[r[i] for i in keep] for r in rows]


def compare_runs(a: Path, b: Path) -> list[str]:
    """The differences between two result folders' controller CSVs, timing columns aside
    (empty if they are the same run: scripts/compare_runs.py, tests/test_experiment.py). The
    reference's table and the input file's copy are not a controller's log."""
    problems = []
    skip = ("reference.csv", "input.csv")
    names_a = sorted(p.name for p in a.glob("*.csv") if p.name not in skip)
    names_b = sorted(p.name for p in b.glob("*.csv") if p.name not in skip)
    if names_a != names_b:
        return [f"{a} has {names_a}, {b} has {names_b}"]
    for name in names_a:
        ra, rb = _rows_without_timing(a / name), _rows_without_timing(b / name)
        if ra == rb:
            continue
        for k, (x, y) in enumerate(zip(ra, rb, strict=False)):
            if x != y:
                problems.append(f"{name}: line {k + 1} differs:\n  {','.join(x)}\n  "
                                f"{','.join(y)}")
                break
        else:
            problems.append(f"{name}: {len(ra)} lines against {len(rb)}")
    return problems



def write_figures_and_replay(
    out: Path, traj: Trajectory, runs: dict[str, ControllerRun], title: str,
    plots: bool = True, replay: bool = True, bounds: dict[str, float] | None = None,
    workers: FigureJobs | None = None,
) -> list[str]:
    """Figures and replay; returns what could not be made (never raises for them).
    ``bounds`` is summary.json's (lost-track bounds, soft error box); ``workers``, helper
    processes that draw the figures while this one writes the replay
    (:mod:`testbed.cli.figure_workers`), started on the experiment whose reference ``traj`` is."""
    problems = []
    # The figures are drawn from the rows as the CSVs hold them (9 significant digits), so
    # that `testbed plot DIR` redraws them byte for byte from the folder.
    rows = {n: as_logged(r.rows) for n, r in runs.items()}
    statuses = {n: (r.status, r.error) for n, r in runs.items()}
    helped = plots and workers is not None
    if helped:
        workers.submit({n: [list(r) for r in rs] for n, rs in rows.items()}, out / "figures",
                       title, bounds, statuses)
    elif plots:
        try:
            from testbed.figures.plots import plot_run

            plot_run(traj, rows, out / "figures", title=title, bounds=bounds,
                     statuses=statuses)
        except Exception as exc:  # a figure must never cost the run's data
            problems.append(f"figures: {exc}")
    replay_problems = []
    if replay:
        try:
            from testbed.figures.replay import load_run, write_html

            write_html(out / "replay.html", load_run(out))
        except Exception as exc:
            replay_problems.append(f"replay: {exc}")
    if helped:
        problems += workers.collect()
    return problems + replay_problems


__all__ = [
    "build_summary",
    "environment",
    "export_reference",
    "read_log",
    "rebuild_summary",
    "run_title",
    "write_figures_and_replay",
    "write_logs",
    "write_reference",
]
