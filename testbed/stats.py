"""The statistics every report uses, computed in one place.

``time_stats``: mean, median, p95 and max of a series of times (ms), finite values only;
``error_stats``: RMS and max of |e| of an error series. ``None`` where there is no data.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np


def time_stats(values: Iterable[float]) -> dict:
    a = np.asarray(list(values), dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"mean": None, "median": None, "p95": None, "max": None}
    return {"mean": float(a.mean()), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def error_stats(values: Iterable[float]) -> dict:
    a = np.asarray(list(values), dtype=float)
    if a.size == 0:
        return {"rms": None, "max": None}
    return {"rms": float(np.sqrt(np.mean(a**2))), "max": float(np.max(np.abs(a)))}


__all__ = ["error_stats", "time_stats"]
