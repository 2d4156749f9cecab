"""testbed/cli/figure_workers.py: the helper processes draw the same figures, byte for byte, as
this process does; a helper that dies leaves its figures to this process; a figure that cannot
be written is the same problem either way; helpers never outlive their run."""

from __future__ import annotations

import pytest

from testbed.cli.figure_workers import SHARES, FigureWorkers
from testbed.figures.plots import FIGURES, plot_run


@pytest.fixture(scope="module")
def rows():
    """A short lockstep run's experiment, reference, rows and statuses (two controllers, so
    every figure has two lines)."""
    from testbed.experiment import Experiment, prepare

    exp = Experiment(scenario="lane-change", controllers=("lpv", "pure-pursuit"),
                     duration_s=3.0)
    setup = prepare(exp)
    runs = setup.runner().run()
    return (exp.to_dict(), setup.trajectory, {n: r.rows for n, r in runs.items()},
            {n: (r.status, r.error) for n, r in runs.items()})


def _lists(data):
    return {n: [list(r) for r in rs] for n, rs in data.items()}


def test_the_shares_are_the_figures():
    assert sorted(sum(SHARES, ())) == sorted(FIGURES)


def test_helpers_draw_the_same_bytes(rows, tmp_path):
    """The helpers build the reference from the experiment and get the rows through JSON:
    every figure's bytes are this process's."""
    exp, traj, data, statuses = rows
    plot_run(traj, data, tmp_path / "here", title="t", statuses=statuses)
    with FigureWorkers(exp) as w:
        w.submit(_lists(data), tmp_path / "there", "t", None, statuses)
        assert w.collect() == []
    for name in FIGURES:
        here = (tmp_path / "here" / f"{name}.png").read_bytes()
        assert (tmp_path / "there" / f"{name}.png").read_bytes() == here, name


def test_a_helper_that_dies_leaves_its_figures_here(rows, tmp_path, capsys):
    exp, _, data, statuses = rows
    with FigureWorkers(exp) as w:
        w.procs[0].kill()
        w.procs[0].wait()
        w.submit(_lists(data), tmp_path / "figs", "t", None, statuses)
        assert w.collect() == []
    assert sorted(p.stem for p in (tmp_path / "figs").iterdir()) == sorted(FIGURES)
    err = capsys.readouterr().err
    assert "a figure helper failed" in err and "drawn in this process" in err


def test_a_figure_that_cannot_be_written_is_the_same_problem(rows, tmp_path):
    """The figures' folder is a file: plot_run's own error, from each helper, as in-process
    drawing would give it (write_figures_and_replay's 'figures: ...')."""
    exp, traj, data, statuses = rows
    blocked = tmp_path / "figures"
    blocked.write_text("a file where the folder should be")
    with pytest.raises(Exception) as here:
        plot_run(traj, data, blocked, title="t", statuses=statuses)
    with FigureWorkers(exp) as w:
        w.submit(_lists(data), blocked, "t", None, statuses)
        problems = w.collect()
    assert problems == [f"figures: {here.value}"]  # said once, as in-process drawing says it


def test_helpers_do_not_outlive_the_run():
    """A run that ends before its figures (lost, interrupted, a write failure) never sends
    work: leaving the context stops the helpers."""
    with FigureWorkers({}) as w:
        procs = list(w.procs)
    assert all(p.poll() is not None for p in procs)


def test_a_file_reference_run_draws_from_the_folder_copy(tmp_path, capfd, monkeypatch):
    """A run from a reference file, and the same run again with --from over its own folder:
    the helpers build the reference from the copy in the run's folder (the bytes the run used,
    whatever became of the original since) and draw every figure (no note that this process
    had to)."""
    from pathlib import Path

    from testbed.cli.commands import main

    monkeypatch.setenv("LPV_TESTBED_CACHE", str(tmp_path / "cache"))
    hairpin = tmp_path / "hairpin.csv"
    hairpin.write_bytes((Path(__file__).resolve().parents[1] / "examples" / "hairpin.csv")
                        .read_bytes())
    out = tmp_path / "run"
    seen = []
    import testbed.cli.figure_workers as fw

    real = fw.FigureWorkers.submit
    monkeypatch.setattr(fw.FigureWorkers, "submit",
                        lambda self, *a: seen.append(self.experiment["trajectory"]) or
                        real(self, *a))
    assert main(["run", "--trajectory", str(hairpin), "--speed", "1.0",
                 "--controllers", "pure-pursuit", "--duration", "2", "--no-replay",
                 "--out", str(out)]) == 0
    assert main(["run", "--from", str(out), "--out", str(out), "--overwrite",
                 "--no-replay"]) == 0
    assert seen == [str(out / "input.csv")] * 2
    err = capfd.readouterr().err
    assert "figure helper" not in err and "figures:" not in err, err
    assert sorted(p.stem for p in (out / "figures").iterdir()) == sorted(FIGURES)


def test_numpy_numbers_and_unsendable_values(rows, tmp_path, capsys):
    """Rows holding numpy scalars (a plug-in's int64 iteration count) go to the helpers as
    plain numbers; a value JSON cannot carry leaves the figures to this process, said once
    per share, and they are still drawn."""
    import numpy as np

    exp, _, data, statuses = rows
    lists = _lists(data)
    name = next(iter(lists))
    lists[name][0][-2] = np.int64(lists[name][0][-2])
    with FigureWorkers(exp) as w:
        w.submit(lists, tmp_path / "a", "t", None, statuses)
        assert w.collect() == []
    assert "figure" not in capsys.readouterr().err
    lists[name][0][-2] = object()
    with FigureWorkers(exp) as w:
        w.submit(lists, tmp_path / "b", "t", None, statuses)
        problems = w.collect()
    err = capsys.readouterr().err
    assert err.count("a figure job could not be sent") == len(SHARES)
    assert len(problems) == 1 and problems[0].startswith("figures: ")  # as in-process says
