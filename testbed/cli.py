"""The ``testbed`` command line (docs/contract.md): the only reader of argv.

Exit codes: 0 success; 1 a run finished but a controller lost the track or failed; 2 bad input,
reported on stderr as one line naming the file, line or option, with no traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from testbed.controllers import UnknownControllerError
from testbed.csvio import InputError
from testbed.scenarios import SCENARIOS, UnknownScenarioError, scenario

# Only what the parser needs is imported here: `testbed --help` must answer at once. Each
# command imports its own numerics (mpc, mujoco, matplotlib, the solvers).

EXIT_OK, EXIT_LOST, EXIT_BAD_INPUT = 0, 1, 2


def one_line(text: str) -> str:
    """``text`` with every character that would break a line (for ``str.splitlines`` too:
    vertical tab, form feed, the information separators, NEL, the Unicode line and paragraph
    separators) written as an escape, so a message that quotes a user's file stays one line."""
    return "".join(c if len(("x" + c + "x").splitlines()) == 1 else repr(c)[1:-1] for c in text)


class _Parser(argparse.ArgumentParser):
    """argparse prints the usage line and one error line, and exits 2: as the contract says."""


def _finite_float(text: str, zero_ok: bool) -> float:
    """A finite float above zero (or at least zero); argparse's one-line error otherwise."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (v >= 0.0 if zero_ok else v > 0.0) or v == float("inf"):
        what = "zero or positive" if zero_ok else "a positive number"
        raise argparse.ArgumentTypeError(f"must be {what}: {text!r}")
    return v


def _positive_float(text: str) -> float:
    return _finite_float(text, zero_ok=False)


def _non_negative_float(text: str) -> float:
    return _finite_float(text, zero_ok=True)


def _latency(text: str) -> str | float:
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


def _fraction(text: str) -> float:
    v = _finite_float(text, zero_ok=False)
    if v > 1.0:
        raise argparse.ArgumentTypeError(f"a fraction in (0, 1], not {text!r}")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1: {text!r}")
    return v


# The options that shape a reference file, with their defaults: given with --scenario they
# would do nothing, so they are refused there.
FILE_OPTIONS = {"scale": 1.0, "speed": None, "laps": 1, "lower_speed": False, "smoothing": 0.005,
                "speed_profile": False, "rest": None, "closed": False, "safety": 0.97}


def _add_reference_options(p: argparse.ArgumentParser) -> None:
    """The options that shape a --trajectory file, shared by `trajectory`, `run` and `certify`."""
    p.add_argument("--scale", type=_positive_float, default=1.0,
                   help="multiply x and y by F (e.g. 0.0667 for a full-size track at 1:15)")
    p.add_argument("--speed", type=_positive_float, default=None, metavar="MPS",
                   help="constant reference speed for a file without t_s or v_mps; with "
                        "--speed-profile, the speed cap")
    p.add_argument("--speed-profile", action="store_true",
                   help="compute the fastest speed profile within the car's limits (lateral "
                        "and longitudinal acceleration, steering rate and their changes)")
    p.add_argument("--rest", choices=["start", "end", "both"], default=None,
                   help="with --speed-profile: start from rest, stop at the end, or both")
    p.add_argument("--safety", type=_fraction, default=0.97, metavar="F",
                   help="with --speed-profile: the fraction of each limit the profile may use "
                        "(default 0.97; 0.7 keeps the lateral acceleration within 2.8 m/s^2)")
    p.add_argument("--closed", action="store_true",
                   help="the path is a loop (otherwise it is closed only when its last point "
                        "repeats its first within 1 mm)")
    p.add_argument("--laps", type=_positive_int, default=1, metavar="N",
                   help="laps of a closed path")
    p.add_argument("--lower-speed", action="store_true",
                   help="lower the speed profile until the reference is feasible, and say so")
    p.add_argument("--smoothing", type=_positive_float, default=0.005, metavar="M",
                   help="RMS distance (m) the smoothed path may keep from the points "
                        "(default 0.005)")


def _check_scenario_options(args: argparse.Namespace) -> None:
    """A built-in scenario is fixed: options that shape a file would be silently ignored."""
    if getattr(args, "scenario", None) is None:
        return
    given = [k for k, d in FILE_OPTIONS.items() if getattr(args, k, d) != d]
    if given:
        opts = ", ".join("--" + k.replace("_", "-") for k in given)
        raise InputError(f"{opts}: shape(s) a --trajectory file; a --scenario is built in and "
                         f"takes none")


def _load(args: argparse.Namespace, path: Path, require_feasible: bool = True):
    from testbed.reference_file import load_reference

    return load_reference(
        path, scale=args.scale, speed_mps=args.speed, laps=args.laps,
        lower_speed=args.lower_speed, smoothing_m=args.smoothing,
        require_feasible=require_feasible, speed_profile=args.speed_profile, rest=args.rest,
        closed=args.closed, safety=args.safety,
    )


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("lpv-mpc-testbed")
    except PackageNotFoundError:  # run from a checkout that is not installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="testbed",
        description="LPV MPC vs NMPC trajectory tracking on a MuJoCo model of the GIPSA-lab "
                    "scaled car.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.add_parser("scenarios", help="list the built-in scenarios",
                   description="List the built-in scenarios: name, length, duration, description.")
    p = sub.add_parser(
        "trajectory",
        help="load a reference file (or a scenario), print its ranges and feasibility",
        description="Load a reference file exactly as `testbed run --trajectory` does, print its "
                    "length, curvature and speed ranges and the feasibility verdict; exit 2 if "
                    "it is malformed or infeasible.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("file", nargs="?", type=Path, help="CSV with x_m,y_m[,t_s|v_mps]")
    src.add_argument("--scenario", choices=list(SCENARIOS), help="a built-in scenario instead")
    _add_reference_options(p)
    p.add_argument("--plot", type=Path, metavar="PNG", help="draw the reference to this PNG")
    p.add_argument("--export", type=Path, metavar="CSV",
                   help="write the reference exactly as a run uses it: "
                        "s_m,x_m,y_m,psi_rad,kappa_1pm,v_mps,t_s")
    p.add_argument("--overwrite", action="store_true", help="replace existing --plot/--export")

    p = sub.add_parser(
        "openloop",
        help="drive the MuJoCo plant open loop from a command file",
        description="Drive the plant with a CSV t_s,a_mps2,w_delta_radps (each command held "
                    "until the next row; sampled once per 0.1 s control period), starting at "
                    "rest or at --speed along +x from the origin, and write "
                    "t_s,x_m,y_m,psi_rad,v_mps,delta_rad,yaw_rate_radps,v_y_mps once per "
                    "period.",
    )
    p.add_argument("--inputs", type=Path, required=True, metavar="FILE")
    p.add_argument("--out", type=Path, required=True, metavar="FILE")
    p.add_argument("--plant", choices=["sav", "ideal"], default="sav",
                   help="sav: identified tyres, servo and motor dynamics (default); ideal: "
                        "MuJoCo friction, no delays")
    p.add_argument("--speed", type=_non_negative_float, default=0.0, metavar="MPS",
                   help="initial speed (default 0: at rest)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")

    p = sub.add_parser(
        "certify",
        help="load (or compute) the LPV MPC's terminal certificate and check it",
        description="Load the terminal cost, set and gain of a parameter set (shipped with the "
                    "package or cached), or compute them from the LMIs (cvxpy + Clarabel), "
                    "check them in numpy and print the operating envelope they certify. With "
                    "--scenario or --trajectory, also check that the reference lies in that "
                    "envelope. Exit 0 only if every check passes.",
    )
    p.add_argument("--params", choices=["tuned", "table1"], default="tuned",
                   help="the parameter set (default tuned, as testbed run uses)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scenario", choices=list(SCENARIOS), default=None,
                     help="a built-in reference to check against the envelope")
    src.add_argument("--trajectory", type=Path, metavar="FILE", help="a reference file instead")
    _add_reference_options(p)
    p.add_argument("--out", type=Path, metavar="FILE", help="write the ingredients as JSON")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")

    from testbed.controllers import CONTROLLERS

    ctrl_help = "; ".join(f"{n}: {d[0]}" for n, d in CONTROLLERS.items())
    p = sub.add_parser(
        "run",
        help="run controllers in lockstep against identical MuJoCo plants",
        description="Run controllers in lockstep at 10 Hz, each on its own copy of the MuJoCo "
                    "plant started from the same state, and write a result folder: "
                    "summary.json, one CSV per controller, figures/ and replay.html. "
                    "Exit 1 if a controller lost the track or failed.",
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scenario", choices=list(SCENARIOS), default=None,
                     help="built-in scenario (default paper)")
    src.add_argument("--trajectory", type=Path, metavar="FILE", help="a reference file instead")
    _add_reference_options(p)
    p.add_argument("--controllers", default="lpv,nmpc", metavar="LIST",
                   help=f"comma separated (default lpv,nmpc). {ctrl_help}")
    p.add_argument("--plant", choices=["sav", "ideal"], default="sav",
                   help="sav: identified tyres, servo and motor dynamics (default); ideal: "
                        "MuJoCo friction, no delays")
    p.add_argument("--latency", type=_latency, default="none", metavar="none|measured|MS",
                   help="computation delay: none (default), measured (the step time), or a "
                        "fixed number of milliseconds")
    p.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                   help="run length; a controller that lasts it completes (default: until "
                        "each reaches the end of the reference, at most 1.25 times its "
                        "duration plus 2 s)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="result folder (default results/<scenario>-<UTC time>)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into an existing non-empty --out folder")
    p.add_argument("--seed", type=int, default=0, help="seed of noise and perturbations")
    p.add_argument("--perturb", default=None, metavar="KEY=VALUE,...",
                   help="seeded faults: mass, inertia, tyre_stiffness, friction (scales), "
                        "patch (friction scale on a 2 m band at 40 %% of the reference), "
                        "delay_s (extra actuator delay), noise (sensor noise scale), offset_m "
                        "(initial lateral offset), solver_max_iter (solver budget); see "
                        "docs/testbed.md")
    p.add_argument("--params", choices=["tuned", "table1"], default="tuned",
                   help="controller parameters: tuned on the MuJoCo car (default) or the "
                        "paper's Table 1 as printed (docs/tuning.md)")
    p.add_argument("--no-compensation", action="store_true",
                   help="do not wrap the controllers in the plant's delay and understeer "
                        "compensation")
    p.add_argument("--no-replay", action="store_true", help="skip replay.html")
    p.add_argument("--no-plots", action="store_true", help="skip figures/")

    p = sub.add_parser(
        "replay",
        help="view a finished run in meshcat (live, or as standalone HTML)",
        description="Serve the meshcat replay of a finished run from an HTTP server bound to "
                    "127.0.0.1 only and print its URL (Ctrl-C to stop), or with --html write "
                    "the standalone replay file (no server). The page follows a car (chase "
                    "view) or shows the whole track (overview), with a readout of time, speed "
                    "and errors; append #t=12.5&view=overview&car=NAME&play=0 to its URL to "
                    "open it at a time, view or car.",
    )
    p.add_argument("dir", type=Path, metavar="DIR", help="a result folder of testbed run")
    p.add_argument("--html", type=Path, metavar="FILE", help="write a standalone HTML replay")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --html file")
    p.add_argument("--port", type=int, metavar="N",
                   help="port on 127.0.0.1 (default: the first free one from 7000; 0: any)")
    p.add_argument("--open", action="store_true", help="open the page in the web browser")

    p = sub.add_parser(
        "bench",
        help="time every controller and LPV backend on the same states",
        description="Run a scenario once with lpv to record the states, then time each "
                    "controller on those same states (warm-up excluded, repeated); print the "
                    "median, p95 and max of solve and step time and the ratio to the fastest.",
    )
    p.add_argument("--scenario", choices=list(SCENARIOS), default="paper")
    p.add_argument("--controllers", default=None, metavar="LIST",
                   help="comma separated (default: all)")
    p.add_argument("--plant", choices=["sav", "ideal"], default="sav")
    p.add_argument("--repeats", type=_positive_int, default=3, metavar="N")
    p.add_argument("--duration", type=_positive_float, default=None, metavar="S")
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --json file")
    return parser


def _cmd_scenarios(_: argparse.Namespace) -> int:
    rows = []
    for name, sc in SCENARIOS.items():
        t = sc.trajectory()
        rows.append((name, f"{t.total_length_m:.1f}", f"{t.duration_s:.1f}", sc.description))
    w = max(len(r[0]) for r in rows)
    print(f"{'name':<{w}}  {'length_m':>8}  {'duration_s':>10}  description")
    for name, length, dur, desc in rows:
        print(f"{name:<{w}}  {length:>8}  {dur:>10}  {desc}")
    return EXIT_OK


def _print_reference(traj, report, points: int | None, lowered: bool,
                     closure: str | None = None) -> None:
    kind = closure or ("closed" if traj.closed else "open")
    print(f"source        {traj.source}")
    if points is not None:
        print(f"points        {points} ({kind} path, {traj.laps} lap{'s' * (traj.laps > 1)})")
    print(f"length        {traj.length_m:.3f} m per lap, {traj.total_length_m:.3f} m in all")
    print(f"duration      {traj.duration_s:.2f} s")
    if points is not None:
        dev_mm = 1e3 * traj.smoothing_deviation_m
        print(f"smoothing     largest distance to the points {dev_mm:.1f} mm")
    k0, k1 = report.kappa_range_1pm
    rmin = 1.0 / max(abs(k0), abs(k1)) if max(abs(k0), abs(k1)) > 0 else float("inf")
    print(f"curvature     {k0:.3f} .. {k1:.3f} 1/m (smallest radius {rmin:.3f} m)")
    v0, v1 = report.speed_range_mps
    a0, a1 = report.accel_range_mps2
    print(f"speed         {v0:.3f} .. {v1:.3f} m/s{' (lowered to be feasible)' if lowered else ''}")
    print(f"acceleration  {a0:.3f} .. {a1:.3f} m/s^2; lateral up to "
          f"{report.max_lateral_accel_mps2:.3f} m/s^2")
    print(f"steering      up to {report.max_steering_rad:.3f} rad (atan(L kappa)), rate up to "
          f"{report.max_steering_rate_radps:.3f} rad/s; identified steady state up to "
          f"{report.max_identified_steering_rad:.3f} rad")
    print(f"per period    acceleration change up to {report.max_accel_change_mps2:.3f} m/s^2, "
          f"steering-rate change up to {report.max_steering_rate_change_radps:.3f} rad/s")
    if report.rest_start_m or report.rest_end_m:
        ends = [f"starts from rest ({report.rest_start_m:.2f} m below "
                f"{report.envelope.v_min_mps:g} m/s)"] if report.rest_start_m else []
        if report.rest_end_m:
            ends.append(f"stops at the end ({report.rest_end_m:.2f} m below "
                        f"{report.envelope.v_min_mps:g} m/s)")
        print(f"rest          {'; '.join(ends)}: outside the certified speed range there")
    print(f"envelope      {report.envelope.describe()}")
    for w in report.warnings:
        print(f"warning       {w.message()}")
    if report.feasible:
        print("feasible      yes")
    else:
        for v in report.violations:
            print(f"infeasible    {v.message()}")


def _cmd_trajectory(args: argparse.Namespace) -> int:
    from mpc.feasibility import check_feasibility

    _check_scenario_options(args)
    for out in (args.plot, args.export):
        if out is not None and out.exists() and not args.overwrite:
            raise InputError(f"{out}: exists; pass --overwrite to replace it")
    points_xy = None
    closure = None
    if args.scenario:
        traj = scenario(args.scenario).trajectory()
        report, npts, lowered, label = check_feasibility(traj), None, False, args.scenario
    else:
        loaded = _load(args, args.file, require_feasible=False)
        traj, report = loaded.trajectory, loaded.report
        npts, lowered, label = loaded.points, loaded.speed_lowered, str(args.file)
        points_xy, closure = loaded.points_xy, loaded.closure
    _print_reference(traj, report, npts, lowered, closure)
    if args.plot:
        from testbed.plots import plot_reference

        out = plot_reference(traj, report, args.plot, title=label, points=points_xy)
        print(f"plot          {out}")
    if args.export:
        from testbed.results import export_reference

        n = export_reference(args.export, traj)
        print(f"export        {n} rows to {args.export}")
    if not report.feasible:
        from testbed.reference_file import infeasibility_message

        src = Path(label) if not args.scenario else Path(args.scenario)
        raise InputError(infeasibility_message(src, report, args.lower_speed))
    return EXIT_OK


def _cmd_openloop(args: argparse.Namespace) -> int:
    from testbed.openloop import PlantDiverged, run_openloop_file

    if args.out.exists() and not args.overwrite:
        raise InputError(f"{args.out}: exists; pass --overwrite to replace it")
    if args.out.is_dir():
        raise InputError(f"{args.out}: is a folder; --out names a CSV file")
    try:
        n = run_openloop_file(args.inputs, args.out, args.plant, args.speed)
    except PlantDiverged as exc:
        print(f"testbed openloop: the plant diverged: {exc}; rows so far written to {args.out}",
              file=sys.stderr)
        return EXIT_LOST
    print(f"wrote {n} rows to {args.out}")
    return EXIT_OK


def _cmd_certify(args: argparse.Namespace) -> int:
    import numpy as np

    from mpc.feasibility import check_feasibility
    from mpc.params import PRESETS
    from mpc.terminal import TerminalSynthesisError
    from testbed.terminal_cache import load_certificate, write_certificate

    _check_scenario_options(args)
    if args.out is not None:
        if args.out.exists() and not args.overwrite:
            raise InputError(f"{args.out}: exists; pass --overwrite to replace it")
        if args.out.is_dir():
            raise InputError(f"{args.out}: is a folder; --out names a JSON file")
    params = PRESETS[args.params]
    try:
        ing, source = load_certificate(params, warn=lambda m: print(f"testbed certify: {m}",
                                                                    file=sys.stderr))
    except TerminalSynthesisError as exc:
        print(f"testbed certify: parameters {params.name}: {exc}", file=sys.stderr)
        return EXIT_LOST
    c = ing.checks
    b = ing.box
    half = np.sqrt(np.diag(ing.Y_at(b.centre))) * np.asarray(params.scaling)
    where = {"shipped": "shipped with the package", "cache": "from the cache",
             "computed": "computed"}[source]
    print(f"certificate   {params.name} ({where}; key {ing.key})")
    print(f"parameters    {params.name}: alpha {params.alpha}, gamma {ing.gamma:g}, "
          f"{params.discretisation} prediction model, inputs per period (eq. 11 units)")
    print(f"envelope      {ing.envelope.describe()}")
    print(f"rho box       v in [{b.rho_min[0]:.3f}, {b.rho_max[0]:.3f}] m/s, rho2 in "
          f"[{b.rho_min[1]:.3f}, {b.rho_max[1]:.3f}] 1/m; per period {b.drho_max[0]:.4f}, "
          f"{b.drho_max[1]:.4f}")
    print(f"input room    u~max ({ing.u_tilde_max[0]:.4f}, {ing.u_tilde_max[1]:.4f}) of "
          f"u_max ({params.u_max[0]:g}, {params.u_max[1]:g}), eq. 11 units")
    print(f"terminal set  half-widths at the box centre: e_y {half[0]:.4f} m, e_psi "
          f"{half[1]:.4f} rad, v {half[2]:.4f} m/s, delta {half[3]:.4f} rad")
    print(f"check         {c['rho_points']} rho points, {c['grid_points']} (rho, rho+) pairs; "
          f"decrease condition max eig {c['max_decrease_eig']:.2e} (of ||alpha P||); input "
          f"use {c['max_input_ratio']:.4f}; state use {c['max_state_ratio']:.4f}; "
          f"cond P up to {c['max_cond_P']:.3g}")
    du = ", ".join(f"{x:.4f}" for x in c["terminal_du_max"])
    print(f"Delta-u       terminal law up to ({du}) of ({c['du_max'][0]:g}, {c['du_max'][1]:g}) "
          f"per period, eq. 11 units")
    print(f"verdict       {'passed' if c['passed'] else 'FAILED: ' + c['failed']}")
    ok = bool(c["passed"])
    if args.trajectory is not None or args.scenario is not None:
        if args.trajectory is not None:
            traj, label = _load(args, args.trajectory, require_feasible=False).trajectory, \
                str(args.trajectory)
        else:
            traj, label = scenario(args.scenario).trajectory(), args.scenario
        rep = check_feasibility(traj, envelope=ing.envelope)
        inside = "yes" if rep.feasible else "NO: " + rep.violations[0].message()
        print(f"reference     {label} within the envelope: {inside}")
        ok = ok and rep.feasible
    if args.out is not None:
        if not write_certificate(args.out, ing, warn=lambda m: print(f"testbed certify: {m}",
                                                                      file=sys.stderr)):
            return EXIT_LOST
        print(f"written       {args.out}")
    return EXIT_OK if ok else EXIT_LOST


def _reference_for(args: argparse.Namespace):
    """(trajectory, scenario name, source label, lost bounds) from --scenario/--trajectory."""
    _check_scenario_options(args)
    if args.trajectory is not None:
        loaded = _load(args, args.trajectory)
        return loaded.trajectory, args.trajectory.stem, str(args.trajectory), (0.5, 1.0)
    name = args.scenario or "paper"
    sc = scenario(name)
    return sc.trajectory(), name, name, (sc.lost_e_y_m, sc.lost_e_psi_rad)


def _fmt(v, scale=1.0, digits=4):
    return "-" if v is None else f"{v * scale:.{digits}g}"


RUN_COLUMNS = ("controller", "status", "e_y rms/max (cm)", "e_psi rms/max (rad)",
               "v err rms/max (m/s)", "solve med/p95/max (ms)", "step med/p95/max (ms)",
               "fail", "miss", "da (m/s²), dw (rad/s)")


def _ratio_baseline(names: list[str]) -> str | None:
    """The controller the others' times are divided by: ``lpv``, else the first LPV variant."""
    if "lpv" in names:
        return "lpv"
    return next((n for n in names if n.startswith("lpv")), None)


