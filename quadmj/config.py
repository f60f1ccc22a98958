"""Scenario configuration: frozen dataclasses, TOML in, unknown keys refused, ``--set`` overrides.

A scenario is one TOML file with the sections below (every key optional; defaults shown by
``quadmj fly SCENARIO --show-config``). Shipped scenarios live in ``quadmj/scenarios/``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from quadmj.errors import ConfigError

__all__ = [
    "SensorSuite",
    "ReferenceKind",
    "YawPolicy",
    "Riccati",
    "RunConfig",
    "ReferenceConfig",
    "SensorConfig",
    "NoiseConfig",
    "LQRConfig",
    "EKFConfig",
    "FaultConfig",
    "ScenarioConfig",
    "load_scenario",
    "scenario_names",
    "apply_overrides",
    "to_dict",
    "from_dict",
]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"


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


@dataclass(frozen=True)
class RunConfig:
    """Timing and bookkeeping of a flight."""

    duration: float = 10.0  # flight length [s]
    control_dt: float = 0.002  # control step [s]; an integer multiple of the model's timestep
    settle_time: float = 5.0  # metrics ignore the first settle_time seconds [s]
    seed: int = 0  # root of every random stream
    model: str = "os4"  # shipped airframe name or MJCF path
    aero: bool = True  # fluid model and rotor drag on (False: the seed's drag-free physics)
    diverge_distance: float = 5.0  # a tracking error beyond this is a divergence [m]


@dataclass(frozen=True)
class ReferenceConfig:
    """Reference trajectory parameters (those of other kinds are ignored)."""

    kind: ReferenceKind = ReferenceKind.HOVER
    position: tuple[float, float, float] = (0.0, 0.0, 1.0)  # hover point / helix start [m]
    goal: tuple[float, float, float] = (1.0, 0.0, 1.0)  # point-to-point / plan goal [m]
    move_time: float = 4.0  # point-to-point duration / plan final time [s]
    center: tuple[float, float] = (0.0, 0.0)  # helix axis (x, y) [m]
    radius: float = 2.0  # helix radius [m]
    period: float = 20.0  # helix period [s]
    climb_rate: float = 0.05  # helix vertical speed [m/s]
    height: float = 1.0  # helix start height [m]
    yaw_policy: YawPolicy = YawPolicy.FIXED
    yaw: float = 0.0  # fixed heading [rad]
    ramp_time: float = 0.0  # smooth start of a helix from rest [s] (0: start on the path at speed)
    plan_file: str = ""  # plan.json to fly (kind = plan)
    objective: str = "energy"  # guidance objective when the plan is solved here
    nodes: int = 40  # guidance knots when the plan is solved here
    tilt_max_deg: float = 60.0  # refuse references tilting beyond this [deg]


@dataclass(frozen=True)
class SensorConfig:
    """Sensor suite, rates and noise (1-sigma, per sample)."""

    suite: SensorSuite = SensorSuite.IMU_MOCAP
    mocap_rate: float = 100.0  # motion-capture rate [Hz]
    mocap_pos_sigma: float = 0.0035  # [m]
    mocap_att_sigma_deg: float = 0.5  # [deg]
    gyro_sigma: float = 0.01  # [rad/s]
    accel_sigma: float = 0.05  # [m/s^2]
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # constant bias [rad/s]
    accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # constant bias [m/s^2]
    full_pos_sigma: float = 0.0035  # full-state suite [m]
    full_att_sigma: float = 0.0087  # [rad]
    full_vel_sigma: float = 0.01  # [m/s]
    full_rate_sigma: float = 0.01  # [rad/s]
    full_rotor_sigma: float = 0.005  # [N]


@dataclass(frozen=True)
class NoiseConfig:
    """Process noise injected into the truth (white, per control step, 1-sigma)."""

    force_sigma: float = 0.01  # body force disturbance, world frame [N]
    torque_sigma: float = 2e-4  # torque disturbance, body frame [N m]
    rotor_sigma: float = 0.005  # rotor command noise [N]


@dataclass(frozen=True)
class LQRConfig:
    """Tracking regulator. Weights by Bryson's rule: Q_ii = 1 / (max acceptable deviation)^2."""

    pos_max: float = 0.02  # [m]
    att_max: float = 0.15  # [rad]
    vel_max: float = 0.2  # [m/s]
    rate_max: float = 1.5  # [rad/s]
    rotor_max_frac: float = 1.0  # rotor-state deviation as a fraction of the thrust range
    input_max_frac: float = 0.25  # input deviation as a fraction of the thrust range
    integral: bool = True  # integral action on position (removes the seed's steady z error)
    int_max: float = 0.02  # [m s] Bryson scale of the position integral
    int_clip: float = 0.5  # anti-windup clip on the integral [m s]
    riccati: Riccati = Riccati.DISCRETE
    terminal: str = "dare"  # "dare" (infinite-horizon cost-to-go at the end) or "q" (Q_T = Q)


