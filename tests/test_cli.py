"""The `testbed` command line: scenarios, trajectory, and bad input giving exit 2 with one line."""

from __future__ import annotations

import shutil
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import HANG_GUARD_S, run_cli

run = run_cli


@pytest.fixture
def gipsa_xy() -> Path:
    """The lab track as shipped (headed x_m,y_m: a file `testbed trajectory` reads as is)."""
    return Path(str(resources.files("testbed") / "data" / "gipsa_track.csv"))


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def line_path(n: int = 20, spacing: float = 0.2, header: str = "x_m,y_m") -> list[str]:
    return [header] + [f"{i * spacing:.3f},{0.3 * np.sin(0.3 * i):.4f}" for i in range(n)]


def test_scenarios_lists_at_least_eight(capsys):
    code, out, _ = run(capsys, "scenarios")
    assert code == 0
    rows = out.strip().splitlines()[1:]
    assert len(rows) >= 8
    assert rows[0].split()[0] == "paper"


def test_trajectory_accepts_the_lab_track(capsys, gipsa_xy, tmp_path):
    png = tmp_path / "gipsa.png"
    code, out, err = run(capsys, "trajectory", str(gipsa_xy), "--speed", "1.0", "--closed",
                         "--plot", str(png))
    assert code == 0, err
    assert "feasible      yes" in out
    assert "closed (--closed) path" in out
    assert png.stat().st_size > 10_000  # a drawn 4-panel figure is ~100 kB; a blank one ~5 kB


def test_trajectory_of_a_scenario(capsys):
    code, out, _ = run(capsys, "trajectory", "--scenario", "hairpin")
    assert code == 0 and "feasible      yes" in out


def test_fast_hairpin_file_is_refused_naming_the_arc_length(capsys, tmp_path):
    s1 = np.linspace(0, 5, 60, endpoint=False)
    th = np.linspace(-np.pi / 2, np.pi / 2, 40, endpoint=False)
    x = np.concatenate([s1, 5 + np.cos(th), 5 - np.linspace(0, 5, 60)])
    y = np.concatenate([np.zeros(60), 1 + np.sin(th), 2 * np.ones(60)])
    f = write(tmp_path, "hairpin.csv",
              "x_m,y_m\n" + "".join(f"{a:.6f},{b:.6f}\n" for a, b in zip(x, y, strict=True)))
    code, _, err = run(capsys, "trajectory", str(f), "--speed", "3")
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert "lateral acceleration" in err and "at s = " in err and str(f) in err
    code, _, _ = run(capsys, "trajectory", str(f), "--speed", "3", "--lower-speed")
    assert code == 0


BAD_FILES = [
    ("missing column", "x_m,z\n" + "\n".join(f"{i},{i}" for i in range(10)), ":1:", "y_m"),
    ("non-numeric", "\n".join(line_path()[:5] + ["1.0,abc"] + line_path()[6:]), ":6:", "abc"),
    ("nan", "\n".join(line_path()[:4] + ["0.6,nan"] + line_path()[5:]), ":5:", "finite"),
    ("inf", "\n".join(line_path()[:4] + ["inf,0"] + line_path()[5:]), ":5:", "finite"),
    ("too few points", "\n".join(line_path(4)), "4 points", "at least 6"),
    ("repeated point", "\n".join(line_path()[:8] + [line_path()[7]] + line_path()[8:]), ":9:",
     "repeats"),
    ("time not increasing",
     "t_s,x_m,y_m\n" + "\n".join(f"{t},{0.2 * i},0" for i, t in enumerate([0, 1, 2, 3, 2.5, 5, 6])),
     ":6:", "does not increase"),
    ("infeasible curvature",
     "x_m,y_m\n" + "\n".join(
         f"{0.2 * np.cos(a):.5f},{0.2 * np.sin(a):.5f}" for a in np.linspace(0, 6, 60)),
     "s = ", "curvature"),
    ("empty file", "", "empty", "header"),
    ("header only", "x_m,y_m\n", "header only", "no data"),
    ("wrong delimiter", "x_m;y_m\n" + "\n".join(f"{i};{i}" for i in range(10)), ":1:",
     "comma separated"),
    ("ragged row", "\n".join(line_path()[:3] + ["0.4"] + line_path()[4:]), ":4:", "cells"),
    ("negative speed",
     "x_m,y_m,v_mps\n" + "\n".join(f"{0.2 * i},0,{1 - 0.3 * i}" for i in range(10)), ":6:",
     "positive"),
    ("no speed", "\n".join(line_path()), "--speed", "no t_s or v_mps"),
]


@pytest.mark.parametrize(
    ("case", "text", "where", "what"), BAD_FILES, ids=[b[0] for b in BAD_FILES]
)
def test_bad_file_exits_2_with_one_line(capsys, tmp_path, case, text, where, what):
    f = write(tmp_path, "ref.csv", text)
    args = ["trajectory", str(f)]
    if case not in ("no speed", "time not increasing", "negative speed"):
        args += ["--speed", "0.8"]
    code, _, err = run(capsys, *args)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(f) in lines[0] and where in lines[0] and what in lines[0], lines[0]


