"""`testbed run`, `replay` and `bench` on real plants and controllers: the contract's folder."""

from __future__ import annotations

import csv
import json
import re

import pytest

from testbed.cli import main
from testbed.runner import CSV_COLUMNS
from tests.conftest import run_cli

SUMMARY_KEYS = {"status", "steps", "lateral_error_m", "heading_error_rad", "speed_error_mps",
                "solve_time_ms", "step_time_ms", "solver_failures", "deadline_misses",
                "constraint_violations", "command_smoothness"}
SMOOTHNESS_KEYS = {"a_change_rms_max_mps2", "w_change_rms_max_radps", "a_hf_share", "w_hf_share"}
FIGURES = {"paths.png", "inputs.png", "speed_steering.png", "errors.png", "solve_time.png",
           "solve_time_hist.png"}
# Only XML namespace names may appear as URLs: they are identifiers, never fetched.
ALLOWED_URL = re.compile(r"^http://www\.w3\.org/")


run = run_cli


@pytest.fixture(scope="module")
def result_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "out"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LPV_TESTBED_CACHE", str(tmp_path_factory.mktemp("cache")))
        code = main(["run", "--scenario", "lane-change", "--duration", "3", "--controllers",
                     "lpv,nmpc-rti", "--plant", "ideal", "--out", str(out)])
    assert code == 0
    return out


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
    assert set(s["environment"]) >= {"python", "packages", "cpu", "git_commit"}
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


def test_replay_html_is_standalone_and_small(result_dir):
    html = (result_dir / "replay.html").read_text()
    assert len(html.encode()) < 20e6
    # The scene is stored as base64 msgpack commands: decode them and check what they draw.
    import base64

    import umsgpack

    blobs = re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)
    cmds = [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]
    objects = {c["path"].split("/replay/")[-1] for c in cmds if c["type"] == "set_object"}
    for name in ("lpv", "nmpc-rti"):
        assert {f"cars/{name}/body", f"traces/{name}"} <= objects
        assert {f"cars/{name}/wheel_{w}" for w in ("fl", "fr", "rl", "rr")} <= objects
    assert "reference" in objects
    anims = [c for c in cmds if c["type"] == "set_animation"]
    assert len(anims) == 1
    assert len(anims[0]["animations"]) == 2 * 3  # each car, and its two steered wheels
    for pat in (r"src\s*=\s*[\"']https?:", r"href\s*=\s*[\"']https?:", r"url\(\s*[\"']?https?:",
                r"import\s*\(?\s*[\"']https?:", r"fetch\(\s*[\"']https?:"):
        assert not re.search(pat, html), pat
    urls = set(re.findall(r"https?://[^\s\"'<>)]+", html))
    assert all(ALLOWED_URL.match(u) for u in urls), urls


def test_replay_html_from_a_finished_run(result_dir, capsys, tmp_path):
    out = tmp_path / "again.html"
    code, _text, _ = run(capsys, "replay", str(result_dir), "--html", str(out))
    # The viewer's inlined JavaScript alone is 0.85 MB (meshcat 0.3.2): a file far smaller
    # has lost it.
    assert code == 0 and out.stat().st_size > 800_000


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


def test_bench_json(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "bench.json"
    code, text, _ = run(capsys, "bench", "--scenario", "lane-change", "--controllers",
                        "lpv,lpv-osqp", "--plant", "ideal", "--repeats", "1", "--duration", "3",
                        "--json", str(out))
    assert code == 0 and "lpv-osqp" in text
    d = json.loads(out.read_text())
    assert set(d) >= {"scenario", "states", "repeats", "controllers", "environment"}
    assert set(d["controllers"]["lpv"]) == {"solve_time_ms", "step_time_ms", "failures"}
    assert d["states"] == 30
