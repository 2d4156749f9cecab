"""What a new user tripped on in the first hour (issue 32): a Ctrl-C that cost the figures, a
folder left empty, a solver interrupted inside CasADi, figures that could not be redrawn."""

from __future__ import annotations

import json
import os
import signal
import textwrap

import numpy as np
import pytest

from testbed.signals import STOP, handling
from tests.conftest import run_cli

SELF_SIGNAL = '''
import os, signal
from mpc.controller import Command, Fallback, Status, StepResult

class Signals:
    """Holds the car and sends its own process SIGINT at its 15th step, as a Ctrl-C would."""
    def __init__(self, reference, params):
        self.k = 0
    def reset(self, state):
        self.k = 0
    def step(self, t_s, state):
        self.k += 1
        if self.k == 15:
            os.kill(os.getpid(), signal.SIGINT)
        return Command(0.0, 0.0), StepResult(Status.OPTIMAL, Fallback.NONE, 0.1, 0.2, 0,
                                             0.0, 0.0, 0.0, 1.0)

def make(reference, params):
    return Signals(reference, params)
'''


@pytest.fixture
def ctrl_c(plugin_module):
    """A plug-in `ctrlc:make` that interrupts its own run at its 15th period."""
    return plugin_module("ctrlc", SELF_SIGNAL)


def test_one_ctrl_c_while_driving_keeps_the_figures_and_the_replay(ctrl_c, capfd):
    """fd4635c skipped both on any first signal; only a signal during the writing may."""
    out = ctrl_c / "out"
    code, _, _ = run_cli(capfd, "run", "--scenario", "lane-change", "--controllers",
                         "lpv,nmpc,ctrlc:make", "--out", str(out))
    assert code == 1  # interrupted
    s = json.loads((out / "summary.json").read_text())
    assert {c["status"] for c in s["controllers"].values()} == {"interrupted"}
    # It stopped at the end of the period the signal came in (the 15th), not in a solver:
    # no controller counts a failed solve for it.
    for c in s["controllers"].values():
        assert c["steps"] == 15 and c["solver_failures"] == 0
    figures = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert len(figures) == 6, figures
    assert (out / "replay.html").stat().st_size > 0


def test_a_signal_inside_a_casadi_solve_while_driving_costs_no_solve(capfd):
    """A signal that lands while IPOPT runs (here sent from the objective's own evaluation):
    in the run's phase it only sets the flag, so CasADi neither fails the solve nor prints
    its KeyboardInterruptException warning; before the run (the loading phase) it still
    stops the program."""
    import casadi as ca

    class Kick(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.sent = False
            self.construct("kick", {"enable_fd": True})

        def eval(self, arg):
            if not self.sent:
                self.sent = True
                os.kill(os.getpid(), signal.SIGINT)
            return [arg[0] ** 2]

    kick = Kick()
    x = ca.MX.sym("x")
    solver = ca.nlpsol("s", "ipopt", {"x": x, "f": kick(x - 1.0)},
                       {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes",
                        "ipopt.hessian_approximation": "limited-memory"})
    with handling():
        STOP.defer()
        solver(x0=3.0)
        stats = solver.stats()
        assert STOP.requested
    assert stats["success"], stats["return_status"]
    assert "KeyboardInterrupt" not in capfd.readouterr().err
    with handling():  # the loading phase (fd4635c's only one): the same signal fails the solve
        kick.sent = False
        try:
            solver(x0=3.0)
            failed = not solver.stats()["success"]
        except (KeyboardInterrupt, RuntimeError):
            failed = True
    assert failed
    capfd.readouterr()


def test_a_second_signal_while_driving_stops_at_once_and_one_while_writing_is_only_noted():
    with handling():
        STOP.defer()
        os.kill(os.getpid(), signal.SIGINT)  # the first: noted only
        assert STOP.requested and not STOP.since_hold
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)  # the second: a step that never ends
        STOP.hold()
        assert not STOP.since_hold
        os.kill(os.getpid(), signal.SIGTERM)
        assert STOP.since_hold


def test_a_folder_made_for_a_run_that_wrote_nothing_is_removed(tmp_path):
    from testbed.output.outdir import claim

    made = tmp_path / "new" / "run"
    with pytest.raises(KeyboardInterrupt), claim(made, "x", False):
        raise KeyboardInterrupt  # a Ctrl-C while the controllers were built
    assert not made.exists() and made.parent.exists()
    given = tmp_path / "empty"
    given.mkdir()  # the user's own folder stays, empty as it was
    with claim(given, "x", False):
        pass
    assert given.is_dir() and not list(given.iterdir())
    kept = tmp_path / "kept"
    with claim(kept, "x", False) as folder:
        (folder.path / "summary.json").write_text("{}")
    assert (kept / "summary.json").exists()


