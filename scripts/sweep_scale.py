"""Campaigns at scale: `testbed sweep` against the goals of issue 31, measured side by side.

    python scripts/sweep_scale.py                  (prints the table; about 12 min at 10,000)
    python scripts/sweep_scale.py --write          (also into BENCHMARKS.md)
    python scripts/sweep_scale.py --cells 2000     (a smaller run of the same measurements)

The cells: `lane-change` on the `sav` plant, the LPV MPC, 1 s simulated, one seed each. In one
session on this machine, each part a fresh process as a user runs it:

1. **Overhead.** Two plain loops of the same cells (testbed.sweep.engine.run_cell, what the
   workers run), half each, side by side on the two cores, before and after `testbed sweep
   --workers 2` of all of them (the sweep is held against the loops' mean): wall and CPU
   time, the client's peak resident memory (the command's own process, where the
   LocalCluster's scheduler lives too, polled every 0.1 s), and how long after the last cell
   ended on its worker (``ended_unix``) results.csv held its row.
2. **A resume with nothing to run**: its wall time, and whether a cluster started.
3. **SIGKILL of one worker** after 5,000 cells (half the cells asked for) of a campaign 10 %
   longer, whose controller is the LPV MPC as a plug-in that counts its runs: runs started
   against cells.
4. **SIGKILL of the sweep** (its process group) after half the cells, then the same command:
   cells rerun, rows duplicated, records that do not prove themselves.
5. **Two cells that kill their workers** each time (2 workers, --retries 2) among six others:
   the exit code, the line, and the time from the last worker's death to the command's end.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

MARK = "scripts/sweep_scale.py"
REPO = Path(__file__).resolve().parents[1]
GOALS = {"memory_mb": 400.0, "overhead": 0.10, "last_row_s": 2.0, "resume_s": 3.0,
         "killer_s": 90.0}

CAMPAIGN = """name = "scale"
scenarios = ["lane-change"]
controllers = [{controllers}]
duration_s = 1.0
repeats = {n}
compensate_plugins = true
"""

# The LPV MPC as a plug-in, counting its runs (one construction per cell run) in $SCALE_LOG.
COUNTER = '''
import os
from testbed.controllers import CONTROLLERS
from testbed.terminal_cache import load_certificate


def make(reference, params):
    with open(os.environ["SCALE_LOG"], "a") as f:
        f.write(f"{os.getpid()}\\n")
    ingredients, _ = load_certificate(params, warn=None)
    return CONTROLLERS["lpv"][2](reference, params, ingredients, None)
'''

# Kills its worker at its third step when its horizon is 11, after saying when in $SCALE_LOG.
KILLER = '''
import os, signal, time
from mpc.controller import Command, Fallback, Status, StepResult


class Killer:
    def __init__(self, horizon):
        self.horizon, self.n = horizon, 0

    def reset(self, state):
        self.n = 0

    def step(self, t_s, state):
        self.n += 1
        if self.n == 3 and self.horizon == 11:
            with open(os.environ["SCALE_LOG"], "a") as f:
                f.write(f"death {time.time()}\\n")
            os.kill(os.getpid(), signal.SIGKILL)
        return Command(0.0, 0.0), StepResult(
            status=Status.OPTIMAL, fallback=Fallback.NONE, solve_time_ms=0.0,
            step_time_ms=0.0, iterations=0, s_m=0.0, e_y_m=0.0, e_psi_rad=0.0, v_ref_mps=0.0)


def make(reference, params):
    return Killer(params.horizon)
'''


def _loop(path: str, part: str) -> int:
    """One plain loop over every n-th cell (run by this script in a process of its own)."""
    from testbed.sweep.campaign import load_campaign
    from testbed.sweep.engine import run_cell

    k, n = map(int, part.split("/"))
    cells = load_campaign(Path(path)).cells[k::n]
    t0, c0 = time.perf_counter(), time.process_time()
    for cell in cells:
        rec = run_cell(cell.payload())
        if rec["status"] != "done":
            raise SystemExit(f"sweep_scale: a loop's cell failed: {rec['error']}")
    print(json.dumps({"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                      "cells": len(cells)}))
    return 0


def _env(folder: Path) -> dict:
    return {**os.environ, "PYTHONUNBUFFERED": "1", "SCALE_LOG": str(folder / "runs.log"),
            "PYTHONPATH": os.pathsep.join([str(folder), os.environ.get("PYTHONPATH", "")])}


def _sweep(folder: Path, campaign: Path, out: str, *extra: str, watch=None) -> dict:
    """`testbed sweep` as a user runs it; ``watch(proc, t0)`` polls while it runs."""
    import psutil

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "testbed.cli", "sweep", str(campaign),
                             "--out", out, "--workers", "2", *extra], cwd=folder,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(folder), start_new_session=True)
    me = psutil.Process(proc.pid)
    peak, seen = 0.0, {}
    while proc.poll() is None:
        try:
            peak = max(peak, me.memory_info().rss / 2**20)
        except psutil.Error:
            pass
        if watch is not None:
            watch(proc, t0, seen)
        time.sleep(0.1)
    stdout, stderr = proc.communicate()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"code": proc.returncode, "wall_s": time.perf_counter() - t0, "cpu_s": cpu,
            "peak_mb": peak, "stdout": stdout, "stderr": stderr, "end": time.time(), **seen}


def _rows(path: Path) -> int:
    try:
        with open(path, "rb") as f:
            return max(f.read().count(b"\n") - 1, 0)
    except OSError:
        return 0


def _records(out: Path) -> list[dict]:
    return [json.loads(p.read_bytes()) for p in (out / "runs").glob("*.json")]


def _write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(text)
    return p


def _loops(folder: Path, camp: Path) -> dict:
    """Two plain loops of the campaign's cells, half each, side by side."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    loops = [subprocess.Popen([sys.executable, __file__, "--loop", str(camp), f"{k}/2"],
                              stdout=subprocess.PIPE, text=True, env=_env(folder))
             for k in (0, 1)]
    parts = [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in loops]
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu, "cell_s": sum(p["wall_s"] for p in parts)}


