"""How the command line stops: SIGINT (Ctrl-C), SIGTERM (a scheduler, `kill`) and SIGHUP (a
closed terminal, a dropped ssh session) all mean "stop, and keep what you have".

Three phases, each with its own answer to a signal:

- **loading** (the default): the first signal raises KeyboardInterrupt where the program is;
- **running** (:meth:`Stop.defer`, a run's loop): the first signal only sets the flag, and the
  loop ends at the end of the current period. Nothing is raised inside a solver: CasADi would
  report the KeyboardInterrupt as a failed solve, with a warning on the console. A second
  signal raises, for a step that never ends;
- **writing** (:meth:`Stop.hold`): every signal only sets the flag, so that a run writing its
  folder is never cut short; :attr:`Stop.since_hold` says whether one came then (the figures
  and the replay may be skipped for it, never for a signal that only ended the driving).
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager


class Stop:
    """The stop flag, shared by the command line and the run's progress callback."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.requested, self.signal_name = False, ""
        self.count = 0  # signals received
        self._mode = "raise"
        self._deferred_at = self._held_at = 0
        self._raised = False

    def handler(self, signum, frame) -> None:
        self.requested = True
        self.signal_name = signal.Signals(signum).name
        self.count += 1
        if self._raised or self._mode == "hold":
            return
        if self._mode == "defer" and self.count - self._deferred_at < 2:
            return
        self._raised = True
        raise KeyboardInterrupt

    def defer(self) -> None:
        """From now on, the first signal only sets the flag (a run's loop polls it); a second
        one raises."""
        self._mode, self._deferred_at = "defer", self.count

    def hold(self) -> None:
        """From now on, signals only set the flag (the folder is being written)."""
        self._mode, self._held_at = "hold", self.count

    @property
    def signal_seen(self) -> str:
        """The name of the signal that stopped the command ("SIGTERM"), or "" when none came
        (a KeyboardInterrupt raised otherwise)."""
        return self.signal_name if self.requested else ""

    def named(self) -> str:
        """:attr:`signal_seen` to follow "interrupted": " (SIGTERM)", or "" when none came."""
        return f" ({self.signal_seen})" if self.signal_seen else ""

    @property
    def since_hold(self) -> bool:
        """A signal came after :meth:`hold`."""
        return self._mode == "hold" and self.count > self._held_at


STOP = Stop()
SIGNALS = tuple(s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP"))
                if s is not None)


@contextmanager
def handling() -> Iterator[Stop]:
    """Install STOP's handler for SIGINT, SIGTERM and SIGHUP (restored afterwards). SIGINT is
    set explicitly: a process started in the background by a non-interactive shell inherits it
    ignored."""
    STOP.reset()
    old = {s: signal.signal(s, STOP.handler) for s in SIGNALS}
    try:
        yield STOP
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def started_as_command() -> bool:
    """Whether this process is the `testbed` console script (its argv[0] is the script)."""
    name = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    return name in ("testbed", "testbed.exe", "testbed-script.py")


def _interrupted_while_loading(signum, frame) -> None:
    os.write(2, b"testbed: interrupted\n")
    os._exit(1)


def stop_while_loading() -> None:
    """From the package's first line, for the `testbed` console script only: a signal that
    comes before the command line's own handlers (:func:`handling`) ends the process with one
    line and exit 1. Nothing is made yet (no folder, no file), so nothing is lost; Python's
    default would print a KeyboardInterrupt traceback from whatever module was importing and
    exit -2. The interpreter's own start-up, before any testbed code, stays Python's."""
    for s in SIGNALS:
        signal.signal(s, _interrupted_while_loading)


__all__ = ["SIGNALS", "STOP", "Stop", "handling", "started_as_command", "stop_while_loading"]
