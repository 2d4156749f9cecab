"""The compiled kernels' machinery (mpc/kernels.py, testbed/kernels/): the ahead-of-time
extension module and numba's JIT give the same bits, a run with the module does not import
numba, a build that cannot be made falls back to the JIT and says so, concurrent builds build
once, and checked mode names a wrongly typed argument."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from mpc import kernels as decl
from testbed.kernels import loader as native
from tests.conftest import HANG_GUARD_S

ROOT = Path(__file__).resolve().parents[1]

# A small library of its own: an internal kernel, a kernel calling it, one calling a C function
# through its address (call_void2, as the plant calls MuJoCo), one returning a tuple.
DEMO = '''
import numpy as np
from mpc.kernels import KernelLibrary, call_void2

LIB = KernelLibrary("demo{tag}", ("{mod}",), "{mod}:LIB")


@LIB.kernel()
def _twice(x):
    return 2.0 * x


@LIB.kernel("f8(f8[::1], i8)")
def total(a, n):
    acc = 0.0
    for i in range(n):
        acc += _twice(a[i]) / 3.0
    return acc


@LIB.kernel("UniTuple(f8, 2)(f8[:, ::1])")
def corners(m):
    return m[0, 0], m[-1, -1]


@LIB.kernel("none(u8, u8, u8)")
def call(address, a, b):
    call_void2(address, a, b)
'''


def _demo(tmp_path: Path, tag: str) -> tuple[str, Path]:
    mod = f"knative_demo_{tag}"
    (tmp_path / f"{mod}.py").write_text(DEMO.format(tag=tag, mod=mod))
    return mod, tmp_path


def _env(kernel_dir: Path, mode: str, extra_path: Path | None = None) -> dict:
    path = os.pathsep.join(p for p in (str(extra_path or ""), str(ROOT),
                                       os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONPATH": path, native.DIR_ENV: str(kernel_dir),
            native.MODE_ENV: mode}


PROBE = '''
import ctypes, json, sys, warnings
import testbed  # installs its kernel loader
import numpy as np
import {mod} as d
seen = []
cb = ctypes.CFUNCTYPE(None, ctypes.c_uint64, ctypes.c_uint64)(lambda a, b: seen.append((a, b)))
a = np.linspace(0.1, 1.7, 7)
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    t = d.total(a, 7)
c = d.corners(np.arange(6.0).reshape(2, 3))
d.call(ctypes.cast(cb, ctypes.c_void_p).value, 3, 2 ** 63 + 5)
print(json.dumps({{"total": t.hex(), "corners": list(c), "seen": seen,
                  "mode": d.LIB.loaded_mode, "numba": "numba" in sys.modules,
                  "warnings": [str(x.message) for x in w]}}))
'''


def _probe(mod: str, env: dict) -> dict:
    proc = subprocess.run([sys.executable, "-c", PROBE.format(mod=mod)], env=env,
                          capture_output=True, text=True, timeout=HANG_GUARD_S, check=False)
    assert proc.returncode == 0, proc.stderr
    return {**json.loads(proc.stdout.splitlines()[-1]), "stderr": proc.stderr}


def test_the_extension_module_is_the_jit_and_needs_no_numba(tmp_path):
    """The same kernels ahead of time and just in time: the same bits (a float's hex), a
    tuple return, a C function called through its address with two 64-bit arguments (one
    above 2^63, so unsigned); the extension module's process never imports numba, and the
    second process loads what the first built (said once on stderr)."""
    mod, path = _demo(tmp_path, "a")
    kdir = tmp_path / "kernels"
    first = _probe(mod, _env(kdir, "native", path))
    again = _probe(mod, _env(kdir, "native", path))
    jit = _probe(mod, _env(kdir, "jit", path))
    expected = sum(2.0 * x / 3.0 for x in np.linspace(0.1, 1.7, 7))
    for r in (first, again, jit):
        assert r["total"] == expected.hex()  # the same operations in the same order
        assert r["corners"] == [0.0, 5.0]
        assert r["seen"] == [[3, 2 ** 63 + 5]]
        assert r["warnings"] == []
    assert (first["mode"], again["mode"], jit["mode"]) == ("native", "native", "jit")
    assert not first["numba"] and not again["numba"] and jit["numba"]
    assert "compiling the demoa kernels once" in first["stderr"]
    assert "compiling" not in again["stderr"]
    assert len([p for p in kdir.iterdir() if p.name.endswith(".so")
                or p.name.endswith(".pyd")]) == 1
    assert len(list(kdir.glob("_demoa_*.sha256"))) == 1  # its checksum, written with it


def test_concurrent_first_uses_build_once(tmp_path):
    """Two processes that need a library not yet built: one builds it (under the folder's
    lock), the other waits and loads it; both get its numbers."""
    mod, path = _demo(tmp_path, "b")
    env = _env(tmp_path / "kernels", "native", path)
    procs = [subprocess.Popen([sys.executable, "-c", PROBE.format(mod=mod)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=HANG_GUARD_S) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    said = sum("compiling the demob kernels once" in err for _, err in outs)
    assert said == 1
    assert all(json.loads(o.splitlines()[-1])["mode"] == "native" for o, _ in outs)


def test_a_build_that_cannot_be_made_falls_back_to_the_jit_and_says_why(tmp_path):
    """A kernel folder that cannot be created (a file stands where it should be): the
    kernels run on numba's JIT, with the same numbers, and a NativeKernelsWarning names the
    folder. A library whose build subprocess fails: its last line is the reason."""
    mod, path = _demo(tmp_path, "c")
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    r = _probe(mod, _env(blocker / "kernels", "native", path))
    assert r["mode"] == "jit" and r["numba"]
    assert r["total"] == _probe(mod, _env(tmp_path / "k2", "jit", path))["total"]
    assert len(r["warnings"]) == 1 and "cannot be created" in r["warnings"][0]
    assert "not-a-folder" in r["warnings"][0] and "JIT" in r["warnings"][0]

    lib = decl.KernelLibrary("broken", (), "no_such_module_here:LIB")
    with pytest.raises(decl.KernelError, match=r"build failed: .*no_such_module_here"):
        native.build_module(lib, tmp_path / "k3" / "x.so")
    decl._LIBRARIES.remove(lib)


def test_checked_mode_names_the_argument_and_its_declared_type():
    """The extension's wrappers read an argument as its declared type without checking;
    checked mode (the suite's) refuses anything else, naming the kernel, the argument and
    the declaration; the internal kernels are not callable from Python."""
    from mpc.lpv import qp_build

    if qp_build.spd_inverse.library.load() != "checked":
        pytest.skip("the suite runs the kernels checked unless told otherwise")
    good = np.eye(3)
    assert qp_build.spd_inverse(good, np.zeros((3, 3)))
    cases = [
        ((np.eye(3).astype(np.float32), np.zeros((3, 3))), "float32 array"),
        ((np.eye(3)[:, ::-1], np.zeros((3, 3))), "not C-contiguous"),
        ((np.eye(3).ravel(), np.zeros((3, 3))), "of 1 dimensions, not float64 of 2"),
        ((good,), "1 arguments, the signature has 2"),
        (([[1.0]], np.zeros((3, 3))), "list, not an array"),
    ]
    for args, why in cases:
        with pytest.raises(decl.KernelError, match=why) as exc:
            qp_build.spd_inverse(*args)
        assert "mpc.lpv.qp_build.spd_inverse" in str(exc.value)
    from mpc.reference import tables_compiled

    with pytest.raises(decl.KernelError, match="internal kernel"):
        tables_compiled._cell(0.1, 0.1, 3)
    checks = {spec: decl._checker(spec) for spec in ("f8", "i8", "b1", "u8")}
    assert checks["f8"](1) is None and checks["f8"](True) is not None
    assert checks["i8"](np.int64(3)) is None and checks["i8"](3.0) is not None
    assert checks["b1"](np.bool_(True)) is None and checks["b1"](1) is not None
    with pytest.raises(decl.KernelError, match="C-contiguous"):
        decl._checker("f8[:]")


def test_signature_parsing():
    assert decl.signature_args("UniTuple(f8, 2)(f8[:, ::1], i8)") == ["f8[:, ::1]", "i8"]
    assert decl.signature_args("none()") == []
    assert decl.signature_args("Tuple((f8, i8))(f8, b1)") == ["f8", "b1"]
    with pytest.raises(decl.KernelError):
        decl.signature_args("f8")


def test_the_key_follows_the_source(tmp_path, monkeypatch):
    """Editing a kernel's module makes a new extension module (the old one is not loaded)."""
    mod, path = _demo(tmp_path, "d")
    monkeypatch.syspath_prepend(str(path))
    lib = decl.KernelLibrary("keyed", (mod,), f"{mod}:LIB")
    k1 = native.key(lib)
    src = path / f"{mod}.py"
    src.write_text(src.read_text() + "\n# edited\n")
    assert native.key(lib) != k1
    decl._LIBRARIES.remove(lib)


def test_a_bad_mode_is_one_line_and_exit_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "testbed.cli", "scenarios"],
                          env={**os.environ, native.MODE_ENV: "fast"}, capture_output=True,
                          text=True, timeout=HANG_GUARD_S, check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "testbed scenarios: error: $LPV_TESTBED_KERNELS='fast': choose one of native, jit, checked"]


