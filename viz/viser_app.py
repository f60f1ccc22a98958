"""Live browser viewer and replay on viser: the airframe, its reference, trail, estimate and thrust.

Entry points (names and signatures are a contract with ``quadmj fly`` and ``quadmj view``)
------------------------------------------------------------------------------------------
``ViserObserver(port=8080, host="127.0.0.1", realtime=True, speed=1.0)``
    An :class:`quadmj.telemetry.Observer`. The server starts in the constructor, so :attr:`url` can be
    printed before the flight; :meth:`start` draws the scene from ``info`` (meta.json's content plus
    ``model`` (MJCF path or :class:`mujoco.MjModel`), ``reference_path`` ((M, 3) list, world [m]) and
    ``plan`` (plan.json's dict) when present); :meth:`update` takes one
    :class:`quadmj.telemetry.Frame` per control step; :meth:`finish` shows the final status;
    :meth:`close` stops the server. ``port=0`` picks a free port.
``replay(run_dir, port=8080, host="127.0.0.1", ...)``
    Serve a finished run: feed its logged frames to a ``ViserObserver``, looping, with restart and a
    picker of the other runs in the same ``runs/`` folder. Blocks until ``timeout`` or Ctrl-C. It shows
    ``run_dir`` and switches only when the user picks another run; a sibling that cannot be read is
    listed as unreadable and picking it leaves the current run playing. ``observer=`` continues in a
    live flight's viewer (same server, same page) instead of starting a new one.

Host, port and speed are checked by :mod:`quadmj.viz.options` (one :class:`quadmj.errors.ConfigError` line,
never a hang): the server must listen within :data:`quadmj.viz.options.START_TIMEOUT_S`.

Cost and pacing
---------------
``update`` does O(1) work per step: it keeps the frame, decimates the trail, and redraws only when
``1/draw_hz`` of wall time has passed (readouts at ``gui_hz``) and a browser is connected (a page that
connects later gets the latest state at once). The trail is drawn in chunks of at most
:data:`TRAIL_CHUNK` points; a full chunk is frozen and never re-sent, so a long flight costs the
same per redraw as a short one. With ``realtime=True`` it sleeps so that simulated time advances at
``speed`` × wall time; with ``realtime=False`` it never sleeps (benchmarks, fast flights). While the
user has paused, ``update`` blocks — the viewer paces the flight, it never drives the physics.

A replayed run is read with at most :data:`REPLAY_MAX_ROWS` steps (a longer log is read chunk by chunk,
every k-th step kept): a one-hour flight at 500 Hz (1.8 M steps, ~2 GB of log) replays from ~0.2 GB, at
about 55 frames per simulated second, more than the page draws.

Frames: world z up; quaternions (w, x, y, z) as in MuJoCo and viser, so none is converted here.
"""

from __future__ import annotations

import contextlib
import io
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from quadmj.errors import ConfigError, RunLogError
from quadmj.telemetry import Frame
from quadmj.viz.options import SPEED_MIN, START_TIMEOUT_S, Endpoint, check_port, check_speed, resolve
from quadmj.viz.pacing import Pacer
from quadmj.viz.viser_gui import ViewerControls
from quadmj.viz.viser_scene import (
    COLOR_GOAL,
    COLOR_KEEPOUT,
    COLOR_PLAN,
    COLOR_PLAN_THRUST,
    COLOR_REFERENCE,
    COLOR_TRAIL,
    TRAIL_CHUNK,
    SceneLayers,
    sample_path,
)

__all__ = ["ViserObserver", "replay", "TRAIL_CHUNK", "sample_path", "COLOR_REFERENCE", "COLOR_TRAIL", "COLOR_PLAN",
           "COLOR_PLAN_THRUST", "COLOR_GOAL"]  # fmt: skip

_TRAIL_DT = 0.01  # flight time between trail samples [s]
REPLAY_MAX_ROWS = 200_000  # steps a replay reads of a longer log (strided; memory ~1 kB per step)


