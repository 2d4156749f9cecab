"""Terminal ingredients of the LPV MPC from LMIs (the paper's section 4, after Morato et al. 2023).

Error dynamics in scaled coordinates (eqs. 13-16), with the input deviation u~ = u - u_ref:

    e+ = A_z(rho) e + B_z(rho) u~

with (A_z, B_z) the model the MPC predicts with (:mod:`mpc.lpv.prediction`, the one place that
chooses the discretisation for the controller and for this synthesis): eq. (11) as printed
(``"euler"``: A_z = S^-1 (A0 + A1 rho1 + A2 rho2) S, B_z = S^-1 B), or the exact discretisation
of eq. (10) with rho frozen over the period (``"zoh"``, :func:`mpc.models.lpv_zoh`).

Decision variables (Kothare-style, dilated, parameter-affine):
- G, a constant n x n matrix;
- Y(rho) = Y0 + rho1 Y1 + rho2 Y2, symmetric;
- W(rho) = W0 + rho1 W1 + rho2 W2, with gamma > 0 fixed.

From them:
- the terminal gain is K(rho) = W(rho) G^-1;
- the terminal cost is V(e) = e' P(rho) e with P(rho) = gamma Y(rho)^-1 (eq. 21);
- the terminal set is {e : e' Y(rho)^-1 e <= 1} (eq. 17, last line).

The LMIs, at a parameter rho and every rho+ it can reach in one period:

    [ alpha(G + G' - Y(rho))   (A_z G + B_z W)'   G' Q^1/2   W' R^1/2 ]
    [ A_z G + B_z W            Y(rho+)            0          0        ]  >= 0      (decrease)
    [ Q^1/2 G                  0                  gamma I    0        ]
    [ R^1/2 W                  0                  0          gamma I  ]

    [ u~max_j^2   W_j(rho)        ]
    [ W_j(rho)'   G + G' - Y(rho) ]  >= 0                   (input j within u~max_j on the set)

    Y(rho)_ii <= e_max,i^2                                  (the set inside the error box)

G' Y^-1 G >= G + G' - Y and a Schur complement turn the first LMI into the decrease condition

    (A_z + B_z K)' P(rho+) (A_z + B_z K) - alpha P(rho) + Q + K' R K <= 0,

so V decreases by the stage cost (and contracts by alpha) along the terminal law, and the set is
invariant while rho moves within its box by at most its per-period change.

**Where they are imposed.** The pairs (rho, rho+) are those of the box with |rho+ - rho| <=
drho: per axis a hexagon, whose vertices have rho at the ends or one change in from them
(:meth:`mpc.envelope.ParameterBox.axis_points`). For a fixed rho the decrease condition is
convex in rho+ (Y -> Y^-1 is operator convex and Y is affine), so the corners of rho+'s
reachable box suffice (:meth:`~mpc.envelope.ParameterBox.successors`). With ``"euler"`` every
LMI is affine in (rho, rho+) jointly, and those points make the synthesis exact. With ``"zoh"``
A_z and B_z are polynomial in rho, so the LMIs are imposed on a grid of rho that includes those
points, and the numpy check (:func:`verify`) covers a finer grid.

**Margins.** The solver's answer sits on the edge of the constraints it meets, so it would fail
an exact check by rounding. The LMIs are solved with a stated margin (:data:`MARGIN`): alpha
less ``alpha``, u~max and e_max scaled by ``1 - bounds``, Y(rho) >= ``min_eig`` I. The check
then holds the result to the true bounds.

Solvers can report "optimal" for a point that is not feasible, so every result goes through
:func:`verify`: plain numpy, independent of the solver. :func:`synthesize` refuses what fails
it. The box and the input room come from the operating envelope (:mod:`mpc.envelope`), once
per parameter set; this module does no file I/O (the shipped certificates and the cache live in
``testbed``).
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from dataclasses import asdict, dataclass, field, replace
from itertools import product

import numpy as np
from numpy.typing import NDArray

from mpc.envelope import OperatingEnvelope, ParameterBox, envelope_for
from mpc.lpv import qp_build
from mpc.lpv.prediction import prediction_model, scaled_system
from mpc.models import B_EQ11, NX, Scaling
from mpc.params import MPCParams

__all__ = ["MARGIN", "CertificateError", "ParameterBox", "TerminalIngredients",
           "TerminalSynthesisError", "certificate_key", "synthesize", "verify"]

# Bump when the synthesis or the check changes what a certificate means (keys change with it).
SYNTHESIS_VERSION = 2
# Synthesis margins (module docstring): 0.005 off alpha, 1 % off u~max and e_max, Y >= 1e-6 I.
MARGIN = {"alpha": 0.005, "bounds": 0.01, "min_eig": 1e-6}
# The numpy check's tolerances: floating-point rounding only, relative to the quantity checked.
CHECK_TOL = 1e-9
ZOH_SYNTHESIS_GRID = 7  # evenly spaced rho points per axis for the "zoh" LMIs (plus the vertices)
CHECK_GRID = 17  # and for the check


class TerminalSynthesisError(RuntimeError):
    """The LMIs are infeasible, the solver failed, or the result does not pass the check."""


class CertificateError(ValueError):
    """A certificate (a JSON dict) that is malformed: wrong keys, shapes, types or values."""


def _model_description(params: MPCParams) -> dict:
    """The model a certificate is for, in its own words (docs/contract.md, "Terminal
    ingredients")."""
    sc = Scaling(params.scaling)
    if params.discretisation == "euler":
        (a0, a1, a2), bz = scaled_system(params)
        return {"A0": a0.tolist(), "A1": a1.tolist(), "A2": a2.tolist(), "B": bz.tolist()}
    ac1 = np.zeros((NX, NX))
    ac1[0, 1], ac1[1, 3] = 1.0, 1.0 / params.wheelbase_m
    ac2 = np.zeros((NX, NX))
    ac2[1, 2] = -1.0
    return {"Ac1": sc.A(ac1).tolist(), "Ac2": sc.A(ac2).tolist(), "Bc": sc.B(B_EQ11).tolist(),
            "zoh_formula": "de/dt = Ac e + Bc (a, w_delta) with Ac = rho1 Ac1 + rho2 Ac2 frozen "
                           "over the period; e+ = A e + B u with u = T (a, w_delta): "
                           "A = I + T Ac + T^2/2 Ac^2, B = (I + T/2 Ac + T^2/6 Ac^2) Bc "
                           "(exact: Ac is nilpotent, Ac^3 = 0)"}


# The parameters a certificate depends on (the others shape only the MPC's cost and QP).
# The LMI solves tried in turn, (label, Clarabel settings) (synthesize).
SOLVER_ATTEMPTS = (("with equilibration", {}),
                   ("without equilibration", {"equilibrate_enable": False}))
SYNTHESIS_FIELDS = ("ts", "scaling", "q", "r", "alpha", "gamma", "e_max", "u_max", "du_max",
                    "wheelbase_m", "discretisation")


def certificate_key(params: MPCParams, box: ParameterBox, u_tilde_max: NDArray) -> str:
    """A hash of everything a certificate depends on: the parameters the synthesis reads, the
    box, the input room, the margins and the synthesis version."""
    used = {k: v for k, v in asdict(params).items() if k in SYNTHESIS_FIELDS}
    blob = json.dumps(
        {"params": used, "box": asdict(box),
         "u_tilde_max": [round(float(u), 15) for u in u_tilde_max], "margin": MARGIN,
         "version": SYNTHESIS_VERSION},
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class TerminalIngredients:
    """Y(rho), W(rho), G and gamma (form "inverse_affine" of the contract), and their check."""

    Y: tuple[NDArray, NDArray, NDArray]
    W: tuple[NDArray, NDArray, NDArray]
    G: NDArray
    gamma: float
    box: ParameterBox
    params: MPCParams
    u_tilde_max: NDArray
    checks: dict = field(default_factory=dict)
    envelope: OperatingEnvelope | None = None

    def __post_init__(self) -> None:
        # Y and W stacked once, contiguous, for the compiled affine form (qp_build).
        object.__setattr__(self, "_Ys", np.ascontiguousarray(np.asarray(self.Y, dtype=float)))
        object.__setattr__(self, "_Ws", np.ascontiguousarray(np.asarray(self.W, dtype=float)))

    def Y_at(self, rho: NDArray) -> NDArray:
        """Y(rho) = Y0 + rho1 Y1 + rho2 Y2 (scaled units), rho not clipped."""
        out = np.empty(self._Ys.shape[1:])
        qp_build.affine_in_rho(self._Ys, float(rho[0]), float(rho[1]), out)
        return out

    def W_at(self, rho: NDArray) -> NDArray:
        """W(rho) = W0 + rho1 W1 + rho2 W2 (scaled units), rho not clipped."""
        out = np.empty(self._Ws.shape[1:])
        qp_build.affine_in_rho(self._Ws, float(rho[0]), float(rho[1]), out)
        return out

    def K_at(self, rho: NDArray) -> NDArray:
        """Terminal gain K(rho) = W(rho) G^-1 (u~ = K e, scaled error, eq. 11 input units)."""
        return np.linalg.solve(self.G.T, self.W_at(rho).T).T

    def P_at(self, rho: NDArray) -> NDArray:
        """Terminal cost matrix P(rho) = gamma Y(rho)^-1 (eq. 21)."""
        return self.gamma * np.linalg.inv(self.Y_at(rho))

    @property
    def key(self) -> str:
        return certificate_key(self.params, self.box, self.u_tilde_max)

    def to_dict(self) -> dict:
        """The contract's JSON form: the ingredients with their conventions and model."""
        p = self.params
        return {
            "params": p.name,
            "key": self.key,
            "input_units": "per_period",
            "input_units_note": "u = T_s (a, w_delta): eq. (11)'s B with ones; physical "
                                "(a, w_delta) = u / T_s",
            "discretisation": p.discretisation,
            **_model_description(p),
            "wheelbase_m": p.wheelbase_m,
            "control_period_s": p.ts,
            "scaling": list(p.scaling),
            "alpha": p.alpha,
            "rho_min": list(self.box.rho_min),
            "rho_max": list(self.box.rho_max),
            "drho_max": list(self.box.drho_max),
            "envelope": self.envelope.as_dict() if self.envelope is not None else None,
            "Q": p.Q.tolist(),
            "R": p.R.tolist(),
            "e_max_scaled": p.e_max_scaled.tolist(),
            "form": "inverse_affine",
            "Y": [y.tolist() for y in self.Y],
            "gamma": self.gamma,
            "W": [w.tolist() for w in self.W],
            "G": self.G.tolist(),
            "u_tilde_max": self.u_tilde_max.tolist(),
            "margin": MARGIN,
            "version": SYNTHESIS_VERSION,
            "checks": self.checks,
        }

    @classmethod
    def from_dict(cls, d: object, params: MPCParams) -> TerminalIngredients:
        """Read the contract's JSON form for ``params``; :class:`CertificateError` names what is
        wrong (keys, shapes, types, non-finite or implausible values). It does not check the
        decrease condition: :func:`verify` does."""
        if not isinstance(d, dict):
            raise CertificateError(f"a certificate is a JSON object, not {type(d).__name__}")

        def arr(key: str, shape: tuple[int, ...]) -> NDArray:
            if key not in d:
                raise CertificateError(f"missing key {key!r}")
            try:
                a = np.array(d[key], dtype=float)
            except (TypeError, ValueError):
                raise CertificateError(f"{key!r} is not an array of numbers") from None
            if a.shape != shape:
                raise CertificateError(f"{key!r} has shape {a.shape}, expected {shape}")
            if not np.all(np.isfinite(a)):
                raise CertificateError(f"{key!r} has non-finite entries")
            return a

        if d.get("form") != "inverse_affine":
            raise CertificateError(f"form {d.get('form')!r} is not 'inverse_affine'")
        Y = arr("Y", (3, NX, NX))
        W = arr("W", (3, 2, NX))
        G = arr("G", (NX, NX))
        gamma = arr("gamma", ())
        ut = arr("u_tilde_max", (2,))
        lo, hi, dm = arr("rho_min", (2,)), arr("rho_max", (2,)), arr("drho_max", (2,))
        if not float(gamma) > 0.0:
            raise CertificateError(f"gamma {float(gamma)} is not positive")
        if np.any(ut <= 0.0) or np.any(hi < lo) or np.any(dm <= 0.0):
            raise CertificateError("u_tilde_max, the rho box or its changes are not positive")
        for k in range(3):
            if not np.allclose(Y[k], Y[k].T, rtol=0.0, atol=1e-9 * max(1.0, np.abs(Y[k]).max())):
                raise CertificateError(f"Y[{k}] is not symmetric")
        if abs(np.linalg.det(G)) < 1e-300 or np.linalg.cond(G) > 1e12:
            raise CertificateError("G is singular")
        checks = d.get("checks", {})
        box = ParameterBox(tuple(lo.tolist()), tuple(hi.tolist()), tuple(dm.tolist()))
        env = d.get("envelope")
        envelope = None
        if isinstance(env, dict):
            try:
                envelope = OperatingEnvelope(**env)
            except TypeError:
                raise CertificateError("'envelope' has unknown or missing fields") from None
        return cls(Y=tuple(Y), W=tuple(W), G=G, gamma=float(gamma), box=box, params=params,
                   u_tilde_max=ut, checks=checks if isinstance(checks, dict) else {},
                   envelope=envelope)


def _rho_points(box: ParameterBox, params: MPCParams, grid: int) -> list[NDArray]:
    """The rho points of the synthesis (module docstring, "Where they are imposed")."""
    n = 0 if params.discretisation == "euler" else grid
    return [np.array(r) for r in product(box.axis_points(0, n), box.axis_points(1, n))]


def synthesize(
    params: MPCParams,
    box: ParameterBox | None = None,
    u_tilde_max: NDArray | None = None,
    envelope: OperatingEnvelope | None = None,
) -> TerminalIngredients:
    """Solve the LMIs of the module docstring with cvxpy + Clarabel, then :func:`verify`.

    The box and the input room default to those of the parameters' operating envelope
    (:func:`mpc.envelope.envelope_for`).
    """
    import cvxpy as cp

    if box is None or u_tilde_max is None:
        envelope = envelope or envelope_for(params)
    box = box or envelope.parameter_box()
    ut = envelope.input_room(params) if u_tilde_max is None else np.asarray(u_tilde_max, float)
    if np.any(ut <= 0):
        raise TerminalSynthesisError(f"no input room for the terminal law: u~max = {ut}")
    n, m = NX, 2
    gam = params.gamma
    # Solved in normalised coordinates, for the solver's conditioning (the scaled errors span
    # 1e-1 to 1e1 and rho2 spans +-5): errors in units of e_max (T), inputs in units of u~max
    # (U), rho in units of the box's half-widths about its centre. Each LMI below is the
    # original one by a congruence with diag(T, T, I, I) (resp. diag(u~max_j, T)), so nothing
    # changes but the numbers the solver sees; the result is mapped back after the solve.
    t = params.e_max_scaled
    qh = np.sqrt(params.Q) * t[None, :]
    rh = np.sqrt(params.R) * ut[None, :]
    shrink = 1.0 - MARGIN["bounds"]
    alpha = params.alpha - MARGIN["alpha"]
    centre = box.centre
    half = 0.5 * (np.asarray(box.rho_max) - np.asarray(box.rho_min))
    half = np.where(half > 0.0, half, 1.0)
    G = cp.Variable((n, n))
    Ys = [cp.Variable((n, n), symmetric=True) for _ in range(3)]
    Ws = [cp.Variable((m, n)) for _ in range(3)]

    def unit(r):
        return (np.asarray(r) - centre) / half

    def Y(r):
        q = unit(r)
        return Ys[0] + q[0] * Ys[1] + q[1] * Ys[2]

    def W(r):
        q = unit(r)
        return Ws[0] + q[0] * Ws[1] + q[1] * Ws[2]

    cons = []
    z_nn, z_nm = np.zeros((n, n)), np.zeros((n, m))
    min_eig = MARGIN["min_eig"] / float(np.max(t)) ** 2
    for r in _rho_points(box, params, ZOH_SYNTHESIS_GRID):
        az, bz = prediction_model(params, r[0], r[1])
        az, bz = az * t[None, :] / t[:, None], bz * ut[None, :] / t[:, None]
        yr, wr = Y(r), W(r)
        cons.append(yr >> min_eig * np.eye(n))
        gg = G + G.T - yr
        acl = az @ G + bz @ wr
        for rp in box.successors(r):
            lmi = cp.bmat([
                [alpha * gg, acl.T, G.T @ qh.T, wr.T @ rh.T],
                [acl, Y(rp), z_nn, z_nm],
                [qh @ G, z_nn, gam * np.eye(n), z_nm],
                [rh @ wr, z_nm.T, z_nm.T, gam * np.eye(m)],
            ])
            cons.append(0.5 * (lmi + lmi.T) >> 0)
        for j in range(m):
            wj = wr[j : j + 1, :]
            blk = cp.bmat([[np.array([[shrink**2]]), wj], [wj.T, gg]])
            cons.append(0.5 * (blk + blk.T) >> 0)
        for i in range(n):
            cons.append(yr[i, i] <= shrink**2)
    prob = cp.Problem(cp.Maximize(cp.log_det(Y(centre))), cons)
    # Clarabel's equilibration helps most parameter sets and stalls a few ("insufficient
    # progress": R_w = 20, q_delta = 2 with the tuned set's others); without it those solve and
    # others stall. So it is tried as set, then without; verify() judges whichever solves.
    why = []
    for label, options in SOLVER_ATTEMPTS:
        try:
            with warnings.catch_warnings():
                # cvxpy warns on "optimal_inaccurate"; the status is kept and verify() decides.
                warnings.simplefilter("ignore", UserWarning)
                prob.solve(solver=cp.CLARABEL, **options)
        except cp.error.SolverError:
            why.append(f"{label}: stopped without a solution")
            continue
        if prob.status not in ("optimal", "optimal_inaccurate") or G.value is None:
            why.append(f"{label}: {prob.status}")
            continue
        ing = _ingredients(params, box, ut, envelope, Ys, Ws, G, t, centre, half, gam)
        if ing.checks["passed"]:
            return ing
        why.append(f"{label}: the solution ({prob.status}) fails the a-posteriori check: "
                   f"{ing.checks['failed']}")
    raise TerminalSynthesisError("no terminal certificate from the LMIs (Clarabel " +
                                 "; ".join(why) + ")")


def _ingredients(params, box, ut, envelope, Ys, Ws, G, t, centre, half, gam
                 ) -> TerminalIngredients:
    """The solved LMI variables mapped back to the scaled coordinates and rho, checked."""
    # Back to the scaled coordinates of eq. (13) and to rho itself: Y = T Yn T, G = T Gn T,
    # W = U Wn T, and Y(rho) = Yn0 + sum_i (rho_i - c_i) / h_i Yn_i.
    Tm, Um = np.diag(t), np.diag(ut)
    yn = [Tm @ (0.5 * (np.array(y.value) + np.array(y.value).T)) @ Tm for y in Ys]
    wn = [Um @ np.array(w.value) @ Tm for w in Ws]
    ys = (yn[0] - centre[0] / half[0] * yn[1] - centre[1] / half[1] * yn[2],
          yn[1] / half[0], yn[2] / half[1])
    ws = (wn[0] - centre[0] / half[0] * wn[1] - centre[1] / half[1] * wn[2],
          wn[1] / half[0], wn[2] / half[1])
    ing = TerminalIngredients(
        Y=ys,
        W=ws,
        G=Tm @ np.array(G.value) @ Tm,
        gamma=gam,
        box=box,
        params=params,
        u_tilde_max=ut,
        envelope=envelope,
    )
    return replace(ing, checks=verify(ing))


def verify(ing: TerminalIngredients, grid: int = CHECK_GRID) -> dict:
    """Check the ingredients in plain numpy against the true bounds.

    At every rho of a grid (``grid`` points per axis plus the box's vertices and the points one
    change in from them) and every corner rho+ of its reachable box: Y(rho) > 0; the decrease
    condition's largest eigenvalue <= 0; each input of the terminal law within u~max on the set,
    sqrt(K_j Y K_j') <= u~max_j; the set inside the error box, Y_ii <= e_max,i^2; the terminal
    law's Delta-u over the set, max |K_j(rho+) (A + B K(rho)) e - K_j(rho) e| = sqrt(M_j Y M_j'),
    within the Delta-u limits. Tolerances are floating-point rounding only (:data:`CHECK_TOL`).
    Also reports the P(rho) condition number the QP sees, and never raises on bad numbers: a
    matrix that cannot be inverted is a failed check.
    """
    p = ing.params
    box = ing.box
    emax2 = p.e_max_scaled**2
    failed: list[str] = []
    pts = np.array(list(product(box.axis_points(0, grid), box.axis_points(1, grid))),
                   dtype=float)
    succ = np.array([box.successors(rho) for rho in pts])  # (points, 4 corners, 2)
    worst = {"decrease": -np.inf, "input": 0.0, "state": 0.0, "du": np.zeros(2),
             "min_eig_Y": np.inf, "cond_P": 0.0}
    n_pairs = 0
    try:
        # Every rho once: the points and their successors share many values.
        uniq, idx = np.unique(np.concatenate([pts, succ.reshape(-1, 2)]), axis=0,
                              return_inverse=True)
        idx = idx.reshape(-1)
        i_pt, i_sc = idx[: len(pts)], idx[len(pts) :].reshape(succ.shape[:2])
        Y0, Y1, Y2 = (np.asarray(y) for y in ing.Y)
        W0, W1, W2 = (np.asarray(w) for w in ing.W)
        r1, r2 = uniq[:, 0, None, None], uniq[:, 1, None, None]
        Yu = Y0 + r1 * Y1 + r2 * Y2
        ev = np.linalg.eigvalsh(0.5 * (Yu + np.swapaxes(Yu, 1, 2)))
        ok = (ev[:, 0] > 0) & np.all(np.isfinite(ev), axis=1)
        Pu = np.full_like(Yu, np.nan)
        Ku = np.full((len(uniq), W0.shape[0], NX), np.nan)
        Pu[ok] = ing.gamma * np.linalg.inv(Yu[ok])
        Wu = W0 + r1 * W1 + r2 * W2
        Ku[ok] = np.swapaxes(np.linalg.solve(ing.G.T[None], np.swapaxes(Wu[ok], 1, 2)), 1, 2)
        worst["min_eig_Y"] = float(np.min(ev[i_pt, 0]))
        for j in np.flatnonzero(~ok[i_pt]):
            failed.append(f"Y not positive definite at rho={pts[j].tolist()}")
        good = ok[i_pt]
        for j, c in zip(*np.nonzero(good[:, None] & ~ok[i_sc]), strict=True):
            failed.append(f"Y not positive definite at rho+={succ[j, c].tolist()}")
        g_pt = i_pt[good]
        yr, pr, k = Yu[g_pt], Pu[g_pt], Ku[g_pt]
        if len(g_pt):
            worst["cond_P"] = float(np.max(np.linalg.cond(pr)))
            a_r, b_r = prediction_model(p, pts[good, 0], pts[good, 1])
            acl = a_r + b_r @ k
            stage = p.Q + np.swapaxes(k, 1, 2) @ p.R @ k
            kyk = np.einsum("pjn,pnm,pjm->pj", k, yr, k)
            worst["input"] = float(np.max(np.sqrt(kyk) / np.asarray(ing.u_tilde_max)))
            worst["state"] = float(np.max(np.diagonal(yr, axis1=1, axis2=2) / emax2))
            scale = np.linalg.norm(p.alpha * pr, 2, axis=(1, 2))
            sc_ok = ok[i_sc[good]]  # (points, 4)
            jp, jc = np.nonzero(sc_ok)
            if len(jp):
                pp, kp = Pu[i_sc[good][jp, jc]], Ku[i_sc[good][jp, jc]]
                aj = acl[jp]
                mdec = np.swapaxes(aj, 1, 2) @ pp @ aj - p.alpha * pr[jp] + stage[jp]
                lam = np.linalg.eigvalsh(0.5 * (mdec + np.swapaxes(mdec, 1, 2)))[:, -1]
                worst["decrease"] = float(np.max(lam / scale[jp]))
                mdu = kp @ aj - k[jp]
                du = np.sqrt(np.einsum("pjn,pnm,pjm->pj", mdu, yr[jp], mdu))
                worst["du"] = np.max(du, axis=0)
                n_pairs = len(jp)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
        failed.append(f"the ingredients cannot be evaluated: {exc}")
    return _verdict(p, worst, failed, n_pairs, len(pts))


def _verdict(p: MPCParams, worst: dict, failed: list[str], n_pairs: int, n_points: int
             ) -> dict:
    """The checks' record from the worst values found (:func:`verify`)."""
    if not math.isfinite(worst["decrease"]) or worst["decrease"] > CHECK_TOL:
        failed.append(f"decrease condition violated (largest eigenvalue {worst['decrease']:.2e} "
                      f"of ||alpha P||)")
    if not worst["input"] <= 1.0 + CHECK_TOL:
        failed.append(f"terminal law exceeds u~max by a factor {worst['input']:.6f}")
    if not worst["state"] <= 1.0 + CHECK_TOL:
        failed.append(f"terminal set leaves the error box by a factor {worst['state']:.6f}")
    du_ok = bool(np.all(worst["du"] <= np.asarray(p.du_max) * (1 + CHECK_TOL)))
    if not du_ok:
        failed.append(f"terminal law's Delta-u {worst['du'].tolist()} exceeds {list(p.du_max)}")
    return {
        "grid_points": n_pairs,
        "rho_points": n_points,
        "max_decrease_eig": float(worst["decrease"]),
        "max_input_ratio": float(worst["input"]),
        "max_state_ratio": float(worst["state"]),
        "min_eig_Y": float(worst["min_eig_Y"]),
        "max_cond_P": float(worst["cond_P"]),
        "terminal_du_max": worst["du"].tolist(),
        "du_max": list(p.du_max),
        "du_within_limits": du_ok,
        "passed": not failed,
        "failed": "; ".join(dict.fromkeys(failed)),
    }
