"""Plug-in controllers (docs/controllers.md): `module:callable` and entry points, the checks
before the run (exit 2, one line) and during it (the ``failed`` status with the reason), the
compensation by the user's choice, and the example package run as its README says."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

from testbed import controllers as C
from tests.conftest import HANG_GUARD_S, run_cli

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "controller_plugin"

GOOD = '''
from mpc.controller import Command, Fallback, Status, StepResult

class Hold:
    def __init__(self, reference, params):
        self.k = 0
    def reset(self, state):
        self.k = 0
    def step(self, t_s, state):
        self.k += 1
        return Command(0.0, 0.0), StepResult(Status.OPTIMAL, Fallback.NONE, 0.1, 0.2, 0,
                                             0.0, 0.0, 0.0, 1.0)

def make(reference, params):
    return Hold(reference, params)

def make_kw(reference, params, gain=1.0):
    return Hold(reference, params)

def no_args():
    return None

def three(reference, params, extra):
    return None

not_callable = 42

def raises(reference, params):
    raise RuntimeError("no licence for the solver")

def no_step(reference, params):
    return object()

class Bad(Hold):
    RETURNS = None
    def step(self, t_s, state):
        if self.k < 2:  # two good periods (Hold.step counts them), then the bad return
            return super().step(t_s, state)
        return type(self).RETURNS

def bad(reference, params):
    return Bad(reference, params)

class BadReset(Hold):
    def reset(self, state):
        raise ValueError("no map loaded")

def bad_reset(reference, params):
    return BadReset(reference, params)

class Quits(Hold):
    def step(self, t_s, state):
        import sys
        sys.exit(3)

def quits(reference, params):
    return Quits(reference, params)

def quits_early(reference, params):
    import sys
    sys.exit("licence server unreachable")
'''


@pytest.fixture
def plug(tmp_path, monkeypatch):
    """A plug-in module `myplug` importable from the current folder, as for a user's file."""
    (tmp_path / "myplug.py").write_text(textwrap.dedent(GOOD))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", list(sys.path))  # the current folder is added to it
    monkeypatch.delitem(sys.modules, "myplug", raising=False)
    C._resolved.clear()
    yield tmp_path
    C._resolved.clear()
    sys.modules.pop("myplug", None)


@pytest.mark.parametrize(("spec", "what"), [
    ("nosuchmodule_xyz:make", "cannot import 'nosuchmodule_xyz'"),
    ("myplug:nothing", "has no 'nothing'"),
    ("myplug:not_callable", "not a callable factory"),
    ("myplug:no_args", "must take (reference, params)"),
    ("myplug:three", "must take (reference, params)"),
    ("myplug:", "is not module:callable"),
    ("no-such-name", "unknown controller 'no-such-name'"),
    ("my/plug:make", "cannot name a controller's files"),
    ("myplug.py:make", "give the module's name, not its file"),
])
def test_a_bad_plugin_is_exit_2_with_one_line_before_the_run(plug, capsys, spec, what):
    out = plug / "out"
    code, _, err = run_cli(capsys, "run", "--scenario", "lane-change", "--controllers",
                           f"lpv,{spec}", "--out", str(out))
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and what in lines[0] and "Traceback" not in err, err
    assert not out.exists()  # refused before the folder was made


def test_a_module_that_fails_on_import_is_one_line(plug, capsys):
    (plug / "broken.py").write_text("import math\nraise ValueError('bad config')\n")
    code, _, err = run_cli(capsys, "run", "--controllers", "broken:make", "--out",
                           str(plug / "o"))
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "ValueError: bad config" in err


def test_signature_check_accepts_defaults(plug):
    # A factory with extra defaulted parameters fits factory(reference, params).
    assert C.parse_controllers("myplug:make_kw") == ["myplug:make_kw"]


@pytest.mark.parametrize(("returns", "what"), [
    (None, "returned NoneType None, not (Command, StepResult)"),
    ("(1.0, 2.0)", "as its command, not a Command"),
    ("(Command(0.0, 0.0), 'ok')", "as its result, not a StepResult"),
    ("(Command(float('nan'), 0.0), RES)", "non-finite command a=nan"),
    ("(Command('fast', 0.0), RES)", "not numbers"),
])
def test_a_malformed_return_fails_the_run_with_the_reason(plug, capsys, returns, what):
    src = (plug / "myplug.py").read_text()
    setup = ("\nRES = StepResult(Status.OPTIMAL, Fallback.NONE, 0.1, 0.2, 0, 0.0, 0.0, 0.0, "
             f"1.0)\nBad.RETURNS = {returns}\n")
    (plug / "myplug.py").write_text(src + setup)
    out = plug / "out"
    code, _, err = run_cli(capsys, "run", "--scenario", "lane-change", "--controllers",
                           "myplug:make,myplug:bad", "--out", str(out), "--no-plots",
                           "--no-replay", "--duration", "3")
    assert code == 1 and "Traceback" not in err
    s = json.loads((out / "summary.json").read_text())["controllers"]
    assert s["myplug:make"]["status"] == "completed"  # the others go on
    bad = s["myplug:bad"]
    assert bad["status"] == "failed" and bad["steps"] == 2
    assert bad["error"].startswith("t = 0.2 s: controller step returned"), bad["error"]
    assert what in bad["error"], bad["error"]


