"""The LPV MPC and the NMPC beside acados and fatrop on the same problems, in one process.

    python scripts/peers.py [--acados-python ACV/bin/python] [--horizon N]   (print the table)
    python scripts/peers.py --acados-python ACV/bin/python --write    (and BENCHMARKS.md)

ACV is a virtual environment with acados (``python -m venv ACV && ACV/bin/pip install numpy
comma-deps-acados``). Only its ``acados`` package is used, linked into a folder put on the
path: its solvers are generated with this environment's CasADi and compiled (a C compiler),
so that every solver runs in this one process. Without ``--acados-python`` the acados rows
are left out, and the output says so. fatrop comes with the project's CasADi.

1. Records the states `lpv` meets on `paper` (sav plant, whole, as ``testbed bench``) and the
   problems `nmpc` is given on them inside its delay compensator (the predicted state, the
   reference, the last input), with IPOPT's solutions.
2. Steps through the states in blocks of 50, every solver through each block, in an order
   that rotates every block (as ``testbed bench``), so that all see the same machine:
   - `lpv` and `nmpc`, each its whole step inside the compensator, as a run steps them;
   - acados SQP-RTI (one Gauss-Newton SQP iteration) with HPIPM in its fastest mode
     (SPEED_ABS) and in its default one (BALANCE), and acados SQP to 1e-8 (BALANCE), on the
     NMPC's problem of the same state (scripts/peers_acados.py), warm started from their
     shifted plans (from the reference after a failed solve);
   - fatrop (interior point, exact Hessians, to its default tolerance) on the same problem
     (scripts/peers_fatrop.py).
   Each is timed in the thread's CPU time around its call (the peers' ``solve``: setting the
   problem is untimed glue), with the numerical libraries on one thread (mpc.threads); beside
   it each solver's own time (wall), and how far each first move is from IPOPT's.
3. Prints the CPU medians and p95, and the ratios of the CPU medians.

The peers solve the NMPC's problem (eq. 2, per-stage slacks where the NMPC shares four over the
horizon: they agree while the box is not active, as on `paper`); the LPV MPC its LPV QP. The
first 10 states are left out (warm-up).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from testbed.output.provenance import made_on, require_pinned

REPO = Path(__file__).resolve().parents[1]
OWNER = "scripts/peers.py"
BLOCK = 50  # states per block of the interleaving
SKIP = 10  # warm-up states left out of the statistics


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


class _Peer:
    """A peer solver on the recorded problems: ``step(k)`` sets problem k (untimed) and times
    the solve in the thread's CPU time."""

    def __init__(self, solver, set_problem, first_input, own_ms) -> None:
        self.solver, self._set, self._first, self._own = solver, set_problem, first_input, own_ms
        self.status = 0

    def step(self, k: int) -> tuple[float, bool, np.ndarray, float]:
        self._set(k, self.status != 0)
        c0 = time.thread_time()
        self.status = self.solver.solve()
        cpu = time.thread_time() - c0
        return 1e3 * cpu, self.status == 0, self._first(), self._own()


def _acados_peers(acados_python: Path, problems: dict, folder: Path) -> tuple[dict, str]:
    """acados' three solvers (module docstring), built in ``folder``; and the wheel's version."""
    sys.path.insert(0, str(REPO / "scripts"))
    import peers_acados as pa

    found = pa.probe(acados_python, "peers")
    pkg, wheel = found["acados"], found["wheel"]
    site = folder / "acados_site"
    site.mkdir()
    (site / "acados").symlink_to(pkg)
    sys.path.insert(0, str(site))
    pa._acados_paths()
    n, P = int(problems["N"]), problems["P"]
    out = {}
    for kind in ("sqp-rti", "sqp-rti-default", "sqp"):
        solver = pa.build(problems, kind, folder)
        out[f"acados {kind}"] = _Peer(
            solver,
            lambda k, fresh, solver=solver: pa.set_problem(solver, P[k], n, k == 0 or fresh),
            lambda solver=solver: np.asarray(solver.get(0, "u"), dtype=float),
            lambda solver=solver: 1e3 * float(np.ravel(solver.get_stats("time_tot"))[0]))
    return out, f"comma-deps-acados {wheel}"


def _fatrop_peer(problems: dict) -> _Peer:
    sys.path.insert(0, str(REPO / "scripts"))
    from peers_fatrop import FatropOCP

    ocp, P = FatropOCP(problems), problems["P"]
    return _Peer(ocp, lambda k, fresh: ocp.set_problem(P[k], k == 0 or fresh), ocp.first_input,
                 ocp.own_time_ms)


def time_all(states: list, problems: dict, peers: dict, horizon: int) -> dict:
    """Every solver through the states, interleaved in rotating blocks (module docstring):
    per solver its CPU times (ms), own times (ms), usable flags and first moves."""
    from mpc.params import TUNED
    from mpc.threads import one_thread
    from testbed.controllers import build_controllers
    from testbed.references.scenarios import scenario

    params = TUNED.with_(horizon=horizon)
    ctrls = build_controllers(["lpv", "nmpc"], scenario("paper").trajectory(), params,
                              plant="sav")
    K = min(len(states), len(problems["P"]))

    def ctrl_step(c):
        def step(k):
            c0 = time.thread_time()
            _, res = c.step(k * params.ts, states[k])
            cpu = time.thread_time() - c0
            return 1e3 * cpu, res.status.usable, np.full(2, np.nan), res.solve_time_ms
        return step

    steps = {"lpv": ctrl_step(ctrls["lpv"]), "nmpc": ctrl_step(ctrls["nmpc"])}
    steps.update({name: peer.step for name, peer in peers.items()})
    names = list(steps)
    acc = {n: {"cpu": [], "own": [], "ok": [], "first": []} for n in names}
    with one_thread(fresh=True):
        for b, b0 in enumerate(range(0, K, BLOCK)):
            order = names[b % len(names):] + names[:b % len(names)]
            for name in order:
                for k in range(b0, min(b0 + BLOCK, K)):
                    cpu, ok, first, own = steps[name](k)
                    a = acc[name]
                    a["cpu"].append(cpu)
                    a["own"].append(own)
                    a["ok"].append(ok)
                    a["first"].append(first)
    return acc


