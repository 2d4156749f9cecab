"""Issue 15's 17 failure-handling defects, one test (or a few) each: nothing lost, nothing
clobbered, nothing leaked. Each test names its defect (dNN) and fails on the code before the
fix. The cases are listed with what the user gets in docs/robustness.md.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from testbed.cli.commands import main
from tests.conftest import HANG_GUARD_S, run_cli

SHORT = ["--scenario", "lane-change", "--duration", "2", "--controllers", "lpv", "--plant",
         "ideal", "--no-plots", "--no-replay"]


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def cli(*argv: str, cwd: Path | None = None, **kw) -> subprocess.CompletedProcess:
    """The command line in a process of its own, as a user runs it."""
    return subprocess.run([sys.executable, "-m", "testbed.cli", *argv], cwd=cwd,
                          capture_output=True, text=True, timeout=HANG_GUARD_S, check=False,
                          **kw)


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def csv_file(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# --------------------------------------------------------------------------- high
def test_d01_concurrent_runs_into_one_folder_do_not_clobber(tmp_path):
    out = tmp_path / "same"
    procs = [subprocess.Popen([sys.executable, "-m", "testbed.cli", "run", *SHORT, "--out",
                               str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(4)]
    results = [(p.wait(timeout=HANG_GUARD_S), p.stderr.read()) for p in procs]
    for p in procs:
        p.stdout.close()
        p.stderr.close()
    codes = sorted(c for c, _ in results)
    assert codes == [0, 2, 2, 2], results  # one run owns the folder; the others are refused
    for code, err in results:
        if code == 2:
            assert re.search(r"in use by another run|not empty", one_error_line(err)), err
    s = json.loads((out / "summary.json").read_text())
    assert list(s["controllers"]) == ["lpv"] and s["controllers"]["lpv"]["status"] == "completed"
    assert sorted(p.name for p in out.iterdir()) == ["lpv.csv", "reference.csv", "summary.json"]


def test_d01_concurrent_default_names_are_distinct(tmp_path):
    procs = [subprocess.Popen([sys.executable, "-m", "testbed.cli", "run", *SHORT],
                              cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True) for _ in range(3)]
    errs = [p.communicate(timeout=HANG_GUARD_S)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], errs
    folders = sorted((tmp_path / "results").iterdir())
    assert len(folders) == 3
    for f in folders:
        assert json.loads((f / "summary.json").read_text())["controllers"]["lpv"]["steps"] == 20


@pytest.mark.parametrize("where", ["proc", "long", "under_file"])
def test_d02_a_bad_out_is_refused_before_the_run(tmp_path, where):
    bad = {"proc": Path("/proc/testbed-out"), "long": tmp_path / ("x" * 300),
           "under_file": tmp_path / "file" / "sub"}[where]
    (tmp_path / "file").write_text("a file, not a folder")
    res = cli("run", *SHORT, "--out", str(bad))
    assert res.returncode == 2
    assert "--out" in one_error_line(res.stderr)
    assert "running" not in res.stdout  # refused before the run, not after it


def test_d02_a_long_trajectory_name_gives_a_usable_default_folder(tmp_path):
    from testbed.output.outdir import claim

    with claim(None, "t" * 400, overwrite=False, base=tmp_path / "results") as folder:
        assert folder.path.is_dir() and len(folder.path.name) < 120


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc")
def test_d03_a_killed_replay_leaves_no_process_or_port(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", *SHORT, "--out", str(out)]) == 0
    proc = subprocess.Popen([sys.executable, "-m", "testbed.cli", "replay", str(out), "--port",
                             "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        port = int(re.search(r"127\.0\.0\.1:(\d+)/", line).group(1))
        children = [c for t in Path(f"/proc/{proc.pid}/task").glob("*/children")
                    for c in t.read_text().split()]
        assert children == []  # the server is a thread of the process: nothing to orphan
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=HANG_GUARD_S)
        proc.stdout.close()
        proc.stderr.close()
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", port),
                                                       timeout=HANG_GUARD_S):
        pass


# --------------------------------------------------------------------------- medium
def test_d04_a_path_out_and_back_along_one_line_is_refused(tmp_path):
    xs = np.concatenate([np.linspace(0, 5, 26), np.linspace(5, 0, 26)[1:]])
    f = csv_file(tmp_path / "back.csv", "x_m,y_m\n" + "\n".join(f"{x:.3f},0" for x in xs))
    res = cli("trajectory", str(f), "--speed", "1")
    assert res.returncode == 2
    assert re.search(r"reverses on itself|cusp", one_error_line(res.stderr))


def test_d04_a_path_of_no_length_is_refused(tmp_path):
    pts = "\n".join(f"{1e-7 * k:.9f},{1e-7 * (k % 2):.9f}" for k in range(8))
    res = cli("trajectory", str(csv_file(tmp_path / "dot.csv", "x_m,y_m\n" + pts)),
              "--speed", "1")
    assert res.returncode == 2 and "at least 1" in one_error_line(res.stderr)


def test_d05_a_signal_while_the_folder_is_written_costs_nothing(tmp_path, monkeypatch):
    """Once the loop has stopped, a signal only sets the flag: here one arrives while the
    CSVs are written, the moment a second Ctrl-C used to cost summary.json."""
    import testbed.results as results

    original = results.write_logs

    def write_logs_with_a_signal(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # handled at once, in this thread
        return original(*args, **kwargs)

    monkeypatch.setattr(results, "write_logs", write_logs_with_a_signal)
    out = tmp_path / "out"
    code = main(["run", *SHORT, "--out", str(out)])
    # The run had completed and is all written; the command was stopped all the same: exit 1
    # (issue 33: a SIGTERM while the figures were drawn gave 0).
    assert code == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["controllers"]["lpv"]["status"] == "completed"
    assert len((out / "lpv.csv").read_text().splitlines()) == 21
    assert not list(out.glob(".*.tmp"))


def _tampered(tmp_path: Path, change) -> Path:
    from mpc.params import TABLE1
    from testbed.terminal_cache import shipped_path

    d = json.loads(shipped_path(TABLE1).read_text())
    change(d)
    p = tmp_path / "tampered.json"
    p.write_text(json.dumps(d))
    return p


def _neg(key):
    def change(d):
        d[key] = (-np.asarray(d[key])).tolist()
        d["checks"]["passed"] = True
    return change


def _times(key, k):
    def change(d):
        d[key] = (k * np.asarray(d[key])).tolist()
    return change


def _reshape(key):
    def change(d):
        d[key] = [row[:-1] for row in d[key][0]]
    return change


def _no_checks(d):
    d["checks"] = []


def _key():
    from mpc.envelope import envelope_for
    from mpc.lpv.terminal import certificate_key
    from mpc.params import TABLE1

    env = envelope_for(TABLE1)
    return certificate_key(TABLE1, env.parameter_box(), env.input_room(TABLE1))


def test_d06_an_untouched_copy_is_read(tmp_path):
    """The control for the next test: a copy changed in nothing passes (so that a refusal
    there is the tampering's, not a stale key's)."""
    from mpc.params import TABLE1
    from testbed.terminal_cache import read_certificate

    assert read_certificate(_tampered(tmp_path, lambda d: None), TABLE1, _key()).checks["passed"]


@pytest.mark.parametrize("change", [_neg("Y"), _times("W", 100.0), _reshape("Y")],
                         ids=["Y negated, passed", "W x 100", "Y wrong shape"])
def test_d06_a_tampered_certificate_is_refused(tmp_path, change):
    from mpc.lpv.terminal import CertificateError
    from mpc.params import TABLE1
    from testbed.terminal_cache import read_certificate

    with pytest.raises(CertificateError) as exc:
        read_certificate(_tampered(tmp_path, change), TABLE1, _key())
    assert "stale" not in str(exc.value)


def test_d06_a_certificate_s_own_checks_are_not_read(tmp_path):
    """"checks": [] used to crash the run (AttributeError): the checks are always computed
    again from the matrices, never read from the file."""
    from mpc.params import TABLE1
    from testbed.terminal_cache import read_certificate

    ing = read_certificate(_tampered(tmp_path, _no_checks), TABLE1, _key())
    assert ing.checks["passed"] and ing.checks["grid_points"] > 0


def test_d06_certify_recomputes_over_a_tampered_cache(tmp_path, monkeypatch, capsys):
    """The shipped file taken away and the cache tampered (Y of the wrong shape): certify
    warns in one line, recomputes, and passes."""
    import testbed.terminal_cache as tc
    from mpc.envelope import envelope_for
    from mpc.lpv.terminal import certificate_key
    from mpc.params import TABLE1

    cache = tmp_path / "cache"
    cache.mkdir()
    env = envelope_for(TABLE1)
    key = certificate_key(TABLE1, env.parameter_box(), env.input_room(TABLE1))
    _tampered(tmp_path, _reshape("Y")).replace(cache / f"terminal-{key}.json")
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(cache))
    monkeypatch.setattr(tc, "shipped_path", lambda params: tmp_path / "none.json")
    code, _, err = run_cli(capsys, "certify", "--params", "table1")
    assert code == 0, err
    assert "recomputing" in err and "Traceback" not in err


@pytest.mark.parametrize("kind", ["device", "symlink", "replay"])
def test_d07_device_files_are_refused(tmp_path, kind):
    if not Path("/dev/zero").exists():
        pytest.skip("no /dev/zero")
    if kind == "device":
        res = cli("trajectory", "/dev/zero", "--speed", "1")
    elif kind == "symlink":
        link = tmp_path / "track.csv"
        link.symlink_to("/dev/zero")
        res = cli("trajectory", str(link), "--speed", "1")
    else:
        out = tmp_path / "run"
        assert main(["run", *SHORT, "--out", str(out)]) == 0
        (out / "reference.csv").unlink()
        (out / "reference.csv").symlink_to("/dev/zero")
        res = cli("replay", str(out), "--html", str(tmp_path / "r.html"))
    assert res.returncode == 2 and "not a regular file" in one_error_line(res.stderr)


@pytest.mark.parametrize("case", ["10 km apart", "1e200", "scale 1e300", "laps 1e9",
                                  "laps x length"])
def test_d08_sizes_are_bounded_when_read(tmp_path, case):
    ring = [(np.cos(a), np.sin(a)) for a in np.linspace(0, 2 * np.pi, 40, endpoint=False)]
    args = ["--speed", "1"]
    if case == "10 km apart":
        text = "\n".join(f"{10_000.0 * k},{(k % 2) * 1000.0}" for k in range(8))
    elif case == "1e200":
        text = "\n".join(f"{1e200 * x},{1e200 * y}" for x, y in ring)
    else:
        text = "\n".join(f"{x},{y}" for x, y in ring)
        args += {"scale 1e300": ["--scale", "1e300"], "laps 1e9": ["--closed", "--laps",
                                                                    "1000000000"],
                 "laps x length": ["--closed", "--scale", "300", "--laps", "20"]}[case]
    res = cli("trajectory", str(csv_file(tmp_path / "big.csv", "x_m,y_m\n" + text)), *args)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and "MemoryError" not in res.stderr
    # the bound is said: "at most ...", or the option's range (testbed.limits: "is outside
    # [lo, hi]")
    assert re.search(r"at most|from .* to|is outside [\[(].*, .*\]", res.stderr), res.stderr


def _disk_full_after(monkeypatch, names: tuple[str, ...]):
    """Writes to a temporary file for one of ``names`` fail with ENOSPC, as on a full disk."""
    import errno

    import testbed.output.atomic as atomic

    real_open = open

    class Full:
        def __init__(self, f):
            self._f = f

        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, name):
            return getattr(self._f, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self._f.close()

    def fake_open(path, *args, **kwargs):
        f = real_open(path, *args, **kwargs)
        if any(f".{n}." in str(path) for n in names):
            return Full(f)
        return f

    monkeypatch.setattr(atomic, "open", fake_open, raising=False)


def test_d09_a_full_disk_keeps_what_was_written_and_says_so(tmp_path, monkeypatch, capsys):
    _disk_full_after(monkeypatch, ("lpv.csv",))
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "run", *SHORT, "--out", str(out))
    assert code == 1
    assert "lpv.csv: cannot write (No space left on device)" in err and "Traceback" not in err
    s = json.loads((out / "summary.json").read_text())  # written before the CSVs
    assert s["controllers"]["lpv"]["status"] == "completed"
    assert not list(out.glob(".*.tmp"))
    # The live log's rows are still there (the final rewrite failed, not the rows).
    assert len((out / "lpv.csv").read_text().splitlines()) > 1


def test_d09_stdout_on_a_full_device(tmp_path):
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    with open("/dev/full", "w") as full:
        res = subprocess.run([sys.executable, "-m", "testbed.cli", "run", *SHORT, "--out",
                              str(tmp_path / "out")], stdout=full, stderr=subprocess.PIPE,
                             text=True, timeout=HANG_GUARD_S, check=False)
    assert res.returncode == 0 and "Traceback" not in res.stderr
    assert "cannot write to stdout" in res.stderr
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["controllers"]


# --------------------------------------------------------------------------- low
@pytest.mark.parametrize("case", ["cell 200 kB", "t_s 9e300", "csv without a column",
                                  "summary []", "summary null", "controllers 5"])
def test_d10_bad_files_give_one_line(tmp_path, case):
    if case == "cell 200 kB":
        f = csv_file(tmp_path / "a.csv", "x_m,y_m,note\n" + "\n".join(
            f"{k},0,{'z' * 200_000 if k == 3 else ''}" for k in range(8)))
        res = cli("trajectory", str(f), "--speed", "1")
    elif case == "t_s 9e300":
        f = csv_file(tmp_path / "a.csv", "t_s,x_m,y_m\n" + "\n".join(
            f"{9e300 * k / 7},{k},0" for k in range(8)))
        res = cli("trajectory", str(f))
    else:
        out = tmp_path / "run"
        assert main(["run", *SHORT, "--out", str(out)]) == 0
        if case == "csv without a column":
            text = (out / "lpv.csv").read_text().replace("delta_rad,", "d,")
            (out / "lpv.csv").write_text(text)
        else:
            (out / "summary.json").write_text({"summary []": "[]", "summary null": "null",
                                               "controllers 5": '{"controllers": 5}'}[case])
        res = cli("replay", str(out), "--html", str(tmp_path / "r.html"))
    assert res.returncode == 2
    one_error_line(res.stderr)


@pytest.mark.parametrize("argv", [
    ["bench", "--scenario", "lane-change", "--controllers", "lpv", "--duration", "1"],
    ["trajectory", "--scenario", "paper", "--plot", "out.exe"],
    ["trajectory", "--scenario", "paper", "--plot", "/proc/x.png"],
    ["certify", "--params", "table1", "--out", "DIR", "--overwrite"],
    ["certify", "--params", "table1", "--out", "/proc/x.json"],
    ["bench", "--scenario", "lane-change", "--json", "/proc/b.json"],
    ["replay", "RUN", "--html", "DIR"],
], ids=["bench 1 s", "plot .exe", "plot /proc", "certify into a folder", "certify /proc",
        "bench json /proc", "replay html folder"])
def test_d10_bad_outputs_give_one_line_before_any_work(tmp_path, argv):
    run_dir = tmp_path / "run"
    if "RUN" in argv:
        assert main(["run", *SHORT, "--out", str(run_dir)]) == 0
    (tmp_path / "DIR").mkdir()
    argv = [str(run_dir) if a == "RUN" else str(tmp_path / "DIR") if a == "DIR" else a
            for a in argv]
    res = cli(*argv, cwd=tmp_path)
    assert res.returncode == 2
    one_error_line(res.stderr)
    assert "timing" not in res.stderr  # bench refused before it timed anything
    assert not [p for p in tmp_path.rglob(".*.tmp")]


def test_d10_ctrl_c_while_the_command_line_loads(monkeypatch, capsys):
    import importlib.abc

    class Interrupting(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name == "testbed.cli.commands":
                raise KeyboardInterrupt
            return None

    import testbed.cli.entry  # noqa: F401  (the console script's module, already loaded)

    monkeypatch.delitem(sys.modules, "testbed.cli.commands")
    monkeypatch.setattr(sys, "meta_path", [Interrupting(), *sys.meta_path])
    from testbed.cli.entry import main as entry

    assert entry() == 1
    assert capsys.readouterr().err.strip() == "testbed: interrupted"


# A process that is the console script (argv[0] named testbed) gets a signal while the package
# is still importing: sent from within, after `import testbed`, so no timing is involved.
LOADING = """
import os, signal, sys, time
signal.signal(signal.SIGINT, signal.default_int_handler)  # whatever this process inherited
sys.argv[0] = os.path.join("somewhere", "bin", {name!r})
import testbed
print(signal.getsignal(signal.SIGINT) is signal.default_int_handler, flush=True)
os.kill(os.getpid(), signal.SIGINT)
time.sleep(60)
"""


def test_d10_ctrl_c_while_the_package_itself_loads_is_one_line():
    """Issue 33: a SIGINT in the first 0.3 s of `testbed run` was a KeyboardInterrupt
    traceback from whatever module was importing, exit -2. The console script's process now
    answers from the package's first line: one line, exit 1 (nothing is made yet). A program
    that imports testbed as a library keeps Python's own handler."""
    cmd = subprocess.run([sys.executable, "-c", LOADING.format(name="testbed")],
                         capture_output=True, text=True, timeout=HANG_GUARD_S, check=False)
    assert (cmd.returncode, cmd.stdout, cmd.stderr) == (1, "False\n", "testbed: interrupted\n")
    lib = subprocess.run([sys.executable, "-c", LOADING.format(name="myscript.py")],
                         capture_output=True, text=True, timeout=HANG_GUARD_S, check=False)
    assert lib.stdout == "True\n" and "KeyboardInterrupt" in lib.stderr


