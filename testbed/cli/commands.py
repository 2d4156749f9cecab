"""The ``testbed`` command line (docs/contract.md): the only reader of argv.

Exit codes: 0 success; 1 a run finished but a controller lost the track or failed; 2 bad input,
reported on stderr as one line naming the file, line or option, with no traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from testbed import version
from testbed.argtypes import (
    bounded,
    latency,
    limited,
    non_negative_float,
    non_negative_int,
    positive_float,
    positive_int,
)
from testbed.controllers import UnknownControllerError
from testbed.limits import DURATION_S, SEED
from testbed.output.atomic import WriteError
from testbed.output.csvio import InputError
from testbed.plant_names import DEFAULT_PLANT, PLANT_PRESETS, plant_help
from testbed.references.options import add_reference_options, check_scenario_options, load
from testbed.references.scenarios import SCENARIOS, UnknownScenarioError, scenario
from testbed.signals import handling
from testbed.suggest import did_you_mean
from testbed.sweep.watchdog import CELL_S, IDLE_S

# Only what the parser needs is imported here: `testbed --help` must answer at once. Each
# command imports its own numerics (mpc, mujoco, matplotlib, the solvers).

EXIT_OK, EXIT_LOST, EXIT_BAD_INPUT = 0, 1, 2


def one_line(text: str) -> str:
    """``text`` with every character that would break a line (for ``str.splitlines`` too:
    vertical tab, form feed, the information separators, NEL, the Unicode line and paragraph
    separators) written as an escape, so a message that quotes a user's file stays one line."""
    return "".join(c if len(("x" + c + "x").splitlines()) == 1 else repr(c)[1:-1] for c in text)


