"""Parameter files (testbed.params_file): `--params FILE.toml` for run, certify and bench, and
parameter grids in campaigns."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mpc.params import TUNED
from testbed.output.csvio import InputError
from testbed.params_file import build_params, field_problem, load_params_file
from tests.conftest import run_cli


def _file(tmp_path: Path, text: str, name: str = "p.toml") -> Path:
    f = tmp_path / name
    f.write_text(text)
    return f


# (the file's text, the key the one-line refusal names with its line, words it says)
REFUSED = [
    ("base = \"tuned\"\nhorizn = 20\n", "p.toml:2: horizn", "unknown parameter"),
    ("[nmpc]\nalpha = 0.9\n", "p.toml:2: nmpc.alpha", "unknown parameter"),
    ("r = [50.0, -1.0]\n", "p.toml:1: r", "must be above 0"),
    ("q = [10.0, 10.0, -1.0, 1.0]\n", "p.toml:1: q", "must be at least 0"),
    ("# the horizon\nhorizon = 0\n", "p.toml:2: horizon", "outside [1, 200]"),
    ("horizon = 2.5\n", "p.toml:1: horizon", "not a whole number"),
    ("horizon = \"ten\"\n", "p.toml:1: horizon", "not a whole number"),
    ("q = [10.0, 10.0, 1.0]\n", "p.toml:1: q", "not a list of 4 numbers"),
    ("u_max = [0.1, 0.5]\n", "p.toml:1: u_max", "beyond the car's limit 0.3"),
    ("base = \"fast\"\n", "p.toml:1: base", "not a preset"),
    ("curvature = \"middle\"\n", "p.toml:1: curvature", "not one of point, mean"),
    ("horizon = [\n", "p.toml", "not valid TOML"),
]


@pytest.mark.parametrize("text, where, words", REFUSED)
def test_a_bad_parameter_file_is_exit_2_in_one_line_and_no_folder(capsys, tmp_path, text,
                                                                  where, words):
    f = _file(tmp_path, text)
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "run", "--scenario", "lane-change", "--params", str(f),
                           "--out", str(out), "--no-plots", "--no-replay")
    assert code == 2
    assert where in err and words in err, err
    assert len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_an_error_box_the_reference_cannot_hold_is_refused_before_any_folder(capsys,
                                                                              tmp_path):
    """eq. (24): the steering reference L kappa plus e_max,delta must stay within 0.7 rad;
    gipsa-track's 0.4 m corners need L kappa = 0.43 rad, so 0.65 rad of box is refused."""
    f = _file(tmp_path, "# a wide steering box\ne_max = [0.1, 0.5, 0.1, 0.65]\n")
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "run", "--scenario", "gipsa-track", "--params", str(f),
                           "--out", str(out))
    assert code == 2 and "p.toml:2: e_max" in err and "do not fit the reference" in err, err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_the_same_table_refuses_a_recorded_experiments_changes():
    from testbed.experiment import Experiment

    with pytest.raises(InputError, match=r"params_changes\.horizon: 0 is outside"):
        Experiment.from_dict({"params_changes": {"horizon": 0}})
    with pytest.raises(InputError, match=r"nmpc_changes\.gamma: unknown parameter"):
        Experiment.from_dict({"nmpc_changes": {"gamma": 1.0}})
    assert field_problem("r", [50, 20]) is None  # whole numbers are numbers


def test_a_file_changes_what_it_names_and_the_nmpc_table_the_nmpcs_alone(tmp_path):
    f = _file(tmp_path, "base = \"tuned\"\nhorizon = 20\nr = [50, 20]\n[nmpc]\nhorizon = 15\n")
    pf = load_params_file(f)
    params, nmpc = build_params(pf.base, pf.changes, pf.nmpc_changes)
    assert (params.horizon, params.r, nmpc.horizon, nmpc.r) == (20, (50.0, 20.0), 15,
                                                                (50.0, 20.0))
    # everything else is the preset's
    assert params.with_(horizon=TUNED.horizon, r=TUNED.r, name=TUNED.name) == TUNED
    assert params.name == "tuned+horizon=20,r=50/20"
    # and an experiment made from the set names the same changes (testbed.regression's way)
    from testbed.experiment import Experiment, command_line, params_changes

    assert params_changes(params) == {"horizon": 20, "r": (50.0, 20.0)}
    exp = Experiment(scenario="lane-change", params_changes=params_changes(params),
                     nmpc_changes=pf.nmpc_changes)
    assert "nmpc_changes {'horizon': 15}" in command_line(exp)


