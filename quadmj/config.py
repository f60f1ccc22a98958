"""Scenario configuration: frozen dataclasses, TOML in, unknown keys refused, ``--set`` overrides.

A scenario is one TOML file with the sections below (every key optional; defaults shown by
``quadmj fly SCENARIO --show-config``). Shipped scenarios live in ``quadmj/scenarios/``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from quadmj.config_schema import check_entry, num, text
from quadmj.errors import ConfigError, shorten
from quadmj.textfile import read_text, refuse_special

__all__ = [
    "SensorSuite",
    "ReferenceKind",
    "YawPolicy",
    "Riccati",
    "Horizon",
    "RunConfig",
    "ReferenceConfig",
    "SensorConfig",
    "NoiseConfig",
    "LQRConfig",
    "EKFConfig",
    "FaultConfig",
    "GuidanceConfig",
    "ScenarioConfig",
    "load_scenario",
    "scenario_names",
    "apply_overrides",
    "to_dict",
    "from_dict",
]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"

SEED_MAX = 2**63 - 1  # seeds are TOML integers (64-bit signed); NumPy's SeedSequence needs them >= 0
SIGMA0_MAX = 1e6  # [m^2 and friends] a larger P0 = sigma0 I leaves P's condition beyond double precision



class SensorSuite(StrEnum):
    """Measurement suites of the EKF."""

    FULL = "full"  # the seed's: every state entry measured with additive noise
    IMU_MOCAP = "imu-mocap"  # gyro + accelerometer every step, motion capture at a lower rate


class ReferenceKind(StrEnum):
    """Reference trajectory families."""

    HOVER = "hover"
    POINT = "point"  # point-to-point, minimum-jerk in time
    HELIX = "helix"
    PLAN = "plan"  # a convex guidance plan (plan.json or solved from [reference] start/goal)
    MINSNAP = "minsnap"


class YawPolicy(StrEnum):
    """How the reference heading is chosen."""

    FIXED = "fixed"  # constant yaw (``yaw`` in radians)
    TANGENT = "tangent"  # nose along the horizontal velocity


class Riccati(StrEnum):
    """How the finite-horizon LQR gains are computed."""

    DISCRETE = "discrete"  # backward recursion, seed eqs. 13-15
    ODE = "ode"  # the seed's continuous Riccati differential equation, integrated backward


class Horizon(StrEnum):
    """Over which steps the TVLQR gains are computed (see :mod:`quadmj.control.gain_window`)."""

    WINDOW = "window"  # a receding window ahead of the vehicle, segment by segment: bounded memory
    FULL = "full"  # the whole flight before take-off (the oracle)


class Terminal(StrEnum):
    """Terminal cost of the finite-horizon LQR."""

    DARE = "dare"  # the infinite-horizon cost-to-go at the end of the reference
    Q = "q"  # Q_T = Q


@dataclass(frozen=True)
class RunConfig:
    """Timing and bookkeeping of a flight."""

    duration: float = num(10.0, gt=0, unit="s")  # flight length [s] (memory: see quadmj.budget)
    control_dt: float = num(0.002, gt=0, le=1, unit="s")  # control step [s]
    # physics step [s]; 0: the model's, shortened when it does not divide control_dt
    timestep: float = num(0.0, ge=0, le=1, unit="s")
    settle_time: float = num(5.0, ge=0, unit="s")  # metrics ignore the first settle_time seconds [s]
    seed: int = num(0, ge=0, le=SEED_MAX)  # root of every random stream
    model: str = text("os4", nonempty=True)  # shipped airframe name or MJCF path
    aero: bool = True  # fluid model and rotor drag on (False: the seed's drag-free physics)
    diverge_distance: float = num(5.0, gt=0, unit="m")  # a tracking error beyond this is a divergence [m]


@dataclass(frozen=True)
class ReferenceConfig:
    """Reference trajectory parameters (those of other kinds are ignored)."""

    kind: ReferenceKind = ReferenceKind.HOVER  # plan / minsnap: set by quadmj fly convex with its plan
    position: tuple[float, float, float] = num((0.0, 0.0, 1.0), unit="m")  # hover point / helix start [m]
    goal: tuple[float, float, float] = num((1.0, 0.0, 1.0), unit="m")  # point-to-point goal [m]
    move_time: float = num(4.0, gt=0, unit="s")  # point-to-point duration [s]
    center: tuple[float, float] = num((0.0, 0.0), unit="m")  # helix axis (x, y) [m]
    radius: float = num(2.0, gt=0, unit="m")  # helix radius [m]
    period: float = num(20.0, gt=0, unit="s")  # helix period [s]
    climb_rate: float = num(0.05, unit="m/s")  # helix vertical speed [m/s]
    height: float = num(1.0, unit="m")  # helix start height [m]
    # helix: 0 climbs steadily; P > 0 repeats the climb, z = height + (climb_rate P / 2 pi) sin(2 pi t / P) [s]
    climb_period: float = num(0.0, ge=0, unit="s")
    yaw_policy: YawPolicy = YawPolicy.FIXED
    yaw: float = num(0.0, unit="rad")  # fixed heading [rad]
    ramp_time: float = num(0.0, ge=0, unit="s")  # smooth start of a helix from rest [s] (0: start on the path at speed)
    tilt_max_deg: float = num(60.0, gt=0, lt=90, unit="deg")  # refuse references tilting beyond this [deg]


@dataclass(frozen=True)
class SensorConfig:
    """Sensor suite, rates and noise (1-sigma, per sample)."""

    suite: SensorSuite = SensorSuite.IMU_MOCAP
    mocap_rate: float = num(100.0, gt=0, unit="Hz")  # motion-capture rate [Hz]; divides the control rate
    mocap_pos_sigma: float = num(0.0035, ge=0, unit="m")  # [m]
    mocap_att_sigma_deg: float = num(0.5, ge=0, unit="deg")  # [deg]
    # age of a motion-capture sample when the estimator receives it [s] (exposure, processing, network: 5-20 ms in
    # real systems); a whole number of control steps; the EKF fuses it at its own time (quadmj.estimation.stages).
    # The default, 10 ms, is one period of the default 100 Hz motion capture (it allows the same control rates).
    mocap_latency: float = num(0.01, ge=0, le=0.1, unit="s")
    gyro_sigma: float = num(0.01, ge=0, unit="rad/s")  # [rad/s]
    accel_sigma: float = num(0.05, ge=0, unit="m/s^2")  # [m/s^2]
    gyro_bias: tuple[float, float, float] = num((0.0, 0.0, 0.0), unit="rad/s")  # constant bias [rad/s]
    accel_bias: tuple[float, float, float] = num((0.0, 0.0, 0.0), unit="m/s^2")  # constant bias [m/s^2]
    full_pos_sigma: float = num(0.0035, ge=0, unit="m")  # full-state suite [m]
    full_att_sigma: float = num(0.0087, ge=0, unit="rad")  # [rad]
    full_vel_sigma: float = num(0.01, ge=0, unit="m/s")  # [m/s]
    full_rate_sigma: float = num(0.01, ge=0, unit="rad/s")  # [rad/s]
    full_rotor_sigma: float = num(0.005, ge=0, unit="N")  # [N]


@dataclass(frozen=True)
class NoiseConfig:
    """Process noise injected into the truth (white, per control step, 1-sigma)."""

    # The disturbance scales with the airframe: a fraction of its weight and of its roll/pitch torque
    # authority (quadmj.estimation.process_sigmas), so a 30 g micro quad and a 5 kg hexacopter see the same
    # relative turbulence. The defaults give the seed's OS4 0.01 N and 2e-4 N m. An absolute value > 0
    # in force_sigma / torque_sigma replaces its fraction.
    force_frac: float = num(0.0015682584489924, ge=0, unit="")  # force disturbance 1-sigma / weight
    torque_frac: float = num(4.5325856077942e-4, ge=0, unit="")  # torque disturbance 1-sigma / torque authority
    force_sigma: float = num(0.0, ge=0, unit="N")  # absolute force disturbance, world frame [N]; 0: force_frac
    torque_sigma: float = num(0.0, ge=0, unit="N m")  # absolute torque disturbance, body frame [N m]; 0: torque_frac
    rotor_sigma: float = num(0.005, ge=0, unit="N")  # rotor command noise [N]


@dataclass(frozen=True)
class LQRConfig:
    """Tracking regulator. Weights by Bryson's rule: Q_ii = 1 / (max acceptable deviation)^2."""

    pos_max: float = num(0.02, gt=0, unit="m")  # [m]
    att_max: float = num(0.15, gt=0, unit="rad")  # [rad]
    vel_max: float = num(0.2, gt=0, unit="m/s")  # [m/s]
    rate_max: float = num(1.5, gt=0, unit="rad/s")  # [rad/s]
    rotor_max_frac: float = num(1.0, gt=0)  # rotor-state deviation as a fraction of the thrust range
    input_max_frac: float = num(0.25, gt=0)  # input deviation as a fraction of the thrust range
    integral: bool = True  # integral action on position (removes the seed's steady z error)
    # with ekf.disturbance: the learned wrench cancelled on the trim (feed-forward) instead of left to the integral
    disturbance_ff: bool = True
    int_max: float = num(0.02, gt=0, unit="m s")  # [m s] Bryson scale of the position integral
    int_clip: float = num(0.5, ge=0, unit="m s")  # anti-windup clip on the integral [m s]
    riccati: Riccati = Riccati.DISCRETE
    terminal: Terminal = Terminal.DARE  # "dare" (infinite-horizon cost-to-go at the end) or "q" (Q_T = Q)
    # "window": gains over a receding window ahead of the vehicle (bounded memory, any flight length);
    # "full": the whole flight's schedule before take-off (the oracle; memory grows with the flight)
    horizon: Horizon = Horizon.WINDOW
    # recursion beyond each segment's end [s] (its terminal cost from the DARE there); see quadmj.control.gain_window
    window_s: float = num(1.0, gt=0, le=3600.0, unit="s")
    window_thread: bool = True  # compute the next segments on a worker thread (the second core) while flying
    # The window's MuJoCo linearization at every lin_every-th reference row, the cubic through the nearest four
    # between (quadmj.plant.linearize.interpolate_knots): the gains then differ from every row's by <= 2.2e-6 on
    # helix A, 9.1e-6 on helix B (relative, measured on os4 and x250; docs/guide/lqg.md); 1: every row (exact)
    lin_every: int = num(25, ge=1, le=1000)
    # a row within lin_tol of the last linearized row's state and feed-forward (each component, SI units) re-uses
    # its linearization (0: exact repeats only, a hover's rows, so the re-use changes nothing)
    lin_tol: float = num(0.0, ge=0)
    rho_every: int = num(250, ge=1, le=1_000_000)  # the closed loop's spectral radius (a diagnostic) every n steps


