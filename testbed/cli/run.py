"""`testbed run`: the lockstep run from the command line, and its result folder.

In order, so that nothing is lost and nothing is clobbered:

1. the reference is loaded and checked (exit 2 on anything wrong with it);
2. the result folder is claimed and probed (testbed.output.outdir: exit 2 if it cannot be used,
   or is another run's; a folder it made and left empty, say after a Ctrl-C while loading, is
   removed);
3. the controllers and plants are built; ``summary.json`` is written at once, saying the run
   has not finished, and each controller's CSV is appended to as the run goes
   (testbed.output.livelog), so that even a killed run leaves its rows;
4. the run; the first signal (SIGINT, SIGTERM, SIGHUP) ends it at the end of the current period,
   a second one at once (testbed.signals);
5. ``summary.json`` first, then the CSVs and ``reference.csv``, then the figures and the replay
   (skipped only for a signal that comes while the folder is written, never for the one that
   ended the driving). Each file is written whole or not at all (testbed.output.atomic); a
   file that cannot be written is reported in one line and the others are still written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from testbed.output.atomic import WriteError

EXIT_OK, EXIT_LOST = 0, 1
NOT_FINISHED = ("the run stopped before it wrote its results (the process was killed?); the "
                "CSVs hold the rows up to then, and `testbed summarize DIR` rebuilds this "
                "summary from them")


def _warn(message: str) -> None:
    print(f"testbed run: warning: {message}", file=sys.stderr)


def _note(message: str) -> None:
    print(f"testbed: note: {message}", file=sys.stderr)


def timing_notes(summary: dict) -> list[str]:
    """What the machine did to the run's times: a load above its CPUs
    (testbed.output.provenance.load_note), and with ``--latency measured`` the controllers
    whose steps overran the control period, and how late their commands reached the plant."""
    from testbed.output.provenance import load_note

    notes = []
    load = summary.get("load")
    if load and load_note(load):
        notes.append(load_note(load))
    ts_ms = 1e3 * summary.get("control_period_s", 0.1)
    for n, c in summary["controllers"].items():
        lat = c.get("measured_latency")
        if lat and lat["overruns"]:
            notes.append(f"{n}: {lat['overruns']} of {c['steps']} steps overran the {ts_ms:g} ms "
                         f"period (--latency measured): its commands reached the plant up to "
                         f"{lat['added_delay_ms']['max'] / 1e3:.3g} s late, on top of the car's "
                         f"own delays")
    return notes


def experiment_from_args(args: argparse.Namespace, run_defaults: dict):
    """The Experiment `testbed run`'s options describe (or the one ``--from DIR`` recorded);
    ``run_defaults``: the command line's defaults of `testbed run`."""
    from testbed.controllers import parse_controllers
    from testbed.experiment import REFERENCE_OPTIONS, Experiment
    from testbed.output.csvio import InputError
    from testbed.params_file import params_option
    from testbed.perturb import parse as parse_perturb
    from testbed.references.options import check_scenario_options

    if args.from_dir is not None:
        return experiment_from_folder(args, run_defaults)
    if args.allow_plugins:
        raise InputError("--allow-plugins is for --from (a plug-in given with --controllers "
                         "is imported anyway)")
    check_scenario_options(args)
    pf = params_option(args.params)
    pert = parse_perturb(args.perturb)
    ref_opts = {k: getattr(args, k) for k, d in REFERENCE_OPTIONS.items()
                if getattr(args, k, d) != d}
    return Experiment(
        scenario=args.scenario or "paper",
        trajectory=str(args.trajectory) if args.trajectory is not None else None,
        reference_options=ref_opts, controllers=tuple(parse_controllers(args.controllers)),
        params=pf.base, params_changes=pf.changes, nmpc_changes=pf.nmpc_changes,
        plant=args.plant, compensation=not args.no_compensation,
        perturb=pert.changes(), latency=args.latency, duration_s=args.duration,
        seed=args.seed, compensate_plugins=args.compensate_plugins)


# Options that shape the run: --from repeats a recorded run, so none of them may be given with
# it (--out, --overwrite, --no-plots and --no-replay may).
SHAPING = ("scenario", "trajectory", "perturb", "duration", "no_compensation", "controllers",
           "plant", "params", "latency", "seed", "compensate_plugins")


