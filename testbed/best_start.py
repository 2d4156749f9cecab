"""The best start any controller could make: the least max |e_y| over a run's first seconds
that a search finds among all steering rates and accelerations within the controllers' limits,
on the plant itself, with the car and the reference known (issue 27).

A run's first commands act only after the actuators' delays. Where the reference bends away
from the turn the car starts in before a command can act (`gipsa-track` with 0.3 s more
steering delay: the car holds its left turn for 0.48 s while the reference bends right within
0.3 m), the error that builds is the start's, not any controller's. This module measures it:
the plant is started exactly as the runner starts it (testbed.runner.Runner.start), driven
open loop by a sequence of commands, one per control period, and the largest |e_y| (the
runner's Frenet error of the true pose) over ``window_s`` is minimised over the sequence by
differential evolution (scipy.optimize), then polished by Nelder-Mead.

What a result is: the max e_y of the best sequence *found*. The least that any command
sequence reaches over the window is at most that (a search may miss a better one), and any
controller's run has at least its own max over its first ``window_s``. So a search is not a
proof: where it finds more than a goal allows, it says that no sequence it tried meets the
goal, with the car, the reference and every future known, which no controller has.
scripts/robustness.py uses it for a delay's miss that the delay known from the start does not
remove.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import differential_evolution, minimize

from mpc.frenet import FrenetTracker
from testbed.experiment import Setup
from testbed.runner import Runner


@dataclass(frozen=True)
class BestStart:
    """The best open-loop start found: its max |e_y| (m) over the window, the window (s) and
    the commands, one (w_delta in rad/s, a in m/s^2) per control period."""

    e_y_max_m: float
    window_s: float
    commands: tuple[tuple[float, float], ...]


class _Still:
    """A controller the runner can reset; it is never stepped."""

    name = "best-start"

    def reset(self, state=None) -> None:
        pass


def best_start(setup: Setup, window_s: float, seed: int = 0, generations: int = 60,
               popsize: int = 12, polish_evals: int = 3000) -> BestStart:
    """Search the commands of the first ``window_s`` (rounded up to whole control periods)
    for the least max |e_y| over them (module docstring), within the limits the runner holds
    every controller to (the plant's: |w_delta| <= w_max, |a| <= a_max). Deterministic for a
    given ``seed``."""
    if not (window_s > 0.0 and math.isfinite(window_s)):
        raise ValueError(f"window_s must be a positive time, not {window_s!r}")
    ts = setup.control_period_s
    n = max(math.ceil(window_s / ts - 1e-9), 1)
    runner = Runner(setup.trajectory, {"best-start": _Still()}, setup.plant_factory,
                    setup.config)
    plant = runner.plants["best-start"]
    w_max, a_max = setup.config.w_max_radps, setup.config.a_max_mps2

    def cost(z: np.ndarray) -> float:
        runner.start()  # the runner's own start: its steady turn, or its placed car
        tracker = FrenetTracker(setup.trajectory)
        worst = 0.0
        for k in range(n):
            st = plant.step(float(z[n + k]), float(z[k]))
            worst = max(worst, abs(tracker.track(st.x_m, st.y_m, st.psi_rad).e_y_m))
        return worst

    bounds = [(-w_max, w_max)] * n + [(-a_max, a_max)] * n
    found = differential_evolution(cost, bounds, seed=seed, maxiter=generations,
                                   popsize=popsize, tol=0.0, polish=False)
    z, best = found.x, float(found.fun)
    polished = minimize(cost, z, method="Nelder-Mead", bounds=bounds,
                        options={"maxfev": polish_evals, "xatol": 1e-4, "fatol": 1e-7})
    if float(polished.fun) < best:
        z, best = polished.x, float(polished.fun)
    return BestStart(best, n * ts, tuple((float(z[k]), float(z[n + k])) for k in range(n)))