def test_a_run_needs_no_numba_and_no_compile_in_its_loop(tmp_path):
    """Both libraries are bound when the controllers and the plants are built, before the
    loop (a compile there would cost its first step seconds), and a run of both MPCs on the
    sav plant, on a closed path with braking too (the circuits' kernels), never imports numba,
    so nothing can compile at all (in a fresh interpreter: this one may have imported it)."""
    code = textwrap.dedent('''
        import json, sys
        from mpc.kernels import MPC_KERNELS
        from testbed.plant.kernels import PLANT_KERNELS
        from testbed.experiment import Experiment, prepare
        out = {}
        for scen in ("paper", "hairpin"):
            setup = prepare(Experiment(scenario=scen, controllers=("lpv", "nmpc"),
                                       plant="sav", duration_s=4.0))
            setup.plant_factory()
            out[scen] = [MPC_KERNELS.loaded_mode, PLANT_KERNELS.loaded_mode]
            runs = setup.runner().run()
            out[scen].append(sorted(r.status for r in runs.values()))
        out["numba"] = "numba" in sys.modules
        print(json.dumps(out))
    ''')
    env = {**os.environ, native.MODE_ENV: "native",
           "LPV_TESTBED_CACHE": str(tmp_path / "cache")}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=HANG_GUARD_S, check=False)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout.splitlines()[-1])
    for scen in ("paper", "hairpin"):
        assert r[scen] == ["native", "native", ["completed", "completed"]]
    assert r["numba"] is False