@dataclass(frozen=True)
class EKFConfig:
    """Extended Kalman filter."""

    sigma0: float = num(0.001, gt=0, le=SIGMA0_MAX)  # initial covariance P0 = sigma0 * I (the seed's choice)
    init_pos_error: float = num(0.0, ge=0, unit="m")  # initial estimate offset [m] (drawn, 1-sigma per axis)
    nis_gate: float = num(0.9999, gt=0, le=1)  # chi-square quantile of the innovation gate (1 disables)
    # a group rejected this long [s] reopens its gate by inflating P (0: never)
    gate_timeout: float = num(0.1, ge=0, unit="s")
    q_scale: float = num(1.0, ge=0)  # scale of the filter's process noise relative to the injected noise
    q_floor: float = num(1e-14, ge=0)  # added to every diagonal entry of the discrete process noise (numerical floor)
    jacobian_every: int = num(25, ge=1, le=1_000_000)  # the most steps one FD Jacobian is used (1: every step)
    # A Jacobian is taken sooner when the prior has moved more than jacobian_tol from where the last one was taken
    # (attitude [rad], body rates and velocity over 10 rad/s and 10 m/s, each actuator's force over its range:
    # quadmj.estimation.stages.jacobian_distance), and at every step while a contact acts or the IMU's innovations
    # raise the wrench's fast adaptive level; 0: the fixed schedule of jacobian_every
    jacobian_tol: float = num(0.003, ge=0, le=1)
    # The default filter carries both the external wrench and the IMU biases (README, "One filter for forces and
    # sensor errors"): a force moves the vehicle, a bias does not, and the motion capture tells them apart.
    disturbance: bool = True  # estimate an external force (world) and torque (body): 6 more states
    # force random-walk intensity [N / sqrt(s)]; 0: a constant, re-learned at gate timeouts
    dist_force_rw: float = num(0.0, ge=0, unit="N/sqrt(s)")
    dist_torque_rw: float = num(0.0, ge=0, unit="N m/sqrt(s)")  # torque random-walk intensity [N m / sqrt(s)]
    # initial 1-sigma of the force estimate: a fraction of the weight (the OS4's 0.05 N), or absolute [N] where > 0
    dist_force_sigma0_frac: float = num(0.0078, gt=0, le=10)
    dist_force_sigma0: float = num(0.0, ge=0, unit="N")
    # initial 1-sigma of the torque estimate: a fraction of the roll/pitch torque authority (the OS4's 0.005 N m), or
    # absolute [N m] where > 0
    dist_torque_sigma0_frac: float = num(0.0113, gt=0, le=10)
    dist_torque_sigma0: float = num(0.0, ge=0, unit="N m")
    imu_bias: bool = True  # estimate gyro and accelerometer biases (imu-mocap suite): 6 more states
    gyro_bias_sigma0: float = num(0.001, gt=0, unit="rad/s")  # initial 1-sigma of the gyro bias estimate [rad/s]
    # initial 1-sigma of the accelerometer bias estimate [m/s^2]
    accel_bias_sigma0: float = num(0.2, gt=0, unit="m/s^2")  # PX4 EKF2's EKF2_ABIAS_INIT
    gyro_bias_rw: float = num(0.0, ge=0, unit="rad/s/sqrt(s)")  # gyro bias random walk [rad/s / sqrt(s)]; 0: a constant
    # accelerometer bias random walk [m/s^2 / sqrt(s)]; 0: a constant
    accel_bias_rw: float = num(0.0, ge=0, unit="m/s^2/sqrt(s)")
    # pre-flight static alignment [s] (quadmj.estimation.align): the vehicle at rest before take-off, its gyro and
    # accelerometer samples give the biases' prior (mean and covariance) instead of the zero-mean sigma0 above,
    # as PX4's EKF2 and every INS start on the ground; 0: no ground phase (the priors above)
    align_s: float = num(2.0, ge=0, le=600, unit="s")
    # The wrench's adjustable-level process noise (quadmj.estimation.adapt.adapt_wrench_noise; imu-mocap suite):
    # while the IMU's fading mean NIS per dof exceeds wrench_adapt_nis, the force and torque states random-walk
    # up to these fractions of the weight and of the torque authority per sqrt(s) (0: off)
    wrench_adapt_force: float = num(0.2, ge=0, unit="1/sqrt(s)")
    wrench_adapt_torque: float = num(0.05, ge=0, unit="1/sqrt(s)")
    wrench_adapt_nis: float = num(2.0, gt=1, le=100)  # mean IMU NIS per dof where the level starts to rise
    wrench_adapt_tau: float = num(0.02, gt=0, le=10, unit="s")  # fading-memory time constant of that mean [s]
    # ... and a slow drift level: while the IMU's slow mean NIS per dof (memory wrench_drift_tau) stays above
    # wrench_drift_nis the level grows (a 10 % excess fills it in wrench_drift_tau), adding a random walk of
    # wrench_drift times the fast level's (0.016: 0.02 N/sqrt(s) on the OS4), so that a wind's drag, which changes
    # along the path, stays consistent (0: off)
    wrench_drift: float = num(0.016, ge=0, le=1)
    wrench_drift_nis: float = num(1.05, gt=1, le=100)
    wrench_drift_tau: float = num(1.0, gt=0, le=100, unit="s")
    # ... and a test for a sensor error that appears in flight (adapt.bias_test): when the motion capture sees the
    # vehicle fall behind the prediction against a newly learned force (the force less its slow mean, memory
    # bias_test_tau), a CUSUM (allowance bias_test_k sigmas per sample, alarm at bias_test_h) lets the
    # accelerometer bias take that force over
    bias_test_k: float = num(0.5, ge=0, le=10)
    bias_test_h: float = num(8.0, gt=0, le=1000)
    bias_test_tau: float = num(1.0, gt=0, le=100, unit="s")
    # fuse a late motion-capture sample at the step it was taken (re-propagating the steps since); false fuses it
    # as if it were current (a filter that ignores sensors.mocap_latency: for comparison)
    delayed_fusion: bool = True
    # watch each rotor's effectiveness in the wrench the IMU measures (quadmj.estimation.rotor_monitor): a rotor
    # found lost ends the flight with status rotor_lost when the others cannot control the vehicle
    rotor_monitor: bool = True
    # a loss that leaves no hover with the heading held: give the heading up, hold position in the relaxed hover and
    # land (quadmj.flight.relaxed_landing, status rotor_lost_landed); false: the flight ends rotor_lost at once
    relaxed_hover: bool = True


