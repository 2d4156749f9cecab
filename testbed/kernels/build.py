"""Compiling a :class:`mpc.kernels.KernelLibrary` with numba: its JIT dispatchers, or its
extension module ahead of time (``python -m testbed.kernels.build module:LIBRARY target``,
run by :mod:`testbed.kernels.loader` in a subprocess).

The only module that imports numba. Both ways start from the same dispatchers: each kernel's
Python function under ``njit(cache=True)``; a :class:`~mpc.kernels.Kernel` met in a kernel's
globals is typed as its dispatcher (so kernels call kernels as compiled functions), and
:data:`mpc.kernels.call_void2` as the intrinsic below. The extension module is numba's
``pycc`` output for every kernel with a signature, for the host CPU.
"""

from __future__ import annotations

import hashlib
import importlib
import os
import shutil
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

from numba import njit, types
from numba.core import sigutils
from numba.core.typing.templates import builtin_registry, infer_global
from numba.extending import intrinsic, typeof_impl

from mpc.kernels import Kernel, call_void2, checksum_path


@typeof_impl.register(Kernel)
def _typeof_kernel(val: Kernel, c):
    if val.dispatcher is None:
        raise TypeError(f"{val!r}: its library was not compiled in this process")
    return types.Dispatcher(val.dispatcher)


@intrinsic
def _call_void2(typingctx, address, a, b):
    """void f(uint64, uint64) at ``address``: an indirect call (no address in the code)."""
    sig = types.void(types.uint64, types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        from llvmlite import ir

        i64 = ir.IntType(64)
        fnty = ir.FunctionType(ir.VoidType(), [i64, i64])
        builder.call(builder.inttoptr(args[0], fnty.as_pointer()), [args[1], args[2]])
        return context.get_dummy_value()

    return sig, codegen


# The stub stands for the intrinsic: typed as it (the registry maps values to types).
infer_global(call_void2,
             next(t for v, t in builtin_registry.globals if v is _call_void2))


def _import_all(lib: Any) -> None:
    """The library's modules, imported: their kernels register themselves."""
    for m in lib.modules:
        importlib.import_module(m)


def _dispatchers(lib: Any) -> list:
    """A dispatcher per kernel, all made before the first compilation (kernels call one
    another)."""
    for k in lib.kernels:
        if k.dispatcher is None:
            k.dispatcher = njit(cache=True)(k.py_func)
    return [k.dispatcher for k in lib.kernels]


def jit_dispatchers(lib: Any) -> list:
    """The library's JIT dispatchers, each compiled (or loaded from numba's cache) for its
    declared signature and closed to others, as strict as the extension module."""
    _import_all(lib)
    out = _dispatchers(lib)
    for k, d in zip(lib.kernels, out, strict=True):
        if k.signature is not None and not d.signatures:
            d.compile(sigutils.normalize_signature(k.signature)[0])
    # Closed only now: compiling a caller may specialise a callee for a view's layout.
    for k, d in zip(lib.kernels, out, strict=True):
        if k.signature is not None:
            d.disable_compile()
    return out


def build(lib: Any, target: Path) -> None:
    """The extension module of ``lib`` at ``target`` (built in a temporary folder beside it
    and renamed into place, so a reader never sees half a file)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pycc's pending deprecation, said in docs/native.md
        from numba.pycc import CC

    _import_all(lib)
    _dispatchers(lib)
    name = target.name.split(".", 1)[0]
    tmp = Path(tempfile.mkdtemp(prefix=name + "-", dir=target.parent))
    try:
        _probe_compiler(tmp)  # before pycc's machine code, which takes most of the time
        cc = CC(name)
        cc.output_dir = str(tmp)
        cc.target_cpu = "host"
        cc.verbose = False
        for k in lib.kernels:
            if k.signature is not None:
                cc.export(k.exported_name, k.signature)(k.py_func)
        cc.compile()
        built = [p for p in tmp.iterdir() if p.name.startswith(name + ".")]
        if len(built) != 1:
            raise RuntimeError(f"pycc wrote {[p.name for p in tmp.iterdir()]}, expected one "
                               f"{name}.* module")
        # The checksum first, then the module: a reader that finds the module finds its sum.
        digest = tmp / "sha256"
        digest.write_text(hashlib.sha256(built[0].read_bytes()).hexdigest() + "\n")
        for f in (digest, built[0]):  # writable by the user alone, whatever the umask: the
            f.chmod(f.stat().st_mode & 0o755)  # loader refuses a module others may write
        os.replace(digest, checksum_path(target))
        os.replace(built[0], target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _probe_compiler(folder: Path) -> None:
    """Compile an empty C file with the compiler pycc will use; a clear error if there is none."""
    from setuptools._distutils.ccompiler import new_compiler
    from setuptools._distutils.sysconfig import customize_compiler

    src = folder / "probe.c"
    src.write_text("int lpv_testbed_probe(void) { return 0; }\n")
    compiler = new_compiler()
    customize_compiler(compiler)
    try:
        compiler.compile([str(src)], output_dir=str(folder))
    except Exception as exc:  # distutils' errors come from either of its two copies
        raise SystemExit(f"no working C compiler ({one_line(exc)})") from None


def one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[-1] if text else type(exc).__name__


def main(argv: list[str]) -> int:
    """``module:LIBRARY target``: build that library's extension module at ``target``."""
    if len(argv) != 2 or ":" not in argv[0]:
        print("usage: python -m testbed.kernels.build module:LIBRARY target-path",
              file=sys.stderr)
        return 2
    mod, attr = argv[0].split(":", 1)
    lib = getattr(importlib.import_module(mod), attr)
    build(lib, Path(argv[1]))
    return 0

