"""``testbed openloop``: drive the plant open loop from a command file and log its states.

Input CSV ``t_s,a_mps2,w_delta_radps``: each command holds from its time until the next row's.
The plant is sampled once per control period (0.1 s): the command in force at t = k * 0.1 s is
applied for that period. The run lasts until the last row's time plus one period. Output CSV
``t_s,x_m,y_m,psi_rad,v_mps,delta_rad,yaw_rate_radps,v_y_mps``, one row per period from t = 0,
written even if the plant diverges midway (the rows up to then, and the error is raised).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from testbed.output.atomic import write_csv
from testbed.output.csvio import InputError, numeric_columns, read_rows
from testbed.plant.car import Plant, PlantDiverged, VehicleState

INPUT_COLUMNS = ("t_s", "a_mps2", "w_delta_radps")
OUTPUT_COLUMNS = (
    "t_s", "x_m", "y_m", "psi_rad", "v_mps", "delta_rad", "yaw_rate_radps", "v_y_mps",
)
MAX_DURATION_S = 3600.0


def read_commands(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Times (s) and commands (n, 2) of an open-loop input file, checked line by line."""
    header, rows = read_rows(path)
    missing = [c for c in INPUT_COLUMNS if c not in header]
    if missing:
        raise InputError(
            f"{path}:1: missing column {', '.join(missing)} (needs {','.join(INPUT_COLUMNS)})"
        )
    cols, lines = numeric_columns(path, header, rows, INPUT_COLUMNS)
    t = cols["t_s"]
    if t[0] != 0.0:
        raise InputError(f"{path}:{lines[0]}: the first t_s must be 0, got {t[0]:g}")
    bad = np.diff(t) <= 0.0
    if np.any(bad):
        k = int(np.argmax(bad)) + 1
        raise InputError(f"{path}:{lines[k]}: t_s does not increase ({t[k]:g} after {t[k - 1]:g})")
    if t[-1] > MAX_DURATION_S:
        raise InputError(f"{path}:{lines[-1]}: t_s {t[-1]:g} s is beyond {MAX_DURATION_S:g} s")
    return t, np.column_stack([cols["a_mps2"], cols["w_delta_radps"]])


def _row(s: VehicleState) -> tuple[float, ...]:
    return (s.t_s, s.x_m, s.y_m, s.psi_rad, s.v_mps, s.delta_rad, s.yaw_rate_radps, s.v_y_mps)


def run_openloop_file(
    inputs: Path, out: Path, preset: str = "sav", speed_mps: float = 0.0
) -> int:
    """Run the file's commands on a fresh plant; write ``out``; return the number of rows."""
    t_cmd, cmds = read_commands(inputs)
    plant = Plant(preset)
    ts = plant.control_period_s
    n = int(np.floor(t_cmd[-1] / ts + 1e-9)) + 1
    rows = [_row(plant.reset(0.0, 0.0, 0.0, speed_mps))]
    try:
        for k in range(n):
            j = int(np.searchsorted(t_cmd, k * ts + 1e-9, side="right")) - 1
            a, w = cmds[j]
            rows.append(_row(plant.step(float(a), float(w))))
    finally:
        write_csv(out, OUTPUT_COLUMNS, rows)
    return len(rows)


__all__ = ["PlantDiverged", "read_commands", "run_openloop_file"]
