"""Extended Kalman filter whose prediction is MuJoCo itself.

The seed's EKF (its eqs. 17-22) propagated the state with the nonlinear model but its covariance with
the hover linearization only. Here:

- prediction ``x_{k+1|k} = f(x_{k|k}, u_k)`` is ``mj_step`` of the estimator's own MjData, started
  from the estimate with the commanded input and the model's rotor drag (seed eq. 17);
- the covariance ``Sigma_{k+1|k} = A_k Sigma_{k|k} A_k' + G Sigma_w G'`` (seed eq. 18) uses a fresh
  finite-difference Jacobian ``A_k`` from ``mjd_transitionFD`` at the estimate, every step by default;
- the error state lives in the tangent space (body-frame rotation vector for attitude), so the update
  ``x_{k|k} = x_{k|k-1} (+) Gamma_k nu_k`` (seed eqs. 20-22) never leaves the unit quaternions;
- measurement Jacobians come from the same ``mjd_transitionFD`` call (its sensor outputs), except the
  attitude residual, which is a rotation vector with an exact identity Jacobian;
- each measurement group (IMU, motion capture, full state) passes an innovation (NIS) gate first;
- a late motion-capture sample (``sensors.mocap_latency``) is fused at the step it was taken, by re-propagating
  the steps since from stored priors (:mod:`quadmj.estimation.stages`).

The estimator sees measurements and commands only — never the true MjData (see the signatures).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from quadmj.chisq import chi2_ppf
from quadmj.config import EKFConfig, NoiseConfig, SensorConfig, SensorSuite
from quadmj.estimation import stages
from quadmj.estimation.pack import late_work
from quadmj.jitcache import table
from quadmj.plant import Plant
from quadmj.plant.compiled import mj_view
from quadmj.plant.linearize import Linearizer
from quadmj.sensors import Measurement, SensorModel, SuiteCode, latency_steps

__all__ = ["EKF", "UpdateStats", "process_noise", "process_sigmas", "quat_log"]


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a unit quaternion (w, x, y, z), on the short arc."""
    w = q[0]
    v = q[1:]
    if w < 0:
        w, v = -w, -v
    s = np.sqrt(v @ v)
    if s < 1e-12:
        return 2.0 * v
    return (2.0 * np.arctan2(s, w) / s) * v


def _sensor_site(m: mujoco.MjModel, adr: int) -> int:
    """The site of the sensor whose data starts at ``adr`` in ``sensordata``."""
    return int(m.sensor_objid[m.sensor_adr.tolist().index(adr)])


def _force_scale(m: mujoco.MjModel) -> np.ndarray:
    """(nu,) 1 / each actuator's force range (``|gain| x`` its control range; 1 where that is not finite or 0)."""
    span = np.abs(m.actuator_gainprm[:, 0]) * (m.actuator_ctrlrange[:, 1] - m.actuator_ctrlrange[:, 0])
    ok = (m.actuator_ctrllimited != 0) & np.isfinite(span) & (span > 0)
    return np.where(ok, 1.0 / np.where(ok, span, 1.0), 1.0)


def _site_rot(m: mujoco.MjModel, site: int) -> np.ndarray:
    """(3, 3) rotation of a site's frame in its body's (``site_quat``)."""
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, m.site_quat[site])
    return R.reshape(3, 3)


def process_sigmas(plant: Plant, noise: NoiseConfig) -> tuple[float, float]:
    """Process-noise 1-sigmas ``(force [N], torque [N m])`` on this airframe.

    A fraction of the airframe's weight and of its roll/pitch torque authority
    (``noise.force_frac`` / ``noise.torque_frac``), or the absolute ``noise.force_sigma`` /
    ``noise.torque_sigma`` where those are > 0.
    """
    weight = plant.mass * float(np.linalg.norm(plant.gravity))
    f = noise.force_sigma if noise.force_sigma > 0 else noise.force_frac * weight
    t = noise.torque_sigma if noise.torque_sigma > 0 else noise.torque_frac * plant.torque_authority
    return float(f), float(t)


