"""NumPy oracles of the EKF measurement update (production: :func:`quadmj.estimation.stages.ekf_update`).

:func:`update_reference` is the update of a current measurement; :class:`DelayedFusionReference` the update with
late motion capture fused at its own time (production: ``stages._update_late`` and ``stages._fuse_late``).

The oracle linearizes and predicts with its own code (:class:`OracleModel`): its own MjData, its own rotor drag
and estimated wrench written into ``xfrc_applied``, its own finite differences of ``mj_step`` and ``mj_forward``
through MuJoCo's Python bindings, its own manifold algebra and quaternion log. Of the production filter it reads
only the state it holds (``x``, ``P``, the parameter states, counters, tables) and its settings; it calls none of
its stages, its Linearizer or its Plant's methods.
"""

from __future__ import annotations

import weakref

import mujoco
import numpy as np

from quadmj.config import SensorSuite
from quadmj.estimation import EKF, UpdateStats, stages
from quadmj.sensors import Measurement

from .drag import drag_jacobian


def _quat_mat(q: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def _quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a unit quaternion (w, x, y, z), on the short arc: ``2 atan2(|v|, w) v / |v|``."""
    w, v = (q[0], q[1:]) if q[0] >= 0 else (-q[0], -q[1:])
    s = float(np.linalg.norm(v))
    return 2.0 * v if s < 1e-12 else 2.0 * np.arctan2(s, w) / s * v


class OracleModel:
    """The filter's model as the oracle builds it: MuJoCo through its Python bindings, nothing of quadmj's stages.

    * the applied force: the rotor drag ``[R f_B; R tau_B]``, ``[f_B; tau_B] = D [R' v; omega]`` (``D`` the model's
      drag map), plus the estimated wrench ``[f_W; R tau_B]`` with the force's moment about the body's CoM;
    * the prediction: per physics step the force of the step's start state into ``xfrc_applied``, then ``mj_step``;
    * the prior's sensors: ``mj_forward`` with the force of the prediction's last physics step held (the filter's
      convention: the applied force is that of the step that led here), plus the IMU biases;
    * ``A``: one-sided differences (the filter's step ``eps``) of one physics step in the tangent space
      (``mj_integratePos`` / ``mj_differentiatePos``) with the applied force held, as the filter defines its
      Jacobian, plus the rotor drag's own Jacobian (``tests/oracles/drag.py``); the wrench's columns by adding to the
      held force; over ``nsub`` physics steps the one-step Jacobian is held: ``A = A1^nsub``;
    * ``C``: one-sided differences of ``sensordata`` with the applied force held, the wrench's columns by adding to
      it, identity columns for the biases.

    Holding the applied force is the filter's definition of its Jacobian, and two of its consequences are kept
    here rather than corrected: the estimated body torque is held fixed in the world under an attitude
    perturbation (the prediction turns it with the body), and the drag's analytic term leaves a residual. Against a
    difference of this class's own :meth:`step` at a state 0.1 off hover (m, rad, m/s, rad/s): 0.012 in a rate
    row's attitude column for a 0.05 N m torque estimate, and 7e-6 (5 % of that entry) from the drag term.
    """

    def __init__(self, ekf: EKF) -> None:
        p = self.plant = ekf.plant
        m = self.m = p.model
        self.d = mujoco.MjData(m)
        self.nq, self.nv, self.na = m.nq, m.nv, m.na
        self.nx, self.ne = 2 * m.nv + m.na, ekf.nx_filter
        self.body, self.qa, self.va = p.body_id, p.qpos_adr, p.dof_adr
        self.D = np.array(p.drag_matrix) if p.has_drag else None
        self.nsub, self.eps, self.n_dist, self.n_bias = ekf.nsub, ekf.lin.eps, ekf.n_dist, ekf.n_imu_bias
        self.rows_imu = ekf.rows_imu if ekf.suite == SensorSuite.IMU_MOCAP else None
        self.A = np.eye(self.ne)
        self.C = np.zeros((m.nsensordata, self.ne))
        self.site_xmat = np.eye(3)  # the accelerometer site's world rotation at the last prior
        self._accel_site = None
        if self.rows_imu is not None:
            sl = p.sensor_slices
            ids = list(m.sensor_adr)
            self._accel_site = int(m.sensor_objid[ids.index(sl["accel"].start)])
            # the attitude residual is a rotation vector in the motion capture's site frame: d/d(dtheta_B) = R_SB'
            Rsb = _quat_mat(m.site_quat[int(m.sensor_objid[ids.index(sl["mocap_quat"].start)])])
            self.H_att = np.zeros((3, self.ne))
            self.H_att[:, 3:6] = Rsb.T

    # -- the state on its manifold
    def add(self, s: np.ndarray, dx: np.ndarray) -> np.ndarray:
        q = np.array(s[: self.nq])
        mujoco.mj_integratePos(self.m, q, np.ascontiguousarray(dx[: self.nv]), 1.0)
        return np.r_[q, s[self.nq :] + dx[self.nv : self.nx]]

    def diff(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        dq = np.empty(self.nv)
        qa, qb = np.ascontiguousarray(a[: self.nq]), np.ascontiguousarray(b[: self.nq])
        mujoco.mj_differentiatePos(self.m, dq, 1.0, qb, qa)
        return np.r_[dq, a[self.nq :] - b[self.nq :]]

    def _set(self, s: np.ndarray) -> None:
        d, nq, nv = self.d, self.nq, self.nv
        d.qpos[:], d.qvel[:], d.act[:] = s[:nq], s[nq : nq + nv], s[nq + nv :]

    def _get(self) -> np.ndarray:
        return np.r_[self.d.qpos, self.d.qvel, self.d.act]

    # -- the applied force
    def force(self, s: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """(6,) world wrench at the body's CoM for state ``s``: the rotor drag and the estimated wrench."""
        qa, va, nq = self.qa, self.va, self.nq
        R = _quat_mat(s[qa + 3 : qa + 7])
        out = np.zeros(6)
        if self.D is not None:
            wb = self.D @ np.r_[R.T @ s[nq + va : nq + va + 3], s[nq + va + 3 : nq + va + 6]]
            out += np.r_[R @ wb[:3], R @ wb[3:]]
        if self.n_dist:
            f, tau = dist[:3], dist[3:6]
            self._set(s)
            mujoco.mj_kinematics(self.m, self.d)
            mujoco.mj_comPos(self.m, self.d)
            r = self.d.subtree_com[self.body] - self.d.xipos[self.body]  # the vehicle's CoM from the body's
            out += np.r_[f, R @ tau + np.cross(r, f)]
        return out

    # -- prediction and sensors
    def step(self, s: np.ndarray, u: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One control step from ``s`` with command ``u``: the next state and the force of its last physics step."""
        d = self.d
        x = np.array(s)
        for _ in range(self.nsub):
            f = self.force(x, dist)
            self._set(x)
            d.ctrl[:] = u
            d.xfrc_applied[:] = 0.0
            d.xfrc_applied[self.body] = f
            mujoco.mj_step(self.m, d)
            x = self._get()
        return x, f

    def sensors(self, s: np.ndarray, dist: np.ndarray, held: np.ndarray) -> np.ndarray:
        """``sensordata`` at ``s`` with ``held`` in ``xfrc_applied``, plus the estimated IMU biases."""
        d = self.d
        self._set(s)
        d.xfrc_applied[:] = 0.0
        d.xfrc_applied[self.body] = held
        mujoco.mj_forward(self.m, d)
        h = np.array(d.sensordata)
        if self._accel_site is not None:
            self.site_xmat = np.array(d.site_xmat[self._accel_site]).reshape(3, 3)
        if self.n_bias:
            h[self.rows_imu] += dist[self.n_dist : self.n_dist + 6]
        return h

    def _one_step(self, s: np.ndarray, u: np.ndarray, xfrc: np.ndarray) -> np.ndarray:
        """One physics step from ``s`` with ``xfrc`` held in ``xfrc_applied`` (as ``mjd_transitionFD`` holds it)."""
        self._set(s)
        self.d.ctrl[:] = u
        self.d.xfrc_applied[:] = 0.0
        self.d.xfrc_applied[self.body] = xfrc
        mujoco.mj_step(self.m, self.d)
        return self._get()

    def linearize(self, s: np.ndarray, u: np.ndarray, dist: np.ndarray, held: np.ndarray, need_c: bool) -> None:
        """``A`` of one control step and (``need_c``) the sensor Jacobian ``C`` at the prior ``s``, by differences."""
        nx, nv, ne, eps, nd = self.nx, self.nv, self.ne, self.eps, self.n_dist
        A1 = np.eye(ne)
        y0 = self._one_step(s, u, held)
        h0 = self.sensors(s, dist, held)
        e = np.zeros(nx)
        for j in range(nx):
            e[:] = 0.0
            e[j] = eps
            sj = self.add(s, e)
            A1[:nx, j] = self.diff(self._one_step(sj, u, held), y0) / eps
            if need_c:
                self.C[:, j] = (self.sensors(sj, dist, held) - h0) / eps
        if self.D is not None:
            # The drag's dependence on the state, which a difference with the force held cannot see: its NumPy
            # Jacobian (tests/oracles/drag.py) at the prior; semi-implicit Euler puts h qacc in the velocity rows
            # and h^2 qacc in the position rows.
            self.sensors(s, dist, held)  # qM at the prior
            X = drag_jacobian(self.plant, self.d, frozen_seen=True)
            h = self.m.opt.timestep
            A1[nv : 2 * nv, :nx] += h * X
            A1[:nv, :nx] += h * h * X
        ew = 1e-3  # [N, N m] the wrench acts linearly on qacc: a larger step, less round-off
        for j in range(nd):  # the wrench added to the held force: in the step, and in what the sensors see
            dd = np.array(dist)
            dd[j] += ew
            dh = self.force(s, dd) - self.force(s, dist)
            A1[:nx, nx + j] = self.diff(self._one_step(s, u, held + dh), y0) / ew
            if need_c:
                self.C[:, nx + j] = (self.sensors(s, dist, held + dh) - h0) / ew
        if need_c and self.n_bias:
            self.C[:, nx + nd :] = 0.0
            for i, r in enumerate(self.rows_imu):
                self.C[r, nx + nd + i] = 1.0
        self.A[:] = np.linalg.matrix_power(A1, self.nsub)


_MODELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def oracle_model(ekf: EKF) -> OracleModel:
    """The oracle's model of ``ekf`` (built once per filter)."""
    if ekf not in _MODELS:
        _MODELS[ekf] = OracleModel(ekf)
    return _MODELS[ekf]


def _held(ekf: EKF) -> np.ndarray:
    """The force the last prediction left applied (its last physics step's drag and wrench), which the prior's
    sensors see: where the filter's data holds it (the oracle's own prediction writes it there too)."""
    return np.array(ekf.d.xfrc_applied[ekf.plant.body_id])


def _jacobian_distance_reference(ekf: EKF) -> float:
    """:func:`quadmj.estimation.jacobians.jacobian_distance` in NumPy: attitude angle [rad], body-rate and velocity
    changes over 10, other joints, each actuator's force change over its range."""
    e, ip = ekf.pack, ekf.pack.ip
    nq = int(ip[stages.EkfI.NQ])
    qa, va = int(ip[stages.EkfI.QPOS_ADR]), int(ip[stages.EkfI.DOF_ADR])
    x, x0 = np.asarray(ekf.x), e.lin_x
    dot = abs(float(x[qa + 3 : qa + 7] @ x0[qa + 3 : qa + 7]))
    parts = [2.0 * np.arccos(min(1.0, dot)), 0.1 * np.linalg.norm(x[nq + va : nq + va + 3] - x0[nq + va : nq + va + 3]),
             0.1 * np.linalg.norm(x[nq + va + 3 : nq + va + 6] - x0[nq + va + 3 : nq + va + 6])]  # fmt: skip
    other_q = np.r_[0:qa, qa + 7 : nq]
    other_v = nq + np.r_[0:va, va + 6 : int(ip[stages.EkfI.NV])]
    parts += list(np.abs(x[other_q] - x0[other_q])) + list(0.1 * np.abs(x[other_v] - x0[other_v]))
    parts += list(np.abs(np.asarray(ekf.d.actuator_force) - e.lin_f) * e.f_scale)
    return float(max(parts))


def _jacobian_due_reference(ekf: EKF, k: int) -> bool:
    """The re-use rule (:func:`quadmj.estimation.jacobians.jacobian_distance`): the fixed schedule's refresh, or a
    prior farther than ``ekf.jacobian_tol`` from the last Jacobian's point, a contact at the last one, or the wrench's
    fast adaptive level above 0."""
    cnt, ip, tol = ekf.pack.cnt, ekf.pack.ip, float(ekf.pack.fp[stages.EkfF.JAC_TOL])
    if k == 0 or k - cnt[stages.CNT_LIN_K] >= ip[stages.EkfI.JACOBIAN_EVERY]:
        return True
    if tol <= 0.0:
        return False
    if cnt[stages.CNT_POS_DEP] or ekf.pack.adapt[stages.EkfAdapt.FAST_LEVEL] > 0.0:  # a contact; a maneuver
        return True
    return _jacobian_distance_reference(ekf) > tol


def linearize_reference(ekf: EKF, u: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The prior's predicted sensors ``h`` and, when the re-use rule says (``_jacobian_due_reference``), ``A``, ``C``.

    ``A`` is written into the filter's (the Jacobian its next prediction, compiled or the oracle's, uses) and the
    linearization counter advances as the filter's does. ``u``: the command the Jacobian is taken at (the last
    one, which is what the filter's data holds; the dynamics are affine in it, so it changes ``A`` only through
    the rotor lag's clamping).
    """
    om = oracle_model(ekf)
    cnt, ip = ekf.pack.cnt, ekf.pack.ip
    held = _held(ekf)
    u = np.array(ekf.d.ctrl) if u is None else u
    k = int(cnt[stages.CNT_K])
    if _jacobian_due_reference(ekf, k):
        ekf.pack.lin_x[:] = ekf.x
        ekf.pack.lin_f[:] = ekf.d.actuator_force
        om.linearize(ekf.x, u, ekf.dist, held, ekf.suite == SensorSuite.IMU_MOCAP)
        ekf.pack.A[:] = om.A
        cnt[stages.CNT_LIN_K] = k
        cnt[stages.CNT_REFRESHES] += 1
        nv, va, nx = ekf.plant.model.nv, int(ip[stages.EkfI.DOF_ADR]), ekf.plant.nx
        cnt[stages.CNT_POS_DEP] = int(np.abs(om.A[nv:nx, va : va + 3]).max() > 1e-6)
    cnt[stages.CNT_K] += 1
    return om.sensors(ekf.x, ekf.dist, held), om.C


def update_reference(ekf: EKF, meas: Measurement) -> UpdateStats:
    """:meth:`quadmj.estimation.EKF.update` in plain NumPy (slow; the oracle of the compiled stage).

    The whole configuration space of the stage: per-group chi-square gates, the stale-sample refusal (a
    motion-capture sample equal to the bit to the previous one), the gate timeout (a group rejected for
    ``timeout`` consecutive samples reopens by inflating P so that its NIS falls to its degrees of freedom),
    and the parameter states (disturbance, IMU biases) corrected with the vehicle's.
    """
    h_pred, C = linearize_reference(ekf)
    om = oracle_model(ekf)
    cnt, ip = ekf.pack.cnt, ekf.pack.ip
    P = ekf.P
    groups = []  # (name, H, nu, R, gate)
    stale = 0
    if ekf.suite == SensorSuite.IMU_MOCAP:
        if not meas.has_imu:
            return UpdateStats(np.nan, 0, 0)
        has_mocap = meas.has_mocap
        if has_mocap:
            last_p, last_q = ekf.pack.last_mp, ekf.pack.last_mq
            if np.array_equal(meas.mocap_pos, last_p) and np.array_equal(meas.mocap_quat, last_q):
                has_mocap, stale = False, 1
            else:
                last_p[:], last_q[:] = meas.mocap_pos, meas.mocap_quat
        if has_mocap:  # the test for a sensor error acts on the prior first
            bias_test_reference(ekf, P, C, h_pred, meas.mocap_pos, om.site_xmat)
        groups = _imu_mocap_groups(ekf, C, h_pred, meas.imu,
                                   (meas.mocap_pos, meas.mocap_quat) if has_mocap else None)  # fmt: skip
    elif meas.has_full:
        groups.append(("full", np.eye(om.nx, om.ne), om.diff(meas.full, ekf.x), ekf.R_full, ekf.gate_full))
    else:
        return UpdateStats(np.nan, 0, 0)
    dx, nis, dof, group_nis, group_rej = _fuse_groups(P, groups)
    rejected = sum(group_rej.values())
    cnt[stages.CNT_STALE] += stale
    cnt[stages.CNT_REJECTED] += rejected + stale
    if dof:
        ekf.x[:] = om.add(ekf.x, dx[: om.nx])
        ekf.dist += dx[om.nx :]
    if ekf.suite == SensorSuite.IMU_MOCAP:
        adapt_reference(ekf, group_nis["imu"])
        # Gate timeouts: consecutive rejections per group; at the timeout, inflate P by the group's NIS / dof.
        for name, c, timeout in (("imu", stages.CNT_REJ_IMU, stages.EkfI.TIMEOUT_IMU),
                                 ("mocap", stages.CNT_REJ_MOCAP, stages.EkfI.TIMEOUT_MOCAP)):  # fmt: skip
            if name not in group_nis:
                continue
            cnt[c] = cnt[c] + 1 if group_rej[name] else 0
            if ip[timeout] > 0 and cnt[c] >= ip[timeout]:
                g = group_nis[name]
                if np.isfinite(g) and g > 6:
                    P *= g / 6
                cnt[stages.CNT_GATE_RESETS] += 1
                cnt[c] = 0
    elif "full" in group_nis:  # the full state's one group: the same timeout, counted where the motion capture's is
        c = stages.CNT_REJ_MOCAP
        cnt[c] = cnt[c] + 1 if group_rej["full"] else 0
        if ip[stages.EkfI.TIMEOUT_MOCAP] > 0 and cnt[c] >= ip[stages.EkfI.TIMEOUT_MOCAP]:
            g, n = group_nis["full"], om.nx
            if np.isfinite(g) and g > n:
                P *= g / n
            cnt[stages.CNT_GATE_RESETS] += 1
            cnt[c] = 0
    return UpdateStats(nis, dof, rejected + stale)


def adapt_reference(ekf: EKF, nis_imu: float) -> None:
    """The wrench's adjustable-level process noise (production: ``adapt.adapt_wrench_noise``), from its docstring.

    The IMU's NIS per degree of freedom, capped, in a fading mean; the level ``clip(mean / threshold - 1, 0, 1)``
    sets the parameter diagonal of ``Q`` to ``q_base + level q_adapt + drift q_drift``, where the drift level
    integrates the slow mean's relative excess over its threshold, clipped to [0, 1].
    """
    if not np.isfinite(nis_imu):
        return
    pk, F, A = ekf.pack, stages.EkfF, stages.EkfAdapt
    if ekf.n_dist and pk.adapt[A.CUSUM] == 0:  # the force's slow mean, held while the bias test's CUSUM is above 0
        r = pk.fp[F.FBAR_KEEP]
        pk.adapt[A.FBAR_X : A.FBAR_Z + 1] = r * pk.adapt[A.FBAR_X : A.FBAR_Z + 1] + (1 - r) * ekf.dist[:3]
    keep, thr, cap = pk.fp[F.ADAPT_KEEP], pk.fp[F.ADAPT_NIS], pk.fp[F.ADAPT_CAP]
    x = min(nis_imu, cap) / 6
    pk.adapt[A.FAST_MEAN] = keep * pk.adapt[A.FAST_MEAN] + (1 - keep) * x
    level = float(np.clip(pk.adapt[A.FAST_MEAN] / thr - 1, 0, 1))
    pk.adapt[A.FAST_LEVEL] = level
    pk.adapt[A.FAST_STEPS] += level > 0
    slow = pk.fp[F.DRIFT_KEEP]
    pk.adapt[A.SLOW_MEAN] = slow * pk.adapt[A.SLOW_MEAN] + (1 - slow) * x
    if pk.fp[F.DRIFT_ON] > 0 and level == 0:  # held while the fast level acts
        excess = pk.adapt[A.SLOW_MEAN] / pk.fp[F.DRIFT_NIS] - 1
        pk.adapt[A.DRIFT_LEVEL] = float(np.clip(pk.adapt[A.DRIFT_LEVEL] + pk.fp[F.DRIFT_RATE] * excess, 0, 1))
    pk.adapt[A.DRIFT_STEPS] += pk.adapt[A.DRIFT_LEVEL] > 0
    nx = ekf.plant.nx
    idx = np.arange(nx, ekf.nx_filter)
    pk.Q[idx, idx] = pk.q_base + level * pk.q_adapt + pk.adapt[A.DRIFT_LEVEL] * pk.q_drift


def bias_test_reference(
    ekf: EKF, P: np.ndarray, C: np.ndarray, h: np.ndarray, mocap_pos: np.ndarray, R_ws: np.ndarray
) -> None:
    """The test for a sensor error that appeared in flight (production: ``adapt.bias_test``), from its docstring.

    ``df`` = force estimate less its slow mean; counted while ``|df|^2 > 9`` times the force's mean variance;
    ``z = -(nu . df) / sqrt(df' (C_p P C_p' + R_p) df)``; CUSUM ``g = max(0, g + z - k)``; at ``g > h`` with the fast
    level at 0, ``P`` gains three independent rank-one terms — the jump ``[-df (force), R_SW' df / m (accelerometer
    bias)]``, the velocity ``-df T / m`` and the position ``-df T^2 / 2m`` (``T``: the samples since ``df`` became
    significant, times the motion capture's period) — and ``g`` and ``T`` restart. ``R_ws``: the accelerometer
    site's world rotation at the prior.
    """
    pk, F, I, A = ekf.pack, stages.EkfF, stages.EkfI, stages.EkfAdapt
    if not (ekf.n_dist and ekf.n_imu_bias):
        return
    a, nx = pk.adapt, ekf.plant.nx
    df = ekf.dist[:3] - a[A.FBAR_X : A.FBAR_Z + 1]
    if not df @ df > 9 * np.trace(P[nx : nx + 3, nx : nx + 3]) / 3:
        a[A.SINCE] = 0.0
        return
    a[A.SINCE] += 1
    Cp = C[ekf.rows_mp]
    S = Cp @ P @ Cp.T + ekf.R_mocap[:3, :3]
    z = -((mocap_pos - h[ekf.rows_mp]) @ df) / np.sqrt(df @ S @ df)
    a[A.CUSUM] = max(0.0, a[A.CUSUM] + z - pk.fp[F.BIAS_K])
    if a[A.CUSUM] <= pk.fp[F.BIAS_H] or a[A.FAST_LEVEL] > 0:
        return
    m, T = pk.fp[F.MASS], a[A.SINCE] * pk.fp[F.MOCAP_DT]
    b0 = nx + pk.ip[I.N_WRENCH] + 3
    jump = np.zeros(P.shape[0])
    jump[nx : nx + 3] = -df
    jump[b0 : b0 + 3] = R_ws.T @ df / m
    vel = np.zeros(P.shape[0])
    vel[6:9] = -df / m * T
    pos = np.zeros(P.shape[0])
    pos[0:3] = -0.5 * df / m * T * T
    P += np.outer(jump, jump) + np.outer(vel, vel) + np.outer(pos, pos)
    a[A.CUSUM] = 0.0
    a[A.ALARMS] += 1
    a[A.SINCE] = 0.0


def _fuse_groups(P: np.ndarray, groups: list) -> tuple[np.ndarray, float, int, dict, dict]:
    """Gate each group ``(name, H, nu, R, gate)`` on its own NIS, fuse the accepted ones in one update (P in place).

    Returns the correction ``dx`` (zero when nothing was accepted), the fused NIS (NaN then) and its degrees of
    freedom, and each group's NIS against the prior and whether it was rejected.
    """
    accepted, group_nis, group_rej = [], {}, {}
    for name, H, nu, R, gate in groups:
        S = H @ P @ H.T + R
        nis = float(nu @ np.linalg.solve(S, nu))
        group_nis[name] = nis
        group_rej[name] = not np.isfinite(nis) or nis > gate
        if not group_rej[name]:
            accepted.append((H, nu, R))
    if not accepted:
        return np.zeros(P.shape[0]), np.nan, 0, group_nis, group_rej
    H = np.vstack([a[0] for a in accepted])
    nu = np.concatenate([a[1] for a in accepted])
    R = _blockdiag([a[2] for a in accepted])
    PHt = P @ H.T
    S = H @ PHt + R
    K = np.linalg.solve(S, PHt.T).T
    P_new = P - K @ S @ K.T
    P[:] = 0.5 * (P_new + P_new.T)  # in place: the compiled stages hold this array
    return K @ nu, float(nu @ np.linalg.solve(S, nu)), len(nu), group_nis, group_rej


def _imu_mocap_groups(ekf: EKF, C: np.ndarray, h_pred: np.ndarray, imu: np.ndarray, mocap: tuple | None) -> list:
    """The IMU group (and the motion capture's, ``mocap = (pos, quat)``) of the imu-mocap suite at a prior."""
    groups = [("imu", C[ekf.rows_imu], imu - h_pred[ekf.rows_imu], ekf.R_imu, ekf.gate_imu)]
    if mocap is not None:
        nu = np.empty(6)
        nu[:3] = mocap[0] - h_pred[ekf.rows_mp]
        nu[3:] = _quat_log(_quat_conj_mul(h_pred[ekf.sl_mq], mocap[1]))
        groups.append(("mocap", np.vstack([C[ekf.rows_mp], oracle_model(ekf).H_att]), nu, ekf.R_mocap,
                       ekf.gate_mocap))  # fmt: skip
    return groups


class DelayedFusionReference:
    """Late motion capture fused at its own time, in NumPy: the oracle of the compiled delayed-fusion update.

    Drives an :class:`EKF` built *without* delayed fusion (its compiled stages only linearize and predict) and
    keeps its own history of the last ``latency`` steps in Python. A sample delivered at step ``k`` was taken at
    ``s = k - latency``: the prior covariance of step ``s`` is restored and the sample fused with that step's IMU
    reading; the change of the posterior is carried to step ``k`` through the stored Jacobians (the covariance
    exactly, the mean to first order), each step's stored IMU reading re-fused; then step ``k``'s IMU reading.
    The IMU's gate-timeout inflations are replayed where they happened; the motion capture's gate counts at the
    sample's step. Call :meth:`update` and :meth:`predict` once per control step, in order.
    """

    def __init__(self, ekf: EKF, latency: int) -> None:
        assert ekf.latency == 0 and latency > 0
        self.ekf, self.lat, self.k = ekf, latency, 0
        self.hist: dict[int, dict] = {}

    def update(self, meas: Measurement) -> UpdateStats:
        """The step's update: a late sample (if any) at its own step, then this step's IMU reading."""
        e, k, lat = self.ekf, self.k, self.lat
        cnt, ip = e.pack.cnt, e.pack.ip
        stale = 0
        has_mocap = meas.has_mocap
        if has_mocap:
            last_p, last_q = e.pack.last_mp, e.pack.last_mq
            if np.array_equal(meas.mocap_pos, last_p) and np.array_equal(meas.mocap_quat, last_q):
                has_mocap, stale = False, 1
            else:
                last_p[:], last_q[:] = meas.mocap_pos, meas.mocap_quat
        share = (0.0, 0, 0)
        if has_mocap and k >= lat and self.hist[k - lat]["has_imu"]:
            oracle_model(e).sensors(e.x, e.dist, _held(e))  # the bias test reads the site's rotation at arrival
            share = self._fuse_late(meas.mocap_pos.copy(), meas.mocap_quat.copy())
        h_pred, C = linearize_reference(e)
        h = {"P": e.P.copy(), "h": h_pred.copy(), "C": C.copy(), "A": e.A.copy(), "imu": meas.imu.copy(),
             "has_imu": meas.has_imu, "dx": np.zeros(e.nx_filter), "f": 1.0, "Q": e.pack.Q.copy()}  # fmt: skip
        self.hist[k] = h
        self.hist.pop(k - lat, None)
        self.k += 1
        cnt[stages.CNT_STALE] += stale
        if not meas.has_imu:
            cnt[stages.CNT_REJECTED] += share[2] + stale
            return UpdateStats(share[0] if share[1] else np.nan, share[1], share[2] + stale)
        groups = _imu_mocap_groups(e, C, h_pred, meas.imu, None)
        dx, nis, dof, group_nis, group_rej = _fuse_groups(e.P, groups)
        nx = oracle_model(e).nx
        e.x[:] = oracle_model(e).add(e.x, dx[:nx])
        e.dist += dx[nx:]
        h["dx"] = dx
        rejected = int(group_rej["imu"]) + share[2] + stale
        cnt[stages.CNT_REJECTED] += rejected
        adapt_reference(e, group_nis["imu"])
        h["Q"] = e.pack.Q.copy()  # what this step's prediction uses (a re-propagation predicts with it)
        c = stages.CNT_REJ_IMU
        cnt[c] = cnt[c] + 1 if group_rej["imu"] else 0
        if ip[stages.EkfI.TIMEOUT_IMU] > 0 and cnt[c] >= ip[stages.EkfI.TIMEOUT_IMU]:
            g = group_nis["imu"]
            if np.isfinite(g) and g > 6:
                h["f"] = g / 6
                e.P[:] *= h["f"]
            cnt[stages.CNT_GATE_RESETS] += 1
            cnt[c] = 0
        dof_all = dof + share[1]
        nis_all = (nis if dof else 0.0) + share[0] if dof_all else np.nan
        return UpdateStats(nis_all, dof_all, rejected)

    def predict(self, u: np.ndarray) -> None:
        """The oracle's prediction: the mean by its own ``mj_step`` (:meth:`OracleModel.step`), ``P <- A P A' + Q``.

        The command and the last physics step's force go where the filter's data holds them (the next update's
        Jacobian is taken at that command; its sensors see that force).
        """
        e = self.ekf
        om = oracle_model(e)
        x, f = om.step(e.x, u, e.dist)
        e.x[:] = x
        e.d.xfrc_applied[e.plant.body_id] = f
        e.d.ctrl[:] = u
        P = e.A @ e.P @ e.A.T + e.pack.Q
        e.P[:] = 0.5 * (P + P.T)

    def _fuse_late(self, pos: np.ndarray, quat: np.ndarray) -> tuple[float, int, int]:
        e, k, lat = self.ekf, self.k, self.lat
        cnt, ip = e.pack.cnt, e.pack.ip
        om = oracle_model(e)
        nx = om.nx
        s = k - lat
        hs = self.hist[s]
        P = hs["P"].copy()
        bias_test_reference(e, P, hs["C"], hs["h"], pos, om.site_xmat)
        dx, nis, dof, group_nis, group_rej = _fuse_groups(P, _imu_mocap_groups(e, hs["C"], hs["h"], hs["imu"],
                                                                               (pos, quat)))  # fmt: skip
        dp = dx - hs["dx"]
        P *= hs["f"]
        share = (nis - (0.0 if group_rej["imu"] else group_nis["imu"]), 6, 0) if not group_rej["mocap"] else (0.0, 0, 1)
        c = stages.CNT_REJ_MOCAP
        cnt[c] = cnt[c] + 1 if group_rej["mocap"] else 0
        if ip[stages.EkfI.TIMEOUT_MOCAP] > 0 and cnt[c] >= ip[stages.EkfI.TIMEOUT_MOCAP]:
            g = group_nis["mocap"]
            if np.isfinite(g) and g > 6:
                P *= g / 6
            cnt[stages.CNT_GATE_RESETS] += 1
            cnt[c] = 0
        for i in range(s + 1, k + 1):
            A = self.hist[i - 1]["A"]
            P = A @ P @ A.T + self.hist[i - 1]["Q"]
            P = 0.5 * (P + P.T)
            dm = A @ dp
            if i == k:
                break
            hi = self.hist[i]
            hi["P"] = P.copy()
            hi["h"] = hi["h"] + hi["C"] @ dm
            dp = dm
            if hi["has_imu"]:
                dx, *_ = _fuse_groups(P, _imu_mocap_groups(e, hi["C"], hi["h"], hi["imu"], None))
                dp = dm + dx - hi["dx"]
                hi["dx"] = dx
            P *= hi["f"]
        e.x[:] = om.add(e.x, dm[:nx])  # the current prior, corrected (its sensors: the step's linearization)
        e.dist += dm[nx:]
        e.P[:] = P
        return share


def _blockdiag(blocks: list[np.ndarray]) -> np.ndarray:
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    i = 0
    for b in blocks:
        k = b.shape[0]
        out[i : i + k, i : i + k] = b
        i += k
    return out


def _quat_conj_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``conj(a) * b`` for (w, x, y, z) quaternions: the rotation from a to b in a's frame."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw + ax * bx + ay * by + az * bz,
            aw * bx - ax * bw - ay * bz + az * by,
            aw * by + ax * bz - ay * bw - az * bx,
            aw * bz - ax * by + ay * bx - az * bw,
        ]
    )
