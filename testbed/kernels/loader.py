"""The compiled kernels' loader: binds each :class:`mpc.kernels.KernelLibrary` to machine
code, building it first where it is missing (:mod:`testbed.kernels.build`, in a subprocess).
Importing :mod:`testbed` installs :func:`bind` as mpc's binder, and ``testbed build-kernels``
calls it up front, so that the compilation is a step of its own, said while it runs.

How a kernel runs is the ``LPV_TESTBED_KERNELS`` environment variable's choice:

==========  ==================================================================================
native      (the default) a CPython extension module compiled ahead of time by numba's
            ``pycc`` from these very functions, once per source, numpy, Python and CPU, and
            kept in ``$LPV_TESTBED_KERNEL_DIR`` (default ``~/.cache/lpv-testbed/kernels``).
            Importing it takes a millisecond and does not import numba, whose import and
            first cache load cost about half a second of every command's start-up
            (issue 18). The first use builds it, in a subprocess (about 15 s; said on
            stderr, with the time so far every 15 s and the real time at the end); should
            that fail (no C compiler, numba without pycc), the kernels run ``jit`` instead
            and a :class:`NativeKernelsWarning` says why.
jit         numba's just-in-time dispatchers with ``cache=True``, compiled for the declared
            signature only (as strict as the extension module).
checked     ``native`` with every call's arguments checked against the declared signature
            (dtype, dimensions, C order): the extension's wrappers convert without checking,
            so an argument of the wrong type would be read as raw memory. The test suite runs
            in this mode (tests/conftest.py); it costs a few microseconds a call.
==========  ==================================================================================

Either way the machine code comes from the same numba compiler on the same functions, and
tests/test_native.py holds the two to the same bits.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.machinery
import importlib.util
import os
import signal
import stat
import subprocess
import sys
import time
import warnings
from pathlib import Path

from mpc import kernels as _decl
from mpc.kernels import KernelError, KernelLibrary, _checked, _internal, checksum_path

MODE_ENV = "LPV_TESTBED_KERNELS"
DIR_ENV = "LPV_TESTBED_KERNEL_DIR"
MODES = ("native", "jit", "checked")
KEEP_BUILDS = 4  # extension modules kept per library in the kernel folder
MAX_MODULE_BYTES = 256 * 2**20  # a built module is about 1.2 MB; one past this is not ours
MAX_NOTE_BYTES = 64 * 2**10  # a checksum, a failure note or a lock's holder


class Refused(KernelError):
    """A kernel file or folder the loader will not use or write (its kind, owner or mode):
    not a property of the build, so not remembered as its failure."""


class BuildKilled(KernelError):
    """The build's subprocess was killed from outside (the OOM killer, a CI's time limit):
    not a property of the build, so not remembered as its failure."""


class NativeKernelsWarning(UserWarning):
    """The ahead-of-time kernels could not be built or loaded; numba's JIT runs them."""


def mode() -> str:
    """The kernels' mode from ``$LPV_TESTBED_KERNELS`` (module docstring)."""
    m = os.environ.get(MODE_ENV, "native") or "native"
    if m not in MODES:
        raise KernelError(f"${MODE_ENV}={m!r}: choose one of {', '.join(MODES)}")
    return m


