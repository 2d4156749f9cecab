"""Solve and step times of every controller and LPV backend, on the states of one closed loop.

    python scripts/bench_controllers.py [--scenario NAME] [--repeats N] [--json FILE]
                                        [--compare-blas-threads]

1. Runs the scenario once in closed loop, with the default LPV MPC on the kinematic model of
   eq. (2) (RK4) as the plant, and records the measured states.
2. Replays those states, in order, through every backend variant. Each variant keeps its own
   warm start, as it would in a loop.
3. Repeats this N times; the first 10 steps of each pass are warm-up and are left out.
4. Prints the median, p95 and max of the solve time (the optimisation alone) and of the step
   time (state in, command out), and each median's ratio to the LPV MPC's (``lpv``). All
   controllers are timed in the same run on the same machine. The NMPCs use IPOPT's own wall
   time as their solve time.
"""

from __future__ import annotations

import argparse
import platform
import sys

import numpy as np

from mpc.controller import State
from mpc.lpv.controller import LPVMPC
from mpc.models import kinematic_rk4
from mpc.params import TABLE1
from testbed.cli.bench import DEFAULT_CONTROLLERS, WARMUP, time_on_states
from testbed.controllers import build_controllers
from testbed.output.atomic import write_json
from testbed.references.scenarios import scenario
from testbed.terminal_cache import load_certificate


def record_states(traj, ing) -> list[State]:
    mpc = LPVMPC(traj, TABLE1, ing)
    r = traj.sample(0.0)
    x = np.array([float(r.x_m), float(r.y_m), float(r.psi_rad), float(r.v_mps), 0.0])
    states = []
    for k in range(int(traj.duration_s / TABLE1.ts)):
        st = State(*x)
        states.append(st)
        cmd, _ = mpc.step(k * TABLE1.ts, st)
        x = kinematic_rk4(x, [cmd.a_mps2, cmd.w_delta_radps], TABLE1.wheelbase_m, TABLE1.ts)
    return states


def compare_blas_threads(traj, ing, states, repeats: int) -> None:
    """The default LPV MPC's step time with BLAS at its default threads and at one, interleaved."""
    from threadpoolctl import threadpool_info, threadpool_limits

    threads = sorted({i["num_threads"] for i in threadpool_info()})
    res: dict[str, list[float]] = {"default": [], "one thread": []}
    for _ in range(repeats):
        for label in res:
            with threadpool_limits(1 if label == "one thread" else None):
                mpc = LPVMPC(traj, TABLE1, ing)
                for k, st in enumerate(states):
                    _, r = mpc.step(k * TABLE1.ts, st)
                    if k >= WARMUP:
                        res[label].append(r.step_time_ms)
    d, o = np.median(res["default"]), np.median(res["one thread"])
    print(f"BLAS threads (default {threads}): step median {d:.4f} ms vs one thread {o:.4f} ms, "
          f"ratio {d / o:.3f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    ap.add_argument("--compare-blas-threads", action="store_true",
                    help="also time the default variant with BLAS limited to one thread")
    args = ap.parse_args()
    from testbed.output.provenance import machine_load

    load = machine_load()
    traj = scenario(args.scenario).trajectory()
    ing, _ = load_certificate(TABLE1)
    states = record_states(traj, ing)
    if args.compare_blas_threads:
        compare_blas_threads(traj, ing, states, args.repeats)
    # Table 1 on eq. 2: every controller as the command line builds it, without compensation.
    out = time_on_states(
        {n: (lambda n=n: build_controllers([n], traj, TABLE1)[n]) for n in DEFAULT_CONTROLLERS},
        states, args.repeats, TABLE1.ts)
    base = out["lpv"]["step_time_ms"]["median"]
    base_solve = out["lpv"]["solve_time_ms"]["median"]
    base_cpu = out["lpv"]["step_cpu_ms"]["median"]
    load = machine_load(load)
    print(f"{args.scenario}: {len(states)} states x {args.repeats} passes, warm-up {WARMUP} "
          f"steps per pass excluded; times in ms ({platform.processor() or platform.machine()}); "
          f"solve and step wall time, cpu the step's thread CPU time; load average (1 min) "
          f"{load['start'][0]:.2f} to {load['end'][0]:.2f} on {load['cpus']} CPUs")
    print(f"{'controller':20s} {'solve med':>9s} {'p95':>7s} {'max':>7s} {'x lpv':>7s} "
          f"{'step med':>9s} {'p95':>7s} {'max':>7s} {'x lpv':>7s} {'cpu med':>8s} "
          f"{'x lpv':>7s} {'fails':>5s}")
    for name, v in out.items():
        s, t, c = v["solve_time_ms"], v["step_time_ms"], v["step_cpu_ms"]
        print(f"{name:20s} {s['median']:9.4f} {s['p95']:7.4f} {s['max']:7.3f} "
              f"{s['median'] / base_solve:7.1f} {t['median']:9.4f} {t['p95']:7.4f} "
              f"{t['max']:7.3f} {t['median'] / base:7.1f} {c['median']:8.4f} "
              f"{c['median'] / base_cpu:7.1f} {v['failures']:5d}")
    if args.json:
        write_json(args.json, {"scenario": args.scenario, "states": len(states),
                               "repeats": args.repeats, "controllers": out,
                               "environment": {"python": sys.version.split()[0],
                                               "machine": platform.machine()}})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
