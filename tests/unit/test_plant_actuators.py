"""The plant reads actuators as MuJoCo applies them (issue 10): gains, biases, gears, force ranges, sites on
child bodies, an offset centre of mass, actuators without dynamics, wrench-level models, sensors added at load
and the physics-step rule.

The independent check throughout is MuJoCo itself: for any controls, the generalized force it applies
(``qfrc_actuator``) must equal the plant's wrench map turned into the free joint's coordinates (world force,
body torque about the body origin), and the hover trim must leave the vehicle unaccelerated (``qacc = 0``).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from quadmj.cli import main
from quadmj.errors import ConfigError, ModelError, UncontrollableError
from quadmj.flight.sim import substeps
from quadmj.plant import Plant, _skew

X2_STYLE = """
<mujoco model="x2style">
  <compiler autolimits="true"/>
  <option timestep="0.01"/>
  <worldbody>
    <body name="x2" pos="0 0 0.3">
      <freejoint/>
      <inertial pos="0 0 0.054" mass="1.325" diaginertia="0.0366 0.0254 0.0566"/>
      <geom type="box" size="0.1 0.05 0.03" mass="0" contype="0" conaffinity="0"/>
      <site name="imu" pos="0 0 0.02"/>
      <site name="t1" pos="-0.14 -0.18 0.05"/><site name="t2" pos="-0.14 0.18 0.05"/>
      <site name="t3" pos="0.14 0.18 0.08"/><site name="t4" pos="0.14 -0.18 0.08"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="t1" site="t1" ctrlrange="0 13" gear="0 0 1 0 0 {y1}"/>
    <motor name="t2" site="t2" ctrlrange="0 13" gear="0 0 1 0 0 {y2}"/>
    <motor name="t3" site="t3" ctrlrange="0 13" gear="0 0 1 0 0 {y1}"/>
    <motor name="t4" site="t4" ctrlrange="0 13" gear="0 0 1 0 0 {y2}"/>
  </actuator>
  <sensor>
    <gyro site="imu"/><accelerometer site="imu"/><framequat objtype="site" objname="imu"/>
  </sensor>
  {key}
</mujoco>
"""

CF_WRENCH = """
<mujoco model="cf2wrench">
  <compiler autolimits="true"/>
  <option timestep="0.004"/>
  <worldbody>
    <body name="cf2" pos="0 0 0.1">
      <freejoint/>
      <inertial pos="0 0 0" mass="0.027" diaginertia="2.3951e-5 2.3951e-5 3.2347e-5"/>
      <site name="imu"/><site name="actuation"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="body_thrust" site="actuation" ctrlrange="0 0.35" gear="0 0 1 0 0 0"/>
    <motor name="x_moment" site="actuation" ctrlrange="-1 1" gear="0 0 0 -0.00001 0 0"/>
    <motor name="y_moment" site="actuation" ctrlrange="-1 1" gear="0 0 0 0 -0.00001 0"/>
    <motor name="z_moment" site="actuation" ctrlrange="-1 1" gear="0 0 0 0 0 -0.00001"/>
  </actuator>
</mujoco>
"""

# Thrust = -ctrl with a gain of 10 and a gear of 0.5 along z, lag on two rotors, rotor sites on child arms
# with mass of their own, a constant bias, a force range narrower than the control range.
ODD = """
<mujoco model="odd">
  <compiler autolimits="true" angle="radian"/>
  <option timestep="0.002"/>
  <worldbody>
    <body name="core" pos="0 0 1">
      <freejoint/>
      <inertial pos="0.01 -0.005 0.02" mass="0.8" diaginertia="4e-3 5e-3 8e-3"/>
      <site name="imu"/>
      <body name="armA" pos="0.15 0.15 0" euler="0 0 0.3">
        <inertial pos="0 0 0" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
        <site name="r1" pos="0.02 0 0.01" euler="0 0 -0.3"/>
      </body>
      <body name="armB" pos="-0.15 0.15 0">
        <inertial pos="0 0 0" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
        <site name="r2" pos="0 0 0.01"/>
      </body>
      <site name="r3" pos="-0.15 -0.15 0.01"/>
      <site name="r4" pos="0.15 -0.15 0.01"/>
    </body>
  </worldbody>
  <actuator>
    <general name="r1" site="r1" ctrlrange="-1 0" gear="0 0 -0.5 0 0 -0.01" gainprm="10"
             dyntype="filterexact" dynprm="0.03"/>
    <general name="r2" site="r2" ctrlrange="0 1" gear="0 0 0.5 0 0 -0.01" gainprm="10"/>
    <general name="r3" site="r3" ctrlrange="0 5" gear="0 0 1 0 0 0.01" biastype="affine" biasprm="0.2 0 0"
             dyntype="filter" dynprm="0.02"/>
    <motor name="r4" site="r4" ctrlrange="0 9" forcerange="0 5" gear="0 0 1 0 0 -0.01"/>
  </actuator>
  <sensor>
    <gyro site="imu"/><accelerometer site="imu"/><framepos objtype="site" objname="imu"/>
    <framequat objtype="site" objname="imu"/>
  </sensor>
