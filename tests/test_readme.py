"""The README's examples run as printed, and its Quickstart is what CI runs.

Each line of the README's "Commands" block runs in a fresh folder that sees the repository's
`examples/` and `testbed/` (the paths the examples name), as a new user would run it from the
repository root. A command that serves (`testbed replay DIR`) is stopped with Ctrl-C once it
prints its URL.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import HANG_GUARD_S

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def _block_after(heading: str) -> str:
    m = re.search(rf"^#+ {heading}\s*$", README, re.M)
    assert m, f"README has no '{heading}' section"
    return re.findall(r"```[a-z]*\n(.*?)```", README[m.end():], re.S)[0]


def _commands(block: str) -> list[str]:
    """The block's commands: continuation lines joined, comments dropped."""
    text = re.sub(r"\\\n\s*", " ", block)
    out = []
    for line in text.splitlines():
        line = line.split(" #", 1)[0].strip()
        if line and not line.startswith("#"):
            out.append(line)
    return out


EXAMPLES = _commands(_block_after("Commands"))


def test_quickstart_is_two_commands_in_a_virtual_environment():
    cmds = _commands(_block_after("Quickstart"))
    assert len(cmds) == 2  # .ci/run reads the second one
    for c in cmds:
        # A stock Debian or Ubuntu refuses a system-wide pip (externally-managed-environment).
        assert c.startswith("python3 -m venv .venv && . .venv/bin/activate && pip install"), c
    assert cmds[0].endswith("&& testbed build-kernels && testbed run")
    assert cmds[1].endswith("&& pytest")


def test_the_pinned_set_is_the_quickstart_test_command_with_its_constraints():
    """CI (.ci/run) runs both; they differ only in the virtual environment and the pins."""
    test = _commands(_block_after("Quickstart"))[1]
    pinned = _commands(_block_after("The pinned set"))
    assert pinned == [test.replace(".venv", ".venv-pinned").replace(
        'pip install -e ".[dev]"', 'pip install -e ".[dev]" -c constraints.txt')]
    assert (REPO / "constraints.txt").is_file()


def test_examples_name_only_shipped_files():
    for cmd in EXAMPLES:
        for word in shlex.split(cmd):
            if word.startswith(("examples/", "testbed/")):
                assert (REPO / word).is_file(), f"{cmd}: {word} is not in the repository"


def _executable() -> list[str]:
    found = shutil.which("testbed")
    return [found] if found else [sys.executable, "-m", "testbed.cli"]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A folder that looks like the repository root to the examples, and keeps what they
    write out of the checkout."""
    d = tmp_path_factory.mktemp("readme")
    for name in ("examples", "testbed"):
        (d / name).symlink_to(REPO / name)
    return d


@pytest.mark.parametrize("cmd", EXAMPLES)
def test_example_runs_as_printed(cmd, workdir, tmp_path_factory):
    argv = shlex.split(cmd)
    assert argv[0] == "testbed", cmd
    env = {**os.environ, "LPV_TESTBED_CACHE": str(tmp_path_factory.mktemp("cache"))}
    exe = _executable() + argv[1:]
    if argv[1] == "replay" and "--html" not in argv:
        proc = subprocess.Popen(exe, cwd=workdir, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            line = proc.stdout.readline()
            assert "http://127.0.0.1:" in line, line + proc.stderr.read()
        finally:
            proc.send_signal(signal.SIGINT)
            code = proc.wait(timeout=HANG_GUARD_S)
        assert code == 0
        return
    res = subprocess.run(exe, cwd=workdir, env=env, capture_output=True, text=True,
                         timeout=HANG_GUARD_S, check=False)
    said = f"{cmd}\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}"
    if "measured" in _option(argv, "--latency"):
        _check_measured_latency_run(res.returncode, workdir / _option(argv, "--out"), said)
        return
    assert res.returncode == 0, said


def _option(argv: list[str], name: str) -> str:
    return argv[argv.index(name) + 1] if name in argv else ""


def _check_measured_latency_run(code: int, out: Path, said: str) -> None:
    """With ``--latency measured`` each controller's own step time delays its commands, so
    whether a slow one keeps the track depends on the machine's speed and load (a busy
    machine loses the NMPC: issue 26). What does not depend on it is checked: the run ends as a
    finished run (0, or 1 when a controller is lost or failed), every controller ends in one
    of the statuses of a finished run, and the folder holds its summary, one CSV per
    controller, the figures and the replay."""
    import json

    from testbed.runner import RunStatus

    assert code in (0, 1), said
    summary = json.loads((out / "summary.json").read_text())
    assert summary["latency"] == "measured"
    finished = {RunStatus.COMPLETED, RunStatus.LOST, RunStatus.FAILED}
    for name, c in summary["controllers"].items():
        assert c["status"] in finished, f"{name}: {c['status']}\n{said}"
        assert (out / f"{name}.csv").is_file(), said
    assert (code == 0) == all(c["status"] == RunStatus.COMPLETED
                              for c in summary["controllers"].values()), said
    assert (out / "replay.html").is_file() and list(out.glob("figures/*.png")), said


def test_bring_your_own_controller_runs_as_printed(tmp_path):
    """The README's "Bring your own controller" block, line by line in bash, in a folder that
    holds a copy of examples/ (what it writes stays out of the checkout)."""
    shutil.copytree(REPO / "examples", tmp_path / "examples",
                    ignore=shutil.ignore_patterns("__pycache__", "results"))
    env = {**os.environ, "LPV_TESTBED_CACHE": str(tmp_path / "cache")}
    exe = os.path.dirname(_executable()[0]) if shutil.which("testbed") else None
    if exe:
        env["PATH"] = exe + os.pathsep + env["PATH"]
    cmds = _commands(_block_after("Bring your own controller"))
    assert len(cmds) == 2 and all("testbed run" in c for c in cmds)
    for cmd in cmds:
        res = subprocess.run(["bash", "-c", cmd], cwd=tmp_path, env=env, capture_output=True,
                             text=True, timeout=HANG_GUARD_S, check=False)
        assert res.returncode == 0, f"{cmd}\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}"
        assert "completed" in res.stdout
    made = list((tmp_path / "examples" / "controller_plugin" / "results").glob("*/summary.json"))
    assert len(made) == 1 and "sav_plugin_example.controller:make" in made[0].read_text()
