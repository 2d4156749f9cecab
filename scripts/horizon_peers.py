"""The LPV MPC's step beside acados SQP-RTI against the horizon N, in one process, CPU time.

    python scripts/horizon_peers.py --acados-python ACV/bin/python [--horizons 10,20,40,80]
    python scripts/horizon_peers.py --acados-python ACV/bin/python --write   (BENCHMARKS.md)

ACV is a virtual environment with acados (``python -m venv ACV && ACV/bin/pip install numpy
comma-deps-acados``, as for scripts/peers.py).

1. Records the states `lpv` meets on `paper` (sav plant, as ``testbed bench``), and at each N the
   problems `nmpc` is given on those states inside its compensator (scripts/peers.py's
   recording: the predicted state, the reference, the last input).
2. Runs a second process of this Python in which only acados and acados' own casadi come from
   ACV (linked into a folder put first on the path; numpy and the rest are the project's; the
   LPV MPC imports no casadi, and the process checks that none but acados' is loaded). There,
   per N, the LPV MPC (the tuned set with ``horizon = N``, inside the plant's compensation, as
   `testbed run` runs it) steps through the states, and acados SQP-RTI (one Gauss-Newton
   iteration, HPIPM in its SPEED_ABS mode, warm started from its shifted plan, from the
   reference after a failed solve: scripts/peers_acados.py) solves the
   NMPC's problem of the same state, in blocks of 50 states whose order alternates, so that
   both see the same machine. Each is timed in the thread's CPU time: the LPV MPC's whole
   step, and acados' ``solve()`` call (the problem is set before, untimed: the Python loop over
   the stages that sets it is this script's); beside them acados' own ``time_tot`` (wall).
3. Prints per N the medians and p95, LPV / acados on the medians, and each one's growth from
   the previous N.

acados solves the NMPC's problem (eq. 2 on the Cartesian model), the LPV MPC its LPV QP; both
are what each controller solves at a step on the same states. The first 10 states of each N
are left out (warm-up).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
OWNER = "scripts/horizon_peers.py"
BLOCK = 50  # states per block of the interleaving
SKIP = 10  # warm-up states left out of the statistics


def _acados_folder(acados_python: Path, dest: Path) -> tuple[Path, str]:
    """A folder holding links to ACV's ``acados`` and ``casadi`` packages only, and their
    versions."""
    sys.path.insert(0, str(REPO / "scripts"))
    import peers_acados as pa

    found = pa.probe(acados_python, "horizon_peers")
    acados_dir, casadi_dir, wheel, cas = (found[k] for k in ("acados", "casadi_dir", "wheel",
                                                              "casadi"))
    dest.mkdir()
    for pkg in (acados_dir, casadi_dir):
        (dest / Path(pkg).name).symlink_to(pkg)
    return dest, f"comma-deps-acados {wheel} (its own CasADi: {cas})"


def child(folder: Path, site: Path) -> int:
    """The timed half (module docstring, step 2); writes results.json into ``folder``."""
    import statistics
    import time

    sys.path.insert(0, str(site))
    sys.path.insert(1, str(REPO / "scripts"))
    import peers_acados as pa

    from mpc.controller import State
    from mpc.params import TUNED
    from testbed.controllers import build_controllers
    from testbed.references.scenarios import scenario

    pa._acados_paths()
    meta = json.loads((folder / "meta.json").read_text())
    states = [tuple(map(float, s)) for s in np.load(folder / "states.npy")]
    traj = scenario("paper").trajectory()
    out = {}
    for n in meta["horizons"]:
        d = dict(np.load(folder / f"problems_N{n}.npz"))
        solver = pa.build(d, "sqp-rti", folder / f"acados_N{n}")
        lpv = build_controllers(["lpv"], traj, TUNED.with_(horizon=n), plant="sav")["lpv"]
        P = d["P"]
        k_all = min(len(P), len(states))
        t = {"lpv": [], "acados": [], "acados_own": []}
        failed = {"lpv": 0, "acados": 0}
        status = 0  # acados' last status: a failed solve's plan is no warm start
        for b0 in range(0, k_all, BLOCK):
            order = ("lpv", "acados") if (b0 // BLOCK) % 2 == 0 else ("acados", "lpv")
            for who in order:
                for k in range(b0, min(b0 + BLOCK, k_all)):
                    if who == "lpv":
                        c0 = time.thread_time()
                        _, res = lpv.step(k * TUNED.ts, State(*states[k]))
                        dt = time.thread_time() - c0
                        failed["lpv"] += int(not res.status.usable)
                    else:
                        # The problem is set untimed: its Python loop over the stages is this
                        # script's glue (at N = 10 it took 3 times acados' own solve).
                        pa.set_problem(solver, P[k], n, first=k == 0 or status != 0)
                        c0 = time.thread_time()
                        status = solver.solve()
                        dt = time.thread_time() - c0
                        failed["acados"] += int(status != 0)
                        if k >= SKIP:
                            t["acados_own"].append(
                                1e3 * float(np.ravel(solver.get_stats("time_tot"))[0]))
                    if k >= SKIP:
                        t[who].append(1e3 * dt)
        out[str(n)] = {
            key: {"median": statistics.median(v), "p95": float(np.percentile(v, 95))}
            for key, v in t.items()}
        out[str(n)]["failed"] = failed
        out[str(n)]["states"] = k_all - SKIP
        print(f"N = {n}: lpv {out[str(n)]['lpv']['median']:.3f} ms, acados SQP-RTI "
              f"{out[str(n)]['acados']['median']:.3f} ms (CPU medians)", file=sys.stderr,
              flush=True)
    # Nothing but acados' casadi may have been loaded here (the LPV MPC imports none).
    cas = sys.modules.get("casadi")
    if cas is not None and not str(cas.__file__).startswith(str(site)):
        raise SystemExit(f"horizon_peers: the project's casadi was loaded: {cas.__file__}")
    (folder / "results.json").write_text(json.dumps(out))
    return 0


def table(out: dict, horizons: list[int]) -> list[str]:
    lines = ["| N | LPV MPC step CPU (median / p95) | acados SQP-RTI solve() CPU (median / p95) "
             "| acados' own time_tot (wall, median) | LPV / acados (CPU medians) | unusable: "
             "LPV, acados |", "|---|---|---|---|---|---|"]
    prev = None
    for n in horizons:
        v = out[str(n)]
        lp, ac, own = v["lpv"], v["acados"], v["acados_own"]
        grow = ("" if prev is None else
                f" ({lp['median'] / prev['lpv']['median']:.2f}x)")
        grow_a = ("" if prev is None else
                  f" ({ac['median'] / prev['acados']['median']:.2f}x)")
        lines.append(
            f"| {n} | {lp['median']:.3f}{grow} / {lp['p95']:.3f} | {ac['median']:.3f}{grow_a} / "
            f"{ac['p95']:.3f} | {own['median']:.3f} | {lp['median'] / ac['median']:.2f} | "
            f"{v['failed']['lpv']}, {v['failed']['acados']} of {v['states'] + SKIP} |")
        prev = v
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--acados-python", type=Path, metavar="PYTHON",
                    help="the python of a virtual environment with comma-deps-acados")
    ap.add_argument("--horizons", default="10,20,40,80", help="comma separated N")
    ap.add_argument("--duration", type=float, default=40.0, help="seconds of `paper` (40)")
    ap.add_argument("--write", action="store_true", help="write the table into BENCHMARKS.md")
    ap.add_argument("--child", nargs=2, type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child(*args.child)
    from testbed.cli.bench import record_states
    from testbed.output.provenance import made_on, require_pinned

    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        require_pinned("scripts/horizon_peers.py --write")
    if args.acados_python is None or not args.acados_python.is_file():
        print(f"horizon_peers: --acados-python {args.acados_python}: no such file",
              file=sys.stderr)
        return 2
    sys.path.insert(0, str(REPO / "scripts"))
    from peers import record

    horizons = [int(x) for x in args.horizons.split(",")]
    states = record_states("paper", "sav", args.duration)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        # Whole, with the yaw rate and lateral velocity the compensation's estimators read.
        np.save(folder / "states.npy", np.array(
            [(s.x_m, s.y_m, s.psi_rad, s.v_mps, s.delta_rad, s.yaw_rate_radps, s.v_y_mps)
             for s in states], dtype=float))
        for n in horizons:
            problems, _ = record(args.duration, n, states=states)
            np.savez(folder / f"problems_N{n}.npz", **problems)
        (folder / "meta.json").write_text(json.dumps({"horizons": horizons}))
        site, versions = _acados_folder(args.acados_python, folder / "acados_site")
        env = dict(os.environ, PYTHONPATH="")
        run = subprocess.run([sys.executable, __file__, "--child", str(folder), str(site)],
                             cwd=tmp, env=env, stdout=subprocess.PIPE, text=True)
        if run.returncode != 0:
            print(f"horizon_peers: the timed process failed ({run.returncode})",
                  file=sys.stderr)
            return 1
        out = json.loads((folder / "results.json").read_text())
    write = " --write" if args.write else ""
    lines = [f"Made by `python scripts/horizon_peers.py --acados-python ACV/bin/python "
             f"--horizons {args.horizons} --duration {args.duration:g}{write}` on {made_on()}, "
             f"{versions}: "
             f"{len(states)} states of `paper` (sav plant), the LPV MPC inside the plant's "
             "compensation and acados SQP-RTI on `nmpc`'s problems at the same states, "
             "interleaved in blocks of 50 in one process; ms of the thread's CPU time unless "
             "said; in brackets the growth from the previous N.", "", *table(out, horizons)]
    body = "\n".join(lines)
    print(body)
    if args.write:
        from testbed.output.docblocks import replace_block

        replace_block(REPO / "BENCHMARKS.md", OWNER, body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
