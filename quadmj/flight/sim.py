"""The closed loop: truth -> sensors -> EKF -> TVLQR -> truth. The only place truth meets estimate.

Each control step ``k`` (seed Fig. 4, with MuJoCo in place of the Simulink plant):

1. the truth is at ``x_k``; its MJCF sensors are read (with noise, bias, dropouts);
2. the EKF corrects its prior with them (and linearizes MuJoCo at the prior);
3. the TVLQR computes rotor commands from the *estimate*, clipped to the thrust range;
4. the truth advances ``nsub`` physics steps with the commands plus rotor-command noise and force /
   torque disturbances; the EKF predicts with the commands it sent.

A flight is a :class:`Flight`: a short loop over segments (:data:`~quadmj.flight.setup.SEGMENT_S`) that calls
named steps — take the re-planner's events, fly a compiled stretch, publish it to the observers, check for a
divergence, watch the rotors — with its state in declared fields. Each segment's reference rows and TVLQR
gains come from the receding-horizon gain window (:mod:`quadmj.control.gain_window`), computed ahead of the
vehicle on a worker thread; its noise draws and fault tables are made when it starts, and its log rows go to
the run directory's streamed log (:mod:`quadmj.runlog`) and to the incremental metrics when it ends. Memory is
a segment's, whatever the flight's length (``fly(keep_log=True)`` also keeps every row). In-flight
re-planning (:class:`_Replanning`) and the rotor monitor (:class:`_RotorWatch`) each own their part.

From Python, :func:`quadmj.fly` is the front door; at this level::

    from quadmj.config import load_scenario
    from quadmj.flight.setup import build
    from quadmj.flight.sim import fly

    result = fly(build(load_scenario("helix-a")))    # -> FlightResult (log arrays, metrics)
    print(result.metrics["pos_rmse_m"])
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np

from quadmj import signals
from quadmj.budget import check_disk, check_flight, log_bytes_per_step
from quadmj.config import ReferenceKind, SensorSuite, to_dict
from quadmj.control.gain_window import (
    Segment,
    SegmentFeed,
    blank_segment,
    owned,
    remap_controls,
    remap_rows,
    without_actuator,
    write_rows,
)
from quadmj.errors import DivergenceError, QuadmjError, RotorLost, Terminated
from quadmj.flight.loop import DIV_BADQACC, DIV_NONFINITE, DIV_OK, fly_chunk
from quadmj.flight.packs import SegmentPacks, chunk_rows, log_buffers, segment_packs
from quadmj.flight.parts import FlightParts, flight_parts, process_age_s
from quadmj.flight.setup import FlightSetup
from quadmj.metrics import MetricsAccumulator
from quadmj.plant.mjc import timers_off
from quadmj.plant.stepping import substeps
from quadmj.runlog import RunDir, git_commit, versions
from quadmj.sensors import SensorModel
from quadmj.telemetry import Frame, Observer

__all__ = ["Flight", "FlightResult", "fly", "substeps", "Status", "peak_rss_mb"]

Progress = Callable[[str, int, int], None]


class Status:
    """Exit status of a flight (``metrics.json`` / ``meta.json`` ``status``)."""

    OK = "ok"
    DIVERGED = "diverged"
    CRASHED = "crashed"
    INTERRUPTED = "interrupted"
    TERMINATED = "terminated"  # SIGTERM or SIGHUP (kill, systemd, a job scheduler, a closed terminal)
    ERROR = "error"  # a typed error during the flight (e.g. the reference refused ahead of the vehicle)
    ROTOR_LOST = "rotor_lost"  # a rotor found lost (rotor monitor) that the others cannot make up for
    ROTOR_LOST_LANDED = "rotor_lost_landed"  # ... and the vehicle landed in a relaxed hover (heading given up)
    # ... flown down in the relaxed hover, but it struck the ground faster than the landing bound
    # (quadmj.flight.relaxed_landing.LANDING_MAX_M_S): not a landing
    ROTOR_LOST_CRASHED = "rotor_lost_crashed"


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far [MB] (``ru_maxrss``; the whole process, set-up included)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports kB


@dataclass
class FlightResult:
    """Outcome of a flight: log arrays (schema in :mod:`quadmj.runlog.schema`), metrics and status.

    ``log`` is empty when the flight was flown with ``keep_log=False`` (its rows are in the run directory).
    """

    log: dict
    metrics: dict
    status: str
    run_dir: RunDir | None = None
    meta: dict = field(default_factory=dict)


_CHUNK = 250  # control steps per compiled stretch (0.5 s at 500 Hz): Ctrl-C and progress stay responsive
_TIMED_CHUNK = 50  # with timing=True, step_us is the mean over stretches this long
_OBSERVED_CHUNK = 25  # with observers: frames are delivered after stretches this long (50 ms at 500 Hz)
_CHECK_EVERY = 25  # divergence checks every this many steps (inside the compiled loop)


def _meta(setup: FlightSetup, sensors: SensorModel) -> dict:
    cfg = setup.cfg
    src = setup.source
    n_path = min(src.n, 2000)
    times = np.linspace(0.0, (src.n - 1) * src.dt, n_path)
    meta = {
        "scenario": cfg.name,
        "seed": cfg.run.seed,
        "config": to_dict(cfg),
        "model": setup.plant.source,
        "dt": cfg.run.control_dt,
        "nsub": setup.nsub,
        "timestep": setup.plant.timestep,
        "control_rate_hz": 1.0 / cfg.run.control_dt,
        "model_notices": list(setup.plant.notices),
        "n_steps": src.n,
        "nq": setup.plant.model.nq,
        "nv": setup.plant.model.nv,
        "na": setup.plant.model.na,
        "qpos_adr": setup.plant.qpos_adr,
        "dof_adr": setup.plant.dof_adr,
        "rotor_names": [r.name for r in setup.plant.rotors],
        "reference": {**src.describe(), "residual": setup.first.ref.residual},
        "reference_path": src.positions(times).tolist(),
        "measurements": sensors.layout(),
        "gains": {"method": cfg.lqr.riccati.value, "integral": cfg.lqr.integral, "horizon": cfg.lqr.horizon.value,
                  "window_s": None if setup.window.full else setup.window.window_steps * src.dt,
                  "segment_steps": setup.bounds[0][1] - setup.bounds[0][0],
                  "max_spectral_radius": float(setup.first.spectral_radius.max())},
        "setup_time_s": setup.setup_time_s,
        "versions": versions(),
        "git_commit": git_commit(),
    }  # fmt: skip
    if setup.plan is not None and hasattr(setup.plan, "to_dict"):
        meta["plan_file"] = "plan.json"
    return meta


class _Replanning:
    """In-flight re-planning's part of a flight: its take-overs, written into the segment being flown.

    While it lasts, segments are filled by take-overs (no gain-window feed); when the plan in force is flown
    out, the rest of the flight's rows come from the window again (a new feed). A viewer that moves the goal
    makes it last to the end of the flight.
    """

    def __init__(self, flight: Flight) -> None:
        setup = flight.setup
        self.flight = flight
        self.guide = setup.guide.fresh()  # per flight: a sweep re-uses the setup
        self.done = False
        self.log: TextIO | None = None  # replans.jsonl of the run directory
        for ob in flight.observers:  # a viewer that moves the goal (a drag) gets the re-planner
            attach = getattr(ob, "attach_guidance", None)
            if attach is not None and attach(self.guide):
                self.guide.interactive = True
        if flight.run_dir is not None:
            self.log = open(flight.run_dir.path / "replans.jsonl", "w", encoding="utf-8")  # noqa: SIM115 - closed

    def take(self, k: int) -> None:
        """At a take-over step: the re-plan's rows into the segment; once the plan is flown out, the window's."""
        from quadmj.guidance.inflight import log_takeover

        f, guide = self.flight, self.guide
        seg = f.seg
        to, done = guide.at_step(k, f.parts.ekf.x, f.parts.ctrl.u, seg.ref.state[k - seg.k0])
        if to is not None:
            write_rows(seg, to.seg)
            f.rotors.remap_rows(to.seg.k0 - seg.k0, to.seg.k1 - seg.k0)
            f.note_segment(to.seg)
            if to.event["status"] != "idle":
                log_takeover(to, self.log, f.observers)
        if not done:
            return
        self.done = True
        k_w = to.seg.k1 if to is not None else k
        if k_w < seg.k1:
            write_rows(seg, guide.rest(k_w, seg.k1))
            f.rotors.remap_rows(k_w - seg.k0, seg.k1 - seg.k0)
        guide.close()
        if f.i_seg + 1 < len(f.bounds):
            f.setup.window.replace(seg.k1, f.setup.source.replaced(guide.flat_in_force()))
            f.new_feed(f.setup.window, f.i_seg + 1)

    def stop_before(self, k: int, k_end: int) -> int:
        """The end of a stretch from ``k``: ``k_end``, or the next take-over step before it."""
        nxt = self.guide.next_stop(k + 1)
        return nxt if nxt is not None and nxt < k_end else k_end

    def close(self) -> None:
        """Stop the re-planner's worker and close ``replans.jsonl``."""
        self.guide.close()
        if self.log is not None:
            self.log.close()


