"""The compiled kernels' declarations: what a kernel is, the libraries they form, and the
hook that binds them to machine code. Pure: no files, no processes, no numba.

The project's hot loops (the LPV MPC's QP build and horizon, the QP backends' bookkeeping, the
compensator's prediction, the projection, the plant's tyres, low level and period loop) are
written as plain Python functions in numba's subset, each decorated with
:meth:`KernelLibrary.kernel` and its **explicit signature** (numba's syntax: ``f8`` float64,
``i8`` int64, ``u8`` uint64, ``b1`` bool, ``f8[::1]`` a C-contiguous 1-D float64 array,
``f8[:, ::1]`` 2-D, ...). A kernel without a signature is internal: it is compiled into the
kernels that call it and is not called from Python.

A library's first kernel call binds all of its kernels (:meth:`KernelLibrary.load`) through
the *binder* that :func:`set_binder` installed. The testbed installs its loader when it is
imported (``testbed.kernels.loader``: the extension module compiled ahead of time, kept in the
user's cache, or numba's JIT; its compilation is a visible step, ``testbed build-kernels``).
With no binder installed (``mpc`` used alone) the kernels run as the plain Python they are
written in, with the same results and far slower, and a :class:`KernelsNotCompiledWarning`
says so once.
"""

from __future__ import annotations

import threading
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any


class KernelError(RuntimeError):
    """A kernel called wrongly (checked mode), or a kernel library that cannot be set up."""


def _split_top(text: str) -> list[str]:
    """``text`` split at the commas outside brackets."""
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch in "([":
            depth += 1
        elif ch in ")]":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
        else:
            cur += ch
    if cur.strip():
        out.append(cur.strip())
    return out


def signature_args(signature: str) -> list[str]:
    """The argument types of a numba signature string ``ret(arg, ...)``, as written."""
    s = signature.strip()
    if not s.endswith(")"):
        raise KernelError(f"signature {signature!r}: expected 'return(arg, ...)'")
    depth = 0
    for i in range(len(s) - 1, -1, -1):  # the argument list is the last bracketed group
        if s[i] == ")":
            depth += 1
        elif s[i] == "(":
            depth -= 1
            if depth == 0:
                return _split_top(s[i + 1:-1])
    raise KernelError(f"signature {signature!r}: unbalanced brackets")


_SCALARS = {"f8": "float64", "i8": "int64", "u8": "uint64", "b1": "bool"}


def _checker(spec: str) -> Callable[[Any], str | None]:
    """A check of one argument against its declared type: None if it fits, else why not."""
    import numpy as np

    base, _, dims = spec.partition("[")
    if base not in _SCALARS:
        raise KernelError(f"argument type {spec!r}: only {', '.join(_SCALARS)} and their "
                          f"C-contiguous arrays are supported")
    if not dims:
        if base == "f8":
            return lambda v: None if isinstance(v, (float, int, np.floating, np.integer)) \
                and not isinstance(v, (bool, np.bool_)) else f"{type(v).__name__}, not float"
        if base == "b1":
            return lambda v: None if isinstance(v, (bool, np.bool_)) \
                else f"{type(v).__name__}, not bool"
        return lambda v: None if isinstance(v, (int, np.integer)) \
            and not isinstance(v, (bool, np.bool_)) else f"{type(v).__name__}, not an integer"
    ndim = dims.count(",") + 1
    if not dims.replace(" ", "").endswith("::1]"):
        raise KernelError(f"argument type {spec!r}: declare arrays C-contiguous ('::1' last)")
    dtype = np.dtype(_SCALARS[base])

    def check(v):
        if not isinstance(v, np.ndarray):
            return f"{type(v).__name__}, not an array"
        if v.dtype != dtype or v.ndim != ndim:
            return f"{v.dtype} array of {v.ndim} dimensions, not {dtype} of {ndim}"
        if not v.flags.c_contiguous or not v.flags.aligned:
            return "an array that is not C-contiguous"
        return None

    return check


class Kernel:
    """One compiled function: call it as the Python function it is written as."""

    __slots__ = ("_impl", "dispatcher", "library", "name", "py_func", "signature")

    def __init__(self, library: Any, py_func: Callable, signature: str | None):
        self.library = library
        self.py_func = py_func
        self.name = py_func.__name__
        self.signature = signature
        self._impl: Callable = self._first_call
        self.dispatcher = None  # the numba dispatcher, where this process made one

    @property
    def exported_name(self) -> str:
        """The name in the extension module: the defining module's last part and the name."""
        return f"{self.py_func.__module__.rsplit('.', 1)[-1]}__{self.name}"

    def __call__(self, *args):
        return self._impl(*args)

    def _first_call(self, *args):
        self.library.load()
        return self._impl(*args)

    def __repr__(self) -> str:
        return f"<kernel {self.py_func.__module__}.{self.name} {self.signature or '(internal)'}>"