def overhead(folder: Path, n: int) -> dict:
    """Loops, the sweep, loops again: the sweep against the loops' mean (the machine's speed
    drifts by several per cent over minutes)."""
    camp = _write(folder, "scale.toml", CAMPAIGN.format(controllers='"lpv"', n=n))
    first = _loops(folder, camp)

    def watch(proc, t0, seen):
        if "full_at" not in seen and _rows(folder / "o" / "results.csv") >= n:
            seen["full_at"] = time.time()

    sw = _sweep(folder, camp, "o", watch=watch)
    if sw["code"] != 0:
        raise SystemExit(f"sweep_scale: the sweep exited {sw['code']}: {sw['stderr'][-500:]}")
    second = _loops(folder, camp)
    loop_wall = (first["wall_s"] + second["wall_s"]) / 2
    loop_cpu = (first["cpu_s"] + second["cpu_s"]) / 2
    last_end = max(r["ended_unix"] for r in _records(folder / "o"))
    session = json.loads((folder / "o" / "sessions.json").read_text())[-1]
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "testbed.cli", "sweep", str(camp), "--out", "o"],
                         cwd=folder, capture_output=True, text=True, env=_env(folder))
    resume_s = time.perf_counter() - t0
    return {"loop_wall_s": loop_wall, "loop_cpu_s": loop_cpu,
            "loop_walls_s": (first["wall_s"], second["wall_s"]),
            "loop_per_cell_ms": 1e3 * (first["cell_s"] + second["cell_s"]) / (2 * n),
            "sweep": sw, "session": session,
            "last_row_s": sw.get("full_at", float("nan")) - last_end,
            "resume_s": resume_s, "resume_code": res.returncode,
            "resume_cluster": "workers" in res.stdout}


def kill_worker(folder: Path, n: int, at: int) -> dict:
    import psutil

    _write(folder, "counter.py", COUNTER)
    camp = _write(folder, "count.toml", CAMPAIGN.format(controllers='"counter:make"', n=n))
    log = folder / "runs.log"
    log.unlink(missing_ok=True)

    def watch(proc, t0, seen):
        if "killed" in seen:
            return
        runs = folder / "k" / "runs"
        if runs.is_dir() and sum(1 for _ in runs.glob("*.json")) >= at:
            workers = [p for p in psutil.Process(proc.pid).children(recursive=True)
                       if "spawn_main" in " ".join(p.cmdline())]
            os.kill(workers[0].pid, signal.SIGKILL)
            seen["killed"] = sum(1 for _ in runs.glob("*.json"))

    sw = _sweep(folder, camp, "k", watch=watch)
    started = len(log.read_text().splitlines())
    return {"code": sw["code"], "cells": n, "started": started, "killed_at": sw.get("killed"),
            "recorded": len(_records(folder / "k"))}


