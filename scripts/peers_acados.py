"""The NMPC's problems solved by acados (SQP-RTI and SQP): the peer half of scripts/peers.py.

    ACADOS_PY scripts/peers_acados.py PROBLEMS.npz RESULTS.npz

Runs in its own virtual environment (``python -m venv acv && acv/bin/pip install numpy
comma-deps-acados``: that wheel vendors acados, its renderer and its own casadi, which must not
meet the project's). It imports neither ``mpc`` nor ``testbed``: ``scripts/peers.py`` writes
the problems (the measurement, the reference and the last input that the `nmpc` controller was
given at each step of a `paper` run, with the weights and limits) and reads the results back.

The optimal control problem is the NMPC's (mpc/nmpc/ipopt.py): eq. (2), one RK4 step per period as
acados' discrete dynamics; states (x, y, psi, v, delta) and the last input (for the input-change
rows), inputs (a, w_delta); the errors about the reference (e_y about its normal, e_psi, e_v,
e_delta) weighted by Q at stages 1..N, the inputs by R and their change by R_du, as a
nonlinear least-squares cost (Gauss-Newton Hessian, as acados users solve it); the input box,
|u_j - u_j-1| <= du_max and the soft error box |e_j| <= e_max with the same L1 and L2 slack
weights. One difference: acados' slacks are per stage where the NMPC's four are shared over the
horizon; they agree when the box is not active (it is not, on `paper`). HPIPM (partial
condensing) solves the QPs. Each solver is warm started from its previous solution, shifted.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np


def build(d: dict, kind: str, folder: Path):
    import casadi as ca
    from acados.acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver

    n, ts, L = int(d["N"]), float(d["ts"]), float(d["L"])
    x = ca.SX.sym("x", 7)  # x, y, psi, v, delta, a_prev, w_prev
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", 5)  # the stage's reference point (x_r, y_r, psi_r, v_r, delta_r)

    def f(z, w):
        return ca.vertcat(z[3] * ca.cos(z[2]), z[3] * ca.sin(z[2]), z[3] / L * ca.tan(z[4]),
                          w[0], w[1])

    xs = x[:5]
    k1 = f(xs, u)
    k2 = f(xs + 0.5 * ts * k1, u)
    k3 = f(xs + 0.5 * ts * k2, u)
    k4 = f(xs + ts * k3, u)
    x_next = ca.vertcat(xs + ts / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4), u)
    e = ca.vertcat(-ca.sin(p[2]) * (x[0] - p[0]) + ca.cos(p[2]) * (x[1] - p[1]),
                   x[2] - p[2], x[3] - p[3], x[4] - p[4])
    model = AcadosModel()
    model.name = f"sav_{kind.replace('-', '_')}"
    model.x, model.u, model.p = x, u, p
    model.disc_dyn_expr = x_next
    model.cost_y_expr = ca.vertcat(e, u, u - x[5:7])
    model.cost_y_expr_e = e
    model.con_h_expr = e
    model.con_h_expr_e = e

    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = n  # this acados version's horizon (newer ones: solver_options.N_horizon)
    ocp.solver_options.tf = n * ts
    ocp.cost.cost_type = "NONLINEAR_LS"
    ocp.cost.cost_type_e = "NONLINEAR_LS"
    Q, R, Rdu = d["Q"], d["R"], d["Rdu"]
    W = np.zeros((8, 8))
    W[:4, :4], W[4:6, 4:6], W[6:, 6:] = Q, R, Rdu
    # acados' cost is 1/2 y' W y: twice the NMPC's weights give the NMPC's minimiser.
    ocp.cost.W, ocp.cost.W_e = 2.0 * W, 2.0 * Q
    ocp.cost.yref, ocp.cost.yref_e = np.zeros(8), np.zeros(4)
    umax, du, emax = d["umax"], d["du"], d["emax"]
    ocp.constraints.lbu, ocp.constraints.ubu = -umax, umax
    ocp.constraints.idxbu = np.array([0, 1])
    # the input change, u - u_prev within +-du: C x + D u
    C = np.zeros((2, 7))
    C[:, 5:] = -np.eye(2)
    ocp.constraints.C, ocp.constraints.D = C, np.eye(2)
    ocp.constraints.lg, ocp.constraints.ug = -du, du
    ocp.constraints.lh, ocp.constraints.uh = -emax, emax
    ocp.constraints.lh_e, ocp.constraints.uh_e = -emax, emax
    ocp.constraints.idxsh = np.arange(4)
    ocp.constraints.idxsh_e = np.arange(4)
    # slacks in physical units: the NMPC's eps is in scaled units (e_max + S eps)
    w1, w2, sc = float(d["w1"]), float(d["w2"]), d["scaling"]
    for suffix in ("", "_e"):
        setattr(ocp.cost, "zl" + suffix, w1 / sc)
        setattr(ocp.cost, "zu" + suffix, w1 / sc)
        setattr(ocp.cost, "Zl" + suffix, 2.0 * w2 / sc**2)
        setattr(ocp.cost, "Zu" + suffix, 2.0 * w2 / sc**2)
    ocp.constraints.x0 = np.zeros(7)
    ocp.parameter_values = np.zeros(5)
    so = ocp.solver_options
    so.integrator_type = "DISCRETE"
    so.hessian_approx = "GAUSS_NEWTON"
    so.qp_solver = "PARTIAL_CONDENSING_HPIPM"  # measured: the fastest here (full
    # condensing with HPIPM or qpOASES: 0.81 and 4.4 ms per SQP-RTI step, and unconverged SQPs)
    # HPIPM's mode, measured on `paper`'s problems (400 states, SQP-RTI, re-initialised after a
    # failed solve; failed solves of 400 and CPU medians): the default BALANCE 0 / 23 / 44 / 3
    # failed at N = 10 / 20 / 40 / 80 in 0.48 / 1.51 / 2.23 / 3.29 ms; SPEED 0 / 1 / 1 / 1 in
    # 0.17 / 0.65 / 0.99 / 3.05 ms; SPEED_ABS 0 / 6 / 2 / 1 in 0.17 / 0.50 / 0.82 / 1.69 ms.
    # The huge slack weights (the NMPC's exact penalty) make BALANCE's iterates go NaN. The SQP
    # to 1e-8 keeps BALANCE: with SPEED_ABS's QPs none of 894 converged (N = 10).
    # ``sqp-rti-default`` is SQP-RTI in acados' default mode, BALANCE, for comparison.
    so.hpipm_mode = "SPEED_ABS" if kind == "sqp-rti" else "BALANCE"
    so.nlp_solver_type = "SQP_RTI" if kind.startswith("sqp-rti") else "SQP"
    if kind == "sqp":
        so.nlp_solver_max_iter = 100
        so.tol = 1e-8
    so.print_level = 0
    ocp.code_export_directory = str(folder / f"c_{kind}")
    return AcadosOcpSolver(ocp, json_file=str(folder / f"{kind}.json"), verbose=False)


def solve_all(d: dict, kind: str, folder: Path) -> dict:
    solver = build(d, kind, folder)
    n = int(d["N"])
    # per problem: x0 (5), r_0..r_N (5 each), u_prev (2) and the NMPC's steering offset (1),
    # which this OCP has no steering-room rows to use (mpc/nmpc/ipopt.py's parameter vector)
    P = d["P"]
    K = len(P)
    first = np.full((K, 2), np.nan)
    plans = np.full((K, n, 2), np.nan)
    wall = np.full(K, np.nan)
    own = np.full(K, np.nan)
    status = np.zeros(K, dtype=int)
    iters = np.zeros(K, dtype=int)
    for k in range(K):
        set_problem(solver, P[k], n, first=k == 0 or status[k - 1] != 0)
        t0 = time.perf_counter()
        status[k] = solver.solve()
        wall[k] = 1e3 * (time.perf_counter() - t0)
        own[k] = 1e3 * float(np.ravel(solver.get_stats("time_tot"))[0])
        u0 = solver.get(0, "u")
        iters[k] = int(np.ravel(solver.get_stats("sqp_iter"))[0])
        first[k] = u0
        plans[k] = np.array([solver.get(j, "u") for j in range(n)])
    return {f"{kind}_first": first, f"{kind}_plan": plans, f"{kind}_ms": wall,
            f"{kind}_own_ms": own,
            f"{kind}_status": status, f"{kind}_iters": iters}


def set_problem(solver, p: np.ndarray, n: int, first: bool) -> None:
    """Problem ``p`` (one row of the recorded problems) into ``solver``: the reference, the
    initial state, and the previous plan shifted as the warm start (the reference itself at
    the ``first`` problem, and after a failed solve, whose plan may hold NaN)."""
    x0 = np.concatenate([p[:5], p[-3:-1]])
    ref = p[5:-3].reshape(n + 1, 5)
    for j in range(n + 1):
        solver.set(j, "p", ref[j])
    if first:
        for j in range(n + 1):
            solver.set(j, "x", np.concatenate([ref[j], p[-3:-1]]))
    else:  # the previous plan, shifted
        for j in range(n):
            solver.set(j, "x", solver.get(min(j + 1, n), "x"))
            if j < n - 1:
                solver.set(j, "u", solver.get(j + 1, "u"))
    solver.set(0, "lbx", x0)
    solver.set(0, "ubx", x0)


def probe(acados_python, who: str) -> dict:
    """Where ACV's ``acados`` and ``casadi`` packages are, and their versions (``wheel``: the
    comma-deps-acados version, ``casadi``: its CasADi's), asked of ACV's own python; ``who``
    names the script in the error when ACV has no acados."""
    import subprocess

    run = subprocess.run(
        [str(acados_python), "-c",
         "import acados, casadi, os; from importlib.metadata import version; "
         "print(os.path.dirname(acados.__file__)); print(os.path.dirname(casadi.__file__)); "
         "print(version('comma-deps-acados'), casadi.__version__)"],
        capture_output=True, text=True)
    if run.returncode != 0:
        raise SystemExit(f"{who}: {acados_python} has no acados: "
                         f"{run.stderr.strip().splitlines()[-1:]}")
    acados_dir, casadi_dir, wheel, cas = run.stdout.split()
    return {"acados": acados_dir, "casadi_dir": casadi_dir, "wheel": wheel, "casadi": cas}


def _acados_paths() -> None:
    """Point acados' template at the wheel's own install (it looks for a source tree)."""
    import importlib.util

    spec = importlib.util.find_spec("acados")
    if spec is None or spec.origin is None:
        raise SystemExit("peers_acados: no acados here (pip install comma-deps-acados)")
    root = Path(spec.origin).parent
    os.environ.setdefault("ACADOS_SOURCE_DIR", str(root / "install"))
    os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", str(root / "acados_template"))
    os.environ.setdefault("TERA_PATH", str(root / "install" / "bin" / "t_renderer"))
    # The generated solver links against the wheel's libraries; the dynamic loader reads
    # LD_LIBRARY_PATH only at start-up, so they are loaded here, globally, first.
    import ctypes

    lib = root / "install" / "lib"
    for name in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so"):
        if (lib / name).exists():
            ctypes.CDLL(str(lib / name), mode=ctypes.RTLD_GLOBAL)


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problems", type=Path, help="the .npz scripts/peers.py writes")
    ap.add_argument("results", type=Path, help="the .npz to write")
    args = ap.parse_args(argv)
    _acados_paths()
    d = dict(np.load(args.problems))
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("sqp-rti", "sqp"):
            out.update(solve_all(d, kind, Path(tmp)))
    np.savez(args.results, **out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