class CallStub:
    """A numba intrinsic's stand-in in a kernel's globals (the intrinsic is defined by
    :mod:`testbed.kernels.build` when the kernels are compiled); called from Python, ``py``."""

    def __init__(self, name: str, py: Callable):
        self.name = name
        self.py = py

    def __call__(self, *args):
        return self.py(*args)


def _py_call_void2(address: int, a: int, b: int) -> None:
    import ctypes

    ctypes.CFUNCTYPE(None, ctypes.c_uint64, ctypes.c_uint64)(address)(a, b)


#: ``call_void2(address, a, b)``: calls the C function ``void f(uint64, uint64)`` at ``address``
#: (MuJoCo's ``mj_step1``/``mj_step2`` with the model's and data's pointers); compiled, an
#: indirect call that holds no address, so the machine code can be kept on disk.
call_void2 = CallStub("call_void2", _py_call_void2)




def checksum_path(module: Path) -> Path:
    """Where a built module's SHA-256 is kept (written before the module is put in place)."""
    return module.with_suffix(".sha256")


def _internal(k: Kernel) -> Callable:
    def refuse(*args):
        raise KernelError(f"{k.py_func.__module__}.{k.name} is an internal kernel (no "
                          f"signature): it runs inside the kernels that call it; call "
                          f"{k.name}.py_func for its Python reference")
    return refuse


def _checked(k: Kernel, f: Callable) -> Callable:
    specs = signature_args(k.signature)
    checks = [_checker(s) for s in specs]
    where = f"{k.py_func.__module__}.{k.name}"
    names = k.py_func.__code__.co_varnames[:len(specs)]

    def call(*args):
        if len(args) != len(checks):
            raise KernelError(f"{where}: {len(args)} arguments, the signature has "
                              f"{len(checks)}")
        for i, (c, v) in enumerate(zip(checks, args, strict=True)):
            why = c(v)
            if why is not None:
                raise KernelError(f"{where}: argument {i} ({names[i]}) is {why} "
                                  f"(declared {specs[i]})")
        return f(*args)

    return call

class KernelsNotCompiledWarning(UserWarning):
    """No binder is installed: a library's kernels run as plain Python (slow)."""


_LIBRARIES: list[KernelLibrary] = []
_LOAD_LOCK = threading.RLock()
_BINDER: Callable[[KernelLibrary], str] | None = None


def set_binder(binder: Callable[[KernelLibrary], str] | None) -> None:
    """Install the function that binds a library's kernels to compiled code and returns the
    mode it used (``testbed.kernels.loader.bind``); None: plain Python."""
    global _BINDER
    _BINDER = binder


def _bind_python(lib: KernelLibrary) -> str:
    warnings.warn(f"the {lib.name} kernels run as plain Python (slow): nothing compiled them "
                  f"(importing testbed installs its loader)", KernelsNotCompiledWarning,
                  stacklevel=5)
    for k in lib.kernels:
        k._impl = k.py_func
    lib.loaded_mode = "python"
    return "python"


class KernelLibrary:
    """The kernels of a set of modules, compiled together into one extension module; which
    mode bound them (``loaded_mode``), from which file (``path``) and, where the loader fell
    back to the JIT, why (``fallback_reason``): the binder sets them."""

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

    def load(self) -> str:
        """Bind every kernel to its compiled code through the installed binder (module
        docstring); the mode in use. Called by the first kernel call, and by each controller
        and plant when it is built, so never inside a control loop."""
        with _LOAD_LOCK:  # two threads' first calls: one loads, the other finds it loaded
            if self.loaded_mode is not None:
                return self.loaded_mode
            return (_BINDER or _bind_python)(self)

    def unbind(self) -> None:
        """Forget the binding: the next kernel call binds again (through the binder then
        installed)."""
        with _LOAD_LOCK:
            for k in self.kernels:
                k._impl = k._first_call
            self.loaded_mode = self.path = self.fallback_reason = None


def status() -> dict[str, dict]:
    """Each library's mode, file and fallback reason (for summaries and the bench's JSON)."""
    return {lib.name: {"mode": lib.loaded_mode, "path": str(lib.path) if lib.path else None,
                       "fallback": lib.fallback_reason} for lib in _LIBRARIES}


#: The MPC side's kernels (mpc/ never imports testbed/).
MPC_KERNELS = KernelLibrary(
    "mpc",
    ("mpc.models", "mpc.reference.tables_compiled", "mpc.reference.horizon_compiled",
     "mpc.lpv.qp_build", "mpc.qp.qp_kernels", "mpc.compensation.single_track",
     "mpc.compensation.compensation_compiled", "mpc.reference.project_compiled"),
    "mpc.kernels:MPC_KERNELS")


__all__ = ["MPC_KERNELS", "CallStub", "Kernel", "KernelError", "KernelLibrary",
           "KernelsNotCompiledWarning", "call_void2", "checksum_path", "set_binder",
           "signature_args", "status"]
