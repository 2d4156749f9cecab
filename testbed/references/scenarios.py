"""Built-in scenarios: named references the testbed runs, all feasible for the SAV.

Each scenario builds a :class:`mpc.reference.trajectory.Trajectory` (cached) and carries the bounds
beyond which a controller counts as having lost the track (the Frenet model's validity region,
Assumption 2). Data files are shipped in ``testbed/data`` with their licences (see its README);
nothing is read from outside the package at run time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import TYPE_CHECKING

from testbed.suggest import unknown

if TYPE_CHECKING:
    import numpy as np

    from mpc.reference.trajectory import Trajectory

# The builders import mpc (and with it numpy and scipy) when they run: listing the scenarios,
# and building the command line's parser, must stay fast (`testbed --help`).
DEG = math.pi / 180.0


@dataclass(frozen=True)
class Scenario:
    """A named reference and the error bounds that mean the track is lost."""

    name: str
    description: str
    builder: Callable[[], Trajectory]
    lost_e_y_m: float = 0.5
    lost_e_psi_rad: float = 1.0

    def trajectory(self) -> Trajectory:
        return _build(self.name)


class UnknownScenarioError(KeyError):
    def __str__(self) -> str:  # KeyError quotes its message; say it plainly
        return str(self.args[0])


def _data_path(name: str):
    return resources.files("testbed") / "data" / name


def _load_xy(name: str, header_lines: int = 1) -> tuple[np.ndarray, np.ndarray]:
    import numpy as np

    with resources.as_file(_data_path(name)) as p:
        d = np.loadtxt(p, delimiter=",", skiprows=header_lines)
    return d[:, 0], d[:, 1]


# ----------------------------------------------------------------------------- builders
def _paper() -> Trajectory:
    """Speed changes within 0.5-2 m/s; left and right turns of radius 0.7 to 4 m."""
    from mpc.reference.generators import Segment, from_segments

    S, A = Segment.straight, Segment.arc
    # Speed changes sit between two pieces long enough for a blend that keeps v dv/ds within
    # 0.6 m/s^2 (from_segments refuses them otherwise).
    segs = [
        S(2.0, 1.0),
        A(2.0, 90 * DEG, 1.0),
        S(4.5, 1.0),
        S(4.5, 1.8),  # speed up
        A(3.0, -120 * DEG, 1.8),
        S(3.5, 1.8),
        S(3.5, 1.2),  # slow down
        A(1.2, 180 * DEG, 1.2),
        S(2.0, 1.2),
        A(1.5, -90 * DEG, 1.2),  # S-bend
        A(1.5, 90 * DEG, 1.2),
        S(2.0, 1.2),
        S(2.0, 0.7),
        A(0.7, -150 * DEG, 0.7),  # tight right at low speed
        S(4.5, 0.7),
        S(4.5, 1.6),
        S(3.0, 2.0),  # fastest stretch
        A(4.0, 60 * DEG, 2.0),
        S(6.5, 2.0),
        S(6.5, 1.1),
        A(1.0, -90 * DEG, 1.1),
        S(3.2, 1.1),
        S(3.2, 0.5),  # slowest stretch (0.5 m/s)
        A(0.8, 90 * DEG, 0.5),
        S(4.8, 0.5),
        S(4.8, 1.5),
        A(2.5, 180 * DEG, 1.5),
        S(2.0, 1.5),
    ]
    return from_segments(segs, kappa_blend_m=0.8, accel_mps2=0.6, source="paper")


def _circle() -> Trajectory:
    import numpy as np

    from mpc.reference.trajectory import Trajectory

    r = 1.5
    t = Trajectory.from_curvature(
        lambda s: np.full_like(s, 1.0 / r),
        np.zeros_like,
        2 * np.pi * r,
        1.0,
        y0=-r,
        closed=True,
        source="circle",
    )
    return t.with_laps(3)


def _lemniscate() -> Trajectory:
    """Lemniscate of Gerono x = a sin u, y = a sin u cos u (a figure eight), two laps."""
    import numpy as np

    from mpc.reference.path_fit import from_path

    a = 2.5
    u = np.linspace(0.0, 2 * np.pi, 2000, endpoint=False)
    t = from_path(
        a * np.sin(u), a * np.sin(u) * np.cos(u), 1.0, closed=True, smoothing_m=1e-5,
        source="lemniscate",
    )
    return t.with_laps(2)


def _lane_change() -> Trajectory:
    """Double lane change, about 0.45 m to the left and back, at 1.5 m/s."""
    from mpc.reference.generators import Segment, from_segments

    S, A = Segment.straight, Segment.arc
    th, r, v = 30 * DEG, 2.0, 1.5
    segs = [S(5.0, v), A(r, th, v), A(r, -th, v), S(4.0, v), A(r, -th, v), A(r, th, v), S(6.0, v)]
    return from_segments(segs, kappa_blend_m=0.6, source="lane-change")


def _slalom() -> Trajectory:
    """Sinusoidal curvature kappa(s) = k sin(2 pi s / lambda) with a smooth onset and end."""
    import numpy as np

    from mpc.reference.generators import smoothstep
    from mpc.reference.trajectory import Trajectory

    k0, lam, n, ramp, lead = 0.9, 4.0, 6, 4.0, 3.0
    length = 2 * lead + n * lam

    def env(s):
        return smoothstep((s - lead) / ramp) * smoothstep((length - lead - s) / ramp)

    def denv(s, h=1e-6):
        return (env(s + h) - env(s - h)) / (2 * h)

    def kappa(s):
        return k0 * env(s) * np.sin(2 * np.pi * (s - lead) / lam)

    def dkappa(s):
        w = 2 * np.pi / lam
        return k0 * (denv(s) * np.sin(w * (s - lead)) + env(s) * w * np.cos(w * (s - lead)))

    return Trajectory.from_curvature(kappa, dkappa, length, 1.2, source="slalom")


def _chicane() -> Trajectory:
    """A clothoid double chicane at 1.2 m/s: two S-bends of 1.5 m radius (40-80-40 degrees each
    way), joined by clothoids (curvature blends of 1 m) and a 2 m straight between them."""
    from mpc.reference.generators import Segment, from_segments

    S, A = Segment.straight, Segment.arc
    v, r = 1.2, 1.5
    segs = [S(3.0, v), A(r, 40 * DEG, v), A(r, -80 * DEG, v), A(r, 40 * DEG, v), S(2.0, v),
            A(r, -40 * DEG, v), A(r, 80 * DEG, v), A(r, -40 * DEG, v), S(3.0, v)]
    return from_segments(segs, kappa_blend_m=1.0, source="chicane")


def _hairpin() -> Trajectory:
    """Fast approach, braking, a 180 degree turn of 0.5 m radius, and acceleration out."""
    from mpc.reference.generators import Segment, from_segments

    S, A = Segment.straight, Segment.arc
    segs = [
        S(5.0, 1.5),
        S(5.0, 0.6),
        A(0.5, 180 * DEG, 0.6),
        S(5.0, 0.6),
        S(5.0, 1.5),
    ]
    return from_segments(segs, kappa_blend_m=0.5, accel_mps2=0.6, source="hairpin")


def _gipsa_track() -> Trajectory:
    """The lab's measured track, smoothed (5 mm RMS), two laps at up to 1.25 m/s."""
    from mpc.reference.feasibility import limit_speed
    from mpc.reference.path_fit import from_path

    x, y = _load_xy("gipsa_track.csv")
    t = from_path(x, y, 1.25, closed=True, smoothing_m=0.005, source="gipsa-track")
    # Slow down where the identified car's understeer would need more than the steering limit.
    return limit_speed(t, identified_steering=True).with_laps(2)


