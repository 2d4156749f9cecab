"""Feasibility of a reference against the car's limits (the paper's Assumption 1).

Along the reference, with speed v(s), curvature kappa(s) and L the wheelbase:

==========================  =====================================  ===========================
quantity                    required by the reference              limit (ActuatorLimits)
==========================  =====================================  ===========================
speed                       v                                      [v_min, v_max]
acceleration                v dv/ds                                headroom * a_max
lateral acceleration        v^2 kappa                              a_lat_max
steering angle              atan(L kappa)       (eq. 2, steady)    headroom * delta_max
steering rate               L v dkappa/ds / (1 + (L kappa)^2)      headroom * w_delta_max
==========================  =====================================  ===========================

The steering figures are those of the kinematic model the MPC predicts with (eq. 2), as the
paper's Assumption 1 states them. The identified car understeers strongly, so the report also
gives the identified steady-state steering atan(L kappa) + K_us(v) v^2 kappa
(:meth:`mpc.vehicle.VehicleParams.steady_state_steering`) as a warning when it passes the
steering limit: the reference is then kinematically feasible but the real car (and the ``sav``
plant) will run wide there.

:func:`limit_speed` lowers a speed profile until the reference is feasible: it caps the speed by
the lateral acceleration, steering-rate and (optionally) identified-steering limits, then bounds
the acceleration by a forward-backward pass on v^2 (|d(v^2)/ds| <= 2 a), then smooths it by a
minimum filter followed by a Gaussian blur of the same radius, which never exceeds the caps and
keeps the acceleration bound (both operations preserve a Lipschitz bound on v^2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter1d, minimum_filter1d

from mpc.reference import Trajectory
from mpc.vehicle import SAV, SAV_LIMITS, ActuatorLimits, VehicleParams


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
    delta_rad: NDArray
    w_delta_radps: NDArray
    delta_identified_rad: NDArray
    rear_slip_rad: NDArray  # the identified car's steady rear-axle crab (heading error floor)


def demand(traj: Trajectory, params: VehicleParams = SAV) -> ReferenceDemand:
    """Speed, accelerations, kinematic steering angle and rate, identified steering and the
    identified car's steady rear-axle slip."""
    L = params.wheelbase_m
    s = np.arange(len(traj.x)) * traj.ds_m
    k, dk, v = traj.kappa, traj.dkappa, traj.v
    lk = L * k
    return ReferenceDemand(
        s_m=s,
        v_mps=v,
        a_mps2=v * traj.dv,
        a_lat_mps2=v**2 * k,
        delta_rad=np.arctan(lk),
        w_delta_radps=L * v * dk / (1.0 + lk**2),
        delta_identified_rad=params.steady_state_steering(k, v),
        rear_slip_rad=params.rear_slip_angle(k, v),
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
    limits: ActuatorLimits = SAV_LIMITS,
) -> FeasibilityReport:
    """Check the reference against the car's limits (see the module table)."""
    d = demand(traj, params)
    hr = limits.headroom
    note = f" ({hr:.0%} of the car's limit, leaving room for feedback)"
    checks = [
        _violation(d.s_m, d.v_mps, limits.v_max_mps, "speed", "m/s"),
        _violation(d.s_m, d.v_mps, limits.v_min_mps, "speed", "m/s", " (minimum)", lower=True),
        _violation(d.s_m, np.abs(d.a_mps2), hr * limits.a_max_mps2, "acceleration", "m/s^2", note),
        _violation(
            d.s_m, np.abs(d.a_lat_mps2), limits.a_lat_max_mps2, "lateral acceleration", "m/s^2"
        ),
        _violation(
            d.s_m, np.abs(d.delta_rad), hr * limits.delta_max_rad,
            "steering angle atan(L kappa)", "rad", note,
        ),
        _violation(
            d.s_m, np.abs(d.w_delta_radps), hr * limits.w_delta_max_radps,
            "steering rate", "rad/s", note,
        ),
    ]
    violations = [c for c in checks if c is not None]
    warn = _violation(
        d.s_m, np.abs(d.delta_identified_rad), limits.delta_max_rad,
        "identified steady-state steering", "rad",
        " (the real car's understeer; it will run wide there)",
    )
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
    )


