"""References no one here tuned for run to the end (issue 12): real circuits with their fastest
speed profile, a rest-to-rest stop-and-go law and a hairpin braked into, on the `sav` plant.

Three of the 25 circuits run here, those with the tightest corners in their first 120 m at 1:15
(`python scripts/circuits.py` runs every one and writes the table into BENCHMARKS.md). Each ran
into the per-reference LMI synthesis's traceback before the envelope certificate.
"""

from __future__ import annotations

import csv
import json

import pytest

from testbed.references import circuits
from testbed.runner import STOP_SPEED_MPS, STOP_TOLERANCE_M
from tests.conftest import run_cli

PROFILE = ["--speed-profile", "--speed", "1.8", "--safety", "0.7"]


def run(capsys, tmp_path, name, columns, opts):
    f = circuits.write_csv(tmp_path / f"{name}.csv", columns)
    out = tmp_path / name
    code, _, err = run_cli(capsys, "run", "--trajectory", str(f), *opts, "--out", str(out),
                              "--no-plots", "--no-replay")
    return code, json.loads((out / "summary.json").read_text()), out, err


@pytest.mark.parametrize("name", ["Spielberg", "Norisring", "Monza"])
def test_a_circuit_segment_runs_to_the_end(capsys, tmp_path, name):
    x, y = circuits.circuit_segment(name)
    code, s, _, err = run(capsys, tmp_path, name, {"x_m": x, "y_m": y}, PROFILE)
    assert code == 0, err
    for c in s["controllers"].values():
        assert c["status"] == "completed" and c["solver_failures"] == 0
        # The compensation's estimates of the nominal car: the steering delay within 10 ms of
        # VEHICLE.md's 0.184 s (one candidate step), the stiffness scale within its clip.
        est = c["estimates"]
        assert abs(est["steer_delay_s"] - 0.184) <= 0.01
        assert 1 / 3 <= est["stiffness_scale"] <= 3


def test_a_stop_and_go_law_launches_tracks_and_stops(capsys, tmp_path):
    t, x, y = circuits.stop_and_go()
    code, s, out, err = run(capsys, tmp_path, "stop-and-go", {"t_s": t, "x_m": x, "y_m": y}, [])
    assert code == 0, err
    end = s["trajectory"]["length_m"]
    for name, c in s["controllers"].items():
        assert c["status"] == "completed" and c["solver_failures"] == 0
        rows = list(csv.DictReader(open(out / f"{name}.csv")))
        assert float(rows[0]["v_mps"]) == 0.0  # it starts at rest
        assert max(float(r["v_mps"]) for r in rows) > 1.3  # and gets going
        last = rows[-1]  # then stands still at the end
        assert abs(float(last["v_mps"])) <= STOP_SPEED_MPS
        assert float(last["s_m"]) >= end - STOP_TOLERANCE_M


def test_braking_into_a_hairpin(capsys, tmp_path):
    x, y = circuits.hairpin()
    code, s, _, err = run(capsys, tmp_path, "hairpin", {"x_m": x, "y_m": y}, PROFILE)
    assert code == 0, err
    for c in s["controllers"].values():
        assert c["status"] == "completed" and c["solver_failures"] == 0
