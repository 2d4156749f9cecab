"""The campaign's watchdog: when to give up on a cluster, and which cell ran too long.

Pure bookkeeping over a clock (``now``, seconds; ``time.monotonic`` by default), fed by the
engine once a second with what the scheduler says (testbed.sweep.engine):

- **No worker** for ``idle_s`` in a row: the cluster cannot run the campaign (its workers all
  died, or a scheduler has none). The sweep stops; unfinished cells stay unrecorded.
- **No progress** for ``stall_s``: no cell started or finished. The sweep stops the same way.
- **A cell past ``cell_s``** on its worker (from when the scheduler first lists its task there,
  or from its task's last cell done: a task runs several cells in turn): its worker is
  restarted and the cell recorded failed with the reason (a stuck plug-in, a run that cannot
  end). No other cell is blamed: a worker holds one task (testbed.sweep.cluster), and the
  cell is the first of its task without a record.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

IDLE_S = 60.0         # --idle-s
CELL_S = 1800.0       # --cell-timeout-s


@dataclass
class Watchdog:
    idle_s: float = IDLE_S
    cell_s: float = CELL_S
    stall_s: float | None = None  # default: cell_s + idle_s (a cell may run that long alone)
    now: Callable[[], float] = time.monotonic
    _no_worker_since: float | None = None
    _progress_at: float = field(default=0.0)
    _running: dict[str, tuple[str, float]] = field(default_factory=dict)  # key: worker, since

    def __post_init__(self) -> None:
        if self.stall_s is None:
            self.stall_s = self.cell_s + self.idle_s
        self._progress_at = self.now()

    def finished(self, key: str) -> None:
        """A cell ended (either way): progress, and it is no longer timed."""
        self._running.pop(key, None)
        self._progress_at = self.now()

    def advanced(self, key: str) -> None:
        """A task reported a cell done: progress, and its next cell is timed from now (a task
        runs several cells in turn, each held to the limit)."""
        t = self.now()
        if key in self._running:
            self._running[key] = (self._running[key][0], t)
        self._progress_at = t

    def workers(self, n: int) -> str | None:
        """The number of live workers now; why to stop, or None."""
        t = self.now()
        if n > 0:
            self._no_worker_since = None
            return None
        if self._no_worker_since is None:
            self._no_worker_since = t
        if t - self._no_worker_since >= self.idle_s:
            return f"no worker alive for {self.idle_s:.0f} s (--idle-s)"
        return None

    def processing(self, by_worker: Mapping[str, Iterable[str]]) -> list[tuple[str, str]]:
        """What the scheduler lists as processing on each worker now; the (key, worker) of
        each cell past the per-cell limit. A cell that moved (its worker died) is timed
        again from its new worker."""
        t = self.now()
        seen = set()
        late = []
        for worker, keys in by_worker.items():
            for key in keys:
                seen.add(key)
                was = self._running.get(key)
                if was is None or was[0] != worker:
                    self._running[key] = (worker, t)
                    self._progress_at = t  # a cell started
                elif t - was[1] >= self.cell_s:
                    late.append((key, worker))
        for key in set(self._running) - seen:  # back in the queue (its worker died)
            del self._running[key]
        return late

    def stalled(self) -> str | None:
        """Why to stop when nothing started or finished for ``stall_s``, or None."""
        if self.now() - self._progress_at >= self.stall_s:
            return f"no cell started or finished for {self.stall_s:.0f} s"
        return None


__all__ = ["CELL_S", "IDLE_S", "Watchdog"]
