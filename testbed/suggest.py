""""Did you mean" for a misspelt name: an option, a scenario, a controller, a fault, a figure.

The nearest names by :func:`difflib.get_close_matches` (Ratcliff/Obershelp similarity of at
least 0.6, the library's default) or the names it begins, so that ``--sceanrio`` finds
``--scenario``, ``pape`` finds ``paper`` and ``tyre`` finds ``tyre_stiffness``, while a name
like nothing known gets no guess.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


def nearest(name: str, choices: Iterable[str]) -> list[str]:
    """The choices ``name`` may have meant: those it begins (``tyre`` for
    ``tyre_stiffness``), else the two most similar (module docstring); may be empty."""
    choices = [str(c) for c in choices]
    if name:
        starts = [c for c in choices if c.startswith(name) and c != name]
        if starts:
            return starts[:2]
    return difflib.get_close_matches(name, choices, n=2)


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` (or ``'x' or 'y'``) for the choices nearest ``name``, or ""
    when none is near."""
    close = nearest(name, choices)
    return f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""


def unknown(kind: str, name: str, choices: Iterable[str]) -> str:
    """``unknown KIND 'name' (did you mean ...?); choose from a, b, c``."""
    choices = [str(c) for c in choices]
    return f"unknown {kind} {name!r}{did_you_mean(name, choices)}; choose from {', '.join(choices)}"


__all__ = ["did_you_mean", "nearest", "unknown"]
