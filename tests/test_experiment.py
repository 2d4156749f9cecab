"""testbed.experiment: one record of a run, plain data, repeatable from its own folder."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from testbed.experiment import Experiment, params_changes, prepare
from testbed.output.csvio import InputError
from testbed.results import compare_runs
from tests.conftest import run_cli, run_folder

REPO = Path(__file__).resolve().parents[1]


def test_an_experiment_round_trips_through_json():
    exp = Experiment(trajectory="examples/hairpin.csv", reference_options={"speed": 1.2},
                     controllers=("lpv",), params="table1",
                     params_changes={"q": [1.0, 2.0, 3.0, 4.0]}, plant="ideal",
                     compensation=False, perturb={"noise": 0.5}, latency=12.0,
                     duration_s=3.0, seed=7)
    back = Experiment.from_json(exp.to_json())
    assert back == exp
    # JSON has no tuples: a parameter vector comes back as the tuple MPCParams holds.
    assert back.params_changes["q"] == (1.0, 2.0, 3.0, 4.0)
    assert back.scenario is None  # a trajectory file names the reference, not a scenario


@pytest.mark.parametrize("text, words", [
    ('{"scenario": "paper", "colour": "red"}', "unknown field(s) colour"),
    ('[1, 2]', "not an experiment"),
    ('{"scenario": ', "not valid JSON"),
    ('{"reference_options": {"sped": 1}}', "unknown reference option"),
])
def test_a_malformed_experiment_is_one_line(text, words):
    with pytest.raises(InputError, match=None) as info:
        Experiment.from_json(text, "x.json")
    assert words in str(info.value) and "\n" not in str(info.value)


def test_prepare_refuses_a_controller_period_that_is_not_the_plants():
    from mpc.params import TUNED

    exp = Experiment(scenario="lane-change", controllers=("lpv",), plant="ideal",
                     params_changes={"ts": TUNED.ts / 2})
    with pytest.raises(InputError, match="period"):
        prepare(exp)


def test_params_changes_names_only_what_differs():
    from mpc.params import TUNED

    assert params_changes(TUNED) == {}
    assert params_changes(TUNED.with_(gamma=3.0)) == {"gamma": 3.0}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A run of a reference file, its folder recording the experiment and the file's copy."""
    src = tmp_path_factory.mktemp("src") / "hairpin.csv"
    shutil.copy(REPO / "examples" / "hairpin.csv", src)
    out = run_folder(tmp_path_factory, "--trajectory", str(src), "--speed", "1.0",
                     "--duration", "2", "--controllers", "lpv", "--plant", "ideal", "--seed", "3",
                     "--perturb", "noise=0.5", "--no-plots", "--no-replay")
    src.unlink()  # --from must not need the original file
    return out


def test_the_result_folder_records_its_experiment(recorded):
    s = json.loads((recorded / "summary.json").read_text())
    exp = Experiment.from_dict(s["experiment"])
    assert exp.controllers == ("lpv",) and exp.plant == "ideal" and exp.seed == 3
    assert exp.perturb == {"noise": 0.5} and exp.duration_s == 2.0
    assert exp.reference_options == {"speed": 1.0}
    assert (recorded / "input.csv").read_bytes() == (REPO / "examples" / "hairpin.csv"
                                                     ).read_bytes()