def process_noise(plant: Plant, noise: NoiseConfig, dt: float, scale: float = 1.0, floor: float = 0.0) -> np.ndarray:
    """Discrete process-noise covariance ``G Sigma_w G'`` (nx, nx) of the injected disturbances.

    White force (world), torque (body) and rotor-command noise held over one control step ``dt``; with
    semi-implicit Euler a velocity kick ``dv`` also moves the position by ``dt dv`` in the same step.
    """
    nx = plant.nx
    G = np.zeros((nx, 9))
    m = plant.mass
    Iinv = np.linalg.inv(plant.inertia)
    G[6:9, 0:3] = np.eye(3) * dt / m
    G[0:3, 0:3] = np.eye(3) * dt * dt / m
    G[9:12, 3:6] = Iinv * dt
    G[3:6, 3:6] = Iinv * dt * dt
    f_sig, t_sig = process_sigmas(plant, noise)
    S = np.diag(np.r_[np.full(3, f_sig**2), np.full(3, t_sig**2), np.zeros(3)])
    Q = G @ S @ G.T
    # Rotor-command noise [N], in each actuator's control units: through the lag into the activation
    # states, and for actuators without dynamics straight into the body wrench (at level attitude).
    sig = noise.rotor_sigma * plant.ctrl_per_newton
    tau = plant.act_tau
    keep = np.where(tau > 0, 1.0 - np.exp(-dt / np.where(tau > 0, tau, 1.0)), 1.0)
    Q[12:, 12:] += np.diag((sig[plant.act_ids] * keep) ** 2)
    direct = np.setdiff1d(np.arange(plant.nu), plant.act_ids)
    if len(direct):
        W = plant.wrench_map[:, direct] * sig[direct]
        Gu = np.zeros((nx, len(direct)))
        Gu[6:9] = W[:3] * dt / m
        Gu[0:3] = W[:3] * dt * dt / m
        Gu[9:12] = Iinv @ W[3:] * dt
        Gu[3:6] = Iinv @ W[3:] * dt * dt
        Q += Gu @ Gu.T
    Q *= scale
    Q[np.diag_indices(nx)] += floor
    return Q


@dataclass
class UpdateStats:
    """Outcome of one measurement update.

    Attributes
    ----------
    nis : float
        Normalized innovation squared of the accepted measurements (NaN if none).
    dof : int
        Its degrees of freedom (number of accepted scalar measurements).
    rejected : int
        Measurement groups the gate rejected this step.
    """

    nis: float
    dof: int
    rejected: int


