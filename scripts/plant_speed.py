"""Real-time factor of the MuJoCo plant per preset: simulated seconds per wall-clock second.

    python scripts/plant_speed.py [--runs N] [--seconds S]

Each run drives the plant for S simulated seconds at about 1 m/s with a sinusoidal steering
command (open loop, no controller). Presets are interleaved run by run so that all see the
same machine load; the table gives the median and the spread over the runs (wall time, and
the median CPU time per control period beside it), and the ratios of the medians. Besides the
presets: `sav (per step)` is the same plant taking its 50 physics steps one at a time through
MuJoCo's public API (mj_step1 and mj_step2 from Python, the same compiled kernels between
them) instead of the compiled period loop that calls MuJoCo by address, and `sav (oracle)`
the plant stepped by the tests' plain Python oracle (tests/oracles/plant.py).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from testbed.plant import PRESETS, Plant

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the tests' oracles
from tests.oracles.plant import OraclePlant


def one_run(plant: Plant, seconds: float) -> tuple[float, float]:
    """(real-time factor, CPU ms per control period)."""
    n = round(seconds / plant.control_period_s)
    t = np.arange(n) * plant.control_period_s
    w = 0.6 * np.cos(0.8 * t)
    plant.reset(v=1.0)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(n):
        plant.step(0.0, float(w[k]))
    return seconds / (time.perf_counter() - t0), (time.process_time() - c0) * 1e3 / n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    plants = {p: Plant(p) for p in PRESETS}
    plants["sav (per step)"] = Plant("sav")
    plants["sav (per step)"]._steps = None  # the public API, one physics step at a time
    plants["sav (oracle)"] = OraclePlant("sav")
    for p in plants.values():
        one_run(p, 1.0)  # warm-up
    rtf: dict[str, list[float]] = {p: [] for p in plants}
    cpu: dict[str, list[float]] = {p: [] for p in plants}
    for _ in range(args.runs):
        for name, p in plants.items():
            r, c = one_run(p, args.seconds)
            rtf[name].append(r)
            cpu[name].append(c)
    print(f"real-time factor over {args.runs} runs of {args.seconds:g} s simulated "
          f"(physics step {plants['sav'].dt * 1e3:g} ms, {plants['sav'].substeps} per 0.1 s)")
    print(f"{'plant':16s} {'median':>8s} {'min':>8s} {'max':>8s} {'CPU ms/period':>14s}")
    for name, vals in rtf.items():
        print(f"{name:16s} {statistics.median(vals):8.1f} {min(vals):8.1f} {max(vals):8.1f} "
              f"{statistics.median(cpu[name]):14.3f}")
    med = {k: statistics.median(v) for k, v in cpu.items()}
    print(f"CPU per period, medians: ideal / sav {med['ideal'] / med['sav']:.2f}; sav per "
          f"step / period loop {med['sav (per step)'] / med['sav']:.2f}; oracle / sav "
          f"{med['sav (oracle)'] / med['sav']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