@dataclass(frozen=True)
class FaultConfig:
    """Scheduled faults (times in seconds from take-off, before the flight's end; -1: no such fault)."""

    rotor_index: int = num(0, ge=0)  # below the airframe's rotor count (checked against the model)
    rotor_start: float = num(-1.0, unit="s")
    rotor_scale: float = num(0.8, ge=0, le=1)  # remaining thrust fraction of the failed rotor
    mocap_dropout_start: float = num(-1.0, unit="s")
    mocap_dropout_duration: float = num(0.5, gt=0, unit="s")
    mocap_stuck_start: float = num(-1.0, unit="s")
    mocap_stuck_duration: float = num(0.5, gt=0, unit="s")
    mocap_glitch_time: float = num(-1.0, unit="s")
    mocap_glitch: tuple[float, float, float] = num((1.0, 0.0, 0.0), unit="m")  # [m]
    gust_start: float = num(-1.0, unit="s")
    gust_duration: float = num(1.0, gt=0, unit="s")
    gust_speed: tuple[float, float, float] = num((3.0, 0.0, 0.0), unit="m/s")  # peak air speed (1 - cos) [m/s]
    wind: tuple[float, float, float] = num((0.0, 0.0, 0.0), unit="m/s")  # steady wind [m/s]
    # an IMU bias that appears in flight (a knock, a thermal shift): added to sensors.*_bias from that time on,
    # so the pre-flight alignment (ekf.align_s) cannot have seen it
    gyro_bias_start: float = num(-1.0, unit="s")
    gyro_bias_step: tuple[float, float, float] = num((0.01, 0.0, 0.0), unit="rad/s")  # [rad/s, gyro frame]
    accel_bias_start: float = num(-1.0, unit="s")
    accel_bias_step: tuple[float, float, float] = num((0.7, 0.0, 0.0), unit="m/s^2")  # [m/s^2, accel frame]


