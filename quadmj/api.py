"""The Python API: the same calls as the ``quadmj`` command, from a script or a notebook.

Each function walks the path its command walks — the same defaults, the same checks, the same run
directory — and the CLI is a thin parser over these functions (:mod:`quadmj.cli`)::

    import quadmj

    run = quadmj.fly("helix-b", seed=3, duration=5)      # writes runs/<time>_helix-b_s3, like `quadmj fly`
    print(run.status, run.metrics["pos_rmse_m"])
    df = run.to_pandas()                                  # one row per control step, columns with units
    run.report()                                          # the paper's figures, like `quadmj report`

    plan = quadmj.plan((0, 0, 1), (3, 1, 1.5), 3, obstacles=["sphere:1.5,0.5,1.25,0.3"])
    quadmj.fly(plan, replan=20)                           # like `quadmj fly convex ... --replan 20`

    table = quadmj.sweep("hover", range(4), duration=2)   # like `quadmj sweep`: a pandas DataFrame

Errors are the typed ones of :mod:`quadmj.errors` (a :class:`~quadmj.errors.QuadmjError` subclass, which
also subclasses a builtin: ``ConfigError`` is a ``ValueError``).
"""

from __future__ import annotations

import os
import sys
import types
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from quadmj import runlog, signals
from quadmj.errors import ConfigError

if TYPE_CHECKING:
    import pandas

    from quadmj.guidance.plan import Plan
    from quadmj.runlog import RunDir

__all__ = ["fly", "plan", "load_plan", "load_run", "sweep", "airframe", "Run", "Plan"]


@dataclass(frozen=True)
class Run(runlog.Run):
    """A flight's run directory read back: status, metrics, the log's arrays, a table and the figures.

    Everything :class:`quadmj.runlog.Run` holds (``meta``, ``metrics``, ``log``, ``t``, ``pos``, ``pos_ref``,
    ``pos_err``, ``nees`` …: every array in the units of :mod:`quadmj.runlog.schema`), plus
    :attr:`run_dir`, :meth:`to_pandas` and :meth:`report`.

    Examples
    --------
    >>> import quadmj
    >>> run = quadmj.fly("hover", duration=1.0)
    >>> run.status, run.n
    ('ok', 500)
    >>> df = run.to_pandas()
    >>> len(df) == run.n, "pos_z_m" in df.columns
    (True, True)
    """

    @property
    def run_dir(self) -> Path:
        """The run directory (what ``quadmj view`` and ``quadmj report`` take)."""
        if self.path is None:
            raise ConfigError("this run is held in memory: it has no run directory")
        return self.path

    def to_pandas(self) -> pandas.DataFrame:
        """One row per control step, each column named with its unit (``t_s``, ``pos_x_m``, ``thrust_0_N`` …).

        Position, velocity and attitude of the truth, the estimate and the reference (world frame; the
        quaternion ``w, x, y, z``; the angular velocity in the body frame, as MuJoCo's free joint has it),
        the position error, the rotor thrusts and controls, NEES, NIS and its degrees of freedom, power and
        energy. Rotors are numbered from 0 in actuator order.
        """
        import pandas as pd

        return pd.DataFrame(_columns(self))

    def report(self, out: str | os.PathLike | None = None, video: bool = False) -> list[Path]:
        """The paper's figures of this run (as ``quadmj report``), in ``out`` or the run directory.

        Returns
        -------
        list of pathlib.Path
            The files written.
        """
        from quadmj.viz.figures import report

        return [Path(p) for p in report(self.run_dir, video=video, out_dir=None if out is None else str(out))]


