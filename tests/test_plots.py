"""The run figures show what a user needs to compare controllers (issue 14's figure defects).

A synthetic run on the `lane-change` reference: car `a` tracks 3 mm off the reference, car `b`
drifts away and is declared lost. The figures are captured as matplotlib objects when saved.
"""

from __future__ import annotations

import matplotlib.colors
import numpy as np
import pytest

from testbed.figures.plots import plot_run
from testbed.references.scenarios import scenario
from testbed.runner import LogRow


@pytest.fixture(scope="module")
def traj():
    return scenario("lane-change").trajectory()


def _rows(traj, offset, steps, drift=0.0):
    rows = []
    for k in range(steps):
        t = 0.1 * k
        s = float(traj.s_at_time(t))
        r = traj.sample(s)
        e = offset + drift * t * t
        x = float(r.x_m) - e * np.sin(float(r.psi_rad))
        y = float(r.y_m) + e * np.cos(float(r.psi_rad))
        rows.append(LogRow(t, x, y, float(r.psi_rad), float(r.v_mps), 0.05, s, e, 0.01,
                           float(r.v_mps), 0.0, 0.0, 0.1, 1.0, 1.0, "optimal"))
    return rows


@pytest.fixture(scope="module")
def figures(traj, tmp_path_factory):
    import testbed.figures.plots as plots

    saved = {}
    original = plots.save_figure

    def capture(fig, path, **kwargs):
        saved[path.name] = fig
        return original(fig, path, **kwargs)

    runs = {"a": _rows(traj, 0.003, 120), "b": _rows(traj, 0.0, 60, drift=0.015)}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(plots, "save_figure", capture)
        plot_run(traj, runs, tmp_path_factory.mktemp("fig"), title="test",
                 statuses={"a": ("completed", ""), "b": ("lost", "e_y beyond 0.5 m")})
    return saved


def _labels(fig):
    out = set()
    for ax in fig.axes:
        out |= {line.get_label() for line in ax.get_lines()}
    for leg in fig.legends:
        out |= {t.get_text() for t in leg.get_texts()}
    return out


def test_paths_have_zooms_and_markers(figures, traj):
    fig = figures["paths.png"]
    assert len(fig.axes) >= 2, "no zoom at the largest errors"
    x0, x1 = fig.axes[1].get_xlim()
    # The window is 5 times the largest error (0.52 m here): a seventh of the 19 m track.
    assert x1 - x0 < 0.2 * np.ptp(traj.x), "the zoom window is not a zoom"
    labels = _labels(fig)
    assert {"start", "end of the reference", "b lost here"} <= labels
    start = next(ln for ln in fig.axes[0].get_lines() if ln.get_label() == "start")
    cars = {matplotlib.colors.to_hex(f"C{i}") for i in range(10)}
    assert matplotlib.colors.to_hex(start.get_color()) not in cars  # not a controller's colour


def test_errors_have_the_speed_panel_and_the_bounds(figures):
    fig = figures["errors.png"]
    assert len(fig.axes) == 3
    assert "speed error" in fig.axes[2].get_ylabel()
    texts = " ".join(t.get_text() for ax in fig.axes for t in ax.texts)
    labels = _labels(fig)
    # Each bound is drawn, or named as off scale: none is left out.
    for ax_labels in ("soft error box", "lost beyond"):
        assert ax_labels in labels or ax_labels in texts, ax_labels
    # The lost car is marked in time.
    assert any("b lost" in t.get_text() for t in fig.axes[0].texts)


def test_speed_steering_draws_the_limits_and_says_why_delta_is_larger(figures):
    fig = figures["speed_steering.png"]
    labels = _labels(fig)
    assert any(lb.startswith("steering limit") for lb in labels)
    assert any("understeer" in lb for lb in labels)
    texts = " ".join(t.get_text() for ax in fig.axes for t in ax.texts)
    assert "understeer" in texts
