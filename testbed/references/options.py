"""The options that shape a reference (--trajectory FILE and its options, or --scenario NAME),
shared by `testbed trajectory`, `run` and `certify`."""

from __future__ import annotations

import argparse
from pathlib import Path

from testbed.argtypes import limited
from testbed.limits import REFERENCE_LIMITS, REST
from testbed.output.csvio import InputError

# The options that shape a reference file, with their defaults: given with --scenario they
# would do nothing, so they are refused there.
FILE_OPTIONS = {"scale": 1.0, "speed": None, "laps": 1, "lower_speed": False, "smoothing": 0.005,
                "speed_profile": False, "rest": None, "closed": False, "safety": 0.97}


_FLAGS = ("speed_profile", "closed", "lower_speed")


def reference_option_problem(key: str, value: object) -> str | None:
    """Why ``value`` is not a value of the file option ``key`` (an unknown key, its kind, its
    range: testbed.limits), or None."""
    if key not in FILE_OPTIONS:
        return f"unknown option; the options are {', '.join(sorted(FILE_OPTIONS))}"
    if key in _FLAGS:
        return None if isinstance(value, bool) else f"{value!r} is not true or false"
    if key == "rest":
        return None if value in (None, *REST) else f"must be {', '.join(REST)}, not {value!r}"
    if key == "speed" and value is None:
        return None  # the file's own speeds
    return REFERENCE_LIMITS[key].problem(value)


def add_reference_options(p: argparse.ArgumentParser) -> None:
    """The options that shape a --trajectory file, shared by `trajectory`, `run` and `certify`."""
    p.add_argument("--scale", type=limited(REFERENCE_LIMITS["scale"]),
                   default=FILE_OPTIONS["scale"],
                   help="multiply x and y by F (e.g. 0.0667 for a full-size track at 1:15)")
    p.add_argument("--speed", type=limited(REFERENCE_LIMITS["speed"]),
                   default=FILE_OPTIONS["speed"], metavar="MPS",
                   help="constant reference speed for a file without t_s or v_mps; with "
                        "--speed-profile, the speed cap")
    p.add_argument("--speed-profile", action="store_true",
                   help="compute the fastest speed profile within the car's limits (lateral "
                        "and longitudinal acceleration, steering rate and their changes)")
    p.add_argument("--rest", choices=list(REST), default=FILE_OPTIONS["rest"],
                   help="with --speed-profile: start from rest, stop at the end, or both")
    p.add_argument("--safety", type=limited(REFERENCE_LIMITS["safety"]),
                   default=FILE_OPTIONS["safety"], metavar="F",
                   help="with --speed-profile: the fraction of each limit the profile may use "
                        "(default 0.97; 0.7 keeps the lateral acceleration within 2.8 m/s^2)")
    p.add_argument("--closed", action="store_true",
                   help="the path is a loop (otherwise it is closed only when its last point "
                        "repeats its first within 1 mm)")
    p.add_argument("--laps", type=limited(REFERENCE_LIMITS["laps"]),
                   default=FILE_OPTIONS["laps"],
                   metavar="N",
                   help="laps of a closed path")
    p.add_argument("--lower-speed", action="store_true",
                   help="lower the speed profile until the reference is feasible, and say so")
    p.add_argument("--smoothing", type=limited(REFERENCE_LIMITS["smoothing"]),
                   default=FILE_OPTIONS["smoothing"], metavar="M",
                   help="RMS distance (m) the smoothed path may keep from the points "
                        "(default 0.005)")


def check_scenario_options(args: argparse.Namespace) -> None:
    """A built-in scenario is fixed: options that shape a file would be silently ignored."""
    if getattr(args, "scenario", None) is None:
        return
    given = [k for k, d in FILE_OPTIONS.items() if getattr(args, k, d) != d]
    if given:
        opts = ", ".join("--" + k.replace("_", "-") for k in given)
        raise InputError(f"{opts}: shape(s) a --trajectory file; a --scenario is built in and "
                         f"takes none")


def load(args: argparse.Namespace, path: Path, require_feasible: bool = True):
    from testbed.references.from_file import load_reference

    return load_reference(
        path, scale=args.scale, speed_mps=args.speed, laps=args.laps,
        lower_speed=args.lower_speed, smoothing_m=args.smoothing,
        require_feasible=require_feasible, speed_profile=args.speed_profile, rest=args.rest,
        closed=args.closed, safety=args.safety,
    )