def _columns(run: runlog.Run) -> dict[str, Any]:
    """The per-step columns of :meth:`Run.to_pandas`, named with their units."""
    import numpy as np

    qa, nq = run.qpos_adr, run.nq
    dof = run.meta.get("dof_adr", 0 if qa == 0 else None)  # the free joint's first dof (older runs: by qpos_adr)
    va = None if dof is None else nq + int(dof)  # its linear (world) and angular (body) velocity in the state
    cols: dict[str, Any] = {"t_s": run.t}
    for who, arr in (("", run.state), ("est_", run.est), ("ref_", run.ref)):
        for i, ax in enumerate("xyz"):
            cols[f"{who}pos_{ax}_m"] = arr[:, qa + i]
        for i, ax in enumerate("wxyz"):
            cols[f"{who}quat_{ax}"] = arr[:, qa + 3 + i]
        if va is None:
            continue
        for i, ax in enumerate("xyz"):
            cols[f"{who}vel_{ax}_m_s"] = arr[:, va + i]
        for i, ax in enumerate("xyz"):
            cols[f"{who}angvel_{ax}_rad_s"] = arr[:, va + 3 + i]
    cols["pos_err_m"] = run.pos_err
    for i in range(run.thrust.shape[1]):
        cols[f"thrust_{i}_N"] = run.thrust[:, i]
    for i in range(run.ctrl.shape[1]):
        cols[f"ctrl_{i}"] = run.ctrl[:, i]
    cols["nees"] = run.nees
    cols["nis"] = run.nis
    cols["nis_dof"] = np.asarray(run.nis_dof)
    cols["power_W"] = run.log["power"]
    cols["energy_J"] = run.energy
    return cols


def load_run(path: str | os.PathLike) -> Run:
    """Read a run directory (one ``quadmj fly`` or :func:`fly` wrote) into a :class:`Run`.

    A run cut short (killed while flying) reads too, with its status and the rows it committed.

    Raises
    ------
    quadmj.errors.RunLogError
        One line naming the file and what is wrong.

    Examples
    --------
    >>> import quadmj
    >>> run = quadmj.fly("hover", duration=1.0)
    >>> quadmj.load_run(run.run_dir).status
    'ok'
    """
    r = runlog.load_run(path)
    return Run(path=r.path, meta=r.meta, log=r.log, metrics=r.metrics, plan=r.plan, dims=r.dims,
               logged_rows=r.logged_rows)  # fmt: skip


def _as_tuple(name: str, value: str | Iterable[str] | None) -> tuple[str, ...]:
    if value is None:
        return ()
    if isinstance(value, str | os.PathLike):
        return (os.fspath(value),)
    out = tuple(os.fspath(v) if isinstance(v, os.PathLike) else v for v in value)
    if not all(isinstance(v, str) for v in out):
        raise ConfigError(f"{name} takes strings, got {value!r}")
    return out


def _request(what, *, model, seed, duration, set, fault, sensors, replan, config, paper, hold):  # noqa: A002
    """The :class:`~quadmj.flight.setup.FlightRequest` of :func:`fly`'s arguments, and the plan flown if any."""
    from quadmj.flight.setup import FlightRequest

    common = dict(model=model, seed=seed, duration=duration,
                  set=_as_tuple("set", set), fault=fault, sensors=sensors, replan=replan,
                  config=_as_tuple("config", config), paper=bool(paper))  # fmt: skip
    if isinstance(what, str | os.PathLike) and os.fspath(what).lower().endswith(".json"):  # a saved plan
        what = load_plan(what)
    if isinstance(what, str | os.PathLike):
        if hold is not None:
            raise ConfigError("hold applies to a plan flight (quadmj.fly(plan, hold=...))")
        return FlightRequest(scenario=os.fspath(what), **common), None
    if hasattr(what, "sample") and hasattr(what, "tf"):  # a Plan (or a minimum-snap polynomial)
        objective = getattr(what, "objective", "minsnap")
        req = FlightRequest(plan_tf=float(what.tf), hold=hold, obstacles=tuple(getattr(what, "keepouts", ())),
                            name=f"convex-{objective}", **common)  # fmt: skip
        return req, what
    raise ConfigError(f"quadmj.fly flies a scenario name, a TOML path or a Plan, got {type(what).__name__}")


def _viewer_options(viewer: str, host, port, speed, linger: bool):
    from quadmj.viz.options import viewer_options

    # linger is the API's default-off switch; with no viewer it means nothing (the CLI refuses --no-linger then)
    ns = types.SimpleNamespace(viewer=viewer, host=host, port=port, speed=speed,
                               no_linger=not linger and viewer not in (None, "none"))  # fmt: skip
    try:
        return viewer_options(ns)
    except ValueError as exc:  # an unknown viewer kind (the CLI's choices refuse it before)
        raise ConfigError(f"viewer must be none, viser or rerun: {exc}") from None


def _notify(line: str) -> None:
    print(f"quadmj: {line}", file=sys.stderr, flush=True)