@dataclass(frozen=True)
class EKFConfig:
    """Extended Kalman filter."""

    sigma0: float = 0.001  # initial covariance P0 = sigma0 * I (the seed's choice)
    init_pos_error: float = 0.0  # initial estimate offset [m] (drawn, 1-sigma per axis)
    nis_gate: float = 0.9999  # chi-square quantile of the innovation gate (1 disables)
    gate_timeout: float = 0.1  # a group rejected this long [s] reopens its gate by inflating P (0: never)
    q_scale: float = 1.0  # scale of the filter's process noise relative to the injected noise
    q_floor: float = 1e-14  # added to every diagonal entry of the discrete process noise (numerical floor)
    jacobian_every: int = 1  # refresh the FD Jacobian every n steps
    disturbance: bool = False  # also estimate an external force (world) and torque (body): 6 more states
    dist_force_rw: float = 0.0  # force random-walk intensity [N / sqrt(s)]; 0: a constant, re-learned at gate timeouts
    dist_torque_rw: float = 0.0  # torque random-walk intensity [N m / sqrt(s)]
    dist_force_sigma0: float = 0.05  # initial 1-sigma of the force estimate [N]
    dist_torque_sigma0: float = 0.005  # initial 1-sigma of the torque estimate [N m]
    imu_bias: bool = False  # also estimate gyro and accelerometer biases (imu-mocap suite): 6 more states
    gyro_bias_sigma0: float = 0.001  # initial 1-sigma of the gyro bias estimate [rad/s]
    accel_bias_sigma0: float = 0.02  # initial 1-sigma of the accelerometer bias estimate [m/s^2]
    gyro_bias_rw: float = 0.0  # gyro bias random walk [rad/s / sqrt(s)]; 0: a constant
    accel_bias_rw: float = 0.0  # accelerometer bias random walk [m/s^2 / sqrt(s)]; 0: a constant


@dataclass(frozen=True)
class FaultConfig:
    """Scheduled faults (times in seconds; a negative start disables the fault)."""

    rotor_index: int = 0
    rotor_start: float = -1.0
    rotor_scale: float = 0.8  # remaining thrust fraction of the failed rotor
    mocap_dropout_start: float = -1.0
    mocap_dropout_duration: float = 0.5
    mocap_stuck_start: float = -1.0
    mocap_stuck_duration: float = 0.5
    mocap_glitch_time: float = -1.0
    mocap_glitch: tuple[float, float, float] = (1.0, 0.0, 0.0)  # [m]
    gust_start: float = -1.0
    gust_duration: float = 1.0
    gust_speed: tuple[float, float, float] = (3.0, 0.0, 0.0)  # peak air speed (1 - cos) [m/s]
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)  # steady wind [m/s]


