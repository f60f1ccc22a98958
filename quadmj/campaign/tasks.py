"""What a sweep is made of: seeds, one :class:`FlightTask` per flight, what comes back, and the checks before.

:func:`build_tasks` resolves and validates every flight's configuration (scenario, overrides, fault arm,
seed) here, in the client; :func:`preflight` refuses what every flight of an arm would refuse, before a
cluster starts. A worker (:func:`quadmj.campaign.runner.fly_task`) turns a task into a
:class:`FlightSummary`; :class:`SweepResult` holds them all in task order.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from quadmj.budget import MAX_SWEEP_FLIGHTS, human_bytes, sweep_bytes
from quadmj.config import (
    SEED_MAX,
    ScenarioConfig,
    SensorSuite,
    apply_overrides,
    from_dict,
    load_scenario,
    to_dict,
)
from quadmj.errors import ConfigError
from quadmj.faultspec import FaultSpec
from quadmj.flight.setup import check, load_plant
from quadmj.plant import Plant

__all__ = [
    "FlightTask",
    "FlightSummary",
    "SweepResult",
    "parse_seeds",
    "with_overrides",
    "build_tasks",
    "preflight",
    "setup_key",
    "one_line",
]


def parse_seeds(text: str, max_count: int = MAX_SWEEP_FLIGHTS) -> list[int]:
    """Seeds from ``A..B`` (inclusive), ``A,B,C`` or a mix (``0..9,20``); each an integer in ``[0, 2^63)``.

    Counted before they are listed: ``0..99999999`` is refused at once (beyond ``max_count``), not after
    building a list of 10^8 integers.
    """
    seeds: list[int] = []
    count = 0
    for part in str(text).split(","):
        part = part.strip()
        if m := re.fullmatch(r"(\d+)\.\.(\d+)", part):
            a, b = int(m[1]), int(m[2])
            if b < a:
                raise ConfigError(f"--seeds {text!r}: range {part} is empty (end before start)")
            if b > SEED_MAX:
                raise ConfigError(f"--seeds {text!r}: seeds must be in [0, {SEED_MAX}], got {b}")
            count += b - a + 1
            if count > max_count:
                raise ConfigError(
                    f"--seeds {text!r}: {count} seeds or more, at most {max_count} flights per sweep (their summaries "
                    f"alone would take about {human_bytes(sweep_bytes(count, 1000))} at 1000 points each); "
                    "split it into several sweeps"
                )
            seeds += range(a, b + 1)
        elif re.fullmatch(r"\d+", part):
            if int(part) > SEED_MAX:
                raise ConfigError(f"--seeds {text!r}: seeds must be in [0, {SEED_MAX}], got {part}")
            seeds.append(int(part))
        else:
            raise ConfigError(f"--seeds {text!r}: expected A..B or A,B,C (non-negative integers)")
    if len(set(seeds)) != len(seeds):  # named in the option's own text (build_tasks refuses it from any caller)
        raise ConfigError(f"--seeds {text!r}: repeats a seed")
    return seeds


@dataclass(frozen=True)
class FlightTask:
    """One flight of a sweep.

    Attributes
    ----------
    index : int
        Position in the sweep (row order of the results).
    seed : int
        Root seed (also ``cfg.run.seed``).
    fault : FaultSpec
        The campaign arm.
    cfg : ScenarioConfig
        The complete scenario, fault overrides included.
    stride : int
        Decimation of the returned series [control steps] (a multiple of the motion-capture period).
    """

    index: int
    seed: int
    fault: FaultSpec
    cfg: ScenarioConfig
    stride: int


@dataclass
class FlightSummary:
    """What a worker sends back for one flight (the whole log stays in the worker).

    Attributes
    ----------
    index, seed : int
        As in the task.
    fault : str
        The fault label.
    status : str
        The flight's (:class:`quadmj.flight.sim.Status`: ``ok``, ``diverged``, ``rotor_lost``,
        ``rotor_lost_landed``, ``rotor_lost_crashed`` …), ``crashed`` (any other exception) or ``lost`` (its
        workers kept dying: Dask gave up).
    error : str or None
        One line: what went wrong.
    metrics : dict
        Scalar metrics (``metrics.json`` names) plus ``fault_onset_s``, ``fault_peak_err_m``,
        ``recovery_time_s`` (NaN: not back within 5 cm by the end) and ``end_time_s``.
    t : numpy.ndarray
        (M,) times of the decimated series [s].
    nees : numpy.ndarray
        (M,) NEES of the full tangent error (``dof`` = nx).
    nis : numpy.ndarray
        (M,) NIS of the step's accepted measurements (NaN without update).
    nis_dof : numpy.ndarray
        (M,) its degrees of freedom (0 without update).
    pos_err : numpy.ndarray
        (M,) true position error norm against the reference [m].
    dof : int
        NEES degrees of freedom (the tangent dimension nx).
    wall_s : float
        Worker wall time, setup included [s].
    worker : str
        ``host:pid`` that flew it.
    worker_deaths : int
        Worker processes that died while the flight was assigned to them (Dask flew it again elsewhere; a
        re-run is bit-identical, the seeds fix every random stream).
    """

    index: int
    seed: int
    fault: str
    status: str
    error: str | None
    metrics: dict = field(default_factory=dict)
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    nees: np.ndarray = field(default_factory=lambda: np.zeros(0))
    nis: np.ndarray = field(default_factory=lambda: np.zeros(0))
    nis_dof: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pos_err: np.ndarray = field(default_factory=lambda: np.zeros(0))
    dof: int = 0
    wall_s: float = 0.0
    worker: str = ""
    worker_deaths: int = 0

    def row(self) -> dict:
        """The results-table row: seed, fault, status, error, then every scalar metric."""
        out = {"index": self.index, "seed": self.seed, "fault": self.fault, "status": self.status, "error": self.error}
        for k in sorted(self.metrics):
            if k not in out:
                out[k] = self.metrics[k]
        out["wall_s"] = self.wall_s
        out["worker"] = self.worker
        out["worker_deaths"] = self.worker_deaths
        return out


@dataclass
class SweepResult:
    """A finished (or interrupted) sweep.

    Attributes
    ----------
    tasks : list of FlightTask
        What was asked.
    summaries : list of FlightSummary
        What came back, in task order (an interrupted sweep has fewer).
    wall_s : float
        Wall time of the flights, cluster start excluded [s].
    cluster : dict
        Where it ran: ``scheduler`` address or ``inline``, ``workers``.
    interrupted : bool
        Ctrl-C stopped it before every flight was done.
    """

    tasks: list[FlightTask]
    summaries: list[FlightSummary]
    wall_s: float
    cluster: dict
    interrupted: bool = False

    def rows(self) -> list[dict]:
        """One results-table row per flight, in task order."""
        return [s.row() for s in self.summaries]


def _stride(cfg: ScenarioConfig, max_points: int) -> int:
    """Series decimation: about ``max_points`` samples, on motion-capture steps (so NIS has its full dof)."""
    n = int(round(cfg.run.duration / cfg.run.control_dt))
    base = 1
    if cfg.sensors.suite == SensorSuite.IMU_MOCAP:
        base = max(1, int(round(1.0 / (cfg.sensors.mocap_rate * cfg.run.control_dt))))
    s = max(1, math.ceil(n / max(max_points, 1)))
    return base * math.ceil(s / base)


def with_overrides(cfg: ScenarioConfig, overrides: Sequence[str]) -> ScenarioConfig:
    """``cfg`` with ``section.key=value`` entries applied (validated like ``--set``)."""
    if not overrides:
        return cfg
    return from_dict(ScenarioConfig, apply_overrides(to_dict(cfg), list(overrides)))


def build_tasks(
    scenario: ScenarioConfig | str,
    seeds: Iterable[int],
    faults: Sequence[FaultSpec] = (FaultSpec("none"),),
    overrides: Sequence[str] = (),
    max_points: int = 1000,
) -> list[FlightTask]:
    """One task per (fault, seed), configs fully resolved and validated here, before any worker starts.

    Parameters
    ----------
    scenario : ScenarioConfig or str
        The base scenario, or a shipped scenario name / TOML path to load.
    seeds : iterable of int
        Root seeds.
    faults : sequence of FaultSpec
        Campaign arms (``parse_fault("none")`` is the baseline).
    overrides : sequence of str
        ``section.key=value`` entries applied to the base before each fault's.
    max_points : int
        Length of the returned series per flight (about).

    Raises
    ------
    ConfigError
        Any invalid entry; a fault term scheduled at or after the end of the flight.
    """
    base0 = load_scenario(scenario) if isinstance(scenario, str) else scenario
    base0 = with_overrides(base0, overrides)
    seeds = list(seeds)
    if not seeds:
        raise ConfigError("a sweep needs at least one seed")
    if len(set(seeds)) != len(seeds):  # the same flight twice: its row would count twice in every statistic
        twice = sorted(int(x) for x, c in Counter(seeds).items() if c > 1)
        raise ConfigError(f"seed given twice: {twice[:10]}")
    if not faults:
        raise ConfigError("a sweep needs at least one fault (none is the baseline)")
    labels = [f.label for f in faults]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"--fault given twice: {sorted({x for x in labels if labels.count(x) > 1})}")
    tasks: list[FlightTask] = []
    for fault in faults:
        base = with_overrides(base0, fault.overrides)
        fault.check_within(base.run.duration)
        stride = _stride(base, max_points)
        for s in seeds:
            cfg = dataclasses.replace(base, run=dataclasses.replace(base.run, seed=int(s)))
            tasks.append(FlightTask(len(tasks), int(s), fault, cfg, stride))
    return tasks


def preflight(tasks: Sequence[FlightTask]) -> None:
    """Refuse, before any cluster starts, what every flight of an arm would refuse.

    Loads each airframe once and checks each arm with :func:`quadmj.flight.setup.check` (the fault schedule,
    the sensor model, the control step, the memory one flight needs), building each distinct reference
    once (a helix beyond the thrust or tilt limits fails here).

    Raises
    ------
    ConfigError, ModelError, InfeasibleReference
        As :func:`quadmj.flight.setup.prepare` and :func:`quadmj.flight.sim.fly` would.
    """
    plants: dict[tuple, Plant] = {}
    refs: set[str] = set()
    seen: set[str] = set()
    for task in tasks:
        if task.fault.label in seen:
            continue
        seen.add(task.fault.label)
        cfg = task.cfg
        pk = (cfg.run.model, cfg.run.aero)
        if pk not in plants:
            plants[pk] = load_plant(cfg)
        key = setup_key(cfg)
        check(plants[pk], cfg, whole_reference=key not in refs)  # each distinct reference built once
        refs.add(key)


def setup_key(cfg: ScenarioConfig) -> str:
    """What the reference, the gain schedule and the re-planner depend on (not the seed, sensors, noise or EKF)."""
    r = cfg.run
    return json.dumps([r.model, r.aero, r.duration, r.control_dt, to_dict(cfg.reference), to_dict(cfg.lqr),
                       to_dict(cfg.guidance)])  # fmt: skip


def one_line(exc: BaseException) -> str:
    """An exception as one line of text (the ``error`` of a summary row; its type's name when it has no message)."""
    return " ".join(str(exc).split()) or type(exc).__name__