def test_old_builds_are_pruned(tmp_path):
    """A build keeps the library's KEEP_BUILDS newest modules (each source edit makes one)."""
    import importlib.machinery

    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    lib = decl.KernelLibrary("prunable", (), "x:LIB")
    files = [tmp_path / f"_prunable_{i:016x}{suffix}" for i in range(7)]
    for i, f in enumerate(files):
        f.write_bytes(b"")
        os.utime(f, (1000 + i, 1000 + i))
    other = tmp_path / f"_otherlib_0000000000000000{suffix}"
    other.write_bytes(b"")
    native.prune(lib, files[-1])
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted([f.name for f in files[-native.KEEP_BUILDS:]] + [other.name])
    decl._LIBRARIES.remove(lib)


def test_a_torn_module_is_built_again(tmp_path):
    """A module in the kernel folder that does not match its checksum (here cut to its first
    kilobyte, as a disk error or a copy killed midway would leave it; loading it would be a
    SIGBUS): said on stderr, built again, and used. A module with no checksum (an older
    build's) is built again too."""
    mod, path = _demo(tmp_path, "e")
    kdir = tmp_path / "kernels"
    _probe(mod, _env(kdir, "native", path))
    import importlib.machinery

    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    built = next(kdir.glob(f"_demoe_*{suffix}"))
    built.write_bytes(built.read_bytes()[:1024])
    r = _probe(mod, _env(kdir, "native", path))
    assert r["mode"] == "native" and not r["numba"] and r["warnings"] == []
    assert "cannot be loaded" in r["stderr"] and "building them again" in r["stderr"]
    assert built.stat().st_size > 1024
    assert r["total"] == _probe(mod, _env(kdir, "jit", path))["total"]
    next(kdir.glob("_demoe_*.sha256")).unlink()
    r = _probe(mod, _env(kdir, "native", path))
    assert r["mode"] == "native" and "checksum cannot be read" in r["stderr"]


def test_a_long_build_says_how_long_it_has_taken(capsys):
    """A build is waited for saying the time so far (a first build on a busy machine took
    minutes, in silence): a child that sleeps 0.35 s, polled every 0.1 s, is said at least
    once (a lower bound only: a slower machine says it more often), and its output comes
    back whole."""
    import time

    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.35); "
                             "print('built')"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    out, _ = native._wait_saying(proc, "compiling the demo kernels", time.monotonic(),
                                 every_s=0.1)
    assert out.strip() == "built" and proc.returncode == 0
    said = capsys.readouterr().err.splitlines()
    assert said and all(s.startswith("testbed: compiling the demo kernels: ") and
                        s.endswith(" s so far") for s in said)


