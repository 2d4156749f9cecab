"""Robustness (issue 8): faults, interrupted runs, fuzzed input. Nothing raises, nothing is lost."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from testbed.perturb import Perturbation, parse
from tests.conftest import HANG_GUARD_S, run_cli

FAULTS = ["mass=1.5", "inertia=2", "tyre_stiffness=0.5", "friction=0.3", "patch=0.2",
          "delay_s=0.1", "noise=1", "offset_m=0.08", "solver_max_iter=3"]
ALL = ",".join(FAULTS)


run = run_cli


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.mark.parametrize("fault", [*FAULTS, ALL], ids=[*FAULTS, "all"])
def test_fault_matrix(capsys, tmp_path, fault):
    """Each fault alone and all together on a short run: every controller ends with a status,
    the files are intact, nothing raises."""
    out = tmp_path / "out"
    code, _, err = run(capsys, "run", "--scenario", "lane-change", "--duration", "4",
                          "--controllers", "lpv,nmpc-rti", "--perturb", fault, "--out", str(out),
                          "--no-replay", "--no-plots")
    assert code in (0, 1), err
    s = json.loads((out / "summary.json").read_text())
    assert s["perturb"]
    for name in ("lpv", "nmpc-rti"):
        c = s["controllers"][name]
        assert c["status"] in ("completed", "lost", "failed")
        rows = (out / f"{name}.csv").read_text().strip().splitlines()
        assert len(rows) == 1 + c["steps"]
    if fault == "solver_max_iter=3":
        assert s["controllers"]["lpv"]["solver_failures"] > 0  # the budget forces failures


def test_the_same_seed_gives_the_same_run(capsys, tmp_path):
    texts = []
    for k in range(2):
        out = tmp_path / f"o{k}"
        run(capsys, "run", "--scenario", "lane-change", "--duration", "2", "--controllers", "lpv",
            "--perturb", "noise=2,friction=0.5", "--seed", "7", "--out", str(out), "--no-replay",
            "--no-plots")
        rows = (out / "lpv.csv").read_text().splitlines()
        texts.append([",".join(r.split(",")[:12]) for r in rows])  # times aside
    assert texts[0] == texts[1]
    out = tmp_path / "o2"
    run(capsys, "run", "--scenario", "lane-change", "--duration", "2", "--controllers", "lpv",
        "--perturb", "noise=2,friction=0.5", "--seed", "8", "--out", str(out), "--no-replay",
        "--no-plots")
    other = [",".join(r.split(",")[:12]) for r in (out / "lpv.csv").read_text().splitlines()]
    assert other != texts[0]


@pytest.mark.parametrize(
    ("text", "what"),
    [("mass", "not KEY=VALUE"), ("wind=3", "unknown key 'wind'"), ("mass=heavy", "not a number"),
     ("mass=0", "outside"), ("mass=2,mass=3", "twice"), ("noise=nan", "outside")],
)
def test_bad_perturb_exits_2(capsys, text, what):
    code, _, err = run(capsys, "run", "--perturb", text)
    assert code == 2 and what in err and len(err.strip().splitlines()) == 1


def test_perturb_parse_round_trip():
    p = parse("mass=1.2, delay_s=0.05,solver_max_iter=10")
    assert p == Perturbation(mass=1.2, delay_s=0.05, solver_max_iter=10) and p.any
    assert not parse("").any


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP],
                         ids=["SIGINT", "SIGTERM", "SIGHUP"])
def test_an_interrupted_run_leaves_a_readable_summary(tmp_path, sig):
    out = tmp_path / "out"
    env = {**os.environ, "LPV_TESTBED_CACHE": str(tmp_path / "cache")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "testbed.cli", "run", "--scenario", "paper", "--controllers",
         "lpv,nmpc", "--out", str(out), "--no-replay", "--no-plots"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    line = proc.stdout.readline()  # "running ...": the loop starts now
    assert line.startswith("running"), line
    time.sleep(2.0)  # some periods into the run (it lasts about 8 s)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=HANG_GUARD_S)
    assert proc.returncode == 1, err
    assert "Traceback" not in err
    s = json.loads((out / "summary.json").read_text())
    statuses = {c["status"] for c in s["controllers"].values()}
    assert statuses <= {"interrupted", "completed", "lost"} and "interrupted" in statuses
    # The signal by its name, in the summary and on the console (issue 33: it always said
    # KeyboardInterrupt, whatever stopped the run).
    name = signal.Signals(sig).name
    assert all(c["error"] == f"interrupted ({name})" for c in s["controllers"].values()
               if c["status"] == "interrupted")
    assert f"testbed run: interrupted ({name}); the results so far are written" in err
    for name, c in s["controllers"].items():
        rows = (out / f"{name}.csv").read_text().strip().splitlines()
        assert len(rows) == 1 + c["steps"] and c["steps"] > 0
    assert not list(out.glob(".*.tmp"))  # no half-written file left behind


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(max_size=300))
def test_fuzzed_trajectory_files_never_raise(capsys, tmp_path, text):
    f = tmp_path / "fuzz.csv"
    f.write_text(text, encoding="utf-8")
    code, _, err = run(capsys, "trajectory", str(f), "--speed", "1")
    assert code in (0, 2)
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(argv=st.lists(st.sampled_from(
    ["run", "trajectory", "scenarios", "--scenario", "nope", "paper", "--controllers", "x,y",
     "--latency", "-3", "--duration", "0", "--perturb", "mass=", "--speed", "abc", "--laps",
     "--plot", "--out", "--seed", "q", "certify", "bench", "--repeats", "0", "replay"]),
    max_size=6))
def test_fuzzed_command_lines_give_a_clean_exit(capsys, argv):
    """Random option soup: exit 0, 1 or 2, never a traceback (only fast paths are reachable:
    every word list that would start a long job is cut by a bad option first)."""
    if argv[:1] in (["run"], ["bench"], ["certify"]) and len(argv) == 1:
        return  # a bare `run`/`bench`/`certify` is a real job, not input handling
    code, _, err = run(capsys, *argv)
    assert code in (0, 1, 2)
    assert "Traceback" not in err


def test_security_no_pickle_eval_exec():
    """No pickle, eval or exec anywhere in the packages (user files are parsed as CSV/JSON).
    One module pickles: testbed/isolation.py, between the run and the plug-in process it
    started itself, over a socket pair; it reads no file (no open, no pickle.load)."""
    root = Path(__file__).resolve().parent.parent
    own_socket = root / "testbed" / "isolation.py"
    for pkg in ("mpc", "testbed"):
        for p in (root / pkg).rglob("*.py"):
            src = p.read_text()
            bad_words = (("pickle.load(", "eval(", "exec(") if p == own_socket else
                         ("import pickle", "pickle.load", "eval(", "exec("))
            for bad in bad_words:
                assert bad not in src, f"{p}: {bad}"
            if p == own_socket:  # open(, os.open( or fdopen( (Popen( is the child's start)
                assert not re.search(r"\b(?:os\.)?(?:fd)?open\(", src), p