</mujoco>
"""


def _x2(y1="-0.0201", y2="0.0201", key="") -> str:
    return X2_STYLE.replace("{y1}", y1).replace("{y2}", y2).replace("{key}", key)


def _plants() -> dict[str, Plant]:
    return {
        "os4": Plant.from_path("os4"),
        "x250": Plant.from_path("x250"),
        "x2": Plant.from_xml_string(_x2(), "x2"),
        "cf_wrench": Plant.from_xml_string(CF_WRENCH, "cf_wrench"),
        "odd": Plant.from_xml_string(ODD, "odd"),
    }


PLANTS = _plants()


def _mujoco_wrench(plant: Plant, d: mujoco.MjData) -> np.ndarray:
    """The free joint's actuator force as the plant's body wrench about the CoM (from MuJoCo's qfrc_actuator)."""
    a = plant.dof_adr
    R = d.xmat[plant.body_id].reshape(3, 3)
    f_b = R.T @ d.qfrc_actuator[a : a + 3]  # world force -> body
    tau_o = d.qfrc_actuator[a + 3 : a + 6]  # body torque about the body origin
    return np.concatenate([f_b, tau_o - _skew(plant.com_offset) @ f_b])


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_wrench_map_is_what_mujoco_applies(name: str) -> None:
    """Law: qfrc_actuator = J^T (W u + b) for any controls within range (activations set to the controls)."""
    plant = PLANTS[name]
    m = plant.model
    rng = np.random.default_rng(0)
    d = mujoco.MjData(m)
    for _ in range(5):
        u = rng.uniform(plant.ctrl_min, plant.ctrl_max)
        s = plant.hover_state()
        s[m.nq + m.nv :] = u[plant.act_ids]
        plant.set_state(d, s)
        d.ctrl[:] = u
        mujoco.mj_forward(m, d)
        want = plant.wrench_map @ u + plant.wrench_bias
        np.testing.assert_allclose(_mujoco_wrench(plant, d), want, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_hover_trim_leaves_the_vehicle_unaccelerated(name: str) -> None:
    """Law: at the trim, gravity and the actuators balance about the CoM: qacc = 0 (no drag at rest)."""
    plant = PLANTS[name]
    d = plant.make_data()
    np.testing.assert_allclose(d.qacc[plant.dof_adr : plant.dof_adr + 6], 0.0, atol=1e-9)
    assert np.all(plant.hover_ctrl >= plant.ctrl_min - 1e-12) and np.all(plant.hover_ctrl <= plant.ctrl_max + 1e-12)


def test_thrust_equals_minus_ctrl_is_read_as_positive_thrust() -> None:
    """r1: ctrl in [-1, 0], gear -0.5, gain 10 -> thrust 0..5 N along +z; r4: 0..9 clamped to 5 N by forcerange."""
    p = PLANTS["odd"]
    r1, r2, r3, r4 = p.rotors
    assert (r1.thrust_min_N, r1.thrust_max_N) == pytest.approx((0.0, 5.0))
    assert r1.axis == pytest.approx([0.0, 0.0, 1.0])
    assert r1.thrust_per_ctrl_N == pytest.approx(-5.0)
    assert (r2.thrust_min_N, r2.thrust_max_N) == pytest.approx((0.0, 5.0))
    assert (r3.thrust_min_N, r3.thrust_max_N) == pytest.approx((0.2, 5.2))  # the bias of 0.2 N
    assert (p.ctrl_min[3], p.ctrl_max[3]) == pytest.approx((0.0, 5.0))  # forcerange narrows the control range
    assert p.na == 2 and list(p.act_ids) == [0, 2] and p.nx == 14
    # rotor 1's site sits on a child arm rotated by 0.3 rad: its position is the arm's plus the rotated offset.
    want = np.array([0.15 + 0.02 * np.cos(0.3), 0.15 + 0.02 * np.sin(0.3), 0.01]) - p.com_offset
    np.testing.assert_allclose(r1.position_m, want, atol=1e-12)
    assert np.all(p.rotor_thrust(p.hover_ctrl) > 0)


def test_composite_mass_and_centre_of_mass_include_child_bodies() -> None:
    p = PLANTS["odd"]
    assert p.mass == pytest.approx(0.9)
    com = (0.8 * np.array([0.01, -0.005, 0.02]) + 0.05 * np.array([0.15, 0.15, 0]) + 0.05 * np.array([-0.15, 0.15, 0]))
    np.testing.assert_allclose(p.com_offset, com / 0.9, atol=1e-12)


def test_missing_sensors_are_added_at_load_with_a_notice() -> None:
    p = PLANTS["x2"]
    assert {"gyro", "accel", "mocap_pos", "mocap_quat"} <= set(p.sensor_slices)
    assert any("framepos" in n for n in p.notices)
    cf = PLANTS["cf_wrench"]
    # None of its own: a site at the CoM, then gyro, accelerometer, framepos and framequat on it.
    assert sum(" sensor on site 'quadmj_imu'" in n for n in cf.notices) == 4


def test_wrench_level_model_is_read_as_one_thrust_and_three_moments() -> None:
    p = PLANTS["cf_wrench"]
    assert [a.kind for a in p.actuators] == ["rotor", "moment", "moment", "moment"]
    assert p.n_rotors == 1 and p.nx == 12
    assert p.hover_thrust[0] == pytest.approx(0.027 * 9.81)


def test_x2_as_published_is_refused_naming_yaw(tmp_path, capsys) -> None:
    """All yaw gears of one sign: the yaw moment follows the thrust, so yaw is lost; refused at load."""
    xml = _x2(y1="0.0201")  # gear sixth entries: +0.0201 everywhere
    with pytest.raises(UncontrollableError, match="yaw cannot be controlled"):
        Plant.from_xml_string(xml, "x2pub")
    f = tmp_path / "x2pub.xml"
    f.write_text(xml)
    assert main(["fly", "hover", "--model", str(f), "--quiet", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "yaw cannot be controlled" in err[0]
    assert not (tmp_path / "r").exists()


def test_keyframe_that_does_not_hold_the_weight_is_reported_and_not_used() -> None:
    key = '<keyframe><key name="hover" qpos="0 0 0.3 1 0 0 0" ctrl="1 1 1 1"/></keyframe>'
    p = Plant.from_xml_string(_x2(key=key), "x2key")
    assert any("do not hold the vehicle" in n for n in p.notices)
    assert p.hover_key < 0
    assert p.hover_thrust.sum() == pytest.approx(1.325 * 9.81)


def test_integrator_actuator_is_refused_by_name() -> None:
    xml = _x2().replace('<motor name="t1" site="t1"', '<general name="t1" site="t1" dyntype="integrator"')
    with pytest.raises(ModelError, match="actuator 't1' has dyntype integrator"):
        Plant.from_xml_string(xml, "integ")


def test_rotors_that_push_down_cannot_hold_the_weight() -> None:
    xml = _x2().replace('gear="0 0 1 0 0', 'gear="0 0 -1 0 0')
    with pytest.raises(ModelError, match="cannot hold the weight"):
        Plant.from_xml_string(xml, "down")


def test_physics_step_rule() -> None:
    """A 10 ms model at 2 ms control runs its physics at 2 ms (never coarser than the model's), with a notice."""
    p = Plant.from_xml_string(_x2(), "x2")
    assert substeps(p, 0.002) == 1 and p.timestep == pytest.approx(0.002)
    assert p.model.opt.timestep == pytest.approx(0.002)
    assert any("physics step 2 ms instead of the model's 10 ms" in n for n in p.notices)
    q = Plant.from_xml_string(_x2(), "x2")
    assert substeps(q, 0.02) == 2 and q.timestep == pytest.approx(0.01)  # divides: the model's step is kept
    r = Plant.from_xml_string(_x2(), "x2")
    assert substeps(r, 0.002, timestep=0.001) == 2 and r.timestep == pytest.approx(0.001)
    with pytest.raises(ConfigError, match="does not divide"):
        substeps(Plant.from_xml_string(_x2(), "x2"), 0.005, timestep=0.002)


def test_sensors_are_added_to_an_unnamed_vehicle_body() -> None:
    """The vehicle body has no name: the spec's body is found by index (the world is body 0 in both)."""
    xml = CF_WRENCH.replace('<body name="cf2" pos="0 0 0.1">', '<body pos="0 0 0.1">').replace(
        '<site name="imu"/><site name="actuation"/>', '<site name="actuation"/>')
    p = Plant.from_xml_string(xml, "unnamed")
    assert {"gyro", "accel", "mocap_pos", "mocap_quat"} <= set(p.sensor_slices)
    site = p.model.sensor_objid[0]
    assert p.model.site_bodyid[site] == p.body_id


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_balanced_controls_solve_the_wrench_whatever_map_was_asked_before(name: str) -> None:
    """Law: ``W balanced(W, rhs) = rhs`` for a map with a column zeroed (a lost actuator) asked between two asks of
    the full map: the pseudo-inverse ``balanced`` keeps for the last map asked is never another map's."""
    plant = PLANTS[name]
    W = plant.wrench_map
    rng = np.random.default_rng(1)
    rhs = W @ rng.uniform(plant.ctrl_min, plant.ctrl_max, size=(3, plant.nu)).T  # reachable with every actuator
    W_dead = W.copy()
    W_dead[:, 0] = 0.0
    u_dead_rhs = W_dead @ rng.uniform(plant.ctrl_min, plant.ctrl_max, size=(3, plant.nu)).T
    for Wi, r in ((W, rhs), (W_dead, u_dead_rhs), (W, rhs), (W_dead, u_dead_rhs)):
        u = plant.balanced(Wi, r.T, about=plant.hover_ctrl)
        np.testing.assert_allclose(u @ Wi.T, r.T, rtol=1e-9, atol=1e-9)
    fresh = Plant(plant.model, source=plant.source)  # no map asked before: the same controls
    np.testing.assert_array_equal(fresh.balanced(W_dead, u_dead_rhs.T, about=plant.hover_ctrl),
                                  plant.balanced(W_dead, u_dead_rhs.T, about=plant.hover_ctrl))  # fmt: skip
