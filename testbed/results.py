"""The result folder of ``testbed run`` (docs/contract.md, "Result folder").

- ``summary.json``;
- one ``<controller>.csv`` per controller (testbed.runner.CSV_COLUMNS);
- ``reference.csv`` (the reference path, for replays);
- ``figures/``;
- ``replay.html``.

Every file is written to a temporary name and renamed into place, so a crash never leaves a
half-written file.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

import numpy as np

from mpc.reference import Trajectory
from testbed.csvio import write_csv_atomic
from testbed.runner import CSV_COLUMNS, ControllerRun, RunConfig, summarize
from testbed.smoothness import reference_demand

PACKAGES = ("numpy", "scipy", "mujoco", "casadi", "osqp", "clarabel", "daqp", "cvxpy",
            "meshcat", "matplotlib")


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git_commit() -> str:
    try:
        r = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                           timeout=5, cwd=Path(__file__).resolve().parent)
        return r.stdout.strip() if r.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def environment() -> dict:
    pk = {}
    for p in PACKAGES:
        try:
            pk[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            pk[p] = None
    return {"python": platform.python_version(), "packages": pk, "cpu": _cpu(),
            "cores": os.cpu_count(), "git_commit": _git_commit()}


def write_json_atomic(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=False, default=_jsonable))
    os.replace(tmp, path)


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def build_summary(
    scenario: str, traj: Trajectory, source: str, runs: dict[str, ControllerRun],
    config: RunConfig, plant: str, physics_timestep_s: float, control_period_s: float,
    wall_s: float, seed: int, soft_error_box: tuple[float, float, float] | None = None,
) -> dict:
    """The contract's summary.json (docs/contract.md). ``soft_error_box`` is the MPC's
    (e_y m, e_psi rad, speed m/s) box, drawn in the figures and the replay."""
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
        "controllers": {n: summarize(r, control_period_s) for n, r in runs.items()},
        "environment": environment(),
    }


def write_logs(out: Path, traj: Trajectory, runs: dict[str, ControllerRun]) -> None:
    for name, run in runs.items():
        write_csv_atomic(out / f"{name}.csv", CSV_COLUMNS, run.rows)
    s = np.linspace(0.0, traj.total_length_m, max(int(traj.total_length_m / 0.02), 200))
    r = traj.sample(s)
    write_csv_atomic(out / "reference.csv", ("s_m", "x_m", "y_m", "psi_rad", "v_mps"),
                     zip(s.tolist(), r.x_m.tolist(), r.y_m.tolist(), r.psi_rad.tolist(),
                         r.v_mps.tolist(), strict=True))


EXPORT_COLUMNS = ("s_m", "x_m", "y_m", "psi_rad", "kappa_1pm", "v_mps", "t_s")


def export_reference(path: Path, traj: Trajectory) -> int:
    """Write the reference exactly as a run uses it, one row per table point over all laps
    (the contract's ``testbed trajectory --export``); returns the number of rows."""
    n = round(traj.total_length_m / traj.ds_m)
    s = np.arange(n + 1) * traj.ds_m
    r = traj.sample(s)
    write_csv_atomic(path, EXPORT_COLUMNS,
                     zip(s.tolist(), r.x_m.tolist(), r.y_m.tolist(), r.psi_rad.tolist(),
                         r.kappa_1pm.tolist(), r.v_mps.tolist(), r.t_s.tolist(), strict=True))
    return n + 1


def write_figures_and_replay(
    out: Path, traj: Trajectory, runs: dict[str, ControllerRun], title: str,
    plots: bool = True, replay: bool = True, bounds: dict[str, float] | None = None,
) -> list[str]:
    """Figures and replay; returns what could not be made (never raises for them).
    ``bounds`` is summary.json's (lost-track bounds, soft error box)."""
    problems = []
    rows = {n: r.rows for n, r in runs.items()}
    if plots:
        try:
            from testbed.plots import plot_run

            plot_run(traj, rows, out / "figures", title=title, bounds=bounds,
                     statuses={n: (r.status, r.error) for n, r in runs.items()})
        except Exception as exc:  # a figure must never cost the run's data
            problems.append(f"figures: {exc}")
    if replay:
        try:
            from testbed.replay import load_run, write_html

            write_html(out / "replay.html", load_run(out))
        except Exception as exc:
            problems.append(f"replay: {exc}")
    return problems


__all__ = [
    "build_summary",
    "environment",
    "export_reference",
    "write_figures_and_replay",
    "write_json_atomic",
    "write_logs",
]