class _Parser(argparse.ArgumentParser):
    """argparse prints the usage line and one error line, and exits 2: as the contract says.
    Two things added: a misspelt option or value gets "did you mean" (testbed.suggest), and an
    option a command does not know is reported with that command's usage, not the top
    level's."""

    subcommands: argparse._SubParsersAction | None = None

    def _check_value(self, action, value):
        if action.choices is not None and value not in action.choices:
            choices = [str(c) for c in action.choices]
            raise argparse.ArgumentError(
                action, f"invalid choice: {value!r}{did_you_mean(str(value), choices)}; "
                        f"choose from {', '.join(choices)}")

    def parse_args(self, args=None, namespace=None):
        ns, extras = self.parse_known_args(args, namespace)
        if extras:
            command = getattr(ns, "command", None)
            target = (self.subcommands.choices.get(command, self)
                      if self.subcommands is not None and command else self)
            options = [o for a in target._actions for o in a.option_strings]
            hints = "".join(did_you_mean(e.split("=", 1)[0], options) for e in extras
                            if e.startswith("-"))
            target.error(f"unrecognized arguments: {' '.join(extras)}{hints}")
        return ns


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="testbed",
        description="LPV MPC vs NMPC trajectory tracking on a MuJoCo model of the GIPSA-lab "
                    "scaled car.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    parser.subcommands = sub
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
    add_reference_options(p)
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
    p.add_argument("--inputs", type=Path, required=True, metavar="FILE",
                   help="the commands: CSV t_s,a_mps2,w_delta_radps")
    p.add_argument("--out", type=Path, required=True, metavar="FILE",
                   help="the CSV of the states written, one row per 0.1 s period")
    p.add_argument("--plant", choices=list(PLANT_PRESETS), default=DEFAULT_PLANT,
                   help=plant_help())
    p.add_argument("--speed", type=non_negative_float, default=0.0, metavar="MPS",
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
    p.add_argument("--params", default="tuned", metavar="tuned|table1|FILE.toml",
                   help="the parameter set: a preset (default tuned, as testbed run uses) or "
                        "a parameter file (docs/tuning.md, 'Your parameters')")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scenario", choices=list(SCENARIOS), default=None,
                     help="a built-in reference to check against the envelope")
    src.add_argument("--trajectory", type=Path, metavar="FILE", help="a reference file instead")
    add_reference_options(p)
    p.add_argument("--out", type=Path, metavar="FILE", help="write the ingredients as JSON")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")

    from testbed.controllers import CONTROLLERS, left_out_entry_points, plugin_entry_points

    ctrl_help = "; ".join(f"{n}: {d[0]}" for n, d in CONTROLLERS.items())
    eps = plugin_entry_points()
    if eps:
        ctrl_help += "; installed plug-ins: " + "; ".join(f"{n}: {ep.value}"
                                                          for n, ep in eps.items())
    skipped = left_out_entry_points()
    if skipped:  # listed with why, so that a missing name is not a mystery
        ctrl_help += "; installed but left out: " + "; ".join(f"{n!r} ({why})"
                                                             for n, why in skipped.items())
    ctrl_help += ("; or a plug-in as module:callable, a factory(reference, params) "
                  "(docs/controllers.md)")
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
    src.add_argument("--from", dest="from_dir", type=Path, metavar="DIR",
                     help="repeat the run recorded in a result folder (its summary.json's "
                          "experiment; the reference file from the folder's copy)")
    add_reference_options(p)
    p.add_argument("--controllers", default="lpv,nmpc", metavar="LIST",
                   help=f"comma separated (default lpv,nmpc). {ctrl_help}")
    p.add_argument("--plant", choices=list(PLANT_PRESETS), default=DEFAULT_PLANT,
                   help=plant_help())
    p.add_argument("--latency", type=latency, default="none", metavar="none|measured|MS",
                   help="computation delay: none (default), measured (the step time), or a "
                        "fixed number of milliseconds")
    p.add_argument("--duration", type=limited(DURATION_S), default=None, metavar="S",
                   help="run length; a controller that lasts it completes (default: until "
                        "each reaches the end of the reference, at most 1.25 times its "
                        "duration plus 2 s)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="result folder (default results/<scenario>-<UTC time>)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into an existing non-empty --out folder")
    p.add_argument("--seed", type=limited(SEED), default=0,
                   help=f"seed of noise and perturbations (a whole number in "
                        f"{SEED.range_text()})")
    p.add_argument("--perturb", default=None, metavar="KEY=VALUE,...",
                   help="seeded faults: mass, inertia, tyre_stiffness, friction (scales), "
                        "patch (friction scale on a 2 m band at 40 %% of the reference), "
                        "delay_s (extra actuator delay), noise (sensor noise scale), offset_m "
                        "(initial lateral offset), solver_max_iter (solver budget); see "
                        "docs/testbed.md")
    p.add_argument("--params", default="tuned", metavar="tuned|table1|FILE.toml",
                   help="controller parameters: tuned on the MuJoCo car (default), the "
                        "paper's Table 1 as printed, or a parameter file that starts from "
                        "either and changes the horizon, weights or limits (docs/tuning.md, "
                        "'Your parameters')")
    p.add_argument("--no-compensation", action="store_true",
                   help="do not wrap the controllers in the plant's delay and understeer "
                        "compensation")
    p.add_argument("--allow-plugins", action="store_true",
                   help="with --from: import the plug-in controllers the folder names (from "
                        "the installed packages, never the current folder); without it "
                        "such a folder is refused")
    p.add_argument("--compensate-plugins", action="store_true",
                   help="wrap plug-in controllers in the same compensation as the built-in ones "
                        "(docs/controllers.md)")
    p.add_argument("--isolate-plugins", action="store_true",
                   help="run each plug-in controller in a process of its own, so that one that "
                        "exits or leaves threads fails alone (campaigns do by default; "
                        "docs/controllers.md)")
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
        "plot",
        help="draw a result folder's figures again, from its files",
        description="Draw DIR/figures/ again from the folder alone (the controllers' CSVs, "
                    "summary.json and the reference's copy): after a run stopped while it "
                    "wrote, a run with --no-plots, or a change to a figure's code. The "
                    "figures are those the run draws.",
    )
    p.add_argument("dir", type=Path, metavar="DIR", help="a result folder of testbed run")
    p.add_argument("--only", metavar="LIST",
                   help="comma separated figure names (default all: paths, inputs, "
                        "speed_steering, errors, solve_time, solve_time_hist)")

    p = sub.add_parser(
        "summarize",
        help="rebuild a result folder's summary.json from its CSVs (after a killed run)",
        description="Recompute every controller's statistics in DIR/summary.json from its CSV "
                    "(a run that was killed leaves the rows it logged and a summary that says "
                    "it did not finish); the run's settings are kept. Prints the run's table.",
    )
    p.add_argument("dir", type=Path, metavar="DIR", help="a result folder of testbed run")

    p = sub.add_parser(
        "bench",
        help="time every controller and LPV backend on the same states",
        description="Run a scenario once with lpv to record the states, then time each "
                    "controller on those same states (warm-up excluded, repeated); print the "
                    "median, p95 and max of solve and step wall time, the step's CPU time, "
                    "each one's ratio to the fastest, and the machine's load.",
    )
    p.add_argument("--scenario", choices=list(SCENARIOS), default="paper",
                   help="the scenario whose states are recorded and timed (default paper)")
    p.add_argument("--controllers", default=None, metavar="LIST",
                   help=f"comma separated (default: all {len(CONTROLLERS)} built-in ones: "
                        f"{', '.join(CONTROLLERS)})")
    p.add_argument("--plant", choices=list(PLANT_PRESETS), default=DEFAULT_PLANT,
                   help=plant_help())
    p.add_argument("--params", default="tuned", metavar="tuned|table1|FILE.toml",
                   help="the parameter set timed (default tuned; a parameter file as "
                        "testbed run takes)")
    p.add_argument("--repeats", type=positive_int, default=3, metavar="N",
                   help="passes over the states, each with fresh controllers (default 3)")
    p.add_argument("--duration", type=limited(DURATION_S), default=None, metavar="S",
                   help="seconds of the scenario recorded (default: all of it)")
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --json file")

    p = sub.add_parser(
        "sweep",
        help="run a campaign (TOML) of experiments on Dask; `sweep report DIR` rebuilds its report",
        description="Run every cell of a campaign file (docs/sweep.md) on Dask: a local cluster "
                    "of one single-threaded worker process per core, or a running cluster. "
                    "Each finished run is recorded at once; the same command on the same "
                    "--out resumes. `testbed sweep report DIR` rebuilds results.csv and "
                    "report.md from the records.",
    )
    p.add_argument("campaign", type=Path, metavar="CAMPAIGN.toml|report",
                   help="the campaign file, or `report` followed by a campaign folder")
    p.add_argument("dir", type=Path, nargs="?", metavar="DIR",
                   help="with `report`: the campaign folder")
    p.add_argument("--out", type=Path, metavar="DIR", help="the campaign folder (required)")
    place = p.add_mutually_exclusive_group()
    place.add_argument("--workers", type=bounded(positive_int, 1, 1024, "workers"),
                       metavar="N", help="local worker processes (default: one per core)")
    place.add_argument("--scheduler", metavar="ADDRESS|FILE",
                       help="a running Dask scheduler: tcp://HOST:PORT or a scheduler file")
    p.add_argument("--keep-runs", action="store_true",
                   help="keep each run's folder (summary.json and CSVs) under DIR/runs/")
    p.add_argument("--retries", type=bounded(non_negative_int, 0, 100, "retries"),
                   default=2, metavar="N",
                   help="times a run is retried when its worker dies (default 2)")
    p.add_argument("--idle-s", type=bounded(positive_float, 1.0, 86400.0, "idle-s"),
                   default=IDLE_S, metavar="S",
                   help=f"stop when no worker is alive for S seconds (default {IDLE_S:g})")
    p.add_argument("--cell-timeout-s", type=bounded(positive_float, 1.0, 604800.0,
                                                    "cell-timeout-s"),
                   default=CELL_S, metavar="S",
                   help="a cell running longer is recorded failed and its worker restarted "
                        f"(default {CELL_S:g})")
    p.add_argument("--rerun-stale", action="store_true",
                   help="run again the cells whose records other code made (else refused)")
    p.add_argument("--retry-failed", action="store_true",
                   help="run again the cells recorded failed (a lost worker, the time limit)")
    p.add_argument("--overwrite", action="store_true",
                   help="start the campaign again in a folder that holds it")

    sub.add_parser(
        "build-kernels",
        help="compile the testbed's kernels now (a first run does it otherwise)",
        description="Compile the kernel libraries (the MPC's and the plant's) ahead of time "
                    "into $LPV_TESTBED_KERNEL_DIR (default ~/.cache/lpv-testbed/kernels), "
                    "saying the time taken while it runs; libraries already built for these "
                    "sources, numpy, Python and CPU are only loaded (docs/native.md).")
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
        if traj.timing_deviation_s > 0.0:
            print(f"time law      within {1e3 * traj.timing_deviation_s:.0f} ms of the time "
                  f"stamps (at most 100 ms)")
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
    from mpc.reference.feasibility import check_feasibility
    from testbed.output.outdir import check_output_file

    check_scenario_options(args)
    if args.plot is not None:
        check_output_file(args.plot, "--plot", args.overwrite, (".png", ".pdf", ".svg"))
    if args.export is not None:
        check_output_file(args.export, "--export", args.overwrite, (".csv",))
    points_xy = None
    closure = None
    if args.scenario:
        traj = scenario(args.scenario).trajectory()
        report, npts, lowered, label = check_feasibility(traj), None, False, args.scenario
    else:
        loaded = load(args, args.file, require_feasible=False)
        traj, report = loaded.trajectory, loaded.report
        npts, lowered, label = loaded.points, loaded.speed_lowered, str(args.file)
        points_xy, closure = loaded.points_xy, loaded.closure
    _print_reference(traj, report, npts, lowered, closure)
    if args.plot:
        from testbed.figures.plots import plot_reference

        out = plot_reference(traj, report, args.plot, title=label, points=points_xy)
        print(f"plot          {out}")
    if args.export:
        from testbed.results import export_reference

        n = export_reference(args.export, traj)
        print(f"export        {n} rows to {args.export}")
    if not report.feasible:
        from testbed.references.from_file import infeasibility_message

        src = Path(label) if not args.scenario else Path(args.scenario)
        raise InputError(infeasibility_message(src, report, args.lower_speed))
    return EXIT_OK


