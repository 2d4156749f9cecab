"""Delay and understeer compensation around any controller (``DelayUndersteerCompensator``).

Both the LPV MPC and the NMPC predict with the kinematic model (eq. 2): a command acts at once,
and the rear axle travels along its heading. The identified car (VEHICLE.md) does neither. The
wrapper below changes nothing in the controllers' method, and it wraps either one the same way.
It hands the inner controller the state that the kinematic model should start from, so that
the inner controller's command is right when it takes effect:

- **Prediction over the delay (a Smith predictor).** A command sent now is felt only ``D(v)``
  seconds later. During that time the car moves under commands already sent, and those are
  known. The wrapper predicts the measured state over ``D(v)`` with them:
  - the wheel angle follows the steering set points already sent, after the servo's input
    delay (0.184 s, or the delay estimated below), through its slow pole (time constant 65 ms)
    behind its fast pole's 6.4 ms as that much more delay (within 6e-5 rad of the two poles'
    response to a 1 rad/s ramp; the slow pole alone ran up to 4 mrad ahead of the wheel);
  - the speed follows the drive's own model (:class:`DriveModel`): the accelerations sent
    integrate into a speed set point, which reaches the wheels 0.134 s later through the speed
    loop's 0.19 s lag; the speed is exact at every RK4 stage (piecewise, not integrated);
  - the body moves as the identified single-track model of :mod:`mpc.compensation.single_track`: its
    tyres scaled axle by axle by the estimates (theta_f, theta_r) below, and the rear software
    differential's yaw moment. It starts from the measured yaw rate and lateral velocity when
    the state carries them (the real car's gyro and motion capture), and from the model's
    steady state for the measured steering otherwise.
- **The horizon** ``D(v) = delay_s + (estimated - nominal steering delay) + lag(v, theta)``.
  ``delay_s`` is the actuators' part: the servo's input delay and its ramp lag, 2 zeta / w_n
  (0.184 + 0.071 s, :attr:`mpc.vehicle.ActuatorModel.steer_lag_s`). ``lag`` is how far the
  rear axle's course trails a ramping steering in the model
  (:func:`mpc.compensation.single_track.course_lag`: 0.15 s at 0.7 m/s, 0.075 s at 1.8 m/s for the
  identified tyres, more for softer ones). The kinematic model has neither: its course turns the
  moment delta does.
- **The speed the inner controller acts on** is a Smith predictor of the drive: the set point,
  which its acceleration moves at once, plus the measured speed's offset from the drive
  model's (a disturbance estimate, which makes the speed loop offset-free), corrected by the
  reference's own change between the time the wheels will follow the set point and the
  horizon. ``drive_delay_s=None`` predicts the speed instead with each acceleration acting
  D(v) after it was sent (no drive model). The set point never rises above the reference's
  highest speed between now and when it reaches the wheels by more than SETPOINT_LEAD_MPS
  (an anti-windup: where the drive falls short, a motor at its supply voltage in a turn at
  speed, a set point run on ahead of the car overshoots the reference's speed as the turn
  ends, and the car runs wide of its exit).
- **Understeer.** The model needs delta_ss(kappa, v)
  (:func:`mpc.compensation.single_track.steady_turn`) to hold a curvature; the inner
  controller's model expects its own steady steering delta_m(kappa): atan(L kappa) for eq. (2)
  (the NMPC, pure pursuit), L kappa for eq. (10)'s small-angle yaw rate (the LPV MPC and the
  LQR, which say so by a ``model_steering_rad(kappa)`` method). The wrapper removes the offset
  d_us = delta_ss - delta_m of the reference at the predicted position from the predicted
  steering, so the inner controller sees the steering of the car it models, in a steady turn
  exactly. It then adds the offset's rate of change, d_us(ahead) - d_us(now) over T_s, to the
  steering-rate command as feed-forward. (Taken to atan(L kappa) for every controller, the
  offset left the LPV MPC a bias of L kappa - atan(L kappa), 0.02 rad at L kappa = 0.4: it
  steered that much more than a car it modelled exactly would need, which a stiffer or lighter
  car than the model pays: `lemniscate` tyres x1.4 0.38 cm against the NMPC's 0.22.)
- **What it estimates.** It knows only the nominal model (VEHICLE.md) and the sensors (pose,
  speed, steering angle, yaw rate, lateral velocity), never the plant's true parameters, and
  estimates online what a real car changes:
  - (``estimate_understeer``) each axle's tyre scale (theta_f, theta_r) from every period's
    yaw rate and lateral velocity against the model's (:class:`StiffnessEstimator`), the
    model run between the two measurements along the wheel angle's path through the servo
    (from the set points sent): it learns from the first steering, on any reference. A
    heavier car reads as softer tyres (the model's dynamics depend on C/m and C/I_z): mass
    x 1.3 reads (0.74, 0.78);
  - (``estimate_delay``) the steering's input delay, from the set points sent and the wheel
    angle measured (:class:`DelayEstimator`), up to 0.5 s beyond the nominal; the prediction,
    its horizon and the drive's delay follow it (a latency on the command link delays both
    actuators).
- **Course, not body heading.** The rear axle of the real car crabs: in a turn it travels at
  psi + atan2(v_y - l_r r, v_x). The wrapper reports the predicted direction of the rear
  axle's velocity as the heading, so that the Frenet model's e_y' = v sin(e_psi) holds for the
  real car. Logged errors are unaffected: the testbed measures e_psi from the body heading.

With ``understeer=False`` the prediction uses the kinematic model itself (no tyres, no tyre
lag, no offset, course = heading). With ``delay_s = 0``, ``steer_delay_s = 0`` and
``understeer = False`` the wrapper passes everything through unchanged (tested).

The arithmetic runs in compiled kernels (mpc.compensation.single_track,
mpc.compensation.compensation_compiled); their readable twins are the tests' oracles
(tests/oracles/compensation.py).
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np

from mpc.compensation import compensation_compiled, single_track
from mpc.compensation.single_track import V_DYNAMIC_MIN_MPS
from mpc.controller import Command, Controller, MeasuredState, State, StepResult
from mpc.frenet import FrenetError, FrenetTracker
from mpc.kernels import MPC_KERNELS
from mpc.reference import tables_compiled
from mpc.reference.trajectory import Trajectory
from mpc.vehicle import SAV, SAV_ACTUATORS, VehicleParams

# RK4 step of the prediction (s). The fastest mode it integrates is the yaw mode at 2 m/s,
# about 29 rad/s: 0.025 s puts it at 0.7 of RK4's stability bound of 2.8, well inside it.
DT_PREDICT_S = 0.025
# RK4 steps of the stiffness estimator's one-period prediction.
ESTIMATE_STEPS = 4
# Relinearisations of the steady-turn sample's update (compensation_compiled.steady_update):
# from 1, for cars of tyres x0.6 to x1.4, it moves less than 1e-6 after the fourth.
STEADY_ITERATIONS = 6
# How far back the servo's path is run before a period, from rest at its input then: its slow
# pole (65 ms) forgets that start to e^-6 (0.25 %) in 0.4 s.
SERVO_MEMORY_S = 0.4
# The tyre estimate's residual record (periods): how well the model has foretold a period,
# the scale of its push's noise floor (StiffnessEstimator). 5 s; the push waits for 1 s of it.
RESIDUAL_MEMORY = 50
RESIDUAL_MIN = 10
# The push's floor in standard deviations of that record: 3 leaves a push on the sensors' noise
# alone to 0.3 % of the periods (the normal's 3 sigma). The servo's misses' bound uses it too.
RESIDUAL_SIGMAS = 3.0
# The drive's set point may lead the reference's highest speed over the time a set point
# takes to reach the wheels by this much (m/s), and no more (DelayUndersteerCompensator.step):
# the lead the nominal car's set point takes at cruise (0.04 m/s on MexicoCity at 1:15), and
# no less: at 0.02 the nominal MexicoCity's windowed change of a rises to 0.17 m/s^2, past its
# 0.15 goal; at 0.08 tyres x0.8 there keep 1.02 cm of max e_y, against 0.89 (docs/tuning.md,
# section 9).
SETPOINT_LEAD_MPS = 0.05
# A normal's standard deviation over the median of its absolute values: the push's floor takes
# the record's scale as this times the median |residual| (a robust sigma), not its root mean
# square. A few periods of a wrong car's gentle steering, too small for the gate and recorded
# as a straight's, raised the RMS floor from 1.5 to 3.6 mrad/s at Oschersleben's first real
# turn-in with tyres x0.6, and held the push back there (0.55 cm against 0.31 with the median);
# the median is the sensors' noise still, which is what the floor is for.
ROBUST_SIGMA = 1.4826
# How much longer than nominal the steering delay (and with it the drive's) may be estimated.
DELAY_RANGE_S = 0.5
# Two delay candidates whose accumulated squared errors (rad^2) differ by less than this fit
# the measured wheel alike: (1 urad)^2, far below any sensor's noise and far above the sums'
# rounding (1e-18 on a still wheel at 0.03 rad).
DELAY_TIE_RAD2 = 1e-12
# Step of the drive model's exact lag integration (s): its input is linear over each step.
DRIVE_STEP_S = 0.005
# The servo's model must foretell the wheel for a period's yaw to tell of the tyres
# (StiffnessEstimator.update): it may miss the measured wheel angle by at most this (rad), or
# RESIDUAL_SIGMAS root mean squares of its misses over the last RESIDUAL_MEMORY periods where
# that is more (the sensors' noise). With the identified servo and the delay right, it missed
# by at most 1.1 mrad on `paper`, `lane-change` and `hairpin`; a delay 0.05 to 0.3 s longer
# than the set points were read with missed by 7 to 17 mrad while the wheel had not answered.
SERVO_MISS_MIN_RAD = 0.005
_NO_OUT = np.empty(0)  # drive_run without its (time, speed) record


class DriveModel:
    """The drive as the car's low level makes it: the commanded acceleration integrates into a
    speed set point (kept >= 0), which reaches the wheels ``delay_s`` later (VEHICLE.md: about
    0.134 s) through a first-order lag of ``tau_s`` (the ESC's speed loop; 0.19 s, identified
    from the car's response to acceleration steps: 0.22 s at 0.5 m/s to 0.18 s at 2 m/s,
    `python scripts/tuning_scan.py --actuators`, docs/tuning.md).

    It keeps the set point the controller has sent and the model's own speed, advanced by the
    lag's exact response to an input linear over each :data:`DRIVE_STEP_S` (5 ms; the delayed
    set point's kinks inside a step cost at most 2e-5 m/s): mpc.compensation.compensation_compiled's
    ``drive_run``, which also gives the compensator the model's speed over its horizon from the
    set points already sent (a command not yet sent cannot act before ``delay_s``).
    """

    def __init__(self, ts: float, delay_s: float = SAV_ACTUATORS.drive_delay_s,
                 tau_s: float = SAV_ACTUATORS.drive_tau_s) -> None:
        if delay_s < 0.0 or tau_s <= 0.0:
            raise ValueError("the drive's delay must be >= 0 and its lag > 0")
        self.ts, self.delay_s, self.tau_s = float(ts), float(delay_s), float(tau_s)
        MPC_KERNELS.load()
        self.reset(0.0, 0.0)

    def reset(self, t_s: float, v_mps: float) -> None:
        """At rest in a steady speed ``v_mps``: set point, delayed input and speed all there."""
        self.setpoint = float(v_mps)
        self.speed = float(v_mps)
        self._t = float(t_s)
        # (time sent, set point then, acceleration sent), newest last
        self._sent: deque[tuple[float, float, float]] = deque(
            [(t_s - self.delay_s - self.ts, self.setpoint, 0.0)],
            maxlen=math.ceil((self.delay_s + DELAY_RANGE_S) / self.ts) + 2)

    def send(self, t_s: float, a_mps2: float) -> None:
        """The command sent at ``t_s``: the set point ramps at a over the next period."""
        self._sent.append((t_s, self.setpoint, a_mps2))
        self.setpoint = max(self.setpoint + a_mps2 * self.ts, 0.0)

    def sent(self) -> np.ndarray:
        """The set points sent, as rows (time sent, set point then, acceleration), oldest
        first: the compiled kernels' form of the history."""
        return np.array(self._sent, dtype=float)

    def advance(self, t_s: float) -> None:
        """Bring the model's speed to ``t_s``."""
        if t_s > self._t:
            self.speed = compensation_compiled.drive_run(
                self.speed, self._t, t_s, self.sent(), self.delay_s, self.ts, self.tau_s,
                DRIVE_STEP_S, _NO_OUT, _NO_OUT)[0]
            self._t = t_s


