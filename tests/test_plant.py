"""The MuJoCo plant: model pins, mass properties, validation against reference models, low level."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from mpc.vehicle import SAV, SAV_LIMITS
from testbed.plant import Plant, PlantDiverged, PlantError
from testbed.plant.lowlevel import (
    DriveESC,
    ServoParams,
    SteeringServo,
    ackermann,
    bicycle_angle,
)
from testbed.plant.validation import kinematic_model, run_openloop, steering_step


@pytest.fixture(scope="module")
def sav() -> Plant:
    return Plant("sav")


@pytest.fixture(scope="module")
def ideal() -> Plant:
    return Plant("ideal")


# ------------------------------------------------------------------------------ model pins
def test_model_sizes_and_names(sav):
    m = sav.model
    # free joint (7/6) + 2 steering hinges + 4 wheel spins; 2 + 2 steering, 2 drive actuators
    assert (m.nq, m.nv, m.nu) == (13, 12, 6)
    for kind, names in [
        (mujoco.mjtObj.mjOBJ_BODY, ["chassis", "wheel_fl", "wheel_fr", "wheel_rl", "wheel_rr"]),
        (mujoco.mjtObj.mjOBJ_JOINT, ["root", "steer_fl", "steer_fr", "spin_fl", "spin_fr",
                                     "spin_rl", "spin_rr"]),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, ["steer_fl", "steer_fr", "steer_rate_fl",
                                        "steer_rate_fr", "drive_rl", "drive_rr"]),
        (mujoco.mjtObj.mjOBJ_SITE, ["cog", "rear_axle", "imu"]),
    ]:
        for n in names:
            assert mujoco.mj_name2id(m, kind, n) >= 0, n
    assert sav.substeps * sav.dt == pytest.approx(0.1)
    assert sav.substeps == round(0.1 / sav.dt)


def test_mass_properties_match_vehicle_md(sav):
    """Total mass, CoG position and yaw inertia of the compiled model equal VEHICLE.md's."""
    m = sav.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)  # qpos0: chassis level, wheels straight
    chassis = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "chassis")
    assert m.body_subtreemass[chassis] == pytest.approx(SAV.mass_kg, rel=1e-6)
    com = d.subtree_com[chassis] - d.xpos[chassis]
    assert np.abs(com[:2]).max() < 1e-6  # the chassis frame sits at the CoG
    iz = 0.0
    for b in range(1, m.nbody):
        r = d.xipos[b] - d.subtree_com[chassis]
        rot = d.ximat[b].reshape(3, 3)
        i_world = rot @ np.diag(m.body_inertia[b]) @ rot.T
        iz += i_world[2, 2] + m.body_mass[b] * (r[0] ** 2 + r[1] ** 2)
    assert iz == pytest.approx(SAV.yaw_inertia_kgm2, rel=1e-4)


def test_geometry_and_limits_match_the_controllers(sav):
    """What the controllers use (mpc.vehicle) equals the MJCF: wheelbase, track, limits."""
    m = sav.model

    def body_x(name):
        return m.body_pos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)]

    assert body_x("wheel_fl")[0] - body_x("wheel_rl")[0] == pytest.approx(SAV.wheelbase_m)
    assert body_x("wheel_fl")[1] - body_x("wheel_fr")[1] == pytest.approx(SAV.track_m)
    assert body_x("wheel_fl")[0] == pytest.approx(SAV.l_f_m)
    assert sav.wheelbase_m == SAV.wheelbase_m
    assert sav.wheel_radius_m == SAV.wheel_radius_m
    tyre = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "tyre_fl")
    assert m.geom_size[tyre][0] == pytest.approx(SAV.wheel_radius_m)
    assert sav.delta_max_rad == SAV_LIMITS.delta_max_rad
    assert sav.w_delta_max_radps == SAV_LIMITS.w_delta_max_radps
    assert sav.a_max_mps2 == SAV_LIMITS.a_max_mps2
    assert tuple(sav.tyres.c_front) == SAV.c_front and tuple(sav.tyres.c_rear) == SAV.c_rear
    # The steering joints reach the inner Ackermann angle at full lock.
    steer = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "steer_fl")
    inner = ackermann(SAV_LIMITS.delta_max_rad, SAV.wheelbase_m, SAV.track_m)[0]
    assert m.jnt_range[steer][1] > inner


