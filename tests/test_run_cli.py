"""`testbed run`, `replay` and `bench` on real plants and controllers: the contract's folder."""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import pytest

from testbed.runner import CSV_COLUMNS
from tests.conftest import run_cli, run_folder

SUMMARY_KEYS = {"status", "steps", "lateral_error_m", "heading_error_rad", "speed_error_mps",
                "solve_time_ms", "step_time_ms", "step_cpu_ms", "solver_failures",
                "deadline_misses", "constraint_violations", "command_smoothness",
                "drive_limited_s"}
SMOOTHNESS_KEYS = {"a_change_rms_max_mps2", "w_change_rms_max_radps", "a_hf_share", "w_hf_share"}
FIGURES = {"paths.png", "inputs.png", "speed_steering.png", "errors.png", "solve_time.png",
           "solve_time_hist.png"}


run = run_cli


@pytest.fixture(scope="module")
def result_dir(tmp_path_factory):
    return run_folder(tmp_path_factory, "--scenario", "lane-change", "--duration", "3",
                      "--controllers", "lpv,nmpc-rti", "--plant", "ideal")


def test_result_folder_matches_the_contract(result_dir):
    s = json.loads((result_dir / "summary.json").read_text())
    for key in ("scenario", "trajectory", "control_period_s", "physics_timestep_s",
                "controllers", "environment", "reference_demand"):
        assert key in s, key
    assert set(s["reference_demand"]) == {"a_change_rms_max_mps2", "w_change_rms_max_radps",
                                          "w_identified_change_rms_max_radps"}
    assert s["scenario"] == "lane-change" and s["control_period_s"] == 0.1
    assert s["physics_timestep_s"] == 0.002
    assert set(s["trajectory"]) >= {"source", "length_m", "duration_s"}
    assert set(s["environment"]) >= {"python", "packages", "cpu", "git_commit", "kernels"}
    from testbed.kernels.loader import mode

    # How the kernels ran: the suite's mode (tests/conftest.py), both libraries.
    assert s["environment"]["kernels"] == {"mpc": mode(), "plant": mode()}
    assert set(s["controllers"]) == {"lpv", "nmpc-rti"}
    for name, c in s["controllers"].items():
        assert SUMMARY_KEYS <= set(c), name
        assert c["status"] == "completed" and c["steps"] == 30
        assert set(c["solve_time_ms"]) == {"mean", "median", "p95", "max"}
        assert set(c["lateral_error_m"]) == {"rms", "max", "at_t_s", "at_s_m",
                                             "drive_limited_s"}
        # lane-change at 1 m/s keeps the drive within its supply voltage.
        assert c["drive_limited_s"] == 0.0 == c["lateral_error_m"]["drive_limited_s"]
        assert set(c["command_smoothness"]) == SMOOTHNESS_KEYS
        with open(result_dir / f"{name}.csv") as f:
            rows = list(csv.reader(f))
        assert tuple(rows[0]) == CSV_COLUMNS and len(rows) == 31
        # Where the max was: the logged row of the largest |e_y|, to the digits the CSV keeps.
        col = {k: [float(r[i]) for r in rows[1:]] for i, k in enumerate(rows[0])
               if k in ("t_s", "s_m", "e_y_m")}
        i = max(range(30), key=lambda j: abs(col["e_y_m"][j]))
        assert c["lateral_error_m"]["at_t_s"] == pytest.approx(col["t_s"][i], abs=1e-9)
        assert c["lateral_error_m"]["at_s_m"] == pytest.approx(col["s_m"][i], rel=1e-6)
    assert {p.name for p in (result_dir / "figures").iterdir()} == FIGURES


def test_existing_results_are_not_overwritten(result_dir, capsys):
    code, _, err = run(capsys, "run", "--scenario", "lane-change", "--out", str(result_dir))
    assert code == 2 and "--overwrite" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("argv", "what"),
    [
        (["run", "--scenario", "nope"], "invalid choice"),
        (["run", "--controllers", "lpv,foo"], "unknown controller 'foo'"),
        (["run", "--controllers", "lpv,lpv"], "named twice"),
        (["run", "--latency", "fast"], "none, measured or a number"),
        (["run", "--frobnicate"], "unrecognized arguments"),
        (["run", "--trajectory", "/nonexistent.csv", "--speed", "1"], "no such file"),
        (["replay", "/nonexistent-dir"], "not a result folder"),
    ],
)
def test_bad_run_input_exits_2_with_one_line(capsys, argv, what):
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert what in err.strip().splitlines()[-1], err


