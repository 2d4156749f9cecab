"""A result folder claimed by one run, before the run starts.

Runs may go on in parallel (a campaign starts many at once), so the folder is claimed
atomically, and checked to be writable, before anything is built:

- no ``--out``: ``results/<name>-<UTC time>``, made with ``mkdir`` that fails if the folder
  exists, trying ``-2``, ``-3``... until one is free: two runs in the same second get two
  folders;
- ``--out DIR``: made if missing; then a lock file whose ``flock`` the run holds for its life
  (another run gets "in use"; a killed owner's lock is let go by the kernel, so there is no
  take-over to race; POSIX only: without ``fcntl`` the folder is not guarded); then the
  folder must hold nothing but the lock, or, with ``--overwrite``, be a result folder, whose
  previous run's files are removed (the folder then holds the new run only).

Every failure (a read-only parent, a path under a regular file, a name too long, ``/proc``) is
an :class:`~testbed.output.csvio.InputError` naming ``--out``: exit 2 before any work.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import re
import shutil
import stat
from pathlib import Path

from testbed.output.atomic import describe
from testbed.output.csvio import InputError

LOCK_NAME = ".testbed-run.lock"
PROBE_NAME = ".testbed-probe"
MAX_STEM = 80  # characters of a trajectory's name kept in a default folder name
# What a run writes (docs/contract.md, "Result folder"): all that --overwrite removes.
RUN_FILES = ("summary.json", "reference.csv", "replay.html")
RUN_DIRS = ("figures", "screenshots")


# A controller's name in a result folder names its CSV: letters, digits, '_', '+' and '-'
# only, so that it can never leave the folder (no '/', no '..').
# A built-in name, an entry point's, or a plug-in's import path (module:callable): no path
# separator, and not starting with a dot, so that <name>.csv stays in the folder.
CONTROLLER_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_+.:-]{0,127}$")


def controller_csv(folder: Path, name: object, where: Path) -> Path:
    """``folder/<name>.csv`` for a controller named in ``where`` (a summary.json); an
    InputError if the name could reach outside the folder."""
    if not isinstance(name, str) or not CONTROLLER_NAME.match(name):
        raise InputError(f"{where}: {name!r} is not a controller name (letters, digits, _+-.:)")
    path = folder / f"{name}.csv"
    if path.resolve().parent != folder.resolve():
        raise InputError(f"{where}: {name!r}'s log is outside the result folder")
    return path


def in_use(folder: Path) -> str:
    """The process id of the run that holds ``folder`` ("unknown" if its lock says none), or
    "" if none does: the lock file's ``flock`` is held for exactly the holder's life."""
    lock = Path(folder) / LOCK_NAME
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return ""
    try:
        if _try_flock(fd):
            return ""  # nobody holds it (a file left by a killed run)
        return _pid_in(fd)
    finally:
        os.close(fd)  # closing releases a lock this probe took


def _try_flock(fd: int) -> bool:
    """Take the exclusive lock on ``fd`` without waiting; False if another process holds it."""
    try:
        import fcntl
    except ImportError:  # no flock (Windows): no lock at all, the folder is not guarded
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def _pid_in(fd: int) -> str:
    try:
        return os.pread(fd, 64, 0).decode(errors="replace").split()[0]
    except (OSError, IndexError):
        return "unknown"


class _HeldLock:
    """A lock file whose ``flock`` this process holds (its descriptor open) until released."""

    def __init__(self, path: Path, fd: int) -> None:
        self.path, self.fd = path, fd

    def release(self) -> None:
        # Unlinked before it is let go: a process that opened this file meanwhile finds,
        # once it has the lock, that the path no longer names it, and starts again.
        with contextlib.suppress(OSError):
            self.path.unlink()
        with contextlib.suppress(OSError):
            os.close(self.fd)


class OutputFolder:
    """A claimed result folder; ``release()`` (or leaving a ``with`` block) frees it. A folder
    the claim made (``made``) that is still empty then is removed: a run stopped before it
    wrote anything (a Ctrl-C while loading, a reference refused late) leaves no trace."""

    def __init__(self, path: Path, lock: _HeldLock | None, made: bool = False) -> None:
        self.path = path
        self._lock = lock
        self.made = made

    def release(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None
            if self.made:
                with contextlib.suppress(OSError):  # not empty (or gone): it stays
                    self.path.rmdir()

    def __enter__(self) -> OutputFolder:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _kind(path: Path, what: str) -> str:
    """"missing", "dir" or "file" (anything else that exists); an InputError for a path that
    cannot even be looked at (a name too long, a component that is a file...)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return "missing"
    except NotADirectoryError:
        raise InputError(f"{what} {path}: a part of the path is a file, not a folder") from None
    except OSError as exc:
        raise InputError(f"{what} {path}: cannot be used ({describe(exc)})") from None
    return "dir" if stat.S_ISDIR(st.st_mode) else "file"


