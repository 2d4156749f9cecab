<!--
  The GIPSA-lab scaled autonomous vehicle (SAV, 1:15) as a MuJoCo plant.

  Figures from shared/VEHICLE.md (identified on the real car, public SAV simulator of CHRONOS-MPC);
  "assumed" marks what it does not give. SI units, angles in radians.

  Mass distribution: total mass 1.1934 kg and yaw inertia 0.005718 kg m^2 about the CoG, with the
  CoG 0.0691 m behind the front axle and 0.1049 m ahead of the rear axle, 0.03 m above the ground
  (assumed). Four wheels of 0.025 kg (assumed) carry part of it, so the chassis body holds the rest
  with its centre of mass offset (+1.64 mm in x, -0.17 mm in z) and its own yaw inertia reduced so
  that the totals are exact (tests/test_plant.py checks them from the compiled model).

  Wheels are ellipsoids (rx = rz = R, ry = half width): ellipsoid-plane contact rolls without the
  jitter of cylinder contacts. The front wheels have a steering hinge (z) and a spin hinge (y);
  the rear wheels a spin hinge driven by one motor each. In the `sav` preset the wheel contacts
  are made frictionless (condim 1) at load time and the identified tyre forces are applied by
  testbed/plant/tyres.py; in `ideal` MuJoCo's contact friction (condim 3) drives the car.

  Timestep 2 ms: the contact time constant (solref 0.02 s) is ten timesteps (MuJoCo asks for at
  least two); the fastest vehicle mode (front wheel spin slip, with the armature below) has a
  time constant above 15 ms; the servo is integrated exactly per step. The 0.1 s control
  period is 50 steps.
