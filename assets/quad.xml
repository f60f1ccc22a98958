<!--
  OS4 quadrotor of Bouabdallah et al. (the seed paper's reference [1]), "+" layout.

  Parameters (commonly cited OS4 values; see README "Airframe"):
    mass m = 0.65 kg, arm l = 0.23 m, Ixx = Iyy = 7.5e-3 kg m^2, Izz = 1.3e-2 kg m^2,
    rotor inertia Jr = 6e-5 kg m^2 (not modelled: MuJoCo rotors are massless; its gyroscopic
    term Jr*Omega vanishes at hover, where the seed linearizes),
    thrust factor b = 3.13e-5 N s^2, drag factor d = 7.5e-7 N m s^2  ->  yaw moment per newton
    of thrust d/b = 0.023962 m.
  Maximum rotor speed (chosen, stated): Omega_max = 335 rad/s -> T_max = b Omega_max^2 = 3.5126 N
    per rotor, 14.05 N in all (thrust-to-weight 2.2).
  Motor: first-order lag T' = (u - T)/tau, tau = 0.03 s (dyntype="filterexact": exact discrete lag); the rotor state is the
    thrust T_i = b Omega_i^2 [N] rather than Omega_i, so the actuator is linear.

  Rotors, body frame (x forward, y left, z up), matching the seed's equations (Fig. 2):
    U2 = b(O4^2 - O2^2) (roll), U3 = b(O3^2 - O1^2) (pitch), U4 = d(O2^2 + O4^2 - O1^2 - O3^2) (yaw)
    rotor 1 at +x, rotor 2 at -y, rotor 3 at -x, rotor 4 at +y.
    Rotors 1 and 3 spin counter-clockwise seen from above (reaction yaw moment -d/b T),
    rotors 2 and 4 clockwise (+d/b T): diagonal rotors spin the same way.
-->
<mujoco model="os4">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.002" integrator="Euler" density="1.225" viscosity="1.8e-5"/>

  <custom>
    <!-- H-force rotor drag [N per m/s of in-plane air speed, per rotor]: 0.4 1/s mass-normalized
         (order of the coefficients identified by Faessler, Franchi & Scaramuzza, RA-L 2018) * 0.65 kg / 4. -->
    <numeric name="quadmj_rotor_drag" data="0.065"/>
    <!-- Rotor radius [m] for momentum-theory power P = T^1.5 / sqrt(2 rho A). -->
    <numeric name="quadmj_rotor_radius" data="0.15"/>
    <!-- Thrust factor b [N s^2] (rotor speed Omega = sqrt(T / b), for reports only). -->
    <numeric name="quadmj_thrust_factor" data="3.13e-5"/>
  </custom>

  <default>
    <default class="os4">
      <geom contype="0" conaffinity="0" density="0"/>
      <site size="0.01" group="5"/>
      <general dyntype="filterexact" dynprm="0.03" ctrlrange="0 3.5126" gaintype="fixed" biastype="none"/>
    </default>
  </default>

  <worldbody>
    <body name="os4" pos="0 0 1" childclass="os4">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="0.65" diaginertia="7.5e-3 7.5e-3 1.3e-2"/>
      <geom name="hub" type="cylinder" size="0.06 0.025" rgba="0.2 0.2 0.22 1"/>
      <geom name="arm_x" type="box" size="0.23 0.012 0.008" rgba="0.75 0.75 0.78 1"/>
      <geom name="arm_y" type="box" size="0.012 0.23 0.008" rgba="0.75 0.75 0.78 1"/>
      <geom name="nose" type="box" pos="0.09 0 0.02" size="0.03 0.01 0.01" rgba="0.9 0.2 0.1 1"/>
      <geom name="prop1" type="cylinder" pos="0.23 0 0.03" size="0.15 0.002" rgba="0.9 0.3 0.2 0.35"/>
      <geom name="prop2" type="cylinder" pos="0 -0.23 0.03" size="0.15 0.002" rgba="0.2 0.4 0.9 0.35"/>
      <geom name="prop3" type="cylinder" pos="-0.23 0 0.03" size="0.15 0.002" rgba="0.9 0.3 0.2 0.35"/>
      <geom name="prop4" type="cylinder" pos="0 0.23 0.03" size="0.15 0.002" rgba="0.2 0.4 0.9 0.35"/>
      <geom name="leg1" type="capsule" fromto="0.08 0.08 0 0.1 0.1 -0.09" size="0.006" rgba="0.3 0.3 0.3 1"/>
      <geom name="leg2" type="capsule" fromto="-0.08 0.08 0 -0.1 0.1 -0.09" size="0.006" rgba="0.3 0.3 0.3 1"/>
      <geom name="leg3" type="capsule" fromto="-0.08 -0.08 0 -0.1 -0.1 -0.09" size="0.006" rgba="0.3 0.3 0.3 1"/>
      <geom name="leg4" type="capsule" fromto="0.08 -0.08 0 0.1 -0.1 -0.09" size="0.006" rgba="0.3 0.3 0.3 1"/>
      <site name="imu" pos="0 0 0"/>
      <site name="rotor1" pos="0.23 0 0.03"/>
      <site name="rotor2" pos="0 -0.23 0.03"/>
      <site name="rotor3" pos="-0.23 0 0.03"/>
      <site name="rotor4" pos="0 0.23 0.03"/>
    </body>
  </worldbody>

  <actuator>
    <general class="os4" name="rotor1" site="rotor1" gear="0 0 1 0 0 -0.023962"/>
    <general class="os4" name="rotor2" site="rotor2" gear="0 0 1 0 0 0.023962"/>
    <general class="os4" name="rotor3" site="rotor3" gear="0 0 1 0 0 -0.023962"/>
    <general class="os4" name="rotor4" site="rotor4" gear="0 0 1 0 0 0.023962"/>
  </actuator>

  <sensor>
    <gyro name="imu_gyro" site="imu"/>
    <accelerometer name="imu_accel" site="imu"/>
    <framepos name="mocap_pos" objtype="site" objname="imu"/>
    <framequat name="mocap_quat" objtype="site" objname="imu"/>
  </sensor>

  <keyframe>
    <!-- Trim: each rotor carries m g / 4 = 0.65 * 9.81 / 4 N; motor states already settled. -->
    <key name="hover" qpos="0 0 1 1 0 0 0" act="1.594125 1.594125 1.594125 1.594125"
         ctrl="1.594125 1.594125 1.594125 1.594125"/>
  </keyframe>
</mujoco>