def _start_server(ep: Endpoint, timeout: float) -> Any:
    """A :class:`viser.ViserServer` listening on ``ep``, or ConfigError within ``timeout`` seconds.

    viser binds in a thread of its own and its constructor waits for that thread without a time limit;
    a bind that fails there (other than "in use", where it tries the next port) would leave the
    constructor waiting forever, so it is built in a helper thread and abandoned after ``timeout``.
    """
    import viser

    box: dict[str, Any] = {}

    def build() -> None:
        try:
            box["server"] = viser.ViserServer(host=ep.address, port=ep.port, verbose=False)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
            box["error"] = exc

    # viser prints a banner of its own; the CLI prints the URL (and only that).
    with contextlib.redirect_stdout(io.StringIO()):
        th = threading.Thread(target=build, name="quadmj-viser-start", daemon=True)
        th.start()
        th.join(timeout)
    if th.is_alive():
        raise ConfigError(f"the viewer did not start on {ep.address}:{ep.port} within {timeout:g} s")
    exc = box.get("error")
    if isinstance(exc, OSError):
        raise ConfigError(f"cannot start the viewer on {ep.address}:{ep.port}: {exc.strerror or exc}") from None
    if exc is not None:
        raise exc
    return box["server"]


class ViserObserver(ViewerControls, SceneLayers):
    """Live 3-D viewer of a flight in the browser (an :class:`quadmj.telemetry.Observer`).

    Parameters
    ----------
    port : int
        HTTP/websocket port; 0 picks a free one (see :attr:`url`); a port in use is skipped for the
        next free one (viser's behaviour).
    host : str or quadmj.viz.options.Endpoint
        Bind address; loopback by default so the viewer is not reachable from the network. Checked
        and resolved by :func:`quadmj.viz.options.resolve` (an empty host is refused).
    realtime : bool
        Pace ``update`` so that simulated time runs at ``speed`` × wall-clock time.
    speed : float
        Initial playback speed in [``SPEED_MIN``, ``SPEED_MAX``] (also a slider in the UI).
    draw_hz : float or None
        Maximum scene refresh rate [Hz, wall clock]; default 30 when paced, 15 unpaced (a fast flight
        then loses less time to the viewer).
    gui_hz : float
        Maximum readout refresh rate [Hz, wall clock].
    scenarios : list[str] or None
        Names for the scenario picker in live mode (default: the shipped scenarios).
    mode : {"live", "replay"}
        ``replay`` enables restart and makes the picker switch runs (set by :func:`replay`).
    env_map : str or None
        A viser HDRI preset (``"warehouse"``, ``"city"``, …) for image-based lighting. Default None:
        a hemisphere light instead, because building the HDRI's lighting takes ~25 s in a software
        WebGL (a browser without a GPU, as on CI machines and many VMs) before the first frame.
    start_timeout : float
        Seconds to wait for the server to listen before refusing.

    Raises
    ------
    quadmj.errors.ConfigError
        A bad host, port, speed or mode, or the server did not start.
    """

    def __init__(
        self,
        port: int = 8080,
        host: str | Endpoint = "127.0.0.1",
        realtime: bool = True,
        speed: float = 1.0,
        *,
        draw_hz: float | None = None,
        gui_hz: float = 10.0,
        scenarios: list[str] | None = None,
        mode: str = "live",
        env_map: str | None = None,
        start_timeout: float = START_TIMEOUT_S,
    ) -> None:
        if mode not in ("live", "replay"):
            raise ConfigError(f"viewer mode must be 'live' or 'replay', got {mode!r}")
        speed = check_speed(speed, "viewer speed")
        if isinstance(host, Endpoint):  # checked already (the CLI resolves before any work)
            ep = Endpoint(host.host, host.address, check_port(port))
        else:
            ep = resolve(host, port)
        self.endpoint = ep
        self._server = _start_server(ep, start_timeout)
        # viser can tunnel a session through its public share relay; that would defeat the loopback
        # bind, so the button is hidden and a request for it is refused.
        self._server.request_share_url = _refuse_share
        self.host = ep.address
        self.realtime = bool(realtime)
        self._pacer = Pacer(speed)
        self.mode = mode
        self._env_map = env_map
        self._draw_dt = 1.0 / (draw_hz or (30.0 if realtime else 15.0))
        self._gui_dt = 1.0 / gui_hz
        self._play = threading.Event()
        self._play.set()
        self._closed = False
        self._request: Any = None  # "restart" or ("switch", name), consumed by replay()
        self._lock = threading.Lock()
        self._draw_lock = threading.Lock()
        self.requested_scenario: str | None = None
        # Set by the CLI, which flies a picked scenario in this page (quadmj.cli.flight.after_flight); a library
        # caller's viewer only records the pick.
        self.flies_picks = False
        self._run_options: dict[str, Path] = {}
        self._unreadable: dict[str, str] = {}
        self._unreadable_note = ""
        self._scenarios = scenarios
        self._frame: Frame | None = None
        self._frame_drawn: Frame | None = None
        self._status = "waiting for a flight"
        self._scene_ready = False
        self.n_updates = 0
        self.n_draws = 0
        self._next_trail_t = -np.inf
        self._last_draw = self._last_gui = -np.inf
        self._current_option = ""
        self._server.scene.set_up_direction("+z")
        self._build_gui()
        self._server.on_client_connect(self._on_connect)

    # ------------------------------------------------------------------ properties
    @property
    def url(self) -> str:
        """Address to open in a browser (loopback when the server listens on every interface)."""
        return self.endpoint.url(self.port)

    @property
    def speed(self) -> float:
        """Playback speed, × real time (the slider's value)."""
        return self._pacer.speed

    @speed.setter
    def speed(self, value: float) -> None:
        self._pacer.speed = max(float(value), SPEED_MIN)

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self._server.get_port())

    @property
    def server(self) -> Any:
        """The :class:`viser.ViserServer` (for tests and embedding)."""
        return self._server

    @property
    def paused(self) -> bool:
        """True while the user has paused playback."""
        return not self._play.is_set()

    # ------------------------------------------------------------------ Observer protocol
    def start(self, info: dict) -> None:
        """Draw the static scene of a flight: airframe, grid, axes, reference, plan; reset the readouts."""
        scene = self._server.scene
        scene.reset()
        scene.configure_environment_map(hdri=self._env_map)
        if self._env_map is None:
            scene.add_light_hemisphere("/light", sky_color=(255, 255, 255), ground_color=(120, 120, 130), intensity=1.5)
        self._scene_ready = False
        self._pacer.reset()
        self._next_trail_t = -np.inf
        self._frame = self._frame_drawn = None
        self._last_draw = self._last_gui = -np.inf
        self._status = "flying" if self.mode == "live" else "replaying"
        self._ref_static = False
        self.n_replans = 0
        self._replan_note = ""
        self._first_goal = None
        self._dragging = False
        self.goal_requests: list[np.ndarray] = []
        self._guide = None
        self.placed_zones: list = []  # keep-out spheres placed in the page (Sphere), in order
        self._btn_zone.disabled = True

        model, plan = self._draw_scene(info)
        self._show_flight(info, model, plan)
        self._scene_ready = True

    def update(self, frame: Frame) -> None:
        """Take one control step: pace, keep the trail, and redraw at most at ``draw_hz``."""
        if self._closed:
            return
        while not self._play.is_set():
            # Paused: hold the flight here (the viewer paces, it never steps the physics).
            if self._play.wait(0.05) or self._closed:
                break
            if self._request is not None:
                return
        self.n_updates += 1
        self._frame = frame
        if frame.t >= self._next_trail_t:
            # Trail points at most every _TRAIL_DT of flight time (and only when the drone moved).
            self._next_trail_t = frame.t + _TRAIL_DT
            self._trail.pending.append(frame.pos)
            if not self._ref_static:
                self._ref_trail.pending.append(frame.pos_ref)
        now = self._pacer.wait(frame.t) if self.realtime else time.perf_counter()
        if now - self._last_draw >= self._draw_dt:
            self._last_draw = now
            if self._server.get_clients():  # nobody watching: keep the state, send nothing
                self._draw(now=now)

    def replan(self, event: dict, plan: Any, t_start: float) -> None:
        """A re-plan took over at flight time ``t_start`` [s] (:mod:`quadmj.guidance.inflight`).

        Its plan (path and thrust quivers) is drawn at the next redraw, and the readout says what it did (a free
        final time, a hold).
        """
        self.n_replans += 1
        st = str(event.get("status", ""))
        if plan is not None:
            self._new_plan = (np.asarray(plan.r, dtype=float), np.asarray(plan.thrust, dtype=float))
        note = f"re-plan {self.n_replans} at {t_start:.2f} s: {st}"
        if st == "free_tf":
            note += f", deadline moved to {float(event['t_goal']):.2f} s"
        elif st == "hold":
            note += " (no plan: the last one is kept)"
        elif st == "keep":
            note += " (a keep-out in the fast re-plan's way: the plan in force is kept)"
        self._replan_note = note
        goal = event.get("goal")
        if goal is not None and self._goal_gizmo is not None and not self._dragging:
            self._goal_gizmo.position = tuple(float(g) for g in goal)
        if plan is None or not self._scene_ready:
            return
        if self._ref_static and self._first_goal is not None and goal is not None and np.linalg.norm(
            np.asarray(goal, dtype=float) - self._first_goal
        ) > 1e-9:  # the goal moved: the first plan's path is no longer the reference; it grows from the frames
            self._drop_ref_path = True
            self._ref_static = False

    def attach_guidance(self, guide: Any) -> bool:
        """A re-planned live flight gets a draggable goal (a transform gizmo at ``guide.goal``).

        On release the vehicle re-plans from its estimate to where it was dropped
        (:meth:`quadmj.guidance.inflight.InFlightGuidance.request_goal`).

        Returns True (the flight keeps re-planning to its end, so a goal dropped after the first deadline is
        flown too) in live mode; a replay has no re-planner (False).
        """
        if self.mode != "live" or self._closed:
            return False
        scene = self._server.scene
        goal = np.asarray(guide.goal, dtype=float)
        self._first_goal = goal.copy()
        size = float(max(0.25 * self._extent, 0.3))
        g = scene.add_transform_controls("/goal", scale=size, disable_rotations=True, position=tuple(goal),
                                         depth_test=False)  # fmt: skip
        scene.add_icosphere("/goal/marker", radius=0.04 * size, color=COLOR_GOAL)
        self._goal_gizmo = g
        self._dragging = False
        self._guide = guide
        self._legend.content += " · yellow ball with arrows: the goal (drag it: the vehicle re-plans to it)"
        self._btn_zone.disabled = False
        if not getattr(self, "_zone_cb", False):  # the button outlives flights: one callback

            @self._btn_zone.on_click
            def _(_event: Any) -> None:
                self.add_zone()

            self._zone_cb = True

        @g.on_drag_start
        def _(_event: Any) -> None:
            self._dragging = True

        @g.on_drag_end
        def _(_event: Any) -> None:
            self._dragging = False
            p = np.asarray(g.position, dtype=float)
            guide.request_goal(p)
            self.goal_requests.append(p.copy())
            self._replan_note = f"goal moved to ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m: re-planning"
            self._draw(force=True)

        return True

    def add_zone(self, center: Any = None, radius: float | None = None) -> None:
        """Place a keep-out sphere (the Guidance folder's button); the flight's re-plans avoid it from the next on.

        By default halfway from the vehicle to the goal, of the slider's radius [m]; it has a gizmo to move it.
        """
        from quadmj.guidance.obstacles import Sphere

        guide = self._guide
        if guide is None or self._closed:
            return
        if center is None:
            here = self._frame.pos if self._frame is not None else guide.goal
            center = 0.5 * (np.asarray(here, dtype=float) + np.asarray(guide.goal, dtype=float))
        r = float(self._sld_zone.value if radius is None else radius)
        i = len(self.placed_zones)
        self.placed_zones.append(Sphere(tuple(float(c) for c in center), r))
        scene = self._server.scene
        g = scene.add_transform_controls(f"/plan/placed/{i}", scale=max(0.5, 2 * r), disable_rotations=True,
                                         position=tuple(center), depth_test=False)  # fmt: skip
        scene.add_icosphere(f"/plan/placed/{i}/zone", radius=r, color=COLOR_KEEPOUT, opacity=0.35, subdivisions=3,
                            cast_shadow=False)  # fmt: skip

        @g.on_drag_end
        def _(_event: Any, i: int = i, g: Any = g) -> None:
            old = self.placed_zones[i]
            self.placed_zones[i] = Sphere(tuple(float(c) for c in g.position), old.radius)
            guide.request_zones(self.placed_zones)
            self._replan_note = f"keep-out {i + 1} moved: re-planning around it"
            self._draw(force=True)

        guide.request_zones(self.placed_zones)
        self._replan_note = f"keep-out {i + 1} placed (radius {r:g} m): re-planning around it"
        self._draw(force=True)  # the readout says so at once (also while paused)

    def finish(self, status: str) -> None:
        """Draw the last state and show the final status."""
        self._status = str(status)
        if self._frame is not None:
            self._trail.force(self._frame.pos)
        self._draw(force=True)

    def close(self) -> None:
        """Stop the server and release a paused :meth:`update`."""
        if self._closed:
            return
        self._closed = True
        self._play.set()
        with contextlib.redirect_stdout(io.StringIO()):
            self._server.stop()

    def wait(self, timeout: float | None = None) -> None:
        """Keep serving (e.g. after a live flight) until ``timeout`` [s], :meth:`close` or Ctrl-C."""
        t_end = None if timeout is None else time.monotonic() + timeout
        while not self._closed and (t_end is None or time.monotonic() < t_end):
            time.sleep(0.1)

    def __enter__(self) -> ViserObserver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ drawing
    def _draw(self, now: float | None = None, force: bool = False) -> None:
        # The flight's thread and viser's (a page connecting) both draw; one at a time.
        with self._draw_lock:
            self._draw_locked(now, force)