def _write_recording(run_dir: RunDir) -> None:
    """The headless Rerun recording of a run (``flight.rrd``); a failure is a warning, never a lost run."""
    from quadmj.errors import QuadmjError

    try:
        with signals.deferred():  # a signal inside rerun's import would become an ImportError, and be lost here
            from quadmj.viz.rerun_rec import write_rrd
    except ImportError:
        return
    try:
        write_rrd(run_dir.path)
    except QuadmjError as exc:
        print(f"quadmj: warning: no flight.rrd: {exc}", file=sys.stderr)


@signals.handling  # SIGTERM and SIGHUP end the flight as Ctrl-C does (status terminated)
def fly(
    what: str | os.PathLike | Plan = "helix-a", *, model: str | os.PathLike | None = None, seed: int | None = None,
    duration: float | None = None, set: Sequence[str] = (), fault: str | None = None, sensors: str | None = None,  # noqa: A002
    replan: float | None = None, viewer: str = "none", out: str | os.PathLike | None = None,
    config: Sequence[str | os.PathLike] = (), paper: bool = False, hold: float | None = None, recording: bool = True,
    quiet: bool = True, linger: bool = False, host: str | None = None, port: int | None = None,
    speed: float | None = None, on_flown: Callable[[Run], None] | None = None,
) -> Run:
    """Fly a scenario or a plan with the LQG in MuJoCo, into a run directory; return the run read back.

    The flight of ``quadmj fly WHAT`` (``fly convex`` for a plan): the same defaults, checks (a refusal leaves
    nothing behind) and run directory (``meta.json``, the streamed log, ``metrics.json``, ``flight.rrd``).

    Parameters
    ----------
    what : str, path or Plan
        A shipped scenario (``hover``, ``helix-a``, ``helix-b``, ``helix-cf2``, ``convex-gust`` …), a TOML
        scenario file, a :class:`Plan` (:func:`plan`) or a saved plan (a ``.json`` file, :meth:`Plan.save` or
        ``quadmj plan --out``). A plan is flown as ``fly convex`` flies it: ``t_f + hold`` seconds, metrics over
        the whole flight, re-planned around its keep-outs with ``replan``.
    model : str or path, optional
        MJCF file or shipped airframe (``os4``, ``x250``, ``cf2``); default the scenario's.
    seed : int, optional
        Root seed of every random stream; default the scenario's (0 for the shipped ones).
    duration : float, optional
        Flight length [s]; default the scenario's (refused for a plan: it lasts ``t_f + hold``).
    set : sequence of str
        ``section.key=value`` overrides, as ``--set`` (``["lqr.pos_max=0.01"]``).
    fault : str, optional
        One fault in the fault language (``"rotor:0@5x0.8"``, ``"gust@5+1:3,0,0&wind:1,0,0"``): rotors from 0.
    sensors : str, optional
        ``imu-mocap`` (IMU every step, motion capture at its rate) or ``full`` (the full state, as the paper).
    replan : float, optional
        Re-plan in flight from the estimate this many times a second [Hz] (plans only).
    viewer : str
        ``none``, ``viser`` or ``rerun``: stream the flight live to a browser (its address printed), paced
        to real time × ``speed``; with ``linger`` it keeps serving (viser replays the run) until Ctrl-C,
        otherwise it closes when the flight ends. ``quadmj view RUN_DIR`` opens any run later.
    out : str or path, optional
        The run directory (it must not exist or be empty); default ``runs/<time>_<scenario>_s<seed>``.
    config : sequence of str or path
        TOML override files, as ``--config`` (applied in order, before ``set``).
    paper : bool
        The seed's setting: no drag, full-state measurement, its 16-state EKF.
    hold : float, optional
        A plan: hover at the goal this long after ``t_f`` [s] (default 1.5; more than 0.5: the goal is checked
        0.5 s after ``t_f``, within the flight).
    recording, quiet : bool
        Write the Rerun recording ``flight.rrd`` (the CLI's unless ``--no-rrd``); no progress bar or notices.
    linger : bool
        Keep the live viewer serving after the flight until Ctrl-C (the CLI's default).
    host, port, speed : optional
        The live viewer's address (default 127.0.0.1:8080) and pace (default 1.0 × real time).
    on_flown : callable, optional
        Called with each flight's :class:`Run` before the viewer lingers (the CLI prints its summary).

    Returns
    -------
    Run
        The run directory read back (``run.status``, ``run.metrics``, ``run.to_pandas()`` …).

    Raises
    ------
    quadmj.errors.QuadmjError
        A refused option or model (``ConfigError``, ``ModelError``, ``InfeasibleReference`` …); a flight that
        diverges or loses a rotor raises ``DivergenceError`` / ``RotorLost`` after its run is written up.

    Examples
    --------
    >>> import quadmj
    >>> run = quadmj.fly("hover", seed=1, duration=1.0, set=["lqr.pos_max=0.02"])
    >>> run.status, run.meta["seed"]
    ('ok', 1)
    """
    from quadmj.flight.setup import resolve
    from quadmj.viz.live import after_flight, start_viewer

    vopts = _viewer_options(viewer, host, port, speed, linger)  # before any work: a bad host is one line
    req, the_plan = _request(what, model=model, seed=seed, duration=duration, set=set, fault=fault,
                             sensors=sensors, replan=replan, config=config, paper=paper, hold=hold)  # fmt: skip
    res = resolve(req, "quadmj fly convex" if req.is_plan else "quadmj fly")
    out = None if out is None else os.fspath(out)
    runlog.check_out_dir(out)
    ob = start_viewer(vopts)
    if ob is not None and vopts.linger:
        ob.flies_picks = True  # a scenario picked in the page is flown there once this flight ends (after_flight)
    try:
        run = _fly_resolved(res.cfg, out, ob, quiet, recording, on_flown, plan=the_plan, meta=res.meta)
    except BaseException:
        if ob is not None:
            ob.close()
        raise

    def fly_next(name: str, observer) -> Path:  # a scenario picked in the viewer, flown in it
        picked = resolve(_request(name, model=model, seed=seed, duration=None, set=set, fault=None,
                                  sensors=sensors, replan=None, config=config, paper=paper, hold=None)[0])  # fmt: skip
        return _fly_resolved(picked.cfg, None, observer, quiet, recording, on_flown).run_dir

    after_flight(vopts, ob, run.run_dir, fly_next)
    return run