class _GiveUpYaw(Exception):  # noqa: N818 - a flow signal inside Flight.run, never seen outside it
    """A loss with no hover left: :meth:`Flight.run` flies the relaxed hover and the landing next."""

    def __init__(self, loss) -> None:
        super().__init__(loss.message())
        self.loss = loss


class _RotorWatch:
    """The rotor monitor's part of a flight: a lost rotor (or set) found, and the flight re-allocated without it.

    A loss the other rotors can make up for: from the next step on, the reference is allocated and the TVLQR
    re-solved without it (the rest of this segment now, the next ones by a new feed); a re-planned flight, or a
    reference the others cannot fly, maps the commands instead (the same wrench from the others, least-norm).
    A loss they cannot make up for ends the flight (:class:`~quadmj.errors.RotorLost`).
    """

    def __init__(self, flight: Flight) -> None:
        from quadmj.estimation.rotor_monitor import LOST_BELOW, RotorMonitor

        cfg, plant = flight.cfg, flight.plant
        self.flight = flight
        self.monitor = None
        if cfg.ekf.rotor_monitor and len(plant.rotors) > 0:
            self.monitor = RotorMonitor(plant, cfg.run.control_dt, imu=cfg.sensors.suite == SensorSuite.IMU_MOCAP)
        self.loss = None  # the monitor's verdict
        self.drop: np.ndarray | None = None  # the re-allocation map while the commands are re-mapped
        self.how: str | None = None  # how the loss was made up for: "re-solved" or "re-mapped"
        self.j = 0  # the monitor's next window starts at this row of the segment
        self.relaxed: dict = {}  # the relaxed phase's metrics (quadmj.flight.relaxed_landing)
        fc = cfg.faults
        if self.monitor is not None and cfg.ekf.relaxed_hover and fc.rotor_start >= 0 and fc.rotor_scale < LOST_BELOW:
            from quadmj.flight.relaxed_landing import solve_ahead

            # a scheduled fault the monitor will take for a loss: its relaxed plan found on a worker thread from
            # take-off, the same plan the detection would find (a function of the airframe and the lost rotors),
            # without the wait there
            solve_ahead(plant, fc.rotor_set, cfg.run.control_dt)

    def chunk(self, chunk: int) -> int:
        """Stretch length with the monitor: one of its windows at most (a verdict acts at the window's end)."""
        return chunk if self.monitor is None else min(chunk, self.monitor.window)

    def remap_segment(self, seg: Segment) -> Segment:
        """A new segment re-allocated for a rotor lost earlier (unchanged without one)."""
        return seg if self.drop is None else remap_controls(seg, self.drop, self.flight.plant, 0)

    def remap_rows(self, j0: int, j1: int) -> None:
        """Rows ``[j0, j1)`` of the flight's segment re-allocated for a rotor lost earlier (none without one)."""
        if self.drop is not None:
            remap_rows(self.flight.seg, self.drop, self.flight.plant, j0, j1)

    def watch(self, m_done: int) -> None:
        """Run the monitor over every whole window flown in this segment; act on a loss it finds."""
        if self.monitor is None:
            return
        f, lg, mon = self.flight, self.flight.lg, self.monitor
        while m_done - self.j >= mon.window:
            j0, j1 = self.j, self.j + mon.window
            loss = mon.check(f.seg.ref.t[j0:j1], lg.est[j0:j1], lg.ctrl[j0:j1], lg.meas[j0:j1], lg.rejected[j0:j1])
            self.j = j1
            if loss is not None:
                self._lost(loss, m_done)

    def _lost(self, loss, m_done: int) -> None:
        from quadmj.estimation.rotor_monitor import collective, drop_map

        f = self.flight
        self.loss = loss
        if not loss.flyable:  # no hover with the heading held: give the heading up (the relaxed hover), or end
            raise _GiveUpYaw(loss) if f.cfg.ekf.relaxed_hover else RotorLost(loss.message())
        plant, ctrl = f.plant, f.parts.ctrl
        drop = drop_map(plant, loss.lost)
        self.drop = drop
        ctrl.coll[:] = collective(plant, drop)
        if ctrl.Kff.shape[1] == 6:  # the learned wrench fed forward by the others only
            ctrl.Kff[:] = drop @ ctrl.Kff
        cols = tuple(plant.rotors[i].actuator_id for i in loss.lost)
        got = without_actuator(f.setup.window, f.seg, m_done, cols) if f.replan is None else None
        if got is None:
            f.seg = remap_controls(f.seg, drop, plant, m_done)
            self.how = "re-mapped"
        else:
            f.seg, resolved = got
            self.drop = None  # later segments come from the re-solved window
            if f.i_seg + 1 < len(f.bounds):
                f.new_feed(resolved, f.i_seg + 1)
            self.how = "re-solved"
        f.packs = f.packs._replace(ctrl=f.packs.ctrl._replace(ref_state=f.seg.ref.state, u_ref=f.seg.ref.u,
                                                              L=f.seg.L))  # fmt: skip
        ctrl.load(f.seg)

    def land(self, loss) -> tuple[str, str | None]:
        """The relaxed hover, hold and landing after ``loss`` (:mod:`quadmj.flight.relaxed_landing`); the status."""
        from quadmj.flight.relaxed_landing import LANDING_MAX_M_S, NoRelaxedHover, land

        f = self.flight
        f._flush()  # the rows flown before the loss was found
        onset = self.onset(loss)
        try:
            self.relaxed = land(f, loss, onset)
        except NoRelaxedHover as exc:
            return Status.ROTOR_LOST, f"{loss.message()}; {str(exc).split(': ', 1)[-1]}"
        except DivergenceError as exc:
            return Status.DIVERGED, f"{loss.message()}; {exc}"
        v = self.relaxed["touchdown_speed_m_s"]
        if v > LANDING_MAX_M_S:  # on the ground, but at a speed that breaks a vehicle: not a landing
            return Status.ROTOR_LOST_CRASHED, (f"{loss.message()}; touched down at {v:.2f} m/s in the relaxed hover "
                                               f"(a landing is at most {LANDING_MAX_M_S:g} m/s)")  # fmt: skip
        return Status.ROTOR_LOST_LANDED, None

    def metrics(self) -> dict:
        """The monitor's verdict and how long after the scheduled rotor fault (truth) it came; {} without a loss."""
        if self.loss is None:
            return {}
        return {**self.loss.metrics(self.onset(self.loss), self.how), **self.relaxed}

    def onset(self, loss) -> float | None:
        """The scheduled rotor fault's time [s] when it explains ``loss`` (its rotors are scheduled), else None."""
        fc = self.flight.cfg.faults
        return fc.rotor_start if fc.rotor_start >= 0 and set(loss.lost) <= set(fc.rotor_set) else None


