"""References no one here tuned for: 1:15 segments of real circuits, a stop-and-go law, a hairpin.

These are what ``scripts/circuits.py`` and its test run through ``testbed run``, written as the
CSV files a user would give:

- :func:`circuit_segment`: the first ``length_m`` of a TUMFTM circuit's centre line
  (``testbed/data/tumftm/centerlines``, full scale, OpenStreetMap), scaled to the 1:15 car, as
  ``x_m,y_m`` points about 0.33 m apart; run with ``--speed-profile``.
- :func:`stop_and_go`: a time-stamped ``t_s,x_m,y_m`` law on a gentle S-curve that waits at
  rest, launches, slows, speeds up and stops again, with jerk-limited (smoothstep) speed changes.
- :func:`hairpin`: ``x_m,y_m`` points of a straight, a 180 degree turn of 0.5 m radius and a
  straight back; run with ``--speed-profile``, which brakes into it.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

SCALE = 1.0 / 15.0  # the SAV is a 1:15 car


def circuit_names() -> list[str]:
    """The TUMFTM circuits shipped with the package, sorted."""
    folder = resources.files("testbed") / "data" / "tumftm" / "centerlines"
    return sorted(p.name[:-4] for p in folder.iterdir() if p.name.endswith(".csv"))


def circuit_segment(name: str, length_m: float = 120.0, scale: float = SCALE
                    ) -> tuple[NDArray, NDArray]:
    """The first ``length_m`` (m, at the car's scale) of a circuit's centre line, starting at
    the origin: the file's points in order, scaled, up to that chord length."""
    src = resources.files("testbed") / "data" / "tumftm" / "centerlines" / f"{name}.csv"
    with resources.as_file(src) as p:
        d = np.loadtxt(p, delimiter=",", comments="#")
    x, y = d[:, 0] * scale, d[:, 1] * scale
    chord = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    keep = chord <= length_m
    return x[keep] - x[0], y[keep] - y[0]


def _smoothstep(u: NDArray) -> NDArray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


# (start s, end s, speed at start, speed at end) of the stop-and-go law, m/s.
STOP_AND_GO = ((0.0, 1.0, 0.0, 0.0), (1.0, 4.0, 0.0, 1.2), (4.0, 10.0, 1.2, 1.2),
               (10.0, 12.0, 1.2, 0.6), (12.0, 16.0, 0.6, 0.6), (16.0, 19.0, 0.6, 1.4),
               (19.0, 26.0, 1.4, 1.4), (26.0, 30.0, 1.4, 0.0), (30.0, 31.0, 0.0, 0.0))


def stop_and_go(dt_s: float = 0.05) -> tuple[NDArray, NDArray, NDArray]:
    """Time stamps (s) and positions (m) of the stop-and-go law (module docstring): waits 1 s,
    launches to 1.2 m/s in 3 s, slows to 0.6, speeds up to 1.4, stops in 4 s and waits 1 s,
    along y = sin(2 pi x / 25) m."""
    t = np.arange(0.0, STOP_AND_GO[-1][1], dt_s)
    v = np.zeros_like(t)
    for a, b, va, vb in STOP_AND_GO:
        m = (t >= a) & (t < b)
        v[m] = va + (vb - va) * _smoothstep((t[m] - a) / (b - a))
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt_s)])
    xs = np.linspace(0.0, 1.2 * s[-1], 20001)
    ys = np.sin(2.0 * np.pi * xs / 25.0)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xs), np.diff(ys)))])
    x, y = np.interp(s, arc, xs), np.interp(s, arc, ys)
    return t, x, y


def hairpin(radius_m: float = 0.5, straight_m: float = 8.0, spacing_m: float = 0.05
            ) -> tuple[NDArray, NDArray]:
    """Points of a straight, a left 180 degree turn of ``radius_m`` and a straight back."""
    a = np.arange(0.0, straight_m, spacing_m)
    th = np.arange(0.0, np.pi, spacing_m / radius_m)
    x = np.concatenate([a, straight_m + radius_m * np.sin(th), straight_m - a])
    y = np.concatenate([np.zeros_like(a), radius_m * (1.0 - np.cos(th)),
                        np.full_like(a, 2.0 * radius_m)])
    return x, y


def write_csv(path: Path, columns: dict[str, NDArray]) -> Path:
    """A reference file as ``testbed run --trajectory`` reads it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    names = list(columns)
    data = np.column_stack([columns[n] for n in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.6f")
    return path