def tyres_known_problem(value: object) -> str | None:
    """Why ``value`` cannot be the oracle's tyre scales (StiffnessEstimator's ``known``, the
    compensation's ``tyres_known``), or None: two numbers (front, rear) within the estimate's
    own bounds, :attr:`StiffnessEstimator.LIMITS`. The one rule the estimator and a recorded
    experiment's check (testbed.experiment) both apply."""
    lo, hi = StiffnessEstimator.LIMITS
    ok = (isinstance(value, (list, tuple)) and len(value) == 2
          and all(isinstance(v, (int, float)) and not isinstance(v, bool) and lo <= v <= hi
                  for v in value))
    return None if ok else f"{value!r} is not two tyre scales (front, rear) in [{lo:.3g}, {hi:g}]"


def known_from_start_problem(known: object, from_start: object) -> str | None:
    """Why the oracle cannot start from the first step (``tyres_known_from_start`` true without
    ``tyres_known``), or None: the rule the estimator and a recorded experiment's check
    (testbed.experiment) both apply."""
    if from_start is True and known is None:
        return "needs tyres_known (the scales it knows from the start)"
    return None


class StiffnessEstimator:
    """Online estimate of the car's tyres as one scale per axle, (theta_f, theta_r) on the
    identified stiffness polynomials (the rear's also on the slip stiffness of the
    differential's moment), from what the car measures: steering angle, yaw rate, lateral
    velocity and speed.

    Each period the single-track model (mpc.compensation.single_track) is run from the previous
    measurement to this one, the speed moving linearly in between and the steering angle along
    its path through the servo (:meth:`update`'s ``servo_inputs``; the straight line without
    them) (RK4, :data:`ESTIMATE_STEPS` steps), and its yaw rate and lateral velocity (the latter
    weighted ``vy_weight``) compared with those measured. Their sensitivities to the two scales
    (finite differences) make that a linear regression, solved by recursive least squares with
    forgetting (``forget`` per period) from (1, 1) with variance ``prior_var``, each residual of
    variance ``noise_radps``^2 (mpc.compensation.compensation_compiled.stiffness_update). It learns
    from the first steering, on a chicane as on a steady turn: a straight carries no information
    (the sensitivities vanish), and the covariance's cap keeps it from running away there.
    A period is a straight's, and skipped, when the measured yaw rate stays below ``r_min``
    (0.1 rad/s: ten times its noise at ``noise=1``), the wheel angle moves less than ``dd_min``,
    the servo's input (the set points sent, after the delay) moves less than ``dd_sent_min``
    over the period and the reference asks less than ``r_ref_min`` (0.03 rad/s) there. The
    reference's v kappa and the set points are free of the sensors' noise, so the gentle turns
    of a fast circuit (0.05-0.1 rad/s) are learnt, where the measured yaw rate alone would
    open the gate on noise, and so is a turn's first period, in which the servo is driven but
    the wheel, behind its lag, has moved less than ``dd_min`` (0.01 rad: 3.5 times the noise
    of two wheel readings at ``noise=1``). That period is the car's first answer: learnt, the
    tyres are known a period sooner (`slalom`, tyres x0.6: 0.46 -> 0.31 cm). ``dd_sent_min``
    (2 mrad) is the wheel movement whose yaw rate at 1 m/s, v delta / L = 0.011 rad/s, is the
    gyro's noise at ``noise=1``: a smaller one tells the tyres nothing. Below the
    identified speed range (0.5 m/s) it does not update. The scales stay in [1/3, 3].

    A period is skipped too when the servo's model, fed the set points sent after the delay
    estimated, misses the measured wheel angle by more than SERVO_MISS_MIN_RAD (5 mrad) and
    3 RMS of its recent misses (:meth:`_servo_missed`): then the wheel did not do what the
    model run would make it do, and the yaw it would compare is that of a wrong wheel. This
    is the wheel's wait for a delay longer than the estimate knows yet (with 0.3 s more, the
    nominal car read 0.82 before the wheel moved; `unforetold` counts them), or a servo at
    its rate limit.

    The push. A turn's first samples are weighed against the prior, which holds the update
    back from what they say (the front scale 0.96 after the first period of a gentle turn on
    tyres x0.6). While a direction of the scales is as uncertain as ``push_var_share`` of the
    prior (the covariance's largest eigenvalue), what the update leaves unexplained is compared
    with what the model's own error and the sensors' noise may explain: ``model_error`` of the
    period's change of yaw rate and lateral velocity, plus 3 robust standard deviations
    (ROBUST_SIGMA times the median |residual|) of the residuals recorded over the last 5 s,
    straights included (the noise, and what the model misses elsewhere, but not the few periods
    of a wrong car's gentle steering that the gate records as a straight's), and never less
    than ``trust_noise_radps`` (0.5 mrad/s: the most the nominal car's first
    turn-in periods leave unexplained on the 15 references of docs/robustness.md, 0.45 on
    `hairpin`, where no tyre is wrong). Beyond that the scales move on toward the sample
    trusted as if its noise were ``trust_noise_radps``, as far as it takes to bring the
    residuals within (compensation_compiled.stiffness_update). ``model_error`` (3 %) was
    measured: at 5 % `chicane` with tyres x0.6 kept 0.53 cm of max e_y (its goal 0.51), at 2 %
    the nominal `hairpin` rose 2 %. Nothing is pushed until 1 s of residuals is recorded,
    with the sensors' noise at ``noise=1``, or while the delay estimate is not settled (a
    residual may then be the delay's). A sharp turn-in from a straight can still push the
    nominal car for a period (0.68 mrad/s left on a 0.7 rad/s ramp's first period:
    tests/test_compensation.py). ``pushes`` counts the periods pushed.

    Measured on the nominal car: (0.99, 0.97) on the 1:15 Norisring, within a few percent of 1
    on every scenario; a steady-turn fit of one scale, which needs quasi-steady samples and so
    learns nothing on a chicane, read 1.10 there with the differential left out of the model
    (docs/tuning.md, section 9).
    """

    LIMITS = (1.0 / 3.0, 3.0)

    def __init__(self, vehicle: VehicleParams, ts: float, enabled: bool = True,
                 forget: float = 0.995, prior_var: float = 0.2, vy_weight: float = 10.0,
                 noise_radps: float = 0.01, state_gain: float = 0.3, r_min_radps: float = 0.1,
                 dd_min_rad: float = 0.01, r_ref_min_radps: float = 0.03,
                 dd_sent_min_rad: float = 0.002, model_error: float = 0.03,
                 trust_noise_radps: float = 0.0005, push_var_share: float = 0.5,
                 known: tuple[float, float] | None = None,
                 known_from_start: bool = False) -> None:
        self.vehicle, self.ts, self.enabled = vehicle, ts, enabled
        if known is not None:
            why = tyres_known_problem(known)
            if why:
                raise ValueError(f"tyres_known: {why}")
            known = (float(known[0]), float(known[1]))
        # An oracle for diagnostics: the car's true scales, put in place of the estimate from
        # the first period it learns from in which the car answered the steering (the wheel
        # moved by ``dd_sent_min_rad`` or more, or the car yawed at ``r_min_radps``; before
        # it, the nominal model, as the estimate has it). A period learnt from the set points
        # alone, the wheel still behind the servo's delay, has no tyre in it: knowing them
        # then knew what the car had not shown (`chicane` tyres x0.6: 0.31 cm, against 0.47
        # from the answer on). What is left of a run's error is set before the car's first
        # answer. From the start, they are the model's from the first step: what is left then
        # is not the knowledge's.
        why = known_from_start_problem(known, bool(known_from_start))
        if why:
            raise ValueError(f"tyres_known_from_start {why}")
        self.known, self.known_from_start = known, known_from_start
        self.state_gain, self.r_min, self.dd_min = state_gain, r_min_radps, dd_min_rad
        self.r_ref_min, self.dd_sent_min = r_ref_min_radps, dd_sent_min_rad
        self.forget, self.prior_var, self.vy_weight = forget, prior_var, vy_weight
        self.noise2 = noise_radps**2
        self.model_error, self.trust = model_error, trust_noise_radps
        self.push_var = push_var_share * prior_var
        self._P = single_track.pack(vehicle)
        # The wheel angle's path on the model run's half-step grid.
        self._path = np.empty(2 * ESTIMATE_STEPS + 1)
        MPC_KERNELS.load()
        self.reset()

    def reset(self) -> None:
        self.scales = np.ones(2)  # (theta_f, theta_r)
        if self.known is not None and self.known_from_start:
            self.scales[:] = self.known
        self._cov = np.eye(2) * self.prior_var
        self._last: tuple[float, float, float, float] | None = None
        self.samples = 0
        self._answered = False  # a period learnt from had the car's answer to the steering
        # Each period's model run's absolute residuals before its update (r in rad/s, v_y in
        # m/s), the last RESIDUAL_MEMORY of them: a ring (``_n`` filled, ``_next`` the slot the
        # next one takes), one row per signal for the median kernel.
        self._residuals = np.zeros((2, RESIDUAL_MEMORY))
        self._n, self._next = 0, 0
        self._bounds, self._out = np.empty(2), np.zeros(3)
        self.pushes = 0
        # The servo model's misses of the wheel angle (rad^2) over the last RESIDUAL_MEMORY
        # periods, their running sum, and the periods not learnt for a miss.
        self._misses: deque[float] = deque()
        self._miss_sum = 0.0
        self.unforetold = 0

    def _learnt(self, answered: bool) -> None:
        """A period the estimate learnt from; ``answered``: the car answered the steering in
        it (the oracle's scales from the first such period on, if known)."""
        self.samples += 1
        self._answered = self._answered or answered
        if self.known is not None and self._answered:
            self.scales[:] = self.known

    def _push_bounds(self, dr_radps: float, dvy_mps: float, servo_settled: bool) -> None:
        """What the period's residuals may keep after the update before the push moves the
        scales on (compensation_compiled.stiffness_update), into ``self._bounds`` (r in rad/s,
        v_y in m/s): the model's own error, ``model_error`` of the period's change of yaw rate
        ``dr_radps`` and lateral velocity ``dvy_mps``, plus a floor: RESIDUAL_SIGMAS robust
        standard deviations (ROBUST_SIGMA times the median |residual|) of the residuals
        recorded over the last RESIDUAL_MEMORY periods (the sensors' noise, and what the model
        misses on a straight and in the turns before), never below
        the trusted sample's own noise ``trust_noise_radps`` (in v_y, that over
        ``vy_weight``, as the regression weighs it). Infinite (no push) until RESIDUAL_MIN
        periods are recorded (the noise is not known yet), and while the servo's path is not
        ``servo_settled``."""
        n = self._n
        if n < RESIDUAL_MIN or not servo_settled:
            self._bounds[:] = math.inf
            return
        res = self._residuals
        sigma_r = ROBUST_SIGMA * compensation_compiled.median(res[0, :n])
        sigma_vy = ROBUST_SIGMA * compensation_compiled.median(res[1, :n])
        self._bounds[0] = (self.model_error * abs(dr_radps)
                           + max(RESIDUAL_SIGMAS * sigma_r, self.trust))
        self._bounds[1] = (self.model_error * abs(dvy_mps)
                           + max(RESIDUAL_SIGMAS * sigma_vy, self.trust / self.vy_weight))

    def _record(self, e_r_radps: float, e_vy_mps: float) -> None:
        """A period's residuals into the record of the last RESIDUAL_MEMORY."""
        k = self._next
        self._residuals[0, k], self._residuals[1, k] = abs(e_r_radps), abs(e_vy_mps)
        self._next = (k + 1) % RESIDUAL_MEMORY
        self._n = min(self._n + 1, RESIDUAL_MEMORY)

    def _servo_missed(self, miss_rad: float) -> bool:
        """Whether the servo's model missed the measured wheel angle by more than
        SERVO_MISS_MIN_RAD and, once RESIDUAL_MIN periods are recorded, RESIDUAL_SIGMAS root
        mean squares of the misses recorded (the sensors' noise). The miss is recorded clipped
        to that bound, so that one wrong delay does not raise the bound past its own next
        misses; a servo the model misses for good (more than a ninth of the record) raises it
        until its periods are learnt again. Running sum: no pass over the record."""
        n = len(self._misses)
        bound = SERVO_MISS_MIN_RAD
        if n >= RESIDUAL_MIN:
            bound = max(bound, RESIDUAL_SIGMAS * math.sqrt(max(self._miss_sum, 0.0) / n))
        sq = min(miss_rad, bound) ** 2
        self._misses.append(sq)
        self._miss_sum += sq
        if n + 1 > RESIDUAL_MEMORY:
            self._miss_sum -= self._misses.popleft()
        return miss_rad > bound

    @property
    def theta(self) -> float:
        """One figure for both axles: the geometric mean of the two scales."""
        return math.sqrt(float(self.scales[0]) * float(self.scales[1]))

    def update(self, st: MeasuredState, r_ref_radps: float = 0.0,
               servo_inputs: np.ndarray | None = None,
               servo_taus_s: tuple[float, float] = (0.0, 0.0),
               servo_settled: bool = True) -> None:
        """One period's regression. ``r_ref_radps``: the yaw rate the reference asks where the
        car is (v kappa), which tells a turn from a straight without the sensors' noise.
        ``servo_inputs``: what the steering servo received up to now, on the model run's
        half-step grid (its last 2 ESTIMATE_STEPS + 1 points the period just ended; from the
        set points sent and the delay), through which the servo's two poles (time constants
        ``servo_taus_s``, fast and slow) shape the wheel angle's path between the two
        measurements (compensation_compiled.servo_path); without them the path is the
        straight line between the two. ``servo_settled`` False (the delay those inputs come
        from is not yet settled, DelayEstimator.settled) holds the push back: a residual may
        then be the delay's, not the tyres' (0.3 s more delay on `lane-change` pushed the
        LQR's front scale to its bound of 1/3, and the car was lost).

        Why the path matters: a steering ramp's first period moves the wheel late in the
        period (the servo's lag), and the line puts it half-way at mid-period. The model then
        turns more than the car did, and the regression reads softer tyres: on the nominal
        car, the first turn of `lane-change` read 0.83 for a period and chattered
        (docs/tuning.md, section 9)."""
        r = getattr(st, "yaw_rate_radps", None)
        vy = getattr(st, "v_y_mps", None)
        if not self.enabled or r is None or vy is None or not (math.isfinite(r)
                                                               and math.isfinite(vy)):
            return
        v, d = st.v_mps, st.delta_rad
        last = self._last
        v_lo = self.vehicle.v_identified_mps[0]
        if last is None and v >= v_lo and (abs(r) >= self.r_min
                                           or abs(r_ref_radps) >= self.r_ref_min):
            # The compensator's start, in a turn: the car has been where it is (the set point
            # where the wheel is, compensator.step), so its steady turn is a sample already,
            # and the first command is made with the car's tyres, not the nominal ones.
            if compensation_compiled.steady_update(
                    vy, r, v, d, self.scales, self._cov, self.forget, self.noise2,
                    self.vy_weight, self.prior_var, *self.LIMITS, STEADY_ITERATIONS, self._P):
                self._learnt(True)  # a steady turn is the car's answer already
        if last is None or min(v, last[2]) < v_lo:
            self._last = (vy, r, v, d)
            return
        vy0, r0, v0, d0 = last
        # The servo's input over the period just ended (its last 2 ESTIMATE_STEPS + 1 points).
        sent = None if servo_inputs is None else servo_inputs[-self._path.size:]
        path = self._path
        if servo_inputs is None:
            miss = compensation_compiled.servo_path(path, d0, d, 1.0, 0.0, 0.0, path)
        else:
            miss = compensation_compiled.servo_path(servo_inputs, d0, d,
                                                    self.ts / (path.size - 1),
                                                    *servo_taus_s, path)
        if self._servo_missed(miss):
            # The wheel did not move as the set points sent, read with the delay estimated,
            # say it should: the delay is not what the estimate says yet (the wheel has not
            # answered a longer one), or the servo met its rate limit. The yaw the model
            # would compare is then the model's wrong wheel, not the tyres: learnt, 0.3 s
            # more delay on `lemniscate` read a front scale of 0.82 before the wheel moved,
            # and the steering chattered when it came back (docs/tuning.md, section 9).
            self._last = (vy, r, v, d)
            compensation_compiled.forget_capped(self._cov, self.forget, self.prior_var)
            self.unforetold += 1
            return
        if (max(abs(r), abs(r0)) < self.r_min and abs(d - d0) < self.dd_min
                and abs(r_ref_radps) < self.r_ref_min
                and (sent is None or compensation_compiled.span(sent) < self.dd_sent_min)):
            # A straight: no information on the tyres, and the sensors' noise on the
            # regression's inputs (the wheel angle, the initial yaw rate) would walk the
            # estimate away (errors in variables). The covariance forgets all the same, as an
            # update would let it (up to its cap): a turn after a straight is learnt as fast.
            # What the model leaves unexplained here is the sensors' noise: it is recorded.
            p_vy, p_r = single_track.one_period(vy0, r0, v0, v, path, self.ts, ESTIMATE_STEPS,
                                                *(float(z) for z in self.scales), self._P)
            self._record(r - p_r, vy - p_vy)
            self._last = (vy, r, v, d)
            compensation_compiled.forget_capped(self._cov, self.forget, self.prior_var)
            return
        self._push_bounds(r - r0, vy - vy0, servo_settled)
        if compensation_compiled.stiffness_update(
                vy0, r0, v0, vy, r, v, path, self.ts, ESTIMATE_STEPS, self.scales, self._cov,
                self.forget, self.noise2, self.vy_weight, self.prior_var, *self.LIMITS,
                self._P, self.trust * self.trust, self._bounds, self.push_var, self._out):
            self._learnt(abs(d - d0) >= self.dd_sent_min or max(abs(r), abs(r0)) >= self.r_min)
            out = self._out
            self._record(float(out[0]), float(out[1]))
            self.pushes += bool(out[2] > 0.0)
        # The next period starts from the model's state, with the updated scales, corrected
        # toward the measurement by ``state_gain`` (a fixed-gain observer): the sensors' noise
        # does not enter the next regression's initial state in full.
        p_vy, p_r = single_track.one_period(vy0, r0, v0, v, path, self.ts, ESTIMATE_STEPS,
                                            *(float(z) for z in self.scales), self._P)
        k = self.state_gain
        self._last = (p_vy + k * (vy - p_vy), p_r + k * (r - p_r), v, d)


