"""The LPV MPC's step against its horizon N, in one process: CPU time and wall time.

    python scripts/horizon_speed.py [--horizons 10,20,40,80] [--repeats 2] [--duration 40]
    python scripts/horizon_speed.py --horizons 5,10,20,40,80 --repeats 3 --write   (BENCHMARKS.md)

Records the states the tuned LPV MPC meets on `paper` (sav plant, as `testbed bench`), then
replays them through one LPV MPC per horizon (the tuned set with ``horizon = N``; the terminal
certificate does not depend on N), interleaved in blocks of states so that every horizon sees
the same machine load (testbed.cli.bench.time_on_states). Each runs as `testbed run` runs
it, inside the plant's delay and understeer compensation. Prints per N the medians of the
whole step's CPU time, of the MPC's own step inside the compensator (wall: projection,
horizon, QP build, DAQP, plan), of DAQP's solve (wall) and the rest of the MPC's step (the
difference of those two medians), with each one's ratio to the previous N, and whether DAQP
still left the rarely active rows out at the end (mpc.qp.backends, ``lazy_rows``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OWNER = "scripts/horizon_speed.py"


def main() -> int:
    from mpc.params import TUNED
    from testbed.cli.bench import WARMUP, record_states, time_on_states
    from testbed.controllers import build_controllers
    from testbed.output.provenance import made_on, require_pinned
    from testbed.references.scenarios import scenario

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", default="10,20,40,80", help="comma separated N")
    ap.add_argument("--repeats", type=int, default=2, help="passes over the states")
    ap.add_argument("--duration", type=float, default=40.0, help="seconds of `paper` (40)")
    ap.add_argument("--write", action="store_true", help="write the table into BENCHMARKS.md")
    args = ap.parse_args()
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        require_pinned("scripts/horizon_speed.py --write")
    ns = [int(x) for x in args.horizons.split(",")]
    traj = scenario("paper").trajectory()
    states = record_states("paper", "sav", args.duration)

    built: dict[int, object] = {}

    def maker(n: int):
        def make():
            built[n] = build_controllers(["lpv"], traj, TUNED.with_(horizon=n),
                                         plant="sav")["lpv"]
            return built[n]
        return make

    out = time_on_states({f"N={n}": maker(n) for n in ns}, states, args.repeats, TUNED.ts)
    write = " --write" if args.write else ""
    lines = [f"Made by `python scripts/horizon_speed.py --horizons {args.horizons} --repeats "
             f"{args.repeats} --duration {args.duration:g}{write}` on {made_on()}: "
             f"{len(states)} states of `paper` x {args.repeats} passes, horizons interleaved "
             "in blocks; medians, ms; in brackets the ratio to the previous N.", "",
             "| N | step CPU | MPC step (wall) | DAQP solve (wall) | rest of the MPC step "
             "(wall) | rows left out at the end |",
             "|---|---|---|---|---|---|"]
    prev, failed = None, []
    for n in ns:
        v = out[f"N={n}"]
        cpu = v["step_cpu_ms"]["median"]
        wall = v["inner_step_ms"]["median"]
        solve = v["solve_time_ms"]["median"]
        rest = wall - solve  # the medians' difference
        cur = (cpu, wall, solve, rest)
        cells = [f"{x:.3f}" + ("" if prev is None else f" ({x / p:.2f}x)")
                 for x, p in zip(cur, prev or cur, strict=True)]
        lazy = "yes" if built[n].inner._qp.lazy_rows else "no: every row"
        lines.append(f"| {n} | " + " | ".join(cells) + f" | {lazy} |")
        if v["failures"]:
            failed.append(f"{v['failures']} at N = {n}")
        prev = cur
    steps = args.repeats * (len(states) - WARMUP)
    lines += ["", "Unusable solves (a fallback applied), of the " + f"{steps} timed steps per N: "
              + ("; ".join(failed) if failed else "none") + "."]
    body = "\n".join(lines)
    print(body)
    if args.write:
        from testbed.output.docblocks import replace_block

        replace_block(REPO / "BENCHMARKS.md", OWNER, body)
        print(f"wrote the block into {REPO / 'BENCHMARKS.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
