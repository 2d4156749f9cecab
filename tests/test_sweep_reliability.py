"""`testbed sweep` where things go wrong: cells that kill or hang their worker, a cluster with
no worker, a scheduler that is not one, records of other code, failed cells, the sweep itself
killed, and the pieces that decide (the watchdog on a fake clock, the reference's labels)."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from testbed.output.csvio import InputError
from tests.conftest import HANG_GUARD_S, run_cli

psutil = pytest.importorskip("psutil")  # distributed depends on it

# A plug-in that counts its constructions (one per cell run) in $CELLBOMB_LOG and, by the
# horizon of its parameters, runs normally (10), kills its worker process at its third step
# (11), or sleeps in it for an hour (12).
CELLBOMB = '''
import os, signal, time
from mpc.controller import Command, Fallback, Status, StepResult


class Bomb:
    def __init__(self, horizon):
        self.horizon, self.n = horizon, 0
        with open(os.environ["CELLBOMB_LOG"], "a") as f:
            f.write(f"{horizon} {os.getpid()}\\n")

    def reset(self, state):
        self.n = 0

    def step(self, t_s, state):
        self.n += 1
        if self.n == 3 and self.horizon == 11:
            os.kill(os.getpid(), signal.SIGKILL)
        if self.n == 3 and self.horizon == 12:
            time.sleep(3600)
        return Command(0.0, 0.0), StepResult(
            status=Status.OPTIMAL, fallback=Fallback.NONE, solve_time_ms=0.0,
            step_time_ms=0.0, iterations=0, s_m=0.0, e_y_m=0.0, e_psi_rad=0.0, v_ref_mps=0.0)


def make(reference, params):
    return Bomb(params.horizon)
'''


def bomb_campaign(tmp_path: Path, horizons: list[int], seeds: int = 2,
                  duration_s: float = 2.0, isolate: bool = True) -> Path:
    """``isolate``: the campaign's default, the plug-in in a process of its own; without it, a
    bomb that kills its process kills the worker."""
    (tmp_path / "cellbomb.py").write_text(CELLBOMB)
    p = tmp_path / "bomb.toml"
    p.write_text(f'scenarios = ["lane-change"]\ncontrollers = ["pure-pursuit", "cellbomb:make"]\n'
                 f'plant = "ideal"\nduration_s = {duration_s}\nrepeats = {seeds}\n'
                 + ("" if isolate else "isolate_plugins = false\n")
                 + f'[parameters]\nhorizon = {horizons}\n')
    return p


def sweep(tmp_path: Path, *argv: str, wait: bool = True):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "CELLBOMB_LOG": str(tmp_path / "runs.log"),
           "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "testbed.cli", "sweep", *argv], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    if not wait:
        return proc
    out, err = proc.communicate(timeout=HANG_GUARD_S)
    return proc.returncode, out, err


def records(out: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]


def results(out: Path) -> list[dict]:
    with open(out / "results.csv", newline="") as f:
        return list(csv.DictReader(f))


def runs_started(tmp_path: Path) -> list[str]:
    log = tmp_path / "runs.log"
    return log.read_text().split("\n")[:-1] if log.exists() else []


# ------------------------------------------------------------------------- killers
def test_cells_that_kill_their_workers_fail_alone_and_the_sweep_ends(tmp_path):
    """Two cells kill their worker each time they run (on 2 workers, retries 2): each fails
    alone with the reason after 3 deaths, the two innocent cells complete and are blamed for
    nothing, and the sweep ends with exit 1 (a failed cell, as `testbed run` exits)."""
    c = bomb_campaign(tmp_path, [10, 11], isolate=False)
    code, out, err = sweep(tmp_path, str(c), "--out", "o", "--workers", "2", "--retries", "2")
    assert code == 1, err
    recs = {(r["experiment"]["params_changes"].get("horizon", 10), r["experiment"]["seed"]): r
            for r in records(tmp_path / "o")}
    assert len(recs) == 4
    for seed in (0, 1):
        assert recs[(11, seed)]["status"] == "failed"
        assert "died 3 times (KilledWorker)" in recs[(11, seed)]["error"]
        innocent = recs[(10, seed)]
        assert innocent["status"] == "done", innocent["error"]
        assert all(c["status"] == "completed" for c in innocent["controllers"].values())
    # The killers ran 3 times each (then failed). An innocent cell may have run again when a
    # killer took down its worker in the milliseconds before its result was taken, but it is
    # never blamed: it completed above.
    started = runs_started(tmp_path)
    assert sum(line.startswith("11 ") for line in started) == 2 * 3
    assert "2 with a failed or lost controller" in out


def _ended(pid: int) -> bool:
    """Whether process ``pid`` has ended (a zombie nobody reaped has)."""
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def test_an_isolated_plugin_that_kills_its_process_fails_alone_in_its_cell(tmp_path):
    """Issue 33: the campaign's default runs a plug-in in a process of its own
    (testbed.isolation), so the same bomb costs its controller, not the worker: each cell
    runs once, its record is done, the bomb failed with how its process ended and the
    controller beside it completed."""
    c = bomb_campaign(tmp_path, [11], seeds=1)
    code, out, err = sweep(tmp_path, str(c), "--out", "o", "--workers", "1")
    assert code == 1, err  # a failed controller, as `testbed run` exits
    (rec,) = records(tmp_path / "o")
    assert rec["status"] == "done", rec.get("error")
    bomb, other = rec["controllers"]["cellbomb:make"], rec["controllers"]["pure-pursuit"]
    assert bomb["status"] == "failed" and bomb["isolated"] is True
    assert "process was killed by SIGKILL during step" in bomb["error"], bomb["error"]
    assert other["status"] == "completed" and "isolated" not in other
    assert len(runs_started(tmp_path)) == 1 and "KilledWorker" not in out + err


def test_a_cell_past_its_time_limit_fails_and_its_worker_is_restarted(tmp_path):
    """A plug-in that sleeps an hour in a step: the cell is recorded failed with the limit,
    its worker restarted, and the cell after it on that worker completes."""
    c = bomb_campaign(tmp_path, [10, 12], seeds=1)
    code, _, err = sweep(tmp_path, str(c), "--out", "o", "--workers", "1",
                         "--cell-timeout-s", "5")
    assert code == 1, err
    recs = {r["experiment"]["params_changes"].get("horizon", 10): r
            for r in records(tmp_path / "o")}
    assert "per-cell time limit of 5 s" in recs[12]["error"]
    assert recs[10]["status"] == "done" and all(
        c["status"] == "completed" for c in recs[10]["controllers"].values())
    # The sleeper ran in a process of its own (the log has its pid): it ended with its
    # worker instead of sleeping on for the hour (testbed.isolation.ORPHAN_POLL_S; the bound
    # below only guards against a hang).
    (sleeper,) = [int(line.split()[1]) for line in runs_started(tmp_path)
                  if line.startswith("12 ")]
    for _ in range(10 * HANG_GUARD_S):
        if _ended(sleeper):
            break
        time.sleep(0.1)
    assert _ended(sleeper)


def _dask_cli() -> Path:
    cli = Path(sys.executable).with_name("dask")
    if not cli.exists():
        pytest.skip("the dask command is not installed beside this Python")
    return cli


def test_a_scheduler_without_workers_is_one_line_and_nothing_is_recorded(tmp_path):
    sched_file = tmp_path / "scheduler.json"
    sched = subprocess.Popen([str(_dask_cli()), "scheduler", "--host", "127.0.0.1", "--port",
                              "0", "--dashboard-address", "127.0.0.1:0", "--scheduler-file",
                              str(sched_file)], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    try:
        while not sched_file.exists():
            assert sched.poll() is None, "dask scheduler exited"
            time.sleep(0.1)
        c = bomb_campaign(tmp_path, [10])
        code, _, err = sweep(tmp_path, str(c), "--out", "o", "--scheduler", str(sched_file),
                             "--idle-s", "2")
        assert code == 1
        assert "stopped: no worker joined in 2 s (--idle-s); 2 cells unfinished" in err, err
        assert records(tmp_path / "o") == []
    finally:
        sched.terminate()
        sched.wait(timeout=HANG_GUARD_S)


def test_the_watchdog_on_a_fake_clock():
    from testbed.sweep.watchdog import Watchdog

    t = [0.0]
    dog = Watchdog(idle_s=60.0, cell_s=100.0, now=lambda: t[0])
    assert dog.workers(2) is None
    t[0] = 10.0
    assert dog.workers(0) is None  # the clock starts at the first round without a worker
    t[0] = 69.9
    assert dog.workers(0) is None
    t[0] = 70.0
    assert "no worker alive for 60 s" in dog.workers(0)
    assert dog.workers(1) is None  # a worker came back: the count starts again
    # A cell is timed from its first round on a worker, again if it moves to another.
    assert dog.processing({"w1": ["a"], "w2": ["b"]}) == []
    t[0] = 169.9
    assert dog.processing({"w1": ["a"], "w2": ["b"]}) == []
    t[0] = 170.0
    assert dog.processing({"w1": ["a"], "w3": ["b"]}) == [("a", "w1")]
    dog.finished("a")
    t[0] = 270.0
    assert dog.processing({"w3": ["b"]}) == [("b", "w3")]
    # Nothing started or finished for cell_s + idle_s: stalled.
    dog.finished("b")
    assert dog.stalled() is None
    t[0] = 270.0 + 159.9
    assert dog.stalled() is None
    t[0] = 270.0 + 160.0
    assert "no cell started or finished for 160 s" in dog.stalled()


# ------------------------------------------------------------------------- the sweep killed
def test_a_killed_sweep_resumes_with_only_the_cells_not_recorded(tmp_path):
    """SIGKILL of the sweep and its workers mid-campaign: the resume runs only the cells with
    no record; none is lost, none duplicated, none corrupt (results.csv included)."""
    c = bomb_campaign(tmp_path, [10], seeds=16)
    proc = sweep(tmp_path, str(c), "--out", "o", "--workers", "2", wait=False)
    runs = tmp_path / "o" / "runs"
    while not (runs.is_dir() and len(list(runs.glob("*.json"))) >= 2):
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its workers, as an OOM killer would
    proc.wait(timeout=HANG_GUARD_S)
    kept = {r["hash"] for r in records(tmp_path / "o")}
    assert 2 <= len(kept) < 16
    before = len(runs_started(tmp_path))
    code, out, err = sweep(tmp_path, str(c), "--out", "o", "--workers", "2")
    assert code == 0, out + err
    assert f"{len(kept)} already recorded, {16 - len(kept)} to run" in out
    assert len(runs_started(tmp_path)) - before == 16 - len(kept)
    rows = results(tmp_path / "o")
    assert len(rows) == 32 and len({(r["hash"], r["controller"]) for r in rows}) == 32
    assert all(r["status"] == "completed" for r in rows)


# ------------------------------------------------------------------------- stale and failed
@pytest.fixture(scope="module")
def done(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweepdone")
    c = bomb_campaign(tmp, [10], seeds=4)
    code, _, err = sweep(tmp, str(c), "--out", "o", "--workers", "2")
    assert code == 0, err
    return tmp


def _copy(done: Path, tmp_path: Path) -> Path:
    import shutil

    shutil.copytree(done, tmp_path / "c")
    (tmp_path / "c" / "runs.log").unlink()
    return tmp_path / "c"


def test_records_of_other_code_are_refused_or_rerun_when_asked(done, tmp_path):
    folder = _copy(done, tmp_path)
    paths = sorted((folder / "o" / "runs").glob("*.json"))
    for p in paths[:2]:
        rec = json.loads(p.read_text())
        rec["code"]["source"] = "0" * 64  # as if an older checkout had made it
        p.write_text(json.dumps(rec))
    code, _, err = sweep(folder, str(folder / "bomb.toml"), "--out", "o")
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "2 of the records were made by other code" in err and "--rerun-stale" in err
    assert runs_started(folder) == []
    code, out, err = sweep(folder, str(folder / "bomb.toml"), "--out", "o", "--rerun-stale")
    assert code == 0, err
    assert "2 already recorded, 2 to run" in out and "2 stale records" in out
    assert len(runs_started(folder)) == 2
    assert len(results(folder / "o")) == 8


def test_failed_cells_are_kept_until_asked_to_retry(done, tmp_path):
    folder = _copy(done, tmp_path)
    p = sorted((folder / "o" / "runs").glob("*.json"))[0]
    rec = json.loads(p.read_text())
    rec.update(status="failed", error="the workers running it died 3 times (KilledWorker)",
               controllers={})
    p.write_text(json.dumps(rec))
    code, out, err = sweep(folder, str(folder / "bomb.toml"), "--out", "o")
    assert code == 1, err  # a failed cell in the folder
    assert "1 cells are recorded failed" in out and "--retry-failed" in out
    assert runs_started(folder) == []
    code, out, err = sweep(folder, str(folder / "bomb.toml"), "--out", "o", "--retry-failed")
    assert code == 0, err
    assert "3 already recorded, 1 to run" in out and len(runs_started(folder)) == 1


def test_a_resume_with_nothing_to_run_starts_no_cluster(done, tmp_path, capsys, monkeypatch):
    folder = _copy(done, tmp_path)
    monkeypatch.syspath_prepend(str(folder))  # the plug-in
    # A record of no cell of the campaign (an older version's hash): said, and left aside.
    (folder / "o" / "runs" / "0123456789abcdef.json").write_text("{}")
    code, out, err = run_cli(capsys, "sweep", str(folder / "bomb.toml"), "--out",
                             str(folder / "o"))
    assert code == 0, err
    assert "4 already recorded, 0 to run" in out and "workers" not in out
    assert "1 records in" in err and "of no cell of this campaign" in err


def test_results_csv_is_appended_as_cells_finish(done):
    """The rows of every record are in results.csv, each once, and its floats keep their
    point; the Parquet twin holds the same table where pyarrow is installed."""
    rows = results(done / "o")
    assert len(rows) == 8 and len({(r["hash"], r["controller"]) for r in rows}) == 8
    assert {r["duration_s"] for r in rows} == {"2.0"}
    assert all(len(r["code"]) == 12 for r in rows)
    pq = pytest.importorskip("pyarrow.parquet")
    table = pq.read_table(done / "o" / "results.parquet")
    assert table.num_rows == 8 and table.column_names == list(rows[0])
    assert str(table.schema.field("e_y_max_m").type) == "double"


# ------------------------------------------------------------------------- connections
def test_a_scheduler_file_that_is_not_one_is_one_line(tmp_path, capsys, monkeypatch):
    c = bomb_campaign(tmp_path, [10], seeds=1)
    monkeypatch.syspath_prepend(str(tmp_path))  # the plug-in
    for text, words in (("not json", "not JSON"), ('{"port": 1}', "no \"address\""),
                        ('{"address": "ftp://x"}', "no \"address\"")):
        f = tmp_path / "s.json"
        f.write_text(text)
        code, _, err = run_cli(capsys, "sweep", str(c), "--out", str(tmp_path / "o"),
                               "--scheduler", str(f))
        assert code == 2 and words in err and len(err.strip().splitlines()) == 1, err
    code, _, err = run_cli(capsys, "sweep", str(c), "--out", str(tmp_path / "o"),
                           "--scheduler", "localhost:8786")
    assert code == 2 and "neither a scheduler file nor an address" in err


def _server(reply: bytes | None):
    """A loopback TCP server that answers every connection with ``reply`` (an HTTP page, say)
    or accepts and never answers (None); (its port, a stop function)."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    conns = []

    def serve():
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            conns.append(conn)
            if reply is not None:
                conn.sendall(reply)

    threading.Thread(target=serve, daemon=True).start()

    def stop():
        srv.close()
        for conn in conns:
            conn.close()

    return srv.getsockname()[1], stop


