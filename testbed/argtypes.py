"""argparse types for the command line: each refuses a bad value with argparse's one-line error
(exit 2), before any work."""

from __future__ import annotations

import argparse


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
    if text in ("none", "measured"):
        return text
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"none, measured or a number of milliseconds, not {text!r}") from None
    if not 0.0 <= v < 1e5:
        raise argparse.ArgumentTypeError(f"a latency in ms from 0 to 1e5, not {text!r}")
    return v


def fraction(text: str) -> float:
    v = finite_float(text, zero_ok=False)
    if v > 1.0:
        raise argparse.ArgumentTypeError(f"a fraction in (0, 1], not {text!r}")
    return v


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
