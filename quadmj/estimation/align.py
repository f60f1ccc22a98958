"""Pre-flight static alignment: the IMU biases measured before take-off, as real filters start.

PX4's EKF2, ArduPilot's EKF3 and every INS start on the ground: while the vehicle sits still, the gyro reads
its bias alone and the accelerometer reads gravity plus its bias, so a few seconds of samples give both
biases before the first metre is flown. Without it the filter meets its accelerometer-bias prior (0.2 m/s^2,
PX4's ``EKF2_ABIAS_INIT``) at take-off, where any unexplained specific force — a wind's drag, the take-off's own
transient — is split between a force and a bias by those priors (README, "One filter for forces and sensor
errors").

The alignment here is that ground phase, for ``ekf.align_s`` seconds, on the flight's own sensor model: the
vehicle held at rest in the flight's initial pose, its MJCF sensors read by MuJoCo (``mj_inverse`` at zero
velocity and acceleration: the accelerometer reads the specific force of a vehicle held against gravity),
with the flight's noise levels and the biases the sensors have from power-on (``sensors.gyro_bias``,
``sensors.accel_bias``; a bias that appears in flight, ``accel-bias@T:...``, is not there yet). The noise comes
from its own stream (``NoiseStreams["alignment"]``), so the flight's noise is the same with or without it.

The estimator sees only the samples. For a vehicle at rest with constant biases the least-squares solution is
closed-form:

- gyro: ``w_k = b_g + n_k``, so ``b_g = mean(w)``, covariance ``sigma_g^2 / N I``;
- attitude: the mean of the motion capture's attitude samples (rotation vectors about the first), error
  ``sigma_att^2 / M I`` (in the body frame; the noise is isotropic);
- accelerometer: ``a_k = f(q) + b_a + n_k`` with ``f(q)`` MuJoCo's reading at rest in attitude ``q``, so
  ``b_a = mean(a) - f(q_hat)``, covariance ``sigma_a^2 / N I + J Sigma_q J'`` with ``J = df/dq`` (central
  differences through MuJoCo): the tilt error of the attitude estimate shows as a horizontal bias.

A bias random walk (``ekf.*_bias_rw``) makes the end value differ from the window's mean by a Wiener process's
``T / 3`` variance, which is added. The estimate and its covariance become the EKF's bias prior
(:class:`quadmj.estimation.filter.EKF` ``bias_prior``).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from quadmj.config import EKFConfig, SensorConfig, SensorSuite
from quadmj.estimation.filter import quat_log
from quadmj.plant import Plant
from quadmj.sensors import rotvec_quat

__all__ = ["Alignment", "static_alignment", "rest_readings"]


@dataclass(frozen=True)
class Alignment:
    """What the static alignment found.

    Attributes
    ----------
    duration : float
        Length of the ground phase [s].
    n_imu, n_mocap : int
        IMU and motion-capture samples used.
    mean : numpy.ndarray
        (6,) ``[gyro bias (rad/s, gyro frame), accelerometer bias (m/s^2, accelerometer frame)]``.
    cov : numpy.ndarray
        (6, 6) covariance of that estimate's error.
    """

    duration: float
    n_imu: int
    n_mocap: int
    mean: np.ndarray
    cov: np.ndarray

    @property
    def sigma(self) -> np.ndarray:
        """(6,) 1-sigma of each bias estimate (rad/s, m/s^2)."""
        return np.sqrt(np.diag(self.cov))

    def as_dict(self) -> dict:
        """JSON-ready summary (meta.json's ``alignment``)."""
        s = self.sigma
        return {
            "duration_s": self.duration, "imu_samples": self.n_imu, "mocap_samples": self.n_mocap,
            "gyro_bias_rad_s": [round(float(v), 9) for v in self.mean[:3]],
            "accel_bias_m_s2": [round(float(v), 9) for v in self.mean[3:]],
            "gyro_bias_sigma_rad_s": [round(float(v), 9) for v in s[:3]],
            "accel_bias_sigma_m_s2": [round(float(v), 9) for v in s[3:]],
        }  # fmt: skip


def rest_readings(plant: Plant, state: np.ndarray, d: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Gyro and accelerometer readings (no noise, no bias) of the vehicle held at rest in ``state``'s pose.

    ``mj_inverse`` at zero velocity and acceleration: the accelerometer reads the specific force that holds the
    vehicle against gravity, in its sensor frame [m/s^2]; the gyro reads zero [rad/s].

    Returns
    -------
    gyro, accel : numpy.ndarray
        (3,) each.
    """
    m = plant.model
    if d is None:
        d = mujoco.MjData(m)
    s = np.array(state, dtype=float)
    s[m.nq : m.nq + m.nv] = 0.0
    plant.set_state(d, s)
    d.qacc[:] = 0.0
    d.xfrc_applied[:] = 0.0
    mujoco.mj_inverse(m, d)
    sl = plant.sensor_slices
    return d.sensordata[sl["gyro"]].copy(), d.sensordata[sl["accel"]].copy()


def _site_offset(plant: Plant, state: np.ndarray, d: mujoco.MjData) -> np.ndarray:
    """Quaternion ``q_BS`` from the body to the motion capture's frame (constant: the sensor is on the vehicle)."""
    m = plant.model
    s = np.array(state, dtype=float)
    a = plant.qpos_adr
    s[a + 3 : a + 7] = [1.0, 0.0, 0.0, 0.0]
    plant.set_state(d, s)
    mujoco.mj_fwdPosition(m, d)
    mujoco.mj_sensorPos(m, d)
    return d.sensordata[plant.sensor_slices["mocap_quat"]].copy()  # q_WS with q_WB = identity: q_BS


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


def _quat_neg(q: np.ndarray) -> np.ndarray:
    out = np.empty(4)
    mujoco.mju_negQuat(out, q)
    return out


def _turn(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``q (x) exp(r)``: ``q`` turned by the body-frame rotation vector ``r`` [rad]."""
    out = np.array(q, dtype=float)
    mujoco.mju_quatIntegrate(out, r, 1.0)
    return out


def static_alignment(
    plant: Plant, truth: Plant, state: np.ndarray, sensors: SensorConfig, ekf: EKFConfig, dt: float,
    rng: np.random.Generator, estimate: np.ndarray | None = None,
) -> Alignment | None:  # fmt: skip
    """The ground phase before take-off: samples from a vehicle at rest, and the biases they give.

    Parameters
    ----------
    plant : Plant
        The estimator's model (predicts the readings at rest).
    truth : Plant
        The truth's model (produces the readings).
    state : numpy.ndarray
        (ns,) the flight's initial state: the pose the vehicle is held in (its velocities are ignored).
    sensors : SensorConfig
        Noise levels, rates and the biases present from power-on.
    ekf : EKFConfig
        ``align_s`` (the phase's length [s]; 0: none) and the bias random walks.
    dt : float
        Control step [s]: the IMU's sample period.
    rng : numpy.random.Generator
        The alignment's own noise stream.
    estimate : numpy.ndarray, optional
        (ns,) the estimator's initial state (default ``state``): the estimator's side uses it for everything but
        the attitude, which it takes from the samples — it never reads the truth's state.

    Returns
    -------
    Alignment or None
        None when there is nothing to align (``align_s`` 0, or a suite without an IMU).
    """
    if ekf.align_s <= 0 or sensors.suite != SensorSuite.IMU_MOCAP:
        return None
    n = max(1, int(round(ekf.align_s / dt)))
    every = max(1, int(round(1.0 / (sensors.mocap_rate * dt))))
    n_m = max(1, (n - 1) // every + 1)
    # --- the truth: readings of the vehicle at rest, with the sensors' noise and power-on biases
    dt_ = mujoco.MjData(truth.model)
    g_true, a_true = rest_readings(truth, state, dt_)
    gyro = g_true + np.asarray(sensors.gyro_bias) + rng.standard_normal((n, 3)) * sensors.gyro_sigma
    acc = a_true + np.asarray(sensors.accel_bias) + rng.standard_normal((n, 3)) * sensors.accel_sigma
    att_sigma = np.radians(sensors.mocap_att_sigma_deg)
    truth_mocap = _site_offset(truth, state, dt_)
    q_wb = state[plant.qpos_adr + 3 : plant.qpos_adr + 7]
    q_ws = _quat_mul(q_wb, truth_mocap)
    # the motion capture's attitude noise, as the flight's sensor model makes it: a sensor-frame rotation
    samples = [_quat_mul(q_ws, n) for n in rotvec_quat(rng.standard_normal((n_m, 3)) * att_sigma)]
    # --- the estimator: only the samples, its own model and its own initial state
    est = np.array(state if estimate is None else estimate, dtype=float)
    d = mujoco.MjData(plant.model)
    q_bs = _site_offset(plant, est, d)
    q_sb = _quat_neg(q_bs)
    body = [_quat_mul(q, q_sb) for q in samples]  # q_WB of each sample
    ref = body[0]
    ref_inv = _quat_neg(ref)
    mean_r = np.mean([quat_log(_quat_mul(ref_inv, q)) for q in body], axis=0)
    q_hat = _turn(ref, mean_r)
    s_hat = est.copy()
    s_hat[plant.qpos_adr + 3 : plant.qpos_adr + 7] = q_hat
    _, f_hat = rest_readings(plant, s_hat, d)
    # tilt sensitivity of the reading at rest, central differences about body axes
    J = np.zeros((3, 3))
    eps = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = eps
        s_p, s_m = s_hat.copy(), s_hat.copy()
        s_p[plant.qpos_adr + 3 : plant.qpos_adr + 7] = _turn(q_hat, e)
        s_m[plant.qpos_adr + 3 : plant.qpos_adr + 7] = _turn(q_hat, -e)
        J[:, i] = (rest_readings(plant, s_p, d)[1] - rest_readings(plant, s_m, d)[1]) / (2 * eps)
    mean = np.r_[gyro.mean(axis=0), acc.mean(axis=0) - f_hat]
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.eye(3) * sensors.gyro_sigma**2 / n
    cov[3:, 3:] = np.eye(3) * sensors.accel_sigma**2 / n + J @ J.T * att_sigma**2 / n_m
    T = n * dt
    cov[:3, :3] += np.eye(3) * ekf.gyro_bias_rw**2 * T / 3.0
    cov[3:, 3:] += np.eye(3) * ekf.accel_bias_rw**2 * T / 3.0
    # a floor: a noise-free sensor still leaves the estimate one part in 1e6 of its scale
    cov[np.diag_indices(6)] += np.r_[np.full(3, 1e-12), np.full(3, 1e-10)]
    return Alignment(float(T), n, n_m, mean, cov)
