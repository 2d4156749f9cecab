"""Feasibility of a reference (the paper's Assumption 1), and the fastest speed profile of a path.

A reference is feasible when everything it asks of the car lies in the operating envelope
(:mod:`mpc.envelope`, whose table gives each bound and its reason): the speed range (with rest
phases at the ends of an open path), the curvature, the lateral and longitudinal accelerations,
the steering rate, and the per-period changes of the reference's acceleration and steering rate.
The same envelope is what the LPV MPC's terminal certificate covers, so what this check admits
is what ``testbed run`` runs. Along the reference, with speed v(s), curvature kappa(s) and L the
wheelbase:

==============================  =========================================  ==================
quantity                        demand                                     envelope bound
==============================  =========================================  ==================
speed                           v (rest phases may go down to 0)           [v_min, v_max]
curvature                       |kappa|                                    kappa_max
lateral acceleration            v^2 |kappa|                                a_lat_max
acceleration                    d(v^2/2)/ds                                a_max
steering rate                   L v |dkappa/ds|                            w_max
acceleration change             |a(t + T_s) - a(t)| along the time law     da_max
steering-rate change            |w(t + T_s) - w(t)| along the time law     dw_max
==============================  =========================================  ==================

The identified car understeers strongly, so the report also gives the identified steady-state
steering atan(L kappa) + K_us(v) v^2 kappa (:meth:`mpc.vehicle.VehicleParams.steady_state_steering`)
as a warning where it passes the steering limit: the reference is feasible for the kinematic
model the controllers predict with, but the real car (and the ``sav`` plant) will run wide there.

:func:`speed_profile` computes the fastest speed profile of a path within the envelope (a
``safety`` fraction of each bound, a speed cap, optional rest at either end); :func:`limit_speed`
lowers an existing profile the same way. Both solve one small linear programme on v^2 (HiGHS):
the caps (speed, lateral acceleration, steering rate and its change) bound v^2 point by point,
|d(v^2)/ds| <= 2 a_max is the forward-backward pass of the acceleration limit written as
constraints, and the acceleration change per period bounds d^2(v^2)/ds^2 through the speed of the
previous iterate (three iterations). Maximising the sum of v^2 gives the fastest profile.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from mpc.envelope import OperatingEnvelope, envelope_for
from mpc.params import TUNED, InconsistentParametersError, MPCParams
from mpc.reference.trajectory import Trajectory, TrajectoryError
from mpc.vehicle import SAV, SAV_LIMITS, ActuatorLimits, VehicleParams

# The envelope of the testbed's default parameters; every preset has the same one (tested).
DEFAULT_ENVELOPE = envelope_for(TUNED)
REST_MPS = 1e-9  # a speed at or below this at an end of an open path is a rest


class InfeasibleReferenceError(ValueError):
    """A reference the car cannot follow; the message names the arc length and the limit."""


@dataclass(frozen=True)
class Violation:
    """One broken limit: where it is first broken, the worst value and the limit."""

    quantity: str
    unit: str
    s_first_m: float
    s_worst_m: float
    worst: float
    limit: float
    note: str = ""

    def message(self) -> str:
        verb = "is below" if self.worst < self.limit else "exceeds"
        return (
            f"{self.quantity} {self.worst:.3g} {self.unit} at s = {self.s_worst_m:.2f} m "
            f"(first broken at s = {self.s_first_m:.2f} m) {verb} the limit "
            f"{self.limit:.3g} {self.unit}{self.note}"
        )


@dataclass(frozen=True)
class FeasibilityReport:
    """Result of :func:`check_feasibility`: ranges, violations and warnings."""

    violations: list[Violation]
    warnings: list[Violation] = field(default_factory=list)
    kappa_range_1pm: tuple[float, float] = (0.0, 0.0)
    speed_range_mps: tuple[float, float] = (0.0, 0.0)
    accel_range_mps2: tuple[float, float] = (0.0, 0.0)
    max_lateral_accel_mps2: float = 0.0
    max_steering_rad: float = 0.0
    max_steering_rate_radps: float = 0.0
    max_identified_steering_rad: float = 0.0
    max_accel_change_mps2: float = 0.0
    max_steering_rate_change_radps: float = 0.0
    rest_start_m: float = 0.0  # length of the rest phase at the start (0: none)
    rest_end_m: float = 0.0
    envelope: OperatingEnvelope = DEFAULT_ENVELOPE

    @property
    def feasible(self) -> bool:
        return not self.violations

    def raise_if_infeasible(self, what: str = "reference") -> None:
        if self.violations:
            raise InfeasibleReferenceError(f"{what} is infeasible: {self.violations[0].message()}")


@dataclass(frozen=True)
class ReferenceDemand:
    """What the reference asks of the car at each table point (one lap), SI units."""

    s_m: NDArray
    v_mps: NDArray
    a_mps2: NDArray
    a_lat_mps2: NDArray
    delta_rad: NDArray  # atan(L kappa), the kinematic steady steering
    w_delta_radps: NDArray  # L v dkappa/ds, the rate of the LPV model's reference steering
    da_mps2: NDArray  # change of a over the next control period, along the time law
    dw_radps: NDArray  # change of w_delta over the next control period
    delta_identified_rad: NDArray
    rear_slip_rad: NDArray  # the identified car's steady rear-axle crab (heading error floor)
    rest: NDArray  # True in a rest phase (below v_min, reaching 0 at an end of an open path)


def rest_phases(traj: Trajectory, v_min: float) -> NDArray:
    """Table points in a rest phase: the stretch below ``v_min`` at an end of an open path that
    is at rest (v = 0) there."""
    v = traj.v
    rest = np.zeros(len(v), dtype=bool)
    fast = v >= v_min
    if traj.closed or not fast.any():  # a reference that never reaches v_min has no rest
        return rest  # phase: it is too slow (1e-300 m/s everywhere was taken for a rest)
    if v[0] <= REST_MPS:
        k = int(np.argmax(fast)) if fast.any() else len(v)
        rest[:k] = True
    if v[-1] <= REST_MPS:
        k = int(np.argmax(fast[::-1])) if fast.any() else len(v)
        rest[len(v) - k :] = True
    return rest


def demand(traj: Trajectory, params: VehicleParams = SAV,
           envelope: OperatingEnvelope = DEFAULT_ENVELOPE) -> ReferenceDemand:
    """Speed, accelerations, steering and their per-period changes at every table point."""
    L = params.wheelbase_m
    s = np.arange(len(traj.x)) * traj.ds_m
    now = traj.sample(s)
    k, dk, v = traj.kappa, traj.dkappa, traj.v
    w = L * v * dk
    ahead = traj.sample(traj.s_at_time(now.t_s + envelope.ts))
    w_next = L * ahead.v_mps * ahead.dkappa_1pm2
    return ReferenceDemand(
        s_m=s,
        v_mps=v,
        a_mps2=now.a_mps2,
        a_lat_mps2=v**2 * k,
        delta_rad=np.arctan(L * k),
        w_delta_radps=w,
        da_mps2=ahead.a_mps2 - now.a_mps2,
        dw_radps=w_next - w,
        delta_identified_rad=params.steady_state_steering(k, v),
        rear_slip_rad=params.rear_slip_angle(k, v),
        rest=rest_phases(traj, envelope.v_min_mps),
    )


def _violation(
    s: NDArray,
    value: NDArray,
    limit: float,
    quantity: str,
    unit: str,
    note: str = "",
    lower: bool = False,
) -> Violation | None:
    """The violation of ``value <= limit`` (``value >= limit`` when ``lower``), if any.

    A relative tolerance of 1e-9 absorbs the rounding of profiles built to touch a limit.
    """
    tol = 1e-9 * max(1.0, abs(limit))
    bad = value < limit - tol if lower else value > limit + tol
    if not np.any(bad):
        return None
    w = int(np.argmin(value) if lower else np.argmax(value))
    return Violation(
        quantity, unit, float(s[np.argmax(bad)]), float(s[w]), float(value[w]), limit, note
    )


def check_feasibility(
    traj: Trajectory,
    params: VehicleParams = SAV,
    envelope: OperatingEnvelope = DEFAULT_ENVELOPE,
    limits: ActuatorLimits = SAV_LIMITS,
) -> FeasibilityReport:
    """Check the reference against the envelope (module table)."""
    d = demand(traj, params, envelope)
    e = envelope
    s = d.s_m
    per = f" per {e.ts:g} s period"
    checks = [
        _violation(s, d.v_mps, e.v_max_mps, "speed", "m/s"),
        _violation(np.where(d.rest, np.inf, s), np.where(d.rest, np.inf, d.v_mps), e.v_min_mps,
                   "speed", "m/s", " (the identified range; only a start from rest or a stop at "
                   "the end of an open path may go below it)", lower=True),
        _violation(s, np.abs(traj.kappa), e.kappa_max_1pm, "curvature", "1/m",
                   f" (steering: L kappa plus the error box within {limits.delta_max_rad} rad, "
                   f"eq. 24, and atan(L kappa) within {limits.headroom:.0%} of it)"),
        _violation(s, np.abs(d.a_lat_mps2), e.a_lat_max_mps2, "lateral acceleration", "m/s^2"),
        _violation(s, np.abs(d.a_mps2), e.a_max_mps2, "acceleration", "m/s^2",
                   f" ({limits.headroom:.0%} of the car's limit, leaving room for feedback)"),
        _violation(s, np.abs(d.w_delta_radps), e.w_max_radps, "steering rate", "rad/s",
                   f" ({limits.headroom:.0%} of the car's limit, leaving room for feedback)"),
        _violation(s, np.abs(d.da_mps2), e.da_max_mps2, "acceleration change", "m/s^2",
                   per + " (what the terminal law's Delta-u room leaves)"),
        _violation(s, np.abs(d.dw_radps), e.dw_max_radps, "steering-rate change", "rad/s",
                   per + " (what the terminal law's Delta-u room leaves)"),
    ]
    # The first violation reported is the one at the smallest s: the first thing to fix.
    violations = sorted((c for c in checks if c is not None), key=lambda c: c.s_first_m)
    warn = _violation(
        s, np.abs(d.delta_identified_rad), limits.delta_max_rad,
        "identified steady-state steering", "rad",
        " (the real car's understeer; it will run wide there)",
    )
    rest_start = float(s[np.argmin(d.rest)]) if d.rest[0] and not d.rest.all() else 0.0
    rest_end = float(s[-1] - s[len(s) - 1 - np.argmin(d.rest[::-1])]) if d.rest[-1] else 0.0
    return FeasibilityReport(
        violations=violations,
        warnings=[warn] if warn else [],
        kappa_range_1pm=(float(traj.kappa.min()), float(traj.kappa.max())),
        speed_range_mps=(float(d.v_mps.min()), float(d.v_mps.max())),
        accel_range_mps2=(float(d.a_mps2.min()), float(d.a_mps2.max())),
        max_lateral_accel_mps2=float(np.abs(d.a_lat_mps2).max()),
        max_steering_rad=float(np.abs(d.delta_rad).max()),
        max_steering_rate_radps=float(np.abs(d.w_delta_radps).max()),
        max_identified_steering_rad=float(np.abs(d.delta_identified_rad).max()),
        max_accel_change_mps2=float(np.abs(d.da_mps2).max()),
        max_steering_rate_change_radps=float(np.abs(d.dw_radps).max()),
        rest_start_m=rest_start,
        rest_end_m=rest_end,
        envelope=envelope,
    )


def check_consistency(traj: Trajectory, params: MPCParams) -> FeasibilityReport:
    """The reference lies in the operating envelope of ``params`` (which holds eqs. 24-25 and
    leaves the terminal law its room); :class:`InconsistentParametersError` otherwise."""
    report = check_feasibility(traj, envelope=envelope_for(params))
    if not report.feasible:
        raise InconsistentParametersError(
            f"parameters {params.name!r} do not fit the reference: "
            + "; ".join(v.message() for v in report.violations)
        )
    return report


# --------------------------------------------------------------------------- speed profiles
def _identified_steering_cap(
    kappa: NDArray, params: VehicleParams, limit_rad: float, v_grid: NDArray
) -> NDArray:
    """Largest speed on ``v_grid`` such that every lower grid speed keeps the steering in limit."""
    dd = np.abs(params.steady_state_steering(kappa[:, None], v_grid[None, :]))
    ok = np.cumprod(dd <= limit_rad, axis=1).astype(bool)
    idx = ok.sum(axis=1) - 1
    return np.where(idx >= 0, v_grid[np.maximum(idx, 0)], v_grid[0])


LP_POINTS = 4000  # at most this many points in the speed programme (the table is resampled)
LP_ITERATIONS = 3
JERK_RETRIES = 6


def speed_profile(
    traj: Trajectory,
    v_cap_mps: float | NDArray | None = None,
    *,
    safety: float = 0.97,
    rest_start: bool = False,
    rest_end: bool = False,
    identified_steering: bool = False,
    params: VehicleParams = SAV,
    envelope: OperatingEnvelope = DEFAULT_ENVELOPE,
    limits: ActuatorLimits = SAV_LIMITS,
    source: str | None = None,
) -> Trajectory:
    """The fastest speed profile of ``traj``'s path within ``safety`` times the envelope's
    accelerations, steering rate and their changes (the speed itself within the envelope's
    range, which already keeps eq. 24's margin).

    ``v_cap_mps`` caps the speed (a constant, or one value per table point; default the
    envelope's top speed). ``rest_start``/``rest_end`` start from and stop at rest (open paths).
    With ``identified_steering`` the speed is also capped where the identified understeer
    would need more than the steering limit, where some speed achieves that (the understeer
    gradient grows as the speed falls, so on a tight enough corner none does, and the report's
    warning remains). The result is checked: :class:`InfeasibleReferenceError` names the limit
    and the arc length where no profile is feasible (a corner too tight for any speed in the
    range, say).
    """
    from scipy import sparse
    from scipy.optimize import linprog

    if traj.closed and (rest_start or rest_end):
        raise TrajectoryError("a closed path cannot start or end at rest")
    e, f, L = envelope, safety, params.wheelbase_m
    # The curvature bound is the path's own: no speed fixes it.
    bent = _violation(np.arange(len(traj.x)) * traj.ds_m, np.abs(traj.kappa), e.kappa_max_1pm,
                      "curvature", "1/m", " (the steering limit; no speed profile fixes that)")
    if bent is not None:
        raise InfeasibleReferenceError(f"the path is infeasible at any speed: {bent.message()}")
    n_tab = len(traj.x)
    stride = max(int(np.ceil((n_tab - 1) / LP_POINTS)), 1)
    idx = np.arange(0, n_tab, stride)
    if idx[-1] != n_tab - 1:
        idx = np.append(idx, n_tab - 1)
    s = idx * traj.ds_m
    k, dk = np.abs(traj.kappa[idx]), np.abs(traj.dkappa[idx])
    ddk = np.abs(np.gradient(traj.dkappa, traj.ds_m))[idx]
    cap = np.full(len(idx), e.v_max_mps)  # the envelope's top speed has eq. 24's margin
    if v_cap_mps is not None:
        vc = np.asarray(v_cap_mps, dtype=float)
        cap = np.minimum(cap, vc[idx] if vc.ndim else float(vc))
    with np.errstate(divide="ignore", invalid="ignore"):
        cap = np.minimum(cap, np.sqrt(f * e.a_lat_max_mps2 / k))
        cap = np.minimum(cap, f * e.w_max_radps / (L * dk))
        # The steering rate's change per period, T L (a kappa' + v^2 kappa''), within dw_max.
        room = f * e.dw_max_radps / (e.ts * L) - f * e.a_max_mps2 * dk
        cap = np.minimum(cap, np.where(room > 0.0, np.sqrt(np.maximum(room, 0.0) / ddk), 0.0))
    if identified_steering:
        v_grid = np.linspace(e.v_min_mps, e.v_max_mps, 151)
        cap = np.minimum(cap, np.maximum(_identified_steering_cap(
            traj.kappa[idx], params, limits.delta_max_rad * f, v_grid), e.v_min_mps))
    cap = np.maximum(np.nan_to_num(cap, nan=0.0, posinf=e.v_max_mps), 0.0)
    m = len(idx)
    h = np.diff(s)
    # Rows: |w_i+1 - w_i| <= 2 a h (acceleration), |second difference| <= jerk bound.
    d1 = sparse.diags([-np.ones(m - 1), np.ones(m - 1)], [0, 1], shape=(m - 1, m))
    rows_d1 = sparse.vstack([d1, -d1])
    b_d1 = np.tile(2.0 * f * e.a_max_mps2 * h, 2)
    hm = 0.5 * (h[:-1] + h[1:])
    d2 = sparse.diags([1.0 / h[:-1], -(1.0 / h[:-1] + 1.0 / h[1:]), 1.0 / h[1:]], [0, 1, 2],
                      shape=(m - 2, m)) / hm[:, None] if m > 2 else None
    w_ub = cap**2
    # Outside a rest phase the speed stays in the identified range; a rest phase is as long as
    # accelerating from 0 to v_min takes, with room for the jerk bound.
    w_lb = np.full(m, e.v_min_mps**2)
    launch = 2.0 * e.v_min_mps**2 / (2.0 * f * e.a_max_mps2)
    if rest_start:
        w_lb[s <= launch] = 0.0
    if rest_end:
        w_lb[s >= s[-1] - launch] = 0.0
    low = np.flatnonzero(w_ub < w_lb)
    if low.size:
        j = int(low[0])
        raise InfeasibleReferenceError(
            f"no speed profile: at s = {s[j]:.2f} m the limits cap the speed at {cap[j]:.3g} m/s, "
            f"below the identified range's {e.v_min_mps:g} m/s (curvature {traj.kappa[idx[j]]:.3g} "
            f"1/m, its change {traj.dkappa[idx[j]]:.3g} 1/m^2)")
    bounds = np.column_stack([w_lb, w_ub])
    if rest_start:
        bounds[0] = (0.0, 0.0)
    if rest_end:
        bounds[-1] = (0.0, 0.0)
    a_eq = b_eq = None
    if traj.closed:
        a_eq = sparse.csr_matrix(([1.0, -1.0], ([0, 0], [0, m - 1])), shape=(1, m))
        b_eq = np.zeros(1)
    def solve(v_ref: NDArray, jerk_factor: float) -> NDArray:
        rows, b = [rows_d1], [b_d1]
        if d2 is not None:
            # Per period, |da| ~ T v |da/ds| = T v |w''| / 2 <= da_max.
            jb = 2.0 * jerk_factor * f * e.da_max_mps2 / (e.ts * np.maximum(v_ref[1:-1], 0.05))
            rows += [sparse.csr_matrix(d2), sparse.csr_matrix(-d2)]
            b += [jb, jb]
        res = linprog(-np.ones(m), A_ub=sparse.vstack(rows).tocsr(), b_ub=np.concatenate(b),
                      A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs")
        if res.status != 0 or res.x is None:
            raise InfeasibleReferenceError(f"no speed profile within the limits ({res.message})")
        return np.maximum(res.x, 0.0)

    def to_table(w: NDArray) -> NDArray:
        v_tab = np.sqrt(np.interp(np.arange(n_tab) * traj.ds_m, s, w))
        if not rest_start:
            v_tab[0] = max(v_tab[0], REST_MPS * 2)
        if not rest_end:
            v_tab[-1] = max(v_tab[-1], REST_MPS * 2)
        if np.any(v_tab[1:-1] <= 0.0):
            j = int(np.argmax(v_tab[1:-1] <= 0.0)) + 1
            raise InfeasibleReferenceError(
                f"no speed profile: the limits allow no motion at s = {j * traj.ds_m:.2f} m "
                f"(curvature {traj.kappa[j]:.3g} 1/m, its change {traj.dkappa[j]:.3g} 1/m^2)")
        return v_tab

    # The jerk bound needs the speed: take it from the previous iterate (the first from the
    # caps), then tighten the bound where the check on the true per-period change still finds
    # it exceeded (the bound is a pointwise approximation of a change over a period).
    v_ref = np.maximum(cap, 0.05)
    for _ in range(LP_ITERATIONS):
        w = solve(v_ref, 1.0)
        v_ref = np.sqrt(w)
    factor = 1.0
    for _ in range(JERK_RETRIES):
        out = traj.with_speed_profile(
            to_table(w), source=source if source is not None else traj.source + " (speed profile)")
        report = check_feasibility(out, params, envelope, limits)
        if report.feasible or any(v.quantity != "acceleration change"
                                  for v in report.violations):
            break
        worst = max(v.worst / v.limit for v in report.violations)
        factor *= 0.98 / worst
        w = solve(v_ref, factor)
    report.raise_if_infeasible("the fastest speed profile within the limits")
    return out


def limit_speed(
    traj: Trajectory,
    params: VehicleParams = SAV,
    limits: ActuatorLimits = SAV_LIMITS,
    *,
    identified_steering: bool = False,
    envelope: OperatingEnvelope = DEFAULT_ENVELOPE,
) -> Trajectory:
    """Lower the speed profile of ``traj`` until it is feasible: :func:`speed_profile` with the
    present profile as the cap (so the speed is only ever lowered, and raised to v_min where
    it was below outside a rest phase); a rest at either end is kept."""
    rest = rest_phases(traj, envelope.v_min_mps)
    cap = np.where(rest, traj.v, np.maximum(traj.v, envelope.v_min_mps))
    return speed_profile(
        traj, cap, rest_start=bool(rest[0]), rest_end=bool(rest[-1]) and not traj.closed,
        identified_steering=identified_steering, params=params, envelope=envelope,
        limits=limits, source=traj.source + " (speed lowered to be feasible)",
    )
