"""`testbed sweep`: a campaign's cells run on Dask, recorded one by one, resumable.

Dask's ``distributed`` does the scheduling: by default a ``LocalCluster`` on 127.0.0.1 with one
single-threaded worker process per core (``--workers N`` for another count), or a running
cluster (``--scheduler ADDRESS`` or a scheduler file: one started with ``dask scheduler`` and
``dask worker``, or by dask-jobqueue on SLURM or PBS).

Each cell is one task, :func:`run_cell`, given plain data (the Experiment and, for a reference
file, its bytes: a worker needs no shared file system) and returning plain data (the summary
figures of every controller, and with ``--keep-runs`` the logs). As each task ends, its record
is written to ``DIR/runs/<hash>.json`` atomically: that file is the campaign's memory.

- **Resume**: the same command on the same folder skips every cell whose record exists and
  proves itself (it parses, is named by its hash and repeats its cell's experiment:
  testbed.sweep.report.read_records); any other record is named on stderr and its cell run
  again.
- **Stop**: the first SIGINT, SIGTERM or SIGHUP cancels what is queued; every finished record
  stays, the tables are rebuilt from them, and rerunning the command completes the campaign.
- **Lost workers**: the scheduler reschedules the task of a worker that died (SIGKILL, out of
  memory) on another one, up to ``--retries`` times (Dask's ``allowed-failures``); after that
  the cell is recorded ``failed`` with the reason.
- **A run that fails** (a controller raises, the plant diverges) is recorded with its status
  and error, as `testbed run` reports it.

``results.csv`` and ``report.md`` are rebuilt from the records (testbed.sweep.report), so no
row is ever duplicated or half-written.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any

from testbed.output.atomic import write_json, write_text
from testbed.output.csvio import InputError
from testbed.output.outdir import SWEEP_RECORDS as RUNS
from testbed.output.provenance import load_note

RECORD_VERSION = 1
DEFAULT_RETRIES = 2
REBUILD_EVERY_S = 10.0  # results.csv is rebuilt this often while the campaign runs
SUMMARY_FIGURES = ("lateral_error_m", "heading_error_rad", "speed_error_mps")


# ---------------------------------------------------------------------- on a worker
def run_cell(payload: dict, keep_logs: bool = False) -> dict:
    """Run one cell (on a worker; plain data in and out). Never raises for a run that fails:
    its record says so."""
    import tempfile

    from testbed.experiment import Experiment, prepare

    t0 = time.perf_counter()
    record = _record(payload["hash"], payload["experiment"],
                     f"{socket.gethostname()}:{os.getpid()}")
    exp = Experiment.from_dict(payload["experiment"])
    with tempfile.TemporaryDirectory(prefix="testbed-cell-") as tmp:
        if payload.get("reference_bytes") is not None:
            # The reference file travels with the task: write it where this worker can read it.
            local = Path(tmp) / Path(exp.trajectory or "reference.csv").name
            local.write_bytes(payload["reference_bytes"])
            exp = exp.with_(trajectory=str(local))
        try:
            setup = prepare(exp)
            runs = setup.runner().run()
            summary = setup.summary(runs, time.perf_counter() - t0)
        except Exception as exc:  # a refused reference, a plant that cannot be built...
            record.update(error=f"{type(exc).__name__}: {exc}", wall_s=time.perf_counter() - t0)
            return record
    record["status"], record["controllers"] = "done", summary["controllers"]
    record["load"] = summary["load"]
    record["wall_s"] = time.perf_counter() - t0
    if keep_logs:
        from testbed.runner import CSV_COLUMNS

        record["summary"] = summary
        record["logs"] = {n: {"columns": list(CSV_COLUMNS), "rows": [list(r) for r in r_.rows]}
                          for n, r_ in runs.items()}
    return record


def _warm_up() -> None:
    """Import what every run needs, once per worker process."""
    import mpc.lpv.controller
    import mpc.nmpc.ipopt  # noqa: F401
    import testbed.experiment
    import testbed.plant  # noqa: F401


# ---------------------------------------------------------------------- the campaign
def _client(workers: int | None, scheduler: str | None, retries: int):
    """A Dask client: of a running cluster (``scheduler``: an address or a scheduler file), or
    of a LocalCluster on loopback with ``workers`` single-threaded worker processes."""
    import logging

    import dask
    from distributed import Client, LocalCluster

    dask.config.set({"distributed.scheduler.allowed-failures": int(retries),
                     # The workers' statistical profiler samples every thread's stack every
                     # 10 ms (measured: the runs' median wall time 0.51 s with it, 0.48 s
                     # without, against 0.43 s in a plain loop).
                     "distributed.worker.profile.enabled": False})
    if scheduler is not None:
        try:
            if Path(scheduler).is_file():
                return Client(scheduler_file=scheduler, timeout="20s"), None
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"--scheduler {scheduler}: cannot reach it ({exc})") from None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address=None,
                           silence_logs=logging.CRITICAL)
    return Client(cluster), cluster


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
             "factors": campaign.factors,
             "cells": [{"hash": c.hash, "factors": c.factors,
                        "experiment": c.experiment.to_dict()} for c in campaign.cells]}
    # Rewritten only when it changes: its time says whether the tables are current (run_sweep).
    if _json_or_none(out / "cells.json") != json.loads(json.dumps(cells)):
        write_json(out / "cells.json", cells)
    (out / RUNS).mkdir(exist_ok=True)


def _json_or_none(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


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


def recorded(out: Path) -> set[str]:
    """The hashes of the cells with a record that proves itself (a run that ended, either
    way: testbed.sweep.report.read_records)."""
    from testbed.sweep.report import read_cells, read_records

    return {r["hash"] for r in read_records(out, read_cells(out))[0]}


def _record(cell_hash: str, experiment: dict, worker: str) -> dict[str, Any]:
    """A cell's record, as it stands before its run ends: failed, with no controller."""
    return {"hash": cell_hash, "version": RECORD_VERSION, "worker": worker,
            "experiment": experiment, "status": "failed", "error": "", "controllers": {},
            "wall_s": 0.0}