# ---------------------------------------------------------------- testbed plot, titles
def test_plot_redraws_a_folder_byte_for_byte_with_the_perturbation_in_the_title(
        tmp_path, monkeypatch, capsys):
    """`testbed plot DIR` draws from the folder alone what the run drew (fd4635c had no such
    command); the title says the run was perturbed, and with which seed."""
    from testbed.figures.plots import FIGURES

    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "run"
    code, _, _ = run_cli(capsys, "run", "--scenario", "lane-change", "--duration", "4",
                         "--controllers", "lpv,stanley", "--perturb",
                         "tyre_stiffness=0.6,noise=1", "--seed", "2", "--no-replay", "--out",
                         str(out))
    assert code == 0
    drawn = {f: (out / "figures" / f"{f}.png").read_bytes() for f in FIGURES}
    for f in FIGURES:
        (out / "figures" / f"{f}.png").unlink()
    code, text, _ = run_cli(capsys, "plot", str(out), "--only", "paths,errors")
    assert code == 0 and text.count("wrote") == 2
    assert sorted(p.stem for p in (out / "figures").glob("*.png")) == ["errors", "paths"]
    code, _, _ = run_cli(capsys, "plot", str(out))
    assert code == 0
    for f in FIGURES:
        assert (out / "figures" / f"{f}.png").read_bytes() == drawn[f], f
    from testbed.results import run_title

    title = run_title(json.loads((out / "summary.json").read_text()))
    assert title == "lane-change, sav plant; perturb tyre_stiffness=0.6,noise=1, seed 2"


@pytest.mark.parametrize("argv, line", [
    (["plot", "nowhere"], "nowhere: not a result folder"),
    (["plot", ".", "--only", "pths"], "unknown figure 'pths' (did you mean 'paths'"),
    (["plot", ".", "--only", ","], "--only: give one or more figure names"),
])
def test_plot_refuses_in_one_line(capsys, tmp_path, monkeypatch, argv, line):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(capsys, *argv)
    assert code == 2 and line in err and len(err.strip().splitlines()) == 1


# ---------------------------------------------------------------- did you mean
@pytest.mark.parametrize("argv, usage, hint", [
    (["run", "--sceanrio", "paper"], "usage: testbed run", "did you mean '--scenario'?"),
    (["run", "--scenario", "pape"], "usage: testbed run", "did you mean 'paper'?"),
    (["rnu"], "usage: testbed [-h]", "did you mean 'run'?"),
    (["sweep", "c.toml", "--workres", "2"], "usage: testbed sweep", "did you mean '--workers'?"),
])
def test_a_misspelt_option_gets_its_commands_usage_and_a_guess(capsys, argv, usage, hint):
    code, _, err = run_cli(capsys, *argv)
    assert code == 2 and err.startswith(usage) and hint in err.splitlines()[-1]


@pytest.mark.parametrize("argv, hint", [
    (["run", "--controllers", "lvp"], "did you mean 'lpv'?"),
    (["run", "--controllers", "lpv,stanly"], "did you mean 'stanley'?"),
    (["run", "--perturb", "tyre=0.8"], "did you mean 'tyre_stiffness'?"),
    (["run", "--perturb", "mas=1.2"], "did you mean 'mass'?"),
])
def test_a_misspelt_value_gets_a_guess(capsys, argv, hint):
    code, _, err = run_cli(capsys, *argv)
    assert code == 2 and hint in err and len(err.strip().splitlines()) == 1


def test_no_guess_for_a_name_like_nothing_known():
    from testbed.suggest import did_you_mean

    assert did_you_mean("zzzz", ["paper", "circle"]) == ""


# ---------------------------------------------------------------- silent waits, help
def test_every_option_of_every_command_says_what_it_does():
    """fd4635c's `bench --help` had no text for --scenario, --repeats, --duration."""
    from testbed.cli.commands import build_parser

    parser = build_parser()
    sub = parser.subcommands
    missing = [f"{name} {'/'.join(a.option_strings) or a.dest}"
               for name, p in sub.choices.items() for a in p._actions
               if a.help is None and a.dest != "help"]
    assert not missing, missing


def test_the_bench_timing_ticks_every_step_it_times():
    """The bench's progress bar counts the steps: repeats x states x controllers."""
    from mpc.controller import State
    from testbed.cli.bench import time_on_states
    from tests.test_plugins import GOOD

    plugin: dict = {}
    exec(textwrap.dedent(GOOD), plugin)  # the plug-in tests' wheel-holding controller

    def hold():
        return plugin["make"](None, None)

    states = [State(0.0, 0.0, 0.0, 1.0, 0.0)] * 73  # a block and a part of one
    ticks: list[int] = []
    time_on_states({"a": hold, "b": hold}, states, 2, 0.1, tick=ticks.append)
    assert sum(ticks) == 2 * 73 * 2 and max(ticks) == 50


