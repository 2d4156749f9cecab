"""The compiled kernels' declarations: what a kernel is, its signature and its checks.

A kernel is a plain Python function in numba's subset with its signature declared
(:class:`Kernel`); :mod:`mpc.native` binds it to compiled code, :mod:`mpc.native_build`
compiles it. This module holds what both need and neither owns: the kernel record, the
signature's parsing and the per-argument checks of the ``checked`` mode, the stand-in for the
intrinsic that calls a C function by address, and where a build's checksum is kept. It does
no I/O and imports neither numba nor the loader.
"""

from __future__ import annotations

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
    :mod:`mpc.native_build` when the kernels are compiled); called from Python, ``py``."""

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


__all__ = ["CallStub", "Kernel", "KernelError", "call_void2", "checksum_path",
           "signature_args"]
