"""The speed goals (issue 18) measured side by side: this checkout, and optionally another.

    python scripts/speed_report.py [--baseline DIR] [--runs N]          (print the table)
    python scripts/speed_report.py --baseline DIR --write                (and BENCHMARKS.md)

DIR is a checkout of another commit (``git worktree add DIR 256fe71``): its code runs on
``PYTHONPATH``, in the same virtual environment, and every measurement alternates between the
two, run by run, so that both see the same machine. Each measurement is a fresh process:

- the LPV MPC's own step (inside the delay compensator) and the wrapped step, medians over a
  60 s `paper` run on the `sav` plant (tuned parameters);
- ``testbed bench --scenario paper --controllers lpv,nmpc,nmpc-rti``: the step medians, their
  ratio, and the first step after a build;
- the `sav` plant's real-time factor (open loop, as ``scripts/plant_speed.py``);
- the wall time of ``testbed run --scenario paper --controllers lpv --duration 60`` with
  ``--no-plots --no-replay`` and with its figures and replay, and of ``testbed --help``, start-up
  included.

Medians over ``--runs`` runs (the bench: over its passes); the ratios are of medians measured in
this one invocation. Times depend on this noisy 2-core machine: compare the columns, not other
runs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from testbed.output.provenance import made_on, require_pinned

REPO = Path(__file__).resolve().parents[1]
OWNER = "scripts/speed_report.py"

STEP_PROBE = """
import json, statistics, time
from testbed.experiment import Experiment, prepare
setup = prepare(Experiment(scenario="paper", controllers=("lpv",), duration_s=60.0))
ctrl = setup.controllers["lpv"]
acc = {"inner": [], "wrapped": [], "inner_cpu": [], "wrapped_cpu": []}
for obj, key in ((ctrl.inner, "inner"), (ctrl, "wrapped")):
    def timed(*a, _f=obj.step, _k=key, **k):
        t0, c0 = time.perf_counter(), time.thread_time()
        r = _f(*a, **k)
        acc[_k + "_cpu"].append(time.thread_time() - c0)
        acc[_k].append(time.perf_counter() - t0)
        return r
    obj.step = timed
setup.runner().run()
print(json.dumps({k: 1e3 * statistics.median(v) for k, v in acc.items()}))
"""

PLANT_PROBE = """
import json, statistics, time
import numpy as np
from testbed.plant import Plant
p = Plant("sav")
# 1000 periods (100 s simulated) timed in blocks of 50, the median block's real-time factor:
# one 200-period timing swung from 106 to 291 between runs of the same code on this machine.
n, block = 1000, 50
w = 0.6 * np.cos(0.08 * np.arange(n))
p.reset(v=1.0)
for k in range(10):
    p.step(0.0, float(w[k]))