def _failed_record(cell, reason: str) -> dict:
    return {**_record(cell.hash, cell.experiment.to_dict(), ""), "error": reason}


def _store(out: Path, cell, record: dict, keep_runs: bool) -> None:
    logs = record.pop("logs", None)
    summary = record.pop("summary", None)
    if keep_runs and logs is not None:
        from testbed.output.atomic import atomic_open, write_csv

        folder = out / RUNS / cell.hash
        folder.mkdir(exist_ok=True)
        for name, log in logs.items():
            write_csv(folder / f"{name}.csv", log["columns"], log["rows"])
        if cell.reference_bytes is not None:  # so that `testbed run --from` repeats it
            with atomic_open(folder / "input.csv", "wb") as f:
                f.write(cell.reference_bytes)
        write_json(folder / "summary.json", summary)
    # The record last: it is what says the cell is done.
    write_json(out / RUNS / f"{cell.hash}.json", record, allow_nan=True)


def run_sweep(campaign, out: Path, *, workers: int | None = None, scheduler: str | None = None,
              keep_runs: bool = False, retries: int = DEFAULT_RETRIES,
              progress: bool = True) -> tuple[int, int, bool, int]:
    """Run every cell of ``campaign`` that ``out`` has no record of; (ran, failed,
    interrupted, loaded: the cells run with the load average above the CPUs). The folder must
    be prepared (:func:`prepare_folder`)."""
    from distributed import as_completed

    from testbed.output.console import sweep_progress
    from testbed.signals import STOP
    from testbed.sweep.report import read_cells, read_records, rebuild

    good, bad = read_records(out, read_cells(out))
    for p, why in bad:  # not a result: its cell is run again, and its record replaced
        print(f"testbed sweep: {p}: {why}; its cell is run again", file=sys.stderr)
    done = {r["hash"] for r in good}
    todo = [c for c in campaign.cells if c.hash not in done]
    skipped = len(campaign.cells) - len(todo)
    session = {"started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
               "cells": len(campaign.cells), "skipped": skipped, "ran": 0, "failed": 0}
    print(f"testbed sweep: {len(campaign.cells)} cells x {len(campaign.controllers)} "
          f"controllers; {skipped} already recorded, {len(todo)} to run; results in {out}",
          flush=True)
    if not todo:
        if outputs_current(out):
            print("testbed sweep: results.csv and report.md are current (no record is newer)",
                  flush=True)
        else:
            rebuild(out)
        return 0, 0, False, 0
    t0 = time.perf_counter()
    client, cluster = _client(workers, scheduler, retries)
    client.run(_warm_up)  # each worker's imports once, before the runs (in the start-up)
    session["startup_s"] = time.perf_counter() - t0
    n_workers = len(client.scheduler_info().get("workers", {})) or (workers or 0)
    session["workers"] = n_workers
    print(f"testbed sweep: {n_workers} workers "
          f"({'scheduler ' + scheduler if scheduler else 'local cluster on 127.0.0.1'})",
          flush=True)
    by_key = {}
    futures = []
    interrupted = False
    bar = sweep_progress(len(todo), max(n_workers, 1)) if progress else None
    last_rebuild = time.perf_counter()
    try:
        for c in todo:
            f = client.submit(run_cell, c.payload(), keep_runs, key=f"cell-{c.hash}",
                              pure=False)
            by_key[f.key] = c
            futures.append(f)
        for f in as_completed(futures):
            if STOP.requested:
                raise KeyboardInterrupt
            cell = by_key[f.key]
            if f.status == "finished":
                record = f.result()
            else:
                exc = f.exception()
                reason = (f"the workers running it died {retries + 1} times "
                          f"({type(exc).__name__})" if type(exc).__name__ == "KilledWorker"
                          else f"{type(exc).__name__}: {exc}")
                record = _failed_record(cell, reason)
            _store(out, cell, record, keep_runs)
            bad = record["status"] != "done" or any(
                c.get("status") != "completed" for c in record["controllers"].values())
            session["ran"] += 1
            session["failed"] += bool(bad)
            busy = record.get("load") and load_note(record["load"])
            session["loaded"] = session.get("loaded", 0) + bool(busy)
            if bar is not None:
                bar.update(1, failed=session["failed"])
            if time.perf_counter() - last_rebuild > REBUILD_EVERY_S:
                rebuild(out, figures=False)  # the figures once, at the end
                last_rebuild = time.perf_counter()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        STOP.hold()
        if bar is not None:
            bar.close()
        for f in futures:
            f.cancel()
        if cluster is not None:
            session["worker_rss_mb"] = _worker_memory(client)
        client.close()
        if cluster is not None:
            cluster.close()
        session["wall_s"] = time.perf_counter() - t0
        session["interrupted"] = interrupted
        _log_session(out, session)
        rebuild(out)
    return session["ran"], session["failed"], interrupted, session.get("loaded", 0)