def _cmd_openloop(args: argparse.Namespace) -> int:
    from testbed.output.outdir import check_output_file
    from testbed.plant.openloop import PlantDiverged, run_openloop_file

    check_output_file(args.out, "--out", args.overwrite, (".csv",))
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

    from mpc.lpv.terminal import TerminalSynthesisError
    from mpc.reference.feasibility import check_feasibility
    from testbed.output.outdir import check_output_file
    from testbed.params_file import build_params, params_option
    from testbed.terminal_cache import load_certificate, write_certificate

    check_scenario_options(args)
    if args.out is not None:
        check_output_file(args.out, "--out", args.overwrite, (".json",))
    pf = params_option(args.params)
    params, _ = build_params(pf.base, pf.changes, pf.nmpc_changes)
    if pf.changes:
        print(f"parameter file {pf.path}: {params.name} (from {pf.base})")
    try:
        ing, source = load_certificate(params, warn=lambda m: print(f"testbed certify: {m}",
                                                                    file=sys.stderr),
                                       note=lambda m: print(m, flush=True))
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
            traj, label = load(args, args.trajectory, require_feasible=False).trajectory, \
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


def _cmd_run(args: argparse.Namespace) -> int:
    from testbed.cli.run import run_command

    return run_command(args, vars(build_parser().parse_args(["run"])))