class DelayEstimator:
    """The steering's input delay, online, from the set points sent and the wheel angle the car
    measures.

    The servo is VEHICLE.md's second-order model (natural frequency ``wn``, damping ``zeta``)
    behind an input delay D. The set point is linear between the control periods (it ramps at
    the rate sent), so the model's wheel angle at a period's start is a fixed linear combination
    of the last few periods' set points, W(D) sp, whose weights (the servo's impulse response
    against the set point's hat functions, shifted by D) are computed once for each candidate
    delay (every ``step`` from ``nominal - 0.04`` to ``nominal + range_s``). Each candidate
    accumulates its squared error to the measured angle with forgetting (``forget`` per period;
    mpc.compensation.compensation_compiled.delay_update); the estimate is the least-error candidate,
    refined by a parabola through its neighbours, and stays the nominal delay until ``min_samples``
    periods with the set point moving. Before the wheel answers, every candidate longer than
    the wait fits the still wheel alike (their errors tie within ``DELAY_TIE_RAD2``), and the
    estimate is the shortest of them: the least delay consistent with the wait. Three moving
    periods adopt it; six came a period or two after the answer, when the commands sent for
    the short delay had piled up (0.3 s more delay on `gipsa-track`: 19.9 against 4.4 cm);
    two read the sensors' noise (`chicane` at noise=1, seed 2: 2.05 against 1.41 cm); four
    came later into `lemniscate` with 0.3 s more delay (1.93 against 1.82 cm;
    docs/tuning.md, section 9). When the least
    error is at the longest candidate the delay is at or beyond the range this estimator was
    built for, and ``beyond_range`` says so (the run's summary reports it). The servo's rate
    and angle limits are left out, so a rate-limited stretch biases it a little. An extra
    latency on the command link delays the drive as much, so the compensation adds the same to
    both. ``settled``: the estimate is adopted and its last moving period moved it by less
    than a ``step`` (the tyre estimate's push trusts the servo's path only then).

    ``known`` is an oracle for diagnostics, never the controllers' own knowledge: the plant's
    true delay takes the estimate's place from the first period at which the nominal car's
    wheel would have answered the set point's first move (the nominal delay after it), the
    first moment the car can tell any controller that its delay is longer. What a run still
    misses then was set by the commands sent before it (scripts/robustness.py).
    """

    def __init__(self, ts: float, nominal_s: float, wn: float = SAV_ACTUATORS.servo_wn_radps,
                 zeta: float = SAV_ACTUATORS.servo_zeta, enabled: bool = True,
                 step: float = 0.01, forget: float = 0.98, min_samples: int = 3,
                 memory_s: float = 0.6, range_s: float = DELAY_RANGE_S,
                 known: float | None = None) -> None:
        self.ts, self.nominal, self.enabled = ts, nominal_s, enabled
        self.known = known
        self.forget, self.min_samples, self.step = forget, min_samples, step
        n_lo = min(4, int(nominal_s / step))
        self.candidates = [nominal_s + step * k for k in range(-n_lo, round(range_s / step) + 1)]
        # Impulse response of the servo on a fine grid: two real poles p1 p2 = wn^2.
        root = math.sqrt(zeta * zeta - 1.0)
        p1, p2 = wn * (zeta - root), wn * (zeta + root)
        tau = np.arange(0.0, memory_s, 2e-4) + 1e-4
        h = wn * wn / (p2 - p1) * (np.exp(-p1 * tau) - np.exp(-p2 * tau)) * 2e-4
        n_hist = math.ceil((memory_s + max(self.candidates)) / ts) + 2
        weights = []
        for d in self.candidates:
            x = (tau + d) / ts  # in periods before the sample
            w = np.zeros(n_hist)
            j = np.floor(x).astype(int)
            f = x - j
            ok = j + 1 < n_hist
            np.add.at(w, j[ok], h[ok] * (1.0 - f[ok]))
            np.add.at(w, j[ok] + 1, h[ok] * f[ok])
            weights.append(w / w.sum())
        self._w = np.array(weights)  # (candidates, n_hist): W(D) sp for every D at once
        self._n = n_hist
        MPC_KERNELS.load()
        self.reset(0.0)

    def reset(self, delta: float) -> None:
        self.delay_s = self.nominal
        self.beyond_range = False
        self.settled = False
        self._sp = np.full(self._n, float(delta))  # the set points, newest first
        self._err = np.zeros(len(self.candidates))
        self._next = delta  # the set point at the next period's start
        self.samples = 0
        self._first_move_s: float | None = None  # when the set point first moved

    def record(self, t_sent: float, setpoint: float, rate: float) -> None:
        """The command sent at a period's start: the set point then, and the rate it ramps at
        (clipped to the angle limit by the caller's next set point)."""
        self._next = setpoint + rate * self.ts

    def update(self, t_s: float, delta_meas: float, lim: float) -> None:
        """At a period's start: the set point has reached ``_next`` (clipped to +-lim)."""
        if not self.enabled:
            return
        new = min(max(self._next, -lim), lim)
        moving = compensation_compiled.delay_update(self._sp, new, self._w, self._err,
                                                    self.forget, float(delta_meas))
        if not moving:
            return
        self.samples += 1
        if self.known is not None:
            # The oracle: the truth from the nominal car's answer on (class docstring).
            if self._first_move_s is None:
                self._first_move_s = t_s - self.ts
            if t_s - self._first_move_s >= self.nominal - 1e-9:
                self.settled = self.delay_s == self.known
                self.delay_s = self.known
                return
        if self.samples < self.min_samples:
            return
        # Candidates the wheel cannot tell apart (it has not moved yet where they differ) tie
        # to the arithmetic's noise: the shortest of them, the least delay consistent.
        k = compensation_compiled.first_least(self._err, DELAY_TIE_RAD2)
        est = self.candidates[k]
        if 0 < k < len(self._err) - 1:
            e0, e1, e2 = self._err[k - 1 : k + 2].tolist()
            den = e0 - 2.0 * e1 + e2
            if den > 0.0:
                est += 0.5 * self.step * (e0 - e2) / den
        self.settled = abs(est - self.delay_s) < self.step
        self.delay_s = est
        self.beyond_range = k == len(self._err) - 1


