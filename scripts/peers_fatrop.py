"""The NMPC's problems solved by fatrop (through CasADi): a peer of scripts/peers.py.

    python scripts/peers_fatrop.py PROBLEMS.npz    (scripts/peers.py imports it)

The optimal control problem is acados' in scripts/peers_acados.py, which is the NMPC's
(mpc/nmpc/ipopt.py) with per-stage slacks: eq. (2) with one RK4 step per period; the errors
about the reference (e_y about its normal, e_psi, e_v, e_delta) weighted by Q at stages 1..N,
the inputs by R and their change by R_du; the input box, |u_j - u_j-1| <= du_max, and the soft
error box |e_j| <= e_max + s_j with the NMPC's L1 and L2 slack weights.

fatrop solves a problem stage by stage (a Riccati recursion over the stages), so each stage's
rows may read that stage's variables only. The state is (x, y, psi, v, delta, a_prev, w_prev),
the last input for the input-change rows (as acados carries it); the input is (a, w_delta) and
the four slacks of the next stage's error box, whose rows read that stage's error through the
dynamics, e(F(x_j, u_j), r_j+1). The variables are ordered x_0, u_0, x_1, ..., x_N, the rows
stage by stage with the gap-closing row first, as CasADi's ``structure_detection: auto`` reads
them; the initial state is x_0's bounds. fatrop is an interior-point method with exact
Hessians (CasADi's), run to its default tolerance, warm started from the previous solution
shifted.
"""

from __future__ import annotations

import numpy as np

NX, NU = 7, 6  # (x, y, psi, v, delta, a_prev, w_prev), (a, w_delta, s1..s4)


