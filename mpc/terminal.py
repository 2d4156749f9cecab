"""Terminal ingredients of the LPV MPC from LMIs (the paper's section 4, after Morato et al. 2023).

Error dynamics in scaled coordinates (eqs. 13-16), with the input deviation u~ = u - u_ref:

    e+ = A_z(rho) e + B_z u~,      A_z(rho) = S^-1 (A0 + A1 rho1 + A2 rho2) S,  B_z = S^-1 B.

Decision variables (Kothare-style, dilated, parameter-affine):
- G, a constant n x n matrix;
- Y(rho) = Y0 + rho1 Y1 + rho2 Y2, symmetric;
- W(rho) = W0 + rho1 W1 + rho2 W2, with gamma > 0 fixed.

From them:
- the terminal gain is K(rho) = W(rho) G^-1;
- the terminal cost is V(e) = e' P(rho) e with P(rho) = gamma Y(rho)^-1;
- the terminal set is {e : e' Y(rho)^-1 e <= 1}.

They are imposed at every vertex pair (rho, rho+ = rho + d) of the parameter box and of the box
of per-step parameter changes d. All the LMIs are affine in (rho, d), so the vertices suffice:

    [ alpha(G + G' - Y(rho))   (A_z G + B_z W)'   G' Q^1/2   W' R^1/2 ]
    [ A_z G + B_z W            Y(rho+)            0          0        ]  >= 0      (decrease)
    [ Q^1/2 G                  0                  gamma I    0        ]
    [ R^1/2 W                  0                  0          gamma I  ]

    [ u~max_j^2   W_j(rho)        ]
    [ W_j(rho)'   G + G' - Y(rho) ]  >= 0                   (input j within u~max_j on the set)

    Y(rho)_ii <= e_max,i^2                                  (the set inside the error box)

The objective maximises log det Y at the box centre. G' Y^-1 G >= G + G' - Y and a Schur
complement turn the first LMI into the decrease condition

    (A_z + B_z K)' P(rho+) (A_z + B_z K) - alpha P(rho) + Q + K' R K <= 0,

so V decreases by the stage cost (and contracts by alpha) along the terminal law. The set is
then invariant when the parameter moves within the boxes. The Delta-u limits are covered through
the input room (:func:`input_room`), and :func:`verify` measures the terminal law's Delta-u
on the set.

Solvers can report "optimal" for a point that is not feasible, so every result goes through
:func:`verify`. That check is plain numpy on a fine grid of (rho, rho+), independent of the
solver, and :func:`synthesize` refuses ingredients that fail it. The boxes come from the
reference (:func:`parameter_box`). This module does no file I/O: the cache lives in
``testbed``.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import NDArray

from mpc.models import B_EQ11, NX, Scaling, lpv_affine_terms, lpv_zoh
from mpc.params import MPCParams, check_consistency
from mpc.reference import Trajectory


class TerminalSynthesisError(RuntimeError):
    """The LMIs are infeasible, the solver failed, or the result does not pass the check."""


@dataclass(frozen=True)
class ParameterBox:
    """Range of the scheduling parameters and of their change per control period."""

    rho_min: tuple[float, float]
    rho_max: tuple[float, float]
    drho_max: tuple[float, float]

    @property
    def centre(self) -> NDArray:
        return 0.5 * (np.asarray(self.rho_min) + np.asarray(self.rho_max))

    def vertices(self) -> list[NDArray]:
        lo, hi = self.rho_min, self.rho_max
        return [np.array([a, b]) for a in (lo[0], hi[0]) for b in (lo[1], hi[1])]

    def change_vertices(self) -> list[NDArray]:
        d1, d2 = self.drho_max
        return [np.array([a, b]) for a in (-d1, d1) for b in (-d2, d2)]


def parameter_box(traj: Trajectory, params: MPCParams, margin: float = 1.1) -> ParameterBox:
    """The boxes the scheduling of eqs. (22)-(23) can reach on this reference.

    rho1 = v_r is the reference speed range. rho2 = kappa cos(e_psi)/(1 - kappa e_y) is bounded
    by the curvature range with |e_y| <= e_max (Assumption 2 keeps 1 - kappa e_y > 0). The
    per-period changes are the largest changes of v_r and kappa over the distance covered in one
    period, scaled like rho2, times ``margin``.
    """
    e_y = params.e_max[0]
    v = traj.v
    k = traj.kappa
    kmin, kmax = float(k.min()), float(k.max())
    r2_hi = max(kmax / (1.0 - kmax * e_y) if kmax > 0 else kmax, 0.0)
    r2_lo = min(kmin / (1.0 + kmin * e_y) if kmin < 0 else kmin, 0.0)
    s = np.arange(len(traj.x)) * traj.ds_m
    ahead = traj.sample(s + v * params.ts)
    dv = float(np.max(np.abs(ahead.v_mps - v)))
    gain = 1.0 / (1.0 - max(abs(kmin), abs(kmax)) * e_y)
    dk = float(np.max(np.abs(ahead.kappa_1pm - k))) * gain
    return ParameterBox(
        rho_min=(float(v.min()), r2_lo * margin),
        rho_max=(float(v.max()), r2_hi * margin),
        drho_max=(max(dv * margin, 1e-3), max(dk * margin, 1e-3)),
    )


@dataclass(frozen=True)
class TerminalIngredients:
    """Y(rho), W(rho), G and gamma (form "inverse_affine" of CONTRACT.md), and their check."""

    Y: tuple[NDArray, NDArray, NDArray]
    W: tuple[NDArray, NDArray, NDArray]
    G: NDArray
    gamma: float
    box: ParameterBox
    params: MPCParams
    u_tilde_max: NDArray
    checks: dict = field(default_factory=dict)

    def Y_at(self, rho: NDArray) -> NDArray:
        return self.Y[0] + rho[0] * self.Y[1] + rho[1] * self.Y[2]

    def W_at(self, rho: NDArray) -> NDArray:
        return self.W[0] + rho[0] * self.W[1] + rho[1] * self.W[2]

    def K_at(self, rho: NDArray) -> NDArray:
        """Terminal gain K(rho) = W(rho) G^-1 (u~ = K e, scaled error, eq. 11 input units)."""
        return np.linalg.solve(self.G.T, self.W_at(rho).T).T

    def P_at(self, rho: NDArray) -> NDArray:
        """Terminal cost matrix P(rho) = gamma Y(rho)^-1 (eq. 21)."""
        return self.gamma * np.linalg.inv(self.Y_at(rho))

    def Pset_at(self, rho: NDArray) -> NDArray:
        """Terminal set {e : e' Pset e <= 1}, Pset = Y(rho)^-1 (eq. 17, last line)."""
        return np.linalg.inv(self.Y_at(rho))

    def to_dict(self) -> dict:
        """The contract's JSON form (CONTRACT.md, "Terminal ingredients file")."""
        p = self.params
        return {
            "wheelbase_m": p.wheelbase_m,
            "control_period_s": p.ts,
            "scaling": list(p.scaling),
            "alpha": p.alpha,
            "rho_min": list(self.box.rho_min),
            "rho_max": list(self.box.rho_max),
            "drho_max": list(self.box.drho_max),
            "Q": p.Q.tolist(),
            "R": p.R.tolist(),
            "form": "inverse_affine",
            "Y": [y.tolist() for y in self.Y],
            "gamma": self.gamma,
            "W": [w.tolist() for w in self.W],
            "G": self.G.tolist(),
            "u_tilde_max": self.u_tilde_max.tolist(),
            "checks": self.checks,
        }

    @classmethod
    def from_dict(cls, d: dict, params: MPCParams) -> TerminalIngredients:
        box = ParameterBox(tuple(d["rho_min"]), tuple(d["rho_max"]), tuple(d["drho_max"]))
        return cls(
            Y=tuple(np.array(y) for y in d["Y"]),
            W=tuple(np.array(w) for w in d["W"]),
            G=np.array(d["G"]),
            gamma=float(d["gamma"]),
            box=box,
            params=params,
            u_tilde_max=np.array(d["u_tilde_max"]),
            checks=d.get("checks", {}),
        )


def prediction_model(params: MPCParams, rho1: float, rho2: float) -> tuple[NDArray, NDArray]:
    """A_z(rho), B_z(rho) of the model the MPC predicts with (params.discretisation)."""
    sc = Scaling(params.scaling)
    if params.discretisation == "zoh":
        a, b = lpv_zoh(rho1, rho2, params.ts, params.wheelbase_m)
        return sc.A(a), sc.B(b)
    (a0, a1, a2), bz = scaled_system(params)
    return a0 + rho1 * a1 + rho2 * a2, bz


def scaled_system(params: MPCParams) -> tuple[tuple[NDArray, NDArray, NDArray], NDArray]:
    """(A0_z, A1_z, A2_z) and B_z of the scaled error dynamics (eqs. 11, 13-14)."""
    sc = Scaling(params.scaling)
    a0, a1, a2 = lpv_affine_terms(params.ts, params.wheelbase_m)
    return (sc.A(a0), sc.A(a1), sc.A(a2)), sc.B(B_EQ11)


def input_room(traj: Trajectory, params: MPCParams) -> NDArray:
    """u~max, what the terminal law may use of each input (eq. 11 units).

    It is the smaller of two rooms:
    - u_max - max |u_ref|, so that u = u_ref + K e stays within the input limits;
    - (du_max - max |Delta u_ref|) / 2, so that the terminal law's Delta-u is covered too, by
      the triangle inequality: |K(rho+) e+ - K(rho) e| <= |K(rho+) e+| + |K(rho) e| <= 2 u~max,
      because e and e+ both lie in their terminal sets.
    """
    env = check_consistency(traj, params)
    ts = params.ts
    u_ref = np.array([env.a_ref_max, env.w_ref_max]) * ts
    s = np.arange(len(traj.x)) * traj.ds_m
    now, ahead = traj.sample(s), traj.sample(s + traj.v * ts)
    L = params.wheelbase_m
    a_now, a_next = now.a_mps2, ahead.a_mps2
    w_now = L * now.dkappa_1pm2 * now.v_mps
    w_next = L * ahead.dkappa_1pm2 * ahead.v_mps
    du_ref = np.array([np.abs(a_next - a_now).max(), np.abs(w_next - w_now).max()]) * ts
    return np.minimum(np.asarray(params.u_max) - u_ref, 0.5 * (np.asarray(params.du_max) - du_ref))


def inputs_key(traj: Trajectory, params: MPCParams) -> str:
    """A hash of everything the synthesis depends on (for a cache kept outside ``mpc``)."""
    box = parameter_box(traj, params)
    blob = json.dumps(
        {"params": asdict(params), "box": asdict(box),
         "u_tilde_max": input_room(traj, params).tolist(), "version": 1},
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def synthesize(
    traj: Trajectory,
    params: MPCParams,
    box: ParameterBox | None = None,
    u_tilde_max: NDArray | None = None,
) -> TerminalIngredients:
    """Solve the LMIs of the module docstring with cvxpy + Clarabel, then :func:`verify`."""
    import cvxpy as cp

    box = box or parameter_box(traj, params)
    ut = input_room(traj, params) if u_tilde_max is None else np.asarray(u_tilde_max)
    if np.any(ut <= 0):
        raise TerminalSynthesisError(f"no input room for the terminal law: u~max = {ut}")
    (a0, a1, a2), bz = scaled_system(params)
    n, m = NX, bz.shape[1]
    gam = params.gamma
    qh = np.sqrt(params.Q)
    rh = np.sqrt(params.R)
    emax = params.e_max_scaled
    G = cp.Variable((n, n))
    Ys = [cp.Variable((n, n), symmetric=True) for _ in range(3)]
    Ws = [cp.Variable((m, n)) for _ in range(3)]

    def Y(r):
        return Ys[0] + r[0] * Ys[1] + r[1] * Ys[2]

    def W(r):
        return Ws[0] + r[0] * Ws[1] + r[1] * Ws[2]

    cons = []
    eps = 1e-6
    # The LMIs are solved on eq. (11) with a slightly stronger contraction than alpha, so that
    # the result also passes the check on the exact (ZOH) prediction model, whose A and B
    # differ from eq. (11)'s by O(T^2) terms.
    alpha_lmi = params.alpha - (0.01 if params.discretisation == "zoh" else 0.0)
    for r in box.vertices():
        a = a0 + r[0] * a1 + r[1] * a2
        yr, wr = Y(r), W(r)
        cons.append(yr >> eps * np.eye(n))
        gg = G + G.T - yr
        for d in box.change_vertices():
            yp = Y(r + d)
            acl = a @ G + bz @ wr
            lmi = cp.bmat([
                [alpha_lmi * gg, acl.T, G.T @ qh, wr.T @ rh],
                [acl, yp, np.zeros((n, n)), np.zeros((n, m))],
                [qh @ G, np.zeros((n, n)), gam * np.eye(n), np.zeros((n, m))],
                [rh @ wr, np.zeros((m, n)), np.zeros((m, n)), gam * np.eye(m)],
            ])
            cons.append(0.5 * (lmi + lmi.T) >> 0)
        for j in range(m):
            wj = wr[j : j + 1, :]
            blk = cp.bmat([[np.array([[ut[j] ** 2]]), wj], [wj.T, gg]])
            cons.append(0.5 * (blk + blk.T) >> 0)
        for i in range(n):
            cons.append(yr[i, i] <= emax[i] ** 2)
    prob = cp.Problem(cp.Maximize(cp.log_det(Y(box.centre))), cons)
    try:
        with warnings.catch_warnings():
            # cvxpy warns on "optimal_inaccurate"; the status is kept and verify() decides.
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        raise TerminalSynthesisError(f"the LMI solver failed: {exc}") from None
    if prob.status not in ("optimal", "optimal_inaccurate") or G.value is None:
        raise TerminalSynthesisError(f"the LMIs are {prob.status}")
    ing = TerminalIngredients(
        Y=tuple(np.array(y.value) for y in Ys),
        W=tuple(np.array(w.value) for w in Ws),
        G=np.array(G.value),
        gamma=gam,
        box=box,
        params=params,
        u_tilde_max=ut,
    )
    checks = verify(ing)
    ing = TerminalIngredients(**{**ing.__dict__, "checks": checks})
    if not checks["passed"]:
        raise TerminalSynthesisError(
            f"the LMI solution ({prob.status}) fails the a-posteriori check: {checks['failed']}"
        )
    return ing


def verify(ing: TerminalIngredients, grid: int = 9, change_grid: int = 5) -> dict:
    """Check the ingredients in plain numpy on a grid of (rho, rho+ = rho + d).

    On every grid pair: Y(rho) > 0; the decrease condition's largest eigenvalue <= 0
    (relative tolerance 1e-7 of ||alpha P||, for the solver's accuracy); each input of the
    terminal law within u~max on the set, sqrt(K_j Y K_j') <= u~max_j; the set inside the error
    box, Y_ii <= e_max,i^2. Also reports the largest Delta-u of the terminal law over the set,
    max |K_j(rho+) (A + B K(rho)) e - K_j(rho) e| = sqrt(M_j Y M_j'), against the Delta-u
    limits less the reference's own change.
    """
    p = ing.params
    box = ing.box
    lo, hi = np.asarray(box.rho_min), np.asarray(box.rho_max)
    dm = np.asarray(box.drho_max)
    r1 = np.linspace(lo[0], hi[0], grid)
    r2 = np.linspace(lo[1], hi[1], grid)
    d1 = np.linspace(-dm[0], dm[0], change_grid)
    d2 = np.linspace(-dm[1], dm[1], change_grid)
    emax2 = p.e_max_scaled**2
    worst = {
        "decrease": -np.inf, "input": 0.0, "state": 0.0, "du": np.zeros(2), "min_eig_Y": np.inf,
    }
    failed: list[str] = []
    n_pairs = 0
    for x1 in r1:
        for x2 in r2:
            rho = np.array([x1, x2])
            yr = ing.Y_at(rho)
            ev = np.linalg.eigvalsh(0.5 * (yr + yr.T))
            worst["min_eig_Y"] = min(worst["min_eig_Y"], float(ev[0]))
            if ev[0] <= 0:
                failed.append(f"Y not positive definite at rho={rho.tolist()}")
                continue
            k = ing.K_at(rho)
            pr = ing.gamma * np.linalg.inv(yr)
            a_r, b_r = prediction_model(p, x1, x2)
            acl = a_r + b_r @ k
            stage = p.Q + k.T @ p.R @ k
            for j in range(k.shape[0]):
                worst["input"] = max(
                    worst["input"], float(np.sqrt(k[j] @ yr @ k[j]) / ing.u_tilde_max[j])
                )
            worst["state"] = max(worst["state"], float(np.max(np.diag(yr) / emax2)))
            for y1 in d1:
                for y2 in d2:
                    rp = rho + np.array([y1, y2])
                    yp = ing.Y_at(rp)
                    if np.linalg.eigvalsh(0.5 * (yp + yp.T))[0] <= 0:
                        failed.append(f"Y not positive definite at rho+={rp.tolist()}")
                        continue
                    pp = ing.gamma * np.linalg.inv(yp)
                    mdec = acl.T @ pp @ acl - p.alpha * pr + stage
                    lam = float(np.linalg.eigvalsh(0.5 * (mdec + mdec.T))[-1])
                    rel = lam / float(np.linalg.norm(p.alpha * pr, 2))
                    worst["decrease"] = max(worst["decrease"], rel)
                    kp = ing.K_at(rp)
                    mdu = kp @ acl - k
                    for j in range(mdu.shape[0]):
                        worst["du"][j] = max(worst["du"][j], float(np.sqrt(mdu[j] @ yr @ mdu[j])))
                    n_pairs += 1
    tol = 1e-7
    if worst["decrease"] > tol:
        failed.append(f"decrease condition violated (largest eigenvalue {worst['decrease']:.2e} "
                      f"of ||alpha P||)")
    if worst["input"] > 1.0 + 1e-6:
        failed.append(f"terminal law exceeds u~max by a factor {worst['input']:.4f}")
    if worst["state"] > 1.0 + 1e-6:
        failed.append(f"terminal set leaves the error box by a factor {worst['state']:.4f}")
    du_room = np.asarray(p.du_max)
    du_ok = bool(np.all(worst["du"] <= du_room * (1 + 1e-6)))
    if not du_ok:
        failed.append(f"terminal law's Delta-u {worst['du'].tolist()} exceeds {list(p.du_max)}")
    return {
        "grid_points": n_pairs,
        "max_decrease_eig": worst["decrease"],
        "max_input_ratio": worst["input"],
        "max_state_ratio": worst["state"],
        "min_eig_Y": worst["min_eig_Y"],
        "terminal_du_max": worst["du"].tolist(),
        "du_max": list(p.du_max),
        "du_within_limits": du_ok,
        "passed": not failed,
        "failed": "; ".join(dict.fromkeys(failed)),
    }