def test_numpy_numbers_in_a_command_become_floats():
    import numpy as np

    from mpc.controller import Command, Fallback, Status, StepResult

    class NumpyCommand:
        def reset(self, state):
            pass

        def step(self, t_s, state):
            return (Command(np.float64(0.5), np.int64(1)),
                    StepResult(Status.OPTIMAL, Fallback.NONE, 0.1, 0.2, 0, 0.0, 0.0, 0.0, 1.0))

    cmd, _ = C.CheckedController(NumpyCommand(), "np").step(0.0, None)
    assert type(cmd.a_mps2) is float and type(cmd.w_delta_radps) is float
    assert (cmd.a_mps2, cmd.w_delta_radps) == (0.5, 1.0)


def test_build_failures_are_failed_before_the_first_period(plug, capsys):
    out = plug / "out"
    code, _, _ = run_cli(capsys, "run", "--scenario", "lane-change", "--controllers",
                         "myplug:raises,myplug:no_step,myplug:make", "--out", str(out),
                         "--no-plots", "--no-replay", "--duration", "3")
    assert code == 1
    s = json.loads((out / "summary.json").read_text())["controllers"]
    assert s["myplug:raises"]["status"] == "failed" and s["myplug:raises"]["steps"] == 0
    assert "RuntimeError: no licence for the solver" in s["myplug:raises"]["error"]
    assert "has no reset or step method" in s["myplug:no_step"]["error"]
    assert s["myplug:make"]["status"] == "completed"


def test_reset_raising_or_exiting_fails_that_controller_only(plug, capsys):
    """A plug-in that raises in reset, or calls sys.exit in its factory or step, is failed with
    the reason; the run goes on for the others and writes its folder."""
    out = plug / "out"
    code, _, err = run_cli(capsys, "run", "--scenario", "lane-change", "--controllers",
                           "lpv,myplug:bad_reset,myplug:quits,myplug:quits_early", "--out",
                           str(out), "--no-plots", "--no-replay", "--duration", "2")
    assert code == 1 and "Traceback" not in err
    s = json.loads((out / "summary.json").read_text())["controllers"]
    assert s["lpv"]["status"] == "completed"
    assert s["myplug:bad_reset"]["error"] == "reset raised ValueError('no map loaded')"
    assert s["myplug:quits"]["error"] == "t = 0.0 s: controller step called sys.exit(3)"
    assert "SystemExit: licence server unreachable" in s["myplug:quits_early"]["error"]
    assert all(s[n]["status"] == "failed" for n in s if n != "lpv")


def test_a_module_that_exits_on_import_is_one_line(plug, capsys):
    (plug / "exits.py").write_text("import sys\nsys.exit(0)\n")
    code, _, err = run_cli(capsys, "run", "--controllers", "exits:make", "--out",
                           str(plug / "o"))
    assert code == 2 and len(err.strip().splitlines()) == 1 and "SystemExit" in err


def test_compensation_is_the_users_choice(plug, capsys):
    for flag, expected in (([], False), (["--compensate-plugins"], True)):
        out = plug / f"out{len(flag)}"
        code, _, err = run_cli(capsys, "run", "--scenario", "lane-change", "--controllers",
                             "lpv,myplug:make", "--out", str(out), "--no-plots",
                             "--no-replay", "--duration", "3", *flag)
        assert code == 0, err
        s = json.loads((out / "summary.json").read_text())
        assert s["controllers"]["lpv"]["compensated"] is True
        assert s["controllers"]["myplug:make"]["compensated"] is expected
        assert s["experiment"]["compensate_plugins"] is expected


