"""The analytic model the generated C step flies: every number read from the plant and the scenario.

:func:`lqg_spec` turns a :class:`~quadmj.plant.Plant` (what it read from the MJCF) and a scenario into an
:class:`LqgSpec`: the rigid body (mass, inertia about the CoM, CoM offset), the wrench map of the actuators
about the CoM, the activation lag of each lagged actuator, the rotor-drag map, the IMU's and the motion
capture's geometry on the vehicle, the noise the filter assumes, its gates, and the controller's limits.
Nothing here is specific to one airframe; what the analytic model cannot represent is refused by name
(:func:`refusals`).

The model (the seed's rigid body with its rotor states, Sec. II.A), in the plant's tangent layout
``[dp_W, dtheta_B, dv_W, domega_B, dact]``:

- ``p' = v``; ``q' = q (x) [0, omega / 2]``;
- ``v' = g + R a_B``, ``a_B = s - alpha x c - omega x (omega x c)`` (the body origin's acceleration, ``c`` the CoM
  in the body frame), ``s = (F0 + W_F f + D_F [R'v; omega]) / m`` the specific force at the CoM;
- ``omega' = alpha = I^-1 (T0 + W_T f + D_T [R'v; omega] - omega x I omega)``;
- ``act+ = act + a (u - act)`` per physics step (MuJoCo's ``filter`` (``a = h / tau``) or ``filterexact``
  (``a = 1 - exp(-h / tau)``)).

``f`` holds what drives each actuator's force: its activation where it has one, else its control. ``D_F, D_T``
are the local twist Jacobians of the drag: the rotor drag (:attr:`Plant.drag_matrix`, linear) plus MuJoCo's
inertia-box fluid model of ``<option density/viscosity>`` (:func:`fluid_bodies`): per body, in its inertial frame,
``F = -(a v + b |v| v)`` and ``T = -(c w + d |w| w)`` per axis at its CoM, the coefficients measured from MuJoCo
on a one-body model of the same mass and inertia (the model is exact per axis: checked at a random twist).
:func:`check_model` compares the model's accelerations and sensor readings with MuJoCo's at random states and
refuses an airframe where they differ (an ellipsoid fluid model, a force the model lacks). Left out: external
wrenches and IMU biases (no states for them: the integral action takes up a steady force), wind.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from quadmj.chisq import chi2_ppf
from quadmj.config import ScenarioConfig, SensorSuite
from quadmj.errors import ModelError
from quadmj.estimation.filter import process_noise
from quadmj.plant import Plant
from quadmj.plant.stepping import substeps
from quadmj.sensors import latency_steps

__all__ = ["LqgSpec", "lqg_spec", "refusals", "sensor_frame", "fluid_bodies", "check_model", "model_wrench"]

_FILTER = int(mujoco.mjtDyn.mjDYN_FILTER)
_FILTEREXACT = int(mujoco.mjtDyn.mjDYN_FILTEREXACT)


@dataclass(frozen=True)
class LqgSpec:
    """Every constant of the generated LQG step (SI units; body frame ``B`` at the free joint, world ``W`` z up).

    Attributes
    ----------
    source : str
        The MJCF the numbers come from.
    ns, nx, nu, na, nz : int
        Full state ``7 + 6 + na``, tangent state ``12 + na``, controls, activations, gain columns
        (``nx + 3`` with the position integral, else ``nx``).
    dt : float
        Control period [s].
    nsub : int
        Physics steps of the prediction per control period (``h = dt / nsub``).
    mass : float
        [kg].
    gravity : numpy.ndarray
        (3,) [m/s^2, world].
    inertia, inertia_inv : numpy.ndarray
        (3, 3) about the CoM, body frame [kg m^2] and its inverse.
    com : numpy.ndarray
        (3,) CoM in the body frame, from the body origin [m].
    wf, wt : numpy.ndarray
        (3, nu) body force [N] and torque about the CoM [N m] per unit of each actuator's force driver.
    f0, t0 : numpy.ndarray
        (3,) body wrench at zero drivers [N], [N m].
    drag : numpy.ndarray
        (6, 6) rotor-drag wrench ``[F_B; tau_B] = drag @ [R'v; omega]`` (zeros without rotor drag).
    act_ids : numpy.ndarray
        (na,) actuator of each activation state.
    direct_ids : numpy.ndarray
        Actuators without dynamics (their control drives their force directly).
    act_alpha : numpy.ndarray
        (na,) the lag's per-physics-step factor ``a``.
    ctrl_min, ctrl_max, hover_ctrl : numpy.ndarray
        (nu,) control limits and the trim (the command assumed held before the first step).
    gyro_rot, accel_rot : numpy.ndarray
        (3, 3) body-to-sensor rotations: a sensor reads ``rot.T @ v_B``.
    accel_pos : numpy.ndarray
        (3,) accelerometer site from the CoM, body frame [m].
    mocap_pos_off : numpy.ndarray
        (3,) position sensor's point from the body origin, body frame [m].
    mocap_quat_off : numpy.ndarray
        (4,) attitude sensor's frame relative to the body (w, x, y, z).
    mocap_rot : numpy.ndarray
        (3, 3) its rotation matrix.
    r_imu : numpy.ndarray
        (6,) IMU noise variances ``[gyro (rad/s)^2 x3, accel (m/s^2)^2 x3]``.
    r_mocap : numpy.ndarray
        (6,) motion-capture noise variances ``[m^2 x3, rad^2 x3]``.
    q : numpy.ndarray
        (nx, nx) discrete process noise per control period (the injected force, torque and command noise).
    p0 : float
        Initial covariance ``P0 = p0 I``.
    gate : float
        NIS gate of a 6-dof group (chi-square quantile ``ekf.nis_gate``; inf when 1).
    gate_timeout : tuple of int
        ``(IMU, motion capture)``: consecutive rejections of a group after which its next sample is accepted
        [samples] (``ekf.gate_timeout`` seconds at each group's rate).
    latency : int
        Motion-capture latency [control periods].
    mocap_every : int
        Control periods per motion-capture sample.
    integral : bool
        Position integral in the gains.
    int_clip : float
        Its anti-windup clip [m s].
    fl_pos : numpy.ndarray
        (nf, 3) CoM of each body the fluid model acts on, from the body origin, body frame [m].
    fl_rot : numpy.ndarray
        (nf, 3, 3) its inertial frame in the body frame.
    fl_coef : numpy.ndarray
        (nf, 4, 3) per axis: linear [N s/m] and quadratic [N s^2/m^2] force, linear [N m s] and quadratic
        [N m s^2] torque coefficients.
    notices : tuple of str
        What the analytic model leaves out on this airframe.
    """

    source: str
    ns: int
    nx: int
    nu: int
    na: int
    nz: int
    dt: float
    nsub: int
    mass: float
    gravity: np.ndarray
    inertia: np.ndarray
    inertia_inv: np.ndarray
    com: np.ndarray
    wf: np.ndarray
    wt: np.ndarray
    f0: np.ndarray
    t0: np.ndarray
    drag: np.ndarray
    act_ids: np.ndarray
    direct_ids: np.ndarray
    act_alpha: np.ndarray
    ctrl_min: np.ndarray
    ctrl_max: np.ndarray
    hover_ctrl: np.ndarray
    gyro_rot: np.ndarray
    accel_rot: np.ndarray
    accel_pos: np.ndarray
    mocap_pos_off: np.ndarray
    mocap_quat_off: np.ndarray
    mocap_rot: np.ndarray
    r_imu: np.ndarray
    r_mocap: np.ndarray
    q: np.ndarray
    p0: float
    gate: float
    gate_timeout: tuple
    latency: int
    mocap_every: int
    integral: bool
    int_clip: float
    fl_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    fl_rot: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    fl_coef: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 3)))
    notices: tuple = field(default_factory=tuple)

    @property
    def h(self) -> float:
        """Physics step of the prediction [s]."""
        return self.dt / self.nsub


def _frame_of(m: mujoco.MjModel, d: mujoco.MjData, objtype: int, objid: int) -> tuple[np.ndarray, np.ndarray]:
    """World position and rotation of a sensor's object as MuJoCo's frame sensors read it."""
    if objtype == int(mujoco.mjtObj.mjOBJ_SITE):
        return d.site_xpos[objid].copy(), d.site_xmat[objid].reshape(3, 3).copy()
    if objtype == int(mujoco.mjtObj.mjOBJ_XBODY):
        return d.xpos[objid].copy(), d.xmat[objid].reshape(3, 3).copy()
    if objtype == int(mujoco.mjtObj.mjOBJ_BODY):  # a body's inertial frame
        return d.xipos[objid].copy(), d.ximat[objid].reshape(3, 3).copy()
    if objtype == int(mujoco.mjtObj.mjOBJ_GEOM):
        return d.geom_xpos[objid].copy(), d.geom_xmat[objid].reshape(3, 3).copy()
    if objtype == int(mujoco.mjtObj.mjOBJ_CAMERA):
        return d.cam_xpos[objid].copy(), d.cam_xmat[objid].reshape(3, 3).copy()
    raise ModelError(f"a sensor on object type {mujoco.mjtObj(objtype).name} is not one the C step can place")


def sensor_frame(plant: Plant, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Where the vehicle's sensor of ``kind`` sits: ``(position from the body origin, rotation)``, body frame.

    Read at ``qpos0`` from MuJoCo (the subtree is rigid: it holds in every pose).
    """
    m = plant.model
    sl = plant.sensor_slices[kind]
    sid = next(s for s in range(m.nsensor) if int(m.sensor_adr[s]) == sl.start)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    Rb = d.xmat[plant.body_id].reshape(3, 3)
    xb = d.xpos[plant.body_id]
    pos, rot = _frame_of(m, d, int(m.sensor_objtype[sid]), int(m.sensor_objid[sid]))
    return Rb.T @ (pos - xb), Rb.T @ rot


def _one_body_fluid(mass: float, inertia: np.ndarray, rho: float, beta: float) -> np.ndarray:
    """(4, 3) the inertia-box fluid coefficients of a body, measured from MuJoCo on a one-body model.

    Per axis ``i``: a force ``-(a_i v_i + b_i |v_i| v_i)`` and a torque ``-(c_i w_i + d_i |w_i| w_i)`` in the body's
    inertial frame; two speeds per axis give the two coefficients exactly.
    """
    i0, i1, i2 = (float(v) for v in inertia)
    xml = (f'<mujoco><option density="{float(rho)!r}" viscosity="{float(beta)!r}" gravity="0 0 0"/><worldbody><body>'
           f'<freejoint/><inertial pos="0 0 0" mass="{float(mass)!r}" diaginertia="{i0!r} {i1!r} {i2!r}"/>'
           "</body></worldbody></mujoco>")  # fmt: skip
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)

    def pull(j: int, s: float) -> float:
        d.qvel[:] = 0.0
        d.qvel[j] = s
        mujoco.mj_forward(m, d)
        return float(d.qfrc_passive[j])

    co = np.zeros((4, 3))
    for j in range(6):
        f1, f2 = pull(j, 0.5), pull(j, 1.0)  # -(a s + b s^2) at s = 0.5 and 1
        b = (f2 - 2.0 * f1) / -0.5
        row = 0 if j < 3 else 2
        co[row, j % 3], co[row + 1, j % 3] = -f2 - b, b
    return co


def fluid_bodies(plant: Plant) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The inertia-box fluid model on the vehicle: ``(pos (nf, 3), rot (nf, 3, 3), coef (nf, 4, 3))``, body frame.

    Empty without ``<option density/viscosity>`` (or with ``aero = False``, which removes them).
    """
    m = plant.model
    rho, beta = float(m.opt.density), float(m.opt.viscosity)
    if rho <= 0 and beta <= 0:
        return np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 4, 3))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    Rb = d.xmat[plant.body_id].reshape(3, 3)
    xb = d.xpos[plant.body_id]
    pos, rot, coef = [], [], []
    for b in plant.bodies:
        if m.body_mass[b] <= 0:
            continue
        pos.append(Rb.T @ (d.xipos[b] - xb))
        rot.append(Rb.T @ d.ximat[b].reshape(3, 3))
        coef.append(_one_body_fluid(float(m.body_mass[b]), m.body_inertia[b].copy(), rho, beta))
    return np.array(pos), np.array(rot), np.array(coef)


def model_wrench(spec: LqgSpec, tw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drag wrench ``[F_B; tau_B about the CoM]`` (6,) at the body twist ``tw = [R'v; omega]`` and its Jacobian (6, 6).

    The rotor drag (linear) plus the fluid model of :func:`fluid_bodies`: what the C step's ``drag()`` computes.
    """
    W = spec.drag @ tw
    J = spec.drag.copy()
    v, w = tw[:3], tw[3:]
    for r, R, co in zip(spec.fl_pos, spec.fl_rot, spec.fl_coef, strict=True):
        u = R.T @ (v + np.cross(w, r))
        wl = R.T @ w
        F = R @ -(co[0] * u + co[1] * np.abs(u) * u)
        rc = r - spec.com
        W[:3] += F
        W[3:] += R @ -(co[2] * wl + co[3] * np.abs(wl) * wl) + np.cross(rc, F)
        Mf = R @ np.diag(-(co[0] + 2.0 * co[1] * np.abs(u))) @ R.T
        Sr = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        Sc = np.array([[0.0, -rc[2], rc[1]], [rc[2], 0.0, -rc[0]], [-rc[1], rc[0], 0.0]])
        Fw = -Mf @ Sr
        J[:3, :3] += Mf
        J[:3, 3:] += Fw
        J[3:, :3] += Sc @ Mf
        J[3:, 3:] += R @ np.diag(-(co[2] + 2.0 * co[3] * np.abs(wl))) @ R.T + Sc @ Fw
    return W, J


def check_model(plant: Plant, spec: LqgSpec, trials: int = 4, rtol: float = 1e-6) -> None:
    """Compare the analytic model with MuJoCo at random states: accelerations, gyro and accelerometer.

    Raises
    ------
    ModelError
        Naming what differs and by how much (a force the analytic model lacks).
    """
    m = plant.model
    rng = np.random.default_rng(12345)
    d = mujoco.MjData(m)
    sl = plant.sensor_slices
    for _ in range(trials):
        s = plant.hover_state(np.array([0.0, 0.0, 1.0]))
        q = s[3:7] + 0.1 * rng.standard_normal(4)
        s[3:7] = q / np.linalg.norm(q)
        s[7:10] = rng.standard_normal(3)
        s[10:13] = 0.5 * rng.standard_normal(3)
        u = plant.hover_ctrl + 0.05 * (plant.ctrl_max - plant.ctrl_min) * rng.standard_normal(plant.nu)
        u = np.clip(u, plant.ctrl_min, plant.ctrl_max)
        plant.set_state(d, s)
        d.ctrl[:] = u
        plant.apply_drag(d)
        mujoco.mj_forward(m, d)
        f = u.copy()
        f[spec.act_ids] = s[13:]
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, s[3:7])
        R = R.reshape(3, 3)
        w = s[10:13]
        W, _ = model_wrench(spec, np.r_[R.T @ s[7:10], w])
        sp = (spec.f0 + spec.wf @ f + W[:3]) / spec.mass
        al = spec.inertia_inv @ (spec.t0 + spec.wt @ f + W[3:] - np.cross(w, spec.inertia @ w))
        aB = sp - np.cross(al, spec.com) - np.cross(w, np.cross(w, spec.com))
        acc = np.r_[spec.gravity + R @ aB, al]
        r = spec.accel_pos
        imu = np.r_[spec.gyro_rot.T @ w, spec.accel_rot.T @ (sp + np.cross(al, r) + np.cross(w, np.cross(w, r)))]
        got = np.r_[d.qacc, d.sensordata[sl["gyro"]], d.sensordata[sl["accel"]]]
        want = np.r_[acc, imu]
        scale = np.linalg.norm(plant.gravity) + np.abs(got).max()
        bad = np.abs(got - want) > rtol * scale
        if bad.any():
            names = ["x acceleration", "y acceleration", "z acceleration", "roll acceleration", "pitch acceleration",
                     "yaw acceleration", "gyro x", "gyro y", "gyro z", "accelerometer x", "accelerometer y",
                     "accelerometer z"]  # fmt: skip
            what = ", ".join(f"{names[i]} ({got[i] - want[i]:+.3g})" for i in np.flatnonzero(bad)[:4])
            raise ModelError(f"{plant.source}: the analytic model differs from MuJoCo's: {what}; a force it lacks "
                             "(an ellipsoid fluid model, springs, contacts?) acts on this airframe")  # fmt: skip


