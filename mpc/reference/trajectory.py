"""Reference trajectories: arc length, C2 curvature, speed and time laws, Frenet projection.

A :class:`Trajectory` is the reference Gamma of the paper's eq. (1) re-expressed along its arc
length s (metres): position r(s) = (x_r, y_r), heading psi_r(s) (rad), curvature
kappa(s) = dpsi_r/ds (1/m), its derivative dkappa/ds (1/m^2), the speed profile v_r(s) (m/s) and
the time law t(s) (s), with s(t) its inverse.

It is stored as tables on a uniform grid of step ``ds_m`` (a few millimetres) and evaluated by
cubic Hermite interpolation that uses the exact derivative of each quantity (dx/ds = cos psi,
dy/ds = sin psi, dpsi/ds = kappa, dkappa/ds, dv/ds), so evaluation is vectorised, fast and
accurate to far below a millimetre. The tables come from one of three builders:

- :meth:`Trajectory.from_curvature`: an analytic curvature kappa(s) integrated exactly
  (clothoids, arcs, blends); curvature is as smooth as the function given.
- :func:`mpc.reference.path_fit.from_path`: measured or sampled points ``x, y`` smoothed by a
  quintic smoothing spline. A quintic spline is C4, so kappa = (x'y'' - y'x'')/|r'|^3 is C2
  (Assumption 1); the largest distance from the points to the smoothed path is reported.
- :func:`mpc.reference.path_fit.from_timed_path`: time-stamped samples ``t, x, y`` (eq. 1): the path
  as above, and the time law s(t) from the samples, smoothed by a cubic smoothing spline.

The two builders from points live in :mod:`mpc.reference.path_fit` (the checks, the spline of
:mod:`mpc.reference.smoothing`, the arc-length tables), which builds on this module; this module is
the tables and their evaluation.

Closed loops are handled: geometry and speed are periodic with the lap length, and a trajectory
of ``laps`` laps has arc length running from 0 to ``laps * length_m`` (s is *not* wrapped in the
public API, so it increases monotonically along a run).

The Frenet projection (:meth:`Trajectory.project`) implements eqs. (3)-(4): the vehicle position
is r(s_bar) + e_y n(s_bar) with n = (-sin psi_r, cos psi_r), and psi = psi_r(s_bar) + e_psi.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc.reference import project_compiled, tables_compiled

DEFAULT_DS_M = 0.005  # table step: Hermite error ~ ds^4 * |kappa|^3, far below a micrometre
# 1 - kappa e_y at or below this is the Frenet singularity (Assumption 2); the margin above 0
# absorbs rounding at the centre of curvature itself, where every point is equally close.
FRENET_MIN_DENOM = 1e-6


class TrajectoryError(ValueError):
    """A reference that cannot be built (too few points, repeated points, bad time law...)."""


class FrenetError(ValueError):
    """The vehicle is outside the validity region of the Frenet frame (Assumption 2)."""


def wrap_angle(a: ArrayLike) -> NDArray:
    """Wrap angles (rad) to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class FrenetPoint:
    """Frenet coordinates of a pose (eqs. 3-4).

    ``s_m``: arc length of the orthogonal projection s_bar (unwrapped over laps);
    ``e_y_m``: lateral error, positive to the left of the reference;
    ``e_psi_rad``: heading error psi - psi_r(s_bar), wrapped to [-pi, pi);
    ``kappa_1pm``: reference curvature at s_bar.
    """

    s_m: float
    e_y_m: float
    e_psi_rad: float
    kappa_1pm: float


@dataclass(frozen=True)
class ReferenceSample:
    """Reference quantities at one or more arc lengths (arrays broadcast like the input s)."""

    s_m: NDArray
    x_m: NDArray
    y_m: NDArray
    psi_rad: NDArray
    kappa_1pm: NDArray
    dkappa_1pm2: NDArray
    v_mps: NDArray
    a_mps2: NDArray  # longitudinal acceleration of the time law, v dv/ds = d(v^2/2)/ds
    t_s: NDArray