def _mkdir(path: Path, what: str, exist_ok: bool) -> bool:
    """Make ``path`` (and its parents); False if it already existed."""
    try:
        path.mkdir(parents=True, exist_ok=False)
        return True
    except FileExistsError:
        if not exist_ok:
            return False
        if not path.is_dir():
            raise InputError(f"{what} {path}: exists and is not a folder") from None
        return False
    except OSError as exc:
        raise InputError(f"{what} {path}: cannot create the folder ({describe(exc)})") from None


def _probe(path: Path, what: str) -> None:
    """Write and remove a small file: a read-only or full folder is found now, not after the
    run."""
    probe = path / PROBE_NAME
    try:
        with open(probe, "w") as f:
            f.write("x" * 4096)
        probe.unlink()
    except OSError as exc:
        with contextlib.suppress(OSError):
            probe.unlink()
        raise InputError(f"{what} {path}: cannot write there ({describe(exc)})") from None


def _lock(path: Path, what: str, name: str = LOCK_NAME, owner: str = "run") -> _HeldLock:
    """Own ``path`` for this process's life: an exclusive ``flock`` on ``path/name``, held
    while the file at that path is the one locked. A dead owner's lock is gone with it (the
    kernel lets it go), so there is no take-over to race: before issue 33 two processes that
    found the same stale lock could both own the folder (2 of 40 trials with 3 processes)."""
    lock = path / name
    for _ in range(100):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_RDWR, 0o644)
        except OSError as exc:
            raise InputError(f"{what} {path}: cannot write there ({describe(exc)})") from None
        if not _try_flock(fd):
            pid = _pid_in(fd)
            os.close(fd)
            raise InputError(f"{what} {path}: in use by another {owner} (process {pid})")
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # its owner released it (unlinked) while this one waited: again
            os.close(fd)
            continue
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return _HeldLock(lock, fd)
    raise InputError(f"{what} {path}: in use by another {owner}")


def _clear_previous_run(path: Path, what: str) -> None:
    """Remove what an earlier run wrote; refuse a folder that is not a result folder."""
    if not (path / "summary.json").is_file():
        raise InputError(f"{what} {path}: not empty and not a result folder (no summary.json); "
                         "refusing to overwrite it")
    for entry in path.iterdir():
        name = entry.name
        try:
            if name == LOCK_NAME:
                continue
            if entry.is_dir() and name in RUN_DIRS:
                shutil.rmtree(entry)
            elif entry.is_file() and (name in RUN_FILES or name.endswith(".csv")
                                      or (name.startswith(".") and name.endswith(".tmp"))):
                entry.unlink()
        except OSError as exc:
            raise InputError(f"{what} {path}: cannot remove the previous run's {name} "
                             f"({describe(exc)})") from None


