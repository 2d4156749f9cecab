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

**Steering.** How tight a turn the car holds at a speed is measured on the plant itself
(testbed.plant.steady_map: steady turns at each speed and steering angle, with the
perturbation). VEHICLE.md's atan(L kappa) + K_us(v) v^2 kappa is the linear single-track
model, right for small slip angles; in the tight slow turns of a 1:15 track the four-wheel car
turns less than it says (tyres x0.6 at 0.7 m/s: 1.42 1/m at 0.6 rad, 1.71 by the formula)
and its turn stops tightening before the servo's limit. The reference's curvature along it is
compared with the tightest steady turn the plant holds at the reference's speed there (the
``share``, as the grip's is the acceleration over mu g). Above :data:`STEER_WARN_SHARE` of it
the run is flagged (``steering.warning``) and run all the same: entering a turn takes more
than the steady turn (the servo's lag, the yaw's). In the model-error campaign
(docs/robustness.md), read near each run's max e_y (:func:`steering_share`), no cell fell
between 84 % and 98 %; from 98 % up, where softer tyres or more mass took the reference there,
every controller missed its e_y goal in every cell but one (`hairpin` tyres x0.8 at 98 %, where
the two MPCs met it and the LQR and pure pursuit did not). Above 100 % no
steady turn of the car follows the curve at that speed, whatever the controller: a short
peak can still be followed in part (the yaw overshoots its steady value for a moment), a
long one cannot.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from mpc.vehicle import GRAVITY_MPS2, SAV
from testbed.plant.steady_map import SteadyMap, authority
from testbed.smoothness import change_rms_max

if TYPE_CHECKING:
    from mpc.reference.trajectory import Trajectory

WARN_SHARE = 0.8
SAFE_SHARE = 0.7
STEER_WARN_SHARE = 0.9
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


def steering_demand(traj: Trajectory, steady: SteadyMap, limit_rad: float,
                    control_period_s: float) -> dict:
    """summary.json's ``steering``: the largest share of the plant's steering authority the
    reference asks, on the plant's own measured steady turns ``steady``
    (testbed.plant.steady_map), and where (``at_m``, with the reference's ``v_mps`` and
    ``kappa_1pm`` there). The ``share`` is the curvature over ``curvature_max_1pm``, the
    tightest steady turn the plant holds at that speed (at any angle up to ``limit_rad``);
    ``demand_rad`` is the steady angle that holds the curve (``limit_rad`` beyond the
    capacity), and ``model_demand_rad`` the identified linear model's there (VEHICLE.md's
    atan(L kappa) + K_us v^2 kappa, nominal car). ``warning`` is None, or what the reference
    asks beyond :data:`STEER_WARN_SHARE`. Where the plant held no steady turn at all (on
    ice), every figure but the limit and the rate is None.

    ``w_change_rms_max_radps``: how fast that steady steering's rate changes along the
    reference's time law, as :func:`testbed.smoothness.change_rms_max` measures a steering-rate
    command sampled every ``control_period_s`` (its largest 2 s windowed RMS of the per-period
    change, rad/s). A controller that holds this car on the reference cannot command a
    smoother rate than that; summary.json's ``reference_demand`` gives the same measure on the
    linear models of the kinematic and the nominal identified car."""
    t = np.arange(0.0, traj.duration_s, control_period_s)
    rate_change = None
    if t.size >= 3:
        rt = traj.sample(traj.s_at_time(t))
        _, held = authority(steady, rt.kappa_1pm, rt.v_mps)
        held = np.where(np.isfinite(held), held, np.copysign(limit_rad, rt.kappa_1pm))
        rate_change = change_rms_max(np.gradient(held, control_period_s), control_period_s)
    s, r = _samples(traj)
    k, v = np.asarray(r.kappa_1pm, dtype=float), np.asarray(r.v_mps, dtype=float)
    share, d = authority(steady, k, v)
    if not np.isfinite(share).any():
        # The plant held no steady turn at these speeds (it could not hold the speed even in
        # its gentlest: a car on ice); the grip's share says why.
        return {"demand_rad": None, "at_m": None, "v_mps": None, "kappa_1pm": None,
                "limit_rad": float(limit_rad), "share": None, "curvature_max_1pm": None,
                "model_demand_rad": None, "w_change_rms_max_radps": None, "warning": None}
    i = int(np.nanargmax(share))
    di = float(d[i])
    held = min(abs(di), float(limit_rad)) if math.isfinite(di) else float(limit_rad)
    cap = steady.capacity_1pm(float(v[i]))
    out = {"demand_rad": held, "at_m": float(s[i]), "v_mps": float(v[i]),
           "kappa_1pm": float(k[i]), "limit_rad": float(limit_rad),
           "share": float(share[i]), "curvature_max_1pm": cap,
           "model_demand_rad": abs(float(SAV.steady_state_steering(k[i], v[i]))),
           "w_change_rms_max_radps": rate_change, "warning": None}
    if share[i] > STEER_WARN_SHARE:
        beyond = ("more than it holds: no steady turn of this car follows that curve at that "
                  "speed" if share[i] > 1.0 else "the car may run out of steering entering "
                  "the turn")
        out["warning"] = (f"the reference asks curvature {k[i]:.2f} 1/m at {v[i]:.2f} m/s "
                          f"(s = {s[i]:.1f} m), {share[i]:.0%} of the tightest steady turn "
                          f"this plant holds at that speed ({cap:.2f} 1/m, measured on it; "
                          f"{held:.2f} of its {limit_rad:.2f} rad of steering); {beyond}")
    return out


def steering_share(traj: Trajectory, steady: SteadyMap, lo_m: float, hi_m: float
                   ) -> tuple[float, float]:
    """The largest share of the tightest steady turn (:func:`steering_demand`'s ``share``) the
    reference asks on [lo_m, hi_m] of its arc length (m, clipped to the reference), and where
    (m); (0, lo) where the plant held no steady turn at those speeds."""
    lo, hi = max(float(lo_m), 0.0), min(float(hi_m), traj.total_length_m)
    s, r = _samples(traj, lo, max(hi, lo))
    share, _ = authority(steady, np.asarray(r.kappa_1pm, dtype=float),
                         np.asarray(r.v_mps, dtype=float))
    if not np.isfinite(share).any():
        return 0.0, lo
    i = int(np.nanargmax(share))
    return float(share[i]), float(s[i])


__all__ = ["SAFE_SHARE", "STEER_WARN_SHARE", "WARN_SHARE", "grip_demand", "steering_demand",
           "steering_share"]