def _keepout(spec: str):
    """A keep-out spec parsed (``guidance.obstacles``' items): :func:`quadmj.guidance.obstacles.parse_obstacle`."""
    from quadmj.guidance.obstacles import parse_obstacle

    return parse_obstacle(spec)


@dataclass(frozen=True)
class GuidanceConfig:
    """Guidance in the loop: convex re-planning in flight from the estimate (flights of a plan: ``fly convex``)."""

    replan_hz: float = num(0.0, ge=0, unit="Hz")  # re-plans per second from the EKF's estimate [Hz]; 0: never
    replan_nodes: int = num(50, ge=4, le=400)  # intervals of each re-plan (the whole remaining time)
    # time-to-go below which re-planning stops and the last plan is flown out to its goal, then held [s]
    replan_floor_s: float = num(0.3, gt=0, unit="s")
    # from the estimate a re-plan starts from to the step its plan takes over [s]; the re-plan is computed on a
    # worker thread (the second core) meanwhile. -1 (or the period itself): one re-plan period, the only value
    # supported (shorter ones let the re-plans absorb the tracking error: see quadmj.guidance.inflight)
    replan_latency_s: float = num(-1.0, ge=-1, unit="s")
    # gain recursion beyond each re-plan's rows [s] (terminal cost: the DARE there); 0.05 s: README, "Re-planning"
    replan_window_s: float = num(0.05, gt=0, le=10.0, unit="s")
    replan_lin_every: int = num(10, ge=1, le=1000)  # linearize MuJoCo at every n-th row of a re-plan, interpolate
    # the thrust a re-plan starts from: "plan" (the plan in force's, the feed-forward commanded: smooth) or
    # "estimate" (the estimated rotor thrust along the estimated attitude, feedback and its noise included)
    replan_thrust: str = text("plan", choices=("plan", "estimate"))
    # a scenario's plan (reference.kind = "plan": from reference.position to reference.goal in reference.move_time)
    objective: str = text("energy", choices=("energy", "fuel"))
    # the goal moves at this flight time [s] to goal_change, due goal_change_tf later (-1: never; needs re-planning)
    goal_change_time: float = num(-1.0, unit="s")
    goal_change: tuple[float, float, float] = num((0.0, 0.0, 1.0), unit="m")  # the moved goal [m, world]
    goal_change_tf: float = num(2.0, gt=0, unit="s")  # time allowed to reach the moved goal [s]
    # keep-out zones of the world (quadmj plan's language: sphere:X,Y,Z,R, sphere:X,Y,Z,R@T:VX,VY,VZ moving from
    # T s, cylinder:X,Y,R): the plan avoids them as seen at take-off, re-plans (SCvx) as seen at each re-plan
    obstacles: tuple[str, ...] = field(default=(), metadata={"parser": _keepout})
    # the plans of a flight keep this much farther from each keep-out than its radius [m] (room for the tracking
    # error: the zone itself is what the vehicle must not enter, min_clearance_m)
    keepout_margin: float = num(0.05, ge=0, unit="m")


