"""`testbed sweep` on a real Dask LocalCluster (and an external scheduler): campaigns complete,
match single runs, resume, survive a killed worker, and refuse bad campaign files."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from testbed.output.csvio import InputError
from testbed.sweep.campaign import load_campaign
from tests.conftest import HANG_GUARD_S, run_cli

REPO = Path(__file__).resolve().parents[1]
psutil = pytest.importorskip("psutil")  # distributed depends on it


def campaign(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


SMALL = """
name = "small"
scenarios = ["lane-change", "circle"]
controllers = ["lpv", "nmpc"]
plant = "ideal"
duration_s = 2.0
seeds = [0, 3]
[perturb]
noise = [0.0, 1.0]
"""

# Cells of about a second each on the sav plant, for the stop and kill tests.
LONGER = """
scenarios = ["circle"]
controllers = ["lpv", "nmpc"]
duration_s = 12.0
repeats = {n}
[perturb]
noise = 0.5
"""


def results(out: Path) -> list[dict]:
    with open(out / "results.csv", newline="") as f:
        return list(csv.DictReader(f))


def records(out: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]


def sweep_process(*argv: str, cwd: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "testbed.cli", "sweep", *argv], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def wait_for_records(out: Path, n: int, proc: subprocess.Popen) -> None:
    """Until ``out`` holds ``n`` records (by the files themselves, not a clock)."""
    while not ((out / "runs").is_dir() and len(list((out / "runs").glob("*.json"))) >= n):
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.1)


# ------------------------------------------------------------------------- campaigns
@pytest.fixture(scope="module")
def small(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    out = tmp / "out"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LPV_TESTBED_CACHE", str(tmp / "cache"))
        from testbed.cli.commands import main

        assert main(["sweep", str(campaign(tmp, SMALL)), "--out", str(out), "--workers",
                     "2"]) == 0
    return out


def test_a_small_campaign_completes_with_a_row_per_run(small):
    rows = results(small)
    assert len(rows) == 8 * 2  # 2 scenarios x 2 seeds x 2 noise levels, 2 controllers each
    assert len({(r["hash"], r["controller"]) for r in rows}) == len(rows)
    assert all(r["status"] == "completed" for r in rows)
    assert {r["reference"] for r in rows} == {"lane-change", "circle"}
    report = (small / "report.md").read_text()
    assert "| lpv | 8 (100 %)" in report and "figures/by_noise.png" in report
    # the figure is drawn: its bars and boxes cover more than 5 % of it in colour (a blank
    # canvas with only the axes has 0 %; measured 13 %)
    import matplotlib.image

    img = matplotlib.image.imread(small / "figures" / "by_noise.png")[..., :3]
    coloured = (img.max(axis=2) - img.min(axis=2)) > 0.2
    assert coloured.mean() > 0.05
    sessions = json.loads((small / "sessions.json").read_text())
    assert sessions[-1]["workers"] == 2 and sessions[-1]["ran"] == 8
    # Each row has its step's CPU time beside the wall time, and the worker's CPUs and load.
    for r in rows:
        assert float(r["step_cpu_median_ms"]) > 0.0 and float(r["step_cpu_p95_ms"]) > 0.0
        assert int(r["cpus"]) >= 1 and float(r["load_start"]) >= 0.0
        assert float(r["load_end"]) >= 0.0


def test_a_cell_beyond_the_plant_is_marked_in_its_record_rows_and_report(tmp_path):
    """Issue 33: `testbed run` marks a reference that asks more than the plant gives, but a
    campaign's records, results.csv and report said nothing of it. The cell at friction 0.1
    (lane-change asks 115 % of its grip) is marked; the nominal one is not."""
    from testbed.cli.commands import main

    text = ('scenarios = ["lane-change"]\ncontrollers = ["pure-pursuit"]\nplant = "ideal"\n'
            'duration_s = 1.0\n[perturb]\nfriction = [1.0, 0.1]\n')
    assert main(["sweep", str(campaign(tmp_path, text)), "--out", str(tmp_path / "o"),
                 "--workers", "1"]) == 0
    recs = {r["experiment"]["perturb"].get("friction", 1.0): r for r in records(tmp_path / "o")}
    assert recs[0.1]["beyond_plant"] == ["grip"] and "grip" in recs[0.1]["caveats"][0]
    assert recs[1.0]["beyond_plant"] == [] and recs[1.0]["caveats"] == []
    rows = {r["friction"]: r for r in results(tmp_path / "o")}
    assert rows["0.1"]["beyond_plant"] == "grip" and rows["1.0"]["beyond_plant"] == ""
    report = (tmp_path / "o" / "report.md").read_text()
    assert "1 of these cells ask more than the plant gives" in report
    assert "| pure-pursuit | completed* |" in report and "| pure-pursuit | completed |" in report


def test_each_row_is_the_single_run_of_its_cell(small):
    """Seeded, so a cell gives the same figures on any worker as alone in this process: the
    records' summaries equal run_experiment's to the last bit (JSON keeps every digit)."""
    from testbed.experiment import Experiment, run_experiment

    for rec in records(small)[:3]:
        exp = Experiment.from_dict(rec["experiment"])
        setup, runs = run_experiment(exp)
        alone = setup.summary(runs, 0.0)["controllers"]
        for name, c in rec["controllers"].items():
            for key in ("lateral_error_m", "heading_error_rad", "speed_error_mps",
                        "command_smoothness", "steps", "status"):
                assert c[key] == alone[name][key], (name, key)


def test_the_rows_command_repeats_the_cell(small, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    row = next(r for r in results(small) if float(r["noise"]) == 1.0 and r["seed"] == "3"
               and r["controller"] == "lpv")
    argv = row["command"].split()[1:] + ["--out", str(tmp_path / "alone"), "--no-plots",
                                         "--no-replay"]
    code, _, err = run_cli(capsys, *argv)
    assert code == 0, err
    alone = json.loads((tmp_path / "alone" / "summary.json").read_text())["controllers"]["lpv"]
    # results.csv keeps 9 significant digits (testbed.output.atomic.write_csv)
    assert float(row["e_y_max_m"]) == pytest.approx(alone["lateral_error_m"]["max"], rel=1e-8)
    assert "--seed 3" in row["command"] and "noise=1" in row["command"]


def test_a_rerun_skips_what_is_recorded(small, capsys):
    stamps = {p.name: p.stat().st_mtime_ns for p in (small / "runs").glob("*.json")}
    from testbed.cli.commands import main

    report = (small / "report.md").stat().st_mtime_ns
    assert main(["sweep", str(small / "campaign.toml"), "--out", str(small)]) == 0
    out = capsys.readouterr().out
    assert "8 already recorded, 0 to run" in out
    assert {p.name: p.stat().st_mtime_ns for p in (small / "runs").glob("*.json")} == stamps
    assert len(results(small)) == 16
    # Nothing newer than the tables: nothing is rebuilt (no figure is redrawn).
    assert "report.md are current" in out
    assert (small / "report.md").stat().st_mtime_ns == report
    # A record newer than them (one rewritten by hand, say): the tables are rebuilt.
    first = sorted((small / "runs").glob("*.json"))[0]
    os.utime(first, ns=(report + 10**9, report + 10**9))
    assert main(["sweep", str(small / "campaign.toml"), "--out", str(small)]) == 0
    assert "are current" not in capsys.readouterr().out
    assert (small / "report.md").stat().st_mtime_ns > report


def test_another_campaign_in_the_same_folder_is_refused(small, tmp_path, capsys):
    other = campaign(tmp_path, SMALL.replace("seeds = [0, 3]", "seeds = [0]"))
    code, _, err = run_cli(capsys, "sweep", str(other), "--out", str(small))
    assert code == 2 and "another campaign" in err and len(err.strip().splitlines()) == 1


def test_report_is_rebuilt_from_the_records(small, capsys):
    """The session's own results.csv (appended as cells ended, then put in order) and report
    are what the records make, to the byte."""
    made = {f: (small / f).read_bytes() for f in ("results.csv", "report.md")}
    (small / "results.csv").unlink()
    (small / "report.md").unlink()
    code, out, _ = run_cli(capsys, "sweep", "report", str(small))
    assert code == 0 and "rebuilt" in out
    assert len(results(small)) == 16 and (small / "report.md").is_file()
    assert {f: (small / f).read_bytes() for f in made} == made


def test_a_record_that_does_not_prove_itself_is_named_and_its_cell_run_again(
        small, tmp_path, capsys):
    """A record cut short, one that is not an object, one whose experiment is not its cell's,
    one whose wall time is not a number: none counts, each is named on stderr (by `sweep
    report`, which leaves it out of the tables, and by `sweep`, which runs its cell again),
    and no traceback. A damaged cells.json is one line, exit 2."""
    import shutil

    folder = tmp_path / "copy"
    shutil.copytree(small, folder)
    paths = sorted((folder / "runs").glob("*.json"))[:4]
    text = paths[0].read_text()
    paths[0].write_text(text[:500])
    paths[1].write_text("[]")
    rec = json.loads(paths[2].read_text())
    rec["experiment"]["seed"] = 99
    paths[2].write_text(json.dumps(rec))
    rec = json.loads(paths[3].read_text())
    rec["wall_s"] = "abc"
    paths[3].write_text(json.dumps(rec))
    code, _, err = run_cli(capsys, "sweep", "report", str(folder))
    assert code == 0, err
    for p, why in zip(paths, ("not JSON", "not a JSON object", "its experiment is not its cell's",
                              "wall_s 'abc'"), strict=True):
        assert f"{p}: {why}" in err, err
    assert len(results(folder)) == 16 - 4 * 2
    code, out, err = run_cli(capsys, "sweep", str(folder / "campaign.toml"), "--out",
                             str(folder), "--workers", "2")
    assert code == 0, err
    assert "4 already recorded, 4 to run" in out
    assert sum("its cell is run again" in line for line in err.splitlines()) == 4
    assert len(results(folder)) == 16
    from testbed.sweep.records import read_records
    from testbed.sweep.report import read_cells

    good, bad = read_records(folder, read_cells(folder))
    assert len(good) == 8 and bad == []  # the four rewritten by their runs
    (folder / "cells.json").write_text(json.dumps({"cells": 5}))
    code, _, err = run_cli(capsys, "sweep", "report", str(folder))
    assert code == 2 and "not a campaign's cells" in err and len(err.strip().splitlines()) == 1


# ------------------------------------------------------------------------- reliability
def test_a_stopped_campaign_keeps_its_runs_and_a_rerun_completes_it(tmp_path):
    c = campaign(tmp_path, LONGER.format(n=10))
    out = tmp_path / "out"
    proc = sweep_process(str(c), "--out", str(out), "--workers", "1", cwd=tmp_path)
    wait_for_records(out, 2, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=HANG_GUARD_S)
    assert proc.returncode == 1 and "interrupted" in err, err
    kept = len(records(out))
    assert 2 <= kept < 10
    rows = results(out)
    assert len(rows) == 2 * kept  # the table holds the finished runs, whole
    session = json.loads((out / "sessions.json").read_text())[-1]
    assert session["interrupted"] and len(session["worker_rss_mb"]) == 1  # said, even so
    proc = sweep_process(str(c), "--out", str(out), "--workers", "2", cwd=tmp_path)
    stdout, err = proc.communicate(timeout=HANG_GUARD_S)
    assert proc.returncode == 0, err
    assert f"{kept} already recorded, {10 - kept} to run" in stdout
    rows = results(out)
    assert len(rows) == 20 and len({(r["hash"], r["controller"]) for r in rows}) == 20


def _worker_processes(pid: int) -> list:
    return [p for p in psutil.Process(pid).children(recursive=True)
            if "spawn_main" in " ".join(p.cmdline())]


@pytest.mark.parametrize("retries", [2, 0])
def test_a_killed_worker_costs_a_retry_not_the_campaign(tmp_path, retries):
    c = campaign(tmp_path, LONGER.format(n=8))
    out = tmp_path / "out"
    proc = sweep_process(str(c), "--out", str(out), "--workers", "2", "--retries",
                         str(retries), cwd=tmp_path)
    wait_for_records(out, 1, proc)
    workers = _worker_processes(proc.pid)
    assert len(workers) == 2
    victim = workers[0].pid
    os.kill(victim, signal.SIGKILL)  # in the middle of a run: both workers are busy
    _, err = proc.communicate(timeout=HANG_GUARD_S)
    # As `testbed run`: exit 1 when a cell failed (here: with no retry allowed).
    assert proc.returncode == (0 if retries else 1), err
    rows = results(out)
    assert len(rows) == 16 and len({(r["hash"], r["controller"]) for r in rows}) == 16
    recs = records(out)
    died = [r for r in recs if "died" in r.get("error", "")]
    if retries:
        assert not died and all(r["status"] == "completed" for r in rows)
    else:  # no retry allowed: the killed run is recorded failed, with the reason
        assert died and all(r["status"] == "failed" for r in rows
                            if r["hash"] in {d["hash"] for d in died})


def test_an_external_scheduler_on_loopback(tmp_path):
    """`dask scheduler` and `dask worker` started here, on 127.0.0.1, stopped here."""
    dask_cli = Path(sys.executable).with_name("dask")
    if not dask_cli.exists():
        pytest.skip("the dask command is not installed beside this Python")
    sched_file = tmp_path / "scheduler.json"
    common = ["--no-dashboard"]
    sched = subprocess.Popen([str(dask_cli), "scheduler", "--host", "127.0.0.1", "--port", "0",
                              "--scheduler-file", str(sched_file), *common],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        while not sched_file.exists():
            assert sched.poll() is None, "dask scheduler exited"
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen([str(dask_cli), "worker", "--scheduler-file", str(sched_file),
                                   "--nworkers", "1", "--nthreads", "1", "--host", "127.0.0.1",
                                   *common], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        c = campaign(tmp_path, SMALL.replace("seeds = [0, 3]", "seeds = [0]"))
        out = tmp_path / "out"
        res = subprocess.run([sys.executable, "-m", "testbed.cli", "sweep", str(c), "--out",
                              str(out), "--scheduler", address], capture_output=True, text=True,
                             timeout=HANG_GUARD_S)
        assert res.returncode == 0, res.stderr
        assert f"scheduler {address}" in res.stdout
        rows = results(out)
        assert len(rows) == 8 and all(r["status"] == "completed" for r in rows)
    finally:
        for p in (worker, sched):
            if p is not None:
                p.terminate()
                p.wait(timeout=HANG_GUARD_S)


# ------------------------------------------------------------------------- bad campaigns
BAD = [
    ("syntax", 'scenarios = ["paper"\n', "not valid TOML"),
    ("unknown key", 'scenarios = ["paper"]\ncolour = "red"\n', ":2: colour: unknown key"),
    ("unknown scenario", 'scenarios = ["paper", "moon"]\n', ":1: scenarios: unknown scenario"),
    ("no reference", 'controllers = ["lpv"]\n', "scenarios: give scenarios"),
    ("unknown controller", 'scenarios = ["paper"]\ncontrollers = ["lpv", "pid"]\n',
     ":2: controllers:"),
    ("bad plant", 'scenarios = ["paper"]\nplant = ["sav", "real"]\n', ":2: plant: choose"),
    ("isolate_plugins not a bool", 'scenarios = ["paper"]\nisolate_plugins = "yes"\n',
     ":2: isolate_plugins: must be true or false"),
    ("negative duration", 'scenarios = ["paper"]\nduration_s = -1\n',
     ":2: duration_s: -1 is outside (0, 86400]"),
    ("fault out of range", 'scenarios = ["paper"]\n[perturb]\nmass = [1.0, 50.0]\n',
     ":3: perturb.mass: 50.0 is outside"),
    ("unknown fault", 'scenarios = ["paper"]\n[perturb]\ngravity = [1.0]\n',
     ":3: perturb.gravity: unknown fault"),
    ("wrong type", 'scenarios = ["paper"]\n[perturb]\nmass = ["heavy"]\n',
     ":3: perturb.mass: 'heavy' is not"),
    ("bad distribution", 'scenarios = ["paper"]\n[sample]\nn = 5\nmass = {gamma = [1, 2]}\n',
     ":4: sample.mass: give {uniform"),
    ("uniform out of range", 'scenarios = ["paper"]\n[sample]\nn = 5\nmass = {uniform = [0, 2]}\n',
     ":4: sample.mass: uniform needs"),
    ("seeds and repeats", 'scenarios = ["paper"]\nseeds = [1]\nrepeats = 3\n',
     ":3: repeats: give seeds or repeats"),
    ("empty list", 'scenarios = []\n', ":1: scenarios: an empty list"),
    ("repeated value", 'scenarios = ["paper"]\n[perturb]\nnoise = [0.5, 0.5]\n',
     ":3: perturb.noise: a value is given twice"),
    ("missing file", '[[trajectories]]\nfile = "nowhere.csv"\nspeed = 1.0\n',
     ":2: trajectories.file:"),
    ("bad file option", '[[trajectories]]\nfile = "t.csv"\nspeed = -1.0\n',
     ":3: trajectories.speed: -1.0 is outside"),
    ("undrivable file", '[[trajectories]]\nfile = "t.csv"\n', ":2: trajectories.file:"),
    ("too many cells", 'scenarios = ["paper"]\nrepeats = 10000\n[sample]\nn = 10000\n'
     'mass = {uniform = [0.9, 1.1]}\n', "at most 100000"),
    ("a set of faults twice", 'scenarios = ["paper"]\n[[perturbations]]\nmass = 1.3\n'
     '[[perturbations]]\nmass = 1.3\n', "perturbations: the set mass=1.3 is given twice"),
    ("a fault in a set and the grid", 'scenarios = ["paper"]\n[perturb]\nmass = [1.1]\n'
     '[[perturbations]]\nmass = 1.3\n', ":5: perturbations.mass: is both"),
    ("a list in a set", 'scenarios = ["paper"]\n[[perturbations]]\nmass = [1.3]\n',
     ":3: perturbations.mass: [1.3] is not a single number"),
    ("a set out of range", 'scenarios = ["paper"]\n[[perturbations]]\n[[perturbations]]\n'
     'delay_s = 9.0\n', ":4: perturbations.delay_s: 9.0 is outside"),
    ("a trajectory table twice", '[[trajectories]]\nfile = "t.csv"\nspeed = 1.0\n'
     '[[trajectories]]\nfile = "t.csv"\nspeed = 1.0\n',
     ":5: trajectories.file: the same reference as [[trajectories]] number 1"),
]


@pytest.mark.parametrize("kind, text, words", BAD, ids=[b[0] for b in BAD])
def test_a_bad_campaign_is_one_line_before_any_run(tmp_path, capsys, kind, text, words):
    (tmp_path / "t.csv").write_text("x_m,y_m\n" + "\n".join(f"{0.5 * k},0" for k in range(12)))
    c = campaign(tmp_path, text)
    with pytest.raises(InputError) as info:
        load_campaign(c)
    msg = str(info.value)
    assert words in msg and str(c) in msg and "\n" not in msg, msg
    code, _, err = run_cli(capsys, "sweep", str(c), "--out", str(tmp_path / "out"))
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()  # refused before the folder is made


def test_sampled_faults_are_seeded_and_clipped(tmp_path):
    text = ('scenarios = ["paper"]\n[sample]\nn = 50\nseed = 7\nmass = {normal = [1.0, 5.0]}\n')
    a = load_campaign(campaign(tmp_path, text))
    b = load_campaign(campaign(tmp_path, text, "d.toml"))
    ma = [c.experiment.perturb.get("mass", 1.0) for c in a.cells]
    assert ma == [c.experiment.perturb.get("mass", 1.0) for c in b.cells]
    assert len(a.cells) == 50 and min(ma) >= 0.1 and max(ma) <= 10.0  # the --perturb range
    assert len({c.hash for c in a.cells}) == 50


def test_a_design_of_fault_sets_crosses_them_with_the_rest(tmp_path):
    """[[perturbations]]: one table per set of faults, each crossed with the references; an
    empty one is the nominal car, a set's column names it, and its faults' columns hold the
    values (empty elsewhere)."""
    text = ('scenarios = ["chicane", "circle"]\ncontrollers = ["lpv"]\n[[perturbations]]\n'
            '[[perturbations]]\ntyre_stiffness = 0.8\n[[perturbations]]\nmass = 1.3\n'
            'delay_s = 0.1\n')
    c = load_campaign(campaign(tmp_path, text))
    assert c.factors == ["reference", "perturbation"] and len(c.cells) == 6
    got = [(x.factors["reference"], x.factors["perturbation"], x.experiment.perturb)
           for x in c.cells]
    assert got[:3] == [("chicane", "nominal", {}),
                       ("chicane", "tyre_stiffness=0.8", {"tyre_stiffness": 0.8}),
                       ("chicane", "mass=1.3,delay_s=0.1", {"mass": 1.3, "delay_s": 0.1})]
    assert c.cells[1].factors["mass"] == "" and c.cells[2].factors["mass"] == 1.3
    assert len({x.hash for x in c.cells}) == 6


def test_a_line_number_is_found_in_an_array_of_tables(tmp_path):
    text = ('[[trajectories]]\nfile = "t.csv"\nspeed = 1.0\n\n[[trajectories]]\n'
            'file = "t.csv"\nlaps = 0\n')
    (tmp_path / "t.csv").write_text("x_m,y_m\n" + "\n".join(f"{0.5 * k},0" for k in range(12)))
    with pytest.raises(InputError, match=re.escape(":7: trajectories.laps: 0 is outside")):
        load_campaign(campaign(tmp_path, text))


def test_kept_runs_repeat_with_from_and_carry_their_reference(tmp_path, capsys, monkeypatch):
    """A reference file travels with its task (no shared file system needed), and a kept
    run's folder repeats with `testbed run --from` to the last bit (timing columns aside)."""
    from testbed.results import compare_runs

    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    (tmp_path / "hairpin.csv").write_bytes((REPO / "examples" / "hairpin.csv").read_bytes())
    c = campaign(tmp_path, 'controllers = ["lpv"]\nplant = "ideal"\nduration_s = 2.0\n'
                           '[[trajectories]]\nfile = "hairpin.csv"\nspeed = 1.0\n'
                           '[perturb]\nnoise = [0.5]\n')
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "sweep", str(c), "--out", str(out), "--workers", "1",
                           "--keep-runs")
    assert code == 0, err
    (rec,) = records(out)
    kept = out / "runs" / rec["hash"]
    assert (kept / "input.csv").read_bytes() == (tmp_path / "hairpin.csv").read_bytes()
    (tmp_path / "hairpin.csv").unlink()
    code, _, err = run_cli(capsys, "run", "--from", str(kept), "--out", str(tmp_path / "again"),
                           "--no-plots", "--no-replay")
    assert code == 0, err
    assert compare_runs(kept, tmp_path / "again") == []


