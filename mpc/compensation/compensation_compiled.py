"""The compensator's bookkeeping compiled (numba): the inputs it knows the car will receive,
and its estimators' arithmetic (mpc.compensation.compensator; the model itself is
mpc.compensation.single_track).

- :func:`ramp_inputs`: the set point the steering servo receives at each time of RK4's grid
  (sent ``delay`` before, ramping at the rate sent over each period, clipped to the angle
  limit);
- :func:`drive_run`: the drive's lag, the exact response to an input linear over each 5 ms
  step, and :func:`drive_speeds` its speeds read at the grid times (DriveModel);
- :func:`delay_update`: each candidate delay's squared error to the measured wheel angle
  (DelayEstimator), and :func:`first_least` the shortest delay among those that tie;
  :func:`span` a series' range (StiffnessEstimator's gate), and :func:`median` a record's
  median (the push's robust floor);
- :func:`servo_path`: the wheel angle's path between two measurements, through the servo's
  slow pole from the inputs it received (StiffnessEstimator's model run);
- :func:`stiffness_update`: recursive least squares on the two tyre scales, pushed on
  while the prior holds back what a period's residuals say beyond the model's error
  (StiffnessEstimator), and :func:`steady_update` the same from a steady turn (the car's
  state when the compensator starts); :func:`forget_capped` the covariance of a period with
  nothing to learn.

These are the code that runs; their readable twins are the tests' oracles
(tests/oracles/compensation.py). Compiled as :mod:`mpc.kernels` kernels, loaded when the compensator
is built.
"""

from __future__ import annotations

import math

import numpy as np

from mpc.compensation.single_track import one_period, steady_yaw
from mpc.kernels import MPC_KERNELS


@MPC_KERNELS.kernel()
def _ramp(sent, tq, ts, lo, hi, default):
    """``mpc.compensation.compensator._ramp_input`` on rows (time sent, value then, rate), oldest
    first."""
    for k in range(sent.shape[0] - 1, -1, -1):
        tk = sent[k, 0]
        if tq >= tk - 1e-12:
            return min(max(sent[k, 1] + sent[k, 2] * min(tq - tk, ts), lo), hi)
    if sent.shape[0]:
        return sent[0, 1]
    return default


@MPC_KERNELS.kernel("none(f8, f8, i8, f8[:, ::1], f8, f8, f8, f8, f8, f8[::1])")
def ramp_inputs(t0, h, n_grid, sent, delay, ts, lo, hi, default, out):
    """The servo's input at t0 + 0.5 h i, i = 0..n_grid-1: the set point sent ``delay``
    before, into ``out``."""
    for i in range(n_grid):
        out[i] = _ramp(sent, t0 + 0.5 * h * i - delay, ts, lo, hi, default)


@MPC_KERNELS.kernel()
def _drive_input(sent, tau, delay, ts):
    """``DriveModel._input``: the set point the wheels' loop receives at ``tau`` (>= 0)."""
    v = _ramp(sent, tau - delay, ts, -np.inf, np.inf, 0.0)
    return max(v, 0.0) if tau - delay >= sent[0, 0] - 1e-12 else v


@MPC_KERNELS.kernel("Tuple((f8, i8))(f8, f8, f8, f8[:, ::1], f8, f8, f8, f8, f8[::1], f8[::1])")
def drive_run(y, t0, t1, sent, delay, ts, tau, h, out_t, out_y):
    """``DriveModel._run``: the lag's output from y at t0 to t1, each step's (time, speed)
    into out_t, out_y after the start (when they are long enough). Returns (y, count)."""
    decay_h = math.exp(-h / tau)
    t, u0 = t0, _drive_input(sent, t0, delay, ts)
    k = 0
    while t < t1 - 1e-12:
        dt = min(h, t1 - t)
        u1 = _drive_input(sent, t + dt, delay, ts)
        r = (u1 - u0) / dt
        decay = decay_h if dt == h else math.exp(-dt / tau)
        y = u1 - r * tau + (y - u0 + r * tau) * decay
        t, u0 = t + dt, u1
        if k < out_t.shape[0]:
            out_t[k] = t
            out_y[k] = y
        k += 1
    return y, k