@dataclass(frozen=True)
class ScenarioConfig:
    """One flight: every parameter of a run (recorded whole in meta.json)."""

    name: str = text("custom", nonempty=True)
    run: RunConfig = field(default_factory=RunConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    lqr: LQRConfig = field(default_factory=LQRConfig)
    ekf: EKFConfig = field(default_factory=EKFConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)

    def __post_init__(self) -> None:
        # Every entry against its declared range (the field's metadata), then what ties entries together.
        check_entry(_FIELDS[ScenarioConfig]["name"], self.name, "name")
        for sec in SECTIONS:
            obj = getattr(self, sec)
            for f in dataclasses.fields(obj):
                check_entry(f, getattr(obj, f.name), f"{sec}.{f.name}")
        r = self.run
        if r.duration < 2 * r.control_dt:
            raise ConfigError(
                f"run.duration = {r.duration:g} s is shorter than two control steps "
                f"(run.control_dt = {r.control_dt:g} s)"
            )
        sn, fc = self.sensors, self.faults
        check_fault_times(fc, r.duration)
        if sn.suite == SensorSuite.FULL:  # an IMU fault on a suite without an IMU would silently never happen
            imu_faults = [k for k, on in (("sensors.accel_bias", any(sn.accel_bias)),
                                          ("sensors.gyro_bias", any(sn.gyro_bias)),
                                          ("faults.accel_bias_start", fc.accel_bias_start >= 0),
                                          ("faults.gyro_bias_start", fc.gyro_bias_start >= 0)) if on]  # fmt: skip
            if imu_faults:
                raise ConfigError(
                    f"{', '.join(imu_faults)}: an IMU bias needs the imu-mocap suite "
                    "(sensors.suite = 'full' has no IMU)"
                )
        gd = self.guidance
        if gd.obstacles:
            from quadmj.errors import GuidanceError

            for i, spec in enumerate(gd.obstacles):
                try:
                    _keepout(spec)
                except GuidanceError as exc:
                    raise ConfigError(f"guidance.obstacles[{i}]: {exc}") from None
        if gd.goal_change_time >= 0:
            if gd.replan_hz <= 0:
                raise ConfigError(
                    "guidance.goal_change_time: a moved goal is flown by re-planning (set guidance.replan_hz)"
                )
            # the change is applied at the first re-plan tick at or after goal_change_time, taking over one
            # period later: up to two periods after it
            end = gd.goal_change_time + 2.0 / gd.replan_hz + gd.goal_change_tf + 0.5
            if end > r.duration + 1e-9:
                raise ConfigError(
                    f"guidance.goal_change_time + 2 re-plan periods + goal_change_tf + 0.5 s = {end:g} s is beyond "
                    f"run.duration = {r.duration:g} s: the flight would end before the moved goal is checked"
                )
        if gd.replan_hz > 0:
            if gd.replan_hz * r.control_dt > 1.0 + 1e-9:
                raise ConfigError(
                    f"guidance.replan_hz = {gd.replan_hz:g} Hz is above the control rate "
                    f"({1.0 / r.control_dt:g} Hz): a re-plan per control step at most"
                )
            period = max(1, round(1.0 / (gd.replan_hz * r.control_dt))) * r.control_dt
            if gd.replan_latency_s > period + 1e-12:
                raise ConfigError(
                    f"guidance.replan_latency_s = {gd.replan_latency_s:g} s is longer than the re-plan period "
                    f"({period:g} s): a re-plan must take over before the next one starts"
                )
            if gd.replan_latency_s != -1.0 and abs(gd.replan_latency_s - period) > 1e-9:
                # Measured: at 0 the re-planned reference absorbs each tracking error and the flight drifts off
                # (50 mm RMSE where one period gives 1.6 mm); other latencies are not tested.
                raise ConfigError(
                    f"guidance.replan_latency_s = {gd.replan_latency_s:g} s: only one re-plan period ({period:g} s, "
                    "or -1) is supported; a shorter latency lets the re-plans absorb the tracking error"
                )
        # A finite sigma whose variance overflows (1e200) would crash the EKF's covariance instead.
        for sec in ("sensors", "noise", "ekf"):
            for f in dataclasses.fields(getattr(self, sec)):
                v = getattr(getattr(self, sec), f.name)
                noisy = "sigma" in f.name or f.name.endswith("_rw")
                if noisy and isinstance(v, float) and not math.isfinite(v * v):
                    raise ConfigError(f"{sec}.{f.name} = {v:g} is too large: its variance overflows")


FAULT_OFF = -1.0  # a fault's start that means "no such fault" (FaultConfig's default)


def fault_times(fc: FaultConfig) -> list[tuple[str, float]]:
    """``(key, start [s])`` of every scheduled fault entry of ``fc`` (its ``*_start`` and ``*_time`` fields)."""
    return [(f.name, float(getattr(fc, f.name))) for f in dataclasses.fields(fc)
            if f.name.endswith(("_start", "_time"))]  # fmt: skip


def check_fault_times(fc: FaultConfig, duration: float) -> None:
    """Refuse a fault that would never happen: a start that is negative (but not -1, none) or not before the end.

    The one check of a fault's time, whichever way it was given — ``--fault``, ``--set faults.*``, a TOML file —
    because every way ends in this config: a flight with no fault and no word said of it is what it prevents.

    Raises
    ------
    ConfigError
        Naming the entry, its value and the flight's length.
    """
    for key, t in fault_times(fc):
        if t == FAULT_OFF:
            continue
        if t < 0:
            raise _FaultTime(key, t, duration, f"faults.{key} = {t:g} s: a fault starts at a flight time >= 0 s "
                             "(or -1: no fault)")  # fmt: skip
        if t >= duration:
            raise _FaultTime(key, t, duration, f"faults.{key} = {t:g} s is not before the end of the {duration:g} s "
                             "flight (run.duration): the fault would never happen; start it earlier, fly longer, or "
                             "-1 for no fault")  # fmt: skip


class _FaultTime(ConfigError):
    """A fault time refused (:func:`check_fault_times`): the entry, its value [s] and the flight's length [s]."""

    def __init__(self, key: str, value: float, duration: float, message: str) -> None:
        super().__init__(message)
        self.key, self.value, self.duration = key, value, duration


SECTIONS = ("run", "reference", "sensors", "noise", "lqr", "ekf", "faults", "guidance")  # the dataclass-valued fields
_SECTION_TYPES = {"run": RunConfig, "reference": ReferenceConfig, "sensors": SensorConfig, "noise": NoiseConfig,
                  "lqr": LQRConfig, "ekf": EKFConfig, "faults": FaultConfig, "guidance": GuidanceConfig}  # fmt: skip
_FIELDS = {
    cls: {f.name: f for f in dataclasses.fields(cls)}
    for cls in (ScenarioConfig, RunConfig, ReferenceConfig, SensorConfig, NoiseConfig, LQRConfig, EKFConfig,
                FaultConfig, GuidanceConfig)
}  # fmt: skip


# ---------------------------------------------------------------------- generic (de)serialization
def _coerce(value: Any, typ: Any, where: str) -> Any:
    """Check and convert one TOML value to a (non-section) dataclass field's type."""
    origin = get_origin(typ)
    if isinstance(typ, type) and issubclass(typ, StrEnum):
        try:
            return typ(value)
        except ValueError:
            raise ConfigError(f"{where} = {value!r} is not one of {[e.value for e in typ]}") from None
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where} must be finite, got {value!r}")
        return float(value)
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    if origin is tuple and get_args(typ)[-1] is Ellipsis:  # a list of strings (e.g. keep-out specs)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where} must be a list of strings, got {value!r}")
        return tuple(_coerce(v, get_args(typ)[0], f"{where}[{i}]") for i, v in enumerate(value))
    if origin is tuple:
        args = get_args(typ)
        if not isinstance(value, list | tuple) or len(value) != len(args):
            raise ConfigError(f"{where} must be a list of {len(args)} numbers, got {value!r}")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    raise ConfigError(f"{where}: unsupported type {typ}")  # pragma: no cover - programming error