-->
<mujoco model="gipsa_sav">
  <compiler angle="radian" autolimits="true" inertiafromgeom="auto"/>
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81">
    <flag warmstart="enable"/>
  </option>

  <custom>
    <!-- Parameters of the plant outside MuJoCo's own physics, read by testbed/plant/car.py. -->
    <numeric name="wheelbase_m" data="0.174"/>
    <numeric name="track_m" data="0.087"/>
    <numeric name="wheel_radius_m" data="0.03182"/>
    <numeric name="mu" data="1.0"/>
    <!-- Axle cornering stiffness C(v) = c2 v^2 + c1 v + c0 (N/rad), longitudinal slip
         stiffness per rear wheel (N); identified for 0.5 <= v <= 2 m/s. -->
    <numeric name="c_front" data="-0.49419 6.31218 -1.99372"/>
    <numeric name="c_rear" data="2.73754 9.21180 -3.19282"/>
    <numeric name="c_slip" data="0.011206 4.21318 -0.72273"/>
    <numeric name="v_identified_mps" data="0.5 2.0"/>
    <!-- Below this speed the slip denominators use it instead of v_x (low-speed blend). -->
    <numeric name="v_blend_mps" data="0.3"/>
    <!-- Steering servo: second order, input delay, limits (rate assumed). -->
    <numeric name="servo_wn_radps" data="49.06"/>
    <numeric name="servo_zeta" data="1.744"/>
    <numeric name="servo_delay_s" data="0.184"/>
    <numeric name="delta_max_rad" data="0.7"/>
    <numeric name="w_delta_max_radps" data="3.0"/>
    <!-- Rear drive: DC motors (identified), gear ratio and supply voltage (assumed: a 2S LiPo,
         and the ratio that puts the no-load top speed, with the identified viscous friction,
         at about 2.5 m/s), ESC speed loop gains (assumed), input delay (identified, 0.134 s). -->
    <numeric name="motor_R_ohm" data="2.94"/>
    <numeric name="motor_K_vs" data="3.77e-3"/>
    <numeric name="motor_J_kgm2" data="3.42e-7"/>
    <numeric name="motor_b_nms" data="5.37e-6"/>
    <numeric name="gear_ratio" data="12"/>
    <numeric name="supply_V" data="7.4"/>
    <numeric name="esc_kp_vs" data="1.0"/>
    <numeric name="esc_ki_v" data="10.0"/>
    <numeric name="drive_delay_s" data="0.134"/>
    <numeric name="a_max_mps2" data="1.0"/>
    <numeric name="v_max_mps" data="2.0"/>
    <numeric name="control_period_s" data="0.1"/>
  </custom>

  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>

  <default>
    <default class="wheel">
      <geom type="ellipsoid" size="0.03182 0.012 0.03182" rgba="0.1 0.1 0.1 1" condim="3"
            friction="1.0 0.005 0.0001" solref="0.02 1" contype="1" conaffinity="1"/>
    </default>
    <default class="spin">
      <!-- Reflected motor rotor inertia on the rear wheels is set below per joint. -->
      <joint type="hinge" axis="0 1 0" damping="0" armature="5e-5"/>
    </default>
    <default class="steer">
      <joint type="hinge" axis="0 0 1" range="-0.85 0.85" damping="0.001" armature="1e-4"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.82 0.82" rgb2="0.74 0.74 0.74"
             width="512" height="512"/>
    <material name="floor" texture="grid" texrepeat="40 40" reflectance="0.05"/>
    <material name="body" rgba="0.15 0.35 0.75 1"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 6" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="50 50 0.1" material="floor" condim="3"
          friction="1.0 0.005 0.0001" contype="1" conaffinity="1"/>
    <site name="origin_marker" pos="0 0 0.001" size="0.01" rgba="1 0 0 1" type="sphere"/>

    <body name="chassis" pos="0 0 0.03">
      <freejoint name="root"/>
      <inertial pos="0.0016371 0 -0.0001665" mass="1.0934"
                diaginertia="0.0012 0.0050 0.0047068"/>
      <!-- Visual and crash geometry; its bottom is 3.5 cm above the ground. -->
      <geom name="chassis_box" type="box" size="0.125 0.045 0.012" pos="-0.018 0 0.017"
            material="body" contype="1" conaffinity="1" mass="0"/>
      <site name="cog" pos="0 0 0" size="0.005"/>
      <site name="rear_axle" pos="-0.1049 0 0" size="0.005"/>
      <site name="imu" pos="0 0 0" size="0.005"/>

      <body name="wheel_fl" pos="0.0691 0.0435 0.00182">
        <inertial pos="0 0 0" mass="0.025" diaginertia="7.5282e-6 1.26564e-5 7.5282e-6"/>
        <joint name="steer_fl" class="steer"/>
        <joint name="spin_fl" class="spin"/>
        <geom name="tyre_fl" class="wheel"/>
        <site name="touch_fl" type="ellipsoid" size="0.034 0.014 0.034"/>
      </body>
      <body name="wheel_fr" pos="0.0691 -0.0435 0.00182">
        <inertial pos="0 0 0" mass="0.025" diaginertia="7.5282e-6 1.26564e-5 7.5282e-6"/>
        <joint name="steer_fr" class="steer"/>
        <joint name="spin_fr" class="spin"/>
        <geom name="tyre_fr" class="wheel"/>
        <site name="touch_fr" type="ellipsoid" size="0.034 0.014 0.034"/>
      </body>
      <body name="wheel_rl" pos="-0.1049 0.0435 0.00182">
        <inertial pos="0 0 0" mass="0.025" diaginertia="7.5282e-6 1.26564e-5 7.5282e-6"/>
        <!-- armature = gear_ratio^2 * motor_J (12^2 * 3.42e-7), damping = gear^2 * motor_b -->
        <joint name="spin_rl" class="spin" armature="4.925e-5" damping="7.733e-4"/>
        <geom name="tyre_rl" class="wheel"/>
        <site name="touch_rl" type="ellipsoid" size="0.034 0.014 0.034"/>
      </body>
      <body name="wheel_rr" pos="-0.1049 -0.0435 0.00182">
        <inertial pos="0 0 0" mass="0.025" diaginertia="7.5282e-6 1.26564e-5 7.5282e-6"/>
        <joint name="spin_rr" class="spin" armature="4.925e-5" damping="7.733e-4"/>
        <geom name="tyre_rr" class="wheel"/>
        <site name="touch_rr" type="ellipsoid" size="0.034 0.014 0.034"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- Steering: stiff position loops make each front wheel follow its Ackermann angle, and
         velocity loops fed with the angle's rate damp them without the ramp-following lag of a
         damped position loop (the servo's own dynamics and delay are in testbed/plant/lowlevel.py).
         implicitfast integrates the velocity gain implicitly. Natural frequency
         sqrt(kp / I) = 216 rad/s, damping ratio kv / (2 sqrt(kp I)) = 0.65. -->
    <position name="steer_fl" joint="steer_fl" kp="5.0" ctrlrange="-0.85 0.85"/>
    <position name="steer_fr" joint="steer_fr" kp="5.0" ctrlrange="-0.85 0.85"/>
    <velocity name="steer_rate_fl" joint="steer_fl" kv="0.03" ctrlrange="-20 20"/>
    <velocity name="steer_rate_fr" joint="steer_fr" kv="0.03" ctrlrange="-20 20"/>
    <!-- Rear wheel torques from the DC motor model (N m at the wheel). -->
    <motor name="drive_rl" joint="spin_rl" ctrlrange="-0.5 0.5"/>
    <motor name="drive_rr" joint="spin_rr" ctrlrange="-0.5 0.5"/>
  </actuator>

  <sensor>
    <framepos name="cog_pos" objtype="site" objname="cog"/>
    <framequat name="cog_quat" objtype="site" objname="cog"/>
    <framepos name="rear_axle_pos" objtype="site" objname="rear_axle"/>
    <velocimeter name="rear_axle_vel" site="rear_axle"/>
    <velocimeter name="cog_vel" site="cog"/>
    <gyro name="gyro" site="imu"/>
    <jointpos name="steer_fl" joint="steer_fl"/>
    <jointpos name="steer_fr" joint="steer_fr"/>
    <jointvel name="spin_fl" joint="spin_fl"/>
    <jointvel name="spin_fr" joint="spin_fr"/>
    <jointvel name="spin_rl" joint="spin_rl"/>
    <jointvel name="spin_rr" joint="spin_rr"/>
    <touch name="touch_fl" site="touch_fl"/>
    <touch name="touch_fr" site="touch_fr"/>
    <touch name="touch_rl" site="touch_rl"/>
    <touch name="touch_rr" site="touch_rr"/>
  </sensor>
</mujoco>
