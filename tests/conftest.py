"""Shared test helpers."""

from __future__ import annotations

import os
import sys
import textwrap
from pathlib import Path

import pytest

# The compiled kernels check every call's arguments against their declared signatures in the
# tests (testbed/kernels/loader.py: the extension module's own wrappers do not), unless told
# otherwise.
os.environ.setdefault("LPV_TESTBED_KERNELS", "checked")

from testbed.cli.commands import main

# A subprocess that has not ended by then has hung: a guard against a test that never returns,
# far above any run's time on a loaded machine, never a measure of speed.
HANG_GUARD_S = 900


def run_folder(tmp_path_factory, *argv: str):
    """A result folder of `testbed run ARGV --out DIR` (with a fresh terminal cache); the run
    must exit 0."""
    out = tmp_path_factory.mktemp("run") / "out"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LPV_TESTBED_CACHE", str(tmp_path_factory.mktemp("cache")))
        code = main(["run", *argv, "--out", str(out)])
    assert code == 0
    return out


@pytest.fixture
def plugin_module(tmp_path, monkeypatch):
    """A writer of plug-in modules: ``plugin_module(name, text)`` puts ``name.py`` in
    ``tmp_path``, importable (and not yet imported), and returns ``tmp_path``. The terminal
    cache is the test's own; every module written and the factory cache are forgotten after."""
    from testbed import controllers

    written: list[str] = []
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    controllers._resolved.clear()

    def write(name: str, text: str) -> Path:
        (tmp_path / f"{name}.py").write_text(textwrap.dedent(text))
        sys.modules.pop(name, None)
        written.append(name)
        return tmp_path

    yield write
    controllers._resolved.clear()
    for name in written:
        sys.modules.pop(name, None)


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    """Run the `testbed` command line in-process: (exit code, stdout, stderr)."""
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse errors
        code = int(exc.code)
    out, err = capsys.readouterr()
    return code, out, err


# Hypothesis times each example against a deadline by default: on a busy machine that fails
# tests for being slow. The suite's profile turns it off (tests/test_hygiene.py checks).
from hypothesis import settings as _settings  # noqa: E402

_settings.register_profile("suite", deadline=None)
_settings.load_profile("suite")