@MPC_KERNELS.kernel("none(f8, f8, f8, f8[:, ::1], f8, f8, f8, f8, f8, f8, f8, i8, f8[::1])")
def drive_speeds(y, t0, horizon, sent, delay, ts, tau, h, d_hat, g0, gh, n_grid, out):
    """``DriveModel.predict``'s speeds (linear between its steps) at the grid times g0 + 0.5
    gh i, plus ``d_hat``, into ``out``."""
    m = math.ceil(horizon / h) + 2
    times = np.empty(m + 1)
    speeds = np.empty(m + 1)
    times[0], speeds[0] = t0, y
    _, k = drive_run(y, t0, t0 + horizon, sent, delay, ts, tau, h, times[1:], speeds[1:])
    npts = k + 1
    for i in range(n_grid):
        g = g0 + 0.5 * gh * i
        if npts < 2:
            out[i] = speeds[0] + d_hat
            continue
        # bisect_right(times, g) - 1, clipped to [0, npts - 2]
        lo_i, hi_i = 0, npts
        while lo_i < hi_i:
            mid = (lo_i + hi_i) // 2
            if g < times[mid]:
                hi_i = mid
            else:
                lo_i = mid + 1
        j = min(max(lo_i - 1, 0), npts - 2)
        f = (g - times[j]) / (times[j + 1] - times[j])
        out[i] = speeds[j] + min(max(f, 0.0), 1.0) * (speeds[j + 1] - speeds[j]) + d_hat


@MPC_KERNELS.kernel("b1(f8[::1], f8, f8[:, ::1], f8[::1], f8, f8)")
def delay_update(sp, new, w, err, forget, delta_meas):
    """DelayEstimator.update's arithmetic: ``new`` pushed into the set points ``sp`` (newest
    first, the oldest dropped), each candidate's model angle ``w[k] . sp``, its squared error
    to ``delta_meas`` added to ``err`` after forgetting; True if the set point moved."""
    n = sp.shape[0]
    for i in range(n - 1, 0, -1):
        sp[i] = sp[i - 1]
    sp[0] = new
    for k in range(w.shape[0]):
        acc = 0.0
        for j in range(n):
            acc += w[k, j] * sp[j]
        e = delta_meas - acc
        err[k] = err[k] * forget + e * e
    return abs(sp[0] - sp[1]) > 1e-6



@MPC_KERNELS.kernel("i8(f8[::1], f8)")
def first_least(err, tie):
    """The first index whose value is within ``tie`` of the least (DelayEstimator: the shortest
    of the candidate delays that tie)."""
    m = err[0]
    for i in range(1, err.size):
        m = min(m, err[i])
    for i in range(err.size):
        if err[i] <= m + tie:
            return i
    return 0


@MPC_KERNELS.kernel("f8(f8[::1])")
def span(a):
    """max(a) - min(a) (StiffnessEstimator's gate on the set points the servo received)."""
    lo = hi = a[0]
    for i in range(1, a.size):
        lo, hi = min(lo, a[i]), max(hi, a[i])
    return hi - lo


@MPC_KERNELS.kernel("f8(f8[::1])")
def median(a):
    """The median of ``a``, the mean of the two middle values of an even count
    (StiffnessEstimator's robust floor, on its record of at most RESIDUAL_MEMORY residuals):
    an insertion sort of a copy, which at 50 values costs less than numpy's call."""
    b = a.copy()
    for i in range(1, b.size):
        x = b[i]
        j = i - 1
        while j >= 0 and b[j] > x:
            b[j + 1] = b[j]
            j -= 1
        b[j + 1] = x
    m = b.size // 2
    return b[m] if b.size % 2 else 0.5 * (b[m - 1] + b[m])