def test_the_compensations_actuator_model_matches_the_mjcf(sav):
    """mpc.vehicle.SAV_ACTUATORS (what the compensation knows) against the plant's MJCF: the
    delays exactly; the servo's lag within 1 ms of its second-order response's slow pole
    (the record rounds 64.7 ms to 65 ms); the drive's lag, fitted on this plant, within the
    fit's 0.01 s grid of a step response measured here."""
    import math

    from mpc.vehicle import SAV_ACTUATORS as act

    m = sav.model

    def num(name):
        return float(m.numeric(name).data[0])

    assert act.steer_delay_s == num("servo_delay_s")
    assert act.drive_delay_s == num("drive_delay_s")
    wn, zeta = num("servo_wn_radps"), num("servo_zeta")
    assert (act.servo_wn_radps, act.servo_zeta) == (wn, zeta)
    assert act.servo_tau_s == pytest.approx(1.0 / (wn * (zeta - math.sqrt(zeta**2 - 1))),
                                            abs=1e-3)
    # The drive: 1 m/s^2 over one period from 1 m/s, sampled every physics step. The 63 %
    # point of the speed's rise against that of the record's model (the delay, then a
    # first-order lag of the set point's ramp): within 20 ms, since the ESC is a PI loop and
    # not a first-order lag (measured: 9 ms later than the model), while 40 ms more or less
    # lag moves the model's point by about 40 ms.
    sav.reset(0.0, 0.0, 0.0, 1.0, 0.0)
    t0 = sav.data.time
    t, v = [], []
    for k in range(20):
        sav.apply(1.0 if k == 0 else 0.0, 0.0)
        for _ in range(sav.substeps):
            sav._substep()
            t.append(sav.data.time - t0)
            v.append(sav.state().v_mps)
    measured = np.array(t)[np.argmax(np.array(v) >= 1.0 + 0.63 * 0.1)]
    dt = 1e-4
    tt = np.arange(0.0, 2.0, dt)
    u = np.clip((tt - act.drive_delay_s) / 0.1, 0.0, 1.0) * 0.1
    y = np.zeros_like(tt)
    for i in range(1, len(tt)):
        y[i] = y[i - 1] + dt * (u[i - 1] - y[i - 1]) / act.drive_tau_s
    assert measured == pytest.approx(tt[np.argmax(y >= 0.063)], abs=0.02)


def test_mjcf_parameters_match_derived_joint_values(sav):
    """Armature and damping of the rear wheels are gear^2 times the motor's J and b."""
    m = sav.model
    g = m.numeric("gear_ratio").data[0]
    dof = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "spin_rl")]
    assert m.dof_armature[dof] == pytest.approx(g * g * m.numeric("motor_J_kgm2").data[0], rel=1e-3)
    assert m.dof_damping[dof] == pytest.approx(g * g * m.numeric("motor_b_nms").data[0], rel=1e-3)


def test_unknown_preset_is_refused():
    with pytest.raises(PlantError, match="ideal"):
        Plant("nope")


# ------------------------------------------------------------------------------ behaviour
@pytest.mark.parametrize("preset", ["sav", "ideal"])
def test_straight_line_keeps_heading(preset):
    """Zero steering on a straight: heading within 1e-3 rad over 10 s (issue 3)."""
    p = Plant(preset)
    tr = run_openloop(p, np.zeros((100, 2)), v0=1.0)
    assert np.abs(tr.psi).max() < 1e-3
    assert np.abs(tr.y).max() < 1e-3


