"""The car's operating envelope: one source of truth for the feasibility check and the terminal
certificate.

A reference is admitted when everything it asks of the car lies inside an
:class:`OperatingEnvelope`; the LPV MPC's terminal ingredients (:mod:`mpc.lpv.terminal`) are
certified once for the whole envelope, not per reference. So what ``testbed trajectory`` accepts
is exactly what the certificate covers, and what ``testbed run`` runs.

The envelope of a parameter set (:func:`envelope_for`) is the tighter of the car's limits with
their feedback headroom (:class:`mpc.vehicle.ActuatorLimits`) and what the MPC's own bounds
allow (the paper's eqs. 24-25 and the input room of the terminal law):

===========================  =============================  =====================================
reference demand             symbol, unit                   bound
===========================  =============================  =====================================
speed                        v_r, m/s                       [v_min, v_max]: the identified range,
                                                            and eqs. 24-25 with e_max,v; below
                                                            v_min only in a rest phase (below)
curvature                    |kappa|, 1/m                   kappa_max: L kappa + e_max,delta
                                                            within the steering limit (eq. 24),
                                                            atan(L kappa) within the headroom
lateral acceleration         v^2 |kappa|, m/s^2             a_lat_max
acceleration                 |v dv/ds|, m/s^2               a_max = headroom x the car's limit
steering rate                L v |dkappa/ds|, rad/s         w_max = headroom x the car's limit
acceleration change          |a_r(t + T_s) - a_r(t)|, m/s^2 da_max per period
steering-rate change         |w_r(t + T_s) - w_r(t)|, rad/s dw_max per period
===========================  =============================  =====================================

The steering rate is that of the LPV model's reference steering L kappa (eq. 10); it bounds the
kinematic rate L v kappa' / (1 + (L kappa)^2) too. The per-period changes are what the terminal
law's Delta-u room needs: the terminal law may use u~max = u_max - T_s (a_max, w_max) of each
input (eq. 11 units), and its change per period is at most 2 u~max by the triangle inequality,
so the reference may change its own input by at most Delta u_max - 2 u~max per period. da_max
and dw_max are exactly that, so neither room is tighter than the other.

**Rest phases.** A reference may start and end at rest (v_r = 0). Below v_min the identified
tyres are extrapolations and the LPV model's lateral error is barely controllable (rho1 -> 0):
the envelope's speed range is not met there, and the terminal certificate does not cover it.
Such a stretch is admitted only as a rest phase: a maximal stretch below v_min that reaches
v_r = 0 at an end of an open path. The other bounds hold there too.

The scheduling parameters the certificate covers (:meth:`OperatingEnvelope.parameter_box`):
rho1 = v_r in [v_min, v_max], changing by at most T_s a_max per period;
rho2 = kappa cos(e_psi) / (1 - kappa e_y) (eq. 23) in +-kappa_max / (1 - kappa_max e_max,y),
changing by at most T_s w_max / L / (1 - kappa_max e_max,y)^2 per period (the largest dkappa of
one period times d rho2 / d kappa). The errors are frozen at the measurement (eq. 23), so their
own change between two measurements is not part of that bound, as in the paper.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from mpc.params import MPCParams
from mpc.vehicle import SAV_LIMITS, ActuatorLimits


@dataclass(frozen=True)
class ParameterBox:
    """Range of the scheduling parameters (rho1, rho2) and of their change per control period."""

    rho_min: tuple[float, float]
    rho_max: tuple[float, float]
    drho_max: tuple[float, float]

    @property
    def centre(self) -> NDArray:
        return 0.5 * (np.asarray(self.rho_min) + np.asarray(self.rho_max))

    def vertices(self) -> list[NDArray]:
        lo, hi = self.rho_min, self.rho_max
        return [np.array([a, b]) for a in (lo[0], hi[0]) for b in (lo[1], hi[1])]

    def clip(self, rho: NDArray) -> NDArray:
        """rho clipped into the box (clipping never increases a change: it is 1-Lipschitz)."""
        return np.clip(rho, self.rho_min, self.rho_max)

    def successors(self, rho: NDArray) -> list[NDArray]:
        """The corners of the box rho+ can reach from rho in one period: [rho - d, rho + d]
        within the box. The decrease condition is convex in rho+, so these corners suffice."""
        lo = np.maximum(np.asarray(self.rho_min), rho - np.asarray(self.drho_max))
        hi = np.minimum(np.asarray(self.rho_max), rho + np.asarray(self.drho_max))
        return [np.array([a, b]) for a in (lo[0], hi[0]) for b in (lo[1], hi[1])]

    def axis_points(self, i: int, n: int = 0) -> NDArray:
        """Points on axis i: the ends, the ends moved in by one change (the other vertices of
        the set of reachable pairs), and ``n`` evenly spaced points."""
        lo, hi, d = self.rho_min[i], self.rho_max[i], self.drho_max[i]
        pts = [lo, hi, min(lo + d, hi), max(hi - d, lo)]
        if n > 1:
            pts.extend(np.linspace(lo, hi, n).tolist())
        return np.unique(np.round(np.asarray(pts, dtype=float), 12))


@dataclass(frozen=True)
class OperatingEnvelope:
    """What a reference may ask of the car (module table), SI units; ``ts`` the control period."""

    ts: float
    wheelbase_m: float
    v_min_mps: float
    v_max_mps: float
    kappa_max_1pm: float
    a_lat_max_mps2: float
    a_max_mps2: float
    w_max_radps: float
    da_max_mps2: float
    dw_max_radps: float
    e_y_max_m: float

    def parameter_box(self) -> ParameterBox:
        """The scheduling parameters' box and per-period changes (module docstring)."""
        k, e = self.kappa_max_1pm, self.e_y_max_m
        r2 = k / (1.0 - k * e)
        d2 = self.ts * self.w_max_radps / self.wheelbase_m / (1.0 - k * e) ** 2
        return ParameterBox(
            rho_min=(self.v_min_mps, -r2), rho_max=(self.v_max_mps, r2),
            drho_max=(self.ts * self.a_max_mps2, d2),
        )

    def input_room(self, params: MPCParams) -> NDArray:
        """u~max, what the terminal law may use of each input (eq. 11 units): u_max less the
        largest reference input, which by construction equals half the Delta-u room left by
        the largest reference change per period (module docstring)."""
        u_ref = self.ts * np.array([self.a_max_mps2, self.w_max_radps])
        du_ref = self.ts * np.array([self.da_max_mps2, self.dw_max_radps])
        return np.minimum(np.asarray(params.u_max) - u_ref,
                          0.5 * (np.asarray(params.du_max) - du_ref))

    def as_dict(self) -> dict:
        return asdict(self)

    def describe(self) -> str:
        """The envelope in one line, for the command line."""
        return (f"v {self.v_min_mps:g}-{self.v_max_mps:g} m/s (rest phases below), "
                f"|kappa| <= {self.kappa_max_1pm:.3f} 1/m, |a| <= {self.a_max_mps2:g} m/s^2, "
                f"a_lat <= {self.a_lat_max_mps2:g} m/s^2, L v |kappa'| <= "
                f"{self.w_max_radps:g} rad/s, per period |da| <= {self.da_max_mps2:.3g} m/s^2 "
                f"and |dw| <= {self.dw_max_radps:.3g} rad/s")


