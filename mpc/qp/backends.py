"""QP backends of the LPV MPC: one problem shape, three solvers (DAQP, OSQP, Clarabel).

The problem, with U the stacked inputs:

    minimise    0.5 U' H U + f' U
    subject to  lb <= U <= ub                         (input box)
                l <= C U <= u                         (Delta-u, error box, polytope rows)
                (c + T U)' M (c + T U) <= 1           (terminal ellipsoid, optional)

How each backend takes the ellipsoid:

- **Clarabel** takes it exactly, as a second-order cone ||L'(c + T U)|| <= 1 with M = L L'.
- **DAQP** takes it exactly, by cutting planes. Solve without it; if the terminal state e lies
  outside, add the supporting hyperplane at its radial projection e_b onto the boundary,
  e_b' M e <= 1. That cut contains the ellipsoid, so no feasible point is lost. Re-solve, warm
  started, until e' M e <= 1 + 1e-6. Each cut is the tangent of a convex constraint, so this
  is Kelley's method, and it converges to the QP with the ellipsoid.
  DAQP also leaves out the problem's *lazy* rows (``QPProblem.lazy``: the LPV MPC's
  Delta-u and error box rows, which are rarely active): it solves without them, adds any the
  point violates by more than DAQP's primal tolerance (1e-6) to a pre-allocated slot and
  re-solves, so its result is the whole QP's optimum. The slots start each solve with the
  rows *predicted* active: those active in the last LAZY_MEMORY solves, and, where the problem
  says which row takes each one's place when the horizon moves on by a period
  (``QPProblem.lazy_shift``: the same constraint one stage earlier), those rows too. More
  violated rows than the slots left and the most violated go in first; a violated row with
  every slot (16 to LAZY_SLOTS) taken and the whole problem is solved in a second workspace
  (``overflows`` counts it). Leaving rows out pays while it costs DAQP fewer rows than the
  whole problem: each DAQP update computes one row of A R^-1 (O(n^2)) per row it holds,
  slots and zero rows alike, and every re-solve repeats it. So once the last LAZY_WINDOW
  solves held more rows (the lazy workspace's rows times its solves per QP) than the whole
  problem would have (its rows, times one solve and one per ellipsoid cut), DAQP gets every
  row (``lazy_rows`` False); after LAZY_WINDOW such solves it tries the lazy rows again.
  Counted in rows, never timed.
  From LDP_MIN_VARS variables on, DAQP gets the QP in its least-distance form: with H = R'R
  (LAPACK's Cholesky) and x = R^-1 v, min 1/2 v'v + (R^-T f)'v over the rows of R^-1 (the
  input box) and C R^-1. DAQP factorises the Hessian itself in plain loops, O(n^3), and
  computes R^-1 for the box the same way; LAPACK does both several times faster, and with
  v's Hessian the identity DAQP has nothing left to factorise. The QP and its optimum are
  the same (tested); only who factorises differs.
- **OSQP** cannot take a cone. The MPC gives it a polytope inside the ellipsoid instead, as
  extra rows of C, and reports that it did.

A problem is a :class:`QPProblem` record. As osqp-python presents it, every backend is set up
once with a fixed sparsity (at its first :meth:`QPBackend.solve`), then only updated with the
numbers of the next problem, warm started where the solver takes it, and solved. Each returns a
status mapped to :class:`mpc.controller.Status`, its iteration count and the solver's wall
time; the base class refuses a returned point that breaks a constraint (:func:`check_point`).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from mpc.controller import Status
from mpc.kernels import MPC_KERNELS
from mpc.qp import qp_kernels
from mpc.threads import one_thread

BACKENDS = ("daqp", "osqp", "clarabel")
DAQP_INF = 1e30
ELLIPSOID_TOL = 1e-6  # accepted e' M e - 1 for the cutting planes (solver accuracy)
MAX_CUTS = 8
# Lazy rows (QPProblem.lazy: the error box's and the Delta-u rows, rarely active) are left
# out of DAQP's workspace and added back when the point violates one by more than LAZY_TOL:
# DAQP's own primal tolerance (its default primal_tol), so a row is held as well as DAQP holds
# the rows it is given, and the result is the whole QP's optimum to the solver's accuracy (far
# below the 1e-4 that check_point refuses). A sixth of the lazy rows, from LAZY_SLOTS_MIN to
# LAZY_SLOTS, fit before the whole problem is solved instead. The slots start with the rows
# active in the last LAZY_MEMORY solves and their shifts (module docstring). Inside the
# plant's compensation on `paper` (N = 20 to 80) the steering-rate rows of the horizon's first
# 2 s are active in most steps, and at other stages from one step to the next: with the last
# solve's active rows alone in 16 slots DAQP solved 1.5-1.7 times per QP (cuts included) and
# overflowed 6-7 times in 400; with these settings 1.4 times and never
# (scripts/horizon_speed.py's states). At N = 10 (100 lazy rows) 16 slots: each slot costs
# every DAQP update a row, and 32 made the step 5 % slower there (CPU medians of alternating
# runs against 16).
LAZY_TOL = 1e-6
# From this many variables on, DAQP is given the QP in its least-distance form (module
# docstring): the Hessian factorised by LAPACK here, DAQP's own factorisation skipped. The LPV
# MPC's step inside the compensator on `paper` (400 states, the two forms interleaved state by
# state, CPU medians), least-distance over DAQP's own: 1.45 at N = 10 (n = 2 N + 4 = 24), 1.12
# at N = 40 (84), 0.97 at N = 50 (104), 0.86 at N = 60, 0.79 at N = 80 (164).
LDP_MIN_VARS = 100
LAZY_SLOTS = 32
LAZY_SLOTS_MIN = 16
LAZY_MEMORY = 5
LAZY_WINDOW = 20


@dataclass(frozen=True)
class Ellipsoid:
    """The terminal constraint (c + T U)' M (c + T U) <= 1."""

    T: NDArray
    c: NDArray
    M: NDArray


