"""The run's CSVs written as the run goes, so that a killed run keeps its rows.

At the start each controller's ``<name>.csv`` gets its header; every ``every`` control periods
(2 s of driving by default) the rows since are appended and flushed to the operating system,
which keeps them even if the process is killed (SIGKILL, an out-of-memory kill). When the run
ends, the complete files replace these (testbed.results.write_logs). A folder left by a
killed run has the rows up to the last flush and the summary written at the start, which says the
run did not finish; ``testbed summarize DIR`` rebuilds the summary from the rows.
"""

from __future__ import annotations

import contextlib
import csv
from pathlib import Path

from testbed.output.atomic import WriteError, describe


class LiveLog:
    def __init__(self, folder: Path, names: list[str], columns: tuple[str, ...],
                 every: int = 20) -> None:
        self._every = every
        self._files = {}
        self._done = dict.fromkeys(names, 0)
        self._since = 0
        self.error = ""
        for n in names:
            try:
                f = open(folder / f"{n}.csv", "w", newline="")
                csv.writer(f).writerow(columns)
                f.flush()
                self._files[n] = f
            except OSError as exc:
                self.error = f"{folder / (n + '.csv')}: cannot write ({describe(exc)})"
                self.close()
                raise WriteError(self.error) from None

    def update(self, runs: dict, force: bool = False) -> None:
        """Append each run's new rows, every ``every`` calls (or now, with ``force``). A write
        error stops the live log (the final write tries again) and is kept in ``error``."""
        self._since += 1
        if not self._files or (self._since < self._every and not force):
            return
        self._since = 0
        try:
            for n, f in self._files.items():
                rows = runs[n].rows
                w = csv.writer(f)
                for r in rows[self._done[n]:]:
                    w.writerow([f"{x:.9g}" if isinstance(x, float) else x for x in r])
                self._done[n] = len(rows)
                f.flush()
        except OSError as exc:
            self.error = f"live log: {describe(exc)}"
            self.close()

    def close(self) -> None:
        for f in self._files.values():
            with contextlib.suppress(OSError):
                f.close()
        self._files = {}


__all__ = ["LiveLog"]