def check_output_file(path: Path, option: str, overwrite: bool,
                      suffixes: tuple[str, ...] = ()) -> Path:
    """An output file a command will write (``--plot``, ``--json``, ``--html``...), checked
    before the command does its work: not a folder, not an existing file unless
    ``overwrite``, the right suffix, and a folder that exists and takes a file. An InputError
    naming ``option`` otherwise."""
    path = Path(path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise InputError(f"{option} {path}: the file name must end in "
                         f"{' or '.join(suffixes)}")
    kind = _kind(path, option)
    if kind == "dir":
        raise InputError(f"{option} {path}: is a folder; give a file name")
    if kind == "file" and not overwrite:
        raise InputError(f"{option} {path}: exists; pass --overwrite to replace it")
    parent = path.parent if str(path.parent) else Path(".")
    if _kind(parent, option) != "dir":
        raise InputError(f"{option} {path}: the folder {parent} does not exist")
    probe = parent / f".{path.name}.{os.getpid()}.probe"
    try:
        with open(probe, "w") as f:
            f.write("x")
    except OSError as exc:
        raise InputError(f"{option} {path}: cannot write there ({describe(exc)})") from None
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()
    return path


SWEEP_LOCK = ".testbed-sweep.lock"
SWEEP_FILES = ("campaign.toml", "cells.json", "results.csv", "report.md", "sessions.json")
SWEEP_RECORDS = "runs"  # a campaign's records, one per cell (testbed.sweep.engine)
SWEEP_DIRS = (SWEEP_RECORDS, "figures")


def claim_sweep(out: Path, overwrite: bool) -> OutputFolder:
    """Claim a campaign's folder: made if missing, locked (one sweep at a time), probed. An
    existing folder must be empty or a campaign's (whose records a resumed sweep keeps);
    ``overwrite`` removes a campaign's files first."""
    what = "--out"
    _kind(out, what)
    _mkdir(out, what, exist_ok=True)
    lock = _lock(out, what, SWEEP_LOCK, "sweep")
    folder = OutputFolder(out, lock)
    try:
        _probe(out, what)
        others = [p.name for p in out.iterdir() if p.name != SWEEP_LOCK]
        if others and not (out / "campaign.toml").is_file():
            raise InputError(f"{what} {out}: is not empty and not a campaign's folder")
        if overwrite and others:
            for name in SWEEP_FILES:
                with contextlib.suppress(FileNotFoundError):
                    (out / name).unlink()
            for name in SWEEP_DIRS:
                shutil.rmtree(out / name, ignore_errors=True)
    except BaseException:
        folder.release()
        raise
    return folder


def _default_name(stem: str) -> str:
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", stem).strip("._") or "run"
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
    return f"{stem[:MAX_STEM]}-{stamp}"


def claim(out: Path | None, stem: str, overwrite: bool, base: Path = Path("results"),
          what: str = "--out") -> OutputFolder:
    """Claim a result folder for one run (module docstring)."""
    if out is None:
        _mkdir(base, what, exist_ok=True)
        name = _default_name(stem)
        for k in range(1, 10_000):
            path = base / (name if k == 1 else f"{name}-{k}")
            if _mkdir(path, what, exist_ok=False):
                lock = _lock(path, what)
                _probe(path, what)
                return OutputFolder(path, lock, made=True)
        raise InputError(f"{what}: no free folder name under {base}")
    path = Path(out)
    if _kind(path, what) == "file":
        raise InputError(f"{what} {path}: exists and is not a folder")
    made = _mkdir(path, what, exist_ok=True)
    lock = _lock(path, what)
    try:
        others = [e for e in path.iterdir() if e.name != LOCK_NAME]
        if others:
            if not overwrite:
                raise InputError(f"{what} {path}: folder is not empty; pass --overwrite to "
                                 "replace the run in it")
            _clear_previous_run(path, what)
        _probe(path, what)
    except BaseException:
        OutputFolder(path, lock, made=made).release()
        raise
    return OutputFolder(path, lock, made=made)


__all__ = ["CONTROLLER_NAME", "LOCK_NAME", "OutputFolder", "check_output_file", "claim",
           "controller_csv", "in_use"]