def _print_run_table(summary: dict) -> None:
    """The run's table (every column with its unit), what the counters count, and the time
    ratios to the LPV MPC (the paper's headline figure is the NMPC / LPV MPC ratio)."""
    rows = []
    for n, c in summary["controllers"].items():
        ey, ep, ev = c["lateral_error_m"], c["heading_error_rad"], c["speed_error_mps"]
        so, st = c["solve_time_ms"], c["step_time_ms"]
        sm = c.get("command_smoothness", {})
        rows.append([
            n, c["status"], f"{_fmt(ey['rms'], 100, 3)}/{_fmt(ey['max'], 100, 3)}",
            f"{_fmt(ep['rms'], 1, 3)}/{_fmt(ep['max'], 1, 3)}",
            f"{_fmt(ev['rms'], 1, 3)}/{_fmt(ev['max'], 1, 3)}",
            f"{_fmt(so['median'], 1, 3)}/{_fmt(so['p95'], 1, 3)}/{_fmt(so['max'], 1, 3)}",
            f"{_fmt(st['median'], 1, 3)}/{_fmt(st['p95'], 1, 3)}/{_fmt(st['max'], 1, 3)}",
            str(c["solver_failures"]), str(c["deadline_misses"]),
            f"{_fmt(sm.get('a_change_rms_max_mps2'), 1, 2)}, "
            f"{_fmt(sm.get('w_change_rms_max_radps'), 1, 2)}",
        ])
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(RUN_COLUMNS)]

    def line(cells):
        return "  ".join(c.ljust(w) if i < 2 else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths, strict=True))).rstrip()

    print(line(RUN_COLUMNS))
    for r, c in zip(rows, summary["controllers"].values(), strict=True):
        print(line(r))
        if c.get("error"):
            print(f"{'':{widths[0]}s}  {c['error']}")
    ts_ms = 1e3 * summary.get("control_period_s", 0.1)
    import textwrap

    print(textwrap.fill(
        f"fail: steps whose solve returned no usable solution (a fallback was applied); miss: "
        f"steps whose whole controller step took longer than the {ts_ms:g} ms control period; "
        f"da, dw: the largest RMS over 2 s of the per-period change of a and w_delta", 100))
    names = list(summary["controllers"])
    base = _ratio_baseline(names)
    if base is None or len(names) < 2:
        return
    b = summary["controllers"][base]
    for n in names:
        if n == base:
            continue
        c = summary["controllers"][n]
        parts = []
        for key, what in (("solve_time_ms", "solve"), ("step_time_ms", "step")):
            num, den = c[key], b[key]
            if den["median"] > 0 and den["mean"] > 0 and c["steps"] and b["steps"]:
                parts.append(f"{what} {num['median'] / den['median']:.3g}x "
                             f"(means {num['mean'] / den['mean']:.3g}x)")
        if parts:
            paper = "; the paper: NMPC / LPV MPC optimisation time 7x (means)" \
                if n.startswith("nmpc") else ""
            print(f"{n} / {base} time, medians: {', '.join(parts)}{paper}")