class Flight:
    """One flight: the setup flown segment by segment, its rows to the run directory, its metrics at the end.

    Stretches of the flight run compiled (:func:`quadmj.flight.loop.fly_chunk`); Python takes over between them
    for fault events that edit the model, the re-planner's take-overs, the observers, the rotor monitor,
    progress and Ctrl-C. Observers get every step's frame, in order, after each short stretch (50 ms of flight
    at 500 Hz; a compiled call costs ~30 µs to enter). Build one and call :meth:`run` once.

    Parameters
    ----------
    setup : FlightSetup
        What to fly (:func:`quadmj.flight.setup.build`).
    observers : sequence of Observer
        Live viewers and recorders; they read frames and never drive the physics.
    run_dir : RunDir, optional
        Where the rows, ``meta.json`` and ``metrics.json`` go (None: nothing is written).
    progress : callable, optional
        ``progress("flight", k, n)`` after each stretch.
    timing : bool
        Log ``step_us``, the wall time of every control step (the benchmark).
    keep_log : bool
        Keep every row in memory for :attr:`FlightResult.log` (memory grows with the flight).
    raise_on_divergence : bool
        Raise :class:`DivergenceError` (or :class:`RotorLost`: ``rotor_lost``, ``rotor_lost_crashed``) after
        writing up a flight that ended so.
    """

    def __init__(
        self, setup: FlightSetup, observers: Sequence[Observer] = (), run_dir: RunDir | None = None,
        progress: Progress | None = None, timing: bool = False, keep_log: bool = True,
        raise_on_divergence: bool = True,
    ) -> None:  # fmt: skip
        cfg, plant = setup.cfg, setup.plant
        if run_dir is not None:
            check_disk(run_dir.path, setup.n, log_bytes_per_step(plant))
        if keep_log and not setup.window.full:  # every row is kept in memory: refuse first (prepare checked "full")
            check_flight(cfg.run.duration, cfg.run.control_dt, plant.nx)
        self.setup, self.cfg, self.plant = setup, cfg, plant
        self.observers = list(observers)
        self.run_dir, self.progress, self.timing, self.keep_log = run_dir, progress, timing, keep_log
        self.raise_on_divergence = raise_on_divergence
        self.bounds = setup.bounds
        seg_max = max(b - a for a, b in self.bounds)
        self.parts: FlightParts = flight_parts(setup, n_first=self.bounds[0][1] - self.bounds[0][0])
        self.stuck = (np.full(3, np.nan), np.full(4, np.nan))  # the mocap's last sample (a stuck reading repeats it)
        self.lg, self.P_hist = log_buffers(seg_max, plant, self.parts.sensors, self.parts.ekf)
        self.step_us = np.zeros(seg_max) if timing else None
        self.acc = MetricsAccumulator(plant.qpos_adr, plant.nx, cfg.run.settle_time,
                                      cfg.reference.radius if cfg.reference.kind == ReferenceKind.HELIX else None)
        self.kept: list[dict] = []  # every row's chunk, with keep_log
        self.n_rows = 0  # log rows written
        self.energy = 0.0  # rotor energy of the rows written [J]
        self.energy_live = 0.0  # ... of the rows published to observers [J]
        self.rho_max = 0.0  # largest closed-loop spectral radius of the gains flown
        self.resid_max = 0.0  # largest reference residual of the rows flown
        self.writer = None
        self.meta: dict = {}
        self.feed: SegmentFeed | None = None
        self.feeds: list[SegmentFeed] = []
        self.rotors = _RotorWatch(self)
        self.replan: _Replanning | None = None  # made when the flight starts (after the observers)
        self.i_seg = 0  # the segment being flown
        self.seg: Segment = setup.first  # its rows and gains
        self.m_done = 0  # rows of the current segment flown
        self.packs: SegmentPacks | None = None  # the compiled loop's view of the segment
        self.first_step_s: float | None = None  # seconds from the command's start to the first step
        chunk = _OBSERVED_CHUNK if self.observers else (_TIMED_CHUNK if timing else _CHUNK)
        self.chunk = self.rotors.chunk(chunk)
        plan = setup.plan
        self.pos_goal = np.full((setup.n, 3), np.nan) if plan is not None and hasattr(plan, "r") else None

    # ------------------------------------------------------------------ the flight, start to end
    def run(self) -> FlightResult:
        """Fly the whole setup; returns the result, or raises as :func:`fly` documents."""
        self._start()
        status, error, crash = Status.OK, None, None
        wall0 = time.perf_counter()
        try:
            with timers_off():  # MuJoCo profiling clock reads: ~25 % of a step here, never read
                for i_seg in range(len(self.bounds)):
                    self.i_seg = i_seg
                    self._begin_segment()
                    self._fly_segment()
                    self._flush()
        except _GiveUpYaw as exc:  # the relaxed hover, then a landing (or rotor_lost when there is none)
            status, error = self.rotors.land(exc.loss)
        except RotorLost as exc:
            status, error = Status.ROTOR_LOST, str(exc)
        except DivergenceError as exc:
            status, error = Status.DIVERGED, str(exc)
        except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM/SIGHUP (quadmj.errors.Terminated): the run is written up
            status, error, crash = Status.INTERRUPTED, "interrupted by the user", exc
            if isinstance(exc, Terminated):
                status, error = Status.TERMINATED, str(exc)
        except QuadmjError as exc:  # typed: found ahead of the vehicle (an infeasible reference) or by a role
            status, error, crash = Status.ERROR, str(exc), exc
        except Exception as exc:  # noqa: BLE001 - recorded, then re-raised below
            status, error, crash = Status.CRASHED, f"{type(exc).__name__}: {exc}", exc
        finally:
            for f in self.feeds:
                f.close()
            if self.replan is not None:
                self.replan.close()
        wall = time.perf_counter() - wall0
        try:
            self._flush()  # the rows of an unfinished segment (a divergence, Ctrl-C)
        finally:
            if self.writer is not None:
                self.writer.close()
        return self._finish(status, error, crash, wall)

    def _start(self) -> None:
        """``meta.json`` and the plan written, the log opened, the observers started, the loop compiled."""
        setup, run_dir, parts = self.setup, self.run_dir, self.parts
        meta = _meta(setup, parts.sensors)
        if parts.alignment is not None:
            meta["alignment"] = parts.alignment.as_dict()
        self.meta = meta
        has_plan = setup.plan is not None and hasattr(setup.plan, "to_dict")
        if run_dir is not None:
            run_dir.write_meta(meta)
            if has_plan:
                run_dir.write_json("plan.json", setup.plan.to_dict())
            self.writer = run_dir.open_log()
        info = {**meta, "run_dir": str(run_dir.path) if run_dir else None}
        if has_plan:
            info["plan"] = setup.plan.to_dict()
        for ob in self.observers:
            ob.start(info)
        if setup.guide is not None:  # segments are filled by take-overs while it lasts
            self.replan = _Replanning(self)
            self.seg = owned(setup.first)
        else:
            self.new_feed(setup.window, 0, first=setup.first)
        self.packs = self._packs()
        fly_chunk(0, 0, 0, *self.packs, self.cfg.run.diverge_distance, _CHECK_EVERY)  # compiles (or loads) the loop
        self.first_step_s = process_age_s()

    def new_feed(self, window, i_first: int, first: Segment | None = None) -> None:
        """Segments ``i_first`` on come from ``window`` (computed ahead on a worker thread); the old feed closes."""
        if self.feed is not None and first is None:
            self.feed.close()
        threaded = self.cfg.lqr.window_thread and (len(self.bounds) > 1 if first is not None else True)
        self.feed = SegmentFeed(window, self.bounds[i_first:], ahead=2, threaded=threaded, first=first)
        self.feeds.append(self.feed)

    def _packs(self):
        p = self.parts
        return segment_packs(p.truth, p.d, p.ekf, p.ctrl, p.sensors, p.faults, self.cfg, self.seg, self.setup.nsub,
                             p.w_noise, p.u_noise, self.lg, self.stuck)  # fmt: skip

    def note_segment(self, seg: Segment) -> None:
        """The gains' spectral radius and the reference's residual of rows about to be flown, for the metrics."""
        self.rho_max = max(self.rho_max, float(seg.spectral_radius.max()))
        self.resid_max = max(self.resid_max, seg.ref.residual)

    # ------------------------------------------------------------------ one segment
    def _begin_segment(self) -> None:
        """The segment's rows and gains (from the feed, or blank for take-overs), its noise, its packs."""
        if self.i_seg > 0:
            if self.feed is not None:
                seg = self.feed.get()
                self.seg = owned(seg) if self.replan is not None else seg
            else:  # re-planning: every row of this segment comes from take-overs
                self.seg = blank_segment(self.plant, self.setup.source, self.cfg.lqr.integral,
                                         *self.bounds[self.i_seg])  # fmt: skip
            self.parts.draw(self.seg.k1 - self.seg.k0)
            self.seg = self.rotors.remap_segment(self.seg)  # a rotor lost earlier: this segment re-allocated too
            self.parts.ctrl.load(self.seg)
            self.packs = self._packs()
        elif self.feed is not None:
            self.feed.get()  # the first segment (prepared)
        self.note_segment(self.seg)
        self.m_done = 0
        self.rotors.j = 0

    def _fly_segment(self) -> None:
        """Stretch by stretch to the segment's end: events, compiled steps, observers, checks, the monitor."""
        k = self.seg.k0
        rotor_k = self.parts.faults.rotor_step
        while k < self.seg.k1:
            if self.replan is not None and not self.replan.done and self.replan.guide.next_stop(k) == k:
                self.replan.take(k)
            k_end = min(self.seg.k1, k + self.chunk)
            if self.replan is not None and not self.replan.done:
                k_end = self.replan.stop_before(k, k_end)
            if k < rotor_k < k_end:
                k_end = rotor_k
            if k == rotor_k:
                self.parts.faults.at_step(k)
            k_done, code, value = self._stretch(k, k_end)
            if self.observers:
                self._publish(k - self.seg.k0, self.m_done)
            self._check(code, value)
            self.rotors.watch(self.m_done)
            if self.progress is not None:
                self.progress("flight", k_done, self.setup.n)
            k = k_done

    def _stretch(self, k: int, k_end: int) -> tuple[int, int, float]:
        """Steps ``[k, k_end)`` compiled; the divergence code and value the loop reports."""
        k0 = self.seg.k0
        tic = time.perf_counter()
        k_done, code, value = fly_chunk(k, k_end, k0, *self.packs, self.cfg.run.diverge_distance, _CHECK_EVERY)
        self.m_done = k_done - k0
        if self.timing:
            self.step_us[k - k0 : self.m_done] = (time.perf_counter() - tic) * 1e6 / max(k_done - k, 1)
        return k_done, code, value

    def _publish(self, j0: int, j1: int) -> None:
        """The frames of rows ``[j0, j1)`` of the segment to every observer, in order."""
        plant, lg, seg, qa = self.plant, self.lg, self.seg, self.plant.qpos_adr
        state, est, ctrl = lg.state, lg.est, lg.ctrl  # the segment's log rows: truth, estimate, controls
        # Rotor thrusts [N] as MuJoCo applies them: activation where lagged, else the control.
        thr = plant.rotor_thrust(plant.ctrl_force(state[j0:j1], ctrl[j0:j1]))
        th = np.maximum(thr, 0.0)
        p_coef = float(plant.power(np.ones(1))[0])  # 1 / sqrt(2 rho A)
        e_cum = self.energy_live + np.cumsum((th * np.sqrt(th)).sum(axis=1)) * (p_coef * self.cfg.run.control_dt)
        self.energy_live = float(e_cum[-1]) if len(e_cum) else self.energy_live
        pr = seg.ref.state[:, qa : qa + 3]
        P3, nan = self.P_hist[:, :3, :3], float("nan")
        for j in range(j0, j1):
            fr = Frame(seg.k0 + j, float(seg.ref.t[j]), state[j, qa : qa + 3], state[j, qa + 3 : qa + 7],
                       est[j, qa : qa + 3], est[j, qa + 3 : qa + 7], P3[j], pr[j], thr[j - j0], ctrl[j],
                       float(e_cum[j - j0]), float(lg.nis[j]), nan)  # fmt: skip
            for ob in self.observers:
                ob.update(fr)

    def _check(self, code: int, value: float) -> None:
        """Raise :class:`DivergenceError` in words for a divergence the compiled loop reported."""
        if code == DIV_OK:
            return
        tk = self.seg.ref.t[self.m_done - 1]
        if code == DIV_NONFINITE:
            raise DivergenceError(f"the state became non-finite at t = {tk:.3f} s")
        if code == DIV_BADQACC:
            raise DivergenceError(f"MuJoCo reported unstable accelerations at t = {tk:.3f} s")
        raise DivergenceError(f"tracking error {value:.2f} m exceeds run.diverge_distance = "
                              f"{self.cfg.run.diverge_distance} m at t = {tk:.3f} s")  # fmt: skip

    def _flush(self) -> None:
        """The segment's rows flown so far to the log, the metrics and (with keep_log) memory; none are left after."""
        if self.m_done == 0:
            return
        seg, m, plant = self.seg, self.m_done, self.plant
        c = chunk_rows(seg, m, self.lg, plant, self.parts.ekf.n_dist, self.cfg.run.control_dt, self.energy,
                       self.step_us)  # fmt: skip
        # The rows on disk, in the metrics and marked flushed whole: a signal that comes meanwhile (held while the
        # chunk is written) is raised after, and the unfinished-segment flush that follows it finds nothing left
        # to write. (Raised between the append and the count, it left the log holding the rows twice.)
        with signals.deferred():
            self.energy = float(c["energy"][-1])
            if self.writer is not None:
                self.writer.append(c)
            self.acc.add(c)
            self.keep_positions(seg.k0, c["state"][:, plant.qpos_adr : plant.qpos_adr + 3])
            self.n_rows += m
            if self.keep_log:
                self.kept.append(c)
            self.m_done = 0

    def keep_positions(self, k0: int, pos: np.ndarray) -> None:
        """Keep the true positions [m, world] of rows ``k0 ..`` for a plan's goal and keep-out metrics.

        None are kept without a plan; the rows grow past the plan's when the flight goes on (a relaxed landing).
        """
        if self.pos_goal is None:
            return
        end = k0 + len(pos)
        if end > len(self.pos_goal):
            grown = np.full((max(end, 2 * len(self.pos_goal)), 3), np.nan)
            grown[: len(self.pos_goal)] = self.pos_goal
            self.pos_goal = grown
        self.pos_goal[k0:end] = pos

    # ------------------------------------------------------------------ the end
    def _metrics(self, status: str, error: str | None, wall: float) -> dict:
        setup, cfg, ekf = self.setup, self.cfg, self.parts.ekf
        metrics = self.acc.result(wall, status)
        if error:
            metrics["error"] = error
        metrics["nees_dof"] = self.plant.nx
        metrics["gate_resets"] = ekf.gate_resets
        metrics["jacobian_refresh_frac"] = ekf.jacobian_refreshes / max(self.n_rows, 1)
        metrics["wrench_adapt_s"] = ekf.wrench_adapt_steps * setup.source.dt
        metrics["wrench_drift_s"] = ekf.wrench_drift_steps * setup.source.dt
        metrics["bias_alarms"] = ekf.bias_alarms
        if self.parts.alignment is not None:  # the ground phase's accelerometer-bias estimate [m/s^2, sensor frame]
            metrics["align_accel_bias_m_s2"] = [round(float(v), 6) for v in self.parts.alignment.mean[3:]]
        metrics["stale_mocap"] = ekf.stale_total
        metrics["setup_time_s"] = setup.setup_time_s
        metrics["first_step_s"] = self.first_step_s
        steps = max(self.n_rows, 1)
        metrics["window_us_per_step"] = sum(f.compute_s for f in self.feeds) / steps * 1e6
        metrics["window_cpu_us_per_step"] = sum(f.compute_cpu_s for f in self.feeds) / steps * 1e6
        metrics["window_wait_s"] = sum(f.wait_s for f in self.feeds)
        guide = self.replan.guide if self.replan is not None else None
        if self.pos_goal is not None:
            from quadmj.guidance.inflight import goal_metrics

            metrics.update(goal_metrics(setup.plan, guide, setup.source.dt, self.pos_goal, self.n_rows))
            placed = guide.placed_intervals(self.n_rows) if guide is not None else []
            if cfg.guidance.obstacles or placed:  # the config's zones and those placed in flight (a viewer's)
                from quadmj.guidance.obstacles import keepout_metrics

                metrics.update(keepout_metrics(cfg.guidance.obstacles, self.pos_goal[: self.n_rows],
                                               cfg.run.control_dt, placed))  # fmt: skip
        if guide is not None:
            metrics.update(guide.metrics())
        metrics.update(self.rotors.metrics())
        metrics["gain_max_spectral_radius"] = self.rho_max
        metrics["reference_residual"] = self.resid_max
        metrics["peak_rss_MB"] = peak_rss_mb()
        return metrics

    def _finish(self, status: str, error: str | None, crash: BaseException | None, wall: float) -> FlightResult:
        """Metrics written, status set, observers finished; then the flight's outcome raised or returned."""
        log: dict = {}
        if self.keep_log and self.kept:
            log = {key: np.concatenate([c[key] for c in self.kept]) for key in self.kept[0]}
        metrics = self._metrics(status, error, wall)
        run_dir = self.run_dir
        if run_dir is not None:
            run_dir.write_metrics(metrics)
            run_dir.set_status(status, error)
        for ob in self.observers:
            ob.finish(status)
        result = FlightResult(log=log, metrics=metrics, status=status, run_dir=run_dir, meta=self.meta)
        if status in (Status.DIVERGED, Status.ROTOR_LOST, Status.ROTOR_LOST_CRASHED) and self.raise_on_divergence:
            where = f" (partial log in {run_dir.path})" if run_dir is not None else ""
            raise (DivergenceError if status == Status.DIVERGED else RotorLost)(f"{error}{where}")
        if crash is not None:
            raise crash
        return result


