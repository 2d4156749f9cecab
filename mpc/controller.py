"""The interface every controller follows, and its typed results.

A controller takes the measured state and the time and returns a command and a
:class:`StepResult`. It keeps only warm-start state: no printing, sleeping, logging or file I/O.
A failed solve never raises out of :meth:`Controller.step`. The controller falls back to the
shifted previous plan, then to a safe stop, and says so in the result.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray


class Status(enum.Enum):
    """Outcome of one optimisation, mapped from each solver's own codes."""

    OPTIMAL = "optimal"
    INACCURATE = "inaccurate"  # solved to a loose tolerance; the solution is used
    INFEASIBLE = "infeasible"
    MAX_ITERATIONS = "max_iterations"
    FAILED = "failed"  # numerical trouble, an exception inside the solver, a bad projection

    @property
    def usable(self) -> bool:
        return self in (Status.OPTIMAL, Status.INACCURATE)


class Fallback(enum.Enum):
    NONE = "none"
    SHIFTED = "shifted"  # the previous plan, one step on
    STOP = "stop"  # brake gently with the steering held


class MeasuredState(Protocol):
    """What a controller reads of the car (testbed.plant.VehicleState has these)."""

    x_m: float
    y_m: float
    psi_rad: float
    v_mps: float
    delta_rad: float


@dataclass(frozen=True)
class State:
    """A concrete MeasuredState: a pose, speed and steering angle (m, m, rad, m/s, rad).

    ``yaw_rate_radps`` (rad/s) and ``v_y_mps`` (lateral velocity of the centre of gravity, m/s)
    are optional measurements; :mod:`mpc.compensation.compensator` uses them when they are given.
    """

    x_m: float
    y_m: float
    psi_rad: float
    v_mps: float
    delta_rad: float
    yaw_rate_radps: float | None = None
    v_y_mps: float | None = None


@dataclass(frozen=True)
class Command:
    """Longitudinal acceleration (m/s^2) and steering rate (rad/s)."""

    a_mps2: float
    w_delta_radps: float


@dataclass(frozen=True)
class StepResult:
    """What one controller step did.

    ``solve_time_ms`` is the optimisation alone (the paper's "optimisation time");
    ``step_time_ms`` the whole step (projection, scheduling, matrix updates, solve), both from
    ``time.perf_counter``. ``predicted_states`` are physical (e_y, e_psi, v, delta) or, for the
    NMPC, (x, y, psi, v, delta), over the horizon; ``predicted_inputs`` physical (a, w_delta).
    """

    status: Status
    fallback: Fallback
    solve_time_ms: float
    step_time_ms: float
    iterations: int
    s_m: float
    e_y_m: float
    e_psi_rad: float
    v_ref_mps: float
    predicted_states: NDArray = field(default_factory=lambda: np.zeros((0, 4)))
    predicted_inputs: NDArray = field(default_factory=lambda: np.zeros((0, 2)))
    terminal_value: float = float("nan")  # e_N' Pset e_N (<= 1 inside the terminal set)
    message: str = ""

    def with_step_time(self, step_time_ms: float) -> StepResult:
        """This result with another ``step_time_ms`` (a wrapper's whole step): what
        ``dataclasses.replace`` gives, at a fifth of its cost on the hot path (no __init__)."""
        new = object.__new__(StepResult)
        new.__dict__.update(self.__dict__)
        new.__dict__["step_time_ms"] = step_time_ms
        return new

    @property
    def csv_status(self) -> str:
        """The CSV status column: the solver status, with the fallback taken if any."""
        if self.fallback is Fallback.NONE:
            return self.status.value
        return f"{self.status.value}+{self.fallback.value}"


class PlanFallback:
    """The fallback of every controller: the shifted previous plan, then a gentle stop.

    Works in the controller's own input units. ``u_max`` and ``du_max`` bound the inputs and
    their change per step; the stop brakes at half the acceleration limit with the steering
    rate at zero, and every fallback input is kept within ``du_max`` of the last applied one.
    """

    def __init__(self, u_max: NDArray, du_max: NDArray) -> None:
        self.u_max = np.asarray(u_max, dtype=float)
        self.du_max = np.asarray(du_max, dtype=float)
        self.reset()

    def reset(self) -> None:
        self.u_prev = np.zeros(2)
        self._plan: NDArray | None = None  # (N, 2)
        self._age = 0

    def accept(self, plan: NDArray) -> NDArray:
        """Record an optimal plan (N, 2); return its first input, now the applied one."""
        self._plan = np.array(plan, dtype=float).reshape(-1, 2)
        self._age = 0
        self.u_prev = self._plan[0].copy()
        return self.u_prev

    @property
    def plan(self) -> NDArray | None:
        return self._plan

    def next(self) -> tuple[NDArray, Fallback]:
        """The input to apply after a failed solve, and which fallback it is."""
        self._age += 1
        if self._plan is not None and self._age < len(self._plan):
            u, fb = self._plan[self._age].copy(), Fallback.SHIFTED
        else:
            u, fb = np.array([-0.5 * self.u_max[0], 0.0]), Fallback.STOP
        u = np.clip(u, self.u_prev - self.du_max, self.u_prev + self.du_max)
        self.u_prev = u
        return u, fb


def fallback_step(
    fb: PlanFallback, t0: float, status: Status, solve_ms: float, iters: int, s: float,
    e_y: float, e_psi: float, v_ref: float, message: str, to_physical: float = 1.0,
) -> tuple[Command, StepResult]:
    """The command and result of a failed step: the fallback's input (times ``to_physical``,
    for controllers that work in other input units) and the status that caused it."""
    import time

    u, kind = fb.next()
    res = StepResult(
        status=status, fallback=kind, solve_time_ms=solve_ms,
        step_time_ms=(time.perf_counter() - t0) * 1e3, iterations=iters, s_m=s, e_y_m=e_y,
        e_psi_rad=e_psi, v_ref_mps=v_ref, message=message,
    )
    return Command(float(u[0] * to_physical), float(u[1] * to_physical)), res


class Controller(Protocol):
    name: str

    def reset(self, state: MeasuredState) -> None: ...

    def step(self, t_s: float, state: MeasuredState) -> tuple[Command, StepResult]: ...
