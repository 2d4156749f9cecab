"""How smooth a controller's commands are: the measures a run reports and the regression holds.

A controller that tracks by chattering is not a result: a servo driven at the Nyquist rate
wears out, and tracking errors cannot see it. Two measures per command (a in m/s^2, w_delta in
rad/s), from its sequence u_k one control period apart:

- ``change_rms_max``: the largest RMS, over any window of :data:`WINDOW_S` (2 s), of the
  per-period change u_k - u_k-1, in the command's own unit. A steering rate that flips sign
  every period at +-1.5 rad/s scores 3 rad/s; a smooth 1 rad/s ramp over a second scores
  0.1 rad/s. The window finds the worst stretch, which a whole-run RMS would dilute.
- ``hf_share``: the share of the command's power (its variance) above :data:`HF_HZ` (2 Hz,
  against the 5 Hz Nyquist rate of the 10 Hz loop): chatter puts it there, tracking a reference
  does not.

The reference's own demand is measured the same way, on what it asks of the car along its time
law: the acceleration a_r, the steering rate of the kinematic model (the rate of atan(L kappa))
and that of the identified car's steady-state steering (mpc.vehicle), which is what the `sav`
plant needs. Where a reference demands more than the absolute goals, the commands cannot be
smoother than that.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from mpc.reference.trajectory import Trajectory
from mpc.vehicle import SAV, VehicleParams

WINDOW_S = 2.0
HF_HZ = 2.0


def change_rms_max(u: ArrayLike, ts: float, window_s: float = WINDOW_S) -> float | None:
    """The largest windowed RMS of the per-period change of ``u`` (its unit); None if empty."""
    d = np.diff(np.asarray(u, dtype=float))
    d = d[np.isfinite(d)]
    if d.size == 0:
        return None
    n = max(round(window_s / ts), 1)
    if d.size <= n:
        return float(np.sqrt(np.mean(d * d)))
    c = np.convolve(d * d, np.ones(n) / n, mode="valid")
    return float(np.sqrt(c.max()))


def hf_share(u: ArrayLike, ts: float, f_hz: float = HF_HZ) -> float | None:
    """The share of the variance of ``u`` above ``f_hz``; None for fewer than 4 samples or a
    constant command."""
    x = np.asarray(u, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 4:
        return None
    x = x - x.mean()
    p = np.abs(np.fft.rfft(x)) ** 2
    total = float(p[1:].sum())
    if total <= 0.0:
        return None
    f = np.fft.rfftfreq(x.size, ts)
    return float(p[f > f_hz].sum() / total)


def command_smoothness(a: ArrayLike, w: ArrayLike, ts: float) -> dict:
    """Both measures for both commands (summary.json's ``command_smoothness``)."""
    return {
        "a_change_rms_max_mps2": change_rms_max(a, ts),
        "w_change_rms_max_radps": change_rms_max(w, ts),
        "a_hf_share": hf_share(a, ts),
        "w_hf_share": hf_share(w, ts),
    }


def reference_demand(traj: Trajectory, ts: float, vehicle: VehicleParams = SAV) -> dict:
    """The same measures of what the reference itself asks, sampled along its time law
    (summary.json's ``reference_demand``)."""
    t = np.arange(0.0, traj.duration_s, ts)
    if t.size < 3:
        return {"a_change_rms_max_mps2": None, "w_change_rms_max_radps": None,
                "w_identified_change_rms_max_radps": None}
    r = traj.sample(traj.s_at_time(t))
    kin = np.arctan(vehicle.wheelbase_m * r.kappa_1pm)
    ident = vehicle.steady_state_steering(r.kappa_1pm, r.v_mps)
    return {
        "a_change_rms_max_mps2": change_rms_max(r.a_mps2, ts),
        "w_change_rms_max_radps": change_rms_max(np.gradient(kin, ts), ts),
        "w_identified_change_rms_max_radps": change_rms_max(np.gradient(ident, ts), ts),
    }