def _cmd_run(args: argparse.Namespace) -> int:
    import datetime

    import numpy as np

    from testbed.controllers import build_controllers, describe, parse_controllers
    from testbed.perturb import parse as parse_perturb
    from testbed.plant import Plant
    from testbed.results import (
        build_summary,
        write_figures_and_replay,
        write_json_atomic,
        write_logs,
    )
    from testbed.runner import Clock, RunConfig, Runner, default_duration_s

    names = parse_controllers(args.controllers)
    pert = parse_perturb(args.perturb)
    traj, name, source, (lost_y, lost_psi) = _reference_for(args)
    if args.out is None:
        stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
        out = Path("results") / f"{name}-{stamp}"
    else:
        out = args.out
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not args.overwrite:
        raise InputError(f"--out {out}: folder is not empty; pass --overwrite to write into it")
    from mpc.params import PRESETS, InconsistentParametersError

    try:
        controllers = build_controllers(
            names, traj, PRESETS[args.params],
            plant=None if args.no_compensation else args.plant,
            solver_max_iter=pert.solver_max_iter)
    except InconsistentParametersError as exc:
        raise InputError(f"{source}: {exc}") from None
    probe = Plant(args.plant)
    duration = args.duration if args.duration is not None else default_duration_s(traj)
    config = RunConfig(duration_s=duration, latency=args.latency, lost_e_y_m=lost_y,
                       lost_e_psi_rad=lost_psi, a_max_mps2=probe.a_max_mps2,
                       w_max_radps=probe.w_delta_max_radps,
                       fixed_duration=args.duration is not None, noise=pert.noise,
                       seed=args.seed, offset_m=pert.offset_m)

    def make_plant():
        plant = Plant(args.plant, seed=args.seed, perturbation=pert if pert.any else None)
        if pert.patch != 1.0:
            s = 0.4 * traj.total_length_m
            r = traj.sample(s)
            plant.set_patch(float(r.x_m), float(r.y_m), float(np.cos(r.psi_rad)),
                            float(np.sin(r.psi_rad)), 1.0, pert.patch)
        return plant

    runner = Runner(traj, controllers, make_plant, config)
    clock = Clock()
    latency = args.latency if isinstance(args.latency, str) else f"{args.latency:g} ms"
    settings = [f"{args.plant} plant", f"parameters {args.params}", f"latency {latency}",
                f"seed {args.seed}",
                "perturb " + (args.perturb if pert.any else "none")]
    if args.no_compensation:
        settings.append("no compensation")
    limit = (f"{duration:.1f} s simulated" if args.duration is not None else
             f"the reference's {traj.duration_s:.1f} s, at most {duration:.1f} s simulated")
    print(f"running {','.join(names)} on {name} ({'; '.join(settings)}), {limit}; results in "
          f"{out}", flush=True)
    # The bar comes after the header, and counts the reference's time (the slack beyond it is
    # for a car that lags behind).
    bar = _progress_bar(duration if args.duration is not None else traj.duration_s, names,
                        probe.control_period_s)

    def progress(k: int, n: int) -> None:
        if _STOP["requested"]:
            raise KeyboardInterrupt  # the signal came while a solver held it
        if bar:
            bar.update(k)

    try:
        runs = runner.run(progress=progress)
    except Exception as exc:  # a bug in the loop itself: keep what was logged, say what failed
        runs = runner.runs
        for r in runs.values():
            if r.status == "running":
                r.status, r.error = "failed", f"the run stopped: {exc!r}"
    finally:
        if bar:
            bar.close()
    out.mkdir(parents=True, exist_ok=True)
    write_logs(out, traj, runs)
    summary = build_summary(name, traj, source, runs, config, args.plant, probe.dt,
                            probe.control_period_s, clock.elapsed_s, args.seed,
                            soft_error_box=PRESETS[args.params].e_max[:3])
    for n, c in summary["controllers"].items():
        c["description"] = describe(n)
    summary["params"] = args.params
    summary["perturb"] = pert.changes()
    summary["compensation"] = None if args.no_compensation else args.plant
    write_json_atomic(out / "summary.json", summary)
    problems = write_figures_and_replay(out, traj, runs, title=f"{name}, {args.plant} plant",
                                        plots=not args.no_plots, replay=not args.no_replay,
                                        bounds=summary["bounds"])
    _print_run_table(summary)
    print(f"results in {out} ({clock.elapsed_s:.1f} s)")
    for p in problems:
        print(f"testbed run: warning: {p}", file=sys.stderr)
    bad = [n for n, c in summary["controllers"].items() if c["status"] != "completed"]
    if any(c["status"] == "interrupted" for c in summary["controllers"].values()):
        print("testbed run: interrupted; the results so far are written", file=sys.stderr)
    return EXIT_LOST if bad else EXIT_OK