def experiment_from_folder(args: argparse.Namespace, run_defaults: dict):
    """The Experiment recorded in a result folder's summary.json, its reference file taken
    from the folder's own copy. ``run_defaults``: the command line's own defaults (so that
    the two cannot drift apart), against which an option given beside ``--from`` is found."""
    from testbed.experiment import REFERENCE_OPTIONS, Experiment
    from testbed.output.csvio import InputError, read_json
    from testbed.output.provenance import version_changes

    shaping = (*SHAPING, *REFERENCE_OPTIONS)
    given = ["--" + k.replace("_", "-") for k in shaping
             if getattr(args, k, run_defaults[k]) != run_defaults[k]]
    if given:
        raise InputError(f"--from repeats a run as it was: {', '.join(given)} cannot be given "
                         "with it")
    path = args.from_dir / "summary.json"
    if not path.exists():
        raise InputError(f"--from {args.from_dir}: not a result folder (no summary.json)")
    summary = read_json(path)
    if not isinstance(summary, dict) or "experiment" not in summary:
        raise InputError(f"{path}: records no experiment (a run before issue 16?)")
    exp = Experiment.from_dict(summary["experiment"], str(path))
    from testbed.controllers import CONTROLLERS

    plugins = [n for n in exp.controllers if n not in CONTROLLERS]
    if plugins and not args.allow_plugins:
        # A result folder is data: the code it names runs only when the user says so.
        raise InputError(f"--from {args.from_dir}: the run used plug-in controllers "
                         f"({', '.join(plugins)}), code that --from does not import unless you "
                         "pass --allow-plugins (from the installed packages only, never from "
                         "the current folder)")
    changes = version_changes(summary.get("environment"))
    if changes:
        _warn(f"{args.from_dir} was made with other versions ({'; '.join(changes)}): this run's "
              "numbers may differ from the folder's")
    if exp.trajectory is not None:
        copy = args.from_dir / INPUT_COPY
        if not copy.is_file():
            raise InputError(f"--from {args.from_dir}: the reference file's copy {INPUT_COPY} "
                             "is missing")
        exp = exp.with_(trajectory=str(copy))
    return exp


INPUT_COPY = "input.csv"  # the run's reference file, copied into its folder


def run_command(args: argparse.Namespace, run_defaults: dict) -> int:
    """`testbed run` (module docstring), with the command line's defaults of its options;
    returns the exit code."""
    from testbed.controllers import parse_controllers
    from testbed.experiment import build_reference
    from testbed.output.csvio import MAX_FILE_BYTES, read_bounded
    from testbed.output.outdir import claim
    from testbed.params_file import ParamsFile, check_before_run, params_option

    exp = experiment_from_args(args, run_defaults)
    # An unknown name is exit 2 before the folder; a name recorded in a folder (--from) is
    # never imported from the current folder.
    parse_controllers(",".join(exp.controllers), cwd=args.from_dir is None)
    reference = build_reference(exp)
    # A parameter file's set is checked against the reference and certified before any
    # folder exists (testbed.params_file).
    pf = (params_option(args.params) if args.from_dir is None else
          ParamsFile(args.from_dir / "summary.json", exp.params, exp.params_changes,
                     exp.nmpc_changes))
    check_before_run(pf, reference[0], exp.controllers,
                     note=lambda m: print(m, flush=True))
    # The reference file is copied into the folder (so that --from can repeat the run); read
    # now, since --overwrite of the folder it came from would remove it.
    source = read_bounded(Path(exp.trajectory), MAX_FILE_BYTES) if exp.trajectory else None
    with claim(args.out, reference[1], args.overwrite) as folder:
        if args.no_plots:
            return _run_in(folder.path, args, exp, reference, source, None)
        from testbed.cli.figure_workers import FigureWorkers

        # Started now, so that their matplotlib import overlaps the run (figure_workers).
        with FigureWorkers(_helper_experiment(folder.path, exp)) as workers:
            return _run_in(folder.path, args, exp, reference, source, workers)