def _cmd_replay(args: argparse.Namespace) -> int:
    import threading
    import webbrowser

    from testbed.figures.replay import load_run, render_html, serve, write_html
    from testbed.output.outdir import check_output_file

    if args.port is not None and not 0 <= args.port <= 65535:
        raise InputError(f"--port {args.port}: not a port number (0 to 65535)")
    if args.html is not None:
        check_output_file(args.html, "--html", args.overwrite, (".html", ".htm"))
    replay = load_run(args.dir)
    if args.html is not None:
        write_html(args.html, replay)
        print(f"wrote {args.html}")
        return EXIT_OK
    server = serve(render_html(replay), args.port)
    # From here on a stop signal is the way out, whenever it comes (even right after the
    # URL is printed): exit 0, the server closed.
    try:
        host, port = server.server_address[:2]
        url = f"http://{host}:{port}/"
        print(f"replay of {args.dir} at {url} (Ctrl-C to stop)", flush=True)
        if args.open:
            webbrowser.open(url, new=2)
        threading.Event().wait()  # until Ctrl-C, SIGTERM or SIGHUP (main's handlers)
    except KeyboardInterrupt:
        pass
    finally:
        server.shutdown()
        server.server_close()
    return EXIT_OK


def _cmd_summarize(args: argparse.Namespace) -> int:
    from testbed.output.atomic import write_json
    from testbed.output.console import print_run_table
    from testbed.output.outdir import in_use
    from testbed.results import rebuild_summary

    if not (args.dir / "summary.json").exists():
        raise InputError(f"{args.dir}: not a result folder (no summary.json)")
    owner = in_use(args.dir)
    if owner:
        raise InputError(f"{args.dir}: a run is still writing it (process {owner})")
    summary, changed = rebuild_summary(args.dir)
    write_json(args.dir / "summary.json", summary)
    print_run_table(summary)
    what = f" ({', '.join(changed)} marked interrupted)" if changed else ""
    print(f"rebuilt {args.dir / 'summary.json'} from the CSVs{what}")
    return EXIT_OK


