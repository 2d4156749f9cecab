"""Seeded faults and changes to the plant (``testbed run --perturb KEY=VALUE,...``).

=================  ==========================================================  ===========
key                what                                                        default
=================  ==========================================================  ===========
mass               scale of the chassis mass (the wheels are unchanged)        1
inertia            scale of the chassis yaw inertia                            1
tyre_stiffness     scale of both tyre stiffnesses (sav preset)                 1
friction           scale of the friction coefficient (both presets)            1
patch              friction scale inside a low-friction patch, a 2 m wide      1 (none)
                   band across the reference at 40 % of its length
delay_s            extra actuator delay added to steering and drive, s         0
noise              sensor noise scale: 1 means sigma 5 mm on x and y, 5 mrad   0
                   on psi, 10 mm/s on v, 2 mrad on delta, 10 mrad/s on the
                   yaw rate, 10 mm/s on v_y (what controllers see; the
                   metrics use the true state)
offset_m           initial lateral offset from the reference, m                0
solver_max_iter    iteration budget of every solver (forces failures when     none
                   small)
=================  ==========================================================  ===========

Noise draws from ``numpy.random.default_rng(seed)``, one stream per controller, so the same seed
gives the same run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from mpc.controller import State
from testbed.output.csvio import InputError
from testbed.suggest import unknown


@dataclass(frozen=True)
class Perturbation:
    mass: float = 1.0
    inertia: float = 1.0
    tyre_stiffness: float = 1.0
    friction: float = 1.0
    patch: float = 1.0
    delay_s: float = 0.0
    noise: float = 0.0
    offset_m: float = 0.0
    solver_max_iter: int | None = None

    @property
    def any(self) -> bool:
        return self != Perturbation()

    def changes(self) -> dict[str, float | int]:
        """The fields that differ from the nominal car, as given (for the summary)."""
        nominal = Perturbation()
        return {f.name: getattr(self, f.name) for f in fields(self)
                if getattr(self, f.name) != getattr(nominal, f.name)}


LIMITS = {"mass": (0.1, 10.0), "inertia": (0.1, 10.0), "tyre_stiffness": (0.05, 20.0),
           "friction": (0.01, 5.0), "patch": (0.01, 5.0), "delay_s": (0.0, 1.0),
           "noise": (0.0, 100.0), "offset_m": (-0.5, 0.5), "solver_max_iter": (1, 10**6)}


def fault_problem(key: str, value: object) -> str | None:
    """Why ``value`` is not a value of the fault ``key`` (unknown, not a number, outside
    :data:`LIMITS`), or None: the check of a campaign's faults and of Experiment.check."""
    if key not in LIMITS:
        return unknown("fault", key, LIMITS)
    whole = key == "solver_max_iter"
    if isinstance(value, bool) or not isinstance(value, int if whole else (int, float)):
        return f"{value!r} is not {'a whole number' if whole else 'a number'}"
    lo, hi = LIMITS[key]
    if not (math.isfinite(value) and lo <= value <= hi):
        return f"{value} is outside [{lo}, {hi}]"
    return None


def parse(text: str | None) -> Perturbation:
    """``KEY=VALUE,...`` into a Perturbation; one-line :class:`InputError` on bad input."""
    if not text:
        return Perturbation()
    names = {f.name for f in fields(Perturbation)}
    values: dict = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise InputError(f"--perturb: {item!r} is not KEY=VALUE (keys: {', '.join(names)})")
        key, val = (s.strip() for s in item.split("=", 1))
        if key not in names:
            raise InputError(f"--perturb: {unknown('key', key, sorted(names))}")
        if key in values:
            raise InputError(f"--perturb: {key} is given twice")
        try:
            v = int(val) if key == "solver_max_iter" else float(val)
        except ValueError:
            raise InputError(f"--perturb: {key}={val!r} is not a number") from None
        lo, hi = LIMITS[key]
        if not (math.isfinite(v) and lo <= v <= hi):
            raise InputError(f"--perturb: {key}={val} is outside [{lo}, {hi}]")
        values[key] = v
    return Perturbation(**values)


NOISE_SIGMA = {"x_m": 0.005, "y_m": 0.005, "psi_rad": 0.005, "v_mps": 0.01, "delta_rad": 0.002,
               "yaw_rate_radps": 0.01, "v_y_mps": 0.01}


def add_noise(state, scale: float, rng: np.random.Generator):
    """What a controller sees: the state with seeded Gaussian sensor noise (module table)."""
    if scale <= 0.0:
        return state
    return State(**{k: float(getattr(state, k)) + scale * s * float(rng.standard_normal())
                         for k, s in NOISE_SIGMA.items()})
