"""The code a campaign's record was made by: a hash of the installed project's own files.

A record is a result only for the code that made it. The package version ("0.1.0") does not
change with an edit, so a record carries :func:`code_identity`: the SHA-256 of every source and
data file of the project's packages (``mpc``, ``testbed`` and the MJCF, by their path inside the
package and their bytes; caches and compiled kernels left out, since they are made from these),
with the version and, where the project runs from a git checkout, its commit for people to read.
A resumed campaign compares each record's ``code.source`` with its own: a different one is
stale (testbed.sweep.engine).
"""

from __future__ import annotations

import functools
import hashlib
import subprocess
from pathlib import Path

# What makes a result: code, the model, the shipped data and certificates.
_SUFFIXES = {".py", ".xml", ".csv", ".json", ".toml", ".md", ".txt"}
_SKIP_DIRS = {"__pycache__"}


def _package_roots() -> list[Path]:
    import mpc
    import testbed

    return [Path(mpc.__file__).parent, Path(testbed.__file__).parent]


def _files(root: Path) -> list[Path]:
    out = []
    for p in root.rglob("*"):
        if p.suffix in _SUFFIXES and p.is_file() and not _SKIP_DIRS & set(p.parts):
            out.append(p)
    return sorted(out)


def source_hash(roots: list[Path] | None = None) -> str:
    """SHA-256 (hex) over the (path, bytes) of every file of the packages (module docstring).
    The MJCF is found where it is installed (``testbed/mjcf``) or, in a checkout, in the
    top-level ``mjcf/`` beside the packages."""
    roots = roots if roots is not None else _package_roots()
    h = hashlib.sha256()
    for root in roots:
        for p in _files(root):
            h.update(f"{root.name}/{p.relative_to(root).as_posix()}\0".encode())
            h.update(hashlib.sha256(p.read_bytes()).digest())
    if roots and roots[-1].name == "testbed" and not (roots[-1] / "mjcf").is_dir():
        mjcf = roots[-1].parent / "mjcf"  # a checkout run in place
        for p in _files(mjcf) if mjcf.is_dir() else []:
            h.update(f"mjcf/{p.relative_to(mjcf).as_posix()}\0".encode())
            h.update(hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


def _git_commit(root: Path) -> str:
    """The checkout's commit (``+dirty`` with uncommitted changes), or "" outside git."""
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        if rev.returncode != 0:
            return ""
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--", "."],
                               capture_output=True, text=True, timeout=5)
        return rev.stdout.strip()[:12] + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return ""


@functools.lru_cache(maxsize=1)
def code_identity() -> dict[str, str]:
    """``{"source": sha256, "version": ..., "commit": ...}`` of the code running here, computed
    once per process (about 20 ms). ``source`` decides; the others are for people."""
    from testbed import version

    roots = _package_roots()
    return {"source": source_hash(roots), "version": version(),
            "commit": _git_commit(roots[-1].parent)}


__all__ = ["code_identity", "source_hash"]