def refusals(plant: Plant, cfg: ScenarioConfig) -> list[str]:
    """What keeps the analytic model from flying this airframe and scenario, in words (empty: it can)."""
    out = []
    m = plant.model
    if cfg.sensors.suite != SensorSuite.IMU_MOCAP:
        out.append(f"sensors.suite = {cfg.sensors.suite.value}: the C step takes the imu-mocap suite only")
    for a in plant.act_ids:
        dyn = int(m.actuator_dyntype[a])
        if dyn not in (_FILTER, _FILTEREXACT):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, int(a)) or f"actuator{a}"
            out.append(f"actuator {name!r} has dynamics {mujoco.mjtDyn(dyn).name}: the model has first-order lags "
                       "(filter, filterexact) only")  # fmt: skip
    if any(abs(b) > 0 for b in (*cfg.sensors.gyro_bias, *cfg.sensors.accel_bias)):
        out.append("sensors.gyro_bias / accel_bias are set: the analytic EKF has no IMU-bias states")
    f = cfg.faults
    starts = [n for n in ("rotor_start", "mocap_dropout_start", "mocap_stuck_start", "mocap_glitch_time",
                          "gust_start", "gyro_bias_start", "accel_bias_start") if getattr(f, n) >= 0]  # fmt: skip
    if starts or any(abs(w) > 0 for w in f.wind):
        what = ", ".join(starts + (["wind"] if any(abs(w) > 0 for w in f.wind) else []))
        out.append(f"faults are scheduled ({what}): the C step models none (no rotor monitor, no bias or wrench "
                   "states, still air); export the calm scenario and fly the faults against the step with "
                   "quadmj fly --controller c:DIR --fault SPEC")  # fmt: skip
    if any(abs(w) > 0 for w in np.ravel(m.opt.wind)):
        out.append("<option wind> is set: the analytic model flies in still air")
    if m.nq != 7:
        out.append(f"nq = {m.nq}: the C step's state is one free joint's (7 qpos entries)")
    return out