@pytest.mark.parametrize("reply", [b"HTTP/1.1 200 OK\r\nContent-Length: 2\r\n\r\nok" * 50, None],
                         ids=["http", "silent"])
def test_a_port_that_is_not_a_scheduler_is_one_line(reply):
    from testbed.sweep.cluster import remote_client

    port, stop = _server(reply)
    try:
        with pytest.raises(InputError) as err:
            remote_client(f"tcp://127.0.0.1:{port}", deadline_s=3.0)
        assert f"tcp://127.0.0.1:{port}" in str(err.value) and "\n" not in str(err.value)
    finally:
        stop()


def test_no_other_process_can_use_the_local_cluster(tmp_path):
    """The local cluster talks TLS with a certificate of this process: a client of another
    process, with Dask's defaults, cannot connect to it and so cannot run code in it."""
    from testbed.sweep import cluster as cl

    client, cluster = cl.local_client(1)
    try:
        addr = cluster.scheduler_address
        assert addr.startswith("tls://127.0.0.1:")
        probe = ("import os, sys\nfrom distributed import Client\n"
                 "try:\n    c = Client(sys.argv[1], timeout='5s')\n"
                 "    print('ran', c.run(os.getpid))\nexcept Exception as e:\n"
                 "    print('refused', type(e).__name__)\n")
        res = subprocess.run([sys.executable, "-c", probe, addr], capture_output=True,
                             text=True, timeout=HANG_GUARD_S)
        assert res.stdout.startswith("refused"), res.stdout + res.stderr
        res = subprocess.run([sys.executable, "-c", probe, addr.replace("tls://", "tcp://")],
                             capture_output=True, text=True, timeout=HANG_GUARD_S)
        assert res.stdout.startswith("refused"), res.stdout + res.stderr
    finally:
        client.close()
        cluster.close()


