"""The bounds of an experiment's options: the one table that the command line's option types
(testbed.argtypes), the campaign loader (testbed.sweep.campaign) and :meth:`Experiment.check
<testbed.experiment.Experiment.check>` (a recorded experiment, the Gymnasium environment's)
read, so that a value one of them refuses none of them takes.

Each :class:`Limit` says its kind (a number or a whole number), its range and what the value
is, and :meth:`Limit.problem` gives the one-line reason a value does not fit (None when it
does). The faults of ``--perturb`` keep their table beside their fields
(:data:`testbed.perturb.LIMITS`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Limit:
    """A number in [lo, hi] (``(lo`` with ``low_open``); a whole number with ``integer``."""

    lo: float
    hi: float
    what: str
    low_open: bool = False
    integer: bool = False

    def range_text(self) -> str:
        lo, hi = (f"{int(x)}" if self.integer else f"{x:g}" for x in (self.lo, self.hi))
        return f"{'(' if self.low_open else '['}{lo}, {hi}]"

    def problem(self, v: object) -> str | None:
        """Why ``v`` does not fit (its kind, or the range), or None."""
        if isinstance(v, bool) or not isinstance(v, int if self.integer else (int, float)):
            return f"{v!r} is not {'a whole number' if self.integer else 'a number'}"
        if not math.isfinite(v):
            return f"{v!r} is not finite"
        inside = (self.lo < v if self.low_open else self.lo <= v) and v <= self.hi
        return None if inside else f"{v!r} is outside {self.range_text()} ({self.what})"


# The options that shape a reference file (testbed.references.options: FILE_OPTIONS).
REFERENCE_LIMITS = {
    "scale": Limit(1e-6, 1e6, "a scale"),
    "speed": Limit(0.0, 1e3, "a speed in m/s", low_open=True),
    "laps": Limit(1, 1000, "a number of laps", integer=True),
    "smoothing": Limit(0.0, 1e3, "an RMS distance in m", low_open=True),
    "safety": Limit(0.0, 1.0, "a fraction", low_open=True),
}
# The run's own: a fixed computation delay (ms), the run's length (s, a day at most: 864,000
# control periods) and the seed (numpy's SeedSequence takes any non-negative integer; JSON and
# the records keep it exactly below 2^63).
LATENCY_MS = Limit(0.0, 1e5, "a latency in ms")
LATENCY_WORDS = ("none", "measured")
DURATION_S = Limit(0.0, 86400.0, "a duration in s", low_open=True)
SEED = Limit(0, 2**63 - 1, "a seed", integer=True)
REST = ("start", "end", "both")


def latency_problem(v: object) -> str | None:
    """Why ``v`` is not a latency (none, measured or milliseconds), or None."""
    if isinstance(v, str):
        return None if v in LATENCY_WORDS else (
            f"none, measured or a number of milliseconds, not {v!r}")
    return LATENCY_MS.problem(v)


__all__ = ["DURATION_S", "LATENCY_MS", "LATENCY_WORDS", "REFERENCE_LIMITS", "REST", "SEED",
           "Limit", "latency_problem"]