def lqg_spec(plant: Plant, cfg: ScenarioConfig) -> LqgSpec:
    """The analytic LQG's constants for ``plant`` flying ``cfg`` (see the module docstring).

    Raises
    ------
    ModelError
        When :func:`refusals` names something the analytic model does not cover.
    """
    why = refusals(plant, cfg)
    if why:
        raise ModelError(f"{plant.source}: the C export cannot fly this: " + "; ".join(why))
    m = plant.model
    dt = cfg.run.control_dt
    nsub = substeps(plant, dt, cfg.run.timestep)
    h = dt / nsub
    na, nu = plant.na, plant.nu
    alpha = np.empty(na)
    for i, a in enumerate(plant.act_ids):
        tau = float(plant.motor_tau[a])
        alpha[i] = 1.0 - np.exp(-h / tau) if int(m.actuator_dyntype[a]) == _FILTEREXACT else h / tau
    direct = np.setdiff1d(np.arange(nu), plant.act_ids)
    g_pos, g_rot = sensor_frame(plant, "gyro")
    a_pos, a_rot = sensor_frame(plant, "accel")
    mp_pos, _ = sensor_frame(plant, "mocap_pos")
    _, mq_rot = sensor_frame(plant, "mocap_quat")
    mq = np.empty(4)
    mujoco.mju_mat2Quat(mq, mq_rot.ravel())
    sc = cfg.sensors
    q = process_noise(plant, cfg.noise, dt, cfg.ekf.q_scale, cfg.ekf.q_floor)
    notices = []
    fl_pos, fl_rot, fl_coef = fluid_bodies(plant)
    every = int(round(1.0 / (sc.mocap_rate * dt)))
    big = 1 << 30  # ekf.gate_timeout = 0: never reopened
    timeout = tuple(max(1, int(round(cfg.ekf.gate_timeout / (n * dt)))) if cfg.ekf.gate_timeout > 0 else big
                    for n in (1, every))  # fmt: skip
    spec = LqgSpec(
        source=plant.source, ns=plant.ns, nx=plant.nx, nu=nu, na=na, nz=plant.nx + (3 if cfg.lqr.integral else 0),
        dt=dt, nsub=nsub, mass=plant.mass, gravity=plant.gravity.copy(), inertia=plant.inertia.copy(),
        inertia_inv=np.linalg.inv(plant.inertia), com=plant.com_offset.copy(), wf=plant.wrench_map[:3].copy(),
        wt=plant.wrench_map[3:].copy(), f0=plant.wrench_bias[:3].copy(), t0=plant.wrench_bias[3:].copy(),
        drag=plant.drag_matrix.copy() if plant.has_drag else np.zeros((6, 6)), act_ids=plant.act_ids.copy(),
        direct_ids=direct, act_alpha=alpha, ctrl_min=plant.ctrl_min.copy(), ctrl_max=plant.ctrl_max.copy(),
        hover_ctrl=plant.hover_ctrl.copy(), gyro_rot=g_rot, accel_rot=a_rot, accel_pos=a_pos - plant.com_offset,
        mocap_pos_off=mp_pos, mocap_quat_off=mq, mocap_rot=mq_rot,
        r_imu=np.r_[np.full(3, sc.gyro_sigma**2), np.full(3, sc.accel_sigma**2)],
        r_mocap=np.r_[np.full(3, sc.mocap_pos_sigma**2), np.full(3, np.radians(sc.mocap_att_sigma_deg) ** 2)],
        q=q, p0=cfg.ekf.sigma0, gate=float(chi2_ppf(cfg.ekf.nis_gate, 6)) if cfg.ekf.nis_gate < 1 else np.inf,
        gate_timeout=timeout, latency=latency_steps(sc, dt), mocap_every=every, integral=cfg.lqr.integral,
        int_clip=cfg.lqr.int_clip, fl_pos=fl_pos, fl_rot=fl_rot, fl_coef=fl_coef, notices=tuple(notices),
    )  # fmt: skip
    check_model(plant, spec)
    return spec