def test_a_run_records_its_parameters_in_full_and_from_repeats_it_without_the_file(
        capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    f = _file(tmp_path, "horizon = 6\n[nmpc]\nhorizon = 7\n")
    out = tmp_path / "out"
    code, stdout, _ = run_cli(capsys, "run", "--scenario", "lane-change", "--plant", "ideal",
                              "--controllers", "lpv,nmpc", "--duration", "2", "--params",
                              str(f), "--out", str(out), "--no-plots", "--no-replay")
    assert code == 0
    assert "parameters tuned+horizon=6" in stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["parameters"]["mpc"]["horizon"] == 6 and s["parameters"]["nmpc"]["horizon"] == 7
    assert s["parameters"]["mpc"]["q"] == list(TUNED.q)
    f.unlink()
    again = tmp_path / "again"
    code, _, _ = run_cli(capsys, "run", "--from", str(out), "--out", str(again), "--no-plots",
                         "--no-replay")
    assert code == 0
    s2 = json.loads((again / "summary.json").read_text())
    assert s2["parameters"] == s["parameters"]
    for name in ("lpv", "nmpc"):  # the same parameters drive the same plant the same way
        assert (s2["controllers"][name]["lateral_error_m"]
                == s["controllers"][name]["lateral_error_m"])


def test_a_horizon_change_keeps_the_presets_shipped_certificate(tmp_path, monkeypatch):
    """The terminal LMIs do not read N (mpc.lpv.terminal.SYNTHESIS_FIELDS): a new horizon
    needs no synthesis, and the cache stays empty."""
    from testbed.terminal_cache import load_certificate

    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    params, _ = build_params("tuned", {"horizon": 40})
    _, source = load_certificate(params, warn=None)
    assert source == "shipped"
    assert not (tmp_path / "cache").exists()


def test_a_campaign_crosses_parameter_files_and_inline_grids(tmp_path):
    from testbed.sweep.campaign import load_campaign

    _file(tmp_path, "horizon = 20\n[nmpc]\nhorizon = 20\n", "long.toml")
    c = _file(tmp_path, "scenarios = [\"lane-change\"]\ncontrollers = [\"lpv\", \"nmpc\"]\n"
                        "params = [\"tuned\", \"long.toml\"]\n[parameters]\n"
                        "r = [[50.0, 50.0], [50.0, 20.0]]\nalpha = 0.9\n", "c.toml")
    camp = load_campaign(c)
    assert len(camp.cells) == 4
    assert {"params", "r"} <= set(camp.factors) and "alpha" not in camp.factors
    got = {(x.factors["params"], x.factors["r"]): x.experiment for x in camp.cells}
    assert set(got) == {("tuned", "50/50"), ("tuned", "50/20"), ("long", "50/50"),
                        ("long", "50/20")}
    # a field at the preset's value is no change
    assert got["tuned", "50/50"].params_changes == {"alpha": 0.9}
    assert got["long", "50/20"].params_changes == {"horizon": 20, "alpha": 0.9,
                                                   "r": (50.0, 20.0)}
    assert got["long", "50/20"].nmpc_changes == {"horizon": 20}
    assert len({x.hash for x in camp.cells}) == 4


@pytest.mark.parametrize("grid, where, words", [
    ("horizon = [5, 0]\n", "c.toml:4: parameters.horizon", "outside [1, 200]"),
    ("horizont = [5]\n", "c.toml:4: parameters.horizont", "unknown parameter"),
    ("r = [[50.0, 20.0], [50.0]]\n", "c.toml:4: parameters.r", "not a list of 2 numbers"),
])
def test_a_campaigns_bad_parameter_grid_names_its_line(tmp_path, grid, where, words):
    from testbed.sweep.campaign import load_campaign

    c = _file(tmp_path, "scenarios = [\"lane-change\"]\ncontrollers = [\"lpv\"]\n[parameters]\n"
              + grid, "c.toml")
    with pytest.raises(InputError) as info:
        load_campaign(c)
    assert where in str(info.value) and words in str(info.value), str(info.value)