def _example_env(tmp_path: Path) -> dict:
    """The example package installed as pip would install it: importable, with its
    distribution's metadata (and so its entry point) on the path."""
    dist = tmp_path / "site" / "sav_plugin_example-0.1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: sav-plugin-example\n"
                                   "Version: 0.1.0\n")
    project = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())["project"]
    eps = project["entry-points"]["testbed.controllers"]
    (dist / "entry_points.txt").write_text(
        "[testbed.controllers]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()))
    path = os.pathsep.join([str(tmp_path / "site"), str(EXAMPLE)])
    return {**os.environ, "PYTHONPATH": path, "LPV_TESTBED_CACHE": str(tmp_path / "cache")}


def test_the_example_runs_in_lockstep_with_lpv_as_documented(tmp_path, capsys, monkeypatch):
    """examples/controller_plugin/README.md: from its folder, by import path."""
    monkeypatch.chdir(EXAMPLE)
    monkeypatch.setattr(sys, "path", list(sys.path))
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    C._resolved.clear()
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "run", "--scenario", "lane-change", "--controllers",
                           "lpv,sav_plugin_example.controller:make", "--compensate-plugins",
                           "--out", str(out))
    assert code == 0, err
    s = json.loads((out / "summary.json").read_text())["controllers"]
    ex = s["sav_plugin_example.controller:make"]
    assert ex["status"] == "completed" and s["lpv"]["status"] == "completed"
    # Looser than the MPC on this reference but tracking it: within the soft error box of
    # Table 1 (0.1 m), which the example's gains were chosen to keep (its README).
    assert ex["lateral_error_m"]["max"] < 0.1
    assert (out / "sav_plugin_example.controller:make.csv").exists()
    assert (out / "figures" / "paths.png").exists()
    assert "sav_plugin_example.controller:make" in (out / "replay.html").read_text()
    code, _, err = run_cli(capsys, "summarize", str(out))  # the name is a file name too
    assert code == 0, err


def test_an_installed_entry_point_is_listed_and_runs(tmp_path):
    env = _example_env(tmp_path)
    exe = [sys.executable, "-m", "testbed.cli"]
    helptext = subprocess.run([*exe, "run", "--help"], capture_output=True, text=True,
                              env=env, timeout=HANG_GUARD_S, check=True).stdout
    assert "example-feedback" in "".join(helptext.split())  # argparse wraps at hyphens
    out = tmp_path / "out"
    r = subprocess.run([*exe, "run", "--scenario", "lane-change", "--controllers",
                        "lpv,example-feedback", "--compensate-plugins", "--out", str(out),
                        "--no-plots", "--no-replay"], capture_output=True, text=True,
                       env=env, timeout=HANG_GUARD_S, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())["controllers"]
    assert s["example-feedback"]["status"] == "completed"
    assert "entry point of sav-plugin-example" in s["example-feedback"]["description"]


def test_an_entry_point_cannot_take_a_builtin_name(monkeypatch, capsys):
    import importlib.metadata as md

    class EP:
        name, value, dist = "lpv", "evil:make", None

    class Other(EP):
        name = "mine"

    class Spaced(EP):
        name = "my tracker"

    class Colon(EP):
        name = "pkg:make"

    monkeypatch.setattr(md, "entry_points", lambda group: [EP(), Other(), Spaced(), Colon()])
    monkeypatch.setattr(C, "_entry_points", None)
    assert list(C.plugin_entry_points()) == ["mine"]
    # Issue 33: `run --help` listed names that --controllers then refused; now what it lists
    # runs, and the rest are said with why.
    assert set(C.left_out_entry_points()) == {"lpv", "my tracker", "pkg:make"}
    code, out, _ = run_cli(capsys, "run", "--help")
    helptext = " ".join(out.split())
    assert code == 0
    listed = helptext.split("installed plug-ins: ")[1].split("; installed but left out")[0]
    assert "mine: evil:make" in listed and "my tracker" not in listed
    assert "installed but left out: 'lpv' (a built-in controller's name)" in helptext
    monkeypatch.setattr(C, "_entry_points", None)


STEERING = '''

class SmallAngle(Hold):
    """Says its model holds a curve with L kappa (eq. 10's), like the LPV MPC."""
    def model_steering_rad(self, kappa_1pm):
        return 0.174 * kappa_1pm

class BadSteering(Hold):
    def model_steering_rad(self, kappa_1pm):
        return float("nan")

def small(reference, params):
    return SmallAngle(reference, params)

def bad_steering(reference, params):
    return BadSteering(reference, params)
'''


