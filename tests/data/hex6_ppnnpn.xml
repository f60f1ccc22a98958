<!--
  A 1.2 kg flat hexacopter for the rotor-loss tests (tests/reliability/test_rotor_loss.py): six rotors of 5 N on
  a ring, spins P P N N P N (counter-clockwise +): after rotor 1, 2, 3 or 4 is lost the other five still hold
  hover with margin (Du, Quan and Cai on multirotor fault tolerance), rotors 5 and 6 not.
-->
<mujoco model="unusual">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002"/>
  <worldbody>
    <body name="v" pos="0 0 1">
      <freejoint/>
      <inertial pos="0 0 0" mass="1.2" diaginertia="0.02 0.02 0.035"/><site name="r1" pos="0.230000 0.000000 0"/><site name="r2" pos="0.115000 0.199186 0"/><site name="r3" pos="-0.115000 0.199186 0"/><site name="r4" pos="-0.230000 0.000000 0"/><site name="r5" pos="-0.115000 -0.199186 0"/><site name="r6" pos="0.115000 -0.199186 0"/>
      <site name="imu"/>
    </body>
  </worldbody>
  <actuator><general name="r1" site="r1" dyntype="filterexact" dynprm="0.03" ctrlrange="0 5.0" gear="0 0 1 0 0 -0.023962" /><general name="r2" site="r2" dyntype="filterexact" dynprm="0.03" ctrlrange="0 5.0" gear="0 0 1 0 0 -0.023962" /><general name="r3" site="r3" dyntype="filterexact" dynprm="0.03" ctrlrange="0 5.0" gear="0 0 1 0 0 0.023962" /><general name="r4" site="r4" dyntype="filterexact" dynprm="0.03" ctrlrange="0 5.0" gear="0 0 1 0 0 0.023962" /><general name="r5" site="r5" dyntype="filterexact" dynprm="0.03" ctrlrange="0 5.0" gear="0 0 1 0 0 -0.023962" /><general name="r6" site="r6" dyntype="filterexact" dynprm="0.03" ctrlrange="0 5.0" gear="0 0 1 0 0 0.023962" /></actuator>
  <sensor><gyro site="imu"/><accelerometer site="imu"/>
    <framepos objtype="site" objname="imu"/><framequat objtype="site" objname="imu"/></sensor>
</mujoco>
