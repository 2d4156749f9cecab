"""argparse types for the command line: each refuses a bad value with argparse's one-line error
(exit 2), before any work."""

from __future__ import annotations

import argparse

from testbed.limits import LATENCY_WORDS, Limit, latency_problem


def finite_float(text: str, zero_ok: bool) -> float:
    """A finite float above zero (or at least zero); argparse's one-line error otherwise."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (v >= 0.0 if zero_ok else v > 0.0) or v == float("inf"):
        what = "zero or positive" if zero_ok else "a positive number"
        raise argparse.ArgumentTypeError(f"must be {what}: {text!r}")
    return v


def positive_float(text: str) -> float:
    return finite_float(text, zero_ok=False)


def non_negative_float(text: str) -> float:
    return finite_float(text, zero_ok=True)


def latency(text: str) -> str | float:
    """none, measured or milliseconds within testbed.limits.LATENCY_MS."""
    if text in LATENCY_WORDS:
        return text
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(latency_problem(text)) from None
    problem = latency_problem(v)
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return v


def limited(limit: Limit):
    """A number (or whole number) within ``limit``, one of testbed.limits' table: the same
    bounds and words as the campaign loader's and Experiment.check's."""
    def parse(text: str):
        try:
            v = int(text) if limit.integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"not a {'whole number' if limit.integer else 'number'}: {text!r}") from None
        problem = limit.problem(v)
        if problem:
            raise argparse.ArgumentTypeError(problem)
        return v

    parse.__name__ = limit.what
    return parse


def _whole(text: str, low: int, what: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if v < low:
        raise argparse.ArgumentTypeError(f"must be {what}: {text!r}")
    return v


def positive_int(text: str) -> int:
    return _whole(text, 1, "at least 1")


def non_negative_int(text: str) -> int:
    """A whole number, zero or more (a seed)."""
    return _whole(text, 0, "zero or more")


def bounded(kind, low: float, high: float, what: str):
    """``kind`` (one of the above) within [low, high]: a value beyond what the testbed can
    represent is refused as an option, not found later as an overflow."""
    def parse(text: str):
        v = kind(text)
        if not low <= v <= high:
            raise argparse.ArgumentTypeError(f"{what} from {low:g} to {high:g}, not {text!r}")
        return v

    parse.__name__ = kind.__name__
    return parse