class _Bar:
    """Simulated time out of the reference's duration, on stderr (tqdm; off on a pipe)."""

    def __init__(self, total_s: float, desc: str, ts: float) -> None:
        from tqdm import tqdm

        self._ts = ts
        self._t = tqdm(total=round(total_s, 1), desc=desc, file=sys.stderr, leave=False,
                       disable=None, mininterval=0.5,
                       bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s "
                                  "simulated [{elapsed}<{remaining}]")

    def update(self, k: int) -> None:
        t = round(k * self._ts, 1)
        if t > self._t.total:  # a car still short of the end, in the run's slack
            self._t.total = t
        self._t.update(t - self._t.n)

    def close(self) -> None:
        self._t.close()


def _progress_bar(total_s: float, names: list[str], ts: float):
    """A progress bar for runs that last more than a few seconds."""
    if total_s * len(names) < 20.0:
        return None
    return _Bar(total_s, ",".join(names), ts)


def _cmd_replay(args: argparse.Namespace) -> int:
    from testbed.replay import load_run, render_html, serve, write_html

    if args.port is not None and not 0 <= args.port <= 65535:
        raise InputError(f"--port {args.port}: not a port number (0 to 65535)")
    if args.html is not None and args.html.exists() and not args.overwrite:
        raise InputError(f"{args.html}: exists; pass --overwrite to replace it")
    replay = load_run(args.dir)
    if args.html is not None:
        write_html(args.html, replay)
        print(f"wrote {args.html}")
        return EXIT_OK
    server = serve(render_html(replay), args.port)
    host, port = server.server_address[:2]
    url = f"http://{host}:{port}/"
    print(f"replay of {args.dir} at {url} (Ctrl-C to stop)", flush=True)
    if args.open:
        import webbrowser

        webbrowser.open(url, new=2)
    import threading

    try:
        threading.Event().wait()  # until Ctrl-C or SIGTERM (main's handlers)
    except KeyboardInterrupt:
        pass
    finally:
        server.shutdown()
        server.server_close()
    return EXIT_OK


