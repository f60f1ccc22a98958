<!--
  A 250 mm racing-class X-frame quadrotor: a second airframe so that nothing in quadmj is tuned to
  the OS4. Different mass, size, layout (X instead of +), motor lag, limits and drag.

    mass 0.80 kg, motor-to-motor diagonal 250 mm (arm 0.125 m at 45 deg), 5 inch (0.0635 m radius) props,
    Ixx = 2.9e-3, Iyy = 3.3e-3, Izz = 5.5e-3 kg m^2 (battery slung along x),
    T_max = 6.0 N per rotor (thrust-to-weight 3.1), motor lag tau = 0.02 s,
    yaw moment per newton of thrust 0.016 m, rotor drag 0.07 N/(m/s) per rotor.
  Rotor order (Betaflight-like): 1 rear-right, 2 front-right, 3 rear-left, 4 front-left;
  1 and 4 spin clockwise seen from above (+kappa T), 2 and 3 counter-clockwise (-kappa T).
  The centre of mass sits 1 cm below the rotor plane.
-->
<mujoco model="x250">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.002" integrator="Euler" density="1.225" viscosity="1.8e-5"/>

  <custom>
    <numeric name="quadmj_rotor_drag" data="0.07"/>
    <numeric name="quadmj_rotor_radius" data="0.0635"/>
  </custom>

  <default>
    <default class="x250">
      <geom contype="0" conaffinity="0" density="0"/>
      <site size="0.008" group="5"/>
      <general dyntype="filterexact" dynprm="0.02" ctrlrange="0 6.0"/>
    </default>
  </default>

  <worldbody>
    <body name="x250" pos="0 0 1" childclass="x250">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="0.80" diaginertia="2.9e-3 3.3e-3 5.5e-3"/>
      <geom name="body" type="box" size="0.07 0.03 0.02" rgba="0.1 0.1 0.1 1"/>
      <geom name="battery" type="box" pos="0 0 0.035" size="0.05 0.018 0.015" rgba="0.9 0.7 0.1 1"/>
      <geom name="camera" type="ellipsoid" pos="0.07 0 0.01" size="0.015 0.012 0.012" rgba="0.8 0.1 0.1 1"/>
      <geom name="arm_fr_rl" type="box" size="0.0884 0.008 0.004" pos="0 0 0.01" euler="0 0 -0.7854"
            rgba="0.25 0.25 0.25 1"/>
      <geom name="arm_fl_rr" type="box" size="0.0884 0.008 0.004" pos="0 0 0.01" euler="0 0 0.7854"
            rgba="0.25 0.25 0.25 1"/>
      <geom name="prop1" type="cylinder" pos="-0.0884 -0.0884 0.02" size="0.0635 0.002" rgba="0.2 0.8 0.3 0.4"/>
      <geom name="prop2" type="cylinder" pos="0.0884 -0.0884 0.02" size="0.0635 0.002" rgba="0.9 0.2 0.2 0.4"/>
      <geom name="prop3" type="cylinder" pos="-0.0884 0.0884 0.02" size="0.0635 0.002" rgba="0.2 0.8 0.3 0.4"/>
      <geom name="prop4" type="cylinder" pos="0.0884 0.0884 0.02" size="0.0635 0.002" rgba="0.9 0.2 0.2 0.4"/>
      <site name="imu" pos="0 0 0"/>
      <site name="m1" pos="-0.0884 -0.0884 0.01"/>
      <site name="m2" pos="0.0884 -0.0884 0.01"/>
      <site name="m3" pos="-0.0884 0.0884 0.01"/>
      <site name="m4" pos="0.0884 0.0884 0.01"/>
    </body>
  </worldbody>

  <actuator>
    <general class="x250" name="m1" site="m1" gear="0 0 1 0 0 0.016"/>
    <general class="x250" name="m2" site="m2" gear="0 0 1 0 0 -0.016"/>
    <general class="x250" name="m3" site="m3" gear="0 0 1 0 0 -0.016"/>
    <general class="x250" name="m4" site="m4" gear="0 0 1 0 0 0.016"/>
  </actuator>

  <sensor>
    <gyro name="imu_gyro" site="imu"/>
    <accelerometer name="imu_accel" site="imu"/>
    <framepos name="mocap_pos" objtype="site" objname="imu"/>
    <framequat name="mocap_quat" objtype="site" objname="imu"/>
  </sensor>
</mujoco>
