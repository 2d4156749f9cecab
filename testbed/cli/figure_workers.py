"""A run's figures drawn by two helper processes, started with the run, so that matplotlib's
import (about 0.4 s) happens while the car drives and the six figures are drawn on two cores.

:class:`FigureWorkers` starts the helpers (``python -c "... serve()"``, the run's own
interpreter and ``sys.path``); each imports :mod:`testbed.figures.plots` and waits on its stdin.
After the loop, :meth:`FigureWorkers.submit` sends each its share of the figures as one line of
JSON (plain data only, no pickle: the experiment, from which the helper builds the same
reference with the same code, the rows, the folder, the title, bounds and statuses) and
:meth:`FigureWorkers.collect` waits for their one-line answers: the files written, or the
exception's text (as an in-process figure failure reads). A helper that cannot be started or
dies leaves its figures to this process, which draws them itself and says so on stderr; the
figures are the same either way (tests/test_figure_workers.py compares the bytes). JSON
carries every float exactly (``repr``), NaN included.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

#: Each helper's figures, balanced by their measured drawing times (paths, the speed and
#: steering figure and the histogram against the errors, the solve times and the inputs).
SHARES = (("paths", "speed_steering", "solve_time_hist"), ("errors", "solve_time", "inputs"))

_SERVE = "from testbed.cli.figure_workers import serve; serve()"


class FigureWorkers:
    """The helpers of one run (module docstring). Use as a context manager: they are stopped
    on leaving it, whatever happened."""

    def __init__(self, experiment: dict) -> None:
        """``experiment``: the run's ``Experiment.to_dict()``, whose reference the helpers
        build and draw on."""
        self.experiment = experiment
        self.procs: list[subprocess.Popen | None] = []
        self.notes: list[str] = []
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
        for _ in SHARES:
            try:
                self.procs.append(subprocess.Popen(
                    [sys.executable, "-c", _SERVE], stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env))
            except OSError as exc:
                self.procs.append(None)
                self.notes.append(f"a figure helper could not start ({exc.strerror})")
        self.submitted: list[tuple] = []

    def __enter__(self) -> FigureWorkers:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def submit(self, rows: dict[str, list], out_dir: Path, title: str, bounds: dict | None,
               statuses: dict[str, tuple[str, str]]) -> None:
        """Send each helper its share of the figures of ``rows`` (each controller's log
        rows)."""
        for proc, share in zip(self.procs, SHARES, strict=True):
            job = {"experiment": self.experiment, "rows": rows, "out_dir": str(out_dir),
                   "title": title, "bounds": bounds,
                   "statuses": {n: [str(st), err] for n, (st, err) in statuses.items()},
                   "only": list(share)}
            if proc is not None:
                try:
                    payload = json.dumps(job, default=_plain).encode() + b"\n"
                except (TypeError, ValueError) as exc:  # a value JSON cannot carry
                    self.notes.append(f"a figure job could not be sent ({exc}); its figures "
                                      f"were drawn in this process")
                    proc.kill()
                    proc.communicate()
                    proc = None
            self.submitted.append((proc, job))
            if proc is None:
                continue
            try:
                proc.stdin.write(payload)
                proc.stdin.close()
            except OSError:  # it died: collect() draws its share here
                pass
            proc.stdin = None  # sent (or not): communicate() must not touch it again

    def collect(self) -> list[str]:
        """Wait for the helpers; the figure problems (as write_figures_and_replay says them).
        A helper's share it did not answer for is drawn in this process."""
        problems = []
        for proc, job in self.submitted:
            answer = None
            if proc is not None:
                out, err = proc.communicate()
                try:
                    answer = json.loads(out) if proc.returncode == 0 and out else None
                except ValueError:  # a torn answer is a dead helper
                    answer = None
                if answer is None:
                    lines = [ln for ln in err.decode(errors="replace").splitlines() if ln.strip()]
                    self.notes.append("a figure helper failed ("
                                      + (lines[-1] if lines else f"exit {proc.returncode}")
                                      + "); its figures were drawn in this process")
            if answer is None:
                answer = _draw(job)
            if answer[0] == "error" and f"figures: {answer[1]}" not in problems:
                problems.append(f"figures: {answer[1]}")  # each helper meets the same one
        self.submitted = []
        for note in self.notes:
            print(f"testbed: note: {note}", file=sys.stderr)
        self.notes = []
        return problems

    def close(self) -> None:
        """Stop the helpers that are still there (a run that ended early never sends them
        work)."""
        for proc in self.procs:
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.communicate()
        self.procs = []


def _plain(value):
    """numpy's scalars as Python's (a plug-in's iteration count may be an int64)."""
    if hasattr(value, "item") and getattr(value, "ndim", None) == 0:
        return value.item()
    raise TypeError(f"{type(value).__name__} is not plain data")


def _draw(job: dict) -> list:
    """Draw a job's figures; ["ok", files] or ["error", the exception's text]."""
    from testbed.experiment import Experiment, build_reference
    from testbed.figures.plots import plot_run

    try:
        traj = build_reference(Experiment.from_dict(job["experiment"]))[0]
        files = plot_run(traj, job["rows"], Path(job["out_dir"]), title=job["title"],
                         bounds=job["bounds"],
                         statuses={n: tuple(v) for n, v in job["statuses"].items()},
                         only=job["only"])
        return ["ok", [str(f) for f in files]]
    except Exception as exc:  # a figure must never cost the run's data
        return ["error", str(exc)]


def serve() -> None:
    """A helper's life: import the figures' code, read one job, draw it, answer, exit."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the run's to handle
    import testbed.experiment
    import testbed.figures.plots  # noqa: F401

    line = sys.stdin.buffer.readline()
    if not line.strip():  # the run ended without figures
        return
    job = json.loads(line)
    answer_to = sys.stdout.buffer
    sys.stdout = sys.stderr  # anything printed while drawing must not tear the answer
    answer_to.write(json.dumps(_draw(job)).encode() + b"\n")
    answer_to.flush()
    sys.stderr.flush()
    # The run waits for this process's end: skip the interpreter's teardown (matplotlib's
    # modules, about 0.1 s); everything it wrote is closed and flushed.
    os._exit(0)


__all__ = ["SHARES", "FigureWorkers", "serve"]
