"""Where a campaign's cells run: a Dask client of a private local cluster or of a running one.

- **Local** (the default): a ``distributed.LocalCluster`` on 127.0.0.1, one single-threaded
  worker process per core (``--workers N``, at most the machine's CPUs: the runs are CPU-bound,
  and more workers than cores only stretch every wall time). It talks TLS with a certificate
  made for this process alone (``distributed.security.Security.temporary()``), so no other
  process of the machine can connect to it and run code in its workers. It serves no
  dashboard: the HTTP listeners Dask starts anyway are on ports of loopback the system picks,
  with no pages.
- **A running cluster** (``--scheduler ADDRESS|FILE``): a scheduler file is read and checked
  here, and the whole connection has a deadline: any failure is one line (InputError), never
  a traceback or a wait without end. Its security is the cluster's own Dask configuration
  (docs/sweep.md, "Clusters").

Both run with Dask's worker saturation at 1.0: a worker holds only the cell it runs, so a
worker that dies costs that cell a retry and blames no other, and a cell's time on a worker is
its run's time (the per-cell limit, testbed.sweep.watchdog). A campaign's reference files reach
each worker once, by :class:`ReferenceStore` (a worker plugin, which Dask also gives every
worker that joins later), and a task names its file by its SHA-256.
"""

from __future__ import annotations

import json
import logging
import os
import re
import threading
from pathlib import Path

from distributed.diagnostics.plugin import WorkerPlugin

from testbed.output.csvio import InputError, read_bounded

CONNECT_S = 30.0  # the whole connection to a running scheduler, answer included
_ADDRESS = re.compile(r"^(tcp|tls|inproc|ucx|ws|wss)://\S+$")

# On a worker: the campaign's reference files by SHA-256 (filled by ReferenceStore.setup).
_FILES: dict[str, bytes] = {}


class ReferenceStore(WorkerPlugin):
    """The campaign's reference files, sent once to each worker (and to every worker that
    joins later: Dask keeps registered plugins for them)."""

    name = "testbed-references"

    def __init__(self, files: dict[str, bytes]) -> None:
        self.files = dict(files)

    def setup(self, worker) -> None:
        _FILES.update(self.files)


def reference_file(sha: str, path: str | None = None) -> bytes:
    """A reference file's bytes on this worker (a cell's task names it by SHA-256): from the
    campaign's store, or, in a process the store never reached (a cell run in a plain loop),
    from ``path`` when its bytes are that file's."""
    if sha in _FILES:
        return _FILES[sha]
    if path is not None:
        import hashlib

        try:
            data = Path(path).read_bytes()
        except OSError:
            data = b""
        if hashlib.sha256(data).hexdigest() == sha:
            return data
    raise RuntimeError(f"the reference file {sha[:12]} never reached this worker")


def configure(retries: int) -> None:
    """Dask's settings for a campaign (the client's process; a LocalCluster's workers inherit
    them)."""
    import dask
    import distributed  # noqa: F401 - its defaults in dask.config, read below

    dask.config.set({
        "distributed.scheduler.allowed-failures": int(retries),
        # One task per single-threaded worker: nothing queued on a worker to be blamed for its
        # death, and a task's time there is its run's.
        "distributed.scheduler.worker-saturation": 1.0,
        # The workers' statistical profiler samples every thread's stack every 10 ms
        # (measured: the runs' median wall time 0.51 s with it, 0.48 s without, against 0.43 s
        # in a plain loop).
        "distributed.worker.profile.enabled": False,
        # The nanny sets MALLOC_TRIM_THRESHOLD_=65536 in each worker, which makes glibc hand
        # memory back after every run's arrays (measured on a plain loop of 1 s lpv cells:
        # 0.63 s of system time for 300 cells without it, 2.26 s with it, wall +20 %). The
        # rest of its settings (one BLAS thread) stay.
        "distributed.nanny.pre-spawn-environ": {
            k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()
            if k != "MALLOC_TRIM_THRESHOLD_"},
        # No sampling of the GIL's contention or the disk's counters beside the runs.
        "distributed.admin.system-monitor.gil.enabled": False,
        "distributed.admin.system-monitor.disk": False,
        # Dask starts an HTTP listener in every scheduler and worker, dashboard or not: none
        # of its pages (metrics, health, the dashboard's JSON) are served.
        "distributed.scheduler.http.routes": [],
        "distributed.worker.http.routes": [],
    })


