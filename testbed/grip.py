"""What a reference asks of the plant: its acceleration against the friction the plant has, and
its steady steering against the plant's steering limit.

The controllers do not know the plant's friction, tyres or mass (``--perturb`` changes the
plant alone), but the testbed does, and says when a run's reference asks for more than the car
can give: a run beyond the friction circle, or beyond the steering, is a test of the car, not
of the controller.

**Grip.** A tyre's force stays within mu F_z, so the car's acceleration (lateral v^2 kappa
and longitudinal dv/dt together: the friction circle) stays within about mu g. The reference's
largest combined acceleration is compared with mu g of the perturbed plant:

- above :data:`WARN_SHARE` (0.8) of it, the run is flagged (summary.json ``grip.warning``, and
  ``testbed run`` says it on stderr), and run all the same;
- at most :data:`SAFE_SHARE` (0.7) of it, the controllers are expected to complete (the
  robustness campaign holds them to it, docs/robustness.md).

With a low-friction ``patch``, the reference's acceleration inside the patch (its 2 m band at
40 % of the length) is compared with the patch's friction as well.

**Steering.** The identified car understeers: to hold a curvature kappa at speed v it needs
atan(L kappa) + K_us(v) v^2 kappa, with K_us about 0.13 rad/(m/s^2) at 1 m/s, and more for
softer tyres or a heavier car (K_us ~ m / C). The plant's own steady steering
(:meth:`testbed.plant.Plant.steady_steering_demand_rad`, with its perturbation) along the
reference is compared with its steering limit (0.7 rad). Above :data:`STEER_WARN_SHARE`
(0.85) of it the run is flagged (``steering.warning``) and run all the same: entering a turn
takes more than the steady angle (the servo's lag, the yaw's), so the car may reach its
limit before the steady angle does. In the model-error campaign (docs/robustness.md) the first
cars to reach it asked 87 % of their steering (79 % with 0.15 s more delay; a car that was
lost aside), and some that asked 92 % did not. Above 100 % the car cannot hold the
reference's curve at the reference's speed, whatever the controller.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mpc.vehicle import GRAVITY_MPS2

if TYPE_CHECKING:
    from mpc.reference.trajectory import Trajectory

WARN_SHARE = 0.8
SAFE_SHARE = 0.7
STEER_WARN_SHARE = 0.85
PATCH_FRACTION = 0.4  # where testbed.experiment puts the patch, as a fraction of the length
PATCH_HALF_WIDTH_M = 1.0  # its band's half width along the path
SPACING_M = 0.02


def _samples(traj: Trajectory, lo: float = 0.0, hi: float | None = None):
    """The arc lengths every :data:`SPACING_M` on [lo, hi] (m), and the reference there."""
    hi = traj.total_length_m if hi is None else hi
    s = np.linspace(lo, hi, max(int((hi - lo) / SPACING_M), 2))
    return s, traj.sample(s)


def _acceleration(traj: Trajectory, lo: float = 0.0, hi: float | None = None
                  ) -> tuple[float, float]:
    """The reference's largest combined acceleration (m/s^2) on [lo, hi] of its arc length,
    and where (m)."""
    s, r = _samples(traj, lo, hi)
    a = np.hypot(np.asarray(r.v_mps) ** 2 * np.asarray(r.kappa_1pm), np.asarray(r.a_mps2))
    k = int(np.argmax(a))
    return float(a[k]), float(s[k])


def grip_demand(traj: Trajectory, mu: float, friction: float = 1.0, patch: float = 1.0
                ) -> dict:
    """summary.json's ``grip``: the reference's largest acceleration ``a_max_mps2`` (lateral and
    longitudinal combined) and where (``at_m``), the plant's ``mu`` (its tyres' coefficient
    times ``friction``), the share of mu g it takes, and a ``warning`` (None, or what the
    reference asks beyond :data:`WARN_SHARE` of the grip, on the road or on the patch)."""
    mu_eff = mu * friction
    a_max, at = _acceleration(traj)
    share = a_max / (mu_eff * GRAVITY_MPS2)
    out = {"mu": mu_eff, "a_max_mps2": a_max, "at_m": at, "share": share, "warning": None}
    warnings = []
    if share > WARN_SHARE:
        warnings.append(f"the reference asks {a_max:.2f} m/s^2 at s = {at:.1f} m, "
                        f"{share:.0%} of the plant's grip (mu {mu_eff:.2f}: "
                        f"{mu_eff * GRAVITY_MPS2:.2f} m/s^2); beyond {WARN_SHARE:.0%} the tyres, "
                        "not the controllers, set the result")
    if patch != 1.0:
        c = PATCH_FRACTION * traj.total_length_m
        a_p, at_p = _acceleration(traj, max(c - PATCH_HALF_WIDTH_M, 0.0),
                                  min(c + PATCH_HALF_WIDTH_M, traj.total_length_m))
        mu_p = mu_eff * patch
        share_p = a_p / (mu_p * GRAVITY_MPS2)
        out.update(patch_mu=mu_p, patch_a_max_mps2=a_p, patch_share=share_p)
        if share_p > WARN_SHARE:
            warnings.append(f"on the low-friction patch (mu {mu_p:.2f}) the reference asks "
                            f"{a_p:.2f} m/s^2 at s = {at_p:.1f} m, {share_p:.0%} of its grip")
    if warnings:
        out["warning"] = "; ".join(warnings)
    return out


def steering_demand(traj: Trajectory, steady: Callable[[NDArray, NDArray], NDArray],
                    limit_rad: float) -> dict:
    """summary.json's ``steering``: the largest steady steering ``demand_rad`` (rad) the
    reference asks of the plant, where (``at_m``, with the reference's ``v_mps`` and
    ``kappa_1pm`` there), the plant's ``limit_rad``, the ``share`` of it, and a ``warning``
    (None, or what the reference asks beyond :data:`STEER_WARN_SHARE` of the limit).
    ``steady(kappa, v)`` is the plant's steady steering (rad) for curvatures and speeds."""
    s, r = _samples(traj)
    k, v = np.asarray(r.kappa_1pm, dtype=float), np.asarray(r.v_mps, dtype=float)
    d = np.abs(np.asarray(steady(k, v), dtype=float))
    i = int(np.argmax(d))
    share = float(d[i]) / limit_rad
    out = {"demand_rad": float(d[i]), "at_m": float(s[i]), "v_mps": float(v[i]),
           "kappa_1pm": float(k[i]), "limit_rad": float(limit_rad), "share": share,
           "warning": None}
    if share > STEER_WARN_SHARE:
        beyond = ("more than it has: no controller holds that curve at that speed"
                  if share > 1.0 else f"beyond {STEER_WARN_SHARE:.0%} the car may run out "
                  "of steering entering the turn")
        out["warning"] = (f"the reference asks {d[i]:.2f} rad of steady steering at s = "
                          f"{s[i]:.1f} m (curvature {k[i]:.2f} 1/m at {v[i]:.2f} m/s), "
                          f"{share:.0%} of the plant's {limit_rad:.2f} rad; {beyond}")
    return out


__all__ = ["SAFE_SHARE", "STEER_WARN_SHARE", "WARN_SHARE", "grip_demand", "steering_demand"]