@pytest.mark.parametrize("preset", ["sav", "ideal"])
def test_two_runs_are_bit_identical(preset):
    cmds = np.column_stack([0.3 * np.sin(np.arange(40) * 0.2), 0.5 * np.cos(np.arange(40) * 0.3)])
    a = run_openloop(Plant(preset, seed=3), cmds, v0=0.8)
    b = run_openloop(Plant(preset, seed=3), cmds, v0=0.8)
    for f in ("x", "y", "psi", "v", "delta", "r", "v_y"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


def test_ideal_matches_the_kinematic_model(ideal):
    """`ideal` at 0.5 m/s with small steering (|delta| <= 0.21 rad) follows eq. 2 integrated by
    scipy: position error under 2 % of the distance over 10 s (measured: 0.45 %)."""
    dt = ideal.control_period_s
    tt = np.arange(100) * dt
    cmds = np.column_stack([np.zeros(100), 0.12 * np.cos(0.6 * tt)])
    tr = run_openloop(ideal, cmds, v0=0.5)
    ref = kinematic_model(tr.t, cmds, np.array([0, 0, 0, 0.5, 0]), SAV.wheelbase_m, dt)
    dist = np.sum(np.hypot(np.diff(tr.x), np.diff(tr.y)))
    err = np.hypot(tr.x - ref[:, 0], tr.y - ref[:, 1])
    assert dist == pytest.approx(5.0, rel=0.01)
    assert err.max() < 0.02 * dist


@pytest.mark.parametrize("speed", [0.75, 1.0, 1.5])
def test_sav_matches_the_identified_dynamic_bicycle(speed):
    """`sav` against VEHICLE.md's dynamic bicycle (testbed.plant.validation, which shares no
    code with the plant), fed the plant's measured steering, speed and rear wheel spins: yaw
    rate and lateral velocity within 10 % from the end of the servo delay (the issue's figure; the
    model's inputs are sampled at 10 Hz, which costs about 6 % during the rise) and within 2 %
    once settled (measured 0.4 % at most)."""
    sr = steering_step(speed)
    tr = sr.trace
    after = tr.t >= 0.2
    settled = tr.t >= sr.settle_from_s
    for got, want in ((tr.r, sr.r_model), (tr.v_y, sr.v_y_model)):
        scale = np.abs(want[settled]).max()
        assert scale > 0
        assert np.abs(got[after] - want[after]).max() <= 0.10 * scale
        assert np.abs(got[settled] - want[settled]).max() <= 0.02 * scale
    # The identified car understeers: well below the kinematic yaw rate v tan(delta) / L.
    kin = speed * math.tan(tr.delta[-1]) / SAV.wheelbase_m
    assert tr.r[-1] < 0.8 * kin


def test_reset_in_a_steady_turn(sav, ideal):
    """A reset with a yaw rate starts the chassis turning at it, the rear axle still moving
    along the heading at v (to 1e-6: the rest attitude's pitch of the chassis is not exactly
    zero, which tilts the velocities by less than that; the state is read before any step). The
    steering that holds a curvature is the identified one on `sav`, the kinematic one on
    `ideal`."""
    st = sav.reset(0.0, 0.0, 0.3, 1.0, 0.2, yaw_rate=0.8)
    assert st.yaw_rate_radps == pytest.approx(0.8, abs=1e-6)
    assert st.v_mps == pytest.approx(1.0, abs=1e-6)
    # v_y of the CoG, l_r ahead of the rear axle, is l_r r when the rear axle does not slip.
    assert st.v_y_mps == pytest.approx(SAV.l_r_m * 0.8, abs=1e-6)
    assert sav.steady_steering_rad(1.0, 1.0) == pytest.approx(
        float(SAV.steady_state_steering(1.0, 1.0)))
    assert ideal.steady_steering_rad(1.0, 1.0) == pytest.approx(math.atan(SAV.wheelbase_m))
    assert sav.steady_steering_rad(10.0, 1.0) == SAV_LIMITS.delta_max_rad  # clipped


@pytest.mark.parametrize("change", [{"mass": 1.3}, {"tyre_stiffness": 0.6},
                                    {"tyre_stiffness": 1.4}])
def test_a_perturbed_car_starts_a_curve_in_its_own_steady_turn(change):
    """A heavier car or other tyres start a curve with their own steady steering: the
    identified understeer K_us scaled as m / C (the chassis mass scaled, the wheels not, so a
    mass x1.3 is x1.275 on the whole car). Held there for 3 s at 1 m/s on a 1 m turn, that
    steering holds the curvature as well as the nominal car's holds it on the nominal car, to
    1 % (the linear K_us leaves the differential's moment out: measured 4.8 % of the curvature
    off on the nominal car, 2.6 to 4.5 % on these), where the nominal car's steering held on
    the perturbed car misses it by 6.5 to 19 % (2.4 points more than its own at least)."""
    from testbed.perturb import Perturbation

    def yaw_rate_error(plant, delta):
        st = plant.reset(0.0, 0.0, 0.0, 1.0, delta, yaw_rate=1.0)
        for _ in range(30):
            st = plant.step(0.0, 0.0)
        return abs(st.yaw_rate_radps / st.v_mps - 1.0)  # curvature driven against 1 1/m

    nominal = Plant("sav")
    base = yaw_rate_error(nominal, nominal.steady_steering_rad(1.0, 1.0))
    car = Plant("sav", perturbation=Perturbation(**change))
    own = yaw_rate_error(car, car.steady_steering_rad(1.0, 1.0))
    borrowed = yaw_rate_error(car, nominal.steady_steering_rad(1.0, 1.0))
    assert own <= base + 0.01
    assert borrowed > own + 0.02


def test_plant_starts_from_rest_and_stops(sav):
    """The low-speed tyre blend: from rest, accelerate, brake to a stop, stay stopped."""
    cmds = np.zeros((80, 2))
    cmds[:30, 0] = 0.5
    cmds[40:, 0] = -1.0
    cmds[:30, 1] = 0.2 * np.sin(np.arange(30) * 0.3)
    tr = run_openloop(sav, cmds, v0=0.0)
    assert tr.v.max() > 1.0
    # At rest the blended tyres are viscous (a few N s/m per wheel), so a stopped car may creep
    # by millimetres per second, no more: measured 0.1 mm/s at the end, -0.65 mm/s at worst.
    assert abs(tr.v[-1]) < 5e-3
    assert tr.v.min() > -5e-3  # no reverse


# ------------------------------------------------------------------------------ low level
SERVO = ServoParams(wn_radps=49.06, zeta=1.744, delay_s=0.184, delta_max_rad=0.7, w_max_radps=3.0)


def _servo_response(
    steps: int, w: float, w_steps: int, params: ServoParams = SERVO
) -> np.ndarray:
    """The servo's angle over ``steps`` physics steps, stepped by the plain Python oracle
    (tests/oracles/plant.py), which test_the_compiled_kernels_are_their_oracle holds the
    plant's compiled low level to."""
    from tests.oracles.plant import servo_step

    s = SteeringServo(params, 0.002)
    return np.array([servo_step(s, w if k < w_steps else 0.0) for k in range(steps)])


def test_servo_delay_and_second_order_rise():
    """A 0.05 rad set-point step: nothing before 0.184 s, then the overdamped second-order
    response (poles -15.5 and -155.7 rad/s), exact to 1e-9 (zero-order-hold discretisation).
    The rate limit is lifted here so that the set point can jump (it has its own test)."""
    dt = 0.002
    fast = ServoParams(SERVO.wn_radps, SERVO.zeta, SERVO.delay_s, SERVO.delta_max_rad, 1e3)
    d = _servo_response(500, 0.05 / dt, 1, fast)  # set point jumps to 0.05 rad in one step
    n_delay = round(0.184 / dt)
    assert np.all(d[:n_delay] == 0.0)
    wn, z = SERVO.wn_radps, SERVO.zeta
    p1, p2 = -wn * (z - math.sqrt(z * z - 1)), -wn * (z + math.sqrt(z * z - 1))
    # Sample n_delay + j holds the response one step after the delayed set point arrives.
    t = (np.arange(n_delay, 500) - n_delay + 1) * dt
    expect = 0.05 * (1 + (p2 * np.exp(p1 * t) - p1 * np.exp(p2 * t)) / (p1 - p2))
    np.testing.assert_allclose(d[n_delay:], expect, atol=1e-9)


def test_servo_rate_and_angle_limits():
    dt = 0.002
    d = _servo_response(1000, 100.0, 1000)  # commands far beyond both limits
    assert np.abs(np.diff(d)).max() <= SERVO.w_max_radps * dt + 1e-12
    assert np.abs(d).max() <= SERVO.delta_max_rad + 1e-12
    assert d[-1] == pytest.approx(SERVO.delta_max_rad)


def test_plant_wheels_follow_the_servo(sav):
    """The front wheel joints track the servo's Ackermann angles (stiff position loops)."""
    sav.reset(v=1.0)
    errs = []
    for k in range(30):
        st = sav.step(0.0, 1.5 if k < 3 else -1.0 if k < 6 else 0.0)
        errs.append(abs(st.delta_rad - sav.servo.delta))
    # With the rate feed-forward the joints lag the servo by one physics step: at most the rate
    # limit times the step (3 rad/s x 2 ms = 6 mrad; before it, a damped loop lagged 6 ms).
    assert max(errs) <= SAV_LIMITS.w_delta_max_radps * sav.dt


def test_ackermann_round_trip():
    for delta in (-0.7, -0.2, 0.0, 0.05, 0.6):
        dl, dr = ackermann(delta, SAV.wheelbase_m, SAV.track_m)
        assert bicycle_angle(dl, dr) == pytest.approx(delta, abs=1e-12)
        if delta > 0:
            assert dl > delta > dr  # the inner (left) wheel turns more


def test_drive_tracks_the_commanded_acceleration(sav):
    """0.5 m/s^2 from 0.6 m/s for 2 s: after the 0.134 s delay and the speed loop's lag the
    car accelerates at the command (within 10 %); a command above the 1 m/s^2 limit is cut."""
    n = 20
    tr = run_openloop(sav, np.column_stack([np.full(n, 0.5), np.zeros(n)]), v0=0.6)
    acc = np.diff(tr.v) / np.diff(tr.t)
    assert np.median(acc[5:]) == pytest.approx(0.5, rel=0.1)
    tr = run_openloop(sav, np.column_stack([np.full(n, 5.0), np.zeros(n)]), v0=0.6)
    acc = np.diff(tr.v) / np.diff(tr.t)
    assert np.median(acc[5:]) == pytest.approx(1.0, rel=0.1)


def test_drive_has_torque_and_speed_limits_and_no_reverse(sav):
    """The drive's limits, stepped by the oracle (as _servo_response is)."""
    from tests.oracles.plant import drive_step

    esc = sav.drive
    assert 2.0 < esc.p.top_speed_mps < 3.0  # the motor cannot exceed its no-load speed
    esc2 = DriveESC(esc.p, sav.dt, delay=False)
    esc2.reset(0.0)
    tl, tr = drive_step(esc2, -1.0, 0.0, 0.0, 0.0)  # braking command at standstill
    assert tl >= 0.0 and tr >= 0.0
    tl, _ = drive_step(esc2, 1.0, -50.0, 0.0, 0.0)  # even spinning backwards: no negative torque
    assert tl >= 0.0
    esc2.reset(2.0)
    tl, _ = drive_step(esc2, 1.0, 0.0, 0.0, 0.0)
    assert tl <= esc.p.stall_torque_nm + 1e-12


def test_the_drive_at_its_limit_costs_the_differential_s_yaw(sav):
    """The outer rear motor of a turn reaches the supply voltage first (it turns 1 + t_r
    kappa_delta faster). Accelerating at 0.4 m/s^2 from a steady 0.9 1/m turn at 1.7 m/s, it
    is there within 0.3 s (DriveESC.limited_s counts it); its torque then falls short, and the
    car yaws less than the single-track model of the compensation says (the differential's
    yaw moment lost): its one-period error grows past 0.05 rad/s, against less than 0.01 from
    1.0 m/s, where the motor keeps its loop (measured: 0.2 and 0.004 rad/s after 1.5 s)."""
    from mpc.compensation import single_track as st
    from mpc.vehicle import SAV

    P = st.pack(SAV)

    def accelerate(v0):
        s = sav.reset_turn(0.0, 0.0, 0.0, sav.steady_turn(0.9, v0))
        assert sav.drive.limited_s == 0.0
        worst = 0.0
        for _ in range(15):
            prev, s = s, sav.step(0.4, 0.0)
            path = np.linspace(prev.delta_rad, s.delta_rad, 9)
            _, r = st.one_period(prev.v_y_mps, prev.yaw_rate_radps, prev.v_mps, s.v_mps, path,
                                 0.1, 4, 1.0, 1.0, P)
            worst = max(worst, r - s.yaw_rate_radps)
        return sav.drive.limited_s, worst

    limited, yaw_short = accelerate(1.7)
    assert limited > 1.0 and yaw_short > 0.05
    limited, yaw_short = accelerate(1.0)
    assert limited == 0.0 and yaw_short < 0.01


def test_divergence_is_reported(sav):
    sav.reset(v=1.0)
    sav.data.qvel[0] = np.nan
    with pytest.raises(PlantDiverged):
        sav.step(0.0, 0.0)
    sav.reset(v=1.0)  # and the plant is usable again after a reset
    assert math.isfinite(sav.step(0.0, 0.0).x_m)


@pytest.mark.parametrize("preset", ["sav", "ideal"])
def test_the_compiled_kernels_are_their_oracle(preset):
    """testbed.plant.tyres_compiled and lowlevel_compiled against their plain Python oracle
    (tests/oracles/plant.py, a plant stepped by it): the tyre forces on one MuJoCo state to
    round-off (1e-12 relative), and 20 s of open loop (10,000 physics steps, from rest, through
    a low-friction patch, perturbed tyres and an extra delay, the steering into its limits) to
    1e-9 m and rad: measured 1e-14, the two orders of floating-point operations."""
    from testbed.perturb import Perturbation
    from tests.oracles import plant as oracle

    pert = Perturbation(tyre_stiffness=0.8, friction=0.9, delay_s=0.03)
    plants = [cls(preset, perturbation=pert) for cls in (Plant, oracle.OraclePlant)]
    for p in plants:
        p.set_patch(3.0, 0.0, 1.0, 0.0, 1.0, 0.5)
        p.reset(v=0.0)
    traj = [[], []]
    for k in range(200):
        a = 0.8 if k < 30 else (-0.6 if 120 <= k < 150 else 0.1 * math.sin(0.2 * k))
        w = 2.5 * math.cos(0.5 * k * 0.1)  # up to the rate limit and the angle's
        for i, p in enumerate(plants):
            s = p.step(a, w)
            traj[i].append([s.x_m, s.y_m, s.psi_rad, s.v_mps, s.delta_rad])
        if k == 60 and preset == "sav":  # the forces on one state, its kinematics current
            from testbed.plant.tyres_compiled import apply_tyres

            p0 = plants[0]
            m, d = p0.model, p0.data
            mujoco.mj_forward(m, d)
            apply_tyres(d.qvel, d.xpos, d.xmat, d.xipos, d.sensordata[p0._touch], p0._chassis,
                        p0._k_bodies, p0._k_spins, p0._k_poly, p0._k_lims, p0._k_patch,
                        d.xfrc_applied)
            compiled = d.xfrc_applied[p0._wheel_body].copy()
            oracle.apply_tyres(p0)
            ref = p0.data.xfrc_applied[p0._wheel_body]
            assert np.abs(ref).max() > 0.01
            np.testing.assert_allclose(compiled, ref, rtol=1e-12, atol=1e-15)
    a, b = np.array(traj[0]), np.array(traj[1])
    assert np.abs(a - b).max() < 1e-9
    # The drive's time at its supply voltage, counted alike (to a physics step, 2 ms).
    assert plants[0].drive.limited_s == pytest.approx(plants[1].drive.limited_s, abs=0.0021)
    assert plants[0].drive.limited_s > 0.1  # the 3 s of 0.8 m/s^2 from rest reach it
    assert a[:, 3].max() > 1.0 and a[0, 3] < 0.1  # it started from rest and drove
    assert np.abs(a[:, 4]).max() > 0.69  # and the steering reached its 0.7 rad limit


@pytest.mark.parametrize("preset", ["sav", "ideal"])
def test_the_compiled_period_loop_is_the_step_by_step_one(preset):
    """testbed.plant.period_compiled (a period's physics steps in one compiled loop, MuJoCo's
    half-steps through its C library) against Plant._substep one step at a time, the same
    kernels in the same order: bit-identical over 40 s (20,000 physics steps) of commands that
    change every period, two thirds of them taking effect 30 ms into it (latency), through a
    low-friction patch."""
    plants = [Plant(preset), Plant(preset)]
    assert plants[0].period_loop == "compiled"  # the library ships with mujoco's wheels
    plants[1]._steps = None  # the reference: one physics step at a time from Python
    for p in plants:
        p.set_patch(5.0, 0.0, 1.0, 0.0, 1.0, 0.5)
        p.reset(v=1.0)
    for k in range(400):
        a, w = 0.2 * math.sin(0.3 * k), 0.6 * math.cos(0.08 * k)
        states = [p.step(a, w, delay_s=0.03 if k % 3 else 0.0) for p in plants]
        assert states[0] == states[1], k
    for field in ("qpos", "qvel", "ctrl", "xfrc_applied"):
        np.testing.assert_array_equal(getattr(plants[0].data, field),
                                      getattr(plants[1].data, field))


@pytest.mark.parametrize("dt", [1e-4, 2e-3, 0.01, 0.1])
def test_the_servos_matrix_exponential_is_scipys(dt):
    """testbed.plant.lowlevel.expm_small (so that the plant does not import scipy.linalg)
    against scipy.linalg.expm on the servo's zero-order-hold matrix, for the identified servo
    and two others, from the physics step to a control period: 1e-13 relative (measured
    4e-15 at 2 ms, 6e-14 at 0.1 s, where the squarings add up)."""
    from scipy.linalg import expm

    from testbed.plant.lowlevel import expm_small

    for wn, zeta in ((49.06, 1.744), (30.0, 0.7), (80.0, 2.5)):
        a = np.array([[0.0, 1.0], [-wn**2, -2.0 * zeta * wn]])
        b = np.array([[0.0], [wn**2]])
        m = np.zeros((3, 3))
        m[:2, :2], m[:2, 2:] = a * dt, b * dt
        ref = expm(m)
        np.testing.assert_allclose(expm_small(m), ref, rtol=0, atol=1e-13 * np.abs(ref).max())
    assert np.array_equal(expm_small(np.zeros((2, 2))), np.eye(2))