def test_the_sweep_bar_has_no_stray_comma():
    import io

    from testbed.output.console import _SweepBar

    bar = _SweepBar(10, 2, file=io.StringIO())
    bar.update(3, 1)
    line = bar.line()
    assert "| 1 failed, 2 running [" in line and "| ," not in line


# ---------------------------------------------------------------- float noise
def test_a_value_at_the_floats_noise_prints_as_zero(capsys):
    """fd4635c printed 4.81e-21 cm of lateral error on the ideal plant."""
    from testbed.output.console import _fmt

    assert _fmt(4.81e-21, 100, 3) == "0" and _fmt(-3e-12, 100, 3) == "0"
    assert _fmt(1.6e-5, 100, 3) == "0.0016"  # 16 µm is a measurement: kept


def test_the_replays_readout_never_says_minus_zero():
    import re
    import shutil
    import subprocess
    from pathlib import Path

    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed (the replay's own formatting is JavaScript)")
    js = (Path(__file__).parents[1] / "testbed/figures/replay_assets/replay.js").read_text()
    fmt = re.search(r"  function fmt\(x, digits\) \{.*?\n  \}\n", js, re.S).group(0)
    out = subprocess.run(
        [node, "-e", fmt + "console.log([fmt(-0.001, 2), fmt(-0.0, 3), fmt(-0.006, 2), "
                           "fmt(0.004, 2), fmt(NaN, 2), fmt(-0.0004, 0)].join(' '))"],
        capture_output=True, text=True, check=True).stdout.split()
    assert out == ["0.00", "0.000", "-0.01", "0.00", "-", "0"]


def test_the_gym_time_is_a_whole_number_of_periods():
    gym = pytest.importorskip("gymnasium")
    from testbed.gym_env import register

    register()
    env = gym.make("testbed/SAVTracking-v0", scenario="lane-change")
    env.reset(seed=0)
    for _ in range(3):
        *_, info = env.step(env.action_space.sample() * 0)
    assert info["t_s"] == 0.3  # 3 * 0.1 is 0.30000000000000004 in floats
    env.close()


# ---------------------------------------------------------------- beyond the plant
def test_a_reference_beyond_the_steering_marks_every_status(tmp_path, monkeypatch, capsys):
    """A circle of 0.42 m at 1 m/s asks 117 % of the tightest steady turn this car holds at
    that speed (testbed.grip, measured on the plant): fd4635c warned before the run, then
    printed "completed" for a car 11-18 cm off. Every status now carries the caveat, in the
    table, after it, in the figures' title and the replay's subtitle."""

    from testbed.figures.replay import load_run
    from testbed.results import run_title

    th = np.linspace(0.0, 2.0 * np.pi, 200)[:-1]
    ref = tmp_path / "tight.csv"
    ref.write_text("x_m,y_m\n" + "".join(f"{0.42 * np.sin(a):.6f},{0.42 * (1 - np.cos(a)):.6f}\n"
                                         for a in th))
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "run"
    code, text, err = run_cli(capsys, "run", "--trajectory", str(ref), "--closed", "--laps", "2",
                              "--speed", "1.0", "--duration", "3", "--controllers",
                              "pure-pursuit", "--no-plots", "--out", str(out))
    s = json.loads((out / "summary.json").read_text())
    assert s["steering"]["share"] > 1.0 and s["steering"]["warning"]
    status = s["controllers"]["pure-pursuit"]["status"]
    assert f"{status}*" in text and "*: every status is on a reference beyond this plant" in text
    assert err.strip().splitlines()[-1].startswith(
        "testbed run: warning: the statuses above are on a reference beyond this plant")
    assert run_title(s).endswith("beyond this plant's steering")
    assert "beyond this plant's steering" in load_run(out).subtitle
    assert code in (0, 1)  # completed or lost: the caveat is the point, not the verdict


# ---------------------------------------------------------------- generated docs
def test_the_certify_block_of_the_docs_is_what_certify_prints(capsys):
    """docs/lpv_mpc.md showed a key the shipped certificate no longer had: the block is now
    written by scripts/make_certificates.py --write, and held here to the command."""
    from pathlib import Path

    from testbed.output.docblocks import BLOCK

    doc = (Path(__file__).parents[1] / "docs" / "lpv_mpc.md").read_text(encoding="utf-8")
    blocks = {m.group(1): m.group(0) for m in BLOCK.finditer(doc)}
    code, out, _ = run_cli(capsys, "certify")
    assert code == 0
    expected = f"```\n$ testbed certify\n{out.rstrip()}\n```"
    assert expected in blocks["scripts/make_certificates.py"], "run make_certificates --write"


# ---------------------------------------------------------------- figures a user reads
@pytest.fixture
def drawn(monkeypatch):
    """The figures plot_run and plot_reference draw, kept open (not saved) for a look."""
    import testbed.figures.plots as plots

    figs: dict[str, object] = {}
    close = plots.plt.close

    def keep(fig, path, **kw):
        figs[path.name if hasattr(path, "name") else str(path)] = fig

    monkeypatch.setattr(plots, "save_figure", keep)
    monkeypatch.setattr(plots.plt, "close", lambda fig: None)
    yield figs
    for f in figs.values():
        close(f)


def _run_rows(n_controllers: int):
    """Log rows of ``n_controllers`` cars on lane-change, all on one line."""
    from testbed.experiment import Experiment, run_experiment

    setup, runs = run_experiment(Experiment(scenario="lane-change", controllers=("lpv",),
                                            plant="ideal", duration_s=4.0))
    rows = runs["lpv"].rows
    return setup.trajectory, {f"c{k}": list(rows) for k in range(n_controllers)}


def test_run_figures_label_zooms_keep_legends_off_the_data_and_tell_cars_apart(drawn, tmp_path):
    """fd4635c: the zooms had no axis labels, their dashed reference was in no legend, the
    legends sat on the data (the 0.3 rad steering peak on paper), two cars on one line hid
    each other, and the 4th and 6th colours (tab10's red and brown) were alike."""
    from testbed.figures.plots import plot_run

    traj, rows = _run_rows(6)  # six cars exactly on one line
    plot_run(traj, rows, tmp_path, title="t")
    paths = drawn["paths.png"]
    zooms = [a for a in paths.axes if a.get_title().startswith(("A:", "B:"))]
    assert zooms and all(a.get_xlabel() == "x (m)" and a.get_ylabel() == "y (m)" for a in zooms)
    labels = [t.get_text() for leg in paths.legends for t in leg.get_texts()]
    assert "reference, in the zooms" in labels
    for name in ("speed_steering.png", "errors.png", "inputs.png", "solve_time.png"):
        fig = drawn[name]
        fig.canvas.draw()
        for a in fig.axes:
            leg = a.get_legend()
            if leg is not None:  # beside the axis, never over its data
                assert leg.get_window_extent().x0 >= a.get_window_extent().x1 - 1, name
    lines = [ln for ln in drawn["errors.png"].axes[0].get_lines() if ln.get_label() in rows]
    styles = [(ln.get_linestyle(), ln.get_color()) for ln in lines]
    assert len(set(styles)) == 6  # each car its own colour and dash: one over another shows
    lab = [_cie_lab(c) for _, c in styles]
    delta = {(i, j): float(np.linalg.norm(lab[i] - lab[j])) for i in range(6) for j in range(i)}
    # CIE76 colour differences: tab10's closest pair among its first five (blue and purple)
    # is 38.2 apart, its red and brown (the 4th and 6th, reported alike as thin lines) 52.7;
    # the 6th is now tab10's cyan, 119 from the red.
    assert min(delta.values()) >= 38.0 and delta[(5, 3)] > 100.0, delta


def _cie_lab(colour: str) -> np.ndarray:
    """sRGB to CIE L*a*b* (D65), for colour differences as people see them."""
    import matplotlib.colors as mcolors

    rgb = np.array(mcolors.to_rgb(colour))
    lin = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722],
                  [0.0193, 0.1192, 0.9505]])
    xyz = m @ lin / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def test_the_reference_figure_has_one_unit_per_axis_and_every_limit_in_a_legend(drawn, tmp_path):
    """fd4635c's `trajectory --plot` drew m/s and m/s^2 on one axis, and its envelope lines
    and ±0.7 rad bands were in no legend."""
    from mpc.reference.feasibility import check_feasibility
    from testbed.figures.plots import plot_reference
    from testbed.references.scenarios import scenario

    traj = scenario("paper").trajectory()
    plot_reference(traj, check_feasibility(traj), tmp_path / "ref.png")
    fig = drawn["ref.png"]
    units = [a.get_ylabel() for a in fig.axes if a.get_legend() is not None]
    assert units == ["κ (1/m)", "v (m/s)", "a (m/s²)", "δ (rad)", "w_δ (rad/s)"]
    text = " ".join(t.get_text() for a in fig.axes if a.get_legend()
                    for t in a.get_legend().get_texts())
    for limit in ("envelope |κ|", "identified range", "|a| ≤", "|v² κ| ≤",
                  "beyond the steering limit ±0.7 rad", "envelope |w_δ|"):
        assert limit in text, limit