class _FlyNext(Exception):
    """Ends a replay's playback: the user picked a scenario to fly (``replay(until_fly=True)``)."""


def _refuse_share(*_args: Any, **_kwargs: Any) -> None:
    """Stands in for viser's share-URL request: no public tunnel to a viewer bound to loopback."""
    return None


def _replay_info(run: Any) -> dict:
    """The ``info`` a live flight would have given, rebuilt from a run directory."""
    info = dict(run.meta)
    info["model"] = run.model_path
    info["reference_path"] = sample_path(run.pos_ref)
    if run.plan is not None:
        info["plan"] = run.plan
    info.setdefault("scenario", run.scenario)
    return info


def replay(
    run_dir: str | os.PathLike,
    port: int = 8080,
    host: str | Endpoint = "127.0.0.1",
    *,
    speed: float = 1.0,
    loop: bool = True,
    once: bool = False,
    timeout: float | None = None,
    realtime: bool = True,
    on_ready: Callable[[ViserObserver], None] | None = None,
    hold_s: float = 3.0,
    observer: ViserObserver | None = None,
    until_fly: bool = False,
) -> ViserObserver:
    """Serve a finished run in the browser until ``timeout`` [s] or Ctrl-C.

    Parameters
    ----------
    run_dir : str or os.PathLike
        A run directory (meta.json and its log); it is what plays first, whatever else its folder holds. A
        run cut short (killed while flying) plays what it logged, with its status ``running``.
    port, host : int, str
        Where the viewer listens (loopback by default; port 0 picks a free one). Ignored with ``observer``.
    speed : float
        Initial playback speed (× real time). Ignored with ``observer`` (it keeps its slider's speed).
    loop : bool
        Start over ``hold_s`` seconds after the end; otherwise hold the last frame until restart.
    once : bool
        Play the run once and return (tests, scripted screenshots).
    timeout : float or None
        Return after this many seconds of wall time.
    realtime : bool
        Pace playback to real time × speed (False: as fast as the viewer draws).
    on_ready : callable or None
        Called with the observer once its server listens (the CLI prints its ``url``).
    hold_s : float
        Seconds the last frame stays on screen before a loop starts over.
    observer : ViserObserver or None
        A live flight's viewer to continue in (its page stays connected); it is switched to replay mode
        and closed on return like one this function starts.
    until_fly : bool
        Return, the observer still serving, when the user picks a scenario to fly (``Fly``; the caller flies
        :meth:`ViserObserver.take_flight` in it).

    Returns
    -------
    ViserObserver
        The observer, already closed.

    Raises
    ------
    quadmj.errors.RunLogError
        ``run_dir`` or one of its files is missing or corrupt (a corrupt *sibling* is only listed as
        unreadable in the picker).
    quadmj.errors.ConfigError
        Bad host, port or speed, or the server did not start.
    """
    from quadmj.runlog import load_run

    t_end = None if timeout is None else time.monotonic() + timeout  # the timeout counts the reading and the start
    run = load_run(run_dir, max_rows=REPLAY_MAX_ROWS)  # fail before starting a server
    if observer is None:
        obs = ViserObserver(port=port, host=host, realtime=realtime, speed=speed, mode="replay")
    else:
        obs = observer
        obs.realtime = bool(realtime)
        obs.set_mode("replay")
    if on_ready is not None:
        on_ready(obs)
    player = _Player(obs, run, once=once, loop=loop, hold_s=hold_s, until_fly=until_fly)
    th = threading.Thread(target=player.play, name="quadmj-replay", daemon=True)
    th.start()
    try:
        player.done.wait(None if t_end is None else max(0.0, t_end - time.monotonic()))
    finally:
        if not player.fly_asked.is_set():
            obs.close()
        th.join(5.0)
    if player.error and not isinstance(player.error[0], KeyboardInterrupt):
        raise player.error[0]
    return obs


