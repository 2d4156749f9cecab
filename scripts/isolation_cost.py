"""What running a plug-in in a process of its own costs (``--isolate-plugins``, testbed.isolation).

    python scripts/isolation_cost.py [--runs N] [--plugin MODULE:CALLABLE] [--scenario NAME]

Runs the plug-in (default: the example package's feedback, inside the compensation, on the
`sav` plant) N times in the run's process and N times isolated, interleaved pair by pair so that
both see the same machine load. Per run it takes the runner's own step times (wall, and CPU:
this thread's plus, isolated, the child's for the call) and the time to build the controllers
(`prepare`: isolated, the child's start). The table gives the medians over the runs and their
ratios, and the per-step cost of the round trip (isolated minus in-process, median of the
pairs). The rows of both are checked to be the same run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def one_run(plugin: str, scenario: str, isolate: bool) -> dict:
    """One run's build time (s) and median step wall and CPU times (ms), and its rows."""
    from testbed.experiment import Experiment, prepare

    exp = Experiment(scenario=scenario, controllers=(plugin,), compensate_plugins=True)
    t0 = time.perf_counter()
    setup = prepare(exp, isolate_plugins=isolate)
    build_s = time.perf_counter() - t0
    run = setup.runner().run()[plugin]
    rows = [r[:12] for r in run.rows]  # the timing columns (solve, step, cpu) aside
    return {"build_s": build_s, "rows": rows,
            "step_ms": statistics.median(r.step_time_ms for r in run.rows),
            "cpu_ms": statistics.median(r.step_cpu_ms for r in run.rows)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5, help="runs of each kind (default 5)")
    ap.add_argument("--plugin", default="sav_plugin_example.controller:make",
                    help="the plug-in, module:callable (default: the example package's)")
    ap.add_argument("--scenario", default="lane-change", help="the reference (default lane-change)")
    args = ap.parse_args()
    sys.path.insert(0, str(REPO / "examples" / "controller_plugin"))
    kinds = {"in-process": False, "isolated": True}
    got: dict[str, list[dict]] = {k: [] for k in kinds}
    for i in range(args.runs):
        for k in (kinds if i % 2 == 0 else reversed(list(kinds))):  # alternate the order
            got[k].append(one_run(args.plugin, args.scenario, kinds[k]))
    same = all(a["rows"] == b["rows"] for a, b in zip(*got.values(), strict=True))
    print(f"{args.plugin} on {args.scenario}, {args.runs} runs of each kind, interleaved; "
          f"{len(got['isolated'][0]['rows'])} steps a run; rows identical: {same}")
    print(f"{'':12s} {'build (s)':>10s} {'step wall (ms)':>15s} {'step cpu (ms)':>14s}")
    med = {k: {m: statistics.median(r[m] for r in v) for m in ("build_s", "step_ms", "cpu_ms")}
           for k, v in got.items()}
    for k, m in med.items():
        print(f"{k:12s} {m['build_s']:10.3f} {m['step_ms']:15.4f} {m['cpu_ms']:14.4f}")
    a, b = med["isolated"], med["in-process"]
    print(f"{'ratio':12s} {a['build_s'] / b['build_s']:10.2f} {a['step_ms'] / b['step_ms']:15.2f} "
          f"{a['cpu_ms'] / b['cpu_ms']:14.2f}")
    extra = statistics.median(x["step_ms"] - y["step_ms"]
                              for x, y in zip(got["isolated"], got["in-process"], strict=True))
    print(f"round trip per step (isolated - in-process, median of the pairs): {extra:.4f} ms "
          f"wall, {extra / 100.0:.2%} of the 100 ms control period")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
