"""Write BENCHMARKS.md: tracking and timing of every controller on every built-in scenario.

    python scripts/benchmarks_report.py [--repeats N]           (print the report)
    python scripts/benchmarks_report.py --write                 (and rewrite BENCHMARKS.md)
    python scripts/benchmarks_report.py --out FILE              (or write it to FILE)

For each scenario, on the `sav` plant with the testbed's defaults, it makes:
- one `testbed run` with every controller in lockstep (tracking, status, solve and step times);
- one `testbed bench` (every controller on the states `lpv` met, warm-up excluded, repeated).

Everything is measured in this one invocation, on this machine, whose CPU and package versions
head the report.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BLOCK_START = "<!-- begin: scripts/"

PAPER = ("The paper (MATLAB/Simulink, MOSEK, its own machine): mean optimisation time 4 ms for the"
         " LPV MPC, 28 ms for the CasADi NMPC and 109 ms for MATLAB's NMPC; |e_psi| below 0.1 rad;"
         " the LPV MPC's max lateral error slightly above the NMPC's.")


def fmt(x, scale=1.0, d=3):
    return "-" if x is None else f"{x * scale:.{d}g}"


def main() -> int:
    import json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2, help="bench passes per controller")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--write", action="store_true",
                       help="rewrite BENCHMARKS.md (keeping the blocks other scripts own)")
    where.add_argument("--out", type=Path, metavar="FILE", help="write the report to FILE")
    args = ap.parse_args()
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        from testbed.output.provenance import require_pinned

        require_pinned("scripts/benchmarks_report.py --write")
    from testbed.cli.bench import DEFAULT_CONTROLLERS, bench
    from testbed.cli.commands import main as cli
    from testbed.output.atomic import write_text
    from testbed.output.docblocks import blocks
    from testbed.output.provenance import environment, made_on
    from testbed.references.scenarios import SCENARIOS, scenario
    from testbed.runner import default_duration_s

    env = environment()
    lines = ["# Benchmarks", "",
             "Made by `python scripts/benchmarks_report.py --write` in one run on "
             f"{made_on(env)}.",
             "All runs: `sav` plant, tuned parameters (horizon N = 10), the plant's delay and "
             "understeer compensation around every controller (docs/tuning.md). Times in ms, "
             "measured in-process: solve and step in wall time (`time.perf_counter`), cpu in "
             "the thread's CPU time around the same step (`time.thread_time`), with the "
             "numerical libraries on one thread; each scenario states the machine's load "
             "average (1 min) where its run and its bench started and ended. Compare ratios, "
             "and CPU ratios across loads, not absolute figures.", "",
             PAPER, ""]
    names = ",".join(DEFAULT_CONTROLLERS)
    with tempfile.TemporaryDirectory() as tmp:
        for sc in SCENARIOS:
            out = Path(tmp) / sc
            with contextlib.redirect_stdout(sys.stderr):
                cli(["run", "--scenario", sc, "--controllers", names, "--out", str(out),
                     "--no-replay", "--no-plots"])
            s = json.loads((out / "summary.json").read_text())
            t = scenario(sc).trajectory()
            rd = s["reference_demand"]
            lines += [f"## {sc}", "", f"{SCENARIOS[sc].description}; {t.total_length_m:.1f} m, "
                      f"{t.duration_s:.1f} s. Command: `testbed run --scenario {sc} "
                      f"--controllers {names}`. The reference itself demands Δa "
                      f"{fmt(rd['a_change_rms_max_mps2'])} m/s² and Δw_δ "
                      f"{fmt(rd['w_change_rms_max_radps'])} rad/s kinematically, "
                      f"{fmt(rd['w_identified_change_rms_max_radps'])} rad/s on the identified "
                      f"car (2 s windowed RMS of the per-period change, testbed.smoothness).", "",
                      "| controller | status | e_y rms / max (cm) | e_psi rms / max (rad) | "
                      "speed err rms / max (m/s) | solve median / p95 / max (wall) | step "
                      "median / p95 / max (wall) | step cpu median / p95 | solver failures | "
                      "Δa, Δw_δ (2 s RMS) |",
                      "|---|---|---|---|---|---|---|---|---|---|"]
            for n, c in s["controllers"].items():
                ey, ep, ev = c["lateral_error_m"], c["heading_error_rad"], c["speed_error_mps"]
                so, st = c["solve_time_ms"], c["step_time_ms"]
                sm = c["command_smoothness"]
                lines.append(
                    f"| `{n}` | {c['status']} | {fmt(ey['rms'], 100)} / {fmt(ey['max'], 100)} | "
                    f"{fmt(ep['rms'])} / {fmt(ep['max'])} | {fmt(ev['rms'])} / {fmt(ev['max'])} "
                    f"| {fmt(so['median'])} / {fmt(so['p95'])} / {fmt(so['max'])} | "
                    f"{fmt(st['median'])} / {fmt(st['p95'])} / {fmt(st['max'])} | "
                    f"{fmt(c['step_cpu_ms']['median'])} / {fmt(c['step_cpu_ms']['p95'])} | "
                    f"{c['solver_failures']} | {fmt(sm['a_change_rms_max_mps2'])}, "
                    f"{fmt(sm['w_change_rms_max_radps'])} |")
            res, n_states = bench(sc, list(DEFAULT_CONTROLLERS), "sav", args.repeats,
                                  default_duration_s(t))
            bl = res.pop("load")
            fs = min(v["solve_time_ms"]["median"] for v in res.values())
            ft = min(v["step_time_ms"]["median"] for v in res.values())
            fc = min(v["step_cpu_ms"]["median"] for v in res.values())
            rl = s["load"]
            lines += ["", f"Load average (1 min) on {rl['cpus']} CPUs: the run "
                      f"{rl['start'][0]:.2f} to {rl['end'][0]:.2f}, the bench "
                      f"{bl['before'][0]:.2f} to {bl['after'][0]:.2f}.", "",
                      f"`testbed bench --scenario {sc}`: {n_states} states x {args.repeats} "
                      "passes, controllers interleaved in blocks of 50 states, first 10 steps of "
                      "each pass excluded.", "",
                      "| controller | solve median (wall) | p95 | max | x fastest | step median "
                      "(wall) | p95 | max | x fastest | step cpu median | p95 | x fastest | "
                      "failures |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
            for n, v in res.items():
                so, st, cp = v["solve_time_ms"], v["step_time_ms"], v["step_cpu_ms"]
                lines.append(f"| `{n}` | {fmt(so['median'])} | {fmt(so['p95'])} | "
                             f"{fmt(so['max'])} | {so['median'] / fs:.1f} | {fmt(st['median'])} "
                             f"| {fmt(st['p95'])} | {fmt(st['max'])} | {st['median'] / ft:.1f} | "
                             f"{fmt(cp['median'])} | {fmt(cp['p95'])} | {cp['median'] / fc:.1f} "
                             f"| {v['failures']} |")
            lines.append("")
            print(f"{sc} done", file=sys.stderr, flush=True)
    target = REPO / "BENCHMARKS.md" if args.write else args.out
    if target is None:
        print("\n".join(lines))
        return 0
    # Everything from the first section another script owns (between "<!-- begin: scripts/X
    # -->" and its end mark) on is kept as it is, with the prose between those sections: this
    # script measures neither. (It used to keep the sections alone, and dropped that prose.)
    old = target.read_text() if target.exists() else ""
    first = old.find(BLOCK_START)
    kept = old[first:] if first >= 0 else "\n\n".join(blocks(old)) + "\n"
    write_text(target, "\n".join(lines) + "\n" + kept)
    print(f"wrote {target}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