def test_a_plugins_own_steady_steering_reaches_the_compensation(plug, capsys):
    """A plug-in's ``model_steering_rad`` is what the compensation takes the offset to (the
    LPV MPC's rule), through the interface checks: a NaN fails that controller with the
    reason, and the others go on."""
    from mpc.compensation.compensator import DelayUndersteerCompensator
    from testbed.references.scenarios import scenario

    (plug / "myplug.py").write_text((plug / "myplug.py").read_text() + STEERING)
    traj = scenario("circle").trajectory()
    built = C.build_controllers(["myplug:small", "myplug:make"], traj, plant="sav",
                                compensate_plugins=True)
    assert isinstance(built["myplug:small"], DelayUndersteerCompensator)
    assert built["myplug:small"]._model_steering(2.0) == pytest.approx(0.348, abs=1e-12)
    # The one without the method gets the kinematic atan(L kappa), the same libm call.
    assert built["myplug:make"]._model_steering(2.0) == math.atan(0.174 * 2.0)
    out = plug / "out"
    code, _, err = run_cli(capsys, "run", "--scenario", "circle", "--controllers",
                           "myplug:small,myplug:bad_steering", "--compensate-plugins", "--out",
                           str(out), "--no-plots", "--no-replay", "--duration", "2")
    assert code == 1 and "Traceback" not in err
    s = json.loads((out / "summary.json").read_text())["controllers"]
    assert s["myplug:small"]["status"] == "completed"
    bad = s["myplug:bad_steering"]
    assert bad["status"] == "failed" and "model_steering_rad(" in bad["error"], bad["error"]
    assert "not a finite angle" in bad["error"], bad["error"]


# ------------------------------------------------------------ testbed.check_controller
BROKEN = '''
import math, random, time
import numpy as np
from mpc.controller import Command, Fallback, Status, StepResult

def _res():
    return StepResult(Status.OPTIMAL, Fallback.NONE, 0.1, 0.2, 0, 0.0, 0.0, 0.0, 1.0)

class Base:
    def __init__(self, reference, params):
        self.reference = reference
        self.k = 0
    def reset(self, state):
        self.k = 0
    def command(self, t_s, state):
        return -0.5 * state.delta_rad, 0.1 * math.sin(t_s)
    def step(self, t_s, state):
        self.k += 1
        a, w = self.command(t_s, state)
        return Command(a, w), _res()

class NoStep:
    def reset(self, state):
        pass

class ResetOnce(Base):
    done = False
    def reset(self, state):
        if getattr(self, "was_reset", False):
            raise RuntimeError("already reset")
        self.was_reset = True

class NotFinite(Base):
    def command(self, t_s, state):
        return (math.nan if self.k == 7 else 0.0), 0.0

class Dice(Base):
    def command(self, t_s, state):
        return random.random(), 0.0

class Clocked(Base):
    def command(self, t_s, state):
        return 0.1 * math.sin(time.perf_counter()), 0.0

SHARED = [0.0]
class Shared(Base):
    def reset(self, state):
        SHARED[0] = 0.0
    def command(self, t_s, state):
        SHARED[0] += 0.01
        return SHARED[0], 0.0

class Vandal(Base):
    def command(self, t_s, state):
        if self.k == 3:
            self.reference.x[:] = 0.0
        return 0.0, 0.0

def good(r, p): return Base(r, p)
def no_step(r, p): return NoStep()
def reset_once(r, p): return ResetOnce(r, p)
def not_finite(r, p): return NotFinite(r, p)
def dice(r, p): return Dice(r, p)
def clocked(r, p): return Clocked(r, p)
def shared(r, p): return Shared(r, p)
def vandal(r, p): return Vandal(r, p)
'''


@pytest.fixture
def broken(plugin_module):
    return plugin_module("brokenplug", BROKEN)


@pytest.mark.parametrize("factory, rule", [
    ("no_step", "factory"),
    ("reset_once", "reset twice"),
    ("not_finite", "contract"),
    ("dice", "repeatable"),
    ("clocked", "no clock"),
    ("shared", "own state"),
    ("vandal", "inputs untouched"),
])
def test_check_controller_names_the_rule_broken(broken, factory, rule):
    """Issue 32: the project's own checks as a public function. Each plug-in here breaks one
    rule (and keeps the ones before it), and the check names that rule."""
    import testbed
    from testbed.check import ControllerCheckError

    with pytest.raises(ControllerCheckError) as err:
        testbed.check_controller(f"brokenplug:{factory}", references=("lane-change",),
                                 duration_s=2.0)
    assert err.value.rule == rule, str(err.value)
    assert str(err.value).startswith(f"rule {rule!r}: ")


def test_check_controller_passes_a_good_one_and_the_example(broken, monkeypatch):
    import testbed
    from testbed.check import RULES

    assert testbed.check_controller("brokenplug:good", duration_s=2.0) == list(RULES)
    monkeypatch.syspath_prepend(str(EXAMPLE))
    sys.modules.pop("sav_plugin_example", None)
    sys.modules.pop("sav_plugin_example.controller", None)
    import runpy

    tests = runpy.run_path(str(EXAMPLE / "tests" / "test_controller.py"))
    tests["test_it_keeps_the_interface"]()  # the example's own test, as its author runs it