def test_missing_file_and_folder(capsys, tmp_path):
    for target, what in ((tmp_path / "nope.csv", "no such file"), (tmp_path, "folder")):
        code, _, err = run(capsys, "trajectory", str(target), "--speed", "1")
        assert code == 2 and what in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "argv",
    [["nosuchcommand"], ["trajectory"], ["trajectory", "f.csv", "--speed", "-1"],
     ["trajectory", "--scenario", "nope"], ["trajectory", "f.csv", "--laps", "0"]],
)
def test_bad_options_exit_2(capsys, argv):
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert "error:" in err.strip().splitlines()[-1]


def test_console_script_gives_no_traceback(tmp_path):
    """The installed `testbed` command: exit 2, one line on stderr, no traceback."""
    exe = shutil.which("testbed") or None
    cmd = [exe] if exe else [sys.executable, "-m", "testbed.cli"]
    f = write(tmp_path, "bad.csv", "x_m,y_m\n1,2\n")
    r = subprocess.run([*cmd, "trajectory", str(f), "--speed", "1"], capture_output=True,
                       text=True, timeout=HANG_GUARD_S)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


# ------------------------------------------------------------------------------ openloop
def _inputs(tmp_path: Path, text: str | None = None) -> Path:
    if text is None:
        t = np.arange(0, 2.0, 0.1)
        text = "t_s,a_mps2,w_delta_radps\n" + "".join(
            f"{x:.1f},0.3,{0.4 * np.sin(x):.4f}\n" for x in t
        )
    return write(tmp_path, "inputs.csv", text)


def test_openloop_writes_the_contract_columns(capsys, tmp_path):
    out = tmp_path / "states.csv"
    code, _, err = run(capsys, "openloop", "--inputs", str(_inputs(tmp_path)), "--out", str(out),
                       "--speed", "0.8", "--plant", "ideal")
    assert code == 0, err
    lines = out.read_text().strip().splitlines()
    assert lines[0] == "t_s,x_m,y_m,psi_rad,v_mps,delta_rad,yaw_rate_radps,v_y_mps"
    assert len(lines) == 1 + 21  # t = 0 and 20 periods (last command at 1.9 s held 0.1 s)
    first = [float(c) for c in lines[1].split(",")]
    assert first[0] == 0.0 and first[4] == pytest.approx(0.8, abs=1e-6)
    assert float(lines[-1].split(",")[0]) == pytest.approx(2.0)
    # the existing file is not replaced without --overwrite
    code, _, err = run(capsys, "openloop", "--inputs", str(_inputs(tmp_path)), "--out", str(out))
    assert code == 2 and "--overwrite" in err


@pytest.mark.parametrize(
    ("text", "what"),
    [
        ("t_s,a_mps2\n0,1\n", "missing column w_delta_radps"),
        ("t_s,a_mps2,w_delta_radps\n0.5,0,0\n1,0,0\n", "first t_s must be 0"),
        ("t_s,a_mps2,w_delta_radps\n0,0,0\n0.2,0,0\n0.1,0,0\n", "does not increase"),
        ("t_s,a_mps2,w_delta_radps\n0,0,0\n0.1,x,0\n", "not a number"),
    ],
)
def test_openloop_bad_inputs(capsys, tmp_path, text, what):
    f = _inputs(tmp_path, text)
    code, _, err = run(capsys, "openloop", "--inputs", str(f), "--out", str(tmp_path / "o.csv"))
    assert code == 2 and what in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o.csv").exists()


# --------------------------------------------------------------------------- the console
def test_bare_testbed_prints_the_help(capsys):
    code, out, _ = run(capsys)
    assert code == 0 and out.startswith("usage: testbed") and "run" in out and "replay" in out


def test_version(capsys):
    from importlib.metadata import version

    code, out, _ = run(capsys, "--version")
    assert code == 0 and out.strip() == f"testbed {version('lpv-mpc-testbed')}"


HEAVY = ("scipy", "mujoco", "casadi", "matplotlib", "cvxpy", "osqp", "daqp", "clarabel",
         "meshcat", "zmq", "tqdm")


def test_help_imports_no_numerics():
    """`testbed --help` took 1.3 s of imports (scipy through the scenarios, the solvers through
    the controllers): the parser now needs none of them. Checked by what is imported, not by
    how long it takes."""
    probe = ("import sys\nfrom testbed.cli.commands import build_parser\n"
             "try:\n    build_parser().parse_args(['run', '--help'])\nexcept SystemExit:\n"
             "    pass\n"
             f"print(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})))")
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         timeout=HANG_GUARD_S, check=True)
    assert res.stdout.strip().splitlines()[-1] == "[]", res.stdout


def test_the_file_options_defaults_are_the_parsers():
    """testbed.references.options.FILE_OPTIONS (the Experiment's defaults too) are the defaults
    every command that reads a reference file gives its options."""
    from testbed.cli.commands import build_parser
    from testbed.references.options import FILE_OPTIONS

    parser = build_parser()
    for argv in (["run"], ["trajectory", "x.csv"], ["certify"]):
        got = vars(parser.parse_args(argv))
        assert {k: got[k] for k in FILE_OPTIONS} == FILE_OPTIONS, argv
