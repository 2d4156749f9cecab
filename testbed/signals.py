"""How the command line stops: SIGINT (Ctrl-C), SIGTERM (a scheduler, `kill`) and SIGHUP (a
closed terminal, a dropped ssh session) all mean "stop, and keep what you have".

The first signal raises KeyboardInterrupt where the program is (the run's loop catches it and
ends its period); every later one only sets the flag. A run that is writing its folder is thus
never interrupted a second time: a second Ctrl-C cannot cost ``summary.json``.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager


class Stop:
    """The stop flag, shared by the command line and the run's progress callback."""

    def __init__(self) -> None:
        self.requested = False
        self.signal_name = ""
        self._raised = False

    def reset(self) -> None:
        self.requested, self.signal_name, self._raised = False, "", False

    def handler(self, signum, frame) -> None:
        self.requested = True
        self.signal_name = signal.Signals(signum).name
        if not self._raised:
            self._raised = True
            raise KeyboardInterrupt

    def hold(self) -> None:
        """From now on, signals only set the flag (the folder is being written)."""
        self._raised = True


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


__all__ = ["SIGNALS", "STOP", "Stop", "handling"]
