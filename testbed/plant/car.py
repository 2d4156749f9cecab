"""The MuJoCo plant: the GIPSA-lab scaled car of ``mjcf/gipsa_car.xml`` with its low-level layer.

Presets (``Plant(preset=...)``):

=======  ===========================================  ====================================
preset   tyres                                        actuators
=======  ===========================================  ====================================
sav      identified speed-scheduled tyre forces        servo dynamics, 0.184 s steering and
         (testbed/plant/tyres.py) applied at each       0.134 s drive delays, limits
         contact patch; MuJoCo contact is frictionless
ideal    MuJoCo contact friction (mu = 1) alone:       no delays, no servo dynamics; same
         behaves close to the kinematic model (eq. 2)   limits and motor model
=======  ===========================================  ====================================

Use ``sav`` to judge a controller against the real car's understeer, slip and delays, and
``ideal`` to separate a controller's own behaviour from model mismatch: it is close to the
kinematic model both controllers predict with.

One control period (0.1 s) is a whole number of physics steps (50 at the MJCF's 2 ms). Each
step runs ``mj_step1`` (kinematics and velocities of the current state), then the tyre forces
and the low-level layer, then ``mj_step2`` (dynamics and integration). So the forces always see
the current state. Any MuJoCo warning or non-finite state raises :class:`PlantDiverged`.

The state (:class:`VehicleState`) is referenced at the rear axle's midpoint, as the kinematic
model of eq. 2 is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc.vehicle import SAV
from testbed.plant.errors import PlantDiverged, PlantError
from testbed.plant.kernels import PLANT_KERNELS
from testbed.plant.lowlevel import (
    DriveESC,
    DriveParams,
    ServoParams,
    SteeringServo,
    ackermann,
    bicycle_angle,
)
from testbed.plant.lowlevel_compiled import lowlevel_step
from testbed.plant.period_compiled import mujoco_steps, run_period
from testbed.plant.steady_turn import YAW_RATE_MIN_RADPS, SteadyTurn, car_key, settle
from testbed.plant.tyres import TyreParams
from testbed.plant.tyres_compiled import apply_tyres
from testbed.plant_names import PLANT_PRESETS

PRESETS = tuple(PLANT_PRESETS)  # testbed.plant_names: the one table of their names
WHEELS = ("fl", "fr", "rl", "rr")


# Each car's steady turns found so far (Plant.steady_turn), by preset, MJCF, what of a
# perturbation moves them, curvature and speed.
_TURNS: dict[tuple, SteadyTurn] = {}


def default_mjcf() -> Path:
    """Path of the car's MJCF shipped with the package."""
    return Path(str(resources.files("testbed.mjcf") / "gipsa_car.xml"))


@dataclass(frozen=True)
class VehicleState:
    """Measured state of the car, referenced at the rear axle's midpoint.

    ======================  =====  ==============================================================
    field                   unit   meaning
    ======================  =====  ==============================================================
    t_s                     s      simulation time
    x_m, y_m                m      rear axle midpoint in the world frame
    psi_rad                 rad    heading (yaw) of the chassis, wrapped to [-pi, pi)
    v_mps                   m/s    longitudinal speed of the rear axle midpoint (body x)
    delta_rad               rad    bicycle-equivalent steering angle of the two front wheels
    yaw_rate_radps          rad/s  yaw rate r
    v_y_mps                 m/s    lateral velocity of the centre of gravity (body y)
    v_x_cog_mps             m/s    longitudinal velocity of the centre of gravity (body x)
    wheel_speed_radps       rad/s  spin of the wheels (fl, fr, rl, rr)
    ======================  =====  ==============================================================
    """

    t_s: float
    x_m: float
    y_m: float
    psi_rad: float
    v_mps: float
    delta_rad: float
    yaw_rate_radps: float
    v_y_mps: float
    v_x_cog_mps: float
    wheel_speed_radps: tuple[float, float, float, float]


def _numeric(model: mujoco.MjModel, name: str) -> np.ndarray:
    try:
        return np.array(model.numeric(name).data, dtype=float)
    except KeyError:
        raise PlantError(f"the MJCF has no <numeric name={name!r}> in <custom>") from None


def _scalar(model: mujoco.MjModel, name: str) -> float:
    return float(_numeric(model, name)[0])