def _cmd_plot(args: argparse.Namespace) -> int:
    from testbed.cli.plot import figure_names, redraw

    only = figure_names(args.only)  # checked before the folder is read
    files = redraw(args.dir, only)
    for f in files:
        print(f"wrote {f}")
    return EXIT_OK


def _cmd_bench(args: argparse.Namespace) -> int:
    from testbed.cli.bench import DEFAULT_CONTROLLERS, bench, table
    from testbed.controllers import parse_controllers
    from testbed.experiment import parameters_record
    from testbed.output.atomic import write_json
    from testbed.output.outdir import check_output_file
    from testbed.output.provenance import environment, load_note
    from testbed.params_file import build_params, check_before_run, params_option

    names = parse_controllers(args.controllers) if args.controllers else list(DEFAULT_CONTROLLERS)
    if args.json is not None:
        check_output_file(args.json, "--json", args.overwrite, (".json",))
    traj = scenario(args.scenario).trajectory()
    pf = params_option(args.params)
    params, nmpc_params = build_params(pf.base, pf.changes, pf.nmpc_changes)
    check_before_run(pf, traj, names, note=lambda m: print(m, file=sys.stderr, flush=True))
    duration = args.duration if args.duration is not None else traj.duration_s
    results, n = bench(args.scenario, names, args.plant, args.repeats, duration,
                       progress=lambda what: print(f"testbed bench: {what}", file=sys.stderr,
                                                   flush=True),
                       params=params, nmpc_params=nmpc_params, bars=True)
    print(f"{args.scenario} on the {args.plant} plant, parameters {nmpc_params.name}: {n} "
          f"states x {args.repeats} passes, controllers interleaved in blocks, first steps of "
          f"each pass excluded; times in ms")
    print(table(results))
    ld = results["load"]
    note = load_note({"cpus": ld["cpus"], "start": ld["before"], "end": ld["after"]})
    if note:
        print(f"testbed: note: {note}", file=sys.stderr)
    if args.json is not None:
        load = results.pop("load")
        write_json(args.json, {"scenario": args.scenario, "states": n,
                               "parameters": {"mpc": parameters_record(params),
                                              "nmpc": parameters_record(nmpc_params)},
                               "repeats": args.repeats, "controllers": results, "load": load,
                               "environment": environment()})
        print(f"wrote {args.json}")
    return EXIT_OK


def _cmd_sweep(args: argparse.Namespace) -> int:
    if str(args.campaign) == "report":
        from testbed.sweep.report import rebuild_command

        if args.dir is None:
            raise InputError("sweep report: give the campaign folder (testbed sweep report DIR)")
        if (args.out is not None or args.overwrite or args.keep_runs or args.rerun_stale
                or args.retry_failed):
            raise InputError("sweep report: takes the folder only")
        return rebuild_command(args.dir)
    if args.dir is not None:
        raise InputError(f"sweep: unexpected {args.dir} (the folder goes after --out)")
    if args.out is None:
        raise InputError("sweep: --out DIR is required (the campaign folder)")
    from testbed.output.outdir import claim_sweep
    from testbed.sweep.campaign import certify_cells, load_campaign
    from testbed.sweep.engine import prepare_folder, print_outcome, run_sweep

    campaign = load_campaign(args.campaign)  # every mistake is found before anything runs
    # Each parameter set's terminal certificate, once, here: the workers read it from the
    # cache instead of each solving the same LMIs (and a set without one stops the campaign).
    certify_cells(campaign, note=lambda m: print(f"testbed sweep: {m}", flush=True))
    with claim_sweep(args.out, args.overwrite):
        prepare_folder(args.out, campaign, args.overwrite)
        outcome = run_sweep(
            campaign, args.out, workers=args.workers, scheduler=args.scheduler,
            keep_runs=args.keep_runs, retries=args.retries, idle_s=args.idle_s,
            cell_timeout_s=args.cell_timeout_s, rerun_stale=args.rerun_stale,
            retry_failed=args.retry_failed)
    print_outcome(args.out, outcome)
    # As `testbed run`: 1 when a run failed or was lost (in any session), or the sweep stopped.
    bad = outcome.interrupted or outcome.stopped or outcome.failed_in_folder
    return EXIT_LOST if bad else EXIT_OK


