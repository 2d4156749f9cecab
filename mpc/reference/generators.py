"""Analytic reference generators: piecewise-constant profiles joined by C2 blends.

A profile f(s) (curvature in 1/m, or speed in m/s) is given as segments of constant value; at
each junction s_k it moves from the previous value to the next over a blend of length b_k
centred on s_k, by the quintic smoothstep S(u) = 10u^3 - 15u^4 + 6u^5, whose first and second
derivatives vanish at both ends. So f is C2 everywhere, as Assumption 1 asks of the curvature:

    f(s) = f_0 + sum_k (f_k - f_{k-1}) S((s - s_k + b_k/2) / b_k)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc.reference.trajectory import Trajectory


def smoothstep(u: ArrayLike) -> NDArray:
    """Quintic smoothstep on [0, 1], clamped outside."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def smoothstep_d1(u: ArrayLike) -> NDArray:
    """Derivative of :func:`smoothstep` with respect to u (zero outside [0, 1])."""
    u = np.asarray(u, dtype=float)
    inside = (u > 0.0) & (u < 1.0)
    return np.where(inside, 30.0 * u**2 * (1.0 - u) ** 2, 0.0)


@dataclass(frozen=True)
class BlendedProfile:
    """Piecewise-constant values joined by quintic blends (see the module docstring)."""

    values: tuple[float, ...]
    junctions_m: tuple[float, ...]
    blends_m: tuple[float, ...]

    @classmethod
    def from_segments(
        cls, lengths_m: Sequence[float], values: Sequence[float], blends_m: Sequence[float] | float
    ) -> BlendedProfile:
        """Segments of the given lengths and values; ``blends_m`` per junction or one for all."""
        if len(lengths_m) != len(values) or not lengths_m:
            raise ValueError("one value per segment is needed")
        junctions = tuple(float(x) for x in np.cumsum(lengths_m)[:-1])
        if np.ndim(blends_m) == 0:
            blends = (float(blends_m),) * len(junctions)  # type: ignore[arg-type]
        else:
            blends = tuple(float(b) for b in blends_m)  # type: ignore[union-attr]
        if len(blends) != len(junctions):
            raise ValueError("one blend length per junction is needed")
        edges = np.concatenate([[0.0], np.cumsum(lengths_m)])
        for k, b in enumerate(blends):
            # Each blend must fit within the half-segments on either side of its junction.
            room = min(lengths_m[k], lengths_m[k + 1]) if k + 1 < len(lengths_m) else lengths_m[k]
            if not 0.0 < b <= room * (1.0 + 1e-9):
                raise ValueError(
                    f"blend {k} ({b} m) does not fit between segments ending at "
                    f"{edges[k + 1]:.2f} m"
                )
        return cls(tuple(float(v) for v in values), junctions, blends)

    @property
    def length_m(self) -> float:
        return float(self.junctions_m[-1]) if self.junctions_m else 0.0

    def __call__(self, s: ArrayLike) -> NDArray:
        s = np.asarray(s, dtype=float)
        f = np.full_like(s, self.values[0])
        for k, (sk, b) in enumerate(zip(self.junctions_m, self.blends_m, strict=True)):
            f = f + (self.values[k + 1] - self.values[k]) * smoothstep((s - sk + 0.5 * b) / b)
        return f

    def derivative(self, s: ArrayLike) -> NDArray:
        s = np.asarray(s, dtype=float)
        d = np.zeros_like(s)
        for k, (sk, b) in enumerate(zip(self.junctions_m, self.blends_m, strict=True)):
            step = self.values[k + 1] - self.values[k]
            d = d + step / b * smoothstep_d1((s - sk + 0.5 * b) / b)
        return d


@dataclass(frozen=True)
class Segment:
    """A piece of an analytic reference: its length (m), curvature (1/m) and speed (m/s)."""

    length_m: float
    kappa_1pm: float
    v_mps: float

    @classmethod
    def straight(cls, length_m: float, v_mps: float) -> Segment:
        return cls(length_m, 0.0, v_mps)

    @classmethod
    def arc(cls, radius_m: float, angle_rad: float, v_mps: float) -> Segment:
        """An arc of the given radius; positive ``angle_rad`` turns left."""
        return cls(radius_m * abs(angle_rad), float(np.sign(angle_rad)) / radius_m, v_mps)


def from_segments(
    segments: Sequence[Segment],
    *,
    kappa_blend_m: float = 0.8,
    speed_blend_m: float | None = None,
    accel_mps2: float = 0.4,
    source: str = "segments",
    closed: bool = False,
    x0: float = 0.0,
    y0: float = 0.0,
    psi0: float = 0.0,
) -> Trajectory:
    """A reference from segments: curvature and speed profiles blended C2 at the junctions.

    The curvature blend is ``kappa_blend_m`` (shortened where a segment is shorter). The speed
    blend at each junction is long enough that the peak acceleration v dv/ds of the smoothstep
    (at most v_max * 15/8 * dv / blend) stays below ``accel_mps2``, unless ``speed_blend_m``
    fixes it; a speed change whose blend does not fit in its two segments is refused
    (ValueError), so a design never breaks its acceleration silently.
    A blend centred on its junction is antisymmetric about it (S(u) + S(1 - u) = 1), so the
    integral of kappa, and with it each arc's heading change, equals that of the sharp profile.
    """
    lengths = [seg.length_m for seg in segments]
    kappas = [seg.kappa_1pm for seg in segments]
    speeds = [seg.v_mps for seg in segments]
    kb = [min(kappa_blend_m, lengths[k], lengths[k + 1]) for k in range(len(segments) - 1)]
    if speed_blend_m is None:
        sb = []
        for k in range(len(segments) - 1):
            dv = abs(speeds[k + 1] - speeds[k])
            need = 1.875 * max(speeds[k], speeds[k + 1]) * dv / accel_mps2 if dv else 0.1
            room = min(lengths[k], lengths[k + 1])
            if need > room * (1.0 + 1e-9):
                raise ValueError(
                    f"speed change {speeds[k]} -> {speeds[k + 1]} m/s at segment {k + 1} needs "
                    f"{need:.2f} m to stay within {accel_mps2} m/s^2, but only {room:.2f} m fit"
                )
            sb.append(max(need, 0.1))
    else:
        sb = [min(speed_blend_m, lengths[k], lengths[k + 1]) for k in range(len(segments) - 1)]
    kappa = BlendedProfile.from_segments(lengths, kappas, kb)
    speed = BlendedProfile.from_segments(lengths, speeds, sb)
    return Trajectory.from_curvature(
        kappa,
        kappa.derivative,
        float(sum(lengths)),
        speed,
        x0=x0,
        y0=y0,
        psi0=psi0,
        closed=closed,
        source=source,
    )
