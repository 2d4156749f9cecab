"""Tune the classic baselines (mpc.baselines) by measurement on the built-in scenarios.

    python scripts/tune_baselines.py [--scenarios a,b] [--only pure-pursuit|stanley|speed]

Each gain set runs in lockstep with the others on every scenario (the `sav` plant, the tuned
parameters, the plant's compensation around every variant, as `testbed run` does); the table
gives each set's max |e_y| per scenario (cm) (for the speed loop's gains: the max speed error,
cm/s), how many scenarios it completed, and the mean over them (a lost run counts as 50).
The chosen gains are mpc.baselines' defaults; docs/baselines.md records the tables this script
printed and the rule that chose from them.
"""

from __future__ import annotations

import argparse
import itertools
import sys

from mpc.baselines import PurePursuit, SpeedGains, Stanley
from testbed.controllers import COMPENSATION, wrap
from testbed.experiment import Experiment, prepare
from testbed.references.scenarios import SCENARIOS
from testbed.runner import Runner, summarize

GRIDS = {
    "pure-pursuit": [dict(l0_m=l0, k_v_s=kv, l_min_m=0.05) for l0, kv in
                     itertools.product((0.05, 0.1, 0.15, 0.25), (0.0, 0.1, 0.2, 0.35))],
    "stanley": [dict(k_1ps=k, v_soft_mps=vs) for k, vs in
                itertools.product((4.0, 8.0, 16.0, 32.0), (0.1, 0.3))],
    "speed": [dict(speed=SpeedGains(kp, ki)) for kp, ki in
              itertools.product((0.8, 1.5, 3.0), (0.0, 0.3, 1.0))],
}
CLASSES = {"pure-pursuit": PurePursuit, "stanley": Stanley, "speed": PurePursuit}


def label(kw: dict) -> str:
    return ",".join(f"{k}={v.k_p:g}/{v.k_i:g}" if k == "speed" else f"{k}={v:g}"
                    for k, v in kw.items())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--only", choices=list(GRIDS), action="append")
    args = ap.parse_args()
    scenarios = args.scenarios.split(",")
    for what in args.only or list(GRIDS):
        grid, cls = GRIDS[what], CLASSES[what]
        table: dict[str, dict[str, tuple[str, float]]] = {label(kw): {} for kw in grid}
        for sc in scenarios:
            setup = prepare(Experiment(scenario=sc, controllers=("lpv",)))
            traj, params = setup.trajectory, setup.params
            ctrls = {}
            for kw in grid:
                c = cls(traj, params, **kw)
                c.name = label(kw)
                ctrls[c.name] = wrap(c, traj, params, COMPENSATION["sav"])
            runs = Runner(traj, ctrls, setup.plant_factory, setup.config).run()
            for n, r in runs.items():
                s = summarize(r)
                metric = s["speed_error_mps" if what == "speed" else "lateral_error_m"]["max"]
                table[n][sc] = (s["status"], metric or 0.0)
            print(f"{what}: {sc} done", file=sys.stderr, flush=True)
        quantity = "max |v - v_r| (cm/s)" if what == "speed" else "max |e_y| (cm)"
        print(f"\n{what}: {quantity} per scenario; mean over scenarios (lost = 50)")
        print(f"{'gains':34s} " + " ".join(f"{sc[:9]:>9s}" for sc in scenarios)
              + "  completed   mean")
        rows = []
        for n, per in table.items():
            vals = [50.0 if st != "completed" else 100 * e for st, e in per.values()]
            done = sum(st == "completed" for st, _ in per.values())
            rows.append((sum(vals) / len(vals), n, vals, done))
        for mean, n, vals, done in sorted(rows):
            print(f"{n:34s} " + " ".join(f"{v:9.2f}" for v in vals)
                  + f"  {done:5d}/{len(vals)}  {mean:6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
