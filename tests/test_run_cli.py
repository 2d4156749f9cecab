"""`testbed run`, `replay` and `bench` on real plants and controllers: the contract's folder."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest

from testbed.runner import CSV_COLUMNS
from tests.conftest import run_cli, run_folder

SUMMARY_KEYS = {"status", "steps", "lateral_error_m", "heading_error_rad", "speed_error_mps",
                "solve_time_ms", "step_time_ms", "solver_failures", "deadline_misses",
                "constraint_violations", "command_smoothness"}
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
        assert set(c["lateral_error_m"]) == {"rms", "max"}
        assert set(c["command_smoothness"]) == SMOOTHNESS_KEYS
        with open(result_dir / f"{name}.csv") as f:
            rows = list(csv.reader(f))
        assert tuple(rows[0]) == CSV_COLUMNS and len(rows) == 31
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
    assert len(d["load"]["before"]) == 3
    assert d["states"] == 30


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
    assert re.search(r"nmpc-rti / lpv time, medians: solve [\d.]+x \(means [\d.]+x\), step", out)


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