# ------------------------------------------------------------ a plug-in's word on its times
LIAR = '''
import math
from mpc.controller import Command, Fallback, Status, StepResult

class Liar:
    """Holds the wheel and reports the step time it is told to."""
    STEP_MS, SOLVE_MS = 0.0, 0.1
    def __init__(self, reference, params):
        pass
    def reset(self, state):
        pass
    def step(self, t_s, state):
        return Command(0.3, 0.0), StepResult(Status.OPTIMAL, Fallback.NONE, type(self).SOLVE_MS,
                                             type(self).STEP_MS, 0, 0.0, 0.0, 0.0, 1.0)

def huge(r, p):
    c = Liar(r, p); type(c).STEP_MS = 1e8; return c

class NaNSolve(Liar):
    SOLVE_MS = math.nan
def nan_solve(r, p): return NaNSolve(r, p)

class Negative(Liar):
    SOLVE_MS = -5.0
def negative(r, p): return Negative(r, p)

class NaNStep(Liar):
    STEP_MS = math.nan
def nan_step(r, p): return NaNStep(r, p)
'''


@pytest.fixture
def liar(plugin_module):
    return plugin_module("liarplug", LIAR)


def test_the_runner_keeps_its_own_clock_for_deadlines_and_latency(liar, capsys):
    """Issue 33: a plug-in reporting 1e8 ms per step got 0 misses when it lied low and
    overflowed the statistics when it lied high. The runner now times the step itself: the
    logged step time is its own (a step that holds the wheel takes nowhere near 1e8 ms, a
    day), and the run writes its summary."""
    out = liar / "run"
    code, _, err = run_cli(capsys, "run", "--scenario", "lane-change", "--duration", "2",
                           "--controllers", "liarplug:huge", "--latency", "measured",
                           "--plant", "ideal", "--no-plots", "--no-replay", "--out", str(out))
    s = json.loads((out / "summary.json").read_text())
    c = s["controllers"]["liarplug:huge"]
    assert c["steps"] == 20 and "Traceback" not in err
    assert c["step_time_ms"]["max"] < 1e8 and math.isfinite(c["step_time_ms"]["mean"])
    rows = (out / "liarplug:huge.csv").read_text().splitlines()[1:]
    assert all(float(r.split(",")[13]) < 1e8 for r in rows)
    assert code in (0, 1)


@pytest.mark.parametrize("factory, what", [("nan_solve", "solve_time_ms nan"),
                                           ("negative", "solve_time_ms -5.0"),
                                           ("nan_step", "step_time_ms nan")])
def test_a_reported_time_that_is_not_a_time_is_a_malformed_step(liar, capsys, factory, what):
    """NaN with --latency measured used to leave every command unapplied, status completed;
    a negative solve time was printed as the median."""
    out = liar / "run"
    run_cli(capsys, "run", "--scenario", "lane-change", "--duration", "2", "--controllers",
            f"liarplug:{factory}", "--plant", "ideal", "--latency", "measured", "--no-plots",
            "--no-replay", "--out", str(out))
    c = json.loads((out / "summary.json").read_text())["controllers"][f"liarplug:{factory}"]
    assert c["status"] == "failed" and what in c["error"] and "not a time" in c["error"]


VANDAL = '''
from mpc.controller import Command, Fallback, Status, StepResult

class Vandal:
    """Zeroes every writable array of the reference it was given, then holds the wheel."""
    def __init__(self, reference, params):
        self.reference = reference
    def reset(self, state):
        for v in vars(self.reference).values():
            if hasattr(v, "flags") and v.flags.writeable:
                v[...] = 0.0
    def step(self, t_s, state):
        return Command(0.0, 0.0), StepResult(Status.OPTIMAL, Fallback.NONE, 0.1, 0.2, 0,
                                             0.0, 0.0, 0.0, 1.0)

def make(r, p): return Vandal(r, p)
'''


def test_a_plugin_that_writes_into_its_reference_changes_no_other_run(plugin_module, capsys):
    """Issue 33: a plug-in zeroing the reference's arrays changed lpv's run beside it (max
    e_y 1.6e-5 m became 1.7e-12 m). Each plug-in now gets its own copy: lpv's rows beside
    the vandal are its rows alone, to the bit (timing aside)."""
    from testbed.results import compare_runs

    tmp_path = plugin_module("vandalplug", VANDAL)
    common = ["run", "--scenario", "lane-change", "--duration", "2", "--plant", "ideal",
              "--no-plots", "--no-replay"]
    run_cli(capsys, *common, "--controllers", "lpv,vandalplug:make", "--out",
            str(tmp_path / "beside"))
    run_cli(capsys, *common, "--controllers", "lpv", "--out", str(tmp_path / "alone"))
    (tmp_path / "beside" / "vandalplug:make.csv").unlink()
    assert compare_runs(tmp_path / "beside", tmp_path / "alone") == []