def test_workers_are_capped_at_the_machines_cpus():
    from testbed.sweep.cluster import local_workers

    cpus = os.cpu_count() or 1
    assert local_workers(None) == (cpus, "")
    assert local_workers(1) == (1, "")
    n, note = local_workers(cpus + 7)
    assert n == cpus and f"--workers {cpus + 7} is more than this machine's {cpus} CPUs" in note


# ------------------------------------------------------------------------- the reference factor
def test_references_are_named_by_path_and_options_with_unique_short_labels(tmp_path):
    from testbed.sweep.campaign import load_campaign

    src = Path(__file__).resolve().parents[1] / "examples" / "hairpin.csv"
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
        (tmp_path / d / "chicane.csv").write_bytes(src.read_bytes())
    # Two files of one name, and one file with two speeds: three references, three labels.
    p = tmp_path / "c.toml"
    p.write_text('controllers = ["pure-pursuit"]\n'
                 '[[trajectories]]\nfile = "a/chicane.csv"\nspeed = 1.0\n'
                 '[[trajectories]]\nfile = "b/chicane.csv"\nspeed = 1.2\n'
                 '[[trajectories]]\nfile = "a/chicane.csv"\nspeed = 0.8\n')
    camp = load_campaign(p)
    names = [c.factors["reference"] for c in camp.cells]
    assert names == ["a/chicane.csv speed=1.0", "b/chicane.csv speed=1.2",
                     "a/chicane.csv speed=0.8"]
    labels = camp.labels["reference"]
    assert len(set(labels.values())) == 3
    assert labels["a/chicane.csv speed=1.0"] == "chicane speed=1.0"


