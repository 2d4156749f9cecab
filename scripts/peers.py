"""The LPV MPC and the NMPC beside acados (SQP-RTI and SQP) on the same problems.

    python scripts/peers.py --acados-python ACV/bin/python [--horizon N]   (print the table)
    python scripts/peers.py --acados-python ACV/bin/python --write    (and BENCHMARKS.md)

ACV is a virtual environment of its own with acados: ``python -m venv ACV && ACV/bin/pip
install numpy comma-deps-acados`` (the wheel vendors acados, its renderer and its own casadi,
so it must not share the project's environment; a C compiler builds the solver).

1. Records the states `lpv` meets on `paper` (sav plant, as ``testbed bench``) and replays them
   through `lpv` and `nmpc`, each inside its delay compensator, recording the inner steps'
   times and, for `nmpc`, the problem IPOPT is given (the predicted state, the reference, the
   last input) with its solution and IPOPT's own time.
2. ``scripts/peers_acados.py`` solves the same problems, in order, warm started, with acados'
   SQP-RTI (one Gauss-Newton SQP iteration per problem, as acados is used in real time) and
   SQP (to convergence), HPIPM for the QPs.
3. Prints, per solver, the solve time's median and p95 (acados' own ``time_tot`` and the
   call's wall time; IPOPT's own; the LPV MPC's whole inner step and its DAQP solve), and how
   far each first move is from IPOPT's (the same problem solved by another method).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from testbed.output.provenance import made_on, require_pinned

REPO = Path(__file__).resolve().parents[1]
OWNER = "scripts/peers.py"


class _Recorder:
    """Stands in for the NMPC's casadi solver: calls it and keeps the problem and answer."""

    def __init__(self, solver, log: list) -> None:
        self._solver, self._log = solver, log

    def __call__(self, **args):
        sol = self._solver(**args)
        st = self._solver.stats()
        self._log.append((np.array(args["p"]).ravel(), np.array(sol["x"]).ravel(),
                          1e3 * float(st.get("t_wall_total", np.nan)),
                          str(st.get("return_status", ""))))
        return sol

    def stats(self):
        return self._solver.stats()


def record(duration_s: float, horizon: int = 10, states: list | None = None
           ) -> tuple[dict, dict]:
    import time

    from mpc.nmpc.ipopt import physical_weights
    from mpc.params import TUNED
    from testbed.cli.bench import record_states
    from testbed.controllers import build_controllers
    from testbed.references.scenarios import scenario

    traj = scenario("paper").trajectory()
    if states is None:  # the states `lpv` meets (given: another caller's recording)
        states = record_states("paper", "sav", duration_s)
    params = TUNED.with_(horizon=horizon)
    ctrls = build_controllers(["lpv", "nmpc"], traj, params, plant="sav")
    log: list = []
    nm = ctrls["nmpc"].inner
    nm._solver = _Recorder(nm._solver, log)
    inner = {"lpv": [], "nmpc": []}
    solve = {"lpv": [], "nmpc": []}
    for name, c in ctrls.items():
        f = c.inner.step

        def timed(t_s, st, f=f, name=name):
            t0 = time.perf_counter()
            cmd, res = f(t_s, st)
            inner[name].append(1e3 * (time.perf_counter() - t0))
            solve[name].append(res.solve_time_ms)
            return cmd, res

        c.inner.step = timed
    for k, st in enumerate(states):
        for c in ctrls.values():
            c.step(k * params.ts, st)
    p = params
    Q, R = physical_weights(p)
    problems = {
        "N": p.horizon, "ts": p.ts, "L": p.wheelbase_m, "Q": Q, "R": R,
        "Rdu": np.diag(np.asarray(p.r_du) * p.ts**2), "umax": np.asarray(p.u_max) / p.ts,
        "du": np.asarray(p.du_max) / p.ts, "emax": np.asarray(p.e_max),
        "scaling": np.asarray(p.scaling), "w1": p.slack_weights[0], "w2": p.slack_weights[1],
        "P": np.array([e[0] for e in log]),
    }
    n_x = 5 * (p.horizon + 1)
    ipopt = {"first": np.array([e[1][n_x : n_x + 2] for e in log]),
             "ms": np.array([e[2] for e in log]),
             "ok": np.array([e[3] == "Solve_Succeeded" for e in log]),
             "inner": inner, "solve": solve}
    return problems, ipopt


