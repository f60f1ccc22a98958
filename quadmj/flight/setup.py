"""The one flight set-up: what a user asks for, resolved to a config, checked once and prepared.

Every caller of a flight — the CLI (``quadmj fly``, ``fly convex``, ``compare``), the Python API
(:func:`quadmj.fly`), the campaign's workers and the bench — goes through here:

1. :class:`FlightRequest` holds what the user gave (a scenario or a plan, and the flight options);
   :func:`resolve` turns it into a :class:`Resolved` scenario config with its fault, every option checked
   (the same checks whichever way an entry was given);
2. :func:`load_plant` reads the airframe the config names; :func:`check` refuses, before any work, what
   the flight would refuse later (faults against the airframe, sensors against the MJCF, memory, the
   physics step and, for a campaign, the whole reference);
3. :func:`prepare` builds the reference source, the gain window and the first segment: a
   :class:`FlightSetup`, ready for :func:`quadmj.flight.sim.fly` (or :func:`quadmj.flight.rundir.fly_to_dir`,
   which writes the run directory).

Nothing here flies, and nothing here imports the CLI or a viewer.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from quadmj.budget import check_flight
from quadmj.config import Horizon, ReferenceKind, ScenarioConfig, load_scenario
from quadmj.control.gain_window import GainWindow, Segment, join_references, segment_bounds
from quadmj.errors import ConfigError
from quadmj.faults import FaultSchedule
from quadmj.faultspec import FaultSpec, parse_fault
from quadmj.plant import Plant
from quadmj.plant.linearize import check_controllable
from quadmj.plant.stepping import substeps
from quadmj.reference import ReferenceSource, build_reference, flat_outputs
from quadmj.sensors import NoiseStreams, SensorModel

if TYPE_CHECKING:
    import numpy as np

    from quadmj.guidance.inflight import InFlightGuidance
    from quadmj.guidance.plan import Plan

__all__ = [
    "FlightRequest",
    "Resolved",
    "FlightSetup",
    "PAPER_ENTRIES",
    "PLAN_FIXED_ENTRIES",
    "HOLD_AFTER_S",
    "resolve",
    "load_plant",
    "check",
    "prepare",
    "build",
    "toml_str",
    "SEGMENT_S",
    "FIRST_SEGMENT_S",
    "SEGMENT_GROWTH",
]

Progress = Callable[[str, int, int], None]

# the seed's setting (--paper, paper=True): no drag, full-state measurement, its 16-state EKF
PAPER_ENTRIES = {"run.aero": "false", "sensors.suite": "full", "ekf.disturbance": "false"}
# Entries a plan flight sets itself (it lasts t_f + hold, its metrics cover it all, its reference is the plan).
PLAN_FIXED_ENTRIES = ("run.duration", "run.settle_time", "reference.kind")
HOLD_AFTER_S = 1.5  # hover at the goal after t_f by default [s], so the metrics see the arrival settle
SEGMENT_S = 5.0  # seconds of flight per segment: reference rows, gains, noise and log rows in memory at a time
FIRST_SEGMENT_S = 0.5  # the first segment's [s]: computed before take-off
# each later segment up to SEGMENT_S is at most this many times the one before: a step of the loop costs about
# three of the window's (measured on helix A), so the window's worker stays ahead of the loop from the first segment
SEGMENT_GROWTH = 3.0


@dataclass(frozen=True)
class FlightRequest:
    """What a user asks to fly, before anything is resolved (the CLI's options, the API's arguments).

    Attributes
    ----------
    scenario : str or None
        A shipped scenario name or a TOML path; None for a plan flight (:attr:`plan_tf` set).
    model : str or None
        MJCF path or shipped airframe name (``run.model``); None: the scenario's.
    seed : int or None
        Root seed of every random stream (``run.seed``); None: the scenario's.
    duration : float or None
        Flight length [s] (``run.duration``); refused for a plan flight (it lasts ``t_f + hold``).
    sensors : str or None
        Sensor suite (``sensors.suite``).
    paper : bool
        The seed's setting: :data:`PAPER_ENTRIES`.
    config : tuple of str
        TOML files of overrides, applied in order before ``set``.
    set : tuple of str
        ``section.key=value`` overrides.
    fault : str or None
        One fault spec in the fault language (:mod:`quadmj.faultspec`; ``&`` joins several).
    replan : float or None
        In-flight re-planning rate [Hz] (``guidance.replan_hz``); only for plan references.
    plan_tf : float or None
        A plan flight: the plan's final time [s] (the flight lasts ``plan_tf + hold``).
    hold : float or None
        A plan flight: hover at the goal this long after ``t_f`` [s] (default :data:`HOLD_AFTER_S`, >= 0.5).
    obstacles : tuple of str
        A plan flight: the world's keep-out zones in the obstacle language (``sphere:X,Y,Z,R`` ...), for the
        re-plans and the clearance metric.
    name : str or None
        A plan flight's scenario name (e.g. ``convex-energy``).
    """

    scenario: str | None = None
    model: str | None = None
    seed: int | None = None
    duration: float | None = None
    sensors: str | None = None
    paper: bool = False
    config: tuple[str, ...] = ()
    set: tuple[str, ...] = ()
    fault: str | None = None
    replan: float | None = None
    plan_tf: float | None = None
    hold: float | None = None
    obstacles: tuple[str, ...] = ()
    name: str | None = None

    def __post_init__(self) -> None:
        # The API passes what a user's code holds: NumPy numbers, paths, a list of faults. Each is taken as what it
        # is, or refused in words (a NumPy float's repr is no TOML number; int(1.5) flew seed 1).
        for name in ("duration", "replan", "hold", "plan_tf"):
            object.__setattr__(self, name, _real(name, getattr(self, name)))
        if self.seed is not None:
            if not is_whole(self.seed):
                raise ConfigError(f"seed must be a whole number >= 0, got {self.seed!r}")
            object.__setattr__(self, "seed", int(self.seed))
        for name in ("model", "scenario"):
            v = getattr(self, name)
            if v is not None and not isinstance(v, (str, os.PathLike)):
                raise ConfigError(f"{name} must be a name or a path, got {v!r}")
            object.__setattr__(self, name, None if v is None else os.fspath(v))
        if self.fault is not None and not isinstance(self.fault, str):
            several = isinstance(self.fault, (list, tuple)) and len(self.fault) > 0
            if not (several and all(isinstance(f, str) for f in self.fault)):
                raise ConfigError(f"fault must be a fault spec (a string; '&' joins several), got {self.fault!r}")
            object.__setattr__(self, "fault", "&".join(self.fault))  # several faults in one flight
        if self.sensors is not None and not isinstance(self.sensors, str):
            raise ConfigError(f"sensors must be a suite name, got {self.sensors!r}")

    @property
    def is_plan(self) -> bool:
        """Whether this is a plan flight (flown as ``quadmj fly convex`` flies a plan)."""
        return self.plan_tf is not None


@dataclass(frozen=True)
class Resolved:
    """A request resolved: the scenario config, its fault arm and what ``meta.json`` says of the fault.

    Attributes
    ----------
    cfg : ScenarioConfig
        The complete, validated config.
    fault : FaultSpec or None
        The flight's fault arm (None without one).
    meta : dict
        Entries of ``meta.json`` from the request (``fault``: spec as written, label, overrides, onset [s]).
    """

    cfg: ScenarioConfig
    fault: FaultSpec | None = None
    meta: dict = field(default_factory=dict)


def is_whole(value) -> bool:
    """Whether ``value`` is a whole number: a Python or NumPy integer, not a bool (a seed's type)."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def _real(name: str, value):
    """``value`` as a float (a Python or NumPy number), None as None; anything else refused in words."""
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    return float(value)


def toml_str(s: str) -> str:
    """``s`` as a TOML basic string (quoted, backslashes and quotes escaped), for an override's value."""
    return '"' + str(s).replace("\\", "\\\\").replace('"', '\\"') + '"'


def _key(entry: str) -> str:
    return entry.split("=", 1)[0].strip()


def _fault(req: FlightRequest) -> FaultSpec | None:
    """The request's fault arm; refused: ``campaign`` (a sweep's arms) or an entry ``set`` sets too."""
    if req.fault is None:
        return None
    if req.fault.strip() == "campaign":
        raise ConfigError("--fault campaign is the sweep's set of arms (quadmj sweep SCENARIO --fault campaign); "
                          "a flight takes one spec")  # fmt: skip
    fault = parse_fault(req.fault)
    given = {_key(e) for e in req.set}
    clash = [k for k in (_key(o) for o in fault.overrides) if k in given]
    if clash:
        raise ConfigError(f"--fault {fault.label!r} sets {', '.join(clash)}, which --set sets too: drop one")
    return fault


def _option_entries(req: FlightRequest) -> list[str]:
    """The flags as overrides, after the user's ``set`` (a flag wins over ``--set``)."""
    over: list[str] = []
    if req.paper:
        # --paper is three entries; one the user also sets would be silently overwritten (or overwrite it).
        clash = [f"--set {k}" for k in PAPER_ENTRIES if any(_key(e) == k for e in req.set)]
        if req.sensors not in (None, "full"):
            clash.append(f"--sensors {req.sensors}")
        if clash:
            raise ConfigError(f"--paper sets {', '.join(f'{k}={v}' for k, v in PAPER_ENTRIES.items())} (no drag, "
                              f"full-state measurement, the 16-state EKF); {', '.join(clash)} contradicts it: "
                              "drop one")  # fmt: skip
        over += [f"{k}={v}" for k, v in PAPER_ENTRIES.items()]
    if req.model is not None:
        over.append(f"run.model={toml_str(req.model)}")
    if req.seed is not None:
        over.append(f"run.seed={int(req.seed)}")
    if req.duration is not None:
        over.append(f"run.duration={req.duration!r}")
    if req.sensors is not None:
        over.append(f"sensors.suite={toml_str(req.sensors)}")
    return over


def hold_after(req: FlightRequest) -> float:
    """Seconds of hover at the goal after ``t_f`` of a plan flight, checked (default :data:`HOLD_AFTER_S`)."""
    if req.hold is None:
        return HOLD_AFTER_S
    if not (math.isfinite(req.hold) and req.hold >= 0.5):
        raise ConfigError(f"--hold must be >= 0.5 s (the goal is checked 0.5 s after t_f), got {req.hold:g}")
    return float(req.hold)


def _plan_entries(req: FlightRequest, command: str) -> list[str]:
    """A plan flight's own entries: the plan as reference, ``t_f + hold`` long, metrics over all of it."""
    if req.duration is not None:
        raise ConfigError(f"--duration does not apply to {command}: the flight lasts --tf + {HOLD_AFTER_S:g} s "
                          "(fly convex: + --hold)")  # fmt: skip
    for item in req.set:
        if _key(item) in PLAN_FIXED_ENTRIES:
            raise ConfigError(f"--set {_key(item)}: {command} sets it from the plan (the flight lasts --tf + "
                              f"{HOLD_AFTER_S:g} s, metrics over all of it); drop it")  # fmt: skip
    tf = float(req.plan_tf)
    if not (math.isfinite(tf) and tf > 0):
        raise ConfigError(f"--tf must be a finite time > 0 s, got {tf}")
    extra = ['reference.kind="plan"', f"run.duration={tf + hold_after(req)!r}", "run.settle_time=0.0"]
    if req.obstacles:
        import json

        extra.append("guidance.obstacles=" + json.dumps(list(req.obstacles)))
    return extra


def _check_replan_rate(req: FlightRequest) -> None:
    if req.replan is not None and not (math.isfinite(req.replan) and req.replan >= 0):
        raise ConfigError(f"--replan must be a rate >= 0 Hz (0: no re-planning), got {req.replan:g}")


def _check_replan(req: FlightRequest, cfg: ScenarioConfig) -> None:
    if req.replan is None:
        return
    if req.replan > 0 and cfg.reference.kind != ReferenceKind.PLAN:
        raise ConfigError(f"--replan re-plans a convex plan: {req.scenario} flies a {cfg.reference.kind.value} "
                          "reference (quadmj fly convex, or a scenario with reference.kind = \"plan\")")  # fmt: skip


def resolve(req: FlightRequest, command: str = "quadmj fly") -> Resolved:
    """The request's scenario config and fault, every option checked; nothing is loaded or flown.

    Overrides apply in this order: the scenario file, ``config`` files, ``set``, a plan flight's own entries,
    the fault's entries, ``replan``, then the flags (``paper``, ``model``, ``seed``, ``duration``, ``sensors``).

    Parameters
    ----------
    req : FlightRequest
        What was asked.
    command : str
        How the user asked (named in messages: ``quadmj fly``, ``quadmj fly convex``, ``quadmj.fly``).

    Raises
    ------
    ConfigError
        Any entry out of its range or unknown, a fault the airframe-independent checks refuse (a term at or
        after the end of the flight, a negative start), ``--replan`` of a reference that is not a plan,
        ``--duration`` or a fixed entry of a plan flight, a minimum-snap scenario (flown by ``fly convex``).
    """
    fault = _fault(req)
    _check_replan_rate(req)  # in the option's words, before the config's own check of the entry
    extra = list(req.set)
    if req.is_plan:
        extra += _plan_entries(req, command)
    extra += list(fault.overrides) if fault is not None else []
    if req.replan is not None and math.isfinite(req.replan):
        extra.append(f"guidance.replan_hz={req.replan!r}")
    extra += _option_entries(req)
    cfg = load_scenario(req.scenario, list(req.config) or None, extra)
    if req.is_plan:
        cfg = dataclasses.replace(cfg, name=req.name or "convex-energy")
        # the goal is checked 0.5 s after t_f on a flown step: the last row is one control step before the end
        if hold_after(req) < 0.5 + cfg.run.control_dt - 1e-12:
            raise ConfigError(f"--hold {hold_after(req):g} s: the goal is checked 0.5 s after t_f on a flown step, so "
                              f"the hold must be at least 0.5 s + one control step ({0.5 + cfg.run.control_dt:g} s)")
    _check_replan(req, cfg)
    if fault is not None:
        fault.check_within(cfg.run.duration)
    if not req.is_plan and cfg.reference.kind == ReferenceKind.MINSNAP:
        raise ConfigError("minimum-snap references are flown with `quadmj fly convex --objective minsnap`")
    meta = {}
    if fault is not None:
        meta["fault"] = {"spec": req.fault, "label": fault.label, "overrides": list(fault.overrides),
                         "onset_s": fault.onset}  # fmt: skip
    return Resolved(cfg, fault, meta)


def load_plant(cfg: ScenarioConfig) -> Plant:
    """The airframe ``cfg`` flies (``run.model``, with or without the rotor-drag model ``run.aero``)."""
    return Plant.from_path(cfg.run.model, aero=cfg.run.aero)


def check(plant: Plant, cfg: ScenarioConfig, plan: object | None = None, whole_reference: bool = False) -> None:
    """Refuse, before any work, what the flight would refuse only once the gains are computed or in flight.

    The fault schedule against the airframe (a rotor index beyond its rotors), the sensor suite against the
    MJCF's sensors and the control rate, the physics step against the control period, and the memory one
    flight holds. ``whole_reference`` also builds the whole reference (a helix beyond the thrust or tilt
    limits anywhere along it is refused here: a campaign checks each arm once, before any worker starts;
    a single flight checks its segments ahead of the vehicle instead).

    Raises
    ------
    ConfigError, ModelError, InfeasibleReference
        As the flight itself would.
    """
    FaultSchedule(cfg.faults, plant.copy(), cfg.run.control_dt)
    SensorModel(plant, cfg.sensors, cfg.run.control_dt, 3, NoiseStreams(0))
    substeps(plant, cfg.run.control_dt, cfg.run.timestep)
    if whole_reference:  # a campaign's worker keeps its flight's log in memory
        check_flight(cfg.run.duration, cfg.run.control_dt, plant.nx)
        plan = _plan_for(plant, cfg, plan)
        build_reference(plant, flat_outputs(cfg.reference, plan), cfg.run.duration, cfg.run.control_dt,
                        cfg.reference.tilt_max_deg)  # fmt: skip


def _plan_for(plant: Plant, cfg: ScenarioConfig, plan: object | None) -> object | None:
    """The plan a flight flies: the one given, or a scenario's own (``reference.kind = "plan"``), planned here."""
    if cfg.reference.kind == ReferenceKind.PLAN and plan is None:
        from quadmj.guidance.planner import scenario_plan

        return scenario_plan(plant, cfg)
    if cfg.reference.kind == ReferenceKind.MINSNAP and plan is None:
        raise ConfigError("reference kind 'minsnap' needs a plan (quadmj fly convex --objective minsnap builds one)")
    return plan


@dataclass(frozen=True)
class FlightSetup:
    """Everything decided before the first step.

    Attributes
    ----------
    plant : Plant
        The model the controller and estimator use.
    cfg : ScenarioConfig
        The scenario.
    source : ReferenceSource
        The flight's reference, sampled window by window.
    window : GainWindow
        Where each segment's reference rows and gains come from.
    bounds : list of (int, int)
        The flight's segments (control-step ranges), in order.
    first : Segment
        The first segment, computed before take-off (its reference checked, its gains solved).
    nsub : int
        Physics steps per control step.
    plan : Plan or MinSnap or None
        The guidance plan flown, if any.
    setup_time_s : float
        Wall time of the set-up [s].
    guide : InFlightGuidance or None
        In-flight re-planning (``guidance.replan_hz > 0``): the flight's segments then start at take-over steps.
    """

    plant: Plant
    cfg: ScenarioConfig
    source: ReferenceSource
    window: GainWindow
    bounds: list[tuple[int, int]]
    first: Segment
    nsub: int
    plan: Plan | None = None
    setup_time_s: float = 0.0
    guide: InFlightGuidance | None = None

    @property
    def n(self) -> int:
        """Control steps of the flight."""
        return self.source.n

    def schedule(self) -> Segment:
        """The whole flight as one segment: every reference row and gain (memory grows with the flight).

        With ``lqr.horizon = "full"`` these are the gains the flight uses; with the window, the full-horizon
        schedule they converge to (the window's oracle) is ``GainWindow(..., None)``'s.
        """
        if self.window.full:
            return self.window.segment(0, self.n)
        segs = [self.window.segment(a, b) for a, b in self.bounds]
        return Segment(0, self.window.n, join_references([g.ref for g in segs]), _cat([g.L for g in segs]),
                       segs[-1].window_end, _cat([g.spectral_radius for g in segs]),
                       sum(g.compute_s for g in segs), sum(g.compute_cpu_s for g in segs))  # fmt: skip


def _cat(arrays: Sequence[np.ndarray]) -> np.ndarray:
    import numpy as np

    return np.concatenate(arrays)


def prepare(
    plant: Plant, cfg: ScenarioConfig, plan: object | None = None, progress: Progress | None = None
) -> FlightSetup:
    """Set a flight up: the reference source, the gain window and the first segment (checked and solved).

    With ``lqr.horizon = "window"`` (the default) the work before take-off is one segment's, whatever the
    flight's length; later segments are computed during the flight, ahead of the vehicle. With ``"full"``
    the whole schedule is computed here (and the flight's memory is checked first).
    """
    t0 = time.perf_counter()
    check_controllable(plant)
    nsub = substeps(plant, cfg.run.control_dt, cfg.run.timestep)
    full = cfg.lqr.horizon == Horizon.FULL
    if full:  # the whole schedule is held in memory: refuse before work
        check_flight(cfg.run.duration, cfg.run.control_dt, plant.nx)
    plan = _plan_for(plant, cfg, plan)
    dt = cfg.run.control_dt
    source = ReferenceSource(plant, flat_outputs(cfg.reference, plan), cfg.run.duration, dt,
                             cfg.reference.tilt_max_deg)  # fmt: skip
    cb = None if progress is None else (lambda k, n: progress("gains", k, n))
    window = GainWindow(plant, source, cfg.lqr, nsub, None if full else max(1, int(round(cfg.lqr.window_s / dt))),
                        progress=cb)  # fmt: skip
    # A short first segment: the work before take-off is small, and the worker is ahead from the start.
    seg, seg0 = (max(1, int(round(s / dt))) for s in (SEGMENT_S, FIRST_SEGMENT_S))
    guide, unit = None, 1
    if cfg.guidance.replan_hz > 0:
        from quadmj.guidance.inflight import InFlightGuidance

        guide = InFlightGuidance.for_flight(plant, cfg, source, plan, nsub)
        # segments start at take-over steps (offset + j period), so a take-over never straddles two
        o, P = guide.period + guide.latency, guide.period
        seg0 = o + P * max(0, -(-(seg0 - o) // P))
        seg, unit = P * max(1, round(seg / P)), P
    bounds = segment_bounds(source.n, seg, first=seg0, grow=SEGMENT_GROWTH, unit=unit)
    first = window.segment(*bounds[0])
    return FlightSetup(plant, cfg, source, window, bounds, first, nsub, plan, time.perf_counter() - t0, guide)


def build(
    cfg: ScenarioConfig, plan: object | None = None, progress: Progress | None = None, plant: Plant | None = None
) -> FlightSetup:
    """A ready flight from a resolved config: the airframe loaded (unless given), checked, prepared.

    The one path from a config to a :class:`FlightSetup`: :func:`load_plant`, :func:`check`, :func:`prepare`.
    """
    plant = load_plant(cfg) if plant is None else plant
    check(plant, cfg)
    return prepare(plant, cfg, plan=plan, progress=progress)