def cumulative_simpson(f: NDArray, dx: float, initial: float = 0.0) -> NDArray:
    """The cumulative integral of samples ``f`` (at least 3, spacing ``dx``) by Simpson's rule
    on each interval: the quadratic through the interval's two ends and its next neighbour
    (the previous one for the last interval), ``initial`` first. The arithmetic of
    ``scipy.integrate.cumulative_simpson`` for equal intervals, in the same order (tests
    compare them bit for bit): here so that building a reference does not import
    scipy.integrate (0.6 s of a run's start-up)."""
    f = np.asarray(f, dtype=float)
    if f.shape[-1] < 3 or f.ndim != 1:
        raise ValueError("cumulative_simpson needs a 1-D array of at least 3 samples")
    d = np.broadcast_to(np.asarray(dx, dtype=float), (f.shape[0] - 1,))

    def halves(y: NDArray, dd: NDArray) -> NDArray:
        return dd[:-1] / 3 * (5 * y[:-2] / 4 + 2 * y[1:-1] - y[2:] / 4)

    h1 = halves(f, d)
    h2 = np.flip(halves(np.flip(f), np.flip(d)))
    sub = np.empty(f.shape[0] - 1)
    sub[:-1:2] = h1[::2]
    sub[1::2] = h2[::2]
    sub[-1] = h2[-1]
    res = np.cumsum(sub)
    res += float(initial)
    return np.concatenate(([float(initial)], res))


def _periodic_gradient(f: NDArray, h: float, closed: bool) -> NDArray:
    """Second-order finite difference on a uniform grid, periodic when ``closed``."""
    if not closed:
        return np.gradient(f, h, edge_order=2)
    core = f[:-1]  # last sample repeats the first
    d = (np.roll(core, -1) - np.roll(core, 1)) / (2 * h)
    return np.append(d, d[0])


