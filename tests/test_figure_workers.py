"""testbed/figure_workers.py: the helper processes draw the same figures, byte for byte, as
this process does; a helper that dies leaves its figures to this process; a figure that cannot
be written is the same problem either way; helpers never outlive their run."""

from __future__ import annotations

import pytest

from testbed.figure_workers import SHARES, FigureWorkers
from testbed.plots import FIGURES, plot_run


@pytest.fixture(scope="module")
def rows():
    """A short lockstep run's rows (two controllers, so every figure has two lines)."""
    from testbed.experiment import Experiment, prepare

    setup = prepare(Experiment(scenario="lane-change", controllers=("lpv", "pure-pursuit"),
                               duration_s=3.0))
    runs = setup.runner().run()
    return setup.trajectory, {n: r.rows for n, r in runs.items()}, \
        {n: (r.status, r.error) for n, r in runs.items()}


def test_the_shares_are_the_figures():
    assert sorted(sum(SHARES, ())) == sorted(FIGURES)


def test_helpers_draw_the_same_bytes(rows, tmp_path):
    traj, data, statuses = rows
    plot_run(traj, data, tmp_path / "here", title="t", statuses=statuses)
    with FigureWorkers() as w:
        w.submit(traj, data, tmp_path / "there", title="t", statuses=statuses)
        assert w.collect() == []
    for name in FIGURES:
        here = (tmp_path / "here" / f"{name}.png").read_bytes()
        assert (tmp_path / "there" / f"{name}.png").read_bytes() == here, name


def test_a_helper_that_dies_leaves_its_figures_here(rows, tmp_path, capsys):
    traj, data, statuses = rows
    with FigureWorkers() as w:
        w.procs[0].kill()
        w.procs[0].wait()
        w.submit(traj, data, tmp_path / "figs", title="t", statuses=statuses)
        assert w.collect() == []
    assert sorted(p.stem for p in (tmp_path / "figs").iterdir()) == sorted(FIGURES)
    err = capsys.readouterr().err
    assert "a figure helper failed" in err and "drawn in this process" in err


def test_a_figure_that_cannot_be_written_is_the_same_problem(rows, tmp_path):
    """The figures' folder is a file: plot_run's own error, from each helper, as in-process
    drawing would give it (write_figures_and_replay's 'figures: ...')."""
    traj, data, statuses = rows
    blocked = tmp_path / "figures"
    blocked.write_text("a file where the folder should be")
    with pytest.raises(Exception) as here:
        plot_run(traj, data, blocked, title="t", statuses=statuses)
    with FigureWorkers() as w:
        w.submit(traj, data, blocked, title="t", statuses=statuses)
        problems = w.collect()
    assert problems == [f"figures: {here.value}"]  # said once, as in-process drawing says it


def test_helpers_do_not_outlive_the_run():
    """A run that ends before its figures (lost, interrupted, a write failure) never sends
    work: leaving the context stops the helpers."""
    with FigureWorkers() as w:
        procs = list(w.procs)
    assert all(p.poll() is not None for p in procs)