def test_mpc_alone_runs_its_kernels_as_python_and_says_so(tmp_path):
    """mpc compiles nothing itself: imported without the testbed (which installs the loader),
    its kernels run as the plain Python they are written in, with a warning saying so once
    and no numba imported, and give the compiled kernels' numbers (here the ZOH model and a
    projection: the same operations, to 1e-13); importing the testbed afterwards binds them
    compiled."""
    code = textwrap.dedent('''
        import json, sys, warnings
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            from mpc.reference.generators import Segment, from_segments
            from mpc.models import lpv_zoh
            a, b = lpv_zoh([0.5, 1.5], [0.1, -0.3], 0.1, 0.26)
            traj = from_segments([Segment.straight(2.0, 1.0), Segment.arc(2.0, 1.0, 1.0)])
            fp = traj.project(2.5, 0.3, 0.2)
        from mpc.kernels import MPC_KERNELS
        out = {"a": a.tolist(), "p": [fp.s_m, fp.e_y_m, fp.e_psi_rad],
               "mode": MPC_KERNELS.loaded_mode, "numba": "numba" in sys.modules,
               "testbed": "testbed" in sys.modules, "warnings": [str(x.message) for x in w]}
        import testbed  # installs the loader: the library is compiled at its next call
        lpv_zoh(0.5, 0.1, 0.1, 0.26)
        out["after"] = MPC_KERNELS.loaded_mode
        print(json.dumps(out))
    ''')
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=HANG_GUARD_S, check=False)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout.splitlines()[-1])
    assert r["mode"] == "python" and not r["numba"] and not r["testbed"]
    assert r["after"] == native.mode()  # the suite's mode, once the testbed is imported
    assert len(r["warnings"]) == 1 and "plain Python" in r["warnings"][0]
    from mpc.models import lpv_zoh
    from mpc.reference.generators import Segment, from_segments

    a, _ = lpv_zoh([0.5, 1.5], [0.1, -0.3], 0.1, 0.26)
    fp = from_segments([Segment.straight(2.0, 1.0), Segment.arc(2.0, 1.0, 1.0)]).project(
        2.5, 0.3, 0.2)
    np.testing.assert_allclose(r["a"], a, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(r["p"], [fp.s_m, fp.e_y_m, fp.e_psi_rad], rtol=1e-13,
                               atol=1e-15)


# ------------------------------------------------------------ the kernel folder, not trusted
@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The demo library built once: (its module's name, its folder, the kernel folder)."""
    tmp = tmp_path_factory.mktemp("trust")
    mod, path = _demo(tmp, "g")
    kdir = tmp / "kernels"
    assert _probe(mod, _env(kdir, "native", path))["mode"] == "native"
    return mod, path, kdir


def _files(kdir: Path) -> tuple[Path, Path, Path]:
    """The built module, its checksum and its lock in ``kdir``."""
    import importlib.machinery

    so = next(kdir.glob(f"_demog_*{importlib.machinery.EXTENSION_SUFFIXES[0]}"))
    return so, decl.checksum_path(so), so.with_suffix(".lock")


def _jit_saying(built, kdir: Path, *words: str) -> dict:
    """The probe on ``kdir`` ran the JIT with the demo's numbers and one warning holding
    ``words``; nothing was recorded as a failed build."""
    mod, path, _ = built
    r = _probe(mod, _env(kdir, "native", path))
    assert r["mode"] == "jit" and len(r["warnings"]) == 1, r
    assert all(w in r["warnings"][0] for w in words), r["warnings"][0]
    assert "Traceback" not in r["stderr"] and not list(kdir.glob("*.failed"))
    return r


def test_a_kernel_folder_or_module_others_may_write_is_refused(built, tmp_path):
    """Issue 33: whoever can write the kernel folder runs code in every testbed process (the
    SHA-256 guards against torn files, not tampering). As ssh does with its keys, a folder or
    module writable by its group or others is refused, with how to mend it, and the JIT runs."""
    import shutil

    kdir = tmp_path / "kernels"
    shutil.copytree(built[2], kdir)
    kdir.chmod(0o777)
    _jit_saying(built, kdir, str(kdir), "writable by its group and others (mode 777)",
                f"chmod go-w {kdir}", "JIT")
    kdir.chmod(0o700)
    so, _, _ = _files(kdir)
    so.chmod(0o646)
    _jit_saying(built, kdir, str(so), "writable by others (mode 646)")
    so.chmod(0o755)
    assert _probe(built[0], _env(kdir, "native", built[1]))["mode"] == "native"  # mended


def test_a_kernel_file_owned_by_someone_else_is_refused():
    """The owner rule on its own (a test cannot give a file away without root)."""
    st = os.stat_result((0o100644, 0, 0, 1, 4242, 0, 10, 0, 0, 0))
    why = native.trust_problem(Path("/k/_mpc_x.so"), st, uid=1000)
    assert why.startswith("/k/_mpc_x.so is owned by uid 4242, not by you (uid 1000)")
    assert native.trust_problem(Path("/k/_mpc_x.so"), st, uid=4242) is None


@pytest.mark.parametrize("which, kind", [("module", "a FIFO"), ("checksum", "a FIFO"),
                                         ("checksum", "a character device"),
                                         ("lock", "a FIFO")])
def test_a_fifo_or_device_in_the_kernel_folder_is_refused_not_waited_on(built, tmp_path,
                                                                       which, kind):
    """A module or checksum that was a FIFO hung the run for ever, one that was a symlink to
    /dev/zero read until memory ran out, and a lock that could not be opened was a traceback.
    Each is refused with what it is, and the JIT runs; for the lock, the folder has no module
    yet (the case of a folder that exists, is empty and cannot be written)."""
    import shutil

    kdir = tmp_path / "kernels"
    shutil.copytree(built[2], kdir)
    so, digest, lock = _files(kdir)
    target = {"module": so, "checksum": digest, "lock": lock}[which]
    if which == "lock":
        so.unlink()
        digest.unlink()
    target.unlink(missing_ok=True)
    if kind == "a FIFO":
        os.mkfifo(target, 0o600)
    else:
        target.symlink_to("/dev/zero")
    _jit_saying(built, kdir, str(target), f"is {kind}, not a file: refused")


def test_a_build_killed_from_outside_is_not_remembered(tmp_path, monkeypatch):
    """A build killed by a signal (the OOM killer, a CI's time limit) was recorded as a
    failure for good; now it is said as killed and the next run builds again. A build that
    fails by itself is still recorded (a 20 s build is not retried at every run)."""
    lib = decl.KernelLibrary("killed", (), "no_such_module_here:LIB")
    real = native.subprocess.Popen

    def killed(argv, **kw):
        return real([sys.executable, "-c", "import os, signal; "
                     "os.kill(os.getpid(), signal.SIGKILL)"], **kw)

    monkeypatch.setattr(native.subprocess, "Popen", killed)
    path = tmp_path / "k" / "x.so"
    with pytest.raises(native.BuildKilled, match=r"killed by SIGKILL .*the next run builds"):
        native._build_recorded(lib, path)
    assert not path.with_suffix(".failed").exists()
    monkeypatch.setattr(native.subprocess, "Popen", real)
    with pytest.raises(decl.KernelError, match="build failed"):
        native._build_recorded(lib, path)
    assert "no_such_module_here" in path.with_suffix(".failed").read_text()
    decl._LIBRARIES.remove(lib)


def test_a_wait_on_another_build_is_said_once_with_what_it_waits_for(tmp_path, capsys):
    """Processes that found a library missing waited on the lock for minutes without a word:
    the waiter now says once whom it waits for (the holder's pid and task, from the lock
    file), and goes on when the lock is let go."""
    import threading
    import time

    lock = tmp_path / "x.lock"
    entered = threading.Event()

    def waiter():
        with native._lock(lock, "compiling the demo kernels"):
            entered.set()

    said = ""
    with native._lock(lock, "compiling the mpc kernels"):
        t = threading.Thread(target=waiter)
        t.start()
        for _ in range(10 * HANG_GUARD_S):  # until the waiter has said it waits
            said += capsys.readouterr().err
            if said:
                break
            time.sleep(0.1)
        assert not entered.is_set()
    t.join(HANG_GUARD_S)
    said += capsys.readouterr().err
    assert entered.is_set()
    assert said.count("waiting for") == 1, said
    assert (f"waiting for process {os.getpid()}, compiling the mpc kernels since " in said
            and "; compiling the demo kernels after it" in said), said
    assert lock.read_text() == ""  # let go: nobody holds it