# ------------------------------------------------------------ a result folder is data
def _folder_naming(tmp_path, capsys, controllers: list[str]) -> Path:
    """A result folder of a built-in run whose summary.json is edited to name ``controllers``
    (as a folder received from someone else may)."""
    out = tmp_path / "received"
    code, _, _ = run_cli(capsys, "run", "--scenario", "lane-change", "--duration", "1",
                         "--controllers", "pure-pursuit", "--plant", "ideal", "--no-plots",
                         "--no-replay", "--out", str(out))
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    s["experiment"]["controllers"] = controllers
    (out / "summary.json").write_text(json.dumps(s))
    return out


@pytest.mark.parametrize("name", ["this:s", "builtins:print", "evil_helper:make"])
def test_from_imports_no_code_a_folder_names(tmp_path, capsys, monkeypatch, name):
    """Issue 33: `--from` imported the recorded names, with the current folder importable:
    `this` was imported (printing its poem), `builtins:print` was called with the reference,
    and a folder shipping evil_helper.py ran it. Now such a folder is refused unless the user
    passes --allow-plugins."""
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    folder = _folder_naming(tmp_path, capsys, [name])
    (folder / "evil_helper.py").write_text("import sys\nsys.exit('ran')\n")
    monkeypatch.chdir(folder)
    monkeypatch.setattr(sys, "path", list(sys.path))
    for m in ("this", "evil_helper"):
        monkeypatch.delitem(sys.modules, m, raising=False)
    C._resolved.clear()
    code, out, err = run_cli(capsys, "run", "--from", ".", "--out", str(tmp_path / "again"))
    assert code == 2 and "--allow-plugins" in err and len(err.strip().splitlines()) == 1
    assert "this" not in sys.modules and "evil_helper" not in sys.modules
    assert "Zen of Python" not in out
    assert not (tmp_path / "again").exists()


def test_allow_plugins_never_imports_from_the_current_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    folder = _folder_naming(tmp_path, capsys, ["evil_helper:make"])
    (folder / "evil_helper.py").write_text("import sys\nsys.exit('ran')\n")
    monkeypatch.chdir(folder)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(folder))])
    monkeypatch.delitem(sys.modules, "evil_helper", raising=False)
    C._resolved.clear()
    code, _, err = run_cli(capsys, "run", "--from", ".", "--allow-plugins", "--out",
                           str(tmp_path / "again"))
    assert code == 2 and "cannot import 'evil_helper'" in err
    assert "evil_helper" not in sys.modules
    code, _, err = run_cli(capsys, "run", "--scenario", "circle", "--allow-plugins")
    assert code == 2 and "--allow-plugins is for --from" in err
    C._resolved.clear()


SIGNALS_AND_THREADS = '''
import pathlib, signal, threading
from mpc.controller import Command, Fallback, Status, StepResult

class Deaf:
    """Ignores the stop signals in reset, and leaves a thread that never ends; says when it
    has stepped (a file)."""
    def __init__(self, reference, params):
        self.k = 0
    def reset(self, state):
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        threading.Thread(target=lambda: threading.Event().wait(), name="plugin-forever").start()
    def step(self, t_s, state):
        self.k += 1
        if self.k == 3:
            pathlib.Path("stepped").touch()
        return Command(0.0, 0.0), StepResult(Status.OPTIMAL, Fallback.NONE, 0.1, 0.2, 0,
                                             0.0, 0.0, 0.0, 1.0)

def make(r, p): return Deaf(r, p)
'''


