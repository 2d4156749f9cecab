"""A run's figures drawn by two helper processes, started with the run, so that matplotlib's
import (about 0.4 s) happens while the car drives and the six figures are drawn on two cores.

:class:`FigureWorkers` starts the helpers (``python -c "... serve()"``, the run's own
interpreter and ``sys.path``); each imports :mod:`testbed.plots` and waits on its stdin. After
the loop, :meth:`FigureWorkers.submit` sends each its share of the figures (a pickled job: the
reference, the rows, the folder, the title and bounds) and :meth:`FigureWorkers.collect`
waits for their answers: the files written, or the exception's text (as an in-process
figure failure reads). A helper that cannot be started or dies leaves its figures to this
process, which draws them itself and says so on stderr; the figures are the same either way
(the same code on the same data: tests/test_figure_workers.py compares the bytes).
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

#: Each helper's figures, balanced by their measured drawing times (paths, the speed and
#: steering figure and the histogram against the errors, the solve times and the inputs).
SHARES = (("paths", "speed_steering", "solve_time_hist"), ("errors", "solve_time", "inputs"))

_SERVE = "from testbed.figure_workers import serve; serve()"


class FigureWorkers:
    """The helpers of one run (module docstring). Use as a context manager: they are stopped
    on leaving it, whatever happened."""

    def __init__(self) -> None:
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

    def submit(self, *plot_args, **plot_kwargs) -> None:
        """Send each helper its share of ``plot_run(*plot_args, **plot_kwargs)``."""
        for proc, share in zip(self.procs, SHARES, strict=True):
            job = (plot_args, {**plot_kwargs, "only": share})
            self.submitted.append((proc, job))
            if proc is None:
                continue
            try:
                proc.stdin.write(pickle.dumps(job))
                proc.stdin.close()
            except OSError:  # it died: collect() draws its share here
                pass
            proc.stdin = None  # sent (or not): communicate() must not touch it again

    def collect(self) -> list[str]:
        """Wait for the helpers; the figure problems (as write_figures_and_replay says them).
        A helper's share it did not answer for is drawn in this process."""
        problems = []
        for proc, (args, kwargs) in self.submitted:
            answer = None
            if proc is not None:
                out, err = proc.communicate()
                try:
                    answer = pickle.loads(out) if proc.returncode == 0 and out else None
                except Exception:
                    answer = None
                if answer is None:
                    lines = [ln for ln in err.decode(errors="replace").splitlines() if ln.strip()]
                    self.notes.append("a figure helper failed ("
                                      + (lines[-1] if lines else f"exit {proc.returncode}")
                                      + "); its figures were drawn in this process")
            if answer is None:
                try:
                    from testbed.plots import plot_run

                    plot_run(*args, **kwargs)
                    answer = ("ok", None)
                except Exception as exc:  # a figure must never cost the run's data
                    answer = ("error", str(exc))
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


def serve() -> None:
    """A helper's life: import the figures' code, read one job, draw it, answer, exit."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the run's to handle
    from testbed.plots import plot_run  # the import the helper exists to do early

    data = sys.stdin.buffer.read()
    if not data:  # the run ended without figures
        return
    args, kwargs = pickle.loads(data)
    answer_to = sys.stdout.buffer
    sys.stdout = sys.stderr  # anything printed while drawing must not tear the answer
    try:
        files = plot_run(*args, **kwargs)
        answer = ("ok", [str(Path(f)) for f in files])
    except Exception as exc:
        answer = ("error", str(exc))
    answer_to.write(pickle.dumps(answer))
    answer_to.flush()
    sys.stderr.flush()
    # The run waits for this process's end: skip the interpreter's teardown (matplotlib's
    # modules, about 0.1 s); everything it wrote is closed and flushed.
    os._exit(0)


__all__ = ["SHARES", "FigureWorkers", "serve"]
