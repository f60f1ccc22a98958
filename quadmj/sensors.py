"""Sensor suites: what the estimator may see of the truth.

Two suites, both read from the MJCF's own sensors (``<gyro>``, ``<accelerometer>``, ``<framepos>``,
``<framequat>``) after a forward pass of the true state:

``full``
    the seed's full-state measurement (its Fig. 6b): every tangent entry with additive white noise.
``imu-mocap``
    gyro and accelerometer every control step, motion-capture position and attitude at a lower rate,
    with white noise and optional constant biases; a motion-capture sample reaches the estimator
    ``sensors.mocap_latency`` after it was taken (:func:`mocap_delay`).

Noise is drawn up front, one seeded stream per source (:class:`NoiseStreams`), so the hot loop draws
nothing and two runs with the same seed are bit-identical.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from quadmj.config import FaultConfig, SensorConfig, SensorSuite
from quadmj.errors import ConfigError, ModelError
from quadmj.jitcache import njit
from quadmj.plant import Plant

__all__ = [
    "NoiseStreams", "Measurement", "SensorModel", "STREAMS", "SuiteCode", "SensorI", "SensorPack", "imu_mocap_measure",
    "latency_steps", "mocap_delay", "rotvec_quat",
]

# One independent stream per source, in this order (a new source is appended, never inserted).
STREAMS = (
    "process_force",
    "process_torque",
    "rotor_command",
    "gyro",
    "accel",
    "mocap_pos",
    "mocap_att",
    "full_state",
    "initial_estimate",
    "faults",
    "alignment",
)


class NoiseStreams:
    """Independent generators spawned from one seed: ``streams["gyro"]`` and so on."""

    def __init__(self, seed: int) -> None:
        self.seed = int(seed)
        children = np.random.SeedSequence(self.seed).spawn(len(STREAMS))
        self._gens = {name: np.random.default_rng(ss) for name, ss in zip(STREAMS, children, strict=True)}

    def __getitem__(self, name: str) -> np.random.Generator:
        return self._gens[name]


@dataclass
class Measurement:
    """One control step's measurements (arrays reused between steps; flags say what is fresh).

    Attributes
    ----------
    has_imu, has_mocap, has_full : bool
        Which groups were sampled this step (``has_mocap``: a motion-capture sample is delivered this step; it
        was taken ``sensors.mocap_latency`` earlier).
    imu : numpy.ndarray
        (6,) ``[gyro (rad/s, body), accel (m/s^2 specific force, body)]``.
    mocap_pos : numpy.ndarray
        (3,) position [m, world].
    mocap_quat : numpy.ndarray
        (4,) attitude (w, x, y, z).
    full : numpy.ndarray
        (ns,) noisy full state (the seed's suite).
    """

    has_imu: bool
    has_mocap: bool
    has_full: bool
    imu: np.ndarray
    mocap_pos: np.ndarray
    mocap_quat: np.ndarray
    full: np.ndarray


def latency_steps(cfg: SensorConfig, dt: float) -> int:
    """``sensors.mocap_latency`` in control steps of ``dt`` [s] (0 for the full-state suite, which has no mocap).

    Raises
    ------
    ConfigError
        When the latency is not a whole number of control steps.
    """
    if cfg.suite != SensorSuite.IMU_MOCAP or cfg.mocap_latency == 0:
        return 0
    ratio = cfg.mocap_latency / dt
    n = int(round(ratio))
    if abs(ratio - n) > 1e-6:
        lo = math.floor(ratio)
        near = " or ".join(f"{m * dt:g}" for m in (lo, lo + 1))
        raise ConfigError(
            f"sensors.mocap_latency = {cfg.mocap_latency} s is not a whole number of control steps of {dt:g} s "
            f"({near} s would be)"
        )
    return n


def rotvec_quat(r: np.ndarray) -> np.ndarray:
    """Quaternions (w, x, y, z) of rotation vectors (batched)."""
    ang = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * ang
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(ang > 1e-12, np.sin(half) / ang, 0.5)
    return np.concatenate([np.cos(half), r * k], axis=-1)


class SensorModel:
    """Turns the truth's sensordata into noisy measurements.

    Parameters
    ----------
    plant : Plant
        The vehicle; its MJCF must declare the sensors the suite needs.
    cfg : SensorConfig
        Suite, rates, noise and biases.
    dt : float
        Control step [s].
    n_steps : int
        Control steps of the first noise draw (the whole flight, or its first segment: see :meth:`draw`).
    streams : NoiseStreams
        Seeded generators.
    faults : FaultConfig, optional
        Its IMU-bias steps (``faults.gyro_bias_*`` / ``faults.accel_bias_*``): a bias that appears in flight is
        added to the readings from its step on.
    """

    def __init__(
        self, plant: Plant, cfg: SensorConfig, dt: float, n_steps: int, streams: NoiseStreams,
        faults: FaultConfig | None = None,
    ) -> None:  # fmt: skip
        self.plant = plant
        self.cfg = cfg
        self.suite = cfg.suite
        self.dt = dt
        if cfg.suite == SensorSuite.IMU_MOCAP:
            missing = [k for k in ("gyro", "accel", "mocap_pos", "mocap_quat") if k not in plant.sensor_slices]
            if missing:
                raise ModelError(
                    f"{plant.source}: the imu-mocap suite needs sensors {missing} (gyro, accelerometer, framepos, "
                    "framequat) in the MJCF"
                )
            ratio = 1.0 / (cfg.mocap_rate * dt)
            self.mocap_every = int(round(ratio))
            if self.mocap_every < 1 or abs(ratio - self.mocap_every) > 1e-6:
                raise ConfigError(
                    f"sensors.mocap_rate = {cfg.mocap_rate} Hz is not an integer divisor of the control rate "
                    f"{1 / dt:g} Hz"
                )
            sl = plant.sensor_slices
            self._sl_gyro, self._sl_acc = sl["gyro"], sl["accel"]
            self._sl_mp, self._sl_mq = sl["mocap_pos"], sl["mocap_quat"]
            self.gyro_bias = np.array(cfg.gyro_bias)
            self.accel_bias = np.array(cfg.accel_bias)
            # in-flight bias steps: (first step, sensor, added bias); folded into each draw's noise rows
            self.bias_steps = []
            if faults is not None:
                for start, which, step in ((faults.gyro_bias_start, "gyro", faults.gyro_bias_step),
                                           (faults.accel_bias_start, "accel", faults.accel_bias_step)):  # fmt: skip
                    if start >= 0:
                        self.bias_steps.append((int(round(start / dt)), which, np.array(step, dtype=float)))
        else:
            self.mocap_every = 1
            self.sigma_full = self.full_sigmas(plant, cfg)
        # The motion capture's delay line (samples taken but not yet delivered): one slot per step of latency,
        # kept for the whole flight (it crosses the segments), read then refilled by mocap_delay.
        self.latency = latency_steps(cfg, dt)
        n_slots = max(self.latency, 1)
        self.late_ok = np.zeros(n_slots, dtype=np.int64)
        self.late_pos = np.zeros((n_slots, 3))
        self.late_quat = np.zeros((n_slots, 4))
        self._streams = streams
        self._k_next = 0  # the flight step of the next draw's first row
        self.draw(n_steps)
        ns = plant.ns
        self.meas = Measurement(
            False, False, False, np.zeros(6), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(ns)
        )
        self._state = np.zeros(ns)

    def draw(self, n_steps: int, at: int | None = None) -> None:
        """Draw the noise of the next ``n_steps`` control steps (replacing the arrays of the last draw).

        Each source has its own stream, drawn in flight order: the draws of consecutive segments are the rows
        of one whole-flight draw, whatever the segment lengths. ``at``: the flight step of the draw's first row,
        when it is not the step after the last draw's (a relaxed landing's rows start at the detection, inside
        the segment drawn): an IMU bias step and the motion capture's sampling phase are placed by flight step.
        """
        cfg, streams = self.cfg, self._streams
        if at is not None:
            self._k_next = int(at)
        k0 = self._k_first = self._k_next
        self._k_next += n_steps
        if self.suite == SensorSuite.IMU_MOCAP:
            self.n_gyro = streams["gyro"].standard_normal((n_steps, 3)) * cfg.gyro_sigma
            self.n_acc = streams["accel"].standard_normal((n_steps, 3)) * cfg.accel_sigma
            for k_on, which, step in self.bias_steps:  # a bias that appears in flight, from its step on
                (self.n_gyro if which == "gyro" else self.n_acc)[max(k_on - k0, 0) :] += step
            self.n_mp = streams["mocap_pos"].standard_normal((n_steps, 3)) * cfg.mocap_pos_sigma
            att = streams["mocap_att"].standard_normal((n_steps, 3)) * np.radians(cfg.mocap_att_sigma_deg)
            self.n_mq = rotvec_quat(att)
        else:
            self.n_full = streams["full_state"].standard_normal((n_steps, self.plant.nx)) * self.sigma_full

    @staticmethod
    def full_sigmas(plant: Plant, cfg: SensorConfig) -> np.ndarray:
        """(nx,) noise 1-sigma of the full-state suite, tangent layout."""
        return np.concatenate(
            [
                np.full(3, cfg.full_pos_sigma),
                np.full(3, cfg.full_att_sigma),
                np.full(3, cfg.full_vel_sigma),
                np.full(3, cfg.full_rate_sigma),
                cfg.full_rotor_sigma * plant.ctrl_per_newton[plant.act_ids],
            ]
        )

    def measure(self, k: int, d, mocap_ok: bool = True) -> Measurement:
        """Measurements of row ``k`` of the last draw from the truth's MjData ``d`` (after a forward pass).

        ``mocap_ok`` False models a motion-capture dropout (no sample this step). The motion-capture sample is
        the one *taken* at step ``k``; the flight loop delivers it ``latency`` steps later (:func:`mocap_delay`).
        """
        meas = self.meas
        if self.suite == SensorSuite.IMU_MOCAP:
            meas.has_imu = True
            # taken now (delivered after the latency), on the flight's sampling phase
            meas.has_mocap = mocap_ok and ((self._k_first + k) % self.mocap_every == 0)
            imu_mocap_measure(
                d.sensordata, self._sl_gyro.start, self._sl_acc.start, self._sl_mp.start, self._sl_mq.start,
                self.gyro_bias, self.accel_bias, self.n_gyro[k], self.n_acc[k], self.n_mp[k], self.n_mq[k],
                meas.has_mocap, meas.imu, meas.mocap_pos, meas.mocap_quat,
            )  # fmt: skip
        else:
            s = self.plant.get_state(d, self._state)
            self.plant.add(s, self.n_full[k], out=meas.full)
            meas.has_full = True
        return meas

    def layout(self) -> dict:
        """Measurement-vector layout for meta.json."""
        if self.suite == SensorSuite.IMU_MOCAP:
            return {
                "suite": self.suite.value,
                "columns": ["gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z", "mocap_x", "mocap_y",
                            "mocap_z", "mocap_qw", "mocap_qx", "mocap_qy", "mocap_qz"],
                "mocap_every": self.mocap_every,
            }  # fmt: skip
        return {"suite": self.suite.value, "columns": [f"s{i}" for i in range(self.plant.ns)]}

    @property
    def n_columns(self) -> int:
        """Width of the logged measurement vector."""
        return 13 if self.suite == SensorSuite.IMU_MOCAP else self.plant.ns


# -- compiled: the sensor model (the loop calls it in line) ------------------------------------------
@njit
def imu_mocap_measure(
    sd: np.ndarray, g0: int, a0: int, p0: int, q0: int, gyro_bias: np.ndarray, accel_bias: np.ndarray,
    n_gyro: np.ndarray, n_acc: np.ndarray, n_pos: np.ndarray, n_quat: np.ndarray, with_mocap: bool,
    imu: np.ndarray, pos: np.ndarray, quat: np.ndarray,
) -> None:  # fmt: skip
    """Noisy IMU (and motion-capture) samples from MuJoCo sensordata.

    ``imu = [gyro + b_g + n_g, accel + b_a + n_a]``; ``pos = framepos + n_p``; ``quat = framequat * n_q``
    (the attitude noise is a body-frame rotation).
    """
    for i in range(3):
        imu[i] = sd[g0 + i] + gyro_bias[i] + n_gyro[i]
        imu[3 + i] = sd[a0 + i] + accel_bias[i] + n_acc[i]
    if with_mocap:
        for i in range(3):
            pos[i] = sd[p0 + i] + n_pos[i]
        aw, ax, ay, az = sd[q0], sd[q0 + 1], sd[q0 + 2], sd[q0 + 3]
        bw, bx, by, bz = n_quat[0], n_quat[1], n_quat[2], n_quat[3]
        quat[0] = aw * bw - ax * bx - ay * by - az * bz
        quat[1] = aw * bx + ax * bw + ay * bz - az * by
        quat[2] = aw * by - ax * bz + ay * bw + az * bx
        quat[3] = aw * bz + ax * by - ay * bx + az * bw


@njit
def mocap_delay(
    late_ok: np.ndarray, late_pos: np.ndarray, late_quat: np.ndarray, slot: int, has: bool, pos: np.ndarray,
    quat: np.ndarray,
) -> bool:  # fmt: skip
    """The motion capture's delay line: deliver the sample of ``latency`` steps ago, keep this step's.

    ``slot = k % latency`` at step ``k``: it holds the sample taken at ``k - latency`` (``late_ok`` 0: none was),
    which is swapped with this step's (``has``, ``pos``, ``quat``) in place. Returns whether a sample is delivered;
    ``pos`` and ``quat`` then hold it.
    """
    out = late_ok[slot] != 0
    late_ok[slot] = 1 if has else 0
    for i in range(3):
        p = late_pos[slot, i]
        late_pos[slot, i] = pos[i]
        pos[i] = p
    for i in range(4):
        q = late_quat[slot, i]
        late_quat[slot, i] = quat[i]
        quat[i] = q
    return out


class SuiteCode(IntEnum):
    """The measurement suite as compiled code sees it (:class:`quadmj.config.SensorSuite`, one value each)."""

    IMU_MOCAP = 0
    FULL = 1

    @classmethod
    def of(cls, suite: SensorSuite) -> SuiteCode:
        """The code of a configured suite."""
        return cls.IMU_MOCAP if suite == SensorSuite.IMU_MOCAP else cls.FULL


class SensorI(IntEnum):
    """Integer settings of the sensor model, by name: positions in :attr:`SensorPack.ip`."""

    SUITE = 0
    MOCAP_EVERY = 1
    GYRO_ADR = 2
    ACCEL_ADR = 3
    MOCAP_POS_ADR = 4
    MOCAP_QUAT_ADR = 5
    LATENCY = 6  # motion-capture latency [control steps]


class SensorPack(NamedTuple):
    """Noise drawn up front, the per-step motion-capture mode of the faults and the motion capture's delay line.

    ``late_ok`` (latency,) int64, ``late_pos`` (latency, 3) [m, world], ``late_quat`` (latency, 4) (w, x, y, z):
    the samples taken and not yet delivered (:func:`mocap_delay`; one slot when the latency is 0, unused).
    """

    n_gyro: np.ndarray
    n_acc: np.ndarray
    n_mp: np.ndarray
    n_mq: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    n_full: np.ndarray
    modes: np.ndarray
    glitch: np.ndarray
    stuck_pos: np.ndarray
    stuck_quat: np.ndarray
    late_ok: np.ndarray
    late_pos: np.ndarray
    late_quat: np.ndarray
    imu: np.ndarray
    mocap_pos: np.ndarray
    mocap_quat: np.ndarray
    full: np.ndarray
    ip: np.ndarray  # (len(SensorI),) int64, by SensorI