def _identified_steering_cap(
    kappa: NDArray, params: VehicleParams, limit_rad: float, v_grid: NDArray
) -> NDArray:
    """Largest speed on ``v_grid`` such that every lower grid speed keeps the steering in limit."""
    dd = np.abs(params.steady_state_steering(kappa[:, None], v_grid[None, :]))
    ok = np.cumprod(dd <= limit_rad, axis=1).astype(bool)
    idx = ok.sum(axis=1) - 1
    return np.where(idx >= 0, v_grid[np.maximum(idx, 0)], v_grid[0])


def limit_speed(
    traj: Trajectory,
    params: VehicleParams = SAV,
    limits: ActuatorLimits = SAV_LIMITS,
    *,
    identified_steering: bool = False,
    smoothing_radius_m: float = 0.5,
    margin: float = 0.97,
) -> Trajectory:
    """Lower the speed profile of ``traj`` until it is feasible (see the module docstring).

    The speed is only ever lowered (and raised to ``v_min`` where it is below). ``margin``
    (< 1) keeps the result strictly inside the limits. With ``identified_steering`` the speed
    is also capped so that the identified steady-state steering stays within the steering
    limit where some speed in the range achieves it; the understeer gradient grows as the speed
    falls, so on a tight enough corner none does, and the report's warning remains. Raises
    :class:`InfeasibleReferenceError` if the path itself breaks a limit that no speed fixes
    (steering angle).
    """
    hr = limits.headroom * margin
    k, dk = np.abs(traj.kappa), np.abs(traj.dkappa)
    L = params.wheelbase_m
    cap = np.clip(traj.v, limits.v_min_mps, limits.v_max_mps * margin)
    with np.errstate(divide="ignore"):
        cap = np.minimum(cap, np.sqrt(limits.a_lat_max_mps2 * margin / k))
        rate_cap = hr * limits.w_delta_max_radps * (1.0 + (L * k) ** 2) / (L * dk)
    cap = np.minimum(cap, rate_cap)
    if identified_steering:
        v_grid = np.linspace(limits.v_min_mps, limits.v_max_mps, 151)
        cap = np.minimum(
            cap, _identified_steering_cap(traj.kappa, params, limits.delta_max_rad * margin, v_grid)
        )
    cap = np.maximum(cap, limits.v_min_mps)
    w = cap**2
    dw = 2.0 * hr * limits.a_max_mps2 * traj.ds_m
    passes = 2 if traj.closed else 1  # a loop's wrap needs a second sweep
    for _ in range(passes):
        for i in range(1, len(w)):
            w[i] = min(w[i], w[i - 1] + dw)
        if traj.closed:
            w[0] = w[-1] = min(w[0], w[-1])
        for i in range(len(w) - 2, -1, -1):
            w[i] = min(w[i], w[i + 1] + dw)
        if traj.closed:
            w[0] = w[-1] = min(w[0], w[-1])
    r = max(int(smoothing_radius_m / traj.ds_m), 1)
    mode = "wrap" if traj.closed else "nearest"
    core = w[:-1] if traj.closed else w
    eroded = minimum_filter1d(core, size=2 * r + 1, mode=mode)
    smooth = gaussian_filter1d(eroded, sigma=r / 4.0, truncate=4.0, mode=mode)
    if traj.closed:
        smooth = np.append(smooth, smooth[0])
    v_new = np.sqrt(np.maximum(smooth, limits.v_min_mps**2))
    out = traj.with_speed_profile(v_new, source=traj.source + " (speed lowered to be feasible)")
    report = check_feasibility(out, params, limits)
    report.raise_if_infeasible("reference, even with its speed lowered,")
    return out
