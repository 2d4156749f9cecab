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
    failed = path.with_suffix(".failed")
    if failed.exists():  # this very build failed before: not tried again at every run
        raise KernelError(f"{failed.read_text().strip()} (delete {failed} to try again)")
    if not path.exists():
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
    try:
        want = checksum_path(path).read_text().strip()
        got = hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as exc:
        return None, f"its checksum cannot be read ({exc.strerror})"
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
    """:func:`build_module`, a failure recorded beside ``path`` (not retried at every run)."""
    try:
        build_module(lib, path)
    except KernelError as exc:
        try:
            path.with_suffix(".failed").write_text(str(exc) + "\n")
        except OSError:
            pass
        raise


def build_module(lib: KernelLibrary, path: Path) -> None:
    """Build the extension module into ``path`` in a subprocess (numba and the C compiler
    stay out of this process), one process at a time per folder."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise KernelError(f"{path.parent}: cannot be created ({exc.strerror})") from None
    with _lock(path.with_suffix(".lock")):
        if path.exists():  # another process built it meanwhile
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
        out, err = _wait_saying(proc, f"compiling the {lib.name} kernels", t0)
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
    """An exclusive lock on a file (POSIX ``flock``; elsewhere none, the rename is atomic)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fh = None

    def __enter__(self):
        try:
            import fcntl
        except ImportError:
            return self
        self.fh = open(self.path, "w")
        fcntl.flock(self.fh, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc) -> None:
        if self.fh is not None:
            self.fh.close()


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


__all__ = ["DIR_ENV", "KEEP_BUILDS", "MODES", "MODE_ENV", "NativeKernelsWarning", "bind",
           "build_all", "build_module", "install", "kernel_dir", "key", "mode", "module_path",
           "prune"]