def _run_in(out: Path, args, exp, reference, source: bytes | None, workers) -> int:
    from testbed.experiment import prepare
    from testbed.output.atomic import atomic_open, write_json
    from testbed.output.console import progress_bar
    from testbed.output.livelog import LiveLog
    from testbed.results import write_reference
    from testbed.runner import CSV_COLUMNS, Clock, RunStatus
    from testbed.signals import STOP

    setup = prepare(exp, reference, isolate_plugins=args.isolate_plugins)
    for demand in (setup.grip, setup.steering):
        if demand.get("warning"):
            _warn(demand["warning"])
    runner = setup.runner()
    clock = Clock()
    traj, names = setup.trajectory, list(setup.controllers)
    # The folder says what it is from the start: a run killed from here on leaves a summary
    # that says so, its reference, the input file it came from, and its rows.
    first = setup.summary(runner.runs, clock.elapsed_s)
    for c in first["controllers"].values():
        c["status"], c["error"] = str(RunStatus.INTERRUPTED), NOT_FINISHED
    write_json(out / "summary.json", first)
    write_reference(out, traj)
    if source is not None:
        with atomic_open(out / INPUT_COPY, "wb") as f:
            f.write(source)
    live = LiveLog(out, names, CSV_COLUMNS)

    duration = setup.config.duration_s
    latency = exp.latency if isinstance(exp.latency, str) else f"{exp.latency:g} ms"
    perturb = ",".join(f"{k}={v}" for k, v in exp.perturb.items()) or "none"
    settings = [f"{exp.plant} plant", f"parameters {setup.params.name}", f"latency {latency}",
                f"seed {exp.seed}", f"perturb {perturb}"]
    if not exp.compensation:
        settings.append("no compensation")
    limit = (f"{duration:.1f} s simulated" if exp.duration_s is not None else
             f"the reference's {traj.duration_s:.1f} s, at most {duration:.1f} s simulated")
    print(f"running {','.join(names)} on {setup.name} ({'; '.join(settings)}), {limit}; "
          f"results in {out}", flush=True)
    # The bar comes after the header, and counts the reference's time (the slack beyond it is
    # for a car that lags behind).
    bar = progress_bar(duration if exp.duration_s is not None else traj.duration_s, names,
                       setup.control_period_s)

    def progress(k: int, n: int) -> None:
        if STOP.requested:
            raise KeyboardInterrupt  # the signal came while a solver held it
        live.update(runner.runs)
        if bar:
            bar.update(k)

    try:
        STOP.defer()  # a first signal ends the run at its period's end, not inside a solver
        runs = runner.run(progress=progress)
    except Exception as exc:  # a bug in the loop itself: keep what was logged, say what failed
        runs = runner.runs
        for r in runs.values():
            if r.status is RunStatus.RUNNING:
                r.status, r.error = RunStatus.FAILED, f"the run stopped: {exc!r}"
    finally:
        STOP.hold()  # from here on, a signal only sets the flag: the folder gets written
        if bar:
            bar.close()
        live.close()
    return _write_folder(out, args, runs, setup, setup.summary(runs, clock.elapsed_s), clock,
                         workers)


def _helper_experiment(out: Path, exp) -> dict:
    """The run's experiment for the figure helpers, its reference file the copy in the run's
    folder: the bytes this run's reference was built from (the original may have been edited
    or removed since)."""
    if exp.trajectory is not None:
        exp = exp.with_(trajectory=str(out / INPUT_COPY))
    return exp.to_dict()


def _write_folder(out: Path, args, runs, setup, summary: dict, clock, workers=None) -> int:
    """The results, most precious first; every file is attempted."""
    from testbed.output.atomic import write_json
    from testbed.output.console import print_run_table, reference_caveats
    from testbed.results import run_title, write_figures_and_replay, write_logs
    from testbed.signals import STOP

    problems: list[str] = []
    try:
        write_json(out / "summary.json", summary)
    except WriteError as exc:
        problems.append(str(exc))
    problems += write_logs(out, runs)
    if STOP.since_hold:  # a signal that only ended the driving costs no figure
        problems.append("figures and replay skipped: stopped while the results were written "
                        f"(`testbed plot {out}` draws the figures)")
    elif not problems:
        problems += write_figures_and_replay(out, setup.trajectory, runs,
                                             title=run_title(summary),
                                             plots=not args.no_plots,
                                             replay=not args.no_replay,
                                             bounds=summary["bounds"], workers=workers)
    else:
        problems.append("figures and replay skipped: the results could not all be written")
    print_run_table(summary)
    print(f"results in {out} ({clock.elapsed_s:.1f} s)")
    for n in timing_notes(summary):
        _note(n)
    for p in problems:
        _warn(p)
    for w in reference_caveats(summary):  # said before the run, and again beside its verdict
        _warn(f"the statuses above are on a reference beyond this plant: {w}")
    bad = [n for n, c in summary["controllers"].items() if c["status"] != "completed"]
    if any(c["status"] == "interrupted" for c in summary["controllers"].values()):
        from testbed.signals import STOP

        print(f"testbed run: interrupted{STOP.named()}; the results so far are written",
              file=sys.stderr)
    write_failed = any(not p.startswith(("figures", "replay")) for p in problems)
    # Stopped while it wrote: the results are on disk, the command was stopped all the same.
    return EXIT_LOST if bad or write_failed or STOP.since_hold else EXIT_OK


__all__ = ["run_command"]