class FatropOCP:
    """The OCP of the recorded problems ``d`` (scripts/peers.py's ``record``) with fatrop."""

    def __init__(self, d: dict) -> None:
        import casadi as ca

        n, ts, L = int(d["N"]), float(d["ts"]), float(d["L"])
        self.n = n
        Q, R, Rdu = (np.asarray(d[k], dtype=float) for k in ("Q", "R", "Rdu"))
        umax, du, emax = (np.asarray(d[k], dtype=float) for k in ("umax", "du", "emax"))
        w1, w2, sc = float(d["w1"]), float(d["w2"]), np.asarray(d["scaling"], dtype=float)

        def f(z, w):
            return ca.vertcat(z[3] * ca.cos(z[2]), z[3] * ca.sin(z[2]),
                              z[3] / L * ca.tan(z[4]), w[0], w[1])

        def rk4(z, w):
            k1 = f(z, w)
            k2 = f(z + 0.5 * ts * k1, w)
            k3 = f(z + 0.5 * ts * k2, w)
            k4 = f(z + ts * k3, w)
            return z + ts / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

        X = [ca.SX.sym(f"x{j}", NX) for j in range(n + 1)]
        U = [ca.SX.sym(f"u{j}", NU) for j in range(n)]
        p = ca.SX.sym("p", 5 * (n + 1))  # the reference r_0..r_N (x0 is the bounds of x_0)
        ref = ca.reshape(p, 5, n + 1)
        w, g, lbg, ubg, eq = [], [], [], [], []
        lbx, ubx = [], []
        cost = 0

        def error(x, j):
            r = ref[:, j]
            return ca.vertcat(-ca.sin(r[2]) * (x[0] - r[0]) + ca.cos(r[2]) * (x[1] - r[1]),
                              x[2] - r[2], x[3] - r[3], x[4] - r[4])

        def rows(expr, lo, hi, is_eq):
            g.append(expr)
            lbg.append(np.broadcast_to(lo, expr.shape[0]).astype(float))
            ubg.append(np.broadcast_to(hi, expr.shape[0]).astype(float))
            eq.extend([is_eq] * expr.shape[0])

        for j in range(n + 1):
            x = X[j]
            w.append(x)
            lbx.append(np.full(NX, -np.inf))
            ubx.append(np.full(NX, np.inf))
            if j > 0:
                e = error(x, j)
                cost += ca.mtimes([e.T, Q, e])
            if j == n:
                break
            u = U[j]
            w.append(u)
            lbx.append(np.r_[-umax, np.zeros(4)])  # slacks >= 0
            ubx.append(np.r_[umax, np.full(4, np.inf)])
            nxt = ca.vertcat(rk4(x[:5], u[:2]), u[:2])
            rows(X[j + 1] - nxt, 0.0, 0.0, True)  # the gap-closing row: the stage's first
            # The next stage's soft box through the dynamics, so that its slacks are this
            # stage's own variables: |e(F(x_j, u_j), r_j+1)| <= e_max + S s_j.
            e_next, s = error(nxt, j + 1), u[2:] * sc
            cost += w1 * ca.sum1(u[2:]) + w2 * ca.sumsqr(u[2:])
            rows(e_next - s, -np.inf, emax, False)
            rows(e_next + s, -emax, np.inf, False)
            rows(u[:2] - x[5:7], -du, du, False)
            cost += ca.mtimes([u[:2].T, R, u[:2]])
            cost += ca.mtimes([(u[:2] - x[5:7]).T, Rdu, u[:2] - x[5:7]])
        nlp = {"x": ca.vertcat(*w), "f": cost, "g": ca.vertcat(*g), "p": p}
        self._solver = ca.nlpsol("fatrop_nmpc", "fatrop", nlp, {
            "structure_detection": "auto", "equality": eq, "expand": True,
            "print_time": False, "record_time": True,
            "fatrop": {"print_level": 0, "max_iter": 200}})
        self._lbx, self._ubx = np.concatenate(lbx), np.concatenate(ubx)
        self._lbg, self._ubg = np.concatenate(lbg), np.concatenate(ubg)
        self._x = None

    def set_problem(self, prob: np.ndarray, first: bool) -> None:
        """Problem ``prob`` (a recorded row: x0, r_0..r_N, u_prev, offset) with the warm start:
        the previous solution shifted by a stage, or the reference at the ``first``."""
        n = self.n
        ref = prob[5:-3].reshape(n + 1, 5)
        self._p = ref.ravel()
        x0 = np.r_[prob[:5], prob[-3:-1]]
        self._lbx[:NX] = self._ubx[:NX] = x0
        if first or self._x is None:
            z = [np.r_[ref[j], prob[-3:-1]] for j in range(n + 1)]
            self._x0 = np.concatenate([np.r_[z[j], np.zeros(NU)] for j in range(n)] + [z[n]])
        else:
            old = self._x  # x_0, u_0, ..., u_N-1, x_N: one stage on, the last one kept
            self._x0 = np.r_[old[NX + NU:], old[-(NU + NX):]]

    def solve(self) -> int:
        """Solve the problem set; 0 when fatrop converged (its status otherwise 1)."""
        sol = self._solver(x0=self._x0, p=self._p, lbx=self._lbx, ubx=self._ubx,
                           lbg=self._lbg, ubg=self._ubg)
        st = self._solver.stats()
        ok = bool(st.get("success", False))
        self._x = np.array(sol["x"]).ravel() if ok else None
        return 0 if ok else 1

    def first_input(self) -> np.ndarray:
        return np.full(2, np.nan) if self._x is None else self._x[NX:NX + 2].copy()

    def own_time_ms(self) -> float:
        return 1e3 * float(self._solver.stats().get("t_wall_total", np.nan))


def main(argv: list[str] | None = None) -> int:
    """Solve the problems of a PROBLEMS.npz (scripts/peers.py's recording, as
    scripts/peers_acados.py takes it) in order, warm started, and print fatrop's CPU median."""
    import argparse
    import time
    from pathlib import Path

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problems", type=Path, help="the .npz of recorded problems")
    args = ap.parse_args(argv)
    d = dict(np.load(args.problems))
    ocp, status, cpu = FatropOCP(d), 0, []
    for k, prob in enumerate(d["P"]):
        ocp.set_problem(prob, first=k == 0 or status != 0)
        c0 = time.thread_time()
        status = ocp.solve()
        cpu.append(1e3 * (time.thread_time() - c0))
    print(f"fatrop: {len(cpu)} problems, CPU median {np.median(cpu):.3f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
