"""`testbed sweep`: a campaign's cells run on Dask, recorded one by one, resumable.

Dask's ``distributed`` does the scheduling, on a private local cluster or a running one
(testbed.sweep.cluster). A task, :func:`run_chunk`, runs a chunk of cells one after another
(:func:`run_cell` each), given plain data (the Experiments, and a reference file by its
SHA-256: its bytes reach each worker once) and sending each cell's record (the summary figures
of every controller and the code that ran it) to this client as a Dask event the moment the
cell ends.

- **Bounded and streamed.** Chunks are sized to run about a second (``TASK_S``), two per
  worker thread in flight (the second waits in the scheduler's queue, not on a worker); as
  each record arrives it is written to ``DIR/runs/<hash>.json`` atomically and its rows
  appended to ``results.csv``, so a worker that dies loses only the cell it was running, and
  the client holds a window of cells, not the campaign (:class:`_Session`).
- **Resume**: the same command on the same folder skips every cell whose record proves itself
  (testbed.sweep.records) and was made by this code; any other record is named on stderr and
  its cell run again. Records of other code (stale) stop the command unless
  ``--rerun-stale``; failed cells are kept unless ``--retry-failed``. With nothing to run no
  cluster starts.
- **Stop**: the first SIGINT, SIGTERM or SIGHUP cancels what is queued (one call); every
  finished record stays, the tables are rebuilt from them, and rerunning the command
  completes the campaign.
- **The watchdog** (testbed.sweep.watchdog): no worker alive for ``--idle-s``, or nothing
  started or finished for long, stops the sweep with one line; a cell past
  ``--cell-timeout-s`` is recorded failed and its worker restarted.
- **Lost workers**: the cell a dead worker (SIGKILL, out of memory) was running is charged
  the death and run again with the rest of its chunk, up to ``--retries`` times; after that
  it is recorded ``failed`` with the reason.
- **A run that fails** (a controller raises, the plant diverges) is recorded with its status
  and error, as `testbed run` reports it.

At the end of a session ``results.csv`` is rewritten in the campaign's order and ``report.md``
(with its figures) rebuilt from the records (testbed.sweep.report).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from testbed.output.atomic import write_json, write_text
from testbed.output.csvio import InputError
from testbed.output.outdir import SWEEP_RECORDS as RUNS
from testbed.output.provenance import load_note
from testbed.sweep.records import RECORD_VERSION, failed, inventory
from testbed.sweep.watchdog import CELL_S, IDLE_S, Watchdog

DEFAULT_RETRIES = 2
AHEAD_PER_THREAD = 2  # tasks in flight per worker thread: Dask's scheduler queues the second
TASK_S = 1.0          # a task runs cells for about this long (its cells' measured wall time)
MAX_CHUNK = 64        # and never more cells than this
POLL_S = 0.5          # the loop's wait for news (and its reaction to a signal)
CHECK_S = 1.0         # the watchdog asks the scheduler this often
SUMMARY_FIGURES = ("lateral_error_m", "heading_error_rad", "speed_error_mps")


# ---------------------------------------------------------------------- on a worker
def run_cell(payload: dict, keep_logs: bool = False) -> dict:
    """Run one cell (on a worker; plain data in and out). Never raises for a run that fails:
    its record says so."""
    import tempfile

    from testbed.experiment import Experiment, prepare
    from testbed.sweep.identity import code_identity

    t0 = time.perf_counter()
    record = _record(payload["hash"], payload["experiment"],
                     f"{socket.gethostname()}:{os.getpid()}")
    record["code"] = code_identity()
    exp = Experiment.from_dict(payload["experiment"])
    with tempfile.TemporaryDirectory(prefix="testbed-cell-") as tmp:
        try:
            if payload.get("reference_sha256"):
                from testbed.sweep.cluster import reference_file

                # Written where this worker can read it: no shared file system needed.
                local = Path(tmp) / Path(exp.trajectory or "reference.csv").name
                local.write_bytes(reference_file(payload["reference_sha256"], exp.trajectory))
                exp = exp.with_(trajectory=str(local))
            # A plug-in in a process of its own unless the campaign says otherwise
            # (testbed.isolation): one that calls os._exit must cost its cell, not the worker.
            setup = prepare(exp, isolate_plugins=payload.get("isolate_plugins", True))
            runs = setup.runner().run()
            summary = setup.summary(runs, time.perf_counter() - t0)
        except Exception as exc:  # a refused reference, a plant that cannot be built...
            record.update(error=f"{type(exc).__name__}: {exc}", wall_s=time.perf_counter() - t0)
            return record
    record["status"], record["controllers"] = "done", summary["controllers"]
    record["load"] = summary["load"]
    # What the plant cannot give that the reference asks (testbed.grip): every status of the
    # cell is read against it, as `testbed run`'s table marks it.
    from testbed.output.console import beyond_plant

    beyond = beyond_plant(summary)
    record["beyond_plant"], record["caveats"] = list(beyond), list(beyond.values())
    record["wall_s"] = time.perf_counter() - t0
    record["ended_unix"] = time.time()  # on the worker's clock
    if keep_logs:
        from testbed.runner import CSV_COLUMNS

        record["summary"] = summary
        record["logs"] = {n: {"columns": list(CSV_COLUMNS), "rows": [list(r) for r in r_.rows]}
                          for n, r_ in runs.items()}
    return record


def run_chunk(payloads: list[dict], keep_logs: bool, topic: str,
              folder: str | None = None) -> dict:
    """Run cells one after another on a worker, each record leaving the worker before the next
    cell starts, so that a worker that dies takes only the cell it was running:

    - ``folder`` given (the local cluster: this machine's campaign folder): the worker writes
      each record (and with ``keep_logs`` its run's folder) there itself, atomically, and the
      client finds it on disk; nothing else is returned;
    - else the record is sent to the client as a Dask event on ``topic`` (with ``keep_logs``
      the records, logs included, are the task's result instead: {hash: record})."""
    out: dict = {}
    worker = None
    if folder is None and not keep_logs:
        from distributed import get_worker

        worker = get_worker()
    for p in payloads:
        rec = run_cell(p, keep_logs)
        if folder is not None:
            ref = None
            if keep_logs and p.get("reference_sha256"):
                from testbed.sweep.cluster import reference_file

                ref = reference_file(p["reference_sha256"], p["experiment"].get("trajectory"))
            _store(Path(folder), p["hash"], ref, rec, keep_logs)
        elif worker is None:
            out[p["hash"]] = rec
        else:
            worker.log_event(topic, {"record": rec})  # wrapped: Dask adds its own keys
            _flushed(worker)
    return out


def _flushed(worker, limit_s: float = 0.1) -> None:
    """Wait (a fraction of a millisecond, sleeping so that the worker's event loop runs)
    until the record just logged has left for the scheduler: a worker killed during the
    next cell must not take this one's record with it."""
    stream = getattr(worker, "batched_stream", None)
    deadline = time.monotonic() + limit_s
    while stream is not None and getattr(stream, "buffer", None) and time.monotonic() < deadline:
        time.sleep(0.0002)


def _warm_up() -> None:
    """Import what every run needs, once per worker process, and the code's identity."""
    import mpc.lpv.controller
    import mpc.nmpc.ipopt  # noqa: F401
    import testbed.experiment
    import testbed.plant  # noqa: F401
    from testbed.sweep.identity import code_identity

    code_identity()


# ---------------------------------------------------------------------- the folder
def prepare_folder(out: Path, campaign, overwrite: bool) -> None:
    """Write the campaign's copy and its cells into ``out`` (claimed by
    testbed.output.outdir.claim_sweep). A folder of another campaign is refused unless
    ``overwrite``."""
    copy = out / "campaign.toml"
    if copy.exists() and not overwrite:
        if copy.read_text(encoding="utf-8") != campaign.text:
            raise InputError(f"--out {out}: holds another campaign (its campaign.toml differs); "
                             "give another --out, or --overwrite to start it again")
    if not copy.exists() or copy.read_text(encoding="utf-8") != campaign.text:
        write_text(copy, campaign.text)
    cells = {"name": campaign.name, "controllers": list(campaign.controllers),
             "factors": campaign.factors, "labels": campaign.labels,
             "cells": [{"hash": c.hash, "factors": c.factors,
                        "experiment": c.experiment.to_dict()} for c in campaign.cells]}
    # Rewritten only when it changes: its time says whether the tables are current (run_sweep).
    # On one line, compared as text: 10,000 cells are 7 MB.
    text = json.dumps(cells, separators=(",", ":"), allow_nan=False)
    try:
        same = (out / "cells.json").read_text(encoding="utf-8") == text
    except (OSError, UnicodeDecodeError):
        same = False
    if not same:
        write_text(out / "cells.json", text)
    (out / RUNS).mkdir(exist_ok=True)


def outputs_current(out: Path) -> bool:
    """Whether results.csv and report.md are newer than cells.json and every record: a resume
    with nothing to run then has nothing to rebuild (the figures take a minute at 10,000
    cells)."""
    try:
        made = min((out / f).stat().st_mtime_ns for f in ("results.csv", "report.md"))
        inputs = [out / "cells.json", *(out / RUNS).glob("*.json")]
        return all(p.stat().st_mtime_ns <= made for p in inputs)
    except OSError:  # one of them is missing
        return False


def _record(cell_hash: str, experiment: dict, worker: str) -> dict[str, Any]:
    """A cell's record, as it stands before its run ends: failed, with no controller."""
    return {"hash": cell_hash, "version": RECORD_VERSION, "worker": worker,
            "experiment": experiment, "status": "failed", "error": "", "controllers": {},
            "wall_s": 0.0}


def _failed_record(cell, reason: str, code: dict) -> dict:
    return {**_record(cell.hash, cell.experiment.to_dict(), ""), "error": reason, "code": code}


def _store(out: Path, cell_hash: str, reference: bytes | None, record: dict,
           keep_runs: bool) -> None:
    """Write a cell's record (and with ``keep_runs`` its run's folder: the logs, summary.json
    and the reference file's bytes) into the campaign folder ``out``."""
    logs = record.pop("logs", None)
    summary = record.pop("summary", None)
    if keep_runs and logs is not None:
        from testbed.output.atomic import atomic_open, write_csv

        folder = out / RUNS / cell_hash
        folder.mkdir(exist_ok=True)
        for name, log in logs.items():
            write_csv(folder / f"{name}.csv", log["columns"], log["rows"])
        if reference is not None:  # so that `testbed run --from` repeats it
            with atomic_open(folder / "input.csv", "wb") as f:
                f.write(reference)
        write_json(folder / "summary.json", summary)
    # The record last: it is what says the cell is done. On one line: a campaign writes
    # thousands (the indented form costs half a millisecond each).
    write_json(out / RUNS / f"{cell_hash}.json", record, allow_nan=True, compact=True)


# ---------------------------------------------------------------------- the plan
@dataclass
class Outcome:
    """What a session did: cells run and failed this time, whether it was interrupted, why the
    watchdog stopped it ("" if it did not), cells left unfinished, the cells run with the load
    above the CPUs, and the folder's cells that failed or lost a controller (all sessions)."""

    ran: int = 0
    failed: int = 0
    interrupted: bool = False
    stopped: str = ""
    unfinished: int = 0
    loaded: int = 0
    failed_in_folder: int = 0


def plan(campaign, out: Path, *, rerun_stale: bool = False, retry_failed: bool = False):
    """(cells to run, cells kept, the kept records): every cell without a current record that
    proves itself, with the stale (``rerun_stale``) and failed (``retry_failed``) ones; an
    InputError when records of other code are found and not to be rerun."""
    from testbed.sweep.identity import code_identity
    from testbed.sweep.report import read_cells

    cells = read_cells(out)
    inv = inventory(out, cells, code_identity()["source"])
    for p, why in inv.bad:  # not a result: its cell is run again, and its record replaced
        print(f"testbed sweep: {p}: {why}; its cell is run again", file=sys.stderr)
    known = {c["hash"] for c in cells["cells"]}
    stray = sum(1 for p in (out / RUNS).glob("*.json") if p.stem not in known)
    if stray:  # a cell the campaign no longer has, or a record of before version 2's hashes
        print(f"testbed sweep: {stray} records in {out / RUNS} are of no cell of this campaign "
              "(an older version of it, or of the project); left aside", file=sys.stderr)
    if inv.stale and not rerun_stale:
        raise InputError(
            f"--out {out}: {len(inv.stale)} of the records were made by other code than this "
            f"(the project's sources changed since); --rerun-stale runs their cells again, or "
            f"give another --out")
    keep = [r for r in inv.current if not (retry_failed and r.get("status") == "failed")]
    if inv.stale:
        print(f"testbed sweep: {len(inv.stale)} stale records (other code): their cells are "
              "run again (--rerun-stale)", flush=True)
    kept = {r["hash"] for r in keep}
    return [c for c in campaign.cells if c.hash not in kept], keep


# ---------------------------------------------------------------------- the session
def run_sweep(campaign, out: Path, *, workers: int | None = None, scheduler: str | None = None,
              keep_runs: bool = False, retries: int = DEFAULT_RETRIES, progress: bool = True,
              idle_s: float = IDLE_S, cell_timeout_s: float = CELL_S,
              rerun_stale: bool = False, retry_failed: bool = False) -> Outcome:
    """Run every cell of ``campaign`` that ``out`` has no current record of (:func:`plan`).
    The folder must be prepared (:func:`prepare_folder`)."""
    from testbed.sweep.report import ResultsLog, read_cells, rebuild

    todo, keep = plan(campaign, out, rerun_stale=rerun_stale, retry_failed=retry_failed)
    n_failed_kept = sum(r["failed"] for r in keep)
    skipped = len(campaign.cells) - len(todo)
    outcome = Outcome(failed_in_folder=n_failed_kept)
    session = {"started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
               "cells": len(campaign.cells), "skipped": skipped, "ran": 0, "failed": 0}
    print(f"testbed sweep: {len(campaign.cells)} cells x {len(campaign.controllers)} "
          f"controllers; {skipped} already recorded, {len(todo)} to run; results in {out}",
          flush=True)
    failed_kept = sum(r.get("status") == "failed" for r in keep)
    if failed_kept and not retry_failed:
        print(f"testbed sweep: {failed_kept} cells are recorded failed (their task did not "
              "end); --retry-failed runs them again", flush=True)
    if not todo:
        if outputs_current(out):
            print("testbed sweep: results.csv and report.md are current (no record is newer)",
                  flush=True)
        else:
            rebuild(out)
        return outcome
    log = ResultsLog(out, read_cells(out), {r["hash"] for r in keep})
    session_stored: set[str] = set()
    for c in todo:  # a record to be replaced (bad, stale, failed) must not pass for the new one
        (out / RUNS / f"{c.hash}.json").unlink(missing_ok=True)
    t0 = time.perf_counter()
    try:
        runner = _Session(out, todo, log, outcome, session, keep_runs=keep_runs,
                          retries=retries, idle_s=idle_s, cell_timeout_s=cell_timeout_s)
        session_stored = runner.stored
        runner.run(workers, scheduler, progress)
    finally:
        session["wall_s"] = time.perf_counter() - t0
        session["interrupted"] = outcome.interrupted
        if outcome.stopped:
            session["stopped"] = outcome.stopped
        # Each step on its own: a failure here must not replace the one that ended the loop.
        with _said("the session's log"):
            _log_session(out, session)
        with _said("the tables"):
            done = {r["hash"] for r in keep} | session_stored
            rebuild(out, rows_=log.finish(done))
    return outcome


@contextlib.contextmanager
def _said(what: str):
    """Run a clean-up step; if it fails, say so on stderr in one line and go on."""
    try:
        yield
    except Exception as exc:  # reported, not raised: the first error is the one that counts
        print(f"testbed sweep: could not write {what} ({type(exc).__name__}: {exc})",
              file=sys.stderr)


@dataclass
class _Chunk:
    """A task in flight: its cells, in the order it runs them, and those already recorded."""

    future: Any
    cells: list
    recorded: set


class _Session:
    """One invocation's run of the cells to do: the client, the tasks in flight, the
    watchdog and the counts (:func:`run_sweep`).

    Cells go out in chunks sized to run about ``TASK_S`` (from the walls measured so far), so
    that Dask's cost per task (a few milliseconds of the scheduler's and this client's CPU,
    on the cores the runs need) is paid once per second, not once per cell. The records come
    back one by one as Dask events, so a worker that dies loses only the cell it was running:
    the first of its chunk without a record. That cell is charged the death; the rest of the
    chunk is sent again. Dask's own retries are off on the local cluster (allowed-failures 0):
    the engine counts deaths per cell, not per chunk.
    """

    def __init__(self, out: Path, todo: list, log, outcome: Outcome, session: dict, *,
                 keep_runs: bool, retries: int, idle_s: float, cell_timeout_s: float) -> None:
        import collections
        import queue
        import uuid

        from testbed.sweep.identity import code_identity

        self.out, self.log = out, log
        self.outcome, self.session = outcome, session
        self.keep_runs, self.retries = keep_runs, retries
        self.idle_s, self.cell_timeout_s = idle_s, cell_timeout_s
        self.code = code_identity()
        self.dog = Watchdog(idle_s=idle_s, cell_s=cell_timeout_s)
        self.pending = collections.deque(todo)
        self.in_flight: dict[str, _Chunk] = {}  # task key: its chunk
        self.chunk_of: dict[str, str] = {}      # a cell in flight: its task key
        self.deaths: collections.Counter = collections.Counter()  # cell hash: workers lost
        self.stored: set[str] = set()
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()  # from Dask's thread
        self.topic = f"testbed-sweep-{uuid.uuid4().hex[:12]}"
        self.walls: collections.deque = collections.deque(maxlen=50)
        self.bar = None
        self.others: set[str] = set()  # workers seen running other code
        self.window = AHEAD_PER_THREAD  # tasks in flight (_loop)
        self.deaths_per_error = 1       # worker deaths behind one KilledWorker (run)
        # On the local cluster the workers write the records into the folder themselves and
        # this client reads them there (run_chunk): no record crosses Dask.
        self.shared = False
        self.total = len(todo)
        self.submitted = 0  # tasks submitted (part of their keys)

    def run(self, workers: int | None, scheduler: str | None, progress: bool) -> None:
        from testbed.signals import STOP
        from testbed.sweep import cluster as cl

        cl.configure(0 if scheduler is None else self.retries)
        self.shared = scheduler is None
        t0 = time.perf_counter()
        if scheduler is None:
            n, note = cl.local_workers(workers)
            if note:
                print(f"testbed sweep: {note}", file=sys.stderr)
            client, cluster = cl.local_client(n)
        else:
            client, cluster = cl.remote_client(scheduler), None
        self.client = client
        try:
            files = {c.payload()["reference_sha256"]: c.reference_bytes for c in self.pending
                     if c.reference_bytes is not None}
            client.register_plugin(cl.ReferenceStore(files))
            if scheduler is not None:  # its own retries: each KilledWorker is that many deaths
                self.deaths_per_error = 1 + int(client.run_on_scheduler(_allowed_failures))
            client.subscribe_topic(self.topic, lambda event: self.inbox.put(
                ("record", event[1]["record"])))
            try:
                client.wait_for_workers(1, timeout=self.idle_s)
            except TimeoutError:
                self.outcome.stopped = f"no worker joined in {self.idle_s:.0f} s (--idle-s)"
            else:
                client.run(_warm_up)  # each worker's imports once, before the runs
                self.session["startup_s"] = time.perf_counter() - t0
                n_workers = len(client.nthreads())
                self.session["workers"] = n_workers
                where = (f"scheduler {scheduler}" if scheduler
                         else "local cluster on 127.0.0.1, TLS")
                print(f"testbed sweep: {n_workers} worker{'s' if n_workers != 1 else ''} "
                      f"({where})", flush=True)
                if progress:
                    from testbed.output.console import sweep_progress

                    self.bar = sweep_progress(self.total, max(n_workers, 1))
                self.window = AHEAD_PER_THREAD * max(sum(client.nthreads().values()), 1)
                self._loop()
        except KeyboardInterrupt:
            self.outcome.interrupted = True
        finally:
            STOP.hold()
            if self.bar is not None:
                self.bar.close()
            with _said("the cancellation of the queued cells"):
                if self.in_flight:  # one call for them all
                    client.cancel([ch.future for ch in self.in_flight.values()])
            if cluster is not None:
                with _said("the workers' memory"):
                    self.session["worker_rss_mb"] = _worker_memory(client)
            with _said("the cluster's shutdown"):
                client.close(timeout=10)
                if cluster is not None:
                    cluster.close(timeout=10)
            # The records that arrived last, and on the local cluster those a worker wrote
            # before it was stopped: they are results like any other.
            with _said("the records that arrived last"):
                self._drain(records_only=True)  # the tasks are cancelled: no more to settle
                if self.shared:
                    self._found()
            self.outcome.unfinished = len(self.pending) + sum(
                len(ch.cells) - len(ch.recorded) for ch in self.in_flight.values())
        if self.outcome.stopped:
            print(f"testbed sweep: stopped: {self.outcome.stopped}; {self.outcome.unfinished} "
                  "cells unfinished, not recorded (the same command runs them)",
                  file=sys.stderr)

    # ------------------------------------------------------------------ the loop
    def _chunk_size(self) -> int:
        if (self.keep_runs and not self.shared) or not self.walls:
            return 1  # the logs travel in the result; the first cells measure the wall
        import statistics

        per = max(statistics.median(self.walls), 1e-3)
        # Never so large that the last chunks leave a worker idle while another runs long.
        share = len(self.pending) // max(self.window, 1)
        return max(1, min(MAX_CHUNK, round(TASK_S / per), max(share, 1)))

    def _submit(self) -> None:
        while self.pending and len(self.in_flight) < self.window:
            k = self._chunk_size()
            cells = [self.pending.popleft() for _ in range(min(k, len(self.pending)))]
            f = self.client.submit(run_chunk, [c.payload() for c in cells], self.keep_runs,
                                   self.topic, str(self.out) if self.shared else None,
                                   pure=False,
                                   # A new key each time: a key Dask saw fail stays failed.
                                   key=f"cells-{cells[0].hash}-{len(cells)}-{self.submitted}")
            self.submitted += 1
            self.in_flight[f.key] = _Chunk(f, cells, set())
            for c in cells:
                self.chunk_of[c.hash] = f.key
            f.add_done_callback(lambda fut: self.inbox.put(("done", fut.key)))

    def _loop(self) -> None:
        """Keep two tasks per worker thread submitted (the second waits in the scheduler's
        queue, worker saturation 1.0), store each record as it arrives, settle each task as
        it ends, and let the watchdog look once a second."""
        import queue

        from testbed.signals import STOP

        last_check = 0.0
        while True:
            self._submit()
            if not self.in_flight:
                return
            if STOP.requested:
                raise KeyboardInterrupt
            try:
                self._handle(self.inbox.get(timeout=POLL_S))
                self._drain()
            except queue.Empty:
                pass
            if self.shared:
                self._found()
            now = time.perf_counter()
            if now - last_check >= CHECK_S:
                last_check = now
                why = self._check()
                if why:
                    self.outcome.stopped = why
                    return

    def _found(self) -> None:
        """The records the workers wrote since the last look: each chunk's cells end in
        order, so only the first without a record is looked for (a few stat calls a round)."""
        for chunk in list(self.in_flight.values()):
            for c in chunk.cells:
                if c.hash in chunk.recorded:
                    continue
                rec = self._on_disk(c)
                if rec is None:
                    break
                self._arrived(rec, written=True)

    def _on_disk(self, cell) -> dict | None:
        """A cell's record as its worker wrote it, if it is there and proves itself."""
        from testbed.sweep.records import record_problem

        p = self.out / RUNS / f"{cell.hash}.json"
        try:
            rec = json.loads(p.read_bytes())
        except (OSError, ValueError):
            return None
        if record_problem(rec, cell.hash, {"experiment": cell.experiment.to_dict()}):
            return None
        return rec

    def _drain(self, records_only: bool = False) -> None:
        import queue

        while True:
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return
            if not records_only or item[0] == "record":
                self._handle(item)

    def _handle(self, item: tuple) -> None:
        kind, what = item
        if kind == "record":
            self._arrived(what)
        elif what in self.in_flight:
            self._settle(what)

    def _arrived(self, record: dict, written: bool = False) -> None:
        """A cell's record, from its worker (``written``: already in the folder): stored at
        once (once, if Dask ran it again)."""
        h = record.get("hash")
        key = self.chunk_of.get(h)
        if key is None or h in self.stored:
            return
        chunk = self.in_flight[key]
        cell = next(c for c in chunk.cells if c.hash == h)
        chunk.recorded.add(h)
        self.dog.advanced(key)
        self._check_code(record)
        self._finish(cell, record, written)

    def _settle(self, key: str) -> None:
        """A task ended: its cells without a record go back to the queue, the one that was
        running when its worker died charged with the death."""
        if self.shared:
            self._found()  # the records its worker wrote, up to the last
        chunk = self.in_flight.pop(key)
        f = chunk.future
        self.dog.finished(key)
        left = [c for c in chunk.cells if c.hash not in chunk.recorded]
        for c in chunk.cells:
            self.chunk_of.pop(c.hash, None)
        if f.status == "finished":
            for h, record in f.result().items():  # keep_runs: the records come here
                cell = next(c for c in chunk.cells if c.hash == h)
                self._check_code(record)
                self._finish(cell, record)
            left = [c for c in left if c.hash not in self.stored]
            self.pending.extendleft(reversed(left))  # an event lost: run them again
        elif f.status == "error":
            exc = f.exception()
            name = type(exc).__name__
            if left and name == "KilledWorker":
                culprit, rest = left[0], left[1:]
                self.deaths[culprit.hash] += self.deaths_per_error
                if self.deaths[culprit.hash] > self.retries:
                    self._finish(culprit, _failed_record(
                        culprit, f"the workers running it died {self.deaths[culprit.hash]} "
                        f"times (KilledWorker)", self.code))
                else:
                    rest = left
                self.pending.extendleft(reversed(rest))
            else:  # the task itself failed: its cells say why
                for c in left:
                    self._finish(c, _failed_record(c, f"{name}: {exc}", self.code))
        f.release()

    def _check_code(self, record: dict) -> None:
        source = record.get("code", {}).get("source")
        worker = record.get("worker")
        if source != self.code["source"] and worker not in self.others:
            self.others.add(worker)
            print(f"testbed sweep: worker {worker} runs other code than this command "
                  f"(source {str(source)[:12]}, here {self.code['source'][:12]}): its "
                  "records will be stale", file=sys.stderr)

    def _finish(self, cell, record: dict, written: bool = False) -> None:
        """Store a finished cell: its record (unless its worker ``written`` it), then its
        rows; count it."""
        from testbed.experiment import command_line

        if not written:
            _store(self.out, cell.hash, cell.reference_bytes, record, self.keep_runs)
        self.log.add(record, command_line(cell.experiment))
        self.stored.add(cell.hash)
        if isinstance(record.get("wall_s"), float) and record.get("status") == "done":
            self.walls.append(record["wall_s"])
        o = self.outcome
        bad = failed(record)
        o.ran += 1
        o.failed += bad
        o.failed_in_folder += bad
        o.loaded += bool(record.get("load") and load_note(record["load"]))
        self.session.update(ran=o.ran, failed=o.failed, loaded=o.loaded)
        if self.bar is not None:
            self.bar.update(1, failed=o.failed)

    def _check(self) -> str:
        """The watchdog's round: why to stop (or ""); a cell past its limit is recorded
        failed and its worker restarted."""
        try:
            threads = self.client.nthreads()
            why = self.dog.workers(len(threads))
            if why:
                return why
            # A cluster may grow or shrink.
            self.window = AHEAD_PER_THREAD * max(sum(threads.values()), 1)
            late = self.dog.processing(self.client.processing())
        except OSError as exc:  # the scheduler itself is gone
            return f"the scheduler does not answer ({type(exc).__name__})"
        for key, worker in late:
            if key not in self.in_flight:
                continue
            chunk = self.in_flight.pop(key)
            self.client.cancel([chunk.future])
            self.dog.finished(key)
            self._drain()  # a record that arrived meanwhile
            if self.shared:
                self.in_flight[key] = chunk
                self._found()
                self.in_flight.pop(key)
            left = [c for c in chunk.cells if c.hash not in chunk.recorded
                    and c.hash not in self.stored]
            for c in chunk.cells:
                self.chunk_of.pop(c.hash, None)
            if left:  # the cell it was running: the first without a record
                self._finish(left[0], _failed_record(
                    left[0], f"ran past the per-cell time limit of {self.cell_timeout_s:g} s "
                    "(--cell-timeout-s); its worker was restarted", self.code))
                self.pending.extendleft(reversed(left[1:]))
            try:  # the stuck run holds the worker's only thread: only a restart frees it
                self.client.restart_workers([worker], timeout=60, raise_for_error=False)
            except Exception as exc:  # a worker without a nanny cannot be restarted
                print(f"testbed sweep: worker {worker} could not be restarted "
                      f"({type(exc).__name__}); it stays busy", file=sys.stderr)
        return self.dog.stalled() or ""


def _allowed_failures(dask_scheduler) -> int:
    """A running scheduler's Dask retries (run there)."""
    return int(getattr(dask_scheduler, "allowed_failures", 3))


def _worker_memory(client) -> list[float]:
    """Each worker process's resident memory (MB), as the campaign ends."""
    def rss() -> float:
        import psutil

        return psutil.Process().memory_info().rss / 2**20

    return sorted(round(v, 1) for v in client.run(rss, on_error="return").values()
                  if isinstance(v, int | float))


def _log_session(out: Path, session: dict) -> None:
    path = out / "sessions.json"
    try:
        sessions = json.loads(path.read_text()) if path.exists() else []
    except (OSError, ValueError):
        sessions = []
    write_json(path, [*sessions, session])


def print_outcome(out: Path, o: Outcome) -> None:
    print(f"testbed sweep: {o.ran} cells run this time, {o.failed} with a failed or lost "
          f"controller ({o.failed_in_folder} in the folder); results.csv and report.md in {out}")
    if o.interrupted:
        print("testbed sweep: interrupted; the finished runs are kept, and the same command "
              "completes the campaign", file=sys.stderr)
    if o.loaded:
        print(f"testbed: note: {o.loaded} of the {o.ran} cells run this time ran with the "
              f"machine's load average above its CPUs (results.csv: load_start, load_end, "
              f"cpus): their wall times (solve, step, deadline misses) depend on it; "
              f"step_cpu_* hardly", file=sys.stderr)


__all__ = ["Outcome", "plan", "prepare_folder", "print_outcome", "run_cell", "run_chunk",
           "run_sweep"]