class Plant:
    """The car in MuJoCo with its low-level layer (module docstring)."""

    def __init__(
        self, preset: str = "sav", mjcf: str | Path | None = None, seed: int = 0,
        perturbation=None,
    ) -> None:
        if preset not in PRESETS:
            raise PlantError(f"unknown plant preset {preset!r}; choose one of {', '.join(PRESETS)}")
        self.preset = preset
        self.seed = seed
        path = Path(mjcf) if mjcf is not None else default_mjcf()
        self._mjcf = str(path)
        try:
            self.model = mujoco.MjModel.from_xml_path(str(path))
        except ValueError as exc:
            raise PlantError(f"{path}: {exc}".splitlines()[0]) from None
        m = self.model
        self.data = mujoco.MjData(m)
        self.dt = float(m.opt.timestep)
        self.control_period_s = _scalar(m, "control_period_s")
        n = self.control_period_s / self.dt
        if abs(n - round(n)) > 1e-9:
            raise PlantError(
                f"control period {self.control_period_s} s is not a whole number of physics "
                f"steps of {self.dt} s"
            )
        self.substeps = round(n)
        self.wheelbase_m = _scalar(m, "wheelbase_m")
        self.track_m = _scalar(m, "track_m")
        self.wheel_radius_m = _scalar(m, "wheel_radius_m")
        self.delta_max_rad = _scalar(m, "delta_max_rad")
        self.w_delta_max_radps = _scalar(m, "w_delta_max_radps")
        self.a_max_mps2 = _scalar(m, "a_max_mps2")

        def ids(kind, names):
            return np.array([mujoco.mj_name2id(m, kind, nm) for nm in names])

        self._wheel_body = ids(mujoco.mjtObj.mjOBJ_BODY, [f"wheel_{w}" for w in WHEELS])
        self._wheel_geom = ids(mujoco.mjtObj.mjOBJ_GEOM, [f"tyre_{w}" for w in WHEELS])
        self._chassis = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "chassis")
        self._spin_dof = np.array(
            [m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"spin_{w}")]
             for w in WHEELS]
        )
        self._steer_qpos = [
            m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"steer_{w}")]
            for w in ("fl", "fr")
        ]
        self._spin_qpos = [
            m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"spin_{w}")]
            for w in WHEELS
        ]
        act = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i): i for i in range(m.nu)}
        self._act_steer = (act["steer_fl"], act["steer_fr"])
        self._act_steer_rate = (act["steer_rate_fl"], act["steer_rate_fr"])
        self._act_drive = (act["drive_rl"], act["drive_rr"])
        self._sens = {
            mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, i): (
                int(m.sensor_adr[i]), int(m.sensor_dim[i])
            )
            for i in range(m.nsensor)
        }
        a0 = self._sens["touch_fl"][0]
        self._touch = slice(a0, a0 + 4)  # the four touch sensors are consecutive
        self._floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        l_r = -float(m.site_pos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "rear_axle")][0])
        self._rear_offset_m = l_r

        sav = preset == "sav"
        pert = perturbation
        self._car_key = car_key(pert)
        car_mass = float(m.body_subtreemass[self._chassis])
        if pert is not None:
            # Chassis mass and inertia (all axes, so that it stays a physical inertia).
            m.body_mass[self._chassis] *= pert.mass
            m.body_inertia[self._chassis] *= pert.inertia * pert.mass
            if not sav:
                m.geom_friction[:, 0] *= pert.friction
            mujoco.mj_setConst(m, self.data)
        # The understeer of this car against the identified one's, K_us ~ m / C: a perturbed
        # car starts a curve in its own steady turn, not in the nominal car's.
        self._understeer_scale = (float(m.body_subtreemass[self._chassis]) / car_mass
                                  / (pert.tyre_stiffness if pert is not None else 1.0))
        self._patch = None  # (cx, cy, tx, ty, half_width, scale), set by set_patch
        self.tyres = TyreParams(
            c_front=tuple(_numeric(m, "c_front")),
            c_rear=tuple(_numeric(m, "c_rear")),
            c_slip=tuple(_numeric(m, "c_slip")),
            v_identified_mps=tuple(_numeric(m, "v_identified_mps")),
            v_blend_mps=_scalar(m, "v_blend_mps"),
            mu=_scalar(m, "mu"),
            wheel_radius_m=self.wheel_radius_m,
            stiffness_scale=pert.tyre_stiffness if pert is not None else 1.0,
            friction_scale=pert.friction if pert is not None else 1.0,
        )
        extra = pert.delay_s if pert is not None else 0.0
        if sav:
            # Frictionless wheel contact: the tyre model supplies the horizontal forces.
            for g in (*self._wheel_geom, self._floor):
                m.geom_condim[g] = 1
        # The compiled tyre kernel's numbers (testbed.plant.tyres_compiled).
        self._k_bodies = np.asarray(self._wheel_body, dtype=np.int64)
        self._k_spins = np.asarray(self._spin_dof, dtype=np.int64)
        self._k_poly, self._k_lims = self.tyres.kernel_arrays()
        self._k_patch = np.array([0.0, 0.0, 1.0, 0.0, -1.0, 1.0])  # half width < 0: none
        self.servo = SteeringServo(
            ServoParams(
                wn_radps=_scalar(m, "servo_wn_radps"),
                zeta=_scalar(m, "servo_zeta"),
                delay_s=_scalar(m, "servo_delay_s"),
                delta_max_rad=self.delta_max_rad,
                w_max_radps=self.w_delta_max_radps,
            ),
            self.dt,
            dynamics=sav,
            extra_delay_s=extra,
        )
        g = _scalar(m, "gear_ratio")
        self.drive = DriveESC(
            DriveParams(
                wheel_radius_m=self.wheel_radius_m,
                wheelbase_m=self.wheelbase_m,
                track_m=self.track_m,
                motor_R_ohm=_scalar(m, "motor_R_ohm"),
                motor_K_vs=_scalar(m, "motor_K_vs"),
                gear_ratio=g,
                wheel_viscous_nms=g * g * _scalar(m, "motor_b_nms"),
                supply_V=_scalar(m, "supply_V"),
                kp_vs=_scalar(m, "esc_kp_vs"),
                ki_v=_scalar(m, "esc_ki_v"),
                delay_s=_scalar(m, "drive_delay_s"),
                a_max_mps2=self.a_max_mps2,
            ),
            self.dt,
            delay=sav,
            extra_delay_s=extra,
        )
        # The compiled low level's numbers (testbed.plant.lowlevel_compiled): it advances the
        # servo's and the drive's own state arrays.
        self._k_sp = self.servo.kernel_params()
        self._k_dp = self.drive.kernel_params()
        self._k_geom = np.array([self.wheelbase_m, self.track_m, self.dt])
        self._k_act = np.array([*self._act_steer, *self._act_steer_rate, *self._act_drive],
                               dtype=np.int64)
        self._spin_lr = (int(self._spin_dof[2]), int(self._spin_dof[3]))
        PLANT_KERNELS.load()  # the compiled kernels loaded now, never in the loop
        self._sav = sav
        # A period's physics steps in one compiled loop (testbed.plant.period_compiled), over
        # MuJoCo's arrays and the low level's state arrays, all updated in place. It calls
        # MuJoCo's C functions through the addresses of mjModel and mjData (their private
        # ``_address``: the one place the plant leaves MuJoCo's public API), which measured
        # 1.6x less CPU per period than calling mj_step1 and mj_step2 from Python around the
        # same kernels (docs/plant.md). None where MuJoCo's library or those addresses are
        # not found: one step at a time through the public API (_substep), the same kernels
        # in the same order, bit for bit.
        addresses = tuple(getattr(x, "_address", None) for x in (m, self.data))
        self._steps = mujoco_steps() if None not in addresses else None
        self.period_loop = "compiled" if self._steps is not None else "per step"
        if self._steps is not None:
            d, sv, dr = self.data, self.servo, self.drive
            self._ptrs = (int(addresses[0]), int(addresses[1]))
            self._k_args = (
                d.qvel, d.xpos, d.xmat, d.xipos, d.sensordata, int(self._touch.start),
                int(self._chassis), self._k_bodies, self._k_spins, self._k_poly, self._k_lims,
                self._k_patch, d.xfrc_applied, self._spin_lr[0], self._spin_lr[1], sv.x,
                sv._delay.buf, sv._delay.index, self._k_sp, dr.x, dr._delay.buf,
                dr._delay.index, self._k_dp, self._k_geom, d.ctrl, self._k_act)
        self._rest = self._settle()
        self._cmd = (0.0, 0.0)
        self.reset()

    def set_patch(self, cx: float, cy: float, tx: float, ty: float, half_width_m: float,
                  scale: float) -> None:
        """A band of the floor, across the direction (tx, ty) at (cx, cy), where the tyres'
        friction is scaled by ``scale`` (sav preset: the tyre model sees it per wheel)."""
        n = math.hypot(tx, ty)
        self._patch = (cx, cy, tx / n, ty / n, half_width_m, scale)
        self._k_patch[:] = self._patch

    # ------------------------------------------------------------------ reset
    def _settle(self) -> tuple[float, np.ndarray]:
        """Height and attitude of the chassis at rest on the floor (found once by dropping it)."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        for _ in range(round(0.5 / self.dt)):
            mujoco.mj_step(m, d)
        z = float(d.qpos[2])
        quat = d.qpos[3:7].copy()
        # Keep pitch and roll of the rest attitude; yaw is set per reset.
        yaw = math.atan2(
            2 * (quat[0] * quat[3] + quat[1] * quat[2]), 1 - 2 * (quat[2] ** 2 + quat[3] ** 2)
        )
        q_yaw_inv = np.array([math.cos(yaw / 2), 0.0, 0.0, -math.sin(yaw / 2)])
        rest = np.empty(4)
        mujoco.mju_mulQuat(rest, q_yaw_inv, quat)
        return z, rest

    def steady_steering_rad(self, kappa_1pm: float, v_mps: float) -> float:
        """Steering angle (rad) that holds curvature ``kappa`` at speed ``v`` on this plant:
        :meth:`steady_steering_demand_rad`, clipped to the steering limit."""
        d = float(self.steady_steering_demand_rad(kappa_1pm, v_mps))
        lim = self.servo.p.delta_max_rad
        return min(max(d, -lim), lim)

    def steady_steering_demand_rad(self, kappa_1pm: ArrayLike, v_mps: ArrayLike) -> NDArray:
        """Steering angle (rad) this plant needs to hold curvature ``kappa`` (1/m) at speed
        ``v`` (m/s) in a steady turn, unclipped (broadcast over its arguments).

        ``sav``: the identified steady state, atan(L kappa) + K_us(v) v^2 kappa (mpc.vehicle),
        with K_us scaled as m / C for a perturbed mass or tyres (this car's own understeer);
        ``ideal``: the kinematic atan(L kappa).
        """
        k = np.asarray(kappa_1pm, dtype=float)
        if self.preset != "sav":
            return np.arctan(self.wheelbase_m * k)
        d = np.asarray(SAV.steady_state_steering(k, v_mps))
        if self._understeer_scale != 1.0:
            kin = np.arctan(SAV.wheelbase_m * k)
            d = kin + self._understeer_scale * (d - kin)
        return d

    def reset(
        self, x: float = 0.0, y: float = 0.0, psi: float = 0.0, v: float = 0.0, delta: float = 0.0,
        yaw_rate: float = 0.0,
    ) -> VehicleState:
        """Place the car: rear axle midpoint at (x, y), heading psi, speed v, steering delta,
        yaw rate ``yaw_rate`` (rad/s).

        The chassis is at its resting height and attitude, all wheels roll at v, and the servo
        and ESC (with their delay lines) are initialised at delta and v, as if they had held them.
        The rear axle moves along the heading (no slip yet); the chassis turns at ``yaw_rate``.
        """
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        z, rest = self._rest
        q_yaw = np.array([math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)])
        quat = np.empty(4)
        mujoco.mju_mulQuat(quat, q_yaw, rest)
        c, s = math.cos(psi), math.sin(psi)
        d.qpos[0:3] = (x + self._rear_offset_m * c, y + self._rear_offset_m * s, z)
        d.qpos[3:7] = quat
        dl, dr = ackermann(delta, self.wheelbase_m, self.track_m)
        d.qpos[self._steer_qpos[0]], d.qpos[self._steer_qpos[1]] = dl, dr
        # The free joint's origin sits _rear_offset_m ahead of the rear axle: turning at
        # yaw_rate, it moves sideways at yaw_rate * offset. Its angular velocity is in the body
        # frame, whose z is the world's at the rest attitude (pitch and roll are tiny).
        off = self._rear_offset_m * yaw_rate
        d.qvel[0:3] = (v * c - off * s, v * s + off * c, 0.0)
        d.qvel[5] = yaw_rate
        d.qvel[self._spin_dof] = v / self.wheel_radius_m
        d.ctrl[self._act_steer[0]], d.ctrl[self._act_steer[1]] = dl, dr
        self.servo.reset(delta)
        self.drive.reset(v)
        self._cmd = (0.0, 0.0)
        mujoco.mj_forward(m, d)
        self._warnings = self._warning_count()
        return self.state()

    # ------------------------------------------------------------------ steady turns
    def steady_turn(self, kappa_1pm: float, v_mps: float) -> SteadyTurn | None:
        """This car's own steady turn on ``kappa_1pm`` (1/m) at ``v_mps`` (m/s), found on it
        (testbed.plant.steady_turn) once per car, curvature and speed in a process and kept
        (a delay or the sensors' noise leave it alone). None for a straight (a yaw rate below
        YAW_RATE_MIN_RADPS) or a car at rest; a SteadyTurn without ``state`` where the car
        cannot hold that turn. The search resets this plant."""
        if not (v_mps > 0.0 and abs(v_mps * kappa_1pm) >= YAW_RATE_MIN_RADPS):
            return None
        key = (self.preset, self._mjcf, self._car_key, float(kappa_1pm), float(v_mps))
        if key not in _TURNS:
            # On the floor's own grip: a low-friction patch is somewhere on the reference,
            # not under the car's start.
            patch = self._k_patch.copy()
            self._k_patch[4] = -1.0
            try:
                _TURNS[key] = settle(self, kappa_1pm, v_mps,
                                     self.steady_steering_rad(kappa_1pm, v_mps))
            finally:
                self._k_patch[:] = patch
        return _TURNS[key]

    def rear_slip_rad(self) -> float:
        """The rear axle's slip angle now (rad): its course minus the heading."""
        vel = self._sensor("rear_axle_vel")
        return math.atan2(float(vel[1]), max(float(vel[0]), 1e-9))

    def capture(self) -> dict:
        """The state :meth:`reset_turn` places: MuJoCo's positions, velocities, activations and
        controls, the servo's and the drive's state (their delay lines hold the set points:
        a held turn's), and the rear axle's pose."""
        d, st = self.data, self.state()
        return {"qpos": d.qpos.copy(), "qvel": d.qvel.copy(), "act": d.act.copy(),
                "ctrl": d.ctrl.copy(), "servo": self.servo.x.copy(),
                "drive": self.drive.x.copy(), "cmd": self._cmd,
                "pose": (st.x_m, st.y_m, st.psi_rad)}

    def reset_turn(self, x: float, y: float, psi: float, turn: SteadyTurn) -> VehicleState:
        """Place the car in ``turn`` (:meth:`steady_turn`'s, of this car): rear axle midpoint at
        (x, y), its course along ``psi`` (the heading is psi minus the rear slip), every
        velocity, wheel speed, servo and drive state as in the settled turn."""
        s = turn.state
        if s is None:
            raise ValueError(f"no steady turn to place the car in: {turn.why}")
        m, d = self.model, self.data
        if s["qpos"].shape != d.qpos.shape or s["act"].shape != d.act.shape:
            raise ValueError("the steady turn was found on another model")
        mujoco.mj_resetData(m, d)
        x0, y0, psi0 = s["pose"]
        rot = psi - turn.slip_rad - psi0
        c, sn = math.cos(rot), math.sin(rot)
        d.qpos[:], d.qvel[:], d.act[:], d.ctrl[:] = s["qpos"], s["qvel"], s["act"], s["ctrl"]
        # The free joint: its position about the rear axle and its world-frame linear velocity
        # turn with the car; its angular velocity is in the body frame, and stays.
        ox, oy = d.qpos[0] - x0, d.qpos[1] - y0
        d.qpos[0], d.qpos[1] = x + c * ox - sn * oy, y + sn * ox + c * oy
        quat = np.empty(4)
        mujoco.mju_mulQuat(quat, np.array([math.cos(rot / 2), 0.0, 0.0, math.sin(rot / 2)]),
                           s["qpos"][3:7])
        d.qpos[3:7] = quat
        vx, vy = s["qvel"][0], s["qvel"][1]
        d.qvel[0], d.qvel[1] = c * vx - sn * vy, sn * vx + c * vy
        self.servo.x[:] = s["servo"]
        self.servo._delay.buf[:] = s["servo"][0]
        self.drive.x[:] = s["drive"]
        self.drive.x[3] = 0.0  # the drive's time at its limit counts from here
        self.drive._delay.buf[:] = s["drive"][0]
        self._cmd = s["cmd"]
        mujoco.mj_forward(m, d)
        self._warnings = self._warning_count()
        return self.state()

    # ------------------------------------------------------------------- step
    def _warning_count(self) -> int:
        # The counters as one array: iterating the MjWarningStat objects took 85 us a period.
        return int(self.data.warning.number.sum())

    def apply(self, a_mps2: float, w_delta_radps: float) -> None:
        """Set the command held until the next call: acceleration and steering rate."""
        if not (math.isfinite(a_mps2) and math.isfinite(w_delta_radps)):
            raise ValueError(f"non-finite command a={a_mps2}, w_delta={w_delta_radps}")
        self._cmd = (float(a_mps2), float(w_delta_radps))

    def step(
        self,
        a_mps2: float | None = None,
        w_delta_radps: float | None = None,
        delay_s: float = 0.0,
    ) -> VehicleState:
        """Advance one control period with the given (or the held) command; return the state.

        With ``delay_s`` the new command takes effect that long into the period (rounded to
        whole physics steps) and the previous one holds until then: a controller's computation
        delay. A delay of a whole period or more is the caller's to carry over.
        """
        n_old = min(max(round(delay_s / self.dt), 0), self.substeps)
        if n_old:
            self._advance(n_old)
        if a_mps2 is not None or w_delta_radps is not None:
            a_old, w_old = self._cmd
            self.apply(a_old if a_mps2 is None else a_mps2,
                       w_old if w_delta_radps is None else w_delta_radps)
        self._advance(self.substeps - n_old)
        # Sensors were last evaluated before the final integration: bring them up to date.
        mujoco.mj_forward(self.model, self.data)
        self._check()
        return self.state()

    def _advance(self, n: int) -> None:
        """``n`` physics steps with the held command: in one compiled loop, or one by one
        through MuJoCo's public API."""
        if self._steps is not None:
            a_cmd, w_cmd = self._cmd
            run_period(n, self._steps[0], self._steps[1], self._ptrs[0], self._ptrs[1],
                       self._sav, a_cmd, w_cmd, *self._k_args)
            return
        for _ in range(n):
            self._substep()

    def _substep(self) -> None:
        """One physics step: mj_step1, the tyre forces and the low level (compiled kernels),
        mj_step2 (module docstring)."""
        m, d = self.model, self.data
        a_cmd, w_cmd = self._cmd
        mujoco.mj_step1(m, d)
        if self._sav:
            apply_tyres(
                d.qvel, d.xpos, d.xmat, d.xipos, d.sensordata[self._touch], self._chassis,
                self._k_bodies, self._k_spins, self._k_poly, self._k_lims, self._k_patch,
                d.xfrc_applied)
        sv, dr, qv = self.servo, self.drive, d.qvel
        lowlevel_step(a_cmd, w_cmd, qv[self._spin_lr[0]], qv[self._spin_lr[1]], sv.x,
                      sv._delay.buf, sv._delay.index, self._k_sp, dr.x, dr._delay.buf,
                      dr._delay.index, self._k_dp, self._k_geom, d.ctrl, self._k_act)
        mujoco.mj_step2(m, d)

    def _check(self) -> None:
        d = self.data
        n = self._warning_count()
        if n > self._warnings:
            which = [mujoco.mjtWarning(i).name for i, w in enumerate(d.warning) if w.number]
            self._warnings = n
            raise PlantDiverged(f"MuJoCo warning at t = {d.time:.3f} s: {', '.join(which)}")
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            raise PlantDiverged(f"non-finite state at t = {d.time:.3f} s")

    # ------------------------------------------------------------------ state
    def _sensor(self, name: str) -> np.ndarray:
        a, n = self._sens[name]
        return self.data.sensordata[a : a + n]

    def state(self) -> VehicleState:
        d = self.data
        pos = self._sensor("rear_axle_pos")
        q = self._sensor("cog_quat")
        psi = math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
        v_rear = self._sensor("rear_axle_vel")
        v_cog = self._sensor("cog_vel")
        gyro = self._sensor("gyro")
        steer = d.qpos[self._steer_qpos]
        spins = tuple(float(self._sensor(f"spin_{w}")[0]) for w in WHEELS)
        return VehicleState(
            t_s=float(d.time),
            x_m=float(pos[0]),
            y_m=float(pos[1]),
            psi_rad=psi,
            v_mps=float(v_rear[0]),
            delta_rad=bicycle_angle(float(steer[0]), float(steer[1])),
            yaw_rate_radps=float(gyro[2]),
            v_y_mps=float(v_cog[1]),
            v_x_cog_mps=float(v_cog[0]),
            wheel_speed_radps=spins,  # type: ignore[arg-type]
        )
