"""Scenario configuration: the scenario, the checks that tie its entries together, TOML in, ``--set`` overrides.

A scenario is one TOML file with the sections of :mod:`quadmj.config_sections` (every key optional; defaults
shown by ``quadmj fly SCENARIO --show-config``). Shipped scenarios live in ``quadmj/scenarios/``.

What is here: :class:`ScenarioConfig` (the eight sections together; building one runs every entry's range check
and the cross-entry checks, e.g. a fault time within the flight, an IMU bias only on a suite with an IMU, the
re-planning rates against the control rate), :func:`check_fault_times`, :func:`load_scenario` (a shipped scenario
or a TOML path, then ``--config`` files, then ``--set``), :func:`apply_overrides`, :func:`from_dict` and
:func:`to_dict` (unknown keys refused with the list of valid ones) and :func:`scenario_names`. The sections'
dataclasses and the option enums are defined in :mod:`quadmj.config_sections` and re-exported here, so every
config name is imported from this module.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
import types
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from quadmj.config_schema import check_entry, text
from quadmj.config_sections import (
    SEED_MAX,
    SIGMA0_MAX,
    EKFConfig,
    FaultConfig,
    GuidanceConfig,
    Horizon,
    LQRConfig,
    NoiseConfig,
    ReferenceConfig,
    ReferenceKind,
    Riccati,
    RunConfig,
    SensorConfig,
    SensorSuite,
    Terminal,
    YawPolicy,
    _keepout,
)
from quadmj.errors import ConfigError, shorten
from quadmj.textfile import read_text, refuse_special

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
    "ScenarioConfig",
    "load_scenario",
    "scenario_names",
    "apply_overrides",
    "to_dict",
    "from_dict",
    "SEED_MAX",
    "SIGMA0_MAX",
]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"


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
            # ... nor a motion-capture fault on a suite without a motion capture (it measures the whole state)
            mocap_faults = [k for k in ("mocap_dropout_start", "mocap_stuck_start", "mocap_glitch_time")
                            if getattr(fc, k) >= 0]  # fmt: skip
            if mocap_faults:
                raise ConfigError(
                    f"{', '.join('faults.' + k for k in mocap_faults)}: a motion-capture fault needs the imu-mocap "
                    "suite (sensors.suite = 'full' measures the whole state, without a motion capture)"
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
    if origin is types.UnionType:  # a scalar or a list of them (faults.rotor_index): the arm by the value's shape
        arms = get_args(typ)
        seq = next((a for a in arms if get_origin(a) is tuple), None)
        if seq is not None and isinstance(value, list | tuple):
            return _coerce(value, seq, where)
        scalar = next(a for a in arms if get_origin(a) is not tuple)
        if scalar is int and (isinstance(value, bool) or not isinstance(value, int)):
            raise ConfigError(f"{where} must be an integer or a list of integers, got {value!r}")
        return _coerce(value, scalar, where)
    if origin is tuple and get_args(typ)[-1] is Ellipsis:  # a list (keep-out specs; a set of rotors)
        words = "integers" if get_args(typ)[0] is int else "strings"
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where} must be a list of {words}, got {value!r}")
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