def _cmd_build_kernels(_: argparse.Namespace) -> int:
    from mpc.kernels import MPC_KERNELS
    from testbed.kernels.loader import build_all
    from testbed.plant.kernels import PLANT_KERNELS

    total = 0.0
    for name, mode, path, seconds in build_all([MPC_KERNELS, PLANT_KERNELS]):
        total += seconds
        print(f"{name:6s} {mode:8s} {seconds:6.1f} s  {path or '(numba JIT cache)'}")
    print(f"kernels ready in {total:.1f} s")
    return EXIT_OK


COMMANDS = {
    "build-kernels": _cmd_build_kernels,
    "run": _cmd_run,
    "sweep": _cmd_sweep,
    "replay": _cmd_replay,
    "bench": _cmd_bench,
    "summarize": _cmd_summarize,
    "plot": _cmd_plot,
    "certify": _cmd_certify,
    "scenarios": _cmd_scenarios,
    "trajectory": _cmd_trajectory,
    "openloop": _cmd_openloop,
}


class _TolerantStdout:
    """stdout that a closed pipe (`testbed run | head -1`) or a full device cannot stop: the
    run's outcome, not the terminal's, decides the exit code. The first error other than a
    closed pipe is reported once on stderr."""

    def __init__(self, stream) -> None:
        self._s = stream
        self.broken = False

    def write(self, text: str) -> int:
        if not self.broken:
            try:
                return self._s.write(text)
            except OSError as exc:
                self._fail(exc)
        return len(text)

    def flush(self) -> None:
        if not self.broken:
            try:
                self._s.flush()
            except OSError as exc:
                self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        self.broken = True
        if not isinstance(exc, BrokenPipeError):
            print(f"testbed: cannot write to stdout ({exc.strerror}); carrying on without it",
                  file=sys.stderr)

    def __getattr__(self, name):
        return getattr(self._s, name)


def main(argv: Sequence[str] | None = None) -> int:
    import os
    import warnings

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:  # a bare `testbed`: say what it does
        parser.print_help()
        return EXIT_OK
    out = _TolerantStdout(sys.stdout)
    sys.stdout = out
    try:
        # numpy's RuntimeWarnings (overflow near 1e308, say) would print before the one-line
        # error that the checks give: the checks speak, the warnings do not.
        with warnings.catch_warnings(), handling():
            warnings.simplefilter("ignore", RuntimeWarning)
            warnings.showwarning = _show_warning
            return _dispatch(args)
    finally:
        sys.stdout = out._s
        if out.broken:
            # Python flushes stdout once more at exit: point it at /dev/null so that a closed
            # pipe prints nothing there.
            try:
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, sys.stdout.fileno())
            except (OSError, ValueError):
                pass


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as one line on stderr, ``testbed: warning: ...`` (no source line)."""
    print(f"testbed: warning: {message}", file=sys.stderr)


def _dispatch(args: argparse.Namespace) -> int:
    from mpc.kernels import KernelError
    from testbed.kernels.loader import mode

    try:
        mode()  # a bad $LPV_TESTBED_KERNELS is the user's input: said before anything runs
    except KernelError as exc:
        print(f"testbed {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        return COMMANDS[args.command](args)
    except KeyboardInterrupt:
        from testbed.signals import STOP

        print(f"testbed {args.command}: interrupted{STOP.named()}", file=sys.stderr)
        return EXIT_LOST
    except (InputError, UnknownScenarioError, UnknownControllerError) as exc:
        print(f"testbed {args.command}: error: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except WriteError as exc:
        print(f"testbed {args.command}: error: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_LOST
    except Exception as exc:
        from testbed.signals import STOP

        if not STOP.requested:
            raise
        # A signal's KeyboardInterrupt that a library turned into its own error on the way
        # out (an extension module's import gives "ImportError: initialization failed").
        print(f"testbed {args.command}: interrupted ({STOP.signal_name}; on the way: "
              f"{type(exc).__name__}: {one_line(str(exc))})", file=sys.stderr)
        return EXIT_LOST