def local_workers(requested: int | None) -> tuple[int, str]:
    """(workers, a note or ""): the request, capped at the machine's CPUs."""
    cpus = os.cpu_count() or 1
    if requested is None:
        return cpus, ""
    if requested > cpus:
        return cpus, (f"--workers {requested} is more than this machine's {cpus} CPUs; "
                      f"{cpus} workers (each run is single-threaded and CPU-bound)")
    return requested, ""


def local_client(n: int):
    """(client, cluster) of a private LocalCluster of ``n`` workers (module docstring)."""
    from distributed import Client, LocalCluster
    from distributed.security import Security

    security = Security.temporary()
    # The HTTP listeners Dask always starts: on a port of loopback the system picks (never
    # 8787, which another cluster may hold), with no routes (configure).
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address="127.0.0.1:0",
                           worker_dashboard_address=None, security=security,
                           # No dashboard (nor its stand-in page when bokeh is missing).
                           scheduler_kwargs={"dashboard": False},
                           silence_logs=logging.CRITICAL)
    try:
        return Client(cluster, security=security), cluster
    except BaseException:
        cluster.close()
        raise


def scheduler_address(scheduler: str) -> str:
    """The address of ``--scheduler``: itself, or a scheduler file's ``address``."""
    p = Path(scheduler)
    if p.exists():
        try:
            info = json.loads(read_bounded(p, 1_000_000).decode("utf-8"))
        except InputError as exc:
            raise InputError(f"--scheduler {scheduler}: {str(exc).split(': ', 1)[-1]}") from None
        except (UnicodeDecodeError, ValueError):
            raise InputError(f"--scheduler {scheduler}: not a Dask scheduler file "
                             "(not JSON)") from None
        addr = info.get("address") if isinstance(info, dict) else None
        if not isinstance(addr, str) or not _ADDRESS.match(addr):
            raise InputError(f"--scheduler {scheduler}: not a Dask scheduler file (no "
                             "\"address\": \"tcp://HOST:PORT\")")
        return addr
    if not _ADDRESS.match(scheduler):
        raise InputError(f"--scheduler {scheduler}: neither a scheduler file nor an address "
                         "(tcp://HOST:PORT, tls://HOST:PORT)")
    return scheduler


def remote_client(scheduler: str, deadline_s: float = CONNECT_S):
    """A client of the running scheduler ``scheduler`` (an address or a scheduler file),
    connected within ``deadline_s`` or an InputError of one line."""
    from distributed import Client

    addr = scheduler_address(scheduler)
    box: dict = {}

    def connect() -> None:
        try:
            box["client"] = Client(addr, timeout=f"{max(deadline_s - 5.0, 1.0)}s")
        except BaseException as exc:  # said in one line below
            box["error"] = exc

    # In a thread, so that a peer that accepts and never answers cannot hold the command: the
    # client's own timeout covers the connection, not every step of the handshake.
    t = threading.Thread(target=connect, name="testbed-sweep-connect", daemon=True)
    t.start()
    t.join(deadline_s)
    if t.is_alive():
        raise InputError(f"--scheduler {scheduler}: no Dask scheduler answered at {addr} "
                         f"within {deadline_s:.0f} s")
    if "error" in box:
        exc = box["error"]
        text = (str(exc).strip().splitlines() or [""])[0][:160]
        raise InputError(f"--scheduler {scheduler}: cannot use {addr} as a Dask scheduler "
                         f"({type(exc).__name__}{': ' + text if text else ''})")
    return box["client"]


__all__ = ["CONNECT_S", "ReferenceStore", "configure", "local_client", "local_workers",
           "reference_file", "remote_client", "scheduler_address"]