@dataclass(frozen=True)
class QPProblem:
    """The numbers of one QP (module docstring): cost 0.5 U' H U + f' U, input box lb..ub,
    rows lo <= C U <= up, the terminal ellipsoid ``ell`` (None: none). Sizes are fixed by the
    backend; infinite bounds must stay infinite from one problem to the next (structure)."""

    H: NDArray
    f: NDArray
    lb: NDArray
    ub: NDArray
    C: NDArray
    lo: NDArray
    up: NDArray
    ell: Ellipsoid | None = None
    # Rows of C that are rarely active (the same every problem); a backend may leave them out
    # and add back the violated ones (DAQP does, module docstring), the others take them all.
    lazy: slice | None = None
    # For each row of C, the row that holds the same constraint one stage earlier in the next
    # problem (the horizon moved on by one period), -1 where none (stage 0, or not staged):
    # DAQP predicts the next problem's active lazy rows from it. None: no such structure.
    lazy_shift: NDArray | None = None


@dataclass
class QPSolution:
    x: NDArray | None
    status: Status
    iterations: int
    solve_time_s: float
    cuts: int = 0
    message: str = ""


def csc_pattern(shape: tuple[int, int], upper: bool = False) -> tuple[NDArray, NDArray]:
    """(rows, cols) of every entry of a dense matrix (its upper triangle with ``upper``), in
    the column-major order a csc matrix stores them: the fixed sparsity that OSQP and Clarabel
    are set up with, so that each step only updates the values."""
    if upper:
        rows, cols = np.triu_indices(shape[0])
    else:
        rows, cols = np.nonzero(np.ones(shape, dtype=bool))
    order = np.lexsort((rows, cols))
    return rows[order], cols[order]


def to_csc(M: NDArray, pattern: tuple[NDArray, NDArray]):
    """``M``'s entries at ``pattern`` as a scipy csc matrix (OSQP's and Clarabel's input;
    scipy.sparse is imported here, so a DAQP-only run does not pay for it at start-up)."""
    from scipy import sparse

    rows, cols = pattern
    return sparse.csc_matrix((M[rows, cols], (rows, cols)), shape=M.shape)