def _worker_memory(client) -> list[float]:
    """Each worker process's resident memory (MB), as the campaign ends."""
    def rss() -> float:
        import psutil

        return psutil.Process().memory_info().rss / 2**20

    try:
        return sorted(round(v, 1) for v in client.run(rss).values())
    except Exception:  # reporting must not cost the campaign
        return []


def _log_session(out: Path, session: dict) -> None:
    path = out / "sessions.json"
    try:
        sessions = json.loads(path.read_text()) if path.exists() else []
    except (OSError, ValueError):
        sessions = []
    write_json(path, [*sessions, session])


def print_outcome(out: Path, ran: int, failed: int, interrupted: bool, loaded: int = 0) -> None:
    print(f"testbed sweep: {ran} cells run this time, {failed} with a failed or lost "
          f"controller; results.csv and report.md in {out}")
    if interrupted:
        print("testbed sweep: interrupted; the finished runs are kept, and the same command "
              "completes the campaign", file=sys.stderr)
    if loaded:
        print(f"testbed: note: {loaded} of the {ran} cells run this time ran with the machine's "
              f"load average above its CPUs (results.csv: load_start, load_end, cpus): their "
              f"wall times (solve, step, deadline misses) depend on it; step_cpu_* hardly",
              file=sys.stderr)


__all__ = ["prepare_folder", "print_outcome", "recorded", "run_cell", "run_sweep"]