def from_dict(cls: type, data: dict, where: str = "") -> Any:
    """Build dataclass ``cls`` from a dict, refusing unknown keys with the list of valid ones.

    Every entry is checked against its type and declared range as it is read; the cross-entry checks run
    when the :class:`ScenarioConfig` is built. A refused fault time that an override of a ``--fault`` spec
    set (:func:`apply_overrides` keeps where each entry came from) is refused in that spec's words.
    """
    try:
        return _parse(cls, data, where, build=True)
    except _FaultTime as exc:
        origin = getattr(data, "origins", {}).get(f"faults.{exc.key}")
        refusal = getattr(origin, "refusal", None)
        if refusal is None:
            raise
        raise refusal(exc.value, exc.duration) from None


class _Entries(dict):
    """Config entries (a dict) that remember which override set each key (``origins``: key -> the override)."""

    origins: dict


def _parse(cls: type, data: dict, where: str, build: bool) -> Any:
    """Entries of ``data`` for dataclass ``cls`` checked and converted; the dataclass itself when ``build``."""
    if not isinstance(data, dict):
        raise ConfigError(f"[{where}] must be a table (a section), got {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        prefix = f"{where}." if where else ""
        raise ConfigError(
            f"unknown config key(s) {', '.join(prefix + str(k) for k in unknown)}; valid keys"
            f"{' in [' + where + ']' if where else ''}: {', '.join(fields)}"
        )
    out = {}
    for k, v in data.items():
        key = f"{where}.{k}" if where else k
        if dataclasses.is_dataclass(hints[k]):
            out[k] = _parse(hints[k], v, key, build)
        else:
            out[k] = _coerce(v, hints[k], key)
            check_entry(fields[k], out[k], key)
    return cls(**out) if build else out


def check_source(data: dict, source: str) -> None:
    """Check one source of entries (a TOML file) on its own, so that an error names the file.

    Raises
    ------
    ConfigError
        ``"<source>: <what is wrong>"``: unknown keys, a section given as a scalar, wrong types, out of range.
    """
    try:
        _parse(ScenarioConfig, data, "", build=False)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def to_dict(obj: Any) -> Any:
    """Plain-data view of a config (enums as strings, tuples as lists)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, StrEnum):
        return obj.value
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    return obj


def scenario_names() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


TOML_MAX_BYTES = 1 << 20  # a scenario is a few hundred bytes; anything this large is not one


def _read_toml(path: Path, what: str = "scenario file") -> dict:
    """Read and parse one TOML file; every failure is a :class:`ConfigError` naming the file."""
    if not path.exists():
        raise ConfigError(f"{path}: {what} not found")
    refuse_special(path, what=what, error=ConfigError)  # a FIFO, socket or device: said so, never opened
    if not path.is_file():
        raise ConfigError(f"{path}: {what} is not a regular file")
    body = read_text(path, what=what, max_bytes=TOML_MAX_BYTES, error=ConfigError)
    try:
        data = tomllib.loads(body)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: malformed TOML: {exc}") from None
    check_source(data, str(path))
    return _model_beside(data, path)


def _model_beside(data: dict, path: Path) -> dict:
    """A relative ``run.model`` path that names no file here but one beside the TOML file: that one.

    ``model = "quad.xml"`` in ``sub/s.toml`` next to ``sub/quad.xml`` was "quad.xml: model file not found" when
    flown from another directory; a path that exists from the current directory keeps its meaning.
    """
    run = data.get("run")
    model = run.get("model") if isinstance(run, dict) else None
    if not isinstance(model, str) or not model.strip() or Path(model).is_absolute() or Path(model).exists():
        return data
    beside = path.parent / model
    if beside.is_file():
        data = {**data, "run": {**run, "model": str(beside)}}
    return data


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``section.key=value`` overrides (values in TOML syntax; bare words are strings).

    The result remembers which override set each key (an override of a ``--fault`` spec carries its spec:
    :class:`quadmj.faultspec.Override`), so that :func:`from_dict` refuses its value in the words typed.
    """
    out = _Entries({k: dict(v) if isinstance(v, dict) else v for k, v in data.items()})
    out.origins = dict(getattr(data, "origins", {}))
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set expects key=value, got {shorten(item, quote=True)}")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ConfigError(f"--set {shorten(item, quote=True)} names no key; give section.key=value "
                              "(e.g. run.duration=2)")  # fmt: skip
        if "." not in key and key in SECTIONS:
            try:
                sec_value = tomllib.loads(f"v = {raw}")["v"]
            except tomllib.TOMLDecodeError:
                sec_value = None
            if not isinstance(sec_value, dict):
                keys = ", ".join(f.name for f in dataclasses.fields(_SECTION_TYPES[key]))
                raise ConfigError(f"--set {key}={shorten(raw)}: {key} is a section, not an entry; give "
                                  f"{key}.KEY=VALUE (its keys: {keys})")  # fmt: skip
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        parts = key.split(".")
        out.origins[key] = item
        if len(parts) == 1 and isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}  # section = {k = v}: merged, as a --config file's section is
        elif len(parts) == 1:
            out[parts[0]] = value
        elif len(parts) == 2:
            sec = out.setdefault(parts[0], {})
            if not isinstance(sec, dict):
                raise ConfigError(f"--set {key}: {parts[0]} is not a section")
            sec[parts[1]] = value
        else:
            raise ConfigError(f"--set {key}: keys are section.key")
    return out