def _cmd_bench(args: argparse.Namespace) -> int:
    from testbed.bench import DEFAULT_CONTROLLERS, bench, table
    from testbed.controllers import parse_controllers
    from testbed.results import environment, write_json_atomic

    names = parse_controllers(args.controllers) if args.controllers else list(DEFAULT_CONTROLLERS)
    if args.json is not None and args.json.exists() and not args.overwrite:
        raise InputError(f"{args.json}: exists; pass --overwrite to replace it")
    traj = scenario(args.scenario).trajectory()
    duration = args.duration if args.duration is not None else traj.duration_s
    results, n = bench(traj, names, args.plant, args.repeats, duration,
                       progress=lambda name: print(f"timing {name} ...", file=sys.stderr))
    print(f"{args.scenario} on the {args.plant} plant: {n} states x {args.repeats} passes, "
          f"first steps of each pass excluded; times in ms")
    print(table(results))
    if args.json is not None:
        write_json_atomic(args.json, {"scenario": args.scenario, "states": n,
                                      "repeats": args.repeats, "controllers": results,
                                      "environment": environment()})
        print(f"wrote {args.json}")
    return EXIT_OK


COMMANDS = {
    "run": _cmd_run,
    "replay": _cmd_replay,
    "bench": _cmd_bench,
    "certify": _cmd_certify,
    "scenarios": _cmd_scenarios,
    "trajectory": _cmd_trajectory,
    "openloop": _cmd_openloop,
}


_STOP = {"requested": False}


def _interrupt(signum, frame):
    # A flag as well as the exception: a solver may catch the KeyboardInterrupt raised inside
    # its own callback (CasADi's IPOPT interface turns it into a solver status), and the
    # runner then stops at the next period on the flag.
    _STOP["requested"] = True
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    import signal

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:  # a bare `testbed`: say what it does
        parser.print_help()
        return EXIT_OK
    # SIGTERM (a job scheduler, `kill`) and SIGINT stop a command like Ctrl-C; `run` then
    # writes what it has. SIGINT is set explicitly: a process started in the background by a
    # non-interactive shell inherits it ignored.
    _STOP["requested"] = False
    old = {s: signal.signal(s, _interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return COMMANDS[args.command](args)
    except KeyboardInterrupt:
        print(f"testbed {args.command}: interrupted", file=sys.stderr)
        return EXIT_LOST
    except (InputError, UnknownScenarioError, UnknownControllerError) as exc:
        print(f"testbed {args.command}: error: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # `testbed scenarios | head`
        return EXIT_OK
    finally:
        for s, h in old.items():
            signal.signal(s, h)


if __name__ == "__main__":
    sys.exit(main())