class _Player:
    """:func:`replay`'s playback thread: plays a run, holds its end, and acts on the page's requests."""

    def __init__(self, obs: ViserObserver, run, *, once: bool, loop: bool, hold_s: float, until_fly: bool) -> None:
        self.obs, self.run = obs, run
        self.once, self.loop, self.hold_s, self.until_fly = once, loop, hold_s, until_fly
        self.done = threading.Event()  # set when the thread ends, for any reason
        self.fly_asked = threading.Event()  # the user picked a scenario to fly (with until_fly)
        self.error: list[BaseException] = []  # what ended the thread, re-raised in the caller's

    def play(self) -> None:
        """Play until the observer closes (or once, or until a flight is asked for)."""
        from quadmj.runlog import probe_runs, sibling_runs

        obs = self.obs
        try:
            while not obs._closed:
                # The folder is listed afresh each round (a run may have been added); only the user's
                # choice (a request) changes which run plays.
                siblings = sibling_runs(self.run.path)
                bad = probe_runs([p for p in siblings if p.name != self.run.path.name])
                obs.set_run_options(siblings, self.run.path, {**obs._unreadable, **bad})
                obs.start(_replay_info(self.run))
                for frame in self.run.frames():
                    obs.update(frame)
                    req = obs.take_request()
                    if obs._closed or (req is not None and self._apply(req)):
                        break
                else:
                    obs.finish(self.run.status)
                    if self.once:
                        return
                    # Hold the end: until a request (restart/switch), or hold_s when looping.
                    t_end = time.monotonic() + (self.hold_s if self.loop else np.inf)
                    while not obs._closed and time.monotonic() < t_end:
                        req = obs.take_request()
                        if req is not None and self._apply(req):
                            break
                        time.sleep(0.05)
        except _FlyNext:
            pass
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
            self.error.append(exc)
        finally:
            self.done.set()

    def _apply(self, req: Any) -> bool:
        """Act on a request; True when playback starts over (a restart, or another run)."""
        # "restart" needs nothing: the outer loop starts the run over.
        from quadmj.runlog import load_run

        if isinstance(req, tuple) and req[0] == "fly":
            if self.until_fly:
                self.fly_asked.set()
                raise _FlyNext
            return False
        if isinstance(req, tuple) and req[0] == "switch":
            try:
                self.run = load_run(req[1], max_rows=REPLAY_MAX_ROWS)
            except RunLogError as exc:
                self.obs.mark_unreadable(Path(req[1]), str(exc))  # listed as unreadable; the current run plays on
                return False
            self.obs._unreadable_note = ""
        return True
