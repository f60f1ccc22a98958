"""A resolved config flown into a run directory that always ends with a status.

:func:`fly_config` is the path every single flight takes (``quadmj fly``, ``fly convex``, ``compare``,
:func:`quadmj.fly`): the output path and the disk it needs checked, the airframe loaded and checked, the
flight prepared (:func:`quadmj.flight.setup.build`) — all before the run directory exists, so a refusal
leaves nothing behind — then :func:`fly_to_dir` flies it there.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from quadmj import signals
from quadmj.budget import check_disk, log_bytes_per_step
from quadmj.config import ScenarioConfig, to_dict
from quadmj.errors import ConfigError, QuadmjError
from quadmj.flight.loop import cache_ready
from quadmj.flight.setup import FlightSetup, check, load_plant, prepare
from quadmj.flight.sim import FlightResult, Progress, fly
from quadmj.runlog import RunDir, check_out_dir, default_runs_dir
from quadmj.telemetry import Observer

__all__ = ["fly_config", "fly_to_dir", "Finisher"]

Finisher = Callable[[RunDir], None]  # run on the run directory once the flight is written up (the recording)


def fly_config(
    cfg: ScenarioConfig, out: str | None = None, observers: Sequence[Observer] = (), progress: Progress | None = None,
    plan: object | None = None, meta: dict | None = None, finish: Finisher | None = None,
    notify: Callable[[str], None] | None = None, recording: bool = True,
) -> FlightResult:  # fmt: skip
    """Check, prepare and fly ``cfg`` into a new run directory (``out``, or one under ``runs/``).

    Everything that can be checked without flying (``out``, the airframe, the disk the log will take, faults,
    sensors, the first segment's reference and gains) is checked before the run directory exists: a refusal
    leaves nothing behind. (Later segments are checked ahead of the vehicle: a reference found infeasible
    there ends the flight with ``status: error`` and its log.)

    Parameters
    ----------
    cfg : ScenarioConfig
        The resolved scenario (:func:`quadmj.flight.setup.resolve`).
    out : str, optional
        The run directory to create (it must not exist, or be empty); default ``runs/<time>_<name>_s<seed>``.
    observers : sequence of Observer
        Live viewers.
    progress : callable, optional
        ``progress(phase, k, n)`` for the gains and the flight.
    plan : Plan, optional
        The plan flown (a plan flight).
    meta : dict, optional
        Entries of the caller's own for ``meta.json`` (a fault's spec).
    finish : callable, optional
        Called with the run directory once the flight is written up, whatever its status (the recording).
    notify : callable, optional
        Called with each notice line (the loop compiling, what quadmj changed in the model); None: silent.
    recording : bool
        Whether ``finish`` writes a recording as large as the log (for the disk check).
    """
    check_out_dir(out)
    plant = load_plant(cfg)
    check(plant, cfg)
    mass = getattr(plan, "mass", None)  # a Plan knows the vehicle it was made for (a polynomial does not)
    if mass is not None and abs(float(mass) - plant.mass) > 0.01 * plant.mass:
        raise ConfigError(f"the plan was made for a {float(mass):.4g} kg vehicle and {Path(plant.source).name} is "
                          f"{plant.mass:.4g} kg: fly it on the airframe it was planned for (model=... / --model)")
    # The disk the run will take, before its directory exists: the streamed log, and the recording (the log's
    # upper estimate again: a recording takes less than the log on disk, measured 0.8 of it for an hour's hover).
    n_steps = round(cfg.run.duration / cfg.run.control_dt)
    check_disk(out or default_runs_dir(), n_steps, log_bytes_per_step(plant) * (2 if recording else 1),
               what="the log and recording of this flight" if recording else "the log of this flight")  # fmt: skip
    if notify is not None and not cache_ready():
        notify("compiling the flight loop (first run after an install or an update: 2-3 minutes)")
    setup = prepare(plant, cfg, plan=plan, progress=progress)
    if notify is not None:  # what quadmj changed in the model (sensors added, physics step); also in meta.json
        for note in plant.notices:
            notify(f"notice: {note}")
    return fly_to_dir(setup, out, observers, progress, meta, finish)


def fly_to_dir(
    setup: FlightSetup, out: str | None = None, observers: Sequence[Observer] = (), progress: Progress | None = None,
    meta: dict | None = None, finish: Finisher | None = None,
) -> FlightResult:  # fmt: skip
    """Fly a prepared ``setup`` into a new run directory, which always ends with a status.

    The rule: every run directory that exists says how it ended. The flight itself records ``ok``,
    ``diverged``, ``crashed``, ``interrupted`` or ``terminated``; an error before the flight's first step (the
    truth, sensors, faults or filter refusing the set-up) or while it is written up leaves ``status: error``
    with the message in ``meta.json`` and ``metrics.json``, beside whatever was written before it. ``meta``:
    entries of the caller's own that ``meta.json`` carries from its first write
    (:meth:`quadmj.runlog.RunDir.add_meta`).

    Raises
    ------
    QuadmjError
        The set-up error, its message followed by the run directory; anything else propagates unchanged.
    """
    cfg = setup.cfg
    run_dir: RunDir | None = None
    try:
        # The claim is inside the try that writes the run up: a signal that came while the directory was made and
        # claimed is held until meta.json (status running, with the caller's entries) is in place, then raised
        # here, and the run ends "terminated" like one signalled in flight. (Raised before the try, it left the
        # claim "running": a window as long as the claim's fsync, wide on a loaded machine.)
        with signals.deferred():
            run_dir = RunDir.at(Path(out)) if out else RunDir.create(default_runs_dir(), f"{cfg.name}_s{cfg.run.seed}")
            run_dir.add_meta(meta or {})
        # The rows stream to the run directory; none are kept in memory (any flight length fits).
        result = fly(setup, observers=observers, run_dir=run_dir, progress=progress, keep_log=False)
    except BaseException as exc:
        if run_dir is None:  # refused (or signalled) before the directory was claimed: nothing to write up
            raise
        with signals.deferred():  # an error's write-up is not torn by a signal either: it is raised once written
            recorded = run_dir.finish_error(exc, {"scenario": cfg.name, "seed": cfg.run.seed, "config": to_dict(cfg)})
        if recorded and isinstance(exc, QuadmjError):
            raise type(exc)(f"{exc} (run directory {run_dir.path}: status error)") from exc
        raise
    finally:
        with signals.deferred():  # the recording ends the write-up: a signal (SIGTERM, Ctrl-C) waits until it is whole
            if progress is not None and hasattr(progress, "done"):
                progress.done()
            if finish is not None and run_dir is not None and run_dir.has_log:
                finish(run_dir)
    return result