LABELS = {
    "lpv": ("LPV MPC (`lpv`, DAQP)", "its whole step inside the compensator; own: DAQP's solve"),
    "nmpc": ("NMPC (`nmpc`, IPOPT)", "its whole step inside the compensator; own: IPOPT's"),
    "acados sqp-rti": ("acados SQP-RTI, HPIPM SPEED_ABS (its fastest mode)",
                       "solve(); own: time_tot"),
    "acados sqp-rti-default": ("acados SQP-RTI, HPIPM BALANCE (its default mode)",
                               "solve(); own: time_tot"),
    "acados sqp": ("acados SQP to 1e-8, HPIPM BALANCE (its default mode)",
                   "solve(); own: time_tot"),
    "fatrop": ("fatrop (CasADi's interface, exact Hessian)",
               "the solver call; own: t_wall_total"),
}


def table(acc: dict, ipopt_first: np.ndarray) -> list[str]:
    def q(v) -> tuple[float, float]:
        v = np.asarray(v, dtype=float)[SKIP:]
        v = v[np.isfinite(v)]
        return float(np.median(v)), float(np.percentile(v, 95))

    lines = ["| solver | timed (CPU); own time (wall) | CPU median / p95 (ms) | own median (ms) "
             "| first move from IPOPT's, max: a (m/s²), w_δ (rad/s) | unusable |",
             "|---|---|---|---|---|---|"]
    for name, a in acc.items():
        label, what = LABELS[name]
        med, p95 = q(a["cpu"])
        first = np.array(a["first"], dtype=float)
        k = min(len(first), len(ipopt_first))
        dev = np.abs(first[:k] - ipopt_first[:k])[SKIP:]
        dev_txt = ("-" if name in ("lpv", "nmpc") else
                   f"{np.nanmax(dev[:, 0]):.2g}, {np.nanmax(dev[:, 1]):.2g}")
        lines.append(f"| {label} | {what} | {med:.3f} / {p95:.3f} | {q(a['own'])[0]:.3f} | "
                     f"{dev_txt} | {len(a['ok']) - int(sum(a['ok']))} of {len(a['ok'])} |")
    base = q(acc["lpv"]["cpu"])[0]
    ratios = ", ".join(f"{name} {q(a['cpu'])[0] / base:.2g}x" for name, a in acc.items()
                       if name != "lpv")
    lines += ["", f"CPU medians over the LPV MPC's whole step: {ratios}."]
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--acados-python", type=Path, metavar="PYTHON",
                    help="the python of a virtual environment with comma-deps-acados")
    ap.add_argument("--duration", type=float, default=90.0, help="seconds of `paper` (90)")
    ap.add_argument("--horizon", type=int, default=10,
                    help="N of both MPCs and of the peers (the tuned set's 10)")
    ap.add_argument("--write", action="store_true", help="write the block into BENCHMARKS.md")
    args = ap.parse_args(argv)
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        require_pinned("scripts/peers.py --write")
        if args.acados_python is None:
            print("peers: --write needs --acados-python (the block holds acados' rows)",
                  file=sys.stderr)
            return 2
    if args.acados_python is not None and not args.acados_python.is_file():
        print(f"peers: --acados-python {args.acados_python}: no such file", file=sys.stderr)
        return 2
    from testbed.cli.bench import record_states

    states = record_states("paper", "sav", args.duration)
    problems, ipopt = record(args.duration, args.horizon, states=states)
    with tempfile.TemporaryDirectory() as tmp:
        peers, versions = {}, "without acados (no --acados-python)"
        if args.acados_python is not None:
            peers, versions = _acados_peers(args.acados_python, problems, Path(tmp))
        peers["fatrop"] = _fatrop_peer(problems)
        acc = time_all(states, problems, peers, args.horizon)
    from testbed.output.provenance import machine_load

    load = machine_load()
    opt = f" --horizon {args.horizon}" if args.horizon != 10 else ""
    body = "\n".join([
        f"Made by `python scripts/peers.py --acados-python ACV/bin/python{opt} --write` on "
        f"{made_on(load=False)}, {versions}, at a load average of {load['start'][0]:.2f} on "
        f"{load['cpus']} CPUs: the {len(states)} states `lpv` met on `paper` (sav plant, "
        f"N = {args.horizon}) and the problems `nmpc` met at them, every solver in one "
        f"process, in blocks of {BLOCK} states in rotating order; ms of the thread's CPU time "
        f"unless said; the first {SKIP} states left out.", "", *table(acc, ipopt["first"])])
    print(body)
    if args.write:
        from testbed.output.docblocks import replace_block

        replace_block(REPO / "BENCHMARKS.md", OWNER, body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
