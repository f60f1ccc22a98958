"""The scenario config's sections: one frozen dataclass per TOML section, and the option enums they use.

Every key of a scenario is a field here, with its type, default, declared range and unit
(:func:`quadmj.config_schema.num` / :func:`~quadmj.config_schema.text`) and its meaning in the comment beside
it; ``docs/gen_ref.py`` builds the configuration reference from these classes (their docstrings' first lines
and the fields' comments), so the page cannot drift from the code.

Sections: :class:`RunConfig` (``[run]``), :class:`ReferenceConfig` (``[reference]``), :class:`SensorConfig`
(``[sensors]``), :class:`NoiseConfig` (``[noise]``), :class:`LQRConfig` (``[lqr]``), :class:`EKFConfig`
(``[ekf]``), :class:`FaultConfig` (``[faults]``), :class:`GuidanceConfig` (``[guidance]``); options as ``str``
enums (:class:`SensorSuite`, :class:`ReferenceKind`, :class:`YawPolicy`, :class:`Riccati`, :class:`Horizon`,
:class:`Terminal`). A field checks only itself; the scenario that holds the sections together, the checks that
tie entries across sections, and reading TOML, ``--config`` files and ``--set`` overrides are in
:mod:`quadmj.config`, which re-exports every name here (``from quadmj.config import LQRConfig`` is the import
to use).

Units are SI and stated per field (seconds, metres, radians unless a name ends in ``_deg``, newtons, hertz);
positions and velocities are in the world frame (``z`` up), rates and IMU quantities in the body or sensor frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from quadmj.config_schema import num, text
from quadmj.errors import ConfigError

__all__ = [
    "SensorSuite",
    "ReferenceKind",
    "YawPolicy",
    "Riccati",
    "Horizon",
    "Terminal",
    "RunConfig",
    "ReferenceConfig",
    "SensorConfig",
    "NoiseConfig",
    "LQRConfig",
    "EKFConfig",
    "FaultConfig",
    "GuidanceConfig",
    "SEED_MAX",
    "SIGMA0_MAX",
]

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
    # control step [s]: 10 kHz at most (flight controllers run their rate loops at 1-8 kHz; 1e-6, a typo for 1e-3,
    # flew 2 s in 187 s of wall time)
    control_dt: float = num(0.002, ge=1e-4, le=1, unit="s")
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
    # quadmj.estimation.jacobians.jacobian_distance), and at every step while a contact acts or the IMU's innovations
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

    # the failed rotor (from 0, actuator order), or a list of rotors that fail together (distinct, at least one);
    # each below the airframe's rotor count (checked against the model)
    rotor_index: int | tuple[int, ...] = num(0, ge=0)
    rotor_start: float = num(-1.0, unit="s")
    rotor_scale: float = num(0.8, ge=0, le=1)  # remaining thrust fraction of each failed rotor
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

    def __post_init__(self) -> None:
        # a set of rotors checks itself (the airframe's count is checked against the model: quadmj.faults)
        idx = self.rotor_index
        if isinstance(idx, tuple):
            if not idx:
                raise ConfigError("faults.rotor_index = [] names no rotor; give an index or a list of distinct ones")
            twice = sorted({i for i in idx if idx.count(i) > 1})
            if twice:
                raise ConfigError(f"faults.rotor_index = {list(idx)} names rotor {twice[0]} twice; a rotor fails once")

    @property
    def rotor_set(self) -> tuple[int, ...]:
        """The failed rotors as a tuple (``rotor_index`` given as one index or as a list), in the order given."""
        idx = self.rotor_index
        return idx if isinstance(idx, tuple) else (idx,)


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
    # with keep-outs, SCvx re-plans this often [Hz] (at most replan_hz: every round(replan_hz / scvx_hz)-th re-plan);
    # the fast convex re-plans between are flown only when they clear every zone, else the plan in force is kept
    scvx_hz: float = num(5.0, gt=0, unit="Hz")