def test_d10_an_interrupt_a_library_turned_into_its_error_is_still_an_interrupt(monkeypatch,
                                                                             capsys):
    """A SIGINT while `import mujoco` initialised its extension came out as "ImportError:
    initialization failed", with a traceback: after a signal, any error on the way out is
    the interrupt, said in one line with what it became."""
    from testbed.cli import commands

    def interrupted_import(args):
        try:
            os.kill(os.getpid(), signal.SIGINT)  # the run's handler raises here (loading)
        except KeyboardInterrupt:
            raise ImportError("initialization failed") from None

    monkeypatch.setitem(commands.COMMANDS, "scenarios", interrupted_import)
    assert main(["scenarios"]) == 1
    assert capsys.readouterr().err == ("testbed scenarios: interrupted (SIGINT; on the way: "
                                       "ImportError: initialization failed)\n")


def test_d11_replay_and_bench_outputs_are_not_clobbered(tmp_path):
    out = tmp_path / "run"
    assert main(["run", *SHORT, "--out", str(out)]) == 0
    before = (out / "summary.json").read_text()
    res = cli("replay", str(out), "--html", str(out / "summary.json"))
    assert res.returncode == 2 and (out / "summary.json").read_text() == before
    (tmp_path / "b.json").write_text("{}")
    res = cli("bench", "--scenario", "lane-change", "--json", str(tmp_path / "b.json"))
    assert res.returncode == 2 and "--overwrite" in one_error_line(res.stderr)


