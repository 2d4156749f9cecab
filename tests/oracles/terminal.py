"""The terminal certificate's check one point and one pair at a time: the oracle of
mpc.lpv.terminal.verify (batched numpy), which tests/test_envelope.py holds to it."""

from __future__ import annotations

from itertools import product

import numpy as np
from numpy.typing import NDArray

from mpc.lpv.prediction import prediction_model
from mpc.lpv.terminal import CHECK_GRID, TerminalIngredients, _verdict


def verify_loop(ing: TerminalIngredients, grid: int = CHECK_GRID) -> dict:
    """mpc.lpv.terminal.verify, one point and one pair at a time."""
    p = ing.params
    box = ing.box
    emax2 = p.e_max_scaled**2
    worst = {"decrease": -np.inf, "input": 0.0, "state": 0.0, "du": np.zeros(2),
             "min_eig_Y": np.inf, "cond_P": 0.0}
    failed: list[str] = []
    n_pairs = 0
    pts = [np.array(r) for r in product(box.axis_points(0, grid), box.axis_points(1, grid))]
    cache: dict[tuple, tuple] = {}

    def at(rho: NDArray):
        key = (float(rho[0]), float(rho[1]))
        if key not in cache:
            yr = ing.Y_at(rho)
            ev = np.linalg.eigvalsh(0.5 * (yr + yr.T))
            if ev[0] <= 0 or not np.all(np.isfinite(ev)):
                cache[key] = (yr, float(ev[0]), None, None)
            else:
                cache[key] = (yr, float(ev[0]), ing.gamma * np.linalg.inv(yr), ing.K_at(rho))
        return cache[key]

    try:
        for rho in pts:
            yr, ev0, pr, k = at(rho)
            worst["min_eig_Y"] = min(worst["min_eig_Y"], ev0)
            if pr is None:
                failed.append(f"Y not positive definite at rho={rho.tolist()}")
                continue
            worst["cond_P"] = max(worst["cond_P"], float(np.linalg.cond(pr)))
            a_r, b_r = prediction_model(p, rho[0], rho[1])
            acl = a_r + b_r @ k
            stage = p.Q + k.T @ p.R @ k
            for j in range(k.shape[0]):
                worst["input"] = max(
                    worst["input"], float(np.sqrt(k[j] @ yr @ k[j]) / ing.u_tilde_max[j]))
            worst["state"] = max(worst["state"], float(np.max(np.diag(yr) / emax2)))
            scale = float(np.linalg.norm(p.alpha * pr, 2))
            for rp in box.successors(rho):
                _, _, pp, kp = at(rp)
                if pp is None:
                    failed.append(f"Y not positive definite at rho+={rp.tolist()}")
                    continue
                mdec = acl.T @ pp @ acl - p.alpha * pr + stage
                lam = float(np.linalg.eigvalsh(0.5 * (mdec + mdec.T))[-1])
                worst["decrease"] = max(worst["decrease"], lam / scale)
                mdu = kp @ acl - k
                for j in range(mdu.shape[0]):
                    worst["du"][j] = max(worst["du"][j], float(np.sqrt(mdu[j] @ yr @ mdu[j])))
                n_pairs += 1
    except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
        failed.append(f"the ingredients cannot be evaluated: {exc}")
    return _verdict(p, worst, failed, n_pairs, len(pts))
