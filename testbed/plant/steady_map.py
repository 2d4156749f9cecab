"""The plant's own steady turns, measured on it: which curvature each steering angle holds at
each speed, and so how much of the car's steering a reference asks (testbed.grip).

VEHICLE.md's steady steering, atan(L kappa) + K_us v^2 kappa, is the identified single-track
model linearised for small slip angles. The `sav` plant is the four-wheel car in MuJoCo, with
Ackermann front wheels, each wheel's own velocity and slip angle, and the rear differential.
In a tight slow turn its slip angles reach 0.2-0.4 rad (the identified cornering stiffness is
only about 2 N/rad per front wheel) and the linear formula runs ahead of the car: with tyres
x0.6 at 0.7 m/s, 0.6 rad holds 1.42 1/m on the plant, against 1.71 by the formula (1.65 by
the compensation's nonlinear single-track model), and 0.7 rad holds no more than 0.6 does. The
car's steering authority there ends before its servo's limit, and only a measurement on the
plant says where.

:func:`measure` drives the plant at each speed of a grid through a staircase of steering
angles, holding each for :data:`SETTLE_S` (the speed held by a proportional acceleration
command), and records the curvature r / v it settles into. Each step starts where the last one
ended, so that the turn settles from nearby. Where the car cannot hold the speed (its drive
gives out before its steering at 1:15 above about 1.4 m/s) or spins, the rest of that speed's
row is extrapolated from its last two measured angles: the map is about steering, and a
drive's limit is no steering limit. ``ideal`` needs no measurement: it holds tan(delta) / L.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from testbed.plant.errors import PlantDiverged
from testbed.plant.steady_turn import (
    AVERAGE_S,
    FIRST_HOLD_S,
    HOLD_S,
    SPEED_GAIN_PER_S,
    car_key,
)

# The grid: the operating envelope's speeds, and the steering angles up to the servo's limit.
# The speeds are closer at the low end, where the tightest turns are: there the authority
# ends at the servo's limit below about 0.7 m/s and at the tyres' above, and a coarser grid
# interpolates across that kink (0.5 and 0.75 m/s put tyres x0.6 at 1.56 1/m at 0.7 m/s,
# against 1.44 measured there).
SPEEDS_MPS = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0)
ANGLES_RAD = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.65, 0.7)
# How long each angle is held (the first, from the reset, longer), over how much of its end
# the curvature is averaged, and the speed-holding gain: testbed.plant.steady_turn's, which
# holds a turn the same way (the lateral mode settles within 1 % in 1.5 s).
SETTLE_S, FIRST_SETTLE_S = HOLD_S, FIRST_HOLD_S
# A turn in which the speed cannot be held within this share is not a steady turn at it.
SPEED_TOLERANCE = 0.02


@dataclass(frozen=True)
class SteadyMap:
    """Steady curvature ``curvature_1pm[i, j]`` (1/m) the plant holds at speed
    ``speeds_mps[i]`` with steering ``angles_rad[j]`` (rad). Where the car could not hold
    that speed in that turn (its drive gives out first: 1:15 at 2 m/s beyond about 2.7 m/s^2)
    or spun, the entry is extrapolated from the row's last two measured angles
    (:func:`measure`)."""

    speeds_mps: NDArray
    angles_rad: NDArray
    curvature_1pm: NDArray

    def capacity_1pm(self, v_mps: float) -> float:
        """The tightest steady curvature (1/m) the car holds at ``v_mps``, at any angle (NaN
        where the map holds no turn at that speed): :func:`authority`'s, for a curvature of
        1 1/m."""
        return float(1.0 / authority(self, 1.0, v_mps)[0])


def kinematic(wheelbase_m: float, angles: tuple[float, ...] = ANGLES_RAD,
              speeds: tuple[float, ...] = SPEEDS_MPS) -> SteadyMap:
    """The `ideal` plant's map: tan(delta) / L at every speed."""
    k = np.tan(np.asarray(angles)) / wheelbase_m
    return SteadyMap(np.asarray(speeds, dtype=float), np.asarray(angles, dtype=float),
                     np.tile(k, (len(speeds), 1)))


def measure(plant, speeds: tuple[float, ...] = SPEEDS_MPS,
            angles: tuple[float, ...] = ANGLES_RAD) -> SteadyMap:
    """Drive ``plant`` (a testbed.plant.Plant, reset here) through each speed's staircase of
    angles (module docstring)."""

    ts = plant.control_period_s
    avg = max(round(AVERAGE_S / ts), 1)
    w_max = plant.w_delta_max_radps
    out = np.full((len(speeds), len(angles)), np.nan)
    for i, v in enumerate(speeds):
        d0 = angles[0]
        st = plant.reset(0.0, 0.0, 0.0, v, d0, yaw_rate=v * math.tan(d0) / plant.wheelbase_m)
        delta = d0
        for j, target in enumerate(angles):
            hold = max(round((FIRST_SETTLE_S if j == 0 else SETTLE_S) / ts), avg)
            ks, vs = [], []
            try:
                for n in range(hold):
                    # Ramp to the next angle at the servo's rate, then hold it.
                    w = min(max((target - delta) / ts, -w_max), w_max)
                    delta += w * ts
                    a = min(max(SPEED_GAIN_PER_S * (v - st.v_mps), -plant.a_max_mps2),
                            plant.a_max_mps2)
                    st = plant.step(a, w)
                    if n >= hold - avg:
                        ks.append(st.yaw_rate_radps / max(st.v_mps, 1e-6))
                        vs.append(st.v_mps)
            except PlantDiverged:  # a car that spins out has no steady turn there
                break
            k = float(np.mean(ks))
            # A car that slid off its turn (yaw rate against the steering), or that cannot
            # hold the speed in it, has no steady turn at this speed and angle, nor beyond.
            if (not math.isfinite(k) or k <= 0.0
                    or abs(float(np.mean(vs)) - v) > SPEED_TOLERANCE * v):
                break
            out[i, j] = k
    _extrapolate_tails(out, np.asarray(angles, dtype=float))
    return SteadyMap(np.asarray(speeds, dtype=float), np.asarray(angles, dtype=float), out)