p.reset(v=1.0)
times = []
for b in range(n // block):
    t0 = time.perf_counter()
    for k in range(b * block, (b + 1) * block):
        p.step(0.0, float(w[k]))
    times.append(time.perf_counter() - t0)
print(json.dumps({"rtf": block * p.control_period_s / statistics.median(times)}))
"""


# The console script of either tree: testbed/cli/entry.py since the wings, testbed/entry.py
# before them (both set MUJOCO_GL, so both start alike).
LAUNCH = """
import sys
try:
    from testbed.cli.entry import main
except ImportError:
    from testbed.entry import main
sys.exit(main())
"""


def _env(tree: Path, cache: Path) -> dict:
    return dict(os.environ, PYTHONPATH=str(tree), LPV_TESTBED_CACHE=str(cache))


def _python(tree: Path, cache: Path, code: str, cwd: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", code], env=_env(tree, cache), cwd=cwd,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _wall(tree: Path, cache: Path, args: list[str], cwd: Path) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", LAUNCH, *args], env=_env(tree, cache),
                   cwd=cwd, capture_output=True, check=True)
    return time.perf_counter() - t0


def _bench(tree: Path, cache: Path, cwd: Path, repeats: int) -> dict:
    path = cwd / "bench.json"
    path.unlink(missing_ok=True)
    subprocess.run([sys.executable, "-c", LAUNCH, "bench", "--scenario", "paper",
                    "--controllers", "lpv,nmpc,nmpc-rti", "--repeats", str(repeats), "--json",
                    str(path)], env=_env(tree, cache), cwd=cwd, capture_output=True, check=True)
    c = json.loads(path.read_text())["controllers"]

    def med(name: str, key: str) -> float | None:  # an older checkout may lack the field
        return (c[name].get(key) or {}).get("median")

    return {"lpv_step": med("lpv", "step_time_ms"), "nmpc_step": med("nmpc", "step_time_ms"),
            "lpv_cpu": med("lpv", "step_cpu_ms"), "nmpc_cpu": med("nmpc", "step_cpu_ms"),
            "rti_step": med("nmpc-rti", "step_time_ms"),
            "lpv_first": med("lpv", "first_step_ms"),
            "lpv_inner": med("lpv", "inner_step_ms"), "nmpc_inner": med("nmpc", "inner_step_ms")}


def measure(trees: dict[str, Path], runs: int, repeats: int) -> dict[str, dict[str, list]]:
    """Every measurement for every tree, alternating tree by tree within each run."""
    res: dict[str, dict[str, list]] = {n: {} for n in trees}
    with tempfile.TemporaryDirectory() as tmp:
        cwd = Path(tmp)
        caches = {n: cwd / f"cache-{i}" for i, n in enumerate(trees)}
        for name, tree in trees.items():  # compile and certify once, outside the timings
            _wall(tree, caches[name], ["run", "--scenario", "paper", "--controllers", "lpv",
                                       "--duration", "2", "--no-plots", "--no-replay",
                                       "--out", str(cwd / f"warm-{name}")], cwd)
        for r in range(runs):
            for name, tree in trees.items():
                d = res[name]
                cache = caches[name]

                def put(key: str, value, d=d) -> None:
                    d.setdefault(key, []).append(value)

                for k, v in _python(tree, cache, STEP_PROBE, cwd).items():
                    put(k, v)
                put("rtf", _python(tree, cache, PLANT_PROBE, cwd)["rtf"])
                put("run_bare", _wall(tree, cache, [
                    "run", "--scenario", "paper", "--controllers", "lpv", "--duration", "60",
                    "--no-plots", "--no-replay", "--out", str(cwd / f"b-{name}-{r}")], cwd))
                put("run_full", _wall(tree, cache, [
                    "run", "--scenario", "paper", "--controllers", "lpv", "--duration", "60",
                    "--out", str(cwd / f"f-{name}-{r}")], cwd))
                put("help", _wall(tree, cache, ["--help"], cwd))
                print(f"run {r + 1}/{runs}: {name} done", file=sys.stderr, flush=True)
        for name, tree in trees.items():
            for k, v in _bench(tree, caches[name], cwd, repeats).items():
                res[name][k] = [v]
    return res


GOALS = [  # key, what, unit, goal, True when lower is better
    ("inner", "LPV MPC's own step, median on `paper` (sav, inside the compensator), wall",
     "ms", 0.08),
    ("inner_cpu", "the same, CPU", "ms", 0.08),
    ("wrapped", "LPV MPC's whole wrapped step, median, wall", "ms", 0.15),
    ("wrapped_cpu", "the same, CPU", "ms", 0.15),
    ("ratio_cpu", "`testbed bench`: NMPC / LPV MPC step median, CPU", "x", 20.0),
    ("ratio", "the same, wall", "x", 20.0),
    ("inner_ratio", "`testbed bench`: NMPC / LPV MPC inner step median, wall", "x", 40.0),
    ("lpv_first", "`testbed bench`: LPV MPC's first step after a build, wall", "ms", None),
    ("rtf", "`sav` plant real-time factor (open loop)", "x", 150.0),
    ("run_bare", "60 s LPV-only `testbed run --no-plots --no-replay`, wall", "s", 1.5),
    ("run_full", "the same with its figures and replay, wall", "s", 3.0),
    ("help", "`testbed --help`, wall", "s", 0.3),
]
HIGHER_IS_BETTER = {"ratio", "ratio_cpu", "inner_ratio", "rtf"}


def summary(d: dict[str, list]) -> dict[str, float | None]:
    med = {k: statistics.median(v) for k, v in d.items() if v and v[0] is not None}
    med["ratio"] = med["nmpc_step"] / med["lpv_step"]
    med["ratio_cpu"] = (med["nmpc_cpu"] / med["lpv_cpu"]  # an older checkout may lack them
                        if "nmpc_cpu" in med and "lpv_cpu" in med else None)
    med["inner_ratio"] = (med["nmpc_inner"] / med["lpv_inner"]
                          if "nmpc_inner" in med and "lpv_inner" in med else None)
    return med


def table(meds: dict[str, dict]) -> str:
    names = list(meds)
    head = "| quantity | goal | " + " | ".join(f"`{n}`" for n in names) + " | goal met |"
    lines = [head, "|" + "---|" * (len(names) + 3)]
    last = names[-1]
    for key, what, unit, goal in GOALS:
        vals = [meds[n].get(key) for n in names]
        cells = ["-" if v is None else f"{v:.3g} {unit}" for v in vals]
        better = ">=" if key in HIGHER_IS_BETTER else "<="
        g = "-" if goal is None else f"{better} {goal:g} {unit}"
        v = meds[last].get(key)
        met = "-" if goal is None or v is None else (
            "yes" if (v >= goal if key in HIGHER_IS_BETTER else v <= goal) else "no")
        lines.append(f"| {what} | {g} | " + " | ".join(cells) + f" | {met} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=Path, metavar="DIR",
                    help="a checkout of another commit, measured beside this one")
    ap.add_argument("--runs", type=int, default=3, help="runs of each measurement (3)")
    ap.add_argument("--repeats", type=int, default=3, help="testbed bench passes (3)")
    ap.add_argument("--write", action="store_true", help="write the block into BENCHMARKS.md")
    args = ap.parse_args(argv)
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        require_pinned("scripts/speed_report.py --write")
    if args.baseline is not None and not any(
            (args.baseline / "testbed" / f).is_file() for f in ("entry.py", "cli/entry.py")):
        print(f"speed_report: --baseline {args.baseline}: not a checkout of this project",
              file=sys.stderr)
        return 2
    trees = {}
    if args.baseline is not None:
        trees[_commit(args.baseline)] = args.baseline.resolve()
    trees[_commit(REPO) + " (this checkout)"] = REPO
    from testbed.output.provenance import machine_load

    load = machine_load()
    raw = measure(trees, args.runs, args.repeats)
    load = machine_load(load)
    meds = {n: summary(d) for n, d in raw.items()}
    body = "\n".join([
        f"Made by `python scripts/speed_report.py --baseline DIR --write` on "
        f"{made_on(load=False)}, at a load average (1 min) of {load['start'][0]:.2f} at the "
        f"start and {load['end'][0]:.2f} at the end on {load['cpus']} CPUs: each quantity "
        f"measured in "
        f"fresh processes, alternating between the checkouts, medians over {args.runs} runs "
        f"(`testbed bench`: {args.repeats} passes); wall is time.perf_counter, CPU the thread's "
        f"time.thread_time around the same calls.",
        "", table(meds)])
    print(body)
    if args.write:
        from testbed.output.docblocks import replace_block

        replace_block(REPO / "BENCHMARKS.md", OWNER, body)
    return 0


def _commit(tree: Path) -> str:
    out = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"],
                         capture_output=True, text=True)
    return out.stdout.strip() or tree.name


if __name__ == "__main__":
    raise SystemExit(main())
