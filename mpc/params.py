"""Controller parameters: the paper's Table 1 as the default preset, and its consistency check.

Reading of Table 1
==================
- **S = (0.01, 1, 0.01, 1)** scales x = S z (eq. 12). The scaled errors are z_ey = e_y / 0.01 (in
  cm), z_epsi = e_psi (rad), z_v = v / 0.01 (in cm/s) and z_delta = delta (rad).
- **Q = (10, 10, 0.1, 1)** weighs the scaled error e = z - z_ref (eq. 16). **R = (50, 1)** weighs
  the input in eq. (11)'s units, u = T_s (a, w_delta) (see :mod:`mpc.models`).
- **e_max = (0.1, 0.5, 0.1, 0.1)** is read in *physical* units: 0.1 m lateral error, 0.5 rad
  heading error, 0.1 m/s speed error and 0.1 rad steering error. In scaled units it is
  (10, 0.5, 10, 0.1). The other reading, scaled, would allow 1 mm of lateral error and 1 mm/s
  of speed error: no real car holds that, and it would make the paper's own reference
  infeasible.
- **u_max = (0.1, 0.3)** is read in eq. (11)'s units, i.e. |a| <= 1 m/s^2 and
  |w_delta| <= 3 rad/s, exactly the car's limits (VEHICLE.md). Read as physical inputs instead,
  it would cap the acceleration at 0.1 m/s^2: 15 s to change speed by 1.5 m/s.
- **Delta-u limits** are not given by the paper. They are chosen from the actuators.
  - |Delta a| <= 0.5 m/s^2 per period. The drive's delay and speed loop take about 0.2 s, so a
    command that swings by more than half its range in one 0.1 s period is pointless.
  - |Delta w_delta| <= 3 rad/s per period. The servo's slow pole (65 ms) follows a full rate
    step within a period. The measured GIPSA track alone changes its reference steering rate by
    1.8 rad/s per period, so a tighter limit would leave its terminal law no room.
  - In eq. (11)'s units these are (0.05, 0.3).
- **Soft error box** (not in the paper, which has it hard). On the MuJoCo car, delays and
  understeer push the measured error past e_max now and then. A hard box then makes the QP
  infeasible, and the fallback takes over. Here the box is an exact penalty: it is the same
  as the hard box whenever that is feasible. ``soft_error_box=False`` restores the paper's
  hard box. The terminal set stays hard.
- **State limits** for eqs. (24)-(25):
  - speed in [0, 2.4] m/s: the motor's no-load top speed is about 2.47 m/s (docs/plant.md);
  - steering within +-0.7 rad, the servo's limit.

Consistency (eqs. 24-25): the reference plus the allowed error must stay inside the state
limits, and the reference input must leave room inside the input limits. Both are built into the
parameters' operating envelope (:func:`mpc.envelope.envelope_for`);
:func:`mpc.reference.feasibility.check_consistency` refuses a reference that leaves it, naming what
fails.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from mpc.vehicle import SAV


class InconsistentParametersError(ValueError):
    """The parameters cannot hold this reference (eqs. 24-25)."""


@dataclass(frozen=True)
class MPCParams:
    """LPV MPC parameters. Defaults: Table 1, read as in the module docstring."""

    ts: float = 0.1
    horizon: int = 10
    scaling: tuple[float, float, float, float] = (0.01, 1.0, 0.01, 1.0)
    q: tuple[float, float, float, float] = (10.0, 10.0, 0.1, 1.0)
    r: tuple[float, float] = (50.0, 1.0)
    alpha: float = 0.95
    e_max: tuple[float, float, float, float] = (0.1, 0.5, 0.1, 0.1)  # physical: m, rad, m/s, rad
    u_max: tuple[float, float] = (0.1, 0.3)  # eq. (11) units: T_s a, T_s w_delta
    du_max: tuple[float, float] = (0.05, 0.3)  # eq. (11) units per period
    v_limits_mps: tuple[float, float] = (0.0, 2.4)
    delta_max_rad: float = 0.7
    wheelbase_m: float = SAV.wheelbase_m
    gamma: float = 1000.0  # terminal cost P = gamma Y^-1 (see mpc.lpv.terminal)
    # Soft error box: |e_j,i| <= e_max,i + eps_i with eps >= 0 costing w1 sum eps + w2 sum eps^2
    # (scaled units). With w1 above the constraints' multipliers the soft problem has the hard
    # one's solution whenever that is feasible (an exact penalty); otherwise it degrades
    # gracefully instead of failing. The terminal constraint stays hard.
    # "euler" is eq. (11) as printed; "zoh" the exact discretisation of eq. (10) with rho frozen
    # over the period (mpc.models.lpv_zoh), for the predictions. The terminal LMIs are solved
    # on eq. (11) and checked on the prediction model.
    discretisation: str = "euler"
    # The curvature each prediction period is scheduled with (rho2, eq. 23, and the reference
    # steering L kappa): "point" samples kappa(s_j) at the period's start, as the paper predicts
    # it; "mean" takes its mean over the period, (psi_r(s_j+1) - psi_r(s_j)) / (s_j+1 - s_j).
    # With rho frozen over the period, "mean" turns the reference heading by exactly as much as
    # the path does; "point" lags by half a period where kappa changes (mpc.lpv.controller).
    curvature: str = "point"
    soft_error_box: bool = True
    slack_weights: tuple[float, float] = (1e5, 1e4)
    # The error box's steering row at stages 1..N: e_max's (the paper's: |delta_j - L kappa_j|
    # <= 0.1 rad), or with ``steering_room`` the steering's own room, |delta_j| <= delta_max,
    # as |delta_j - L kappa_j| <= delta_max - L |kappa_j| (at least e_max by eq. 24). The
    # terminal set keeps e_max (its certificate's). Without it, a car that has to recover from
    # an error may not steer more than 0.1 rad beyond the reference's steering, which the
    # unconstrained LQR on the same cost does (docs/tuning.md, section 9).
    steering_room: bool = False
    # Weight on the change of the input per period, (u_j - u_j-1)' diag(r_du) (u_j - u_j-1),
    # eq. (11) units, the first change from the last applied input. Not in the paper (0, 0).
    r_du: tuple[float, float] = (0.0, 0.0)
    name: str = "table1"
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        if self.discretisation not in ("euler", "zoh"):
            raise ValueError(
                f"discretisation must be 'euler' or 'zoh', not {self.discretisation!r}")
        if self.curvature not in ("point", "mean"):
            raise ValueError(f"curvature must be 'point' or 'mean', not {self.curvature!r}")

    @property
    def Q(self) -> NDArray:
        return np.diag(self.q)

    @property
    def R(self) -> NDArray:
        return np.diag(self.r)

    @property
    def e_max_scaled(self) -> NDArray:
        return np.asarray(self.e_max) / np.asarray(self.scaling)

    @property
    def a_max_mps2(self) -> float:
        return self.u_max[0] / self.ts

    @property
    def w_max_radps(self) -> float:
        return self.u_max[1] / self.ts

    def with_(self, **changes) -> MPCParams:
        return replace(self, **changes)


TABLE1 = MPCParams()

# Tuned on the MuJoCo `sav` plant by measurement (docs/tuning.md): exact discretisation of eq. 10
# (eq. 11's Euler truncation makes the LPV MPC ring at the Nyquist rate); the curvature averaged
# over each period (sampled, it lags the path in quick bends); Table 1's lateral
# weights; R_w = 50 instead of 1, which otherwise lets the steering rate alternate sign every
# period; q_v = 1 instead of 0.1, which halves the LPV MPC's speed error on `gipsa-track`; and a
# weight of 50 on the steering rate's change per period, which damps the Nyquist-rate chatter
# the delay prediction's lead drives at speed (docs/tuning.md, section 7). Everything else is
# Table 1's.
TUNED = MPCParams(q=(10.0, 10.0, 1.0, 1.0), r=(50.0, 50.0), r_du=(0.0, 50.0),
                  discretisation="zoh", curvature="mean", steering_room=True, name="tuned")
PRESETS = {"table1": TABLE1, "tuned": TUNED}