def _fly_resolved(cfg, out, observer, quiet: bool, recording: bool, on_flown, plan=None, meta=None) -> Run:
    """A resolved config flown into its run directory (:func:`quadmj.flight.rundir.fly_config`), read back."""
    from quadmj.flight.rundir import fly_config

    result = fly_config(cfg, out, [observer] if observer is not None else [], None if quiet else _progress(),
                        plan=plan, meta=meta, finish=_write_recording if recording else None,
                        notify=None if quiet else _notify, recording=recording)  # fmt: skip
    run = load_run(result.run_dir.path)
    if on_flown is not None:
        on_flown(run)
    return run


def _progress():
    from quadmj.flight.progress import Progress

    return Progress(False)


def plan(
    start: Sequence[float],
    goal: Sequence[float],
    tf: float,
    *,
    objective: str = "energy",
    obstacles: Sequence[str] = (),
    model: str | os.PathLike | None = None,
) -> Plan:
    """A convex-optimal plan the LQG can fly on ``model``, from ``start`` to ``goal`` in ``tf`` seconds.

    As ``quadmj fly convex`` plans before it flies: minimum energy or fuel by lossless convexification
    (around keep-out zones by SCvx), or the seed's Problem 4 (``seed-fuel``), with the thrust, tilt and
    thrust-rate limits the airframe's LQG can follow.

    Parameters
    ----------
    start, goal : sequence of 3 floats
        Rest-to-rest end points [m], world frame (z up).
    tf : float
        Move time [s].
    objective : str
        ``energy`` (default), ``fuel`` or ``seed-fuel``.
    obstacles : sequence of str
        Keep-out zones: ``sphere:X,Y,Z,R``, ``cylinder:X,Y,R``, or ``sphere:X,Y,Z,R@T:VX,VY,VZ`` (moving from
        ``T`` s) [m, m/s, s]; each is widened by ``guidance.keepout_margin`` (0.05 m) for the tracking error. A
        sphere is planned around as it is at take-off (moving from ``T = 0``: along its motion); one that starts
        moving later is for the re-plans in flight, ``quadmj.fly(plan, replan=HZ)``: flown as planned, the
        path may cross it (the flight's ``keepout_entered`` says so).
    model : str or path, optional
        MJCF or shipped airframe whose limits the plan respects (default ``os4``).

    Returns
    -------
    Plan
        Samples exactly at any time (``plan.sample(t)``); ``plan.save(path)`` writes it as JSON.

    Raises
    ------
    ConfigError
        A bad point, time, objective or obstacle.
    quadmj.errors.GuidanceError
        The problem is infeasible (the message says which limit) or the solver failed.

    Examples
    --------
    >>> import quadmj
    >>> p = quadmj.plan((0, 0, 1), (3, 1, 1.5), 3, obstacles=["sphere:1.5,0.5,1.25,0.3"])
    >>> p.objective, p.tf, p.keepouts
    ('energy', 3.0, ('sphere:1.5,0.5,1.25,0.3',))
    """
    import math

    import numpy as np

    from quadmj.guidance.planner import KEEPOUT_MARGIN_M, OBJECTIVES, flight_plan
    from quadmj.plant import Plant

    def point(name: str, p) -> np.ndarray:
        try:
            v = np.asarray(p, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ConfigError(f"{name} must be 3 numbers X, Y, Z [m], got {p!r}") from None
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ConfigError(f"{name} must be 3 finite numbers X, Y, Z [m], got {p!r}")
        return v

    if objective not in OBJECTIVES:
        raise ConfigError(f"objective {objective!r}: choose {', '.join(OBJECTIVES)}")
    try:
        tf = float(tf)
    except (TypeError, ValueError):
        raise ConfigError(f"tf must be a time [s], got {tf!r}") from None
    if not (math.isfinite(tf) and tf > 0):
        raise ConfigError(f"tf must be a finite time > 0 s, got {tf}")
    obs = _as_tuple("obstacles", obstacles)
    plant = Plant.from_path(None if model is None else os.fspath(model))
    return flight_plan(plant, point("start", start), point("goal", goal), tf, objective, obs, KEEPOUT_MARGIN_M)


def load_plan(path: str | os.PathLike) -> Plan:
    """Read a plan written by :meth:`Plan.save` or ``quadmj plan --out``.

    Raises
    ------
    quadmj.errors.GuidanceError
        The file is missing, not JSON, or not a plan (one line saying which).
    """
    from quadmj.guidance.plan import Plan

    return Plan.from_json(path)


@signals.handling  # SIGTERM and SIGHUP end the sweep as Ctrl-C does (its rows kept)
def sweep(
    what: str | os.PathLike,
    seeds: Iterable[int],
    *,
    fault: str | Sequence[str] | None = None,
    duration: float | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    out: str | os.PathLike | None = None,
    model: str | os.PathLike | None = None,
    set: Sequence[str] = (),  # noqa: A002 - the CLI's --set
    points: int = 1000,
    quiet: bool = True,
) -> pandas.DataFrame:
    """A Monte Carlo campaign over seeds and faults, as ``quadmj sweep``: the results table, one row per flight.

    Parameters
    ----------
    what : str or path
        A shipped scenario or a TOML file.
    seeds : iterable of int
        Root seeds (``range(100)``).
    fault : str or sequence of str, optional
        Campaign arms in the fault language (``["none", "rotor:0@5x0.8"]``; ``"campaign"``: the standard set);
        default the baseline only.
    duration : float, optional
        Flight length [s].
    workers : int, optional
        Local Dask worker processes (default: the usable cores).
    scheduler : str, optional
        A Dask scheduler's address, or ``"inline"`` (one flight after the other here, no Dask).
    out : str or path, optional
        The sweep directory (default ``runs/<time>_sweep_<scenario>``).
    model : str or path, optional
        MJCF file or shipped airframe.
    set : sequence of str
        ``section.key=value`` overrides.
    points : int
        Samples per flight of the NEES/NIS series.
    quiet : bool
        No progress bar.

    Returns
    -------
    pandas.DataFrame
        One row per flight (seed, fault, status, every scalar metric); ``df.attrs["sweep_dir"]`` is the
        sweep directory (``campaign.csv``, ``results.parquet``, the figures).

    Examples
    --------
    >>> import quadmj
    >>> df = quadmj.sweep("hover", range(2), duration=1.0, scheduler="inline")
    >>> len(df), sorted(set(df["status"]))
    (2, ['ok'])
    """
    import pandas as pd

    from quadmj.campaign.sweep import run_campaign
    from quadmj.flight.setup import FlightRequest, is_whole, resolve

    if not isinstance(what, str | os.PathLike) or os.fspath(what).lower().endswith(".json"):
        got = repr(what) if isinstance(what, str | os.PathLike) or what is None else f"a {type(what).__name__}"
        raise ConfigError(f"quadmj.sweep flies a scenario name or a TOML path, got {got}")
    try:
        seeds = list(seeds)
    except TypeError:
        raise ConfigError(f"seeds must be a sequence of whole numbers (range(10), [0, 3]), got {seeds!r}") from None
    if not all(is_whole(s) for s in seeds):
        raise ConfigError(f"seeds must be whole numbers, got {seeds[:5]!r}")
    seeds = [int(s) for s in seeds]
    faults = list(_as_tuple("fault", fault)) or ["none"]
    base = resolve(FlightRequest(scenario=os.fspath(what), model=model,
                                 duration=duration, set=_as_tuple("set", set)), "quadmj sweep").cfg  # fmt: skip
    result, rd = run_campaign(base, seeds, faults, points=points, scheduler=scheduler, workers=workers,
                              out=None if out is None else os.fspath(out), quiet=quiet)  # fmt: skip
    df = pd.DataFrame(result.rows())
    df.attrs["sweep_dir"] = str(rd.path)
    return df


def airframe(model: str | os.PathLike | None = None) -> dict:
    """What quadmj reads from an MJCF: mass, inertia, rotors, mixer, trim, controllability (``quadmj info --json``).

    ``rotor_loss`` says, per rotor (and opposite pair of a quadrotor), what is left after its loss: a hover
    that keeps the heading, a relaxed hover (spinning, the heading given up) or none, with the margins.

    Examples
    --------
    >>> import quadmj
    >>> a = quadmj.airframe("os4")
    >>> len(a["rotors"]), a["controllable"]
    (4, True)
    """
    from quadmj.control.relaxed import loss_report
    from quadmj.plant import Plant
    from quadmj.plant.describe import _finite, describe

    plant = Plant.from_path(None if model is None else os.fspath(model))
    desc = describe(plant)
    # per rotor (and opposite pair on a quadrotor): hover with yaw, a relaxed hover (spinning), or none; a relaxed
    # hover's recovery from hover rehearsed on the model as a flight does before relying on it. The report is read
    # on the copy the rehearsal steps (its physics step only differs: the equilibria are MuJoCo's accelerations,
    # the same), so each relaxed hover is searched once (relaxed_hover keeps it per Plant object).
    flown = _flown(plant)
    desc["rotor_loss"] = _finite(_rehearsed(plant, loss_report(flown), flown))
    return desc


def _flown(plant):
    """A copy of ``plant`` at the physics step a flight at the default control step runs (its plan is the same)."""
    from quadmj.config_sections import RunConfig
    from quadmj.plant.stepping import substeps

    flown = plant.copy()
    substeps(flown, RunConfig().control_dt)
    return flown


def _rehearsed(plant, report: list[dict], flown=None) -> list[dict]:
    """``loss_report``'s relaxed entries with ``reached`` (a loss in hover recovers on the model) and its words.

    ``flown``: the copy of ``plant`` the rehearsal steps (:func:`_flown`; made here when not given).
    """
    from quadmj.config_sections import RunConfig
    from quadmj.control.relaxed import level_headroom
    from quadmj.flight.relaxed_landing import NoRelaxedHover, solve

    dt = RunConfig().control_dt
    flown = _flown(plant) if flown is None else flown
    for e in report:
        if e["verdict"] != "relaxed":
            continue
        try:
            got = solve(flown, tuple(e["lost"]), dt)
            e["reached"], e["rehearsal_m"], e["gains"] = True, got.rehearsal.peak_m, got.gains
        except NoRelaxedHover as exc:
            e["reached"], e["reason"] = False, str(exc).split("is not reached from hover: ", 1)[-1]
            e["headroom"] = level_headroom(plant, e["lost"])
    return report


def __getattr__(name: str):
    if name == "Plan":  # the guidance imports cvxpy: loaded when asked for
        from quadmj.guidance.plan import Plan

        return Plan
    raise AttributeError(name)
