"""Every script answers --help without doing anything, and writes tracked files only when told.

A script run with --help used to start its job: `make_baselines.py --help` overwrote the
baselines and `paper_figures.py --help` made a folder named `--help/`.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import HANG_GUARD_S

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p.name for p in (REPO / "scripts").glob("*.py"))
# Scripts that write tracked figures take --out DIR or --write, and refuse to guess.
WRITERS = ("paper_figures.py", "plot_scenarios.py", "validate_plant.py")
SKIP_DIRS = {".git", "__pycache__", ".pytest_cache", ".ruff_cache", ".hypothesis", ".venv",
             "results", "build", "dist"}


def _snapshot() -> dict[str, tuple[int, int]]:
    """Size and modification time of every file of the checkout (outside caches)."""
    out = {}
    for p in REPO.rglob("*"):
        rel = p.relative_to(REPO)
        if any(part in SKIP_DIRS or part.endswith(".egg-info") for part in rel.parts):
            continue
        if p.is_file():
            st = p.stat()
            out[str(rel)] = (st.st_size, st.st_mtime_ns)
    return out


def _script(name: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "scripts" / name), *args], cwd=cwd,
                          capture_output=True, text=True, timeout=HANG_GUARD_S, check=False)


def test_there_are_scripts():
    assert len(SCRIPTS) >= 10 and set(WRITERS) <= set(SCRIPTS)


@pytest.mark.parametrize("name", SCRIPTS)
def test_help_does_nothing(name, tmp_path):
    before = _snapshot()
    res = _script(name, "--help", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("usage:"), res.stdout[:200]
    assert list(tmp_path.iterdir()) == [], "--help created files in the working folder"
    assert _snapshot() == before, "--help changed files of the checkout"


@pytest.mark.parametrize("name", WRITERS)
def test_writers_need_out_or_write(name, tmp_path):
    before = _snapshot()
    res = _script(name, cwd=tmp_path)
    assert res.returncode == 2 and "--out" in res.stderr and "--write" in res.stderr
    assert list(tmp_path.iterdir()) == [] and _snapshot() == before