def test_an_undrivable_file_is_named_by_its_own_table(tmp_path):
    """Two reference files with one name, in two folders: the error names the second's line."""
    for d, text in (("a", "x_m,y_m,v_mps\n" + "\n".join(f"{0.5 * k},0,1.0" for k in range(12))),
                    ("b", "x_m,y_m\n" + "\n".join(f"{0.5 * k},0" for k in range(12)))):
        (tmp_path / d).mkdir()
        (tmp_path / d / "t.csv").write_text(text)  # b has no speed: it cannot be driven
    text = ('[[trajectories]]\nfile = "a/t.csv"\n\n[[trajectories]]\nfile = "b/t.csv"\n')
    with pytest.raises(InputError, match=re.escape(":5: trajectories.file:")):
        load_campaign(campaign(tmp_path, text))


@pytest.mark.parametrize("text, line", [
    ('controllers = []\nscenarios = ["circle"]\n', "c.toml:1: controllers: an empty list "
                                                  "sweeps nothing"),
    ('controllers = ["lpv"]\nseeds = [1.5]\nscenarios = ["circle"]\n',
     "c.toml:2: seeds: 1.5 is not a whole number"),
])
def test_campaign_messages_say_it_once_in_words(tmp_path, text, line):
    """Issue 33: "controllers: controllers: an empty list sweeps nothing" and "'a' is not a
    int"."""
    from testbed.sweep.campaign import load_campaign

    (tmp_path / "c.toml").write_text(text)
    with pytest.raises(InputError) as err:
        load_campaign(tmp_path / "c.toml")
    assert str(err.value).endswith(line)