def fly(
    setup: FlightSetup,
    observers: Sequence[Observer] = (),
    run_dir: RunDir | None = None,
    progress: Progress | None = None,
    raise_on_divergence: bool = True,
    timing: bool = False,
    keep_log: bool = True,
) -> FlightResult:
    """Fly the scenario, segment by segment: returns the metrics (and the log); writes the run directory when given.

    Each segment's reference rows and gains come from the setup's gain window (computed ahead on a worker
    thread with ``lqr.window_thread``); its log rows go to the run directory's streamed log as soon as it is
    flown, so a flight killed at any moment leaves every finished segment on disk. Memory is bounded by a
    segment's size whatever the flight's length, unless ``keep_log`` also keeps every row for
    :attr:`FlightResult.log`.

    A divergence (non-finite state, MuJoCo instability warning, or a tracking error beyond
    ``run.diverge_distance``) ends the flight with status ``diverged``: the partial log and metrics are
    written first, then :class:`DivergenceError` is raised (unless ``raise_on_divergence`` is False); a rotor
    loss that ends the flight (``rotor_lost``) or whose relaxed hover strikes the ground faster than a landing
    (``rotor_lost_crashed``) raises :class:`RotorLost` so. A typed error during the flight (a reference found
    infeasible ahead of the vehicle) ends it with status ``error`` and is raised after the same write-up;
    Ctrl-C (``interrupted``) and SIGTERM/SIGHUP (``terminated``) are written up and re-raised; any other
    exception leaves status ``crashed`` and propagates. ``timing`` adds ``step_us``, the wall time of every
    control step, to the log (the benchmark).
    """
    return Flight(setup, observers, run_dir, progress, timing, keep_log, raise_on_divergence).run()
