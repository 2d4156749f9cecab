"""The measurements behind docs/tuning.md: the delay scan and the weight scan on `paper`.

    python scripts/tuning_scan.py

Both scans run `lpv` and `nmpc` in lockstep on the `sav` plant, with the soft error box and the
exact (ZOH) discretisation.
- The delay scan varies the compensator's delay prediction, with the tuned weights.
- The weight scan varies q and r, with the 0.25 s delay prediction.

Each line prints the status, the RMS and max of e_y, the max of e_psi and the RMS of the
steering-rate command, as Markdown table rows.
"""

from __future__ import annotations

import numpy as np

from mpc.compensation import DelayUndersteerCompensator
from mpc.params import TUNED
from testbed.controllers import build_controllers
from testbed.plant import Plant
from testbed.runner import RunConfig, Runner, summarize
from testbed.scenarios import scenario

DELAYS = (0.15, 0.2, 0.25, 0.28, 0.32)
WEIGHTS = [((10, 10, 0.1, 1), (50, 1)), ((10, 10, 0.1, 1), (50, 1000)),
           ((1, 10, 0.1, 1), (50, 200)), ((0.2, 5, 0.1, 1), (50, 50)), (TUNED.q, TUNED.r)]


def run(params, delay: float) -> dict:
    traj = scenario("paper").trajectory()
    ctrls = {n: DelayUndersteerCompensator(c, traj, delay_s=delay)
             for n, c in build_controllers(["lpv", "nmpc"], traj, params).items()}
    runs = Runner(traj, ctrls, lambda: Plant("sav"),
                  RunConfig(duration_s=1.25 * traj.duration_s + 2.0)).run()
    out = {}
    for n, r in runs.items():
        s = summarize(r)
        w = np.array([row[11] for row in r.rows])
        out[n] = (s["status"], 100 * s["lateral_error_m"]["rms"], 100 * s["lateral_error_m"]["max"],
                  s["heading_error_rad"]["max"], float(np.sqrt(np.mean(w**2))))
    return out


def cell(out: dict, i: int, fmt: str) -> str:
    return " / ".join(format(out[n][i], fmt) for n in ("lpv", "nmpc"))


def main() -> int:
    print("| delay prediction (s) | status lpv / nmpc | e_y RMS (cm) | e_y max (cm) | "
          "e_psi max (rad) |\n|---|---|---|---|---|")
    for d in DELAYS:
        o = run(TUNED, d)
        print(f"| {d} | {cell(o, 0, 's')} | {cell(o, 1, '.2f')} | {cell(o, 2, '.1f')} | "
              f"{cell(o, 3, '.2f')} |", flush=True)
    print("\n| q (e_y, e_psi, v, delta) | r (a, w) | e_y RMS (cm) | e_y max (cm) | "
          "e_psi max (rad) | |w| RMS (rad/s) |\n|---|---|---|---|---|---|")
    for q, r in WEIGHTS:
        o = run(TUNED.with_(q=tuple(map(float, q)), r=tuple(map(float, r))), 0.25)
        qs, rs = ", ".join(f"{x:g}" for x in q), ", ".join(f"{x:g}" for x in r)
        print(f"| {qs} | {rs} | {cell(o, 1, '.2f')} | {cell(o, 2, '.1f')} | {cell(o, 3, '.2f')} "
              f"| {cell(o, 4, '.2f')} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