def test_d12_overwrite_leaves_only_the_new_run(tmp_path):
    out = tmp_path / "out"
    assert main(["run", "--scenario", "lane-change", "--duration", "2", "--controllers",
                 "lpv,nmpc-rti", "--plant", "ideal", "--out", str(out)]) == 0
    assert (out / "nmpc-rti.csv").exists() and (out / "figures").exists()
    assert main(["run", *SHORT[:1], "circle", *SHORT[2:], "--out", str(out),
                 "--overwrite"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["lpv.csv", "reference.csv", "summary.json"]
    assert json.loads((out / "summary.json").read_text())["scenario"] == "circle"


def test_d12_overwrite_refuses_a_folder_that_is_not_a_run(tmp_path, capsys):
    (tmp_path / "mine.txt").write_text("my notes")
    code, _, err = run_cli(capsys, "run", *SHORT, "--out", str(tmp_path), "--overwrite")
    assert code == 2 and "not a result folder" in err and (tmp_path / "mine.txt").exists()


def test_d13_a_negative_seed_is_an_option_error(capsys):
    code, out, err = run_cli(capsys, "run", *SHORT, "--seed", "-1")
    assert code == 2 and "-1 is outside [0, " in err and "running" not in out


def test_d13_a_closed_pipe_does_not_hide_a_lost_controller(tmp_path):
    """`testbed run ... | head -1` with a controller that is lost: exit 1, not 0."""
    # Tyres at 0.3 of their stiffness cannot hold the hairpin: lost at about 14 s.
    proc = subprocess.Popen(
        [sys.executable, "-m", "testbed.cli", "run", "--scenario", "hairpin",
         "--controllers", "lpv", "--perturb", "tyre_stiffness=0.3", "--no-plots",
         "--no-replay", "--out", str(tmp_path / "out")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdout.readline()
    proc.stdout.close()  # `head -1` has read its line and gone
    err = proc.stderr.read()
    proc.stderr.close()
    code = proc.wait(timeout=HANG_GUARD_S)
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["controllers"]["lpv"]["status"] != "completed"
    assert code == 1 and "Traceback" not in err and "BrokenPipe" not in err


@pytest.mark.parametrize("opt", [["--speed", "1"], ["--scale", "2"], ["--laps", "2"],
                                 ["--smoothing", "0.01"], ["--lower-speed"]])
def test_d14_file_options_with_a_scenario_are_refused(capsys, opt):
    code, _, err = run_cli(capsys, "run", "--scenario", "circle", *opt)
    assert code == 2 and "a --scenario is built in" in err


def test_d15_time_stamps_the_car_cannot_follow_are_refused(tmp_path):
    t = [0.1 * k for k in range(31)] + [3.0 + 1e-6 + 0.1 * k for k in range(30)]
    x = [0.1 * k for k in range(31)] + [3.8 + 0.1 * k for k in range(30)]
    f = csv_file(tmp_path / "jump.csv", "t_s,x_m,y_m\n" + "\n".join(
        f"{a:.7f},{b:.4f},0" for a, b in zip(t, x, strict=True)))
    res = cli("trajectory", str(f))
    assert res.returncode == 2 and "cannot be followed" in one_error_line(res.stderr)


def test_d15_the_time_law_reports_its_distance_to_the_stamps():
    res = cli("trajectory", str(Path(__file__).resolve().parents[1] / "examples" /
                                "stop_and_go.csv"))
    assert res.returncode == 0 and re.search(r"time law\s+within \d+ ms of the time stamps",
                                             res.stdout)


def test_d16_replay_never_reads_outside_the_folder(tmp_path):
    out = tmp_path / "run"
    assert main(["run", *SHORT, "--out", str(out)]) == 0
    (tmp_path / "secret.csv").write_text((out / "lpv.csv").read_text().replace(
        "optimal", "SECRET"))
    s = json.loads((out / "summary.json").read_text())
    s["controllers"] = {"../secret": s["controllers"]["lpv"]}
    (out / "summary.json").write_text(json.dumps(s))
    res = cli("replay", str(out), "--html", str(tmp_path / "r.html"))
    assert res.returncode == 2 and "not a controller name" in one_error_line(res.stderr)
    assert not (tmp_path / "r.html").exists()


@pytest.mark.parametrize("coord", ["1e308", "-1.7e308"])
def test_d17_no_warning_before_the_error_line(tmp_path, coord):
    f = csv_file(tmp_path / "huge.csv", "x_m,y_m\n" + "\n".join(
        f"{coord if k == 3 else k},{k % 2}" for k in range(8)))
    res = cli("trajectory", str(f), "--speed", "1")
    assert res.returncode == 2
    one_error_line(res.stderr)


# --------------------------------------------------------------------------- also
def test_sigkill_keeps_the_rows_and_summarize_rebuilds_the_summary(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "testbed.cli", "run", "--scenario", "paper", "--controllers",
         "lpv", "--plant", "ideal", "--no-plots", "--no-replay", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert proc.stdout.readline().startswith("running")
    # Wait, by the rows themselves, until the live log has flushed twice (40 rows).
    log = out / "lpv.csv"
    while len(log.read_text().splitlines()) < 41:
        assert proc.poll() is None, "the run ended before it could be killed"
        time.sleep(0.2)
    proc.kill()
    proc.wait(timeout=HANG_GUARD_S)
    proc.stdout.close()
    s = json.loads((out / "summary.json").read_text())
    assert s["controllers"]["lpv"]["status"] == "interrupted"
    res = cli("summarize", str(out))
    assert res.returncode == 0, res.stderr
    s = json.loads((out / "summary.json").read_text())
    c = s["controllers"]["lpv"]
    assert c["status"] == "interrupted" and c["steps"] >= 40 and "summarize" in c["error"]
    assert cli("replay", str(out), "--html", str(tmp_path / "r.html")).returncode == 0


@pytest.mark.parametrize("column, cell, said", [
    (13, "inf", "step_time_ms is not finite: 'inf'"),
    (13, "nan", "step_time_ms is not finite: 'nan'"),
    (1, "1e308", "x_m 1e308: at most 1e+15 in magnitude"),
])
def test_d20_a_log_cell_no_run_writes_is_refused_with_its_line(tmp_path, capsys, column, cell,
                                                                said):
    """Issue 33: `summarize` on a CSV holding inf, nan or 1e308 step times, and `replay` of
    one holding x_m = 1e308: a traceback from the strict JSON writer. Both now name the file,
    the line and the column, exit 2."""
    out = tmp_path / "run"
    assert main(["run", *SHORT, "--out", str(out)]) == 0
    lines = (out / "lpv.csv").read_text().splitlines()
    cells = lines[5].split(",")
    cells[column] = cell
    lines[5] = ",".join(cells)
    (out / "lpv.csv").write_text("\n".join(lines) + "\n")
    capsys.readouterr()
    commands = [["summarize", str(out)]]
    if column == 1:  # the replay reads the pose, not the timing
        commands.append(["replay", str(out), "--html", str(tmp_path / "r.html")])
    for argv in commands:
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2 and f"lpv.csv:6: {said}" in err and len(err.strip().splitlines()) == 1


def test_d20_a_malformed_row_mid_log_is_named_a_cut_last_row_stands(tmp_path, capsys):
    """Issue 33: `summarize` silently ended the rows at a malformed one in the middle of a
    CSV (the rest were lost and the summary rebuilt from 9 rows). Only the last row may be
    cut short (by a kill); any other row of the wrong length is named, exit 2."""
    out = tmp_path / "run"
    assert main(["run", *SHORT, "--out", str(out)]) == 0
    whole = (out / "lpv.csv").read_text().splitlines()
    n = len(whole) - 1
    for lines, code, said in (
            (whole[:10] + [whole[10] + ",1.0"] + whole[11:], 2,
             "lpv.csv:11: 17 cells where the header has 16 (only the last row may be cut"),
            (whole[:10] + [whole[10].rsplit(",", 3)[0]] + whole[11:], 2, "lpv.csv:11: 13 cells"),
            (whole[:-1] + [whole[-1].rsplit(",", 3)[0]], 0, "")):  # a kill's cut last row
        (out / "lpv.csv").write_text("\n".join(lines) + "\n")
        capsys.readouterr()
        assert main(["summarize", str(out)]) == code
        err = capsys.readouterr().err
        assert (said in err and len(err.strip().splitlines()) == 1) if code else err == ""
    steps = json.loads((out / "summary.json").read_text())["controllers"]["lpv"]["steps"]
    assert steps == n - 1  # every row but the cut one


def _claimant(folder, start, hold, owned):
    """One of the racing processes: claim ``folder`` at the start signal, hold it until all
    have tried, and say whether it owned it."""
    from testbed.output.csvio import InputError
    from testbed.output.outdir import claim

    start.wait()
    try:
        with claim(folder, "x", False):
            owned.put(1)
            hold.wait()
    except InputError:  # "in use": this one lost, as it should
        owned.put(0)
        hold.wait()


def test_d21_three_processes_on_a_stale_lock_never_both_own_the_folder(tmp_path):
    """Issue 33: a process that found a dead owner's lock unlinked it and retried O_EXCL; two
    doing so at once could both own the folder (2 of 40 trials with 3 processes). The lock is
    now an flock held for the owner's life. 200 trials of 3 processes started together on a
    folder with a stale lock (the pid of a process that has ended): exactly one owner each."""
    import multiprocessing as mp

    from testbed.output.outdir import LOCK_NAME

    ctx = mp.get_context("fork")
    dead = ctx.Process(target=lambda: None)
    dead.start()
    dead.join()
    for trial in range(200):
        folder = tmp_path / f"t{trial}"
        folder.mkdir()
        (folder / LOCK_NAME).write_text(f"{dead.pid}\n")  # a killed run's lock
        start, hold, owned = ctx.Barrier(3), ctx.Barrier(3), ctx.Queue()
        procs = [ctx.Process(target=_claimant, args=(folder, start, hold, owned))
                 for _ in range(3)]
        for p in procs:
            p.start()
        for p in procs:
            p.join(HANG_GUARD_S)
        results = [owned.get(timeout=HANG_GUARD_S) for _ in range(3)]
        assert sum(results) == 1, (trial, results)


def test_d22_old_mac_line_endings_read_as_lines(tmp_path):
    """Issue 33: a file with CR-only line endings was refused as "not a CSV line". It now
    reads as the same file with LF endings: the same exported reference, byte for byte."""
    pts = "".join(f"{x:.3f},{0.2 * np.sin(x):.4f}{{nl}}" for x in np.linspace(0, 6, 61))
    for name, nl in (("lf", "\n"), ("cr", "\r"), ("crlf", "\r\n")):
        (tmp_path / f"{name}.csv").write_bytes(("x_m,y_m" + nl + pts.replace("{nl}", nl))
                                               .encode())
        res = cli("trajectory", str(tmp_path / f"{name}.csv"), "--speed", "1", "--export",
                  str(tmp_path / f"{name}.out.csv"))
        assert res.returncode == 0, res.stderr
    ref = (tmp_path / "lf.out.csv").read_bytes()
    assert (tmp_path / "cr.out.csv").read_bytes() == ref == (tmp_path / "crlf.out.csv").read_bytes()


def test_d23_a_toml_nested_thousands_deep_is_one_line(tmp_path):
    """Issue 33: a TOML nested 5,000 deep was a RecursionError traceback."""
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    res = cli("sweep", str(deep), "--out", str(tmp_path / "out"))
    assert res.returncode == 2 and "nested too deep" in one_error_line(res.stderr)
    res = cli("run", "--params", str(deep))
    assert res.returncode == 2 and "nested too deep" in one_error_line(res.stderr)


def test_d24_a_speed_too_small_to_be_one_is_infeasible_not_a_rest(tmp_path):
    """Issue 33: a file at 1e-300 m/s everywhere was accepted as feasible (taken for a rest
    phase that never ends, with a 1e300 s duration, and `testbed run` then a traceback). A
    rest phase must lead to the identified range; a path that never reaches it is too slow."""
    (tmp_path / "slow.csv").write_text("x_m,y_m,v_mps\n" + "".join(
        f"{0.2 * k:.1f},0,1e-300\n" for k in range(50)))
    for argv in (["trajectory", str(tmp_path / "slow.csv")],
                 ["run", "--trajectory", str(tmp_path / "slow.csv"), "--out", str(tmp_path / "o")]):
        res = cli(*argv)
        line = one_error_line(res.stderr)
        assert res.returncode == 2 and "speed 1e-300 m/s" in line and "below the limit" in line


def test_d24_a_reference_longer_than_a_run_may_last_is_one_line():
    """A reference the envelope would take (through the API, which bypasses the file's
    feasibility check) whose run would outlast the longest one (86400 s): refused before any
    work, where the steering's table of 1e300 s was a ValueError traceback."""
    from mpc.reference.path_fit import from_path
    from testbed.experiment import Experiment, prepare
    from testbed.output.csvio import InputError

    x = np.linspace(0.0, 10.0, 50)
    traj = from_path(x, np.zeros_like(x), 1e-4)
    with pytest.raises(InputError, match=r"slow: the reference takes 1e\+05 s, longer than a "
                                         r"run may last \(86400 s\); give --duration"):
        prepare(Experiment(controllers=("pure-pursuit",), plant="ideal"),
                reference=(traj, "slow", "slow", (0.5, 1.0)))