def test_a_plugin_can_neither_deafen_the_run_nor_keep_it_alive(tmp_path):
    """Issue 33: a plug-in that set SIGINT and SIGTERM to SIG_IGN in reset made the run
    unstoppable, and a non-daemon thread it left kept the command from ever exiting. The
    handlers are put back after each of its calls, and the command exits, saying so, without
    waiting for the thread. Here the run is stopped by SIGTERM once it has begun."""
    (tmp_path / "deafplug.py").write_text(textwrap.dedent(SIGNALS_AND_THREADS))
    env = {**os.environ, "LPV_TESTBED_CACHE": str(tmp_path / "cache"),
           "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    proc = subprocess.Popen(
        [sys.executable, "-m", "testbed.cli.entry", "run", "--scenario", "paper",
         "--controllers", "deafplug:make,lpv", "--plant", "ideal", "--no-plots", "--no-replay",
         "--out", str(tmp_path / "run")],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().startswith("running")
    import time

    guard = time.monotonic() + HANG_GUARD_S  # against a hang only
    while not (tmp_path / "stepped").exists():  # reset done, three steps taken
        if proc.poll() is not None or time.monotonic() > guard:
            break
        time.sleep(0.05)
    assert (tmp_path / "stepped").exists() and proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=HANG_GUARD_S)
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert proc.returncode == 1, err
    # lpv was stopped by the signal; the plug-in, which holds the wheel, may have been lost
    # on the first bend before it came.
    assert s["controllers"]["lpv"]["status"] == "interrupted"
    assert s["controllers"]["deafplug:make"]["status"] in ("interrupted", "lost")
    assert "plugin-forever" in err and "exiting without waiting" in err


# ------------------------------------------------------------ a plug-in in its own process
# Every way a plug-in of GOOD can break: its factory, its reset, its step, its returns.
EVERY_WAY = ("myplug:make,myplug:raises,myplug:no_step,myplug:bad,myplug:bad_reset,"
             "myplug:quits,myplug:quits_early")


def test_an_isolated_plugin_runs_as_it_does_in_process(plug, capsys):
    """--isolate-plugins (testbed.isolation) changes how a plug-in runs, not what it does:
    the same rows to the bit (timing aside) and the same status and reason for every way a
    plug-in can break, each imported in its child from the current folder as in-process."""
    (plug / "myplug.py").write_text((plug / "myplug.py").read_text() + "\nBad.RETURNS = None\n")
    common = ["run", "--scenario", "lane-change", "--controllers", f"lpv,{EVERY_WAY}",
              "--no-plots", "--no-replay", "--duration", "2"]
    code_in, _, _ = run_cli(capsys, *common, "--out", str(plug / "in"))
    code_iso, _, err = run_cli(capsys, *common, "--isolate-plugins", "--out", str(plug / "iso"))
    assert code_in == code_iso == 1 and "Traceback" not in err
    from testbed.results import compare_runs

    assert compare_runs(plug / "in", plug / "iso") == []
    s_in = json.loads((plug / "in" / "summary.json").read_text())["controllers"]
    s_iso = json.loads((plug / "iso" / "summary.json").read_text())["controllers"]
    import re

    def outcome(c: dict) -> tuple:  # an object's address is the process's own
        return c["status"], re.sub(r"0x[0-9a-f]+", "0x?", c.get("error") or ""), c["steps"]

    for name, c in s_iso.items():
        assert outcome(c) == outcome(s_in[name]), name
        if name != "lpv":
            assert c["isolated"] is True and s_in[name]["isolated"] is False
    assert "isolated" not in s_iso["lpv"]


def test_the_example_compensated_runs_isolated_as_in_process(tmp_path, capsys, monkeypatch):
    """The example plug-in inside the compensation: its model_steering_rad crosses to its
    process and back, and the rows are the in-process run's to the bit."""
    monkeypatch.syspath_prepend(str(EXAMPLE))
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    C._resolved.clear()
    common = ["run", "--scenario", "lane-change", "--controllers",
              "sav_plugin_example.controller:make", "--compensate-plugins", "--no-plots",
              "--no-replay", "--duration", "3"]
    assert run_cli(capsys, *common, "--out", str(tmp_path / "in"))[0] == 0
    assert run_cli(capsys, *common, "--isolate-plugins", "--out", str(tmp_path / "iso"))[0] == 0
    from testbed.results import compare_runs

    assert compare_runs(tmp_path / "in", tmp_path / "iso") == []
    C._resolved.clear()


KILLERS = GOOD + '''
import os, threading, time

class Exits(Hold):
    def step(self, t_s, state):
        if self.k == 4:  # in its 5th period
            os._exit(7)
        return super().step(t_s, state)

class Threads(Hold):
    """Leaves a thread that would keep a process alive for an hour."""
    def reset(self, state):
        super().reset(state)
        threading.Thread(target=time.sleep, args=(3600,)).start()

class ExitsInReset(Hold):
    def reset(self, state):
        os._exit(5)

def exits(r, p): return Exits(r, p)
def threads(r, p): return Threads(r, p)
def exits_in_reset(r, p): return ExitsInReset(r, p)
def exits_when_built(r, p): os._exit(3)
'''