class EnvelopeError(ValueError):
    """Parameters whose bounds leave no envelope (no input room, no speed range...)."""


def envelope_for(params: MPCParams, limits: ActuatorLimits = SAV_LIMITS) -> OperatingEnvelope:
    """The envelope a reference must stay in for ``params`` on the car with ``limits``."""
    ts, L = params.ts, params.wheelbase_m
    e_y, _e_psi, e_v, e_d = params.e_max
    hr = limits.headroom
    # Eqs. (24)-(25): reference plus error box inside the state limits.
    v_lo = max(limits.v_min_mps, params.v_limits_mps[0] + e_v)
    v_hi = min(limits.v_max_mps, params.v_limits_mps[1] - e_v)
    k_max = min(math.tan(hr * limits.delta_max_rad) / L, (params.delta_max_rad - e_d) / L)
    a_max = min(hr * limits.a_max_mps2, params.a_max_mps2)
    w_max = min(hr * limits.w_delta_max_radps, params.w_max_radps)
    u_room = np.asarray(params.u_max) - ts * np.array([a_max, w_max])
    da, dw = (np.asarray(params.du_max) - 2.0 * u_room) / ts
    problems = []
    if v_hi <= v_lo:
        problems.append(f"no speed range: [{v_lo:g}, {v_hi:g}] m/s")
    if k_max <= 0.0 or k_max * e_y >= 1.0:
        problems.append(f"no curvature range: kappa_max {k_max:.3g} 1/m with e_max,y {e_y} m")
    if np.any(u_room <= 0.0):
        problems.append(f"no input room for the terminal law: u~max {u_room.tolist()}")
    if min(da, dw) <= 0.0:
        problems.append(f"Delta-u limits {params.du_max} leave no room for the reference's own "
                        f"change per period")
    if problems:
        raise EnvelopeError(f"parameters {params.name!r}: " + "; ".join(problems))
    return OperatingEnvelope(
        ts=ts, wheelbase_m=L, v_min_mps=float(v_lo), v_max_mps=float(v_hi),
        kappa_max_1pm=float(k_max), a_lat_max_mps2=float(limits.a_lat_max_mps2),
        a_max_mps2=float(a_max), w_max_radps=float(w_max), da_max_mps2=float(da),
        dw_max_radps=float(dw), e_y_max_m=float(e_y),
    )