@pytest.mark.parametrize("plant", ["ideal", "sav"])
def test_bench_json(capsys, tmp_path, monkeypatch, plant):
    """The bench's JSON (the contract's fields); on the sav plant the controllers run inside
    the delay compensator, whose inner step is timed on its own (and is part of the step)."""
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "bench.json"
    code, text, _ = run(capsys, "bench", "--scenario", "lane-change", "--controllers",
                        "lpv,lpv-osqp", "--plant", plant, "--repeats", "1", "--duration", "3",
                        "--json", str(out))
    assert code == 0 and "lpv-osqp" in text
    d = json.loads(out.read_text())
    assert set(d) >= {"scenario", "states", "repeats", "controllers", "environment", "load"}
    assert set(d["controllers"]) == {"lpv", "lpv-osqp"}
    lpv = d["controllers"]["lpv"]
    assert set(lpv) == {"solve_time_ms", "step_time_ms", "step_cpu_ms", "first_step_ms",
                        "inner_step_ms", "failures"}
    if plant == "ideal":
        assert lpv["inner_step_ms"] is None
    else:
        assert 0.0 < lpv["inner_step_ms"]["median"] < lpv["step_time_ms"]["median"]
    assert len(d["load"]["before"]) == 3 and d["load"]["cpus"] >= 1
    assert d["states"] == 30
    assert "nmpc / lpv" not in text  # no NMPC timed: no ratio line


def test_bench_replays_whole_states():
    """The bench replays the states as the plant gave them: with the yaw rate and lateral
    velocity that the compensation's estimators and prediction read (a pose alone times a
    step that skips them)."""
    from testbed.cli.bench import record_states

    states = record_states("lane-change", "sav", 1.0)
    assert len(states) == 10
    assert all(math.isfinite(s.yaw_rate_radps) and math.isfinite(s.v_y_mps) for s in states)