def test_short_labels():
    from testbed.sweep.campaign import short_labels

    assert short_labels(["x/a.csv", "y/b.csv"]) == {"x/a.csv": "a", "y/b.csv": "b"}
    assert short_labels(["x/a.csv", "y/a.csv"]) == {"x/a.csv": "x/a", "y/a.csv": "y/a"}
    assert short_labels(["paper", "x/a.csv speed=1.0"]) == {"paper": "paper",
                                                             "x/a.csv speed=1.0": "a"}


def test_factor_values_sort_words_first_and_floats_keep_their_point():
    from testbed.sweep.campaign import number_text
    from testbed.sweep.report import _sort_key

    assert sorted(["60", "none", 120, "measured", 30.0], key=_sort_key) == [
        "measured", "none", 30.0, "60", 120]
    assert number_text(1.0) == "1.0" and number_text(0.15) == "0.15"
    assert number_text(1e-20) == "1e-20" and number_text("none") == "none"


def test_a_factor_of_many_values_is_grouped_or_left_out():
    """Beyond 24 values, numbers are grouped into 10 ranges of as many rows each (Monte Carlo
    draws), seeds are left out (their order means nothing): a campaign of 2,000 seeds once
    drew 8,000 boxes in a minute."""
    from testbed.sweep.report import _view

    table = [[0.9 + 0.2 * k / 99] for k in range(100)]
    values, group = _view("mass", table, 0)
    assert len(values) == 10 and values[0].startswith("0.9")
    assert [sum(group(r) == v for r in table) for v in values] == [10] * 10
    assert _view("seed", [[k] for k in range(100)], 0) is None
    assert _view("reference", [[f"r{k}"] for k in range(30)], 0) is None
    values, group = _view("mass", table[:5], 0)
    assert values == [r[0] for r in table[:5]] and group(table[3]) == table[3][0]