@dataclass(frozen=True)
class ScenarioConfig:
    """One flight: every parameter of a run (recorded whole in meta.json)."""

    name: str = "custom"
    run: RunConfig = field(default_factory=RunConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    lqr: LQRConfig = field(default_factory=LQRConfig)
    ekf: EKFConfig = field(default_factory=EKFConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        r = self.run
        if not r.duration > 0:
            raise ConfigError(f"run.duration must be > 0 s, got {r.duration}")
        if not r.control_dt > 0:
            raise ConfigError(f"run.control_dt must be > 0 s, got {r.control_dt}")
        if r.settle_time < 0:
            raise ConfigError(f"run.settle_time must be >= 0 s, got {r.settle_time}")
        s = self.sensors
        for name in ("mocap_pos_sigma", "mocap_att_sigma_deg", "gyro_sigma", "accel_sigma"):
            if getattr(s, name) < 0:
                raise ConfigError(f"sensors.{name} must be >= 0, got {getattr(s, name)}")
        if not s.mocap_rate > 0:
            raise ConfigError(f"sensors.mocap_rate must be > 0 Hz, got {s.mocap_rate}")
        for name in ("force_sigma", "torque_sigma", "rotor_sigma"):
            if getattr(self.noise, name) < 0:
                raise ConfigError(f"noise.{name} must be >= 0, got {getattr(self.noise, name)}")
        # A finite sigma whose variance overflows (1e200) would crash the EKF's covariance instead.
        for sec in ("sensors", "noise"):
            for f in dataclasses.fields(getattr(self, sec)):
                v = getattr(getattr(self, sec), f.name)
                if "sigma" in f.name and isinstance(v, float) and not math.isfinite(v * v):
                    raise ConfigError(f"{sec}.{f.name} = {v:g} is too large: its variance overflows")
        if not self.ekf.sigma0 > 0:
            raise ConfigError(f"ekf.sigma0 must be > 0, got {self.ekf.sigma0}")
        if self.ekf.jacobian_every < 1:
            raise ConfigError(f"ekf.jacobian_every must be >= 1, got {self.ekf.jacobian_every}")
        if not 0 < self.ekf.nis_gate <= 1:
            raise ConfigError(f"ekf.nis_gate must be a probability in (0, 1], got {self.ekf.nis_gate}")
        for name in ("dist_force_rw", "dist_torque_rw", "gyro_bias_rw", "accel_bias_rw"):
            v = getattr(self.ekf, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"ekf.{name} must be >= 0 (a random-walk intensity; 0: a constant), got {v}")
        for name in ("dist_force_sigma0", "dist_torque_sigma0", "gyro_bias_sigma0", "accel_bias_sigma0"):
            v = getattr(self.ekf, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"ekf.{name} must be > 0 (an initial 1-sigma), got {v}")
        ref = self.reference
        if ref.kind == ReferenceKind.HELIX:
            if not ref.radius > 0 or not ref.period > 0:
                raise ConfigError(f"helix radius and period must be > 0, got {ref.radius} m, {ref.period} s")


# ---------------------------------------------------------------------- generic (de)serialization
def _coerce(value: Any, typ: Any, where: str) -> Any:
    """Check and convert one TOML value to a dataclass field's type."""
    origin = get_origin(typ)
    if dataclasses.is_dataclass(typ):
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a table, got {value!r}")
        return from_dict(typ, value, where)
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
    if origin is tuple:
        args = get_args(typ)
        if not isinstance(value, list | tuple) or len(value) != len(args):
            raise ConfigError(f"{where} must be a list of {len(args)} numbers, got {value!r}")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    raise ConfigError(f"{where}: unsupported type {typ}")  # pragma: no cover - programming error


def from_dict(cls: type, data: dict, where: str = "") -> Any:
    """Build dataclass ``cls`` from a dict, refusing unknown keys with the list of valid ones."""
    hints = get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        prefix = f"{where}." if where else ""
        raise ConfigError(
            f"unknown config key(s) {', '.join(prefix + k for k in unknown)}; valid keys"
            f"{' in [' + where + ']' if where else ''}: {', '.join(names)}"
        )
    kwargs = {k: _coerce(v, hints[k], f"{where + '.' if where else ''}{k}") for k, v in data.items()}
    return cls(**kwargs)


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


def _read_toml(path: Path) -> dict:
    if not path.is_file():
        raise ConfigError(f"{path}: scenario file not found")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: malformed TOML: {exc}") from None


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``section.key=value`` overrides (values in TOML syntax; bare words are strings)."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set expects key=value, got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip()
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        parts = key.split(".")
        if len(parts) == 1:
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
    config_file: str | None = None,
    overrides: list[str] | None = None,
) -> ScenarioConfig:
    """Load a shipped scenario by name or a TOML path, then ``--config`` file entries, then ``--set``.

    Raises
    ------
    ConfigError
        Unknown scenario, malformed TOML, unknown keys (listing the valid ones), bad types, NaN/inf.
    """
    data: dict = {}
    if name_or_path:
        path = SCENARIO_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            path = Path(name_or_path)
            if not path.is_file():
                raise ConfigError(
                    f"unknown scenario {name_or_path!r}; shipped scenarios: {', '.join(scenario_names())}"
                )
        data = _read_toml(path)
        data.setdefault("name", Path(name_or_path).stem)
    if config_file:
        user = _read_toml(Path(config_file))
        for k, v in user.items():
            if isinstance(v, dict) and isinstance(data.get(k), dict):
                data[k] = {**data[k], **v}
            else:
                data[k] = v
    if overrides:
        data = apply_overrides(data, overrides)
    return from_dict(ScenarioConfig, data)