def load_scenario(
    name_or_path: str | None = None,
    config_file: str | Sequence[str] | None = None,
    overrides: list[str] | None = None,
) -> ScenarioConfig:
    """Load a shipped scenario by name or a TOML path, then ``--config`` file entries, then ``--set``.

    ``config_file`` may be several files (``--config`` repeated), applied in order: a later one wins.

    Raises
    ------
    ConfigError
        Unknown scenario, malformed TOML, unknown keys (listing the valid ones), bad types, NaN/inf.
    """
    data: dict = {}
    if name_or_path is not None and not str(name_or_path).strip():
        raise ConfigError(f"the scenario name is empty; shipped scenarios: {', '.join(scenario_names())}")
    if name_or_path:
        path = SCENARIO_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            path = Path(name_or_path)
            refuse_special(path, what="scenario file", error=ConfigError)  # a FIFO or device: never opened
            shipped = ", ".join(scenario_names())
            if path.is_dir():
                raise ConfigError(f"{path}: a directory, not a scenario file (a TOML file or one of {shipped})")
            if not path.is_file() and (path.suffix == ".toml" or len(path.parts) > 1):
                raise ConfigError(f"{path}: scenario file not found (shipped scenarios: {shipped})")
            if not path.is_file():
                raise ConfigError(f"unknown scenario {name_or_path!r}; shipped scenarios: {shipped}")
        data = _read_toml(path)
        data.setdefault("name", Path(name_or_path).stem)
    files = [config_file] if isinstance(config_file, str | os.PathLike) else list(config_file or [])
    for cfile in files:
        if not str(cfile).strip():
            raise ConfigError("--config names no file (an empty path)")
        user = _read_toml(Path(cfile), "config file")
        for k, v in user.items():
            if isinstance(v, dict) and isinstance(data.get(k), dict):
                data[k] = {**data[k], **v}
            else:
                data[k] = v
    if overrides:
        data = apply_overrides(data, overrides)
    return from_dict(ScenarioConfig, data)
