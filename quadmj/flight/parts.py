"""What a flight starts from: the truth, the estimator, the controller and the noise, one seeded stream per source.

:func:`flight_parts` builds them from a :class:`~quadmj.flight.setup.FlightSetup`; the compiled flight
(:mod:`quadmj.flight.sim`) and the tests' plain-Python loop start from the same parts. The truth is its own
``plant.copy()`` (faults edit it); the estimator and the controller see only the setup's plant, the
measurements and the estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from quadmj.config import SensorSuite
from quadmj.control.tracking import TrackingController
from quadmj.estimation import EKF, process_sigmas
from quadmj.estimation.align import Alignment, static_alignment
from quadmj.faults import FaultSchedule, MocapMode
from quadmj.flight.setup import FlightSetup
from quadmj.plant import Plant
from quadmj.sensors import NoiseStreams, SensorModel

__all__ = ["FlightParts", "flight_parts", "process_age_s", "MocapFaults", "sense"]


@dataclass
class FlightParts:
    """Everything a flight starts from, built by :func:`flight_parts`.

    The compiled loop and the tests' plain-Python loop start from the same parts. Noise comes segment by
    segment (:meth:`draw`); consecutive draws are the rows of one whole-flight draw.

    Attributes
    ----------
    sensors : SensorModel
        Measurement noise of the current draw.
    truth : Plant
        The true vehicle on its own model copy (faults edit it; MuJoCo's auto-reset disabled).
    d : mujoco.MjData
        The truth's data, at the reference's first state.
    faults : FaultSchedule
        The scenario's faults, acting on ``truth``.
    ekf : EKF
        The estimator on the setup's plant, started at the first state plus ``ekf.init_pos_error``.
    ctrl : TrackingController
        The TVLQR, loaded with the first segment.
    w_noise : numpy.ndarray
        (n, 6) world force [N] and torque [N m] disturbance of each step of the current draw.
    u_noise : numpy.ndarray
        (n, nu) actuator command noise [control units] of each step of the current draw.
    streams : NoiseStreams
        The flight's random streams, one per source (seeded from ``run.seed``).
    sigmas : tuple
        Standard deviations of the process force [N], torque [N m] and command noise [control units].
    alignment : Alignment or None
        What the pre-flight ground phase found (``ekf.align_s``; the EKF's bias prior), None without one.
    """

    sensors: SensorModel
    truth: Plant
    d: mujoco.MjData
    faults: FaultSchedule
    ekf: EKF
    ctrl: TrackingController
    w_noise: np.ndarray
    u_noise: np.ndarray
    streams: NoiseStreams
    sigmas: tuple
    alignment: Alignment | None = None

    def draw(self, n: int, at: int | None = None) -> None:
        """The noise of the next ``n`` control steps (sensors, process wrench, command noise).

        ``at``: the flight step of their first (default: the step after the last draw's; see
        :meth:`quadmj.sensors.SensorModel.draw`).
        """
        self.sensors.draw(n, at)
        f_sig, t_sig, u_sig = self.sigmas
        w = np.empty((n, 6))
        w[:, :3] = self.streams["process_force"].standard_normal((n, 3)) * f_sig
        w[:, 3:] = self.streams["process_torque"].standard_normal((n, 3)) * t_sig
        self.w_noise = w
        self.u_noise = self.streams["rotor_command"].standard_normal((n, len(u_sig))) * u_sig


def flight_parts(setup: FlightSetup, n_first: int | None = None) -> FlightParts:
    """The truth, the estimator, the controller and the first noise draw of a flight, one seeded stream per source.

    ``n_first``: steps of the first draw (default the whole flight: the plain-Python loop of the tests).
    """
    plant, cfg, nsub = setup.plant, setup.cfg, setup.nsub
    N, nx = setup.n, plant.nx
    n0 = N if n_first is None else int(n_first)
    streams = NoiseStreams(cfg.run.seed)
    sensors = SensorModel(plant, cfg.sensors, cfg.run.control_dt, 0, streams, cfg.faults)

    # --- the truth: its own model copy (faults change it), its own data
    truth = plant.copy()
    truth.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET  # divergence must be seen, not reset
    faults = FaultSchedule(cfg.faults, truth, cfg.run.control_dt)
    x0 = setup.first.ref.state[0].copy()
    d = truth.make_data(x0)

    # --- the estimator: same MJCF, its own data; starts near (not at) the truth
    x_hat0 = x0.copy()
    if cfg.ekf.init_pos_error > 0:
        dx = np.zeros(nx)
        dx[:3] = streams["initial_estimate"].standard_normal(3) * cfg.ekf.init_pos_error
        x_hat0 = plant.add(x0, dx)
    # --- the ground phase before take-off: the IMU biases measured at rest become the filter's bias prior
    align = None
    if cfg.ekf.imu_bias:
        align = static_alignment(plant, truth, x0, cfg.sensors, cfg.ekf, cfg.run.control_dt, streams["alignment"],
                                 estimate=x_hat0)  # fmt: skip
    prior = (align.mean, align.cov) if align is not None else None
    ekf = EKF(plant, x_hat0, cfg.sensors, cfg.noise, cfg.ekf, cfg.run.control_dt, nsub, bias_prior=prior)
    ctrl = TrackingController(plant, setup.first, cfg.lqr.integral, cfg.lqr.int_clip)
    if cfg.lqr.disturbance_ff and ekf.n_dist == 6:  # the learned wrench fed forward on the trim
        ctrl.Kff = np.ascontiguousarray(np.linalg.pinv(plant.wrench_map))

    # --- noise, one stream per source. Force and torque disturbances are one world-frame wrench per step
    # (the torque noise is isotropic, so its world-frame draw has the body-frame distribution the EKF assumes).
    f_sig, t_sig = process_sigmas(plant, cfg.noise)
    u_sig = cfg.noise.rotor_sigma * plant.ctrl_per_newton
    parts = FlightParts(sensors, truth, d, faults, ekf, ctrl, np.empty((0, 6)), np.empty((0, plant.nu)), streams,
                        (f_sig, t_sig, u_sig), align)  # fmt: skip
    parts.draw(n0)
    return parts


def process_age_s() -> float | None:
    """Seconds since this process started (Linux ``/proc``; None elsewhere): the time from the command."""
    try:
        import os

        with open("/proc/self/stat") as f:
            start_ticks = float(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return max(0.0, uptime - start_ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return None



class MocapFaults:
    """The scenario's motion-capture faults on the sample taken at a step, for the loops written in Python.

    The SIL flight's and the relaxed landing's (the compiled loop applies the same in its own code): a dropout
    takes no sample, a stuck tracker repeats the last sample it gave (none before its first), a glitch offsets
    one sample by ``faults.mocap_glitch``. The sample then travels the motion capture's latency as any other.
    """

    def __init__(self, faults: FaultSchedule, glitch) -> None:
        self.faults = faults
        self.glitch = np.asarray(glitch, dtype=float)
        self.pos, self.quat = np.full(3, np.nan), np.full(4, np.nan)  # the sample a stuck tracker repeats

    def measure(self, sensors: SensorModel, k: int, d: mujoco.MjData, t: float):
        """``sensors.measure(k, d)`` with the motion capture's fault at flight time ``t`` [s] on its sample."""
        if sensors.suite != SensorSuite.IMU_MOCAP:
            return sensors.measure(k, d)
        mode = self.faults.mocap(t)
        meas = sensors.measure(k, d, mocap_ok=mode != MocapMode.DROPOUT)
        if meas.has_mocap:
            if mode == MocapMode.STUCK and np.isnan(self.pos[0]):
                meas.has_mocap = False  # stuck before any sample: nothing to repeat
            elif mode == MocapMode.STUCK:
                meas.mocap_pos[:], meas.mocap_quat[:] = self.pos, self.quat
            else:
                if mode == MocapMode.GLITCH:
                    meas.mocap_pos += self.glitch
                    self.faults.glitch_used()
                self.pos[:], self.quat[:] = meas.mocap_pos, meas.mocap_quat
        return meas


def sense(parts: FlightParts, mocap_faults: MocapFaults, j: int, slot: int, t: float):
    """The truth's forces at noise row ``j`` (the scenario's wind and gust on its drag), a forward pass, its sensors.

    One step's sensing for the loops written in Python (the SIL flight's, the relaxed landing's): the rotor drag in
    the wind at flight time ``t`` [s] and row ``j``'s process wrench on the truth's body, ``mj_forward``, the
    measurement of row ``j`` with the motion capture's faults on the sample taken now, which then travels the delay
    line at ``slot`` (-1: no latency). Returns ``(meas, wind)`` (``meas.has_mocap``: a sample delivered now; wind
    None in still air).
    """
    from quadmj.sensors import mocap_delay

    truth, d, sensors = parts.truth, parts.d, parts.sensors
    wind = parts.faults.wind(t)
    if wind is not None:
        truth.model.opt.wind[:] = wind
    truth.apply_drag(d, wind)
    d.xfrc_applied[truth.body_id] += parts.w_noise[j]
    mujoco.mj_forward(truth.model, d)
    meas = mocap_faults.measure(sensors, j, d, t)
    if slot >= 0 and meas.has_imu:
        meas.has_mocap = mocap_delay(sensors.late_ok, sensors.late_pos, sensors.late_quat, slot, meas.has_mocap,
                                     meas.mocap_pos, meas.mocap_quat)  # fmt: skip
    return meas, wind