@MPC_KERNELS.kernel("f8(f8[::1], f8, f8, f8, f8, f8, f8[::1])")
def servo_path(us, d0, d1, h, tau_fast, tau_slow, out):
    """The wheel angle between two measurements, d0 at ``out``'s first point and d1 at its
    last, on a grid ``h`` apart: the servo's two real poles in series (time constants
    ``tau_fast`` < ``tau_slow``, VEHICLE.md's second order) driven by its input ``us`` on the
    same grid (linear in between, integrated exactly), from rest at us[0]. ``us`` reaches back
    far enough before the period (``out``'s length) for that start to be forgotten; the
    path's last len(out) points are corrected linearly along the period to meet the two
    measurements (the model's own error spread evenly). With ``tau_slow`` 0, the line from d0
    to d1. Returns how far the model's path missed the two measurements (rad, the larger of
    the two corrections; 0 for the line): the servo's model, its input and its delay
    foretold the wheel that well.

    Over a step, with u = u0 + q t: z' = (u - z) / a and y' = (z - y) / b (a the fast time
    constant, b the slow) give z = u - q a + c1 e^(-t/a) and
    y = u - q (a + b) + c2 e^(-t/b) + c1 a / (a - b) e^(-t/a)."""
    m, k = us.shape[0], out.shape[0]
    if tau_slow <= 0.0:
        for i in range(k):
            out[i] = d0 + (d1 - d0) * i / (k - 1)
        return 0.0
    a, b = tau_fast, tau_slow
    ea, eb = math.exp(-h / a), math.exp(-h / b)
    g = a / (a - b)
    z = y = us[0]
    if m - k == 0:
        out[0] = y
    for i in range(1, m):
        u0, q = us[i - 1], (us[i] - us[i - 1]) / h
        c1 = z - u0 + q * a
        c2 = y - u0 + q * (a + b) - c1 * g
        z = us[i] - q * a + c1 * ea
        y = us[i] - q * (a + b) + c2 * eb + c1 * g * ea
        j = i - (m - k)
        if j >= 0:
            out[j] = y
    lo, hi = d0 - out[0], d1 - out[k - 1]
    for i in range(k):
        out[i] += lo + (hi - lo) * i / (k - 1)
    return max(abs(lo), abs(hi))


@MPC_KERNELS.kernel()
def _gain(g11, g12, g21, g22, p11, p12, p22, noise2):
    """The regression's Kalman gain K = P G' (noise2 I + G P G')^-1 for the residuals' two
    rows (G's rows) and the prior covariance P (p11, p12, p22): (k11, k12, k21, k22, ok),
    ok False where the innovation's covariance is singular."""
    q11, q12 = p11 * g11 + p12 * g12, p11 * g21 + p12 * g22
    q21, q22 = p12 * g11 + p22 * g12, p12 * g21 + p22 * g22
    s11 = noise2 + g11 * q11 + g12 * q21
    s12 = g11 * q12 + g12 * q22
    s22 = noise2 + g21 * q12 + g22 * q22
    det = s11 * s22 - s12 * s12
    if not det > 0.0:
        return 0.0, 0.0, 0.0, 0.0, False
    i11, i12, i22 = s22 / det, -s12 / det, s11 / det
    return (q11 * i11 + q12 * i12, q11 * i12 + q12 * i22, q21 * i11 + q22 * i12,
            q21 * i12 + q22 * i22, True)


@MPC_KERNELS.kernel()
def _posterior(k11, k12, k21, k22, g11, g12, g21, g22, p11, p12, p22, prior_var, cov):
    """cov = P - K G P, symmetrised, its eigenvalues clipped to prior_var (a 2 x 2 symmetric
    matrix, in closed form)."""
    n11 = p11 - (k11 * (g11 * p11 + g12 * p12) + k12 * (g21 * p11 + g22 * p12))
    n22 = p22 - (k21 * (g11 * p12 + g12 * p22) + k22 * (g21 * p12 + g22 * p22))
    n12a = p12 - (k11 * (g11 * p12 + g12 * p22) + k12 * (g21 * p12 + g22 * p22))
    n12b = p12 - (k21 * (g11 * p11 + g12 * p12) + k22 * (g21 * p11 + g22 * p12))
    n12 = 0.5 * (n12a + n12b)
    _clip_into(n11, n12, n22, prior_var, cov)