class QPBackend:
    """Base: sizes fixed at construction; :meth:`solve` takes the numbers of one problem.

    A backend implements :meth:`_solve` (set up on its first call, update afterwards)."""

    name = ""
    exact_ellipsoid = False

    def __init__(self, n: int, m: int, ellipsoid: bool) -> None:
        self.n, self.m, self.ellipsoid = n, m, ellipsoid

    def solve(self, qp: QPProblem, x_warm: NDArray | None = None) -> QPSolution:
        """Solve ``qp``, warm started from ``x_warm`` where the solver takes it; a returned
        point that breaks a constraint is refused (status FAILED, :func:`check_point`)."""
        return check_point(self._solve(qp, x_warm), qp)

    def _solve(self, qp: QPProblem, x_warm: NDArray | None) -> QPSolution:
        raise NotImplementedError


class DaqpBackend(QPBackend):
    """DAQP, dense dual active-set; one workspace reused, lazy rows and cuts in pre-allocated
    rows (module docstring)."""

    name = "daqp"
    exact_ellipsoid = True

    def __init__(self, n: int, m: int, ellipsoid: bool, max_iter: int | None = None,
                 lazy_slots: int | None = None, ldp_min_vars: int = LDP_MIN_VARS) -> None:
        super().__init__(n, m, ellipsoid)
        import daqp

        self._daqp = daqp
        self._cuts = MAX_CUTS if ellipsoid else 0
        self._max_iter = max_iter
        self._slots = None if lazy_slots is None else int(lazy_slots)  # None: by the rows
        self.ldp = n >= int(ldp_min_vars)  # DAQP gets the least-distance form (docstring)
        self._ws: _DaqpWorkspace | None = None  # set up at the first solve, from its rows
        self._full: _DaqpWorkspace | None = None  # every row: for a lazy-row overflow
        self.overflows = 0  # solves that needed more lazy rows than the slots (then all rows)
        # Whether the lazy rows pay (module docstring): the rows DAQP held per QP in the last
        # LAZY_WINDOW solves, beside the rows the whole problem would have held.
        self._held: deque[tuple[int, int]] = deque(maxlen=LAZY_WINDOW)
        self._held_sums = [0, 0]  # the window's sums (kept, not re-summed at every solve)
        self.lazy_rows = True
        self._whole_solves = 0  # solves with every row since the lazy rows were given up
        MPC_KERNELS.load()  # the bookkeeping kernels (mpc.qp.qp_kernels), now, not in a loop

    def _solve(self, qp: QPProblem, x_warm: NDArray | None) -> QPSolution:
        if self._ws is None:
            lazy = qp.lazy if qp.lazy is not None else slice(0, 0)
            self._ws = _DaqpWorkspace(self._daqp, self.n, self.m, lazy, self._slots,
                                      self._cuts, self._max_iter, self.ldp)
            self.lazy_rows = self._ws.slots > 0
        ws = self._ws
        if not self.lazy_rows:
            sol = self._whole().solve(qp)[0]
            # The active lazy rows still go into the prediction, for when they are tried again.
            ws.remember(qp, sol.x if sol.status.usable else None)
            self._whole_solves += 1
            if ws.slots > 0 and self._whole_solves >= LAZY_WINDOW:
                self.lazy_rows, self._whole_solves = True, 0
                self._held.clear()
                self._held_sums = [0, 0]
            return sol
        sol, spent = ws.solve(qp)
        held = ws.rounds * ws.rows
        if sol is None:  # lazy rows overflowed (or kept coming back): the whole problem
            self.overflows += 1
            sol, _ = self._whole().solve(qp)
            ws.remember(qp, sol.x if sol.status.usable else None)
            held += self._whole().rounds * self._whole().rows
            sol.solve_time_s += spent  # both attempts are the solve
            sol.message = (sol.message + "; " if sol.message else "") + "lazy rows overflowed"
        # The whole problem would have held its rows once per solve, and re-solved as often
        # for the ellipsoid's cuts (the same in both).
        whole = (1 + sol.cuts) * (self.m + self._cuts)
        sums = self._held_sums
        if len(self._held) == LAZY_WINDOW:  # the oldest leaves the window
            old_held, old_whole = self._held[0]
            sums[0] -= old_held
            sums[1] -= old_whole
        self._held.append((held, whole))
        sums[0] += held
        sums[1] += whole
        if len(self._held) == LAZY_WINDOW and sums[0] > sums[1]:
            self.lazy_rows = False
        return sol

    def _whole(self) -> _DaqpWorkspace:
        """The workspace with every row (set up when first needed)."""
        if self._full is None:
            self._full = _DaqpWorkspace(self._daqp, self.n, self.m, slice(0, 0), 0,
                                        self._cuts, self._max_iter, self.ldp)
        return self._full