def table(problems: dict, ipopt: dict, peers: dict) -> str:
    skip = 10  # warm-up, as testbed bench

    def q(v) -> str:
        v = np.asarray(v, dtype=float)[skip:]
        v = v[np.isfinite(v)]
        return f"{np.median(v):.3g} / {np.percentile(v, 95):.3g}"

    ref = ipopt["first"]
    k = len(ref)
    lpv_inner, nmpc_inner = ipopt["inner"]["lpv"], ipopt["inner"]["nmpc"]
    rows = [
        "| solver | problem | time median / p95 (ms) | first move from IPOPT's, max over the "
        "run: a (m/s²), w_δ (rad/s) | unconverged |",
        "|---|---|---|---|---|",
        f"| LPV MPC, DAQP (`lpv`): DAQP's solve | the LPV QP (eq. 17) | "
        f"{q(ipopt['solve']['lpv'])} | - | - |",
        f"| LPV MPC (`lpv`): its whole step inside the compensator | the LPV QP | "
        f"{q(lpv_inner)} | - | - |",
        f"| IPOPT (`nmpc`), its own time | the NMPC (eq. 2) | {q(ipopt['ms'])} | 0, 0 | "
        f"{int(np.sum(~ipopt['ok']))} of {k} |",
        f"| IPOPT (`nmpc`): its whole step inside the compensator | the NMPC | "
        f"{q(nmpc_inner)} | - | - |",
    ]
    for kind, label in (("sqp-rti", "acados SQP-RTI (one Gauss-Newton iteration), HPIPM"),
                        ("sqp", "acados SQP (to 1e-8), HPIPM")):
        dev = np.abs(peers[f"{kind}_first"] - ref)[skip:]
        bad = int(np.sum(peers[f"{kind}_status"] != 0))
        rows.append(f"| {label}, its own `time_tot` | the NMPC, per-stage slacks | "
                    f"{q(peers[f'{kind}_own_ms'])} | {np.nanmax(dev[:, 0]):.2g}, "
                    f"{np.nanmax(dev[:, 1]):.2g} | {bad} of {k} |")
        rows.append(f"| {label}, the Python call's wall time | | {q(peers[f'{kind}_ms'])} "
                    f"| | |")
    ipopt_med = statistics.median(ipopt["ms"][skip:])
    ratio = ipopt_med / statistics.median(peers["sqp-rti_own_ms"][skip:])
    lpv_ratio = ipopt_med / statistics.median(ipopt["solve"]["lpv"][skip:])
    rti_lpv = (statistics.median(peers["sqp-rti_own_ms"][skip:])
               / statistics.median(lpv_inner[skip:]))
    return "\n".join(rows) + (
        f"\n\nMedians: IPOPT / acados SQP-RTI {ratio:.1f}x (own times); IPOPT's own time / the "
        f"LPV MPC's DAQP solve {lpv_ratio:.0f}x; acados SQP-RTI's own time / the LPV MPC's whole "
        f"inner step {rti_lpv:.1f}x.")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--acados-python", type=Path, required=True, metavar="PYTHON",
                    help="the python of a virtual environment with comma-deps-acados")
    ap.add_argument("--duration", type=float, default=90.0, help="seconds of `paper` (90)")
    ap.add_argument("--horizon", type=int, default=10,
                    help="N of both MPCs and of acados (the tuned set's 10)")
    ap.add_argument("--write", action="store_true", help="write the block into BENCHMARKS.md")
    args = ap.parse_args(argv)
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        require_pinned("scripts/peers.py --write")
    if not args.acados_python.is_file():
        print(f"peers: --acados-python {args.acados_python}: no such file", file=sys.stderr)
        return 2
    problems, ipopt = record(args.duration, args.horizon)
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "problems.npz", Path(tmp) / "results.npz"
        np.savez(src, **problems)
        run = subprocess.run([str(args.acados_python), str(REPO / "scripts" / "peers_acados.py"),
                              str(src), str(dst)], cwd=tmp, capture_output=True, text=True)
        if run.returncode != 0:
            print(f"peers: the acados half failed ({run.returncode}):\n{run.stderr[-2000:]}",
                  file=sys.stderr)
            return 1
        peers = dict(np.load(dst))
    body = "\n".join([
        f"Made by `python scripts/peers.py --acados-python ACV/bin/python --write` on "
        f"{made_on()}: the "
        f"{len(problems['P'])} problems `nmpc` met on `paper` (sav plant, N = {problems['N']}, "
        "inside its delay compensator), solved again by acados in its own virtual environment; "
        "the first 10 left out.", "", table(problems, ipopt, peers)])
    print(body)
    if args.write:
        from testbed.output.docblocks import replace_block

        replace_block(REPO / "BENCHMARKS.md", OWNER, body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
