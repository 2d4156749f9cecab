"""The compiled kernels, loaded without numba at run time.

The project's hot loops (the LPV MPC's QP build and horizon, the QP backends' bookkeeping, the
compensator's prediction, the projection, the plant's tyres, low level and period loop) are
written as plain Python functions in numba's subset, each decorated with
:meth:`KernelLibrary.kernel` and its **explicit signature** (numba's syntax: ``f8`` float64,
``i8`` int64, ``u8`` uint64, ``b1`` bool, ``f8[::1]`` a C-contiguous 1-D float64 array,
``f8[:, ::1]`` 2-D, ...). A kernel without a signature is internal: it is compiled into the
kernels that call it and is not called from Python.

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
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path

from mpc.kernel_decl import (
    CallStub,
    Kernel,
    KernelError,
    _checked,
    _internal,
    call_void2,
    checksum_path,
    signature_args,
)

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


_LIBRARIES: list[KernelLibrary] = []
_LOAD_LOCK = threading.RLock()


class KernelLibrary:
    """The kernels of a set of modules, compiled together into one extension module."""

    def __init__(self, name: str, modules: tuple[str, ...], spec: str) -> None:
        self.name = name
        self.modules = modules
        self.spec = spec  # "module:attribute" naming this object, for the build subprocess
        self.kernels: list[Kernel] = []
        self.loaded_mode: str | None = None
        self.path: Path | None = None
        self.fallback_reason: str | None = None
        _LIBRARIES.append(self)

    def kernel(self, signature: str | None = None) -> Callable:
        """Decorator: ``@LIB.kernel("f8(f8[::1], i8)")``, or ``@LIB.kernel()`` for an internal
        kernel called only by other kernels."""

        def wrap(fn: Callable) -> Kernel:
            if signature is not None:
                signature_args(signature)  # a malformed one fails at import, not at build
            k = Kernel(self, fn, signature)
            self.kernels.append(k)
            return k

        return wrap

    # -- what identifies one build -------------------------------------------------------
    def key(self) -> str:
        """Hash of the kernels' sources, this machinery's, numpy's version, Python's ABI and the
        CPU: a change to any of them makes a new extension module."""
        import numpy

        h = hashlib.sha256()
        files = [importlib.util.find_spec(m).origin for m in self.modules]
        files += [__file__, *(str(Path(__file__).with_name(f)) for f in
                              ("native_build.py", "kernel_decl.py"))]
        for f in files:
            h.update(Path(f).read_bytes())
        h.update(numpy.__version__.encode())
        h.update(sys.version.encode())
        h.update(_cpu_tag().encode())
        return h.hexdigest()[:16]

    def module_name(self) -> str:
        return f"_{self.name}_{self.key()}"

    def module_path(self) -> Path:
        suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
        return kernel_dir() / f"{self.module_name()}{suffix}"

    # -- loading -------------------------------------------------------------------------
    def _import_all(self) -> None:
        for m in self.modules:
            importlib.import_module(m)

    def load(self) -> str:
        """Bind every kernel to its compiled code (the mode's; module docstring); the mode
        that is in use. Called by the first kernel call (each module's ``warm`` makes that
        happen when a controller or plant is built, so never inside a control loop)."""
        with _LOAD_LOCK:  # two threads' first calls: one loads, the other finds it loaded
            if self.loaded_mode is not None:
                return self.loaded_mode
            return self._load()

    def _load(self) -> str:
        self._import_all()
        want = mode()
        if want == "jit":
            self._bind_jit()
            return self.loaded_mode
        try:
            module = self._native_module()
        except KernelError as exc:
            self.fallback_reason = str(exc)
            warnings.warn(f"testbed kernels ({self.name}): {exc}; running them with numba's "
                          f"JIT instead (slower start-up)", NativeKernelsWarning, stacklevel=2)
            self._bind_jit()
            return self.loaded_mode
        for k in self.kernels:
            if k.signature is None:
                k._impl = _internal(k)
                continue
            f = getattr(module, k.exported_name)
            k._impl = _checked(k, f) if want == "checked" else f
        self.loaded_mode = want
        return want

    def _bind_jit(self) -> None:
        from mpc.native_build import jit_dispatchers

        for k, d in zip(self.kernels, jit_dispatchers(self), strict=True):
            k._impl = d if k.signature is not None else _internal(k)
        self.loaded_mode = "jit"

    def _native_module(self):
        path = self.module_path()
        failed = path.with_suffix(".failed")
        if failed.exists():  # this very build failed before: not tried again at every run
            raise KernelError(f"{failed.read_text().strip()} (delete {failed} to try again)")
        if not path.exists():
            self._build_recorded(path)
        module, why = self._import(path)
        if module is None:
            # Unreadable or incomplete (a torn copy, a disk error): built again, once.
            print(f"testbed: the {self.name} kernels at {path} cannot be loaded ({why}); "
                  f"building them again", file=sys.stderr, flush=True)
            for p in (path, checksum_path(path)):
                try:
                    p.unlink()
                except OSError:
                    pass
            self._build_recorded(path)
            module, why = self._import(path)
            if module is None:
                raise KernelError(f"{path}: built, but cannot be loaded ({why})")
        self.path = path
        return module

    def _import(self, path: Path):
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
        spec = importlib.util.spec_from_file_location(self.module_name(), path)
        try:
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        except ImportError as exc:
            return None, str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        missing = [k.exported_name for k in self.kernels
                   if k.signature is not None and not hasattr(module, k.exported_name)]
        if missing:
            return None, f"it has no {', '.join(missing[:3])}"
        return module, None

    def _build_recorded(self, path: Path) -> None:
        """:meth:`_build`, a failure recorded beside ``path`` (not retried at every run)."""
        try:
            self._build(path)
        except KernelError as exc:
            try:
                path.with_suffix(".failed").write_text(str(exc) + "\n")
            except OSError:
                pass
            raise

    def _build(self, path: Path) -> None:
        """Build the extension module into ``path`` in a subprocess (numba and the C compiler
        stay out of this process), one process at a time per folder."""
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise KernelError(f"{path.parent}: cannot be created ({exc.strerror})") from None
        with _lock(path.with_suffix(".lock")):
            if path.exists():  # another process built it meanwhile
                return
            print(f"testbed: compiling the {self.name} kernels once into {path.parent} "
                  f"(about 15 s on a quiet machine; once per source, numpy, Python and CPU)",
                  file=sys.stderr, flush=True)
            env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
            t0 = time.monotonic()
            proc = subprocess.Popen(
                [sys.executable, "-c", "import sys; from mpc.native_build import main; "
                 "sys.exit(main(sys.argv[1:]))", self.spec, str(path)],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
            out, err = _wait_saying(proc, f"compiling the {self.name} kernels", t0)
            if proc.returncode != 0 or not path.exists():
                lines = [ln for ln in (err or out).splitlines() if ln.strip()]
                raise KernelError("the ahead-of-time build failed: "
                                  + (lines[-1] if lines else f"exit {proc.returncode}"))
            print(f"testbed: compiled the {self.name} kernels in {time.monotonic() - t0:.0f} s",
                  file=sys.stderr, flush=True)
            self._prune(path)

    def _prune(self, keep: Path, n: int = KEEP_BUILDS) -> None:
        """Delete this library's older builds beyond the ``n`` newest (each source edit makes
        one; another checkout's build is rebuilt if it was among them)."""
        suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
        old = sorted((p for p in keep.parent.glob(f"_{self.name}_*{suffix}") if p != keep),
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


#: The MPC side's kernels (mpc/ never imports testbed/).
MPC_KERNELS = KernelLibrary(
    "mpc",
    ("mpc.models", "mpc.horizon_compiled", "mpc.qp_build", "mpc.qp_kernels",
     "mpc.single_track", "mpc.compensation_compiled", "mpc.project_compiled"),
    "mpc.native:MPC_KERNELS")


def status() -> dict[str, dict]:
    """Each loaded library's mode, file and fallback reason (for the bench's JSON)."""
    return {lib.name: {"mode": lib.loaded_mode, "path": str(lib.path) if lib.path else None,
                       "fallback": lib.fallback_reason} for lib in _LIBRARIES}


__all__ = ["DIR_ENV", "MODES", "MODE_ENV", "MPC_KERNELS", "CallStub", "Kernel", "KernelError",
           "KernelLibrary", "NativeKernelsWarning", "call_void2", "kernel_dir", "mode",
           "signature_args", "status"]