class _DaqpWorkspace:
    """One DAQP model and its rows: the problem's eager rows (all but ``lazy``, a range of
    row indices), ``slots`` rows for lazy rows, ``cuts`` rows for ellipsoid cuts."""

    def __init__(self, daqp, n: int, m: int, lazy: slice, slots: int | None, cuts: int,
                 max_iter: int | None, ldp: bool = False) -> None:
        self.n, self.cuts, self.max_iter = n, cuts, max_iter
        self.lazy = (int(lazy.start or 0), int(lazy.stop or 0))
        n_lazy = max(self.lazy[1] - self.lazy[0], 0)
        if slots is None:  # a sixth of the lazy rows, within the bounds (constants' comment)
            slots = min(max(n_lazy // 6, LAZY_SLOTS_MIN), LAZY_SLOTS)
        self.slots = min(slots, n_lazy)
        self.rows = m - n_lazy + self.slots + cuts  # DAQP's rows, each costing every update
        self.model = daqp.Model()
        self.set_up = False
        self.A = np.zeros((self.rows, n))
        self.bu = np.full(n + self.rows, DAQP_INF)
        self.bl = np.full(n + self.rows, -DAQP_INF)
        self.sense = np.zeros(n + self.rows, dtype=np.int32)
        # The least-distance form (module docstring): DAQP's rows are R^-1 (the box, bounds
        # bl[:n], bu[:n]) and A R^-1, its Hessian the identity.
        self.ldp = ldp
        if self.ldp:
            self.M = np.zeros((n + self.rows, n))
            self.eye = np.eye(n)
            self.Rinv = np.eye(n)
            self.ft = np.zeros(n)
        # The lazy rows active at the last LAZY_MEMORY solves, newest last (the prediction).
        self.recent: deque[NDArray] = deque(maxlen=LAZY_MEMORY)
        self._recent_rows = 0  # how many rows ``recent`` holds (none: nothing predicted)
        self.added = 0
        self.rounds = 0  # DAQP solves of the last QP (re-solves after added rows or cuts)
        self._lazy_all = np.arange(self.lazy[0], self.lazy[1], dtype=np.int64)
        self._found = np.zeros(max(n_lazy, 1), dtype=np.int64)
        self._amount = np.zeros(max(n_lazy, 1))

    def predicted(self, shift: NDArray | None) -> NDArray:
        """The lazy rows to start in the slots (module docstring): those active at the last
        LAZY_MEMORY solves, newest first, each followed by the row that takes its place one
        stage on (``shift``), without repeats, at most ``slots``."""
        if not self._recent_rows:
            return _NO_ROWS
        out: list[int] = []
        seen: set[int] = set()
        for rows in reversed(self.recent):
            for r in rows.tolist():
                cand = (r, int(shift[r])) if shift is not None else (r,)
                for c in cand:
                    if c >= 0 and c not in seen:
                        seen.add(c)
                        out.append(c)
        return np.asarray(out[: self.slots], dtype=np.int64)

    def _record(self, rows: NDArray) -> None:
        """The lazy rows active at the latest solve, into ``recent``."""
        if len(self.recent) == self.recent.maxlen:
            self._recent_rows -= len(self.recent[0])
        self.recent.append(rows)
        self._recent_rows += len(rows)

    def remember(self, qp: QPProblem, x: NDArray | None) -> None:
        """Record the lazy rows active at ``x`` (a solution with every row; None: none)."""
        if not len(self._lazy_all):
            return
        if x is None:
            self._record(_NO_ROWS)
            return
        na = qp_kernels.active_rows(qp.C, qp.lo, qp.up, np.ascontiguousarray(x, dtype=float),
                                    self._lazy_all, LAZY_TOL, self._found)
        self._record(self._found[:na].copy())

    def solve(self, qp: QPProblem) -> tuple[QPSolution | None, float]:
        """``_solve``, with BLAS held to one thread in the least-distance form: the
        factorisation is LAPACK's there, and OpenBLAS's threads on matrices this small cost
        10 times the work (5 ms instead of 0.06 for R^-1 times the rows at n = 164, measured
        inside the compensator on a 2-core machine)."""
        if not self.ldp:
            return self._solve(qp)
        with one_thread("blas"):
            return self._solve(qp)

    def _solve(self, qp: QPProblem) -> tuple[QPSolution | None, float]:
        """The eager rows, then the predicted lazy rows, any violated lazy row added to a slot
        and any ellipsoid cut, re-solved until none is violated; and the time spent (s), from
        the solver's set-up or update on (filling the workspace left out, as before the lazy
        rows). The solution is None when the violated lazy rows overflow."""
        ell, n = qp.ell, self.n
        A, bu, bl, model = self.A, self.bu, self.bl, self.model
        lo_l, hi_l = self.lazy
        me = qp_kernels.fill_daqp(qp.C, qp.lo, qp.up, qp.lb, qp.ub, lo_l, hi_l, DAQP_INF,
                                  A, bl, bu)
        # The lazy rows predicted active start in their slots (the next QP is close).
        slotted = self.predicted(qp.lazy_shift) if self.slots else _NO_ROWS
        k = len(slotted)
        if k:
            qp_kernels.put_rows(qp.C, qp.lo, qp.up, slotted, me, DAQP_INF, A, bl, bu)
        t0 = time.perf_counter()
        if self.ldp:
            if not self._factor(qp):
                dt = time.perf_counter() - t0
                return QPSolution(None, Status.FAILED, 0, dt,
                                  message="the Hessian is not positive definite"), dt
            H, f, rows = self.eye, self.ft, self.M
        else:
            H, f, rows = qp.H, qp.f, A
        if not self.set_up:
            # DAQP's presolve can refuse a problem at setup (an infeasible one, say); the
            # workspace is then not set up, so the next call sets it up again.
            flag = int(model.setup(H, f, rows, bu, bl, self.sense)[0])
            if flag < 0:
                dt = time.perf_counter() - t0
                return QPSolution(None, _daqp_status(flag), 0, dt,
                                  message=f"DAQP setup exit flag {flag}"), dt
            self.set_up = True
            if self.max_iter is not None:
                model.settings = {"iter_limit": int(self.max_iter)}
        elif self.ldp:  # the identity stays: nothing for DAQP to factorise
            model.update(f=f, A=rows, bupper=bu, blower=bl)
        else:
            model.update(H=H, f=f, A=rows, bupper=bu, blower=bl)
        x, _, flag, info = model.solve()
        x = self._primal(x)
        iters = int(info["iterations"])
        status = _daqp_status(flag)
        cuts = 0
        self.rounds = 1
        self.added = 0  # lazy rows added back in this solve
        cut_row = me + self.slots
        while status.usable:
            added = False
            if hi_l > lo_l:
                nv = qp_kernels.violated_rows(qp.C, qp.lo, qp.up, x, lo_l, hi_l, LAZY_TOL,
                                              self._found, self._amount)
                new = self._found[:nv]
                if nv and k:
                    # A slotted row still violated is one DAQP cannot meet (a row U does not
                    # reach, say): adding it again would not help; check_point judges x.
                    fresh = ~np.isin(new, slotted)
                    new, amount = new[fresh], self._amount[:nv][fresh]
                else:
                    amount = self._amount[:nv]
                nv = len(new)
                if nv and not np.all(np.any(qp.C[new] != 0.0, axis=1)):
                    # A violated row that no input reaches (all zeros): no point meets it.
                    status = Status.INFEASIBLE
                    break
                if nv:
                    new = new.copy()
                    if k + nv > self.slots:
                        # Free the slots of the rows not binding at x (the optimum so far
                        # does not change; each round raises the cost, so this ends), then
                        # the most violated first into the slots left.
                        order = np.argsort(-amount)
                        slotted = self._keep_binding(qp, x, slotted, me)
                        k = len(slotted)
                        if k == self.slots:
                            return None, time.perf_counter() - t0
                        new = new[order[: self.slots - k]]
                    qp_kernels.put_rows(qp.C, qp.lo, qp.up, new, me + k, DAQP_INF, A, bl, bu)
                    slotted = np.concatenate([slotted, new])
                    k += len(new)
                    self.added += len(new)
                    added = True
            if ell is not None and not added:
                # Kelley's cut (module docstring) into the next cut row, if one is left.
                row = cut_row + cuts if cuts < self.cuts else -1
                val = qp_kernels.ellipsoid_cut(ell.T, ell.c, ell.M, x, ELLIPSOID_TOL, A, bu,
                                               row, n)
                if val > 1.0 + ELLIPSOID_TOL:
                    if row < 0:
                        status = Status.INACCURATE  # the cut budget is spent
                        break
                    cuts += 1
                    added = True
            if not added:
                break
            if self.rounds > 4 * (self.slots + self.cuts) + 4:
                # Each round raises the cost, so in exact arithmetic the rounds end; a point
                # whose rows keep coming back (rounding) goes to the whole problem, counted.
                return None, time.perf_counter() - t0
            model.update(A=self._daqp_rows(), bupper=bu, blower=bl)
            x, _, flag, info = model.solve()
            x = self._primal(x)
            self.rounds += 1
            iters += int(info["iterations"])
            status = _daqp_status(flag)
        if hi_l > lo_l:
            if status.usable and k:
                na = qp_kernels.active_rows(qp.C, qp.lo, qp.up, x, slotted, LAZY_TOL,
                                            self._found)
                self._record(self._found[:na].copy())
            else:
                self._record(_NO_ROWS)
        dt = time.perf_counter() - t0
        sol = QPSolution(np.array(x) if status.usable else None, status, iters, dt, cuts)
        return sol, dt

    def _factor(self, qp: QPProblem) -> bool:
        """The least-distance form of ``qp`` (module docstring): H = R'R, R^-1 and R^-T f,
        and DAQP's rows from the workspace's. False when H is not positive definite."""
        try:
            R = sla.cholesky(qp.H, lower=False, check_finite=False)
        except np.linalg.LinAlgError:
            return False
        Rinv, info = sla.lapack.dtrtri(R, lower=0)
        if info != 0:
            return False
        self.Rinv = Rinv
        self.ft = sla.solve_triangular(R, qp.f, trans="T", check_finite=False)
        self.M[: self.n] = Rinv
        self._daqp_rows()
        return True

    def _daqp_rows(self) -> NDArray:
        """The rows DAQP is given: the workspace's, or in the least-distance form theirs
        times R^-1 (after every change to them)."""
        if not self.ldp:
            return self.A
        np.matmul(self.A, self.Rinv, out=self.M[self.n:])
        return self.M

    def _primal(self, v: NDArray) -> NDArray:
        """DAQP's point in the QP's variables (x = R^-1 v in the least-distance form)."""
        return self.Rinv @ v if self.ldp else v

    def _keep_binding(self, qp: QPProblem, x, slotted: NDArray, me: int) -> NDArray:
        """Keep in the slots only the lazy rows binding at x (moved to the first slots), the
        others emptied; returns those kept."""
        na = qp_kernels.active_rows(qp.C, qp.lo, qp.up, x, slotted, LAZY_TOL, self._found)
        kept = self._found[:na].copy()
        qp_kernels.put_rows(qp.C, qp.lo, qp.up, kept, me, DAQP_INF, self.A, self.bl, self.bu)
        free = slice(me + na, me + self.slots)
        self.A[free] = 0.0
        self.bu[self.n + free.start : self.n + free.stop] = DAQP_INF
        self.bl[self.n + free.start : self.n + free.stop] = -DAQP_INF
        return kept


_NO_ROWS = np.zeros(0, dtype=np.int64)  # no lazy rows (shared, read-only)
_NO_ROWS.flags.writeable = False


def _daqp_status(flag: int) -> Status:
    if flag > 0:
        return Status.OPTIMAL
    if flag == -1:
        return Status.INFEASIBLE
    if flag == -4:
        return Status.MAX_ITERATIONS
    return Status.FAILED


class OsqpBackend(QPBackend):
    """OSQP (ADMM), set up once with dense patterns, warm started from the shifted plan."""

    name = "osqp"
    exact_ellipsoid = False

    def __init__(
        self, n: int, m: int, ellipsoid: bool, eps: float = 1e-6, warm_starting: bool = True,
        check_termination: int = 25, max_iter: int = 20000, time_limit_s: float | None = None,
    ) -> None:
        if ellipsoid:
            raise ValueError("OSQP cannot take the terminal ellipsoid (a cone)")
        super().__init__(n, m, ellipsoid)
        import osqp

        self._osqp = osqp
        self._solver = None
        self._p_pat = csc_pattern((n, n), upper=True)
        self._eps = eps
        self._warm = warm_starting
        self._check = check_termination
        self._max_iter = int(max_iter)
        # A wall-clock cap (None: none). The LPV MPC sets half its control period: an ADMM that
        # has not converged by then has missed the tick. Tests leave it off, so that a busy
        # machine cannot change their result.
        self._time_limit = None if time_limit_s is None else float(time_limit_s)

    def _solve(self, qp: QPProblem, x_warm: NDArray | None) -> QPSolution:
        H, f, lb, ub, C, lo, up = qp.H, qp.f, qp.lb, qp.ub, qp.C, qp.lo, qp.up
        n = self.n
        A = np.vstack([np.eye(n), C])
        lo_all = np.concatenate([lb, lo])
        up_all = np.concatenate([ub, up])
        t0 = time.perf_counter()
        if self._solver is None:
            self._solver = self._osqp.OSQP()
            self._a_pat = csc_pattern(A.shape)
            cap = {} if self._time_limit is None else {"time_limit": self._time_limit}
            self._solver.setup(
                # Polishing stays off: OSQP's C core prints about it even with verbose off.
                to_csc(H, self._p_pat), f, to_csc(A, self._a_pat), lo_all, up_all,
                verbose=False, eps_abs=self._eps,
                eps_rel=self._eps, polishing=False, max_iter=self._max_iter,
                warm_starting=self._warm, check_termination=self._check, **cap,
            )
        else:
            self._solver.update(
                Px=H[self._p_pat], q=f, Ax=A[self._a_pat], l=lo_all, u=up_all,
            )
            if x_warm is not None and self._warm:
                self._solver.warm_start(x=x_warm)
        res = self._solver.solve(raise_error=False)  # the status is mapped below
        dt = time.perf_counter() - t0
        st = str(res.info.status).lower()
        if "inaccurate" in st:
            status = Status.INACCURATE
        elif "solved" in st:
            status = Status.OPTIMAL
        elif "infeasible" in st:
            status = Status.INFEASIBLE
        elif "maximum iterations" in st or "time limit" in st:
            status = Status.MAX_ITERATIONS
        else:
            status = Status.FAILED
        x = np.array(res.x) if status.usable else None
        return QPSolution(x, status, int(res.info.iter), dt, message=st)


class ClarabelBackend(QPBackend):
    """Clarabel (interior point); the terminal ellipsoid as an exact second-order cone."""

    name = "clarabel"
    exact_ellipsoid = True

    def __init__(self, n: int, m: int, ellipsoid: bool, max_iter: int | None = None) -> None:
        super().__init__(n, m, ellipsoid)
        self._max_iter = max_iter
        import clarabel

        self._cl = clarabel
        self._solver = None
        self._p_pat = csc_pattern((n, n), upper=True)

    def _solve(self, qp: QPProblem, x_warm: NDArray | None) -> QPSolution:
        H, f, lb, ub, C, lo, up = qp.H, qp.f, qp.lb, qp.ub, qp.C, qp.lo, qp.up
        n = self.n
        eye = np.eye(n)
        # Infinite bounds are structural (the same every step): keep only the finite rows.
        if self._solver is None:
            self._rows = [np.isfinite(v) for v in (ub, lb, up, lo)]
        k_ub, k_lb, k_up, k_lo = self._rows
        blocks = [eye[k_ub], -eye[k_lb], C[k_up], -C[k_lo]]
        b = [ub[k_ub], -lb[k_lb], up[k_up], -lo[k_lo]]
        cones = [self._cl.NonnegativeConeT(int(sum(int(k.sum()) for k in self._rows)))]
        if self.ellipsoid:
            T, c, M = qp.ell.T, qp.ell.c, qp.ell.M
            L = np.linalg.cholesky(M)
            blocks.append(np.vstack([np.zeros((1, n)), -L.T @ T]))
            b.append(np.concatenate([[1.0], L.T @ c]))
            cones.append(self._cl.SecondOrderConeT(1 + T.shape[0]))
        A = np.vstack(blocks)
        bb = np.concatenate(b)
        t0 = time.perf_counter()
        if self._solver is None:
            self._a_pat = csc_pattern(A.shape)
            settings = self._cl.DefaultSettings()
            settings.verbose = False
            settings.presolve_enable = False
            settings.input_sparse_dropzeros = False
            settings.tol_gap_abs = settings.tol_gap_rel = 1e-8
            settings.tol_feas = 1e-8
            if self._max_iter is not None:
                settings.max_iter = int(self._max_iter)
            self._solver = self._cl.DefaultSolver(
                to_csc(H, self._p_pat), f, to_csc(A, self._a_pat), bb, cones, settings)
        else:
            self._solver.update(P=H[self._p_pat], q=f, A=A[self._a_pat], b=bb)
        sol = self._solver.solve()
        dt = time.perf_counter() - t0
        s = str(sol.status)
        if s.endswith("AlmostSolved"):
            status = Status.INACCURATE
        elif s.endswith("Solved"):
            status = Status.OPTIMAL
        elif "Infeasible" in s:
            status = Status.INFEASIBLE
        elif "MaxIterations" in s or "MaxTime" in s:
            status = Status.MAX_ITERATIONS
        else:
            status = Status.FAILED
        x = np.array(sol.x) if status.usable else None
        return QPSolution(x, status, int(sol.iterations), dt, message=s)


# A returned point violating a constraint by more than this (scaled units: 1e-4 cm of lateral
# error, 1e-4 of T_s a) is refused: it catches a solver that ignored a constraint, not
# round-off. DAQP, for one, reports "optimal" when a constraint row that U cannot affect
# excludes zero, if the problem reaches it through an update rather than a setup.
FEASIBILITY_TOL = 1e-4


def check_point(sol: QPSolution, qp: QPProblem) -> QPSolution:
    """Refuse (status FAILED, with the violation) a usable solution that breaks a constraint
    (the terminal ellipsoid aside: each backend holds it to its own accuracy), or that is not
    finite."""
    if sol.x is None:
        return sol
    viol = qp_kernels.max_violation(qp.lb, qp.ub, qp.C, qp.lo, qp.up,
                                    np.asarray(sol.x, dtype=float))
    if viol > FEASIBILITY_TOL:
        return QPSolution(None, Status.FAILED, sol.iterations, sol.solve_time_s, sol.cuts,
                          f"the solver's point violates a constraint by {viol:.3g}")
    return sol


def make_backend(name: str, n: int, m: int, ellipsoid: bool, **options) -> QPBackend:
    if name == "daqp":
        return DaqpBackend(n, m, ellipsoid, **options)
    if name == "osqp":
        return OsqpBackend(n, m, ellipsoid, **options)
    if name == "clarabel":
        return ClarabelBackend(n, m, ellipsoid, **options)
    raise ValueError(f"unknown QP backend {name!r}; choose one of {', '.join(BACKENDS)}")