def kernel_dir() -> Path:
    """Where the extension modules are kept: ``$LPV_TESTBED_KERNEL_DIR`` or the user's cache."""
    env = os.environ.get(DIR_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "lpv-testbed" / "kernels"


def _cpu_tag() -> str:
    """What the host-tuned machine code depends on: the CPU's feature flags where Linux says
    them (a cache shared between machines must not run one CPU's code on another)."""
    import platform

    tag = platform.machine() + platform.processor()
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith(("flags", "Features")):
                    tag += line
                    break
    except OSError:
        pass
    return tag


# -- the folder and its files, trusted or refused (docs/native.md, "Who may write it") ------

_KINDS = {stat.S_IFIFO: "a FIFO", stat.S_IFCHR: "a character device",
          stat.S_IFBLK: "a block device", stat.S_IFSOCK: "a socket", stat.S_IFDIR: "a folder"}


def trust_problem(path: Path, st: os.stat_result, uid: int | None = None) -> str | None:
    """Why ``path`` (its ``st``) must not be loaded from, or None. A module in the kernel
    folder runs in every testbed process: like ssh with its keys, the folder and its files
    must be the user's own (``uid``, default this process's) and writable by nobody else.
    The SHA-256 beside a module guards against torn files, not against tampering."""
    if uid is None:
        uid = os.getuid() if hasattr(os, "getuid") else st.st_uid
    if st.st_uid != uid:
        return (f"{path} is owned by uid {st.st_uid}, not by you (uid {uid}): its code would "
                f"run in every testbed process; use a folder of your own (${DIR_ENV})")
    others = [w for bit, w in ((stat.S_IWGRP, "its group"), (stat.S_IWOTH, "others"))
              if st.st_mode & bit]
    if others:
        return (f"{path} is writable by {' and '.join(others)} (mode "
                f"{stat.S_IMODE(st.st_mode):o}): its code would run in every testbed "
                f"process; chmod go-w {path}, or use a folder of your own (${DIR_ENV})")
    return None


def _trusted_folder(folder: Path) -> None:
    """KernelError unless ``folder`` is a folder the user owns that nobody else can write."""
    try:
        st = folder.stat()
    except OSError as exc:
        raise Refused(f"{folder}: cannot be read ({exc.strerror})") from None
    if not stat.S_ISDIR(st.st_mode):
        raise Refused(f"{folder}: not a folder")
    problem = trust_problem(folder, st)
    if problem:
        raise Refused(problem)


def _open_regular(path: Path, flags: int, limit: int) -> int:
    """A descriptor of ``path`` opened with ``flags``, never blocking: KernelError unless it
    is a regular file the user owns, writable by nobody else, of at most ``limit`` bytes (a
    FIFO would hang the run for ever, ``/dev/zero`` read until memory runs out)."""
    try:
        fd = os.open(path, flags | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0), 0o600)
    except OSError as exc:
        raise Refused(f"{path}: cannot be opened ({exc.strerror})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = _KINDS.get(stat.S_IFMT(st.st_mode), "not a regular file")
            raise Refused(f"{path} is {kind}, not a file: refused")
        problem = trust_problem(path, st)
        if problem:
            raise Refused(problem)
        if st.st_size > limit:
            raise Refused(f"{path}: {st.st_size} bytes, more than a kernel file has "
                              f"({limit}): refused")
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd


def read_file(path: Path, limit: int) -> bytes:
    """The bytes of ``path``, read as :func:`_open_regular` allows."""
    with os.fdopen(_open_regular(path, os.O_RDONLY, limit), "rb") as f:
        data = f.read(limit + 1)
    if len(data) > limit:  # it grew since it was looked at
        raise Refused(f"{path}: more than {limit} bytes: refused")
    return data


def write_note(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` (a failure note), as :func:`_open_regular` allows."""
    with os.fdopen(_open_regular(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, MAX_NOTE_BYTES),
                   "w") as f:
        f.write(text)


# -- what identifies one build -------------------------------------------------------

def key(lib: KernelLibrary) -> str:
    """Hash of the kernels' sources, this machinery's, numpy's version, Python's ABI and the
    CPU: a change to any of them makes a new extension module."""
    import numpy

    h = hashlib.sha256()
    files = [importlib.util.find_spec(m).origin for m in lib.modules]
    files += [__file__, str(Path(__file__).with_name("build.py")), _decl.__file__]
    for f in files:
        h.update(Path(f).read_bytes())
    h.update(numpy.__version__.encode())
    h.update(sys.version.encode())
    h.update(_cpu_tag().encode())
    return h.hexdigest()[:16]


def module_name(lib: KernelLibrary) -> str:
    return f"_{lib.name}_{key(lib)}"


def module_path(lib: KernelLibrary) -> Path:
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    return kernel_dir() / f"{module_name(lib)}{suffix}"


# -- loading -------------------------------------------------------------------------

def import_all(lib: KernelLibrary) -> None:
    for m in lib.modules:
        importlib.import_module(m)


def bind(lib: KernelLibrary) -> str:
    """Bind ``lib``'s kernels in the mode of ``$LPV_TESTBED_KERNELS`` (module docstring),
    building the extension module first if it is missing; the mode used."""
    import_all(lib)
    want = mode()
    if want == "jit":
        _bind_jit(lib)
        return lib.loaded_mode
    try:
        module = _native_module(lib)
    except KernelError as exc:
        lib.fallback_reason = str(exc)
        warnings.warn(f"testbed kernels ({lib.name}): {exc}; running them with numba's "
                      f"JIT instead (slower start-up)", NativeKernelsWarning, stacklevel=2)
        _bind_jit(lib)
        return lib.loaded_mode
    for k in lib.kernels:
        if k.signature is None:
            k._impl = _internal(k)
            continue
        f = getattr(module, k.exported_name)
        k._impl = _checked(k, f) if want == "checked" else f
    lib.loaded_mode = want
    return want


def _bind_jit(lib: KernelLibrary) -> None:
    from testbed.kernels.build import jit_dispatchers

    for k, d in zip(lib.kernels, jit_dispatchers(lib), strict=True):
        k._impl = d if k.signature is not None else _internal(k)
    lib.loaded_mode = "jit"


def _native_module(lib: KernelLibrary):
    path = module_path(lib)
    if path.parent.exists():
        _trusted_folder(path.parent)
    failed = path.with_suffix(".failed")
    if os.path.lexists(failed):  # this very build failed before: not tried again at every run
        note = read_file(failed, MAX_NOTE_BYTES).decode(errors="replace").strip()
        raise KernelError(f"{note} (delete {failed} to try again)")
    if not os.path.lexists(path):
        _build_recorded(lib, path)
    module, why = _import(lib, path)
    if module is None:
        # Unreadable or incomplete (a torn copy, a disk error): built again, once.
        print(f"testbed: the {lib.name} kernels at {path} cannot be loaded ({why}); "
              f"building them again", file=sys.stderr, flush=True)
        for p in (path, checksum_path(path)):
            try:
                p.unlink()
            except OSError:
                pass
        _build_recorded(lib, path)
        module, why = _import(lib, path)
        if module is None:
            raise KernelError(f"{path}: built, but cannot be loaded ({why})")
    lib.path = path
    return module


def _import(lib: KernelLibrary, path: Path):
    """(the extension module at ``path``, None), or (None, why it cannot be used). Its
    SHA-256 is checked against the one its build wrote first: loading a torn or altered
    file could crash the process (a cut ELF file is a SIGBUS, not an ImportError)."""
    # A FIFO, a device or a file someone else may write is refused, not rebuilt over.
    module_bytes = read_file(path, MAX_MODULE_BYTES)
    if not os.path.lexists(checksum_path(path)):
        return None, "its checksum cannot be read (No such file or directory)"
    want = read_file(checksum_path(path), MAX_NOTE_BYTES).decode(errors="replace").strip()
    got = hashlib.sha256(module_bytes).hexdigest()
    if got != want:
        return None, "its checksum does not match its build's"
    spec = importlib.util.spec_from_file_location(module_name(lib), path)
    try:
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except ImportError as exc:
        return None, str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    missing = [k.exported_name for k in lib.kernels
               if k.signature is not None and not hasattr(module, k.exported_name)]
    if missing:
        return None, f"it has no {', '.join(missing[:3])}"
    return module, None


def _build_recorded(lib: KernelLibrary, path: Path) -> None:
    """:func:`build_module`, a failure recorded beside ``path`` (not retried at every run);
    a build killed from outside is not recorded: the next run tries again."""
    try:
        build_module(lib, path)
    except (BuildKilled, Refused):
        raise
    except KernelError as exc:
        try:
            write_note(path.with_suffix(".failed"), str(exc) + "\n")
        except (OSError, KernelError):
            pass
        raise


def build_module(lib: KernelLibrary, path: Path) -> None:
    """Build the extension module into ``path`` in a subprocess (numba and the C compiler
    stay out of this process), one process at a time per folder."""
    try:
        # The user's alone (docs/native.md): the folder is checked before every load.
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError as exc:
        raise KernelError(f"{path.parent}: cannot be created ({exc.strerror})") from None
    _trusted_folder(path.parent)
    what = f"compiling the {lib.name} kernels"
    with _lock(path.with_suffix(".lock"), what):
        if os.path.lexists(path):  # another process built it meanwhile
            return
        print(f"testbed: compiling the {lib.name} kernels once into {path.parent} "
              f"(about 15 s on a quiet machine; once per source, numpy, Python and CPU)",
              file=sys.stderr, flush=True)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
        t0 = time.monotonic()
        proc = subprocess.Popen(
            [sys.executable, "-c", "import sys; from testbed.kernels.build import main; "
             "sys.exit(main(sys.argv[1:]))", lib.spec, str(path)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        out, err = _wait_saying(proc, what, t0)
        if proc.returncode < 0:  # a signal from outside: the OOM killer, a time limit
            try:
                name = f"{signal.Signals(-proc.returncode).name}"
            except ValueError:
                name = f"signal {-proc.returncode}"
            raise BuildKilled(f"the ahead-of-time build was killed by {name} after "
                              f"{time.monotonic() - t0:.0f} s (not remembered: the next run "
                              f"builds again)")
        if proc.returncode != 0 or not path.exists():
            lines = [ln for ln in (err or out).splitlines() if ln.strip()]
            raise KernelError("the ahead-of-time build failed: "
                              + (lines[-1] if lines else f"exit {proc.returncode}"))
        print(f"testbed: compiled the {lib.name} kernels in {time.monotonic() - t0:.0f} s",
              file=sys.stderr, flush=True)
        prune(lib, path)


def prune(lib: KernelLibrary, keep: Path, n: int = KEEP_BUILDS) -> None:
    """Delete this library's older builds beyond the ``n`` newest (each source edit makes
    one; another checkout's build is rebuilt if it was among them)."""
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    old = sorted((p for p in keep.parent.glob(f"_{lib.name}_*{suffix}") if p != keep),
                 key=lambda p: p.stat().st_mtime, reverse=True)[n - 1:]
    for p in old:
        for q in (p, p.with_suffix(".lock"), p.with_suffix(".failed"), checksum_path(p)):
            try:
                q.unlink()
            except OSError:
                pass


def _wait_saying(proc: subprocess.Popen, what: str, t0: float, every_s: float = 15.0
                 ) -> tuple[str, str]:
    """Wait for ``proc``, saying on stderr every ``every_s`` how long ``what`` has taken so
    far (a build on a busy machine can take minutes; silence looks like a hang); its stdout
    and stderr."""
    while True:
        try:
            return proc.communicate(timeout=every_s)  # retried: no output is lost
        except subprocess.TimeoutExpired:
            print(f"testbed: {what}: {time.monotonic() - t0:.0f} s so far", file=sys.stderr,
                  flush=True)


class _lock:
    """An exclusive lock on a file (POSIX ``flock``; elsewhere none, the rename is atomic),
    held while ``what`` is done. A process that has to wait says so once, with what the
    holder wrote in the file (its pid and what it does, since when)."""

    def __init__(self, path: Path, what: str = "building") -> None:
        self.path = path
        self.what = what
        self.fd: int | None = None

    def __enter__(self):
        try:
            import fcntl
        except ImportError:
            return self
        self.fd = _open_regular(self.path, os.O_RDWR | os.O_CREAT, MAX_NOTE_BYTES)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self.fd, MAX_NOTE_BYTES, 0).decode(errors="replace").strip()
            print(f"testbed: waiting for {holder or 'another process'} to finish (lock "
                  f"{self.path}); {self.what} after it", file=sys.stderr, flush=True)
            fcntl.flock(self.fd, fcntl.LOCK_EX)
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"process {os.getpid()}, {self.what} since "
                           f"{time.strftime('%H:%M:%S')}\n".encode(), 0)
        return self

    def __exit__(self, *exc) -> None:
        if self.fd is not None:
            try:
                os.ftruncate(self.fd, 0)  # nobody holds it now
            finally:
                os.close(self.fd)


def install() -> None:
    """Make :func:`bind` the binder of every kernel library (mpc.kernels.set_binder); a
    library that ran as plain Python before (mpc used before the testbed was imported) is
    bound again, compiled, at its next call."""
    _decl.set_binder(bind)
    for lib in _decl._LIBRARIES:
        if lib.loaded_mode == "python":
            lib.unbind()


def build_all(libraries: list[KernelLibrary]) -> list[tuple[str, str, str | None, float]]:
    """Bind each library now (building what is missing): (name, mode, file, seconds)."""
    import time as _time

    out = []
    for lib in libraries:
        t0 = _time.monotonic()
        m = lib.load()
        out.append((lib.name, m, str(lib.path) if lib.path else None, _time.monotonic() - t0))
    return out


__all__ = ["DIR_ENV", "KEEP_BUILDS", "MODES", "MODE_ENV", "BuildKilled", "NativeKernelsWarning",
           "Refused", "bind", "build_all", "build_module", "install", "kernel_dir", "key",
           "mode", "module_path", "prune", "read_file", "trust_problem", "write_note"]
