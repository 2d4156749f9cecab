"""Reading a reference trajectory file (``testbed trajectory FILE``, ``testbed run --trajectory``).

Format (docs/contract.md, "Trajectory file"): CSV, comma separated, one header line naming the
columns (a leading ``#`` is allowed), SI units. Required ``x_m,y_m`` (or ``x,y``); optional
``t_s`` (the reference is then the time law of the paper's eq. 1) or ``v_mps`` (a speed profile
along the path); other columns are ignored. Blank lines and later ``#`` comment lines are
skipped. Every problem raises :class:`InputError` whose message names the file and, where there
is one, the line (1-based, as an editor shows it) and the column.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mpc.reference.feasibility import (
    FeasibilityReport,
    InfeasibleReferenceError,
    check_feasibility,
    limit_speed,
)
from mpc.reference.feasibility import speed_profile as fastest_profile
from mpc.reference.path_fit import from_path, from_timed_path
from mpc.reference.trajectory import Trajectory, TrajectoryError
from testbed.output.csvio import InputError, numeric_columns, read_rows

__all__ = ["InputError", "LoadedReference", "load_reference", "read_columns"]

MIN_POINTS = 6  # a quintic smoothing spline needs six
# The longest reference a run drives, all laps together: 20 km is almost 3 hours at the car's
# 2 m/s, and reference.csv stays a few megabytes.
MAX_TOTAL_LENGTH_M = 20_000.0


@dataclass(frozen=True)
class LoadedReference:
    """A reference read from a file, with its feasibility report and what was done to it."""

    trajectory: Trajectory
    report: FeasibilityReport
    points: int
    speed_lowered: bool
    path: Path
    points_xy: tuple[np.ndarray, np.ndarray]  # the file's points, scaled, before smoothing
    closure: str = "open"  # "open", or "closed (...)" with the reason


_ALIASES = {"x": "x_m", "y": "y_m", "t": "t_s", "v": "v_mps"}


def read_columns(path: Path) -> dict[str, np.ndarray]:
    """The recognised columns of a trajectory file as float arrays, validated row by row."""
    header, rows = read_rows(path)
    names = [_ALIASES.get(h, h) for h in header]
    if len(header) == 1:
        raise InputError(
            f"{path}:1: the header has one column ({header[0]!r}); the file must be comma "
            f"separated with columns x_m,y_m"
        )
    missing = [c for c in ("x_m", "y_m") if c not in names]
    if missing:
        raise InputError(
            f"{path}:1: missing column {' and '.join(missing)} (header is {','.join(header)}; "
            f"x_m,y_m or x,y is required)"
        )
    for dup in {n for n in names if names.count(n) > 1 and n in _ALIASES.values()}:
        raise InputError(f"{path}:1: column {dup} appears twice")
    wanted = [c for c in ("x_m", "y_m", "t_s", "v_mps") if c in names]
    if "t_s" in wanted and "v_mps" in wanted:
        raise InputError(f"{path}:1: give t_s (a time law) or v_mps (a speed profile), not both")
    out, lines = numeric_columns(path, names, rows, wanted)
    if len(rows) < MIN_POINTS:
        raise InputError(f"{path}: {len(rows)} points; at least {MIN_POINTS} are needed")
    with np.errstate(over="ignore", invalid="ignore"):
        step = np.hypot(np.diff(out["x_m"]), np.diff(out["y_m"]))
    still = step == 0.0
    if "t_s" in out and still.any() and not still.all():
        # A time-stamped car may wait at the start and at the end (a start from rest, a stop
        # at the end): repeated points there are a rest, anywhere else a stop mid-path.
        moving = np.flatnonzero(~still)
        still[: moving[0]] = False
        still[moving[-1] + 1 :] = False
        if still.any():
            k = int(np.argmax(still)) + 1
            raise InputError(
                f"{path}:{lines[k]}: the car stands still mid-path (the point of line "
                f"{lines[k - 1]} again); a time-stamped reference may stop only at its ends")
    elif np.any(still):
        k = int(np.argmax(still)) + 1
        raise InputError(f"{path}:{lines[k]}: point repeats the previous one (line {lines[k - 1]})")
    if "t_s" in out and np.any(np.diff(out["t_s"]) <= 0.0):
        k = int(np.argmax(np.diff(out["t_s"]) <= 0.0)) + 1
        raise InputError(
            f"{path}:{lines[k]}: t_s does not increase ({out['t_s'][k]} after {out['t_s'][k - 1]})"
        )
    if "v_mps" in out and np.any(out["v_mps"] <= 0.0):
        k = int(np.argmax(out["v_mps"] <= 0.0))
        raise InputError(f"{path}:{lines[k]}: v_mps must be positive, got {out['v_mps'][k]:g}")
    return out


REST_CHOICES = ("start", "end", "both")


def load_reference(
    path: str | Path,
    *,
    scale: float = 1.0,
    speed_mps: float | None = None,
    laps: int = 1,
    lower_speed: bool = False,
    smoothing_m: float = 0.005,
    require_feasible: bool = True,
    speed_profile: bool = False,
    rest: str | None = None,
    closed: bool = False,
    safety: float = 0.97,
) -> LoadedReference:
    """Load, smooth and check a trajectory file, as ``testbed run --trajectory`` does.

    ``scale`` multiplies x and y (0.1 for a full-size track at 1:10); ``speed_mps`` is the
    constant speed of a file without ``t_s`` or ``v_mps``, or the cap of ``speed_profile``;
    ``speed_profile`` computes the fastest profile within ``safety`` times the car's limits
    (:func:`mpc.reference.feasibility.speed_profile`), with ``rest`` ("start", "end" or "both")
    starting from or stopping at rest; ``laps`` repeats a closed path; ``closed`` closes the path
    (it is otherwise closed only when its last point repeats its first); ``lower_speed`` lowers the
    speed profile until the reference is feasible instead of refusing it. Raises
    :class:`InputError` (one line, naming the file) on any problem, infeasibility included
    unless ``require_feasible`` is false (then the report says it).
    """
    p = Path(path)
    if not (math.isfinite(scale) and scale > 0.0):
        raise InputError(f"--scale must be a positive number, got {scale}")
    if speed_mps is not None and not (math.isfinite(speed_mps) and speed_mps > 0.0):
        raise InputError(f"--speed must be a positive number of m/s, got {speed_mps}")
    if laps < 1:
        raise InputError(f"--laps must be at least 1, got {laps}")
    if rest is not None and rest not in REST_CHOICES:
        raise InputError(f"--rest must be one of {', '.join(REST_CHOICES)}, got {rest!r}")
    if rest is not None and not speed_profile:
        raise InputError("--rest shapes the speed profile: it needs --speed-profile")
    if safety != 0.97 and not speed_profile:
        raise InputError("--safety sets the margin of --speed-profile: it needs --speed-profile")
    if not 0.0 < safety <= 1.0:
        raise InputError(f"--safety must be a fraction in (0, 1], got {safety}")
    if speed_profile and lower_speed:
        raise InputError("--speed-profile already keeps the speed within the limits; "
                         "--lower-speed is for a given profile")
    cols = read_columns(p)
    with np.errstate(over="ignore", invalid="ignore"):
        x, y = cols["x_m"] * scale, cols["y_m"] * scale
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise InputError(f"{p}: --scale {scale:g} takes the coordinates beyond floating point")
    has_law = "t_s" in cols or "v_mps" in cols
    if speed_profile and has_law:
        raise InputError(f"{p}: --speed-profile computes the speed, and this file gives its own "
                         f"({'t_s' if 't_s' in cols else 'v_mps'}); drop one")
    if has_law and speed_mps is not None:
        raise InputError(f"{p}: --speed is for files without t_s or v_mps, and this one has one")
    if not has_law and speed_mps is None and not speed_profile:
        raise InputError(f"{p}: no t_s or v_mps column; give a constant speed with --speed MPS "
                         f"or compute one with --speed-profile")
    closed_arg = True if closed else None
    try:
        if "t_s" in cols:
            if closed:
                raise InputError(f"{p}: a time-stamped reference is open; --closed does not apply")
            traj = from_timed_path(
                cols["t_s"], x, y, smoothing_m=smoothing_m, source=str(p)
            )
        elif speed_profile:
            path_only = from_path(x, y, 1.0, closed=closed_arg, smoothing_m=smoothing_m,
                                             source=str(p))
            traj = fastest_profile(
                path_only, speed_mps, safety=safety, identified_steering=True,
                rest_start=rest in ("start", "both"),
                rest_end=rest in ("end", "both"), source=f"{p} (speed profile)")
        else:
            v = cols["v_mps"] if "v_mps" in cols else float(speed_mps)  # type: ignore[arg-type]
            traj = from_path(x, y, v, closed=closed_arg, smoothing_m=smoothing_m,
                                        source=str(p))
        if laps > 1:
            if not traj.closed:
                raise InputError(f"{p}: --laps {laps} needs a closed path, and this one is open "
                                 f"(--closed closes it)")
            if laps * traj.length_m > MAX_TOTAL_LENGTH_M:
                raise InputError(f"{p}: {laps} laps of {traj.length_m:.1f} m is "
                                 f"{laps * traj.length_m:.3g} m; at most {MAX_TOTAL_LENGTH_M:g} m "
                                 f"is accepted")
            traj = traj.with_laps(laps)
    except (TrajectoryError, InfeasibleReferenceError) as exc:
        raise InputError(f"{p}: {exc}") from None
    report = check_feasibility(traj)
    lowered = False
    if not report.feasible and lower_speed:
        try:
            traj = limit_speed(traj)
        except ValueError as exc:
            raise InputError(f"{p}: {exc}") from None
        report = check_feasibility(traj)
        lowered = True
    if require_feasible and not report.feasible:
        raise InputError(infeasibility_message(p, report, lower_speed))
    if traj.closed:
        closure = "closed (--closed)" if closed else "closed (its last point repeats its first)"
    else:
        closure = "open"
    return LoadedReference(traj, report, len(x), lowered, p, (x, y), closure)


def infeasibility_message(path: Path, report: FeasibilityReport, lower_speed: bool) -> str:
    """One line naming every broken limit and where."""
    hint = "" if lower_speed else " (--lower-speed lowers the speed profile where that helps)"
    broken = "; ".join(v.message() for v in report.violations)
    return f"{path}: infeasible reference: {broken}{hint}"