@dataclass(frozen=True)
class Trajectory:
    """A reference trajectory tabulated along its arc length (see the module docstring).

    Tables hold one lap (closed) or the whole path (open) on the grid s_j = j * ds_m,
    j = 0..n; for a closed path the last entry repeats the first (psi differs by the turning
    number times 2 pi; evaluated past the first lap, psi keeps increasing by that much per lap, so
it is continuous in s). Build with the ``from_*`` class methods.
    """

    ds_m: float
    x: NDArray
    y: NDArray
    psi: NDArray
    kappa: NDArray
    dkappa: NDArray
    v: NDArray
    dv: NDArray
    t: NDArray  # time at each grid point, t[0] = 0
    closed: bool
    laps: int = 1
    source: str = ""
    smoothing_deviation_m: float = 0.0
    timing_deviation_s: float = 0.0  # a time-stamped path: how far the time law is from them

    def __post_init__(self) -> None:
        # Plain-float copies for the scalar evaluators on the control step's hot path.
        object.__setattr__(self, "_length", float(self.ds_m * (len(self.x) - 1)))
        object.__setattr__(self, "_n", len(self.x) - 1)
        # The Hermite slopes of x and y, computed once: per call they cost O(table), about
        # 0.3 ms on a 100 m reference at 5 mm, for 11 points of an MPC horizon.
        object.__setattr__(self, "_cos_psi", np.cos(self.psi))
        object.__setattr__(self, "_sin_psi", np.sin(self.psi))
        # The time law's constant acceleration per cell (see _time_law), and the acceleration
        # at each grid point as d(v^2/2)/ds, which stays finite where v = 0 (a start from rest
        # has v ~ sqrt(s): dv/ds is infinite there, v dv/ds is not).
        w = self.v * self.v
        object.__setattr__(self, "_cell_acc", np.diff(w) / (2.0 * self.ds_m))
        object.__setattr__(self, "_acc", 0.5 * _periodic_gradient(w, self.ds_m, self.closed))

    # ------------------------------------------------------------------ sizes
    @property
    def length_m(self) -> float:
        """Arc length of one lap (closed) or of the whole path (open), m."""
        return self._length

    @property
    def total_length_m(self) -> float:
        """Arc length of the whole reference (all laps), m."""
        return self.length_m * self.laps

    @property
    def lap_time_s(self) -> float:
        return float(self.t[-1])

    @property
    def duration_s(self) -> float:
        """Time the reference takes from s = 0 to its end, s."""
        return self.lap_time_s * self.laps

    # ------------------------------------------------------------- evaluation
    def sample(self, s: ArrayLike) -> ReferenceSample:
        """All reference quantities at arc length(s) ``s`` (m), vectorised: one compiled call
        (:func:`mpc.reference.tables_compiled.sample_into`; its numpy twin is the tests'
        oracle, tests/oracles/reference.py).

        Beyond the ends of an open path the reference continues as a straight line along the
        end tangent at the end speed (so an MPC horizon past the end stays well defined).
        """
        s_arr = np.asarray(s, dtype=float)
        return ReferenceSample(s_arr, *tables_compiled.sample(self, s_arr))

    def position(self, s: ArrayLike) -> tuple[NDArray, NDArray]:
        r = self.sample(s)
        return r.x_m, r.y_m

    def heading(self, s: ArrayLike) -> NDArray:
        """Reference heading psi_r(s) (rad), continuous over laps; beyond the ends of an open
        path, the end tangent's. The same values as ``sample(s).psi_rad``, computed alone."""
        return tables_compiled.headings(self, s)

    def curvature(self, s: ArrayLike) -> NDArray:
        return self.sample(s).kappa_1pm

    def speed(self, s: ArrayLike) -> NDArray:
        return self.sample(s).v_mps

    def time_at(self, s: ArrayLike) -> NDArray:
        """Time law t(s), s."""
        return self.sample(s).t_s

    def s_at_time(self, t: ArrayLike) -> NDArray:
        """Time law s(t) (m): where the reference is at time ``t`` (s); 0 before the start.

        The exact inverse of :meth:`time_at` (constant acceleration over each table cell).
        After the end, a closed path goes on lapping and an open one continues along its end
        tangent at its end speed (it stays at the end if that is 0), as :meth:`sample` does.
        """
        return tables_compiled.s_at_times(self, t)

    # ------------------------------------------------------------- projection
    def project(
        self,
        x: float,
        y: float,
        psi: float,
        s_hint: float | None = None,
        window_m: float = 1.0,
    ) -> FrenetPoint:
        """Frenet coordinates (eqs. 3-4) of the pose (x, y, psi) in m, m, rad.

        With ``s_hint`` (the previous s_bar) the closest point is searched within +-window_m of
        it; when the minimum falls on the window's edge (the vehicle moved further, or the path
        comes back close to itself) a global search over the whole path is made instead. The
        candidate is refined by Newton's method on (p - r(s)) . t(s) = 0, whose derivative is
        -(1 - kappa e_y). Raises :class:`FrenetError` where 1 - kappa e_y <= 0 (Assumption 2).
        Computed by the compiled kernel :func:`mpc.reference.project_compiled.project`.

        A pure function of its arguments; a control loop follows a car with
        :class:`mpc.frenet.FrenetTracker`, which keeps the hint.
        """
        ok, s, e_y, e_psi, rk = project_compiled.project(
            float(x), float(y), float(psi), s_hint is not None,
            0.0 if s_hint is None else float(s_hint), float(window_m), self.x, self.y,
            self.psi, self.kappa, self.dkappa, self.ds_m, self.length_m, self.closed,
            FRENET_MIN_DENOM)
        if not ok:
            raise FrenetError(
                f"pose ({x:.3f}, {y:.3f}) is beyond the centre of curvature at s = {s:.3f} m "
                f"(1 - kappa e_y = {1.0 - rk * e_y:.3f} <= 0, Assumption 2)"
            )
        return FrenetPoint(float(s), float(e_y), float(e_psi), float(rk))

    def speed_curvature(self, s: float) -> tuple[float, float, float]:
        """v_r (m/s), kappa (1/m) and dkappa/ds (1/m^2) at one arc length, in plain floats.

        The control loops call this every period; past the end of an open path it gives the
        end speed and zero curvature, like :meth:`sample`. One compiled call
        (:func:`mpc.reference.tables_compiled.speed_curvature`); its readable twin is the
        tests' oracle (tests/oracles/reference.py).
        """
        return tables_compiled.speed_curvature(self, s)

    # ---------------------------------------------------------------- variants
    def with_laps(self, laps: int) -> Trajectory:
        """The same closed reference driven ``laps`` times."""
        if laps < 1:
            raise TrajectoryError(f"laps must be at least 1, got {laps}")
        if laps > 1 and not self.closed:
            raise TrajectoryError("laps > 1 needs a closed path")
        return replace(self, laps=int(laps))

    def with_speed_profile(self, v_mps: ArrayLike, source: str | None = None) -> Trajectory:
        """The same path with a new speed profile: a constant or one value per table point."""
        v = np.broadcast_to(np.asarray(v_mps, dtype=float), self.x.shape).copy()
        _check_speed(v, self.closed)
        if self.closed:
            v[-1] = v[0]
        dv = _periodic_gradient(v, self.ds_m, self.closed)
        return replace(
            self,
            v=v,
            dv=dv,
            t=_time_law(v, self.ds_m),
            source=self.source if source is None else source,
        )

    # ---------------------------------------------------------------- builders
    @classmethod
    def from_curvature(
        cls,
        kappa: Callable[[NDArray], NDArray],
        dkappa: Callable[[NDArray], NDArray],
        length_m: float,
        speed: float | Callable[[NDArray], NDArray],
        *,
        x0: float = 0.0,
        y0: float = 0.0,
        psi0: float = 0.0,
        closed: bool = False,
        source: str = "analytic",
        ds_m: float = DEFAULT_DS_M,
    ) -> Trajectory:
        """Integrate an analytic curvature kappa(s) (1/m) with derivative dkappa(s) (1/m^2).

        psi = psi0 + int kappa, x = x0 + int cos psi, y = y0 + int sin psi, by Simpson's rule on
        the table grid (error ~ ds^4). ``speed`` is a constant (m/s) or a function of s. With
        ``closed`` the end must meet the start in position and tangent (checked to 1 mm and
        1 mrad) and the tables are made exactly periodic.
        """
        n = max(int(np.ceil(length_m / ds_m)), 4)
        ds = length_m / n
        s = np.arange(n + 1) * ds
        k = np.asarray(kappa(s), dtype=float) * np.ones_like(s)
        dk = np.asarray(dkappa(s), dtype=float) * np.ones_like(s)
        psi = psi0 + cumulative_simpson(k, dx=ds, initial=0.0)
        x = x0 + cumulative_simpson(np.cos(psi), dx=ds, initial=0.0)
        y = y0 + cumulative_simpson(np.sin(psi), dx=ds, initial=0.0)
        if closed:
            gap = np.hypot(x[-1] - x[0], y[-1] - y[0])
            dpsi = float(wrap_angle(psi[-1] - psi[0]))
            if gap > 1e-3 or abs(dpsi) > 1e-3:
                raise TrajectoryError(
                    f"curvature does not close the loop: end is {gap:.4f} m and "
                    f"{dpsi:.4f} rad from the start"
                )
            x[-1], y[-1] = x[0], y[0]
            k[-1], dk[-1] = k[0], dk[0]
        v = speed(s) if callable(speed) else np.full_like(s, float(speed))
        v = np.asarray(v, dtype=float) * np.ones_like(s)
        _check_speed(v, closed)
        if closed:
            v[-1] = v[0]
        return cls(
            ds_m=ds,
            x=x,
            y=y,
            psi=psi,
            kappa=k,
            dkappa=dk,
            v=v,
            dv=_periodic_gradient(v, ds, closed),
            t=_time_law(v, ds),
            closed=closed,
            source=source,
        )


# ---------------------------------------------------------------------- helpers
def _check_speed(v: NDArray, closed: bool) -> None:
    """A speed profile: finite and positive, but for a rest (v = 0) at an end of an open path."""
    if not np.all(np.isfinite(v)) or np.any(v < 0.0):
        raise TrajectoryError("the reference speed must be finite and not negative")
    inner = v if closed else v[1:-1]
    if np.any(inner <= 0.0):
        raise TrajectoryError(
            "the reference speed must be positive but at the ends of an open path (a start "
            "from rest or a stop at the end)"
        )


def _time_law(v: NDArray, ds: float) -> NDArray:
    """t(s), t(0) = 0: constant acceleration over each table cell, so a cell takes
    2 ds / (v_i + v_i+1). Exact for the piecewise-constant acceleration it assumes, second order
    for any smooth profile, and finite where the profile starts or ends at rest (v ~ sqrt(s),
    where int ds / v is integrable but a quadrature of 1 / v is not)."""
    return np.concatenate([[0.0], np.cumsum(2.0 * ds / (v[:-1] + v[1:]))])