def test_from_repeats_the_run_bit_identically(recorded, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    again = tmp_path / "again"
    code, _, err = run_cli(capsys, "run", "--from", str(recorded), "--out", str(again),
                           "--no-plots", "--no-replay")
    assert code == 0, err
    # Timing columns aside, every byte of every controller's CSV: a seeded run is
    # deterministic, and the noise's seed is part of the record.
    assert compare_runs(recorded, again) == []


def test_from_refuses_shaping_options_and_foreign_folders(recorded, tmp_path, capsys):
    code, _, err = run_cli(capsys, "run", "--from", str(recorded), "--seed", "4",
                           "--out", str(tmp_path / "x"))
    assert code == 2 and "--seed" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli(capsys, "run", "--from", str(tmp_path), "--out",
                           str(tmp_path / "y"))
    assert code == 2 and "no summary.json" in err


def test_the_comparison_sees_a_different_run(recorded, tmp_path, capsys, monkeypatch):
    """The check above can fail: another noise seed gives other rows."""
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    other = tmp_path / "other"
    code, _, err = run_cli(capsys, "run", "--trajectory", str(recorded / "input.csv"),
                           "--speed", "1.0", "--duration", "2", "--controllers", "lpv",
                           "--plant", "ideal", "--seed", "4", "--perturb", "noise=0.5",
                           "--out", str(other), "--no-plots", "--no-replay")
    assert code == 0, err
    diffs = compare_runs(recorded, other)
    assert len(diffs) == 1 and diffs[0].startswith("lpv.csv: line 2 differs")


@pytest.mark.parametrize("exp", [
    Experiment(),
    Experiment(scenario="hairpin", controllers=("lpv", "pure-pursuit"), plant="ideal",
               params="table1", compensation=False, perturb={"mass": 1.2, "noise": 0.5},
               latency="measured", duration_s=7.5, seed=3),
    Experiment(scenario="chicane", controllers=("stanley",), compensate_plugins=True,
               latency=12.0),
], ids=["default", "everything", "plugins-compensated"])
def test_command_line_repeats_the_experiment(exp):
    """The `testbed run` line a campaign's results.csv gives for a cell, parsed back by the
    command line, is the same experiment."""
    import shlex

    from testbed.cli.commands import build_parser
    from testbed.cli.run import experiment_from_args
    from testbed.experiment import command_line

    argv = shlex.split(command_line(exp))
    assert argv[:2] == ["testbed", "run"]
    defaults = vars(build_parser().parse_args(["run"]))
    assert experiment_from_args(build_parser().parse_args(argv[1:]), defaults) == exp


@pytest.mark.parametrize("changes, field", [
    ({"duration_s": -5}, "duration_s: -5 is outside (0, 86400]"),
    ({"duration_s": "abc"}, "duration_s: 'abc' is not a number"),
    ({"latency": -1000}, "latency: -1000 is outside [0, 100000]"),
    ({"latency": "abc"}, "latency: none, measured or a number of milliseconds, not 'abc'"),
    ({"seed": -1}, "seed: -1 is outside [0, 9223372036854775807]"),
    ({"perturb": {"mass": 1e9}}, "perturb.mass: 1000000000.0 is outside [0.1, 10.0]"),
    ({"perturb": {"wind": 3}}, "perturb.wind: unknown fault"),
    ({"plant": "moon"}, "plant: unknown plant 'moon'; choose from sav, ideal"),
    ({"params": "fast"}, "params: unknown parameter set 'fast'"),
    ({"params_changes": {"horizont": 5}}, "params_changes.horizont: unknown parameter"),
    ({"compensation_changes": {"gain": 2}}, "compensation_changes.gain: unknown compensation"),
    ({"compensation_changes": {"delay_s": -1}},
     "compensation_changes.delay_s: -1 is outside [0, 5] (a time in s)"),
    ({"compensation_changes": {"delay_s": "x"}}, "compensation_changes.delay_s: 'x' is not a"),
    ({"compensation_changes": {"estimate_delay": 1}},
     "compensation_changes.estimate_delay: 1 is not true or false"),
    ({"compensation_changes": {"tyres_known": 5}},
     "compensation_changes.tyres_known: 5 is not two tyre scales"),
    ({"compensation_changes": {"tyres_known": [1.4, 9]}},
     "compensation_changes.tyres_known: [1.4, 9] is not two tyre scales"),
    ({"compensation_changes": {"tyres_known_from_start": True}},
     "compensation_changes.tyres_known_from_start: needs tyres_known"),
    ({"compensation_changes": {"tyres_known": [0.6, 0.6], "tyres_known_from_start": "yes"}},
     "compensation_changes.tyres_known_from_start: 'yes' is not true or false"),
    ({"compensation_changes": {"vehicle": 1}},
     "compensation_changes.vehicle: unknown compensation"),
    ({"compensation": "yes"}, "compensation: 'yes' is not true or false"),
    ({"scenario": "moon"}, "scenario: unknown scenario 'moon'"),
    ({"reference_options": {"speed": 1.0}}, "reference_options: a built-in scenario takes none"),
    ({"trajectory": "t.csv", "reference_options": {"laps": 0}},
     "reference_options.laps: 0 is outside [1, 1000]"),
    ({"controllers": []}, "controllers: [] is not a list of names"),
], ids=lambda v: v if isinstance(v, str) else None)
def test_a_recorded_experiment_is_held_to_the_command_lines_bounds(changes, field):
    """A hand-edited summary.json (--from) or a Gymnasium constructor's experiment is refused
    where the command line would refuse it: one line naming the file and the field; before,
    a duration of -5 s "completed" with 0 steps and a mass of 1e9 ran."""
    d = {**Experiment(controllers=("lpv",)).to_dict(), **changes}
    with pytest.raises(InputError) as exc:
        Experiment.from_dict(d, "run/summary.json")
    assert str(exc.value).startswith(f"run/summary.json: {field}"), str(exc.value)
    with pytest.raises(InputError, match=r"^experiment: "):
        prepare(Experiment(**{**Experiment(controllers=("lpv",)).to_dict(), **changes}))


@pytest.mark.parametrize("option, value", [("speed", 0.0), ("speed", 1001.0), ("scale", 2e6),
                                           ("laps", 0), ("smoothing", 0.0), ("safety", 1.5)])
def test_the_command_line_the_campaign_and_the_record_refuse_alike(tmp_path, capsys, option,
                                                                   value):
    """One table (testbed.limits) behind the three: a reference option just outside its
    bounds is an option error (exit 2), a campaign error naming its line, and a refused
    experiment, each with the same reason."""
    from testbed.sweep.campaign import load_campaign

    (tmp_path / "t.csv").write_text("x_m,y_m\n" + "\n".join(f"{0.5 * k},0" for k in range(12)))
    why = f"{value!r} is outside"
    code, _, err = run_cli(capsys, "trajectory", str(tmp_path / "t.csv"),
                           f"--{option}", str(int(value) if option == "laps" else value))
    assert code == 2 and f"--{option}: {why}" in err, err
    (tmp_path / "c.toml").write_text(f'[[trajectories]]\nfile = "t.csv"\n{option} = '
                                     f'{int(value) if option == "laps" else value}\n')
    with pytest.raises(InputError, match=f":3: trajectories.{option}: {why}"):
        load_campaign(tmp_path / "c.toml")
    exp = Experiment(trajectory=str(tmp_path / "t.csv"),
                     reference_options={option: int(value) if option == "laps" else value})
    with pytest.raises(InputError, match=f"reference_options.{option}: {why}"):
        exp.check()


def test_the_campaigns_oracles_are_settings_the_experiment_accepts():
    """scripts/robustness.py runs a missed cell again with an oracle in the estimate's place:
    the true tyre scales from the car's first answer on (a mass: the scales the run ends with), or
    the delay known from the start (the nominal delays plus the extra one) and from the car's
    first answer (``delay_known_s``, which needs the delay's estimate on). Each is a
    compensation change that an Experiment accepts, so a renamed setting fails here and not
    an hour into the campaign; friction has no oracle."""
    from mpc.vehicle import SAV_ACTUATORS

    mod = _robustness_script()
    run = {"estimates": {"stiffness_front": 0.74, "stiffness_rear": 0.79}}
    tyre, _ = mod.Oracles.changes("tyre_stiffness=0.6", run)
    assert tyre == {"tyres_known": [0.6, 0.6]}
    mass, _ = mod.Oracles.changes("mass=1.3", run)
    assert mass == {"tyres_known": [0.74, 0.79]}
    delay, _ = mod.Oracles.changes("delay_s=0.3", run)
    assert delay["estimate_delay"] is False
    assert delay["steer_delay_s"] == pytest.approx(SAV_ACTUATORS.steer_delay_s + 0.3)
    assert mod.Oracles.changes("friction=0.5", run) is None
    assert mod.Oracles.changes("mass=1.3", {}) is None
    answer = mod.Oracles.delay_from_answer("delay_s=0.3")
    assert answer == {"delay_known_s": pytest.approx(SAV_ACTUATORS.steer_delay_s + 0.3)}
    for ch in (tyre, mass, delay, {**tyre, "tyres_known_from_start": True}, answer):
        assert Experiment(scenario="paper", compensation_changes=ch).problems() == []
    bad = Experiment(scenario="paper",
                     compensation_changes={**answer, "estimate_delay": False}).problems()
    assert [k for k, _ in bad] == ["compensation_changes.delay_known_s"]


@pytest.mark.parametrize("start_cm, answer_cm, best_cm, kind", [
    (1.0, None, 0.5, "more than the delay's estimate"),  # known from the start, still over 0.9
    (1.0, None, 1.0, "the start"),                 # and the best start found is over it too
    (0.8, 1.2, None, "set before the car's first answer"),  # from the answer on, over the goal
    (0.8, 0.5, None, "the estimate"),              # from the answer on, it meets the goal
    (0.8, 1.6, None, ""),                          # worse than online 1.5: no bound
])
def test_the_campaign_tells_a_delay_miss_by_its_oracles(monkeypatch, start_cm, answer_cm,
                                                         best_cm, kind):
    """How scripts/robustness.py reads an LPV miss with 0.3 s more delay (goal 3 x a 0.3 cm
    nominal: 0.9 cm; online 1.5 cm, every other controller missing as well) from its two
    oracles: the delay known from the start, then, where that meets the goal, from the car's
    first answer (the moment the nominal car's wheel would have answered); where the first
    misses, the best start found on the plant (testbed.best_start) over the steering's whole
    delay (0.184 + 0.3 s) and 0.5 s after it. Stood-in runs: this is the reading, not the
    physics."""
    row, runs = _read_lpv_miss(
        monkeypatch, "delay_s=0.3", 0.3, 1.5,
        lambda changes: answer_cm if "delay_known_s" in changes else start_cm, best_cm)
    assert row["misses"] and row["why"].startswith(kind) if kind else not row["why"]
    assert len(runs) == (1 if answer_cm is None and best_cm is None else 2)
    assert runs[0]["estimate_delay"] is False
    if best_cm is not None:
        assert runs[1] == {"best_start_s": pytest.approx(0.5 + runs[0]["steer_delay_s"])}
    if not kind:
        assert "so no bound" in row["misses"][-1]


def _read_lpv_miss(monkeypatch, pert: str, nominal_cm: float, perturbed_cm: float,
                   oracle_cm, best_start_cm: float | None = None) -> tuple[dict, list[dict]]:
    """scripts/robustness.py's reading of the LPV MPC in a stand-in cell (_stand_in_cell),
    the reference's demands stood in too, its oracles' runs answered by ``oracle_cm(changes)``
    (cm), the best start's search by ``best_start_cm``: the LPV row and the oracles' changes in
    the order they were asked (a search as ``{"best_start_s": window}``)."""
    mod = _robustness_script()
    monkeypatch.setattr(mod, "demands", lambda exp: (0.1, 0.1, 0.0))
    monkeypatch.setattr(mod, "share_near", lambda exp, c: 0.1)
    runs: list[dict] = []

    class Fake(mod.Oracles):
        def max_e_y_m(self, exp, changes):
            runs.append(changes)
            return oracle_cm(changes) / 100

        def best_start_m(self, exp, window_s):
            assert best_start_cm is not None, "no search was expected"
            runs.append({"best_start_s": window_s})
            return best_start_cm / 100

    rows, _ = mod.evaluate(_stand_in_cell(pert, nominal_cm, perturbed_cm), Fake(None))
    return next(r for r in rows if r["controller"] == "lpv"), runs


def _stand_in_cell(pert: str, nominal_cm: float, perturbed_cm: float,
                   at_s_m: float = 10.0) -> dict:
    """A campaign of one reference: its nominal cell and one perturbed cell, every controller
    completed with the given max e_y (the perturbed ones' at ``at_s_m``) and no chatter
    (scripts/robustness.py's records)."""
    def rec(cm, at):
        return {"status": "completed", "lateral_error_m": {"max": cm / 100, "at_s_m": at},
                "command_smoothness": {"w_change_rms_max_radps": 0.1,
                                       "a_change_rms_max_mps2": 0.01}}

    names = ("lpv", "nmpc", "lqr", "pure-pursuit")
    key, _, value = pert.partition("=")
    return {("r", "nominal"): {"controllers": {n: rec(nominal_cm, 5.0) for n in names},
                               "experiment": {"scenario": "r", "perturb": {}}},
            ("r", pert): {"controllers": {n: rec(perturbed_cm, at_s_m) for n in names},
                          "experiment": {"scenario": "r", "perturb": {key: float(value)}}}}


@pytest.mark.parametrize("at_s_m, kind", [(10.0, "out of steering"), (30.0, "the estimate")])
def test_the_campaign_puts_a_miss_down_to_the_steering_only_where_it_is(monkeypatch, at_s_m,
                                                                        kind):
    """A miss is out of steering only where the perturbed car's reference asks 90 % or more
    of its tightest steady turn near the run's max e_y (share_near, from the record's
    ``at_s_m``): here 95 % near s = 10 m and 50 % elsewhere, against the nominal car's 80 %.
    A max e_y at 30 m falls to the oracles (stood in to meet the 0.8 cm goal: the estimate)."""
    mod = _robustness_script()
    monkeypatch.setattr(mod, "demands", lambda exp: (0.1, 0.95, 0.0))
    asked = []

    def share_near(exp, c):
        asked.append((bool(exp["perturb"]), c["lateral_error_m"]["at_s_m"]))
        if not exp["perturb"]:
            return 0.8
        return 0.95 if c["lateral_error_m"]["at_s_m"] == 10.0 else 0.5

    monkeypatch.setattr(mod, "share_near", share_near)

    class Fake(mod.Oracles):
        def max_e_y_m(self, exp, changes):
            return 0.004

    rows, _ = mod.evaluate(_stand_in_cell("tyre_stiffness=0.8", 0.3, 1.5, at_s_m), Fake(None))
    row = next(r for r in rows if r["controller"] == "lpv")
    assert row["misses"] and row["why"].startswith(kind)
    # Both shares are read where this run's max was: the perturbed car's and the nominal's.
    assert (True, at_s_m) in asked and (False, at_s_m) in asked


@pytest.mark.parametrize("drive_s, said", [(1.02, True), (0.05, False), (None, False)])
def test_the_campaign_says_where_the_drive_was_at_its_limit(monkeypatch, drive_s, said):
    """An LPV miss whose run had a rear motor at its supply voltage for a control period or
    more of the 2 s before its max e_y (the record's lateral_error_m.drive_limited_s) is
    listed with it, and the sentence under the list counts it, without taking it as a limit:
    the kind the oracles give stays the kind (here the estimate's: they meet the goal)."""
    mod = _robustness_script()
    monkeypatch.setattr(mod, "demands", lambda exp: (0.1, 0.1, 0.0))
    monkeypatch.setattr(mod, "share_near", lambda exp, c: 0.1)

    class Fake(mod.Oracles):
        def max_e_y_m(self, exp, changes):
            return 0.004

    res = _stand_in_cell("tyre_stiffness=0.8", 0.3, 1.5)
    for c in res[("r", "tyre_stiffness=0.8")]["controllers"].values():
        c["lateral_error_m"]["drive_limited_s"] = drive_s
    rows, refs = mod.evaluate(res, Fake(None))
    text = mod.tables(rows, refs, res)
    assert ("the drive at its limit for 1.0 s of the 2 s before it" in text) == said
    assert ("In 1 of them the drive was at its limit" in text) == said
    assert "the estimate 1." in text  # counted by its kind all the same


def _robustness_script():
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "scripts" / "robustness.py"
    spec = importlib.util.spec_from_file_location("robustness_script", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("first_cm, start_cm, kind", [
    (0.7, 0.3, "set before the car's first answer"),  # the start meets the 0.5 cm goal
    (0.7, 0.6, "the car known"),                       # known from the first step, still over
    (0.9, 0.9, "the model"),                           # both worse than the online 0.8 cm
    (0.9, 0.4, ""),                                    # worse, but not from the start: no bound
    (0.4, None, "the estimate"),                       # the first oracle meets: no second run
])
def test_the_campaign_tells_a_miss_by_its_oracles(monkeypatch, first_cm, start_cm, kind):
    """How scripts/robustness.py reads an LPV miss with tyres x0.6 (goal 2.5 x a 0.2 cm
    nominal: 0.5 cm; online 0.8 cm, every other controller missing as well) from its two
    oracles, the tyres known from the car's first answer on and from the start (the second run
    only where the first misses the goal). The oracles' runs and the reference's demands are
    stood in for: this is the reading, not the physics."""
    row, runs = _read_lpv_miss(
        monkeypatch, "tyre_stiffness=0.6", 0.2, 0.8,
        lambda changes: start_cm if changes.get("tyres_known_from_start") else first_cm)
    assert row["misses"] and row["why"].startswith(kind) if kind else not row["why"]
    assert len(runs) == (1 if start_cm is None else 2)
    assert runs[0] == {"tyres_known": [0.6, 0.6]}
    if not kind:
        assert "so no bound" in row["misses"][-1]


def test_the_campaigns_best_start_is_searched_once(monkeypatch, tmp_path):
    """scripts/robustness.py's best start (testbed.best_start) of a cell is searched once and
    kept in DIR/oracles.json: a second call, and a second campaign reading the file, reuse it.
    The search and the setup are stood in for: this is the bookkeeping, not the physics."""
    import testbed.best_start
    import testbed.experiment

    calls = []

    def search(setup, window_s):
        calls.append(window_s)
        return testbed.best_start.BestStart(0.0338, window_s, ())

    monkeypatch.setattr(testbed.best_start, "best_start", search)
    monkeypatch.setattr(testbed.experiment, "prepare", lambda exp, build=True: None)
    mod = _robustness_script()
    exp = {"scenario": "gipsa-track", "perturb": {"delay_s": 0.3}}
    path = tmp_path / "oracles.json"
    first = mod.Oracles(path)
    assert first.best_start_m(exp, 0.984) == 0.0338
    assert first.best_start_m(exp, 0.984) == 0.0338
    assert mod.Oracles(path).best_start_m(exp, 0.984) == 0.0338
    assert calls == [0.984]
    assert mod.Oracles(path).best_start_m(exp, 0.5) == 0.0338 and calls == [0.984, 0.5]