@MPC_KERNELS.kernel()
def _clip_into(n11, n12, n22, prior_var, cov):
    """cov = the symmetric 2 x 2 matrix [[n11, n12], [n12, n22]] with its eigenvalues clipped to
    prior_var, in closed form."""
    half, diff = 0.5 * (n11 + n22), 0.5 * (n11 - n22)
    rad = math.sqrt(diff * diff + n12 * n12)
    l1, l2 = half + rad, half - rad
    if l1 > prior_var:
        if rad > 0.0:
            c = math.sqrt(0.5 * (1.0 + diff / rad))  # the first eigenvector (c, s)
            sn = math.copysign(math.sqrt(max(0.5 * (1.0 - diff / rad), 0.0)), n12)
        else:
            c, sn = 1.0, 0.0
        l1, l2 = prior_var, min(l2, prior_var)
        n11 = l1 * c * c + l2 * sn * sn
        n22 = l1 * sn * sn + l2 * c * c
        n12 = (l1 - l2) * c * sn
    cov[0, 0], cov[0, 1], cov[1, 0], cov[1, 1] = n11, n12, n12, n22


@MPC_KERNELS.kernel("none(f8[:, ::1], f8, f8)")
def forget_capped(cov, forget, prior_var):
    """A period without information (StiffnessEstimator's straight): cov = cov / forget, its
    eigenvalues clipped to prior_var, in place, as an update would leave it."""
    _clip_into(cov[0, 0] / forget, 0.5 * (cov[0, 1] + cov[1, 0]) / forget, cov[1, 1] / forget,
               prior_var, cov)


@MPC_KERNELS.kernel()
def _push_share(a, c, b):
    """The least share s in [0, 1] of the way from a residual ``a`` to ``c`` (linear in s) that
    brings it within +-``b``; 1 where ``c`` itself is not within it (the nearest the line
    gets, when ``c`` is the exact fit)."""
    if abs(a) <= b:
        return 0.0
    if abs(c) > b:
        return 1.0
    return (abs(a) - b) / abs(c - a)


@MPC_KERNELS.kernel(
    "b1(f8, f8, f8, f8, f8, f8, f8[::1], f8, i8, f8[::1], f8[:, ::1], f8, f8, f8, f8, f8, f8, "
    "f8[::1], f8, f8[::1], f8, f8[::1])")
def stiffness_update(vy0, r0, v0, vy, r, v, ds, ts, n, th, cov, forget, noise2, vy_weight,
                     prior_var, lo, hi, P, trust2, bounds, push_var, out):
    """StiffnessEstimator.update's arithmetic (mpc.compensation.compensator): recursive least
    squares with forgetting on (theta_f, theta_r) from one period's measurements. The model is run
    from the last measurement (vy0, r0) over the period, along the wheel angle's path ``ds``
    (mpc.compensation.single_track.one_period, :func:`servo_path`);
    its residuals in r and vy_weight v_y, each of variance noise2, against the measured (vy, r) are
    linear in the two scales through their finite-difference sensitivities G. ``th`` and ``cov``
    are updated in place: th clipped to [lo, hi], the covariance's eigenvalues to prior_var
    (which bounds how fast a straight, which carries no information, may let it grow).

    The push (a dead zone on what the model may leave unexplained): while the covariance
    P = cov / forget still has an eigenvalue of at least ``push_var`` (a direction of the
    scales the samples have not yet told), the prior holds the update back from what the
    period says. When the residuals the update leaves, e - G dth, exceed ``bounds`` (r in
    rad/s, v_y in m/s: what the model's own error and the sensors' noise may explain), the
    scales move on toward the update of residual variance ``trust2`` (the sample trusted),
    along the line between the two, the least share s that brings both residuals within their
    bounds (linearised; s = 1 where the trusted update cannot). The covariance stays the
    update's. ``out``: the residuals before the update (r in rad/s, v_y in m/s) and s.
    False if the update was singular (nothing changed)."""
    thf, thr = th[0], th[1]
    p_vy, p_r = one_period(vy0, r0, v0, v, ds, ts, n, thf, thr, P)
    out[0], out[1], out[2] = r - p_r, vy - p_vy, 0.0
    eps = 1e-3
    f_vy, f_r = one_period(vy0, r0, v0, v, ds, ts, n, thf * (1.0 + eps), thr, P)
    b_vy, b_r = one_period(vy0, r0, v0, v, ds, ts, n, thf, thr * (1.0 + eps), P)
    g11, g12 = (f_r - p_r) / (thf * eps), (b_r - p_r) / (thr * eps)
    g21 = vy_weight * (f_vy - p_vy) / (thf * eps)
    g22 = vy_weight * (b_vy - p_vy) / (thr * eps)
    e1, e2 = r - p_r, vy_weight * (vy - p_vy)
    p11, p12, p22 = cov[0, 0] / forget, cov[0, 1] / forget, cov[1, 1] / forget
    k11, k12, k21, k22, ok = _gain(g11, g12, g21, g22, p11, p12, p22, noise2)
    if not ok:
        return False
    d1, d2 = k11 * e1 + k12 * e2, k21 * e1 + k22 * e2
    half, diff = 0.5 * (p11 + p22), 0.5 * (p11 - p22)
    if half + math.sqrt(diff * diff + p12 * p12) >= push_var:
        t11, t12, t21, t22, tok = _gain(g11, g12, g21, g22, p11, p12, p22, trust2)
        if tok:
            h1, h2 = t11 * e1 + t12 * e2, t21 * e1 + t22 * e2
            s = max(_push_share(e1 - g11 * d1 - g12 * d2, e1 - g11 * h1 - g12 * h2, bounds[0]),
                    _push_share(e2 - g21 * d1 - g22 * d2, e2 - g21 * h1 - g22 * h2,
                                vy_weight * bounds[1]))
            d1, d2 = d1 + s * (h1 - d1), d2 + s * (h2 - d2)
            out[2] = s
    th[0] = min(max(thf + d1, lo), hi)
    th[1] = min(max(thr + d2, lo), hi)
    _posterior(k11, k12, k21, k22, g11, g12, g21, g22, p11, p12, p22, prior_var, cov)
    return True


