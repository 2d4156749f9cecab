"""Real-time factor of the MuJoCo plant per preset: simulated seconds per wall-clock second.

    python scripts/plant_speed.py [--runs N] [--seconds S]

Each run drives the plant for S simulated seconds at about 1 m/s with a sinusoidal steering
command (open loop, no controller). Presets are interleaved run by run so that all see the
same machine load; the table gives the median and the spread over the runs, and the ratio of
the medians. `sav (Python)` is the same plant with the readable Python tyres and low level
(``Plant(compiled=False)``) instead of the compiled kernels, side by side.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from testbed.plant import PRESETS, Plant


def one_run(plant: Plant, seconds: float) -> float:
    n = round(seconds / plant.control_period_s)
    t = np.arange(n) * plant.control_period_s
    w = 0.6 * np.cos(0.8 * t)
    plant.reset(v=1.0)
    t0 = time.perf_counter()
    for k in range(n):
        plant.step(0.0, float(w[k]))
    return seconds / (time.perf_counter() - t0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    plants = {p: Plant(p) for p in PRESETS}
    plants["sav (Python)"] = Plant("sav", compiled=False)
    for p in plants.values():
        one_run(p, 1.0)  # warm-up
    rtf: dict[str, list[float]] = {p: [] for p in plants}
    for _ in range(args.runs):
        for name, p in plants.items():
            rtf[name].append(one_run(p, args.seconds))
    print(f"real-time factor over {args.runs} runs of {args.seconds:g} s simulated "
          f"(physics step {plants['sav'].dt * 1e3:g} ms, {plants['sav'].substeps} per 0.1 s)")
    print(f"{'preset':14s} {'median':>8s} {'min':>8s} {'max':>8s}")
    for name, vals in rtf.items():
        print(f"{name:14s} {statistics.median(vals):8.1f} {min(vals):8.1f} {max(vals):8.1f}")
    med = {k: statistics.median(v) for k, v in rtf.items()}
    print(f"ideal / sav median ratio: {med['ideal'] / med['sav']:.2f}; compiled / Python sav: "
          f"{med['sav'] / med['sav (Python)']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