class EKF:
    """Error-state EKF on the MuJoCo model.

    Parameters
    ----------
    plant : Plant
        The model the filter believes (the same MJCF as the truth; different MjData).
    x0 : numpy.ndarray
        (ns,) initial estimate, full state.
    sensors : SensorConfig
        Suite and noise levels (the filter's measurement noise R).
    noise : NoiseConfig
        Injected process noise (the filter's Sigma_w).
    cfg : EKFConfig
        Filter options (P0 = sigma0 I, gate, Jacobian refresh period).
    dt : float
        Control step [s].
    nsub : int
        Physics steps per control step.
    bias_prior : tuple of numpy.ndarray, optional
        ``(mean (6,), cov (6, 6))`` of the IMU biases ``[gyro (rad/s), accelerometer (m/s^2)]`` in their sensor
        frames, from the pre-flight alignment (:func:`quadmj.estimation.align.static_alignment`); replaces the
        zero-mean priors ``ekf.gyro_bias_sigma0`` / ``ekf.accel_bias_sigma0`` when the filter carries the biases.
    """

    def __init__(
        self, plant: Plant, x0: np.ndarray, sensors: SensorConfig, noise: NoiseConfig, cfg: EKFConfig,
        dt: float, nsub: int = 1, bias_prior: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:  # fmt: skip
        self.plant = plant
        self.m = plant.model
        self.nsub = nsub
        self.suite = sensors.suite
        self.x = np.array(x0, dtype=float)
        self._init_states(noise, cfg, dt, bias_prior)
        self._init_adaptive(sensors, cfg, dt)
        self.d = plant.make_data(self.x)
        # The Linearizer adds the rotor drag's damping that mjd_transitionFD cannot see (without it P is too
        # large on the damped velocity and yaw-rate states).
        self.lin = Linearizer(plant)
        self.every = cfg.jacobian_every
        self.jac_tol = cfg.jacobian_tol
        self._out = np.zeros(3)
        self.gate_prob = cfg.nis_gate
        self._init_measurements(sensors, noise)
        self._init_timeouts(sensors, cfg, dt)
        # Late motion capture fused at its own time: the steps of history kept (0: a sample is fused on arrival,
        # also when it is late and ekf.delayed_fusion is off).
        self.latency = latency_steps(sensors, dt) if cfg.delayed_fusion else 0
        self.pack = self._make_pack()
        if self.n_imu_bias:  # a bias adds to its reading: identity columns, constant
            for i, r in enumerate(self.rows_imu):
                self.pack.H_sens[r, plant.nx + self.n_dist + i] = 1.0
        # The first prior's sensor outputs with the rotor drag of its state, as every later prior's (the prediction
        # leaves its last sub-step's drag in xfrc_applied): without it the first accelerometer innovation is the
        # drag force itself (0.5 m/s^2 at the helix's start speed), which an accelerometer-bias state would take.
        plant.apply_drag(self.d)
        stages.ekf_prior_sensors(self.pack)

    def _init_states(
        self, noise: NoiseConfig, cfg: EKFConfig, dt: float, bias_prior: tuple[np.ndarray, np.ndarray] | None
    ) -> None:
        """The error state's layout, its prior ``P`` and process noise ``Q`` (with the adaptive levels' parts)."""
        plant = self.plant
        nx = plant.nx
        # Parameter states after the vehicle's, constants or random walks estimated with it:
        # - cfg.disturbance: an external wrench the model does not know (a weak rotor, wind, a payload),
        #   d = [f_W; tau_B], which the prediction applies;
        # - cfg.imu_bias: gyro and accelerometer biases in their sensor frames (imu-mocap suite only), which the
        #   predicted IMU readings include.
        self.n_dist = 6 if cfg.disturbance else 0
        self.n_imu_bias = 6 if cfg.imu_bias and self.suite == SensorSuite.IMU_MOCAP else 0
        n_par = self.n_dist + self.n_imu_bias
        self.dist = np.zeros(n_par)  # [wrench (n_dist), gyro bias, accel bias (n_imu_bias)]
        ne = nx + n_par
        self.nx_filter = ne
        self.P = cfg.sigma0 * np.eye(ne)
        self.Q = np.zeros((ne, ne))
        self.Q[:nx, :nx] = process_noise(plant, noise, dt, cfg.q_scale, cfg.q_floor)
        sig0, rw = [], []
        weight = plant.mass * float(np.linalg.norm(plant.gravity))
        if self.n_dist:
            # priors scaled to the airframe: a fixed force prior is a far larger fraction of a light airframe's
            # weight, whose start-up then takes its accelerometer noise for a force
            f0 = cfg.dist_force_sigma0 if cfg.dist_force_sigma0 > 0 else cfg.dist_force_sigma0_frac * weight
            auth = plant.torque_authority
            t0 = cfg.dist_torque_sigma0 if cfg.dist_torque_sigma0 > 0 else cfg.dist_torque_sigma0_frac * auth
            sig0 += [f0] * 3 + [t0] * 3
            rw += [cfg.dist_force_rw] * 3 + [cfg.dist_torque_rw] * 3
        if self.n_imu_bias:
            sig0 += [cfg.gyro_bias_sigma0] * 3 + [cfg.accel_bias_sigma0] * 3
            rw += [cfg.gyro_bias_rw] * 3 + [cfg.accel_bias_rw] * 3
        # The wrench's adjustable-level process noise (adapt.adapt_wrench_noise): at the full level a random walk
        # of ekf.wrench_adapt_force of the weight and ekf.wrench_adapt_torque of the torque authority per sqrt(s).
        self.q_adapt = np.zeros(n_par)
        self.q_drift = np.zeros(n_par)  # the slow drift level's: the force only (a wind's drag is a force)
        if n_par:
            self.P[nx:, nx:] = np.diag(np.square(sig0))
            self.Q[nx:, nx:] = np.diag(np.square(rw) * dt)
        if self.n_imu_bias and bias_prior is not None:  # what the ground phase measured, not a zero-mean guess
            b = nx + self.n_dist
            self.dist[self.n_dist :] = bias_prior[0]
            self.P[b:, b:] = bias_prior[1]
        if self.n_dist and self.suite == SensorSuite.IMU_MOCAP:
            self.q_adapt[:3] = (cfg.wrench_adapt_force * weight) ** 2 * dt
            self.q_adapt[3:6] = (cfg.wrench_adapt_torque * plant.torque_authority) ** 2 * dt
            self.q_drift[:3] = (cfg.wrench_drift * cfg.wrench_adapt_force * weight) ** 2 * dt
        self.q_base = np.diag(self.Q)[nx:].copy()

    def _init_adaptive(self, sensors: SensorConfig, cfg: EKFConfig, dt: float) -> None:
        """The adaptive parts' settings (:mod:`quadmj.estimation.adapt`): fading memories, levels, the bias test."""
        self._adapt_cfg = (float(np.exp(-dt / cfg.wrench_adapt_tau)), cfg.wrench_adapt_nis)
        self._bias_cfg = (cfg.bias_test_k, cfg.bias_test_h, float(np.exp(-dt / cfg.bias_test_tau)))
        self._mocap_dt = 1.0 / sensors.mocap_rate if sensors.suite == SensorSuite.IMU_MOCAP else dt
        self._drift_cfg = (float(np.exp(-dt / cfg.wrench_drift_tau)), cfg.wrench_drift_nis,
                           dt / (0.1 * cfg.wrench_drift_tau), float(np.any(self.q_drift > 0)))  # fmt: skip

    def _init_measurements(self, sensors: SensorConfig, noise: NoiseConfig) -> None:
        """The suite's measurement model: sensordata rows, noise covariances ``R``, Jacobian parts and NIS gates."""
        plant, m = self.plant, self.m

        def gate(dof: int) -> float:
            return chi2_ppf(self.gate_prob, dof) if self.gate_prob < 1 else np.inf

        self.gate_imu = self.gate_mocap = self.gate_full = np.inf
        if self.suite != SensorSuite.IMU_MOCAP:
            sig = SensorModel.full_sigmas(plant, sensors)
            self.R_full = np.diag(sig**2)
            self.gate_full = gate(plant.nx)
            return
        sl = plant.sensor_slices
        self.rows_imu = np.r_[
            np.arange(sl["gyro"].start, sl["gyro"].stop), np.arange(sl["accel"].start, sl["accel"].stop)
        ]
        self.rows_mp = np.arange(sl["mocap_pos"].start, sl["mocap_pos"].stop)
        self.sl_mq = sl["mocap_quat"]
        # The accelerometer also feels the step's white force disturbance (f/m): part of its noise.
        acc_var = sensors.accel_sigma**2 + (process_sigmas(plant, noise)[0] / plant.mass) ** 2
        self.R_imu = np.diag(np.r_[np.full(3, sensors.gyro_sigma**2), np.full(3, acc_var)])
        # ... and, for actuators without dynamics, the rotor-command noise [N] straight through their force
        # (the prediction applies the commanded input): W_f sigma / m in the accelerometer's frame. Without it
        # a light airframe's accelerometer innovations are many accelerometer sigmas, all the time.
        direct = np.setdiff1d(np.arange(plant.nu), plant.act_ids)
        if len(direct):
            sig_u = noise.rotor_sigma * plant.ctrl_per_newton[direct]
            Rs = _site_rot(m, _sensor_site(m, sl["accel"].start))
            Wf = Rs.T @ plant.wrench_map[:3, direct] * sig_u / plant.mass
            self.R_imu[3:, 3:] += Wf @ Wf.T
        att = np.radians(sensors.mocap_att_sigma_deg)
        self.R_mocap = np.diag(np.r_[np.full(3, sensors.mocap_pos_sigma**2), np.full(3, att**2)])
        # The attitude residual is a rotation vector in the sensor site's frame: d(res)/d(dtheta_B) = R_SB'.
        self.H_att = np.zeros((3, self.nx_filter))
        self.H_att[:, 3:6] = _site_rot(m, _sensor_site(m, self.sl_mq.start)).T
        self.gate_imu = gate(6)
        self.gate_mocap = gate(6)

    def _init_timeouts(self, sensors: SensorConfig, cfg: EKFConfig, dt: float) -> None:
        """Gate lock-out recovery, in control steps (IMU) and motion-capture samples (0: off).

        PX4's EKF2 resets a state after a timeout of rejections: a measurement group rejected for gate_timeout
        seconds means the filter, not the sensor, is wrong — an unmodelled force (rotor loss, wind) has moved the
        truth beyond the covariance. P is then inflated so that the group's NIS falls back to its degrees of
        freedom, and the next sample is fused.
        """
        self.timeout_imu = int(round(cfg.gate_timeout / dt)) if cfg.gate_timeout > 0 else 0
        every = int(round(1.0 / (sensors.mocap_rate * dt))) if sensors.suite == SensorSuite.IMU_MOCAP else 1
        self.timeout_mocap = int(round(cfg.gate_timeout / (every * dt))) if cfg.gate_timeout > 0 else 0

    def _imu_mocap_model(self) -> stages.ImuMocapModel:
        """The IMU and motion capture's measurement model for the compiled update (zeros for the full-state suite)."""
        if self.suite != SensorSuite.IMU_MOCAP:
            z66 = np.zeros((6, 6))
            return stages.ImuMocapModel(
                rows_imu=np.zeros(6, np.int64),
                rows_mp=np.zeros(3, np.int64),
                mq0=0,
                H_att=np.zeros((3, self.nx_filter)),
                R_imu=z66,
                R_mocap=z66,
                gate_imu=np.inf,
                gate_mocap=np.inf,
            )
        return stages.ImuMocapModel(
            rows_imu=self.rows_imu.astype(np.int64),
            rows_mp=self.rows_mp.astype(np.int64),
            mq0=int(self.sl_mq.start),
            H_att=self.H_att,
            R_imu=self.R_imu,
            R_mocap=self.R_mocap,
            gate_imu=float(self.gate_imu),
            gate_mocap=float(self.gate_mocap),
        )

    def _make_pack(self) -> stages.EkfPack:
        """The arrays and settings the compiled stages (:mod:`quadmj.estimation.stages`) use: views of this filter."""
        p, m, d, lin = self.plant, self.m, self.d, self.lin
        nx, ne = p.nx, self.nx_filter
        imu = self.suite == SensorSuite.IMU_MOCAP
        acc = p.sensor_slices.get("accel")
        accel_site = _sensor_site(m, acc.start) if acc is not None else 0
        ip = table(
            stages.EkfI, np.int64,
            nq=m.nq, nv=m.nv, na=m.na, qpos_adr=p.qpos_adr, dof_adr=p.dof_adr, body=p.body_id,
            jacobian_every=self.every, nsub=self.nsub,
            need_sensors=int(imu), suite=SuiteCode.IMU_MOCAP if imu else SuiteCode.FULL,
            timeout_imu=self.timeout_imu, timeout_mocap=self.timeout_mocap, latency=self.latency,
            n_wrench=self.n_dist, n_imu_bias=self.n_imu_bias,
            accel_adr=acc.start if acc is not None else -1, accel_site=accel_site,
        )  # fmt: skip
        fp = table(
            stages.EkfF, np.float64,
            timestep=p.timestep, gate_full=self.gate_full, mass=p.mass, mocap_dt=self._mocap_dt,
            adapt_keep=self._adapt_cfg[0], adapt_nis=self._adapt_cfg[1],
            adapt_cap=min(self.gate_imu, 1e3),  # one IMU NIS counts at most the gate (no gate: 1e3)
            drift_keep=self._drift_cfg[0], drift_nis=self._drift_cfg[1], drift_rate=self._drift_cfg[2],
            drift_on=self._drift_cfg[3],
            bias_k=self._bias_cfg[0], bias_h=self._bias_cfg[1], fbar_keep=self._bias_cfg[2], jac_tol=self.jac_tol,
        )  # fmt: skip
        H_full = np.zeros((nx, ne))
        H_full[:, :nx] = np.eye(nx)
        nh, nsd = max(self.latency, 1), m.nsensordata  # delayed-fusion history (one unused slot without latency)
        return stages.EkfPack(
            # the filter's own MjData, and views of its fields
            mj=mj_view(m, d, p.body_id),
            site_xpos=d.site_xpos[accel_site], site_xmat=d.site_xmat[accel_site],
            body_xpos=d.xpos[p.body_id], body_xmat=d.xmat[p.body_id], body_xipos=d.xipos[p.body_id],
            subtree_com=d.subtree_com[p.body_id],
            # the estimate, its covariance and the Jacobians
            x=self.x, P=self.P, dist=self.dist, A=np.eye(ne), A_fd=lin.A, H_sens=np.zeros((nsd, ne)), H_fd=lin.C,
            Jd=np.zeros((6, 6)), Xd=np.zeros((6, 6)), fd=lin.fd, zero3=np.zeros(3),
            # the measurement update
            h_pred=np.zeros(nsd), dx=np.zeros(ne), stats=np.zeros(len(stages.EkfStat)),
            imu_mocap=self._imu_mocap_model(), last_mp=np.full(3, np.nan), last_mq=np.full(4, np.nan),
            R_full=np.zeros((nx, nx)) if imu else self.R_full, H_full=H_full, nu_full=np.zeros(nx),
            cnt=np.zeros(stages.N_CNT, dtype=np.int64),
            # the delayed-fusion history
            hP=np.zeros((nh, ne, ne)), hh=np.zeros((nh, nsd)), hH=np.zeros((nh, nsd, ne)), hA=np.zeros((nh, ne, ne)),
            himu=np.zeros((nh, 6)), hk=np.zeros(nh, dtype=np.int64), hdx=np.zeros((nh, ne)), hf=np.ones(nh),
            hq=np.zeros((nh, ne - nx)), late=late_work(nh, ne),
            # the process noise and its adaptive levels
            Q=self.Q, q_base=self.q_base, q_adapt=self.q_adapt, q_drift=self.q_drift, work=np.zeros(ne),
            adapt=stages.adapt_initial(), ip=ip, fp=fp,
            # the Jacobian's re-use test (jacobians.jacobian_distance)
            lin_x=np.zeros(p.ns), lin_f=np.zeros(m.nu), act_force=d.actuator_force, f_scale=_force_scale(m),
        )  # fmt: skip

    # ------------------------------------------------------------------ state of the filter
    @property
    def A(self) -> np.ndarray:
        """(nx + n_par, nx + n_par) the Jacobian of one control step used by the last covariance prediction."""
        return self.pack.A

    @property
    def h_pred(self) -> np.ndarray:
        """(nsensordata,) the sensor outputs predicted at the prior."""
        return self.pack.h_pred

    @property
    def jacobian_refreshes(self) -> int:
        """Finite-difference Jacobians taken so far (one per step with ``ekf.jacobian_tol = 0``)."""
        return int(self.pack.cnt[stages.CNT_REFRESHES])

    @property
    def rejected_total(self) -> int:
        """Measurement groups rejected so far (gate or stale)."""
        return int(self.pack.cnt[stages.CNT_REJECTED])

    @property
    def gate_resets(self) -> int:
        """Gate timeouts so far (P inflated to readmit a locked-out group)."""
        return int(self.pack.cnt[stages.CNT_GATE_RESETS])

    @property
    def wrench_adapt_steps(self) -> int:
        """Steps so far with the wrench's process noise raised (:func:`quadmj.estimation.adapt.adapt_wrench_noise`)."""
        return int(self.pack.adapt[stages.EkfAdapt.FAST_STEPS])

    @property
    def wrench_drift_steps(self) -> int:
        """Steps so far with the wrench's drift level above 0 (:func:`quadmj.estimation.adapt.adapt_wrench_noise`)."""
        return int(self.pack.adapt[stages.EkfAdapt.DRIFT_STEPS])

    @property
    def bias_alarms(self) -> int:
        """Alarms so far of the test for a sensor error that appeared in flight (:func:`.adapt.bias_test`)."""
        return int(self.pack.adapt[stages.EkfAdapt.ALARMS])

    @property
    def late_full_total(self) -> int:
        """Late motion-capture samples whose re-propagation ran in full rather than on the low-rank factor.

        :func:`quadmj.estimation.stages._fuse_late`: a bias-test alarm or the motion capture's gate timeout at the
        sample's step, or an IMU gate deciding otherwise on the corrected chain.
        """
        return int(self.pack.cnt[stages.CNT_LATE_FULL])

    @property
    def stale_total(self) -> int:
        """Motion-capture samples refused as stale (bit-identical to the previous one)."""
        return int(self.pack.cnt[stages.CNT_STALE])

    # ------------------------------------------------------------------ update
    def update(self, meas: Measurement) -> UpdateStats:
        """Correct the prior with this step's measurements; returns NIS statistics.

        Also linearizes at the prior (``A`` for the next prediction and the sensor Jacobian ``C``). With
        ``sensors.mocap_latency`` (and ``ekf.delayed_fusion``), ``meas``'s motion-capture sample is the one taken
        that long ago: it is fused at its own step and the estimate re-propagated to now before this step's IMU
        update (one call per control step, in order: the filter counts its steps).
        Runs the compiled stage :func:`quadmj.estimation.stages.ekf_update` (the one the flight loop runs);
        ``tests/oracles/ekf_numpy.py`` holds the same update in plain NumPy, the oracle the tests compare against.
        """
        out = self._out
        stages.ekf_update(
            self.pack, meas.has_imu, meas.imu, meas.has_mocap, meas.mocap_pos, meas.mocap_quat, meas.has_full,
            meas.full, out,
        )  # fmt: skip
        nis, dof, rejected = out[stages.EkfStat.NIS], out[stages.EkfStat.DOF], out[stages.EkfStat.REJECTED]
        return UpdateStats(float(nis), int(dof), int(rejected))

    # ------------------------------------------------------------------ prediction
    def predict(self, u: np.ndarray) -> None:
        """Propagate the estimate through ``mj_step`` with command ``u`` [N] and the covariance with A.

        Runs the compiled stage :func:`quadmj.estimation.stages.ekf_predict`.
        """
        stages.ekf_predict(self.pack, np.ascontiguousarray(u, dtype=float))

    @property
    def position_cov(self) -> np.ndarray:
        """(3, 3) position block of the covariance [m^2]."""
        return self.P[:3, :3]