def _extrapolate_tails(k: NDArray, d: NDArray) -> None:
    """Extend each row's unmeasured tail (the car could not hold the speed in that turn, or
    spun) in place, linearly from its last two measured angles: what steering that turn would
    take, were the drive or the grip not the limit there (testbed.grip says the grip's)."""
    for row in k:
        ok = np.flatnonzero(np.isfinite(row))
        if ok.size == 0:
            continue
        last = ok[-1]
        if ok.size == 1:
            slope = row[last] / d[last]
        else:
            slope = (row[last] - row[ok[-2]]) / (d[last] - d[ok[-2]])
        tail = np.arange(last + 1, row.size)
        row[tail] = row[last] + max(slope, 0.0) * (d[tail] - d[last])


_MAPS: dict[tuple, SteadyMap] = {}


def steady_map(preset: str, perturbation=None, mjcf: str | None = None) -> SteadyMap:
    """The map of plant ``preset`` as perturbed (a testbed.perturb.Perturbation or None),
    measured once per car in a process (about 1.5 s of CPU for `sav`) and kept: a
    perturbation's delays and sensors' noise leave the car's steady turns alone, and share it."""
    from testbed.plant.car import Plant

    key = (preset, None if mjcf is None else str(mjcf), car_key(perturbation))
    if key not in _MAPS:
        plant = Plant(preset, mjcf=mjcf, perturbation=perturbation)
        _MAPS[key] = kinematic(plant.wheelbase_m) if preset != "sav" else measure(plant)
    return _MAPS[key]


def authority(m: SteadyMap, kappa_1pm: ArrayLike, v_mps: ArrayLike
              ) -> tuple[NDArray, NDArray]:
    """Over arrays: the share of the car's steering authority each (kappa, v) asks (the
    curvature over the tightest steady turn the car holds at that speed, as testbed.grip's
    share of the grip is the acceleration over mu g; NaN where the map holds no turn at that
    speed), and the steady angle (rad, kappa's sign) that holds it, NaN beyond the capacity.
    The map is linear between its speeds (clipped to them) and between its angles, and is
    read up to each row's largest curvature: beyond it more steering turns the car no more.
    (tests/test_steady_map.py holds its one-sample twin, the oracle.)"""
    k, v = np.broadcast_arrays(np.asarray(kappa_1pm, dtype=float),
                               np.asarray(v_mps, dtype=float))
    shape = k.shape
    k, v = k.ravel(), v.ravel()
    vs = m.speeds_mps
    vc = np.clip(v, vs[0], vs[-1])
    i = np.minimum(np.searchsorted(vs, vc, side="right") - 1, vs.size - 2)
    f = ((vc - vs[i]) / (vs[i + 1] - vs[i]))[:, None]
    rows = (1.0 - f) * m.curvature_1pm[i] + f * m.curvature_1pm[i + 1]
    rows = np.concatenate((np.zeros((k.size, 1)), np.where(np.isfinite(rows), rows, -np.inf)),
                          axis=1)
    d = np.concatenate(([0.0], m.angles_rad))
    jmax = np.argmax(rows, axis=1)
    cols = np.arange(d.size)[None, :]
    rising = np.maximum.accumulate(np.where(cols <= jmax[:, None], rows, -np.inf), axis=1)
    n = np.arange(k.size)
    cap = rising[n, jmax]
    a = np.abs(k)
    inside = a <= cap
    # The first angle whose curvature reaches |kappa|, and linear between it and the one before.
    j = np.clip(np.argmax(rising >= a[:, None], axis=1), 1, d.size - 1)
    k0, k1 = rising[n, j - 1], rising[n, j]
    rise = np.where(k1 > k0, k1 - k0, 1.0)
    t = np.where(k1 > k0, (a - k0) / rise, 1.0)
    delta = np.where(inside & (a > 0.0), d[j - 1] + t * (d[j] - d[j - 1]), 0.0)
    delta = np.where(inside, np.copysign(delta, k), np.nan)
    share = np.where(cap > 0.0, a / np.where(cap > 0.0, cap, 1.0), np.nan)
    return share.reshape(shape), delta.reshape(shape)


__all__ = ["ANGLES_RAD", "SPEEDS_MPS", "SteadyMap", "authority", "kinematic", "measure",
           "steady_map"]