@MPC_KERNELS.kernel(
    "b1(f8, f8, f8, f8, f8[::1], f8[:, ::1], f8, f8, f8, f8, f8, f8, i8, f8[::1])")
def steady_update(vy, r, v, d, th, cov, forget, noise2, vy_weight, prior_var, lo, hi,
                  iterations, P):
    """StiffnessEstimator.update's arithmetic for a car found in a steady turn: the same
    regression as :func:`stiffness_update`, its model the steady state the wheel angle ``d``
    holds at ``v`` (mpc.compensation.single_track.steady_yaw) against the measured (vy, r).
    That model is far from linear in the scales (at tyres x0.6 one linearised step from 1
    reads 0.46), so the update is iterated (the iterated Kalman update, Gauss-Newton on the
    prior and the sample): ``iterations`` relinearisations, the covariance from the last.
    ``th`` and ``cov`` updated in place; False if an update was singular (nothing changed)."""
    thf0, thr0 = th[0], th[1]
    p11, p12, p22 = cov[0, 0] / forget, cov[0, 1] / forget, cov[1, 1] / forget
    eps = 1e-3
    lf, lr = thf0, thr0
    k11 = k12 = k21 = k22 = g11 = g12 = g21 = g22 = 0.0
    for _ in range(iterations):
        p_r, p_vy = steady_yaw(d, v, lf, lr, P)
        f_r, f_vy = steady_yaw(d, v, lf * (1.0 + eps), lr, P)
        b_r, b_vy = steady_yaw(d, v, lf, lr * (1.0 + eps), P)
        g11, g12 = (f_r - p_r) / (lf * eps), (b_r - p_r) / (lr * eps)
        g21 = vy_weight * (f_vy - p_vy) / (lf * eps)
        g22 = vy_weight * (b_vy - p_vy) / (lr * eps)
        # The residual at the linearisation point, carried back to the prior's mean.
        e1 = r - p_r + g11 * (lf - thf0) + g12 * (lr - thr0)
        e2 = vy_weight * (vy - p_vy) + g21 * (lf - thf0) + g22 * (lr - thr0)
        k11, k12, k21, k22, ok = _gain(g11, g12, g21, g22, p11, p12, p22, noise2)
        if not ok:
            return False
        lf = min(max(thf0 + k11 * e1 + k12 * e2, lo), hi)
        lr = min(max(thr0 + k21 * e1 + k22 * e2, lo), hi)
    th[0], th[1] = lf, lr
    _posterior(k11, k12, k21, k22, g11, g12, g21, g22, p11, p12, p22, prior_var, cov)
    return True


__all__ = ["delay_update", "drive_run", "drive_speeds", "ramp_inputs", "servo_path",
           "steady_update", "stiffness_update"]