def kill_sweep(folder: Path, n: int) -> dict:
    from testbed.sweep.records import read_records
    from testbed.sweep.report import read_cells

    camp = _write(folder, "count2.toml", CAMPAIGN.format(controllers='"counter:make"', n=n))
    log = folder / "runs.log"
    log.unlink(missing_ok=True)

    def watch(proc, t0, seen):
        runs = folder / "s" / "runs"
        if "killed" not in seen and runs.is_dir() and sum(1 for _ in runs.glob("*.json")) >= n // 2:
            os.killpg(proc.pid, signal.SIGKILL)
            seen["killed"] = True

    _sweep(folder, camp, "s", watch=watch)
    kept = len(_records(folder / "s"))
    first = len(log.read_text().splitlines())
    again = _sweep(folder, camp, "s")
    rerun = len(log.read_text().splitlines()) - first
    out = folder / "s"
    good, bad = read_records(out, read_cells(out))
    import csv

    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return {"code": again["code"], "cells": n, "kept": kept, "rerun": rerun,
            "not_recorded": n - kept, "rows": len(rows),
            "duplicated": len(rows) - len({(r["hash"], r["controller"]) for r in rows}),
            "bad": len(bad), "good": len(good)}


def killers(folder: Path) -> dict:
    _write(folder, "killer.py", KILLER)
    camp = _write(folder, "killers.toml",
                  'scenarios = ["lane-change"]\ncontrollers = ["pure-pursuit", "killer:make"]\n'
                  'plant = "ideal"\nduration_s = 2.0\nrepeats = 2\n'
                  '[parameters]\nhorizon = [10, 11, 12, 13]\n')
    # 8 cells: horizons 10 to 13 x 2 seeds; the two of horizon 11 kill their workers.
    log = folder / "runs.log"
    log.unlink(missing_ok=True)
    sw = _sweep(folder, camp, "x", "--retries", "2")
    deaths = [float(line.split()[1]) for line in log.read_text().splitlines()
              if line.startswith("death")]
    recs = _records(folder / "x")
    return {"code": sw["code"], "deaths": len(deaths),
            "after_last_death_s": sw["end"] - max(deaths) if deaths else float("nan"),
            "failed": sum(r["status"] == "failed" for r in recs), "cells": len(recs),
            "line": next((line for line in sw["stdout"].splitlines()
                          if "with a failed or lost controller" in line), "")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cells", type=int, default=10_000)
    ap.add_argument("--write", action="store_true", help="put the table into BENCHMARKS.md")
    ap.add_argument("--overhead-only", action="store_true",
                    help="measure the overhead part alone (no table written)")
    ap.add_argument("--loop", nargs=2, metavar=("CAMPAIGN", "K/N"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.loop:
        return _loop(*args.loop)
    from testbed.output.docblocks import replace_block
    from testbed.output.provenance import made_on, require_pinned

    if args.write:
        require_pinned("scripts/sweep_scale.py --write")
    n = args.cells
    with tempfile.TemporaryDirectory(prefix="sweep-scale-") as tmp:
        folder = Path(tmp)
        print(f"sweep_scale: {n} cells, loops then sweep ...", file=sys.stderr, flush=True)
        ov = overhead(folder, n)
        if args.overhead_only:
            sw = ov["sweep"]
            print(f"loops {ov['loop_wall_s']:.1f} s wall {ov['loop_cpu_s']:.1f} s CPU; sweep "
                  f"{sw['wall_s']:.1f} s wall {sw['cpu_s']:.1f} s CPU, peak {sw['peak_mb']:.0f}"
                  f" MB, session {ov['session']}")
            return 0
        print("sweep_scale: a worker killed ...", file=sys.stderr, flush=True)
        kw = kill_worker(folder, max(n // 2 + n // 20, 200), max(n // 2, 100))
        print("sweep_scale: the sweep killed ...", file=sys.stderr, flush=True)
        ks = kill_sweep(folder, max(n // 5, 200))
        print("sweep_scale: two killer cells ...", file=sys.stderr, flush=True)
        kc = killers(folder)
    sw = ov["sweep"]
    over = sw["wall_s"] / ov["loop_wall_s"] - 1.0
    rerun_w = kw["started"] - kw["cells"]

    def ok(x: bool) -> str:
        return "yes" if x else "**no**"

    lines = [
        f"{n} cells of `lane-change` (sav, lpv, 1 s simulated, one seed each): "
        f"{ov['loop_per_cell_ms']:.0f} ms a cell in a plain loop. Each part a fresh process, "
        "in one session, side by side on this machine.",
        "",
        "| quantity | goal | measured | goal met |",
        "|---|---|---|---|",
        f"| client's peak resident memory (the command's process, scheduler included) | "
        f"≤ {GOALS['memory_mb']:.0f} MB | {sw['peak_mb']:.0f} MB | "
        f"{ok(sw['peak_mb'] <= GOALS['memory_mb'])} |",
        f"| campaign against two plain loops of the same cells (the mean of the loops run "
        f"before and after it: {ov['loop_walls_s'][0]:.1f} and {ov['loop_walls_s'][1]:.1f} s), "
        f"wall | ≤ +10 % | {sw['wall_s']:.1f} s against {ov['loop_wall_s']:.1f} s: "
        f"{100 * over:+.1f} % | {ok(over <= GOALS['overhead'])} |",
        f"| the same, CPU (all processes) | | {sw['cpu_s']:.1f} s against "
        f"{ov['loop_cpu_s']:.1f} s: {100 * (sw['cpu_s'] / ov['loop_cpu_s'] - 1):+.1f} % | |",
        f"| results.csv's last row after the last cell ended | ≤ 2 s | "
        f"{ov['last_row_s']:.2f} s | {ok(ov['last_row_s'] <= GOALS['last_row_s'])} |",
        f"| a resume with nothing to run | < 3 s, no cluster | {ov['resume_s']:.2f} s, "
        f"{'a cluster started' if ov['resume_cluster'] else 'no cluster'} | "
        f"{ok(ov['resume_s'] < GOALS['resume_s'] and not ov['resume_cluster'])} |",
        f"| SIGKILL of one worker at {kw['killed_at']} of {kw['cells']} cells: cells run again | "
        f"at most its running cells (1) | {rerun_w} | {ok(0 <= rerun_w <= 1)} |",
        f"| SIGKILL of the sweep at {ks['kept']} of {ks['cells']} cells, then the same command: "
        f"cells run again / not recorded, rows duplicated, records that do not prove themselves "
        f"| {ks['not_recorded']}, 0, 0 | {ks['rerun']}, {ks['duplicated']}, {ks['bad']} | "
        f"{ok(ks['rerun'] == ks['not_recorded'] and ks['duplicated'] == 0 and ks['bad'] == 0)} |",
        f"| two cells that kill their workers (of 8, 2 workers, --retries 2): the end after the "
        f"last worker's death, exit code | ≤ 90 s, 1 | {kc['after_last_death_s']:.1f} s, "
        f"{kc['code']} ({kc['deaths']} deaths, {kc['failed']} cells failed) | "
        f"{ok(kc['after_last_death_s'] <= GOALS['killer_s'] and kc['code'] == 1)} |",
        "",
        f"- The sweep's start-up (cluster, workers' imports): {ov['session']['startup_s']:.1f} s "
        f"of its {ov['session']['wall_s']:.1f} s session; the workers' memory at the end: "
        f"{', '.join(f'{m:.0f}' for m in ov['session'].get('worker_rss_mb', []))} MB.",
        f"- The killers' line: `{kc['line']}`",
        "",
        f"Made by `python scripts/sweep_scale.py --write` on {made_on()}.",
    ]
    text = "\n".join(lines)
    print(text)
    if args.write:
        replace_block(REPO / "BENCHMARKS.md", MARK,
                      "## Campaigns at scale (`python scripts/sweep_scale.py`)\n\n" + text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