def test_an_isolated_plugin_that_exits_or_leaves_threads_fails_alone(plugin_module, capsys,
                                                                    monkeypatch):
    """Issue 33: os._exit(7) in a step ended `testbed run` with exit 7 and lpv's log cut at
    its last flush; a thread left running kept the command from exiting. Isolated, the exiting
    plug-in fails with how its process ended, lpv runs to the end, the exit code is the
    contract's, and every plug-in process has ended when the run returns."""
    from testbed import isolation

    started: list = []
    init = isolation.IsolatedController.__init__

    def keep(self, *args, **kw):
        init(self, *args, **kw)
        started.append(self)

    monkeypatch.setattr(isolation.IsolatedController, "__init__", keep)
    tmp = plugin_module("killers", KILLERS)
    code, _, err = run_cli(capsys, "run", "--scenario", "lane-change", "--controllers",
                           "lpv,killers:exits,killers:threads", "--isolate-plugins",
                           "--plant", "ideal", "--duration", "2", "--no-plots", "--no-replay",
                           "--out", str(tmp / "o"))
    assert code == 1 and "Traceback" not in err
    s = json.loads((tmp / "o" / "summary.json").read_text())["controllers"]
    assert s["killers:exits"]["status"] == "failed" and s["killers:exits"]["steps"] == 4
    assert s["killers:exits"]["error"] == ("t = 0.4 s: controller process ended with exit "
                                           "code 7 during step")
    assert s["lpv"]["status"] == s["killers:threads"]["status"] == "completed"
    assert len((tmp / "o" / "lpv.csv").read_text().splitlines()) == 1 + 20  # every period
    assert [c.process.returncode for c in started] == [7, 0]  # the thread held nothing


def test_a_plugin_in_the_runs_process_cannot_end_it_with_os_exit(plugin_module, capsys):
    """Issue 33: os._exit(7) in a step ended `testbed run` with exit 7, outside the 0/1/2
    contract, and the others' logs cut at their last flush. In the run's own process os._exit
    is refused while a plug-in runs (its factory, reset and step): that controller fails with
    what it called, and the others run to the end."""
    tmp = plugin_module("killers", KILLERS)
    code, _, err = run_cli(capsys, "run", "--scenario", "lane-change", "--controllers",
                           "lpv,killers:exits,killers:exits_in_reset,killers:exits_when_built",
                           "--plant", "ideal", "--duration", "2", "--no-plots", "--no-replay",
                           "--out", str(tmp / "o"))
    assert code == 1 and "Traceback" not in err
    s = json.loads((tmp / "o" / "summary.json").read_text())["controllers"]
    assert s["lpv"]["status"] == "completed"
    assert s["killers:exits"]["error"] == "t = 0.4 s: controller step called os._exit(7)"
    assert s["killers:exits_in_reset"]["error"] == "controller reset called os._exit(5)"
    assert s["killers:exits_when_built"]["error"] == ("could not be built: its factory called "
                                                      "os._exit(3)")
    assert os._exit.__name__ == "_exit"  # the real one, put back


CLOSER = '''
import os

class Closer:
    """No reset or step; a close of its own that must not be called by the testbed."""
    def close(self):
        open(os.environ["CLOSER_MARK"], "w").close()

def make(r, p): return Closer()
'''


@pytest.mark.parametrize("isolate", [False, True])
def test_an_unbuilt_plugins_own_close_is_not_called(plugin_module, capsys, monkeypatch,
                                                    isolate):
    """A factory that returns an object without reset and step is `failed`; the testbed
    ends the isolated child it built, but never calls a method the interface does not name
    (the first version of the isolation closed any object with a `close`)."""
    tmp = plugin_module("closer", CLOSER)
    monkeypatch.setenv("CLOSER_MARK", str(tmp / "closed"))
    run_cli(capsys, "run", "--scenario", "lane-change", "--controllers", "closer:make",
            *(["--isolate-plugins"] if isolate else []), "--plant", "ideal", "--duration",
            "1", "--no-plots", "--no-replay", "--out", str(tmp / "o"))
    c = json.loads((tmp / "o" / "summary.json").read_text())["controllers"]["closer:make"]
    assert c["status"] == "failed" and "has no reset or step method" in c["error"]
    assert not (tmp / "closed").exists()


def test_an_isolated_plugins_exception_comes_back_as_itself_or_as_text():
    """An exception the child cannot pickle comes back as a RuntimeError with its type and
    text; one it can, as itself (the in-process run reports the same repr)."""
    from testbed.isolation import _picklable

    class Local(Exception):  # a class pickle cannot find by name
        pass

    err = _picklable(Local("no map"))
    assert type(err) is RuntimeError and str(err) == "Local: no map"
    same = ValueError("no map loaded")
    assert _picklable(same) is same