def _spielberg() -> Trajectory:
    """A 120 m segment of the Red Bull Ring race line at 1:15 scale, up to 1.8 m/s."""
    import numpy as np

    from mpc.reference.feasibility import limit_speed
    from mpc.reference.path_fit import from_path

    x, y = _load_xy("spielberg_raceline.csv")
    x, y = x / 15.0, y / 15.0
    chord = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    keep = chord <= 120.0
    t = from_path(
        x[keep] - x[0], y[keep] - y[0], 1.8, closed=False, smoothing_m=0.01,
        source="spielberg (TUMFTM racetrack-database, 1:15)",
    )
    return limit_speed(t, identified_steering=True)


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in [
        Scenario(
            "paper",
            "the paper's section 5 in spirit: speed 0.5-2 m/s, left and right turns of 0.7-4 m "
            "radius",
            _paper,
        ),
        Scenario(
            "gipsa-track",
            "the GIPSA-lab test track (measured, smoothed), two laps at up to 1.25 m/s",
            _gipsa_track,
        ),
        Scenario("circle", "circle of 1.5 m radius at 1 m/s, three laps", _circle),
        Scenario("lemniscate", "figure eight (Gerono, 2.5 m) at 1 m/s, two laps", _lemniscate),
        Scenario("lane-change", "double lane change of 0.45 m at 1.5 m/s", _lane_change),
        Scenario("slalom", "six slalom periods of 4 m, curvature up to 0.9 1/m, 1.2 m/s", _slalom),
        Scenario("chicane", "a clothoid double chicane at 1.2 m/s: two S-bends of 1.5 m radius",
                 _chicane),
        Scenario(
            "hairpin", "braking from 1.5 to 0.6 m/s into a 0.5 m radius hairpin and out", _hairpin
        ),
        Scenario(
            "spielberg",
            "120 m of the Red Bull Ring race line at 1:15 scale (TUMFTM), up to 1.8 m/s",
            _spielberg,
        ),
    ]
}


def scenario(name: str) -> Scenario:
    """The built-in scenario ``name``; :class:`UnknownScenarioError` lists the valid names."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise UnknownScenarioError(
            unknown("scenario", name, SCENARIOS)
        ) from None


@cache
def _build(name: str) -> Trajectory:
    return SCENARIOS[name].builder()