class DelayUndersteerCompensator:
    """Wrap ``inner`` (any Controller) with delay prediction and understeer feed-forward.

    ``delay_s`` is the actuators' part of the prediction horizon (s); ``tyre_lag`` adds the
    course's lag behind the steering to it (identified tyres only). ``steer_delay_s`` and
    ``servo_tau_s`` are the steering servo's input delay and slow time constant (VEHICLE.md),
    through which the predicted wheel angle follows the set points sent.
    ``tyres_known`` (front, rear) is an oracle for diagnostics, never the controllers' own
    knowledge: the plant's true tyre scales take the estimate's place from the first period
    it learns from in which the car answered the steering (the wheel moved, or the car
    yawed: :class:`StiffnessEstimator`), so what a run still misses is set before the car's
    first answer to the steering (scripts/robustness.py); with ``tyres_known_from_start``
    from the first step, so what a run still misses then is not for want of knowing the
    tyres. ``delay_known_s`` (s) is the same for the steering's input delay
    (:class:`DelayEstimator`'s ``known``): the truth from the first moment the car can show
    it.
    """

    def __init__(
        self,
        inner: Controller,
        traj: Trajectory,
        ts: float = 0.1,
        delay_s: float = SAV_ACTUATORS.steer_lag_s,
        understeer: bool = True,
        vehicle: VehicleParams = SAV,
        delta_max_rad: float = 0.7,
        w_max_radps: float = 3.0,
        steer_delay_s: float = SAV_ACTUATORS.steer_delay_s,
        servo_tau_s: float = SAV_ACTUATORS.servo_tau_s,
        tyre_lag: bool = True,
        drive_delay_s: float | None = None,
        drive_tau_s: float = SAV_ACTUATORS.drive_tau_s,
        estimate_understeer: bool = False,
        estimate_delay: bool = False,
        tyres_known: tuple[float, float] | None = None,
        tyres_known_from_start: bool = False,
        delay_known_s: float | None = None,
    ) -> None:
        if min(delay_s, steer_delay_s, servo_tau_s) < 0.0:
            raise ValueError("delays and time constants must be >= 0")
        self.inner = inner
        self.name = inner.name
        self.traj = traj
        # The predicted pose's tracker is the inner controller's own (mpc.frenet): projected
        # here for the understeer terms, the inner controller reads the same point. A plug-in
        # controller without one gets its own.
        self.tracker = getattr(inner, "tracker", None) or FrenetTracker(traj)
        # The steady steering the inner controller's own model holds a curvature with: the
        # understeer offset is taken to it (module docstring). atan(L kappa) for a controller
        # on eq. (2) that does not say.
        self._model_steering = (getattr(inner, "model_steering_rad", None)
                                or self._kinematic_steering)
        # An inner controller that leaves the car's understeer angle out of its steering's
        # room (MPCParams.steering_room) is told it each step.
        self._tells_offset = hasattr(inner, "steering_offset_rad")
        # The measured pose, for the reference's time now; the runner shares it when the
        # controller sees the true pose (testbed.runner).
        self.measured_tracker = FrenetTracker(traj)
        self.ts = ts
        self.delay_s = float(delay_s)
        self.understeer = understeer
        self.vehicle = vehicle
        self._P = single_track.pack(vehicle)
        self.delta_max = delta_max_rad
        self.w_max = w_max_radps
        self.steer_delay_s = float(steer_delay_s)
        self.servo_tau_s = float(servo_tau_s)
        self.tyre_lag = tyre_lag and understeer
        if tyres_known is not None and not (estimate_understeer and understeer):
            raise ValueError("tyres_known needs estimate_understeer: the oracle takes the "
                             "estimate's place from the car's first answer")
        self.estimator = StiffnessEstimator(vehicle, ts,
                                            enabled=estimate_understeer and understeer,
                                            known=tyres_known,
                                            known_from_start=tyres_known_from_start)
        # The servo's input over its memory and the last period, on the tyre estimator's
        # half-step grid, and its two poles (VEHICLE.md's second order: 6.4 and 64.7 ms).
        self._servo_grid = np.empty(
            round((SERVO_MEMORY_S + ts) / (ts / (2 * ESTIMATE_STEPS))) + 1)
        wn, zeta = SAV_ACTUATORS.servo_wn_radps, SAV_ACTUATORS.servo_zeta
        root = math.sqrt(zeta * zeta - 1.0)
        self._servo_taus = (1.0 / (wn * (zeta + root)), 1.0 / (wn * (zeta - root)))
        # The prediction's servo: its slow pole behind the fast pole's 6.4 ms as that much more
        # delay (its lag behind a ramp; module docstring), or no servo at all.
        self._servo_lead_s = self._servo_taus[0] if self.servo_tau_s > 0.0 else 0.0
        if delay_known_s is not None and not estimate_delay:
            raise ValueError("delay_known_s needs estimate_delay: the oracle takes the "
                             "estimate's place from the car's first answer")
        self.delay_estimator = DelayEstimator(ts, self.steer_delay_s, enabled=estimate_delay,
                                              known=delay_known_s)
        # The drive's own model (set point, delay, lag), or with ``drive_delay_s=None`` the
        # prediction in which each acceleration acts ``horizon`` after it was sent.
        self.drive = None if drive_delay_s is None else DriveModel(ts, drive_delay_s,
                                                                 drive_tau_s)
        self._drive_delay = drive_delay_s
        # Commands sent within the longest horizon act in the prediction: the softest tyres
        # the estimate allows, the longest delay it may find, over the identified range.
        v_lo, v_hi = vehicle.v_identified_mps
        self._theta = (StiffnessEstimator.LIMITS[0],) * 2
        self.delay_estimator.delay_s = max(self.delay_estimator.candidates)
        d_max = max(self.horizon_s(v_lo + (v_hi - v_lo) * i / 32) for i in range(33))
        self.delay_estimator.delay_s = self.delay_estimator.nominal
        self._theta = (1.0, 1.0)
        self._n_pipe = max(math.ceil(d_max / ts - 1e-9), 1)
        # Set points sent: enough periods to cover the longest delay the estimator may find,
        # and the servo's path before the last period (the tyre estimator's SERVO_MEMORY_S).
        self._n_hist = math.ceil((max(self.delay_estimator.candidates) + SERVO_MEMORY_S)
                                 / ts) + 2
        self.reset()

    def reset(self, state: MeasuredState | None = None) -> None:
        self._pipe: deque[Command] = deque(maxlen=self._n_pipe)
        # (time sent, steering set point then, rate sent): the servo input's history.
        self._hist: deque[tuple[float, float, float]] = deque(maxlen=self._n_hist)
        self._hist_arr: np.ndarray | None = None  # _hist as an array (_hist_array)
        self._sp: float | None = None if state is None else float(state.delta_rad)
        self.tracker.reset()
        self._drive_ready = False
        self.measured_tracker.reset()
        self.estimator.reset()
        self._theta = (1.0, 1.0)
        self._delay_ready = False
        self._time_at_s, self._time_at_t = math.nan, math.nan  # _time_at's last answer
        self.inner.reset(state)

    # ------------------------------------------------------------------ reference terms
    def _speed_curvature(self, s: float) -> tuple[float, float, float]:
        """Trajectory.speed_curvature, compiled (mpc.reference.tables_compiled)."""
        return tables_compiled.speed_curvature(self.traj, s)

    def _kinematic_steering(self, kappa_1pm: float) -> float:
        """atan(L kappa): the steady steering of eq. (2), the kinematic model's."""
        return math.atan(self.vehicle.wheelbase_m * kappa_1pm)

    def _offset(self, s: float) -> float:
        """d_us at arc length s: the model's steady steering minus the inner controller's
        own (:attr:`_model_steering`), at the reference's speed there (the speed the inner
        controller brings the car to: the predicted speed instead measured worse,
        docs/tuning.md, section 9)."""
        if not self.understeer:
            return 0.0
        v, k, _ = self._speed_curvature(s)
        d, _ = single_track.steady_turn(k, v, *self._theta, self._P)
        # A turn beyond the steering limit asks no more than the limit.
        d = min(max(d, -self.delta_max), self.delta_max)
        return d - self._model_steering(k)

    def _reference_yaw_rate(self, st: MeasuredState) -> float:
        """v kappa of the reference where the car is now (rad/s): the estimate's gate."""
        if not self.estimator.enabled:
            return 0.0
        try:
            s = self.measured_tracker.track(st.x_m, st.y_m, st.psi_rad).s_m
        except FrenetError:
            return 0.0  # off the reference: no turn the gate may trust
        return st.v_mps * self._speed_curvature(s)[1]

    def _hist_array(self) -> np.ndarray:
        """The set points sent (``_hist``: time, set point, rate) as the kernels take them,
        (n, 3); made once per period (the estimator and the prediction both read it)."""
        if self._hist_arr is None:
            self._hist_arr = np.array(self._hist, dtype=float).reshape(-1, 3)
        return self._hist_arr

    def _servo_inputs(self, t_s: float) -> np.ndarray | None:
        """What the steering servo received over the :data:`SERVO_MEMORY_S` and the period
        before ``t_s``, on the tyre estimator's half-step grid (its last points the period's):
        the set points sent, after the estimated delay (compensation_compiled.ramp_inputs);
        None before a period has passed."""
        if not self.estimator.enabled or len(self._hist) < 2:
            return None
        n, h = self._servo_grid.size, self.ts / (2 * ESTIMATE_STEPS)
        compensation_compiled.ramp_inputs(
            t_s - (n - 1) * h, 2.0 * h, n, self._hist_array(),
            self.delay_estimator.delay_s, self.ts, -self.delta_max, self.delta_max,
            float(self._sp or 0.0), self._servo_grid)
        return self._servo_grid

    def horizon_s(self, v_mps: float) -> float:
        """Prediction horizon D(v) (s): ``delay_s``, the estimated extra steering delay and the
        course's lag behind the steering (module docstring)."""
        extra = self.delay_estimator.delay_s - self.steer_delay_s
        if not self.tyre_lag:
            return self.delay_s + extra
        return self.delay_s + extra + single_track.course_lag(v_mps, *self._theta, self._P)

    # ------------------------------------------------------------------ prediction
    def _predict(self, t: float, st: MeasuredState, horizon: float) -> State:
        """The kinematic-model state ``horizon`` seconds ahead (module docstring)."""
        L, lr = self.vehicle.wheelbase_m, self.vehicle.l_r_m
        x, y, psi, v, d = st.x_m, st.y_m, st.psi_rad, st.v_mps, st.delta_rad
        if horizon <= 0.0 and not self.understeer:
            return State(x, y, psi, v, d)
        dynamic = self.understeer and v >= V_DYNAMIC_MIN_MPS
        r = getattr(st, "yaw_rate_radps", None)
        vy = getattr(st, "v_y_mps", None)
        if r is None or vy is None or not (math.isfinite(r) and math.isfinite(vy)):
            # The steady state the measured steering settles into.
            if self.understeer:
                r, vy = single_track.steady_yaw(d, v, *self._theta, self._P)
            else:
                r, vy = v * math.tan(d) / L, lr * v * math.tan(d) / L
        n = max(math.ceil(horizon / DT_PREDICT_S - 1e-9), 0)
        h = horizon / n if n else 0.0
        # The servo's input and the speed on RK4's half-step grid, t + i h / 2, i = 0..2n.
        n_grid = 2 * n + 1
        us, vs = np.empty(n_grid), np.empty(n_grid)
        compensation_compiled.ramp_inputs(
            t, h, n_grid, self._hist_array(),
            self.delay_estimator.delay_s + self._servo_lead_s, self.ts, -self.delta_max,
            self.delta_max, float(self._sp or 0.0), us)
        if self.drive is not None:
            # The drive model's speed over the horizon, from the set points already sent, plus
            # the measured speed's offset from the model (its disturbance estimate).
            dr = self.drive
            compensation_compiled.drive_speeds(
                dr.speed, t, horizon, dr.sent(), dr.delay_s, dr.ts, dr.tau_s, DRIVE_STEP_S,
                v - dr.speed, t, h, n_grid, vs)
        else:
            # Each command acts ``horizon`` after it was sent, for one period: the speed is
            # exact at every stage (RK4 would smear the steps inside its own).
            cmds = list(self._pipe)
            spans = [(t + max(end - self.ts, 0.0), t + end, c.a_mps2)
                     for i, c in enumerate(cmds)
                     if (end := horizon - (len(cmds) - 1 - i) * self.ts) > 0.0]
            for i in range(n_grid):
                tau = t + 0.5 * h * i
                vs[i] = v + sum(a * min(max(tau - t0, 0.0), t1 - t0) for t0, t1, a in spans)
        s = single_track.predict(np.array([x, y, psi, v, vy, r, d]), us, vs, n, h,
                                 self.servo_tau_s, dynamic, *self._theta, self._P)
        x, y, psi, v, vy, r, d = s.tolist()
        course = psi + math.atan2(vy - lr * r, max(v, V_DYNAMIC_MIN_MPS)) if dynamic else psi
        d = min(max(d, -self.delta_max), self.delta_max)
        return State(x, y, course, max(v, 0.0), d)

    def estimates(self) -> dict:
        """What the wrapper has estimated of the car so far (the run's summary reports it)."""
        out = {}
        if self.estimator.enabled:
            out.update(stiffness_scale=self.estimator.theta,
                       stiffness_front=float(self.estimator.scales[0]),
                       stiffness_rear=float(self.estimator.scales[1]),
                       stiffness_samples=self.estimator.samples,
                       stiffness_pushes=self.estimator.pushes,
                       stiffness_unforetold=self.estimator.unforetold)
        if self.delay_estimator.enabled:
            out.update(steer_delay_s=self.delay_estimator.delay_s,
                       steer_delay_samples=self.delay_estimator.samples,
                       steer_delay_beyond_range=self.delay_estimator.beyond_range)
        return out

    def _speed_seen(self, t: float, st: MeasuredState, horizon: float, s: float | None
                    ) -> float:
        """The speed the inner controller acts on (a Smith predictor of the drive): the set
        point, which its acceleration moves at once, plus the disturbance estimate (measured
        less modelled speed). The wheels follow the set point ``delay + lag`` later, so the
        set point must lead the reference by that much; the inner controller compares it with
        the reference ``horizon`` ahead, and the reference's own change between the two times
        corrects for the difference."""
        dr = self.drive
        v_seen = dr.setpoint + (st.v_mps - dr.speed)
        if s is not None:
            # The inner controller's reference starts where the predicted pose projects (s);
            # the set point must meet the reference ``delay + lag`` after now.
            lead = dr.delay_s + dr.tau_s
            s_now = self.measured_tracker.s_m if self.measured_tracker.s_m is not None else s
            t0 = self._time_at(s_now)
            v_lead = self._speed_curvature(
                tables_compiled.s_at_time(self.traj, t0 + lead))[0]
            v_seen += self._speed_curvature(s)[0] - v_lead
        return max(v_seen, 0.0)

    def _time_at(self, s_m: float) -> float:
        """Trajectory.time_at (compiled) of the arc length the speed terms read, once a step:
        the Smith predictor and the set point's ceiling both ask it of the car's position."""
        if s_m != self._time_at_s:
            self._time_at_s, self._time_at_t = s_m, tables_compiled.time_at(self.traj, s_m)
        return self._time_at_t

    def _setpoint_ceiling(self) -> float:
        """The highest drive set point (m/s) the wrapper sends: the reference's highest speed
        from where the car is to where the reference will be when a set point sent now has
        reached the wheels (the drive's delay and lag, and a period), plus
        SETPOINT_LEAD_MPS. Without a position on the reference yet, no ceiling."""
        s_now = self.measured_tracker.s_m
        if s_now is None:
            return math.inf
        dr = self.drive
        s1 = tables_compiled.s_at_time(self.traj,
                                       self._time_at(s_now) + dr.delay_s + dr.tau_s + self.ts)
        return tables_compiled.speed_max(self.traj, s_now, s1) + SETPOINT_LEAD_MPS

    # ------------------------------------------------------------------ step
    def step(self, t_s: float, state: MeasuredState) -> tuple[Command, StepResult]:
        t0 = time.perf_counter()
        if self._sp is None:
            self._sp = float(state.delta_rad)
        if not self._hist:
            # Before the first command the set point has been where the wheel is.
            self._hist.append((t_s - self.steer_delay_s - self.ts, self._sp, 0.0))
            self._hist_arr = None
        de = self.delay_estimator
        self.estimator.update(state, self._reference_yaw_rate(state),
                              self._servo_inputs(t_s), self._servo_taus,
                              de.settled or not de.enabled)
        self._theta = (float(self.estimator.scales[0]), float(self.estimator.scales[1]))
        if self.delay_estimator.enabled:
            if not self._delay_ready:
                self.delay_estimator.reset(state.delta_rad)
                self._delay_ready = True
            self.delay_estimator.update(t_s, state.delta_rad, self.delta_max)
            if self.drive is not None:  # a latency on the command link delays the drive too
                self.drive.delay_s = self._drive_delay + (self.delay_estimator.delay_s
                                                          - self.steer_delay_s)
        horizon = self.horizon_s(state.v_mps)
        if self.drive is not None:
            if not self._drive_ready:
                self.drive.reset(t_s, state.v_mps)
                self._drive_ready = True
            self.drive.advance(t_s)
            try:  # where the car is now, for the reference's speed the set point must lead
                self.measured_tracker.track(state.x_m, state.y_m, state.psi_rad)
            except FrenetError:
                pass  # the last arc length found stands
        pred = self._predict(t_s, state, horizon)
        s = None
        if self.understeer:
            try:
                s = self.tracker.track(pred.x_m, pred.y_m, pred.psi_rad).s_m
            except FrenetError:
                s = None
        off = self._offset(s) if s is not None else 0.0
        # The inner controller sees a kinematic car: steering without the understeer offset.
        v_seen = pred.v_mps if self.drive is None else self._speed_seen(t_s, state, horizon, s)
        seen = State(pred.x_m, pred.y_m, pred.psi_rad, v_seen, pred.delta_rad - off)
        if self._tells_offset:  # the steering the inner controller must leave for it
            self.inner.steering_offset_rad = off
        cmd, res = self.inner.step(t_s + horizon, seen)
        a, w = cmd.a_mps2, cmd.w_delta_radps
        if self.drive is not None and a > 0.0:
            # No set point above what the reference will ask when it reaches the wheels: where
            # the drive falls short (a motor at its supply voltage, in a turn at speed: the
            # differential spins the outer wheel faster) the Smith predictor's set point would
            # run on ahead of the car, and the car overshoots the reference's speed once the
            # motor comes free, where the turn ends (MexicoCity, tyres x0.8: set point 2.0
            # m/s, the car at 1.92 on a 1.8 reference, e_y 2.07 cm; with the ceiling, 0.89).
            # It only stops the set point rising: it never brakes on its own.
            a = min(a, max((self._setpoint_ceiling() - self.drive.setpoint) / self.ts, 0.0))
        if s is not None:
            v_r = self._speed_curvature(s)[0]
            w += (self._offset(s + v_r * self.ts) - off) / self.ts
        # The feed-forward must not push the command past the steering-rate limit.
        out = Command(a, min(max(w, -self.w_max), self.w_max))
        self._pipe.append(out)
        if self.drive is not None:
            self.drive.send(t_s, out.a_mps2)
        self._hist.append((t_s, self._sp, out.w_delta_radps))
        self._hist_arr = None
        self.delay_estimator.record(t_s, self._sp, out.w_delta_radps)
        # The low level integrates the rate into its set point and clips it to the angle limit.
        self._sp = min(max(self._sp + out.w_delta_radps * self.ts, -self.delta_max),
                       self.delta_max)
        # The step time covers the whole wrapped step; the solve time stays the inner one's.
        res = res.with_step_time(1e3 * (time.perf_counter() - t0))
        return out, res