def test_run_console_states_its_settings_units_and_ratios(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    import testbed.output.console as report

    seen = {}

    def fake_bar(total_s, names, ts):  # record what the bar would count, and when it starts
        seen["total_s"], seen["printed_before"] = total_s, capsys.readouterr().out
        return None

    monkeypatch.setattr(report, "progress_bar", fake_bar)
    code, out, _ = run(capsys, "run", "--scenario", "lane-change", "--controllers",
                       "lpv,nmpc-rti", "--plant", "ideal", "--perturb", "mass=1.1",
                       "--seed", "4", "--latency", "5", "--params", "tuned", "--out",
                       str(tmp_path / "o"), "--no-plots", "--no-replay")
    assert code == 0
    header = seen["printed_before"]
    for word in ("lane-change", "ideal plant", "parameters tuned", "latency 5 ms", "seed 4",
                 "perturb mass=1.1"):
        assert word in header, word
    # The bar counts the reference's time, not the run's slack beyond it.
    from testbed.references.scenarios import scenario

    assert seen["total_s"] == pytest.approx(scenario("lane-change").trajectory().duration_s)
    table = out.splitlines()
    assert "(cm)" in table[0] and "(rad)" in table[0] and "(m/s)" in table[0]
    assert "(ms)" in table[0] and "(m/s²)" in table[0] and "(rad/s)" in table[0]
    flat = " ".join(out.split())  # the note is wrapped
    assert "miss: steps whose whole controller step took longer than the 100 ms" in flat
    line = next(ln for ln in out.splitlines() if ln.startswith("nmpc-rti / lpv time"))
    assert re.search(r"medians: step CPU [\d.]+x, step wall [\d.]+x \(means [\d.]+x\), "
                     r"solve wall [\d.]+x \(means [\d.]+x\)$", line), line
    assert "the paper" not in line  # the paper's 7x is the NMPC's line alone


# --------------------------------------------------------------------------- the contract
CONTRACT = (Path(__file__).resolve().parents[1] / "docs" / "contract.md").read_text()


def _json_block_after(heading: str) -> dict:
    at = CONTRACT.index(heading)
    block = re.search(r"```json\n(.*?)```", CONTRACT[at:], re.S).group(1)
    return json.loads(block)


def _key_paths(d: dict, prefix: str = "") -> set[str]:
    out = set()
    for k, v in d.items():
        path = f"{prefix}{k}"
        out.add(path)
        # The example's maps of names (controllers, packages, perturbation fields) show one
        # entry each; what is inside a named entry is compared at that entry's level.
        if isinstance(v, dict) and k not in ("packages", "perturb", "estimates",
                                             "reference_options", "params_changes",
                                             "compensation_changes", "nmpc_changes"):
            out |= _key_paths(v, path + ".")
    return out


def _normalise(paths: set[str], names: set[str]) -> set[str]:
    return {re.sub(r"^controllers\.([^.]+)", "controllers.*", p) if p.split(".")[1:2]
            and p.split(".")[1] in names else p for p in paths}


def test_contract_summary_matches_what_run_writes(result_dir):
    """docs/contract.md's summary.json is what `testbed run` writes: every key it shows is
    written, and every key written is shown (an error message and estimates only when there
    are some)."""
    doc = _json_block_after("## Result folder")
    real = json.loads((result_dir / "summary.json").read_text())
    doc_paths = _normalise(_key_paths(doc), set(doc["controllers"]))
    real_paths = _normalise(_key_paths(real), set(real["controllers"]))
    optional = {"controllers.*.estimates", "controllers.*.error"}
    assert doc_paths - optional <= real_paths, doc_paths - real_paths
    assert real_paths <= doc_paths, real_paths - doc_paths


def test_contract_csv_columns_and_commands():
    at = CONTRACT.index("`<controller>.csv`")
    cols = re.search(r"`(t_s,[^`]+)`", CONTRACT[at:]).group(1)
    assert tuple(cols.split(",")) == CSV_COLUMNS
    from testbed.cli.commands import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    documented = set(re.findall(r"^\| `testbed ([\w-]+)", CONTRACT, re.M))
    assert documented == set(sub.choices), documented ^ set(sub.choices)


def test_contract_bench_file_matches(capsys, tmp_path, monkeypatch):
    doc = _json_block_after("## Benchmark file")
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "bench.json"
    code, _, _ = run(capsys, "bench", "--scenario", "lane-change", "--controllers", "lpv",
                     "--plant", "ideal", "--repeats", "1", "--duration", "2", "--json", str(out))
    assert code == 0
    real = json.loads(out.read_text())
    assert set(doc) == set(real)
    assert set(doc["controllers"]["lpv"]) == set(real["controllers"]["lpv"])


# ---------------------------------------------------------------------- timing (issue 30)
def _timed(status: str, steps: int, cpu: float, wall: float, solve: float) -> dict:
    st = {"mean": wall, "median": wall, "p95": wall, "max": wall}
    return {"status": status, "steps": steps, "step_time_ms": st,
            "step_cpu_ms": {**st, "median": cpu},
            "solve_time_ms": {"mean": solve, "median": solve, "p95": solve, "max": solve}}


def test_time_ratios_compare_like_with_like_only():
    """No ratio to a controller that was lost or failed, or that ran 95 % of the other's steps
    or fewer; the CPU ratio first; the paper's 7x on the nmpc line alone."""
    from testbed.output.console import ratio_lines

    summary = {"controllers": {
        "lpv": _timed("completed", 100, 0.5, 0.6, 0.1),
        "nmpc": _timed("completed", 99, 5.0, 9.0, 3.0),
        "nmpc-rti": _timed("completed", 100, 1.0, 1.2, 0.2),
        "lqr": _timed("lost", 16, 1.0, 90.0, 80.0),
        "stanley": _timed("completed", 90, 0.1, 0.1, 0.01),
    }}
    lines = {ln.split(" / ")[0]: ln for ln in ratio_lines(summary)}
    assert lines["nmpc"] == ("nmpc / lpv time, medians: step CPU 10x, step wall 15x (means 15x), "
                             "solve wall 30x (means 30x); the paper: NMPC / LPV MPC "
                             "optimisation time 7x (means)")
    assert "the paper" not in lines["nmpc-rti"] and "step CPU 2x" in lines["nmpc-rti"]
    assert lines["lqr"] == "lqr / lpv time: no ratio (lqr lost after 16 steps)"
    assert lines["stanley"] == "stanley / lpv time: no ratio (stanley ran 90 steps, lpv 100)"
    summary["controllers"]["lpv"]["status"] = "failed"
    lines = ratio_lines(summary)
    assert len(lines) == 4 and all(": no ratio (" in ln for ln in lines)
    assert "no ratio (lpv failed after 100 steps)" in lines[0]


def test_measured_latency_overruns_are_said():
    """With --latency measured, the controllers whose steps overran the period are named, with
    how late their commands came; the load note when the load exceeded the CPUs."""
    from testbed.cli.run import timing_notes

    summary = {"control_period_s": 0.1,
               "load": {"cpus": 2, "start": [0.5, 0.5, 0.5], "end": [13.0, 4.0, 2.0]},
               "controllers": {
                   "lpv": {"steps": 180, "measured_latency": {
                       "overruns": 0, "added_delay_ms": {"max": 0.9}}},
                   "nmpc": {"steps": 16, "measured_latency": {
                       "overruns": 12, "added_delay_ms": {"max": 1500.0}}}}}
    notes = timing_notes(summary)
    assert len(notes) == 2 and "exceeded its 2 CPUs" in notes[0]
    assert notes[1].startswith("nmpc: 12 of 16 steps overran the 100 ms period")
    assert "up to 1.5 s late" in notes[1]


def test_a_run_records_cpu_time_load_and_measured_latency(tmp_path, capsys):
    """summary.json: step_cpu_ms per controller, finite; the load; with --latency measured,
    each controller's overruns and added delay (its steps' wall times)."""
    code, _, _ = run(capsys, "run", "--scenario", "lane-change", "--controllers", "lpv,lqr",
                     "--plant", "ideal", "--latency", "measured", "--duration", "3",
                     "--out", str(tmp_path / "o"), "--no-plots", "--no-replay")
    assert code == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["load"]["cpus"] >= 1 and len(s["load"]["start"]) == len(s["load"]["end"]) == 3
    for c in s["controllers"].values():
        cpu = c["step_cpu_ms"]
        assert all(math.isfinite(cpu[k]) and cpu[k] > 0 for k in ("median", "p95", "max"))
        lat = c["measured_latency"]
        assert lat["overruns"] == c["deadline_misses"]
        assert lat["added_delay_ms"]["median"] == pytest.approx(c["step_time_ms"]["median"])
    with open(tmp_path / "o" / "lpv.csv") as f:
        assert "step_cpu_ms" in f.readline().split(",")
