"""testbed.best_start: the best open-loop start found on the plant (issue 27)."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.best_start import best_start
from testbed.experiment import Experiment, prepare, run_experiment

# `gipsa-track` starts at the end of a left bend that turns right within 0.3 m; with 0.3 s
# more steering delay nothing sent acts before 0.184 + 0.3 s.
CELL = {"scenario": "gipsa-track", "controllers": ["lpv"], "plant": "sav", "params": "tuned",
        "perturb": {"delay_s": 0.3}}


@pytest.fixture(scope="module")
def lpv_log():
    """The LPV MPC's |e_y| (m) after each of its first 8 periods in the cell (the runner's)."""
    _, runs = run_experiment(Experiment.from_dict({**CELL, "duration_s": 0.9}))
    e_y = np.abs([row.e_y_m for row in runs["lpv"].rows])
    return e_y[1:9]


def test_within_the_delay_no_command_matters(lpv_log):
    """Over the first 0.4 s every command still waits behind the 0.484 s delay: the best start
    found is the error the car makes on its own, exactly the LPV MPC's over those periods,
    whatever it sent (to 1e-9 m: the same start and the same projection as the runner's)."""
    setup = prepare(Experiment.from_dict(CELL), build=False)
    found = best_start(setup, 0.4, generations=2, polish_evals=10)
    assert found.window_s == pytest.approx(0.4) and len(found.commands) == 4
    assert found.e_y_max_m == pytest.approx(lpv_log[:4].max(), abs=1e-9)


def test_the_search_beats_a_controllers_start_where_commands_act(lpv_log):
    """Over 0.8 s the commands of the first 0.3 s act: the search finds a start with less max
    e_y than the LPV MPC's, by more than 2 mm (measured: 3.39 against 3.99 cm), each command
    within the plant's limits."""
    setup = prepare(Experiment.from_dict(CELL), build=False)
    found = best_start(setup, 0.8, generations=8, polish_evals=300)
    assert found.e_y_max_m < lpv_log.max() - 0.002
    w, a = np.array(found.commands).T
    assert np.all(np.abs(w) <= setup.config.w_max_radps)
    assert np.all(np.abs(a) <= setup.config.a_max_mps2)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_a_window_must_be_a_positive_time(bad):
    setup = prepare(Experiment.from_dict(CELL), build=False)
    with pytest.raises(ValueError, match="window_s"):
        best_start(setup, bad)
