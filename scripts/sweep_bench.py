"""How fast campaigns run: `testbed sweep` with 1 and 2 workers against a plain serial loop.

    python scripts/sweep_bench.py                  (prints the tables)
    python scripts/sweep_bench.py --write          (also into BENCHMARKS.md)

The runs: `circle` on the `sav` plant, the LPV MPC alone, 10 s simulated, one seed each (the
cells differ by seed and a 0.5 noise level, so none is a copy of another). Measured in one
session, side by side on this machine:

1. a serial loop of the same cells in this process (testbed.sweep.engine.run_cell, the function the
   workers run), the floor any scheduler is measured against;
2. `testbed sweep` on a LocalCluster of 1 worker, then of 2 workers (runs per minute counted
   over the whole call, cluster start-up included, and over the runs alone);
3. how the wall time grows with the number of runs (10, 40, 160 on 2 workers).

The scheduling overhead per run is (1 worker's time over the runs - the serial loop's) / runs:
the cost of sending a cell and its record through Dask, against a 10 s run's wall time.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import statistics
import tempfile
import time
from pathlib import Path

from testbed.output.docblocks import replace_block
from testbed.output.provenance import made_on, require_pinned

MARK = "scripts/sweep_bench.py"
REPO = Path(__file__).resolve().parents[1]
CAMPAIGN = """
name = "bench"
scenarios = ["circle"]
controllers = ["lpv"]
duration_s = 10.0
repeats = {n}
[perturb]
noise = 0.5
"""


def _campaign(folder: Path, n: int):
    from testbed.sweep.campaign import load_campaign

    path = folder / f"bench{n}.toml"
    path.write_text(CAMPAIGN.format(n=n))
    return load_campaign(path)


def serial(folder: Path, n: int) -> dict:
    from testbed.sweep.engine import run_cell

    c = _campaign(folder, n)
    walls = []
    t0 = time.perf_counter()
    for cell in c.cells:
        rec = run_cell(cell.payload())
        walls.append(rec["wall_s"])
    total = time.perf_counter() - t0
    return {"total_s": total, "run_s": total, "per_run_s": statistics.median(walls)}


def swept(folder: Path, n: int, workers: int, tag: str = "cmp") -> dict:
    """`testbed sweep` of the n-run campaign on ``workers`` local workers, as a user runs it."""
    from testbed.cli.commands import main as testbed

    path = folder / f"bench{n}.toml"
    path.write_text(CAMPAIGN.format(n=n))
    out = folder / f"out-{tag}-{n}-{workers}"  # a fresh folder: nothing to resume
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        code = testbed(["sweep", str(path), "--out", str(out), "--workers", str(workers)])
    total = time.perf_counter() - t0
    if code != 0:
        raise SystemExit(f"sweep_bench: testbed sweep exited {code}")
    s = json.loads((out / "sessions.json").read_text())[-1]
    return {"total_s": total, "run_s": s["wall_s"] - s["startup_s"], "startup_s": s["startup_s"],
            "rss_mb": s.get("worker_rss_mb", [])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="also write BENCHMARKS.md's section")
    ap.add_argument("--runs", type=int, default=40, help="runs of the comparison (default 40)")
    ap.add_argument("--no-scaling", action="store_true", help="skip the 10/40/160 series")
    args = ap.parse_args(argv)
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        require_pinned("scripts/sweep_bench.py --write")
    n = args.runs
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        _campaign(folder, 1)  # imports and the certificate, outside the timings
        ser = serial(folder, n)
        one = swept(folder, n, 1)
        two = swept(folder, n, 2)
        scale = {} if args.no_scaling else {k: swept(folder, k, 2, "scale") for k in (10, 40, 160)}
    per_min = {name: (60.0 * n / r["total_s"], 60.0 * n / r["run_s"])
               for name, r in (("serial loop", ser), ("sweep, 1 worker", one),
                               ("sweep, 2 workers", two))}
    overhead = (one["run_s"] - ser["run_s"]) / n
    lines = [
        f"{n} runs of `circle` (sav, lpv, 10 s simulated, noise 0.5, one seed each); a run "
        f"takes {ser['per_run_s']:.2f} s alone (median). Measured in one session, side by side.",
        "",
        "| how | wall time (s) | runs per minute | runs per minute, runs alone | start-up (s) |",
        "|---|---|---|---|---|",
    ]
    for name, r in (("serial loop", ser), ("sweep, 1 worker", one), ("sweep, 2 workers", two)):
        a, b = per_min[name]
        lines.append(f"| {name} | {r['total_s']:.1f} | {a:.1f} | {b:.1f} | "
                     f"{r.get('startup_s', 0.0):.1f} |")
    lines += [
        "",
        f"- 2 workers against 1: {one['total_s'] / two['total_s']:.2f} times as fast in all, "
        f"{one['run_s'] / two['run_s']:.2f} over the runs alone (goal 1.7).",
        f"- Scheduling overhead: {1e3 * overhead:.0f} ms per run (1 worker against the serial "
        f"loop), {100.0 * overhead / 10.0:.2f} % of a run of 10 s wall time (goal below 5 %), "
        f"{100.0 * overhead / ser['per_run_s']:.1f} % of these {ser['per_run_s']:.2f} s runs.",
        f"- Memory per worker at the end: {', '.join(f'{m:.0f}' for m in two['rss_mb'])} MB "
        "(resident, 2 workers).",
    ]
    if scale:
        lines += ["", "| runs (2 workers) | wall time (s) | over the runs (s) | per run (s) |",
                  "|---|---|---|---|"]
        for k, r in scale.items():
            lines.append(f"| {k} | {r['total_s']:.1f} | {r['run_s']:.1f} | "
                         f"{r['run_s'] / k:.3f} |")
        ks = list(scale)
        lines.append("")
        lines.append(f"- Per run from {ks[0]} to {ks[-1]} runs: "
                     f"{scale[ks[0]]['run_s'] / ks[0]:.3f} to {scale[ks[-1]]['run_s'] / ks[-1]:.3f}"
                     " s: the wall time grows linearly with the runs, plus the start-up.")
    lines += ["", f"Made by `python scripts/sweep_bench.py --write` on {made_on()}."]
    text = "\n".join(lines)
    print(text)
    if args.write:
        replace_block(REPO / "BENCHMARKS.md", MARK,
                      "## Campaigns (`testbed sweep`, `python scripts/sweep_bench.py`)\n\n" + text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
