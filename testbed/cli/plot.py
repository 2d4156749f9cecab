"""`testbed plot DIR`: draw a result folder's figures again, from its files alone.

The rows come from the controllers' CSVs, the reference from the recorded experiment (its
file from the folder's own copy, as ``--from`` takes it), the title, bounds and statuses from
``summary.json``: the figures a finished run draws, byte for byte
(tests/test_first_hour.py). It is what a run stopped while writing, a run with ``--no-plots``
and a changed figure's code need.
"""

from __future__ import annotations

from pathlib import Path

from testbed.output.csvio import InputError


def figure_names(text: str | None) -> list[str] | None:
    """``--only``'s comma separated figure names (testbed.figures.plots.FIGURES), checked;
    None for all of them."""
    from testbed.figures.plots import FIGURES
    from testbed.suggest import unknown

    if text is None:
        return None
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise InputError("--only: give one or more figure names")
    for n in names:
        if n not in FIGURES:
            raise InputError(f"--only: {unknown('figure', n, FIGURES)}")
    return names


def redraw(folder: Path, only: list[str] | None) -> list[Path]:
    """Draw ``folder``'s figures (``only`` those names) into ``folder/figures``; the files."""
    from testbed.cli.run import INPUT_COPY
    from testbed.experiment import Experiment, build_reference
    from testbed.figures.plots import plot_run
    from testbed.output.csvio import read_json
    from testbed.output.outdir import controller_csv, in_use
    from testbed.results import read_log, run_title

    path = folder / "summary.json"
    if not path.is_file():
        raise InputError(f"{folder}: not a result folder (no summary.json)")
    owner = in_use(folder)
    if owner:
        raise InputError(f"{folder}: a run is still writing it (process {owner})")
    summary = read_json(path)
    if not isinstance(summary, dict) or not isinstance(summary.get("experiment"), dict) \
            or not isinstance(summary.get("controllers"), dict):
        raise InputError(f"{path}: records no experiment (a run before issue 16?)")
    exp = Experiment.from_dict(summary["experiment"], str(path))
    if exp.trajectory is not None:
        copy = folder / INPUT_COPY
        if not copy.is_file():
            raise InputError(f"{folder}: the reference file's copy {INPUT_COPY} is missing")
        exp = exp.with_(trajectory=str(copy))
    traj = build_reference(exp)[0]
    rows, statuses = {}, {}
    for name, c in summary["controllers"].items():
        rows[name] = read_log(controller_csv(folder, name, path))
        c = c if isinstance(c, dict) else {}
        statuses[name] = (str(c.get("status", "interrupted")), str(c.get("error", "")))
    return plot_run(traj, rows, folder / "figures", title=run_title(summary),
                    bounds=summary.get("bounds"), statuses=statuses, only=only)


__all__ = ["figure_names", "redraw"]
