"""Live Rerun stream of a flight to Rerun's web viewer, both of its servers bound to one address.

``RerunLiveObserver(port=0, web_port=0, host="127.0.0.1", open_browser=False, realtime=True, speed=1.0)`` is an
:class:`quadmj.telemetry.Observer` paced to real time × ``speed`` like the viser viewer; :attr:`url` is the
page to open; :meth:`~RerunLiveObserver.wait` keeps it serving after the flight;
:meth:`~RerunLiveObserver.close` flushes, disconnects, then stops the server, in that order, so a clean run
prints no error. It logs the entities of :mod:`quadmj.viz.rerun_entities`, as ``flight.rrd`` does.

Bind address
------------
In rerun-sdk 0.41 ``rr.serve_grpc`` and ``rr.serve_web_viewer`` take no bind address: the gRPC
server and the web-viewer HTTP server listen on 0.0.0.0 (every interface). ``rr.GrpcServerSink``
does take ``bind_ip`` but the web viewer still cannot be restricted from Python. The ``rerun``
executable bundled with the wheel does accept ``--bind``, which applies to both of its servers, so
the live observer runs it as a child process (``rerun --serve-web --bind 127.0.0.1``) and streams
to it as a gRPC client. When that executable is missing or fails to start, the observer refuses
with :class:`quadmj.errors.ConfigError` rather than fall back to an open bind.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import weakref
from pathlib import Path
from typing import Any

import numpy as np

from quadmj.errors import ConfigError
from quadmj.telemetry import Frame
from quadmj.viz.options import START_TIMEOUT_S, Endpoint, check_port, check_speed, free_port_from, resolve
from quadmj.viz.pacing import Pacer
from quadmj.viz.rerun_entities import (
    APP_ID,
    blueprint,
    keepouts,
    log_keepouts,
    log_replan,
    log_static,
    log_steps,
    plan_scale,
    summary_text,
)
from quadmj.viz.scene import Airframe, airframe

__all__ = ["RerunLiveObserver", "rerun_executable"]

_LIVE_TRAIL_CHUNK = 256  # points per frozen chunk of the live trail


def rerun_executable() -> Path:
    """The ``rerun`` executable bundled with rerun-sdk (the wheel's ``rerun_cli`` package).

    Raises
    ------
    quadmj.errors.ConfigError
        It is not installed.
    """
    try:
        import rerun_cli
    except ImportError:
        rerun_cli = None
    if rerun_cli is not None:
        exe = Path(rerun_cli.__file__).resolve().parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if exe.is_file():
            return exe
    raise ConfigError(
        "the live Rerun viewer needs the rerun executable bundled with rerun-sdk (rerun_cli), which is missing; "
        "without it Rerun's Python servers would listen on 0.0.0.0. Use --viewer viser, or open flight.rrd "
        "in a local Rerun viewer"
    )


def _child_setup() -> None:  # pragma: no cover - runs in the forked child
    """In the viewer's process before exec: its own process group, and ended with its parent.

    Its own group: a Ctrl-C at the terminal goes to quadmj alone, which then flushes its stream and
    stops the viewer in that order (a viewer killed by the same Ctrl-C first made the SDK print
    "gRPC connection severed" errors). Ended with its parent (Linux ``PR_SET_PDEATHSIG``): a quadmj
    killed outright does not leave the server running. (Linux ties that to the thread that started the
    process: start the observer from a thread that outlives the flight, as the CLI's main thread does.)
    """
    os.setpgid(0, 0)
    if _PRCTL is not None:
        _PRCTL(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _load_prctl() -> Any:
    # Looked up in the parent: loading a library after fork, in the child, can deadlock.
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _load_prctl()


def _stop_process(proc: subprocess.Popen, log_file: Any, recs: list) -> None:
    """Flush and disconnect the streams, then end the viewer's process (SIGTERM, then SIGKILL); close its log.

    The order matters: a stream whose server is gone first prints "gRPC connection severed" errors.
    """
    for rec in recs:
        _disconnect(rec)
    recs.clear()
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
    log_file.close()


def _disconnect(rec: Any, timeout: float = 5.0) -> None:
    """Send what ``rec`` still buffers (at most ``timeout`` s) and close its connection."""
    try:
        rec.flush(timeout_sec=timeout)
    except Exception:  # noqa: BLE001 - a stream whose viewer is gone cannot be flushed; disconnect anyway
        pass
    rec.disconnect()


def _wait_listening(host: str, port: int, proc: subprocess.Popen, timeout: float) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            return False
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


class RerunLiveObserver:
    """Stream a flight live to Rerun's web viewer, both servers bound to ``host`` only.

    Parameters
    ----------
    port : int
        gRPC port of the viewer's server; 0 picks a free one.
    web_port : int
        HTTP port of the web viewer (the page to open); 0 picks a free one, a port in use is
        skipped for the next free one (as the viser viewer does).
    host : str or quadmj.viz.options.Endpoint
        Bind address of both servers (loopback by default); checked by :func:`quadmj.viz.options.resolve`.
    open_browser : bool
        Open the viewer page in the default browser.
    realtime : bool
        Pace :meth:`update` so that simulated time runs at ``speed`` × wall time (as the viser viewer).
    speed : float
        Playback speed, × real time, in [``SPEED_MIN``, ``SPEED_MAX``].
    flush_hz : float
        How often buffered steps are sent as one column batch [Hz, wall clock].
    startup_timeout : float
        Seconds to wait for the viewer's servers to listen.

    Notes
    -----
    Each :meth:`start` opens a new recording on the same server (``quadmj compare`` streams its three
    flights as three recordings, listed in the viewer). The server buffers what it received for pages
    that connect later, so a page opened after the flight still shows all of it.

    Raises
    ------
    quadmj.errors.ConfigError
        Bad host, port or speed, the bundled ``rerun`` executable is missing, or its servers did not
        start on ``host``.
    """

    def __init__(
        self,
        port: int = 0,
        web_port: int = 0,
        host: str | Endpoint = "127.0.0.1",
        open_browser: bool = False,
        *,
        realtime: bool = True,
        speed: float = 1.0,
        flush_hz: float = 10.0,
        startup_timeout: float = START_TIMEOUT_S,
    ) -> None:
        exe = rerun_executable()
        speed = check_speed(speed, "viewer speed")
        if isinstance(host, Endpoint):
            ep = Endpoint(host.host, host.address, check_port(web_port, "web port"))
        else:
            ep = resolve(host, web_port)
        check_port(port, "gRPC port")
        self.endpoint = ep
        self.host = ep.address
        self.realtime = bool(realtime)
        self._pacer = Pacer(speed)
        self.web_port = free_port_from(ep)
        self.grpc_port = int(port) or free_port_from(Endpoint(ep.host, ep.address, 0))
        self._recs: list[Any] = []  # the streams; the finalizer disconnects them before ending the server
        self._rec: Any = None
        self._log_dir = Path(tempfile.mkdtemp(prefix="quadmj-rerun-"))
        self._log_file = open(self._log_dir / "rerun.log", "wb")  # noqa: SIM115 - closed in close()
        cmd = [str(exe), "--serve-web", "--bind", ep.address, "--port", str(self.grpc_port),
               "--web-viewer-port", str(self.web_port), "--hide-welcome-screen"]  # fmt: skip
        try:
            self._proc = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=self._log_file, stderr=subprocess.STDOUT,
                env=dict(os.environ), preexec_fn=_child_setup if os.name == "posix" else None,  # noqa: PLW1509
            )  # fmt: skip
        except OSError as exc:
            self._log_file.close()
            raise ConfigError(f"cannot start the Rerun viewer ({exe}): {exc}") from None
        # The viewer's server is a child process: end it when this object goes or the interpreter exits.
        self._finalizer = weakref.finalize(self, _stop_process, self._proc, self._log_file, self._recs)
        self._closed = False
        probe = ep.url_host.strip("[]")
        ok = _wait_listening(probe, self.grpc_port, self._proc, startup_timeout) and _wait_listening(
            probe, self.web_port, self._proc, startup_timeout
        )
        if not ok:
            self.close()
            out = (self._log_dir / "rerun.log").read_text(errors="replace").strip().splitlines()
            tail = out[-1:] or ["no output"]
            raise ConfigError(
                f"the Rerun viewer did not start on {ep.address}:{self.grpc_port}/{self.web_port} within "
                f"{startup_timeout:g} s ({tail[0][-200:]}); use --viewer viser, or open flight.rrd in a local "
                "Rerun viewer"
            )
        self.grpc_url = f"{ep.url(self.grpc_port, scheme='rerun+http')}/proxy"
        self._buf: list[Frame] = []
        self._flush_dt = 1.0 / flush_hz
        self._last_flush = time.perf_counter()
        self._af: Airframe | None = None
        self._plan_scale: float | None = None  # m/N of the first plan's quivers (re-plans keep it)
        self._zones: list = []  # the flight's keep-out zones
        self.n_flights = 0
        self.n_updates = 0
        if open_browser:
            import webbrowser

            webbrowser.open(self.url)

    @property
    def url(self) -> str:
        """The web viewer page, connected to this flight's stream."""
        return f"{self.endpoint.url(self.web_port)}/?url={urllib.parse.quote(self.grpc_url, safe='')}"

    @property
    def pid(self) -> int:
        """Process id of the viewer's server."""
        return int(self._proc.pid)

    @property
    def speed(self) -> float:
        """Playback speed, × real time."""
        return self._pacer.speed

    def start(self, info: dict) -> None:
        """Open this flight's recording and log its static scene (airframe, reference, plan)."""
        import rerun as rr

        if self._rec is not None:  # a previous flight's recording: send the rest, then the next one
            self._flush()
            self._rec.flush(timeout_sec=5.0)
        self.n_flights += 1
        name = str(info.get("scenario") or "flight")
        rec = rr.RecordingStream(APP_ID, recording_id=f"{name}-{os.getpid()}-{self.n_flights}", send_properties=False)
        rec.set_sinks(rr.GrpcSink(self.grpc_url), default_blueprint=blueprint())
        self._recs.append(rec)
        self._rec = rec
        self._buf = []
        self._trail: list[np.ndarray] = []  # points of the live trail chunk
        self._trail_chunk = 0
        self._next_trail_t = -np.inf
        self._pacer.reset()
        self._af = airframe(info.get("model", "os4"))
        ref = info.get("reference_path")
        guidance = (info.get("config") or {}).get("guidance") or {}
        plan = info.get("plan")
        self._plan_scale = None if plan is None else plan_scale(plan)
        log_static(
            rec,
            self._af,
            None if ref is None else np.asarray(ref, dtype=float).reshape(-1, 3),
            plan,
            summary_text(info, None),
            replanned=float(guidance.get("replan_hz", 0.0) or 0.0) > 0,
        )
        self._zones = keepouts(info)
        log_keepouts(rec, self._zones, None)

    def replan(self, event: dict, plan: Any, t_start: float) -> None:
        """A re-plan took over at flight time ``t_start`` [s]: log its plan (``world/plan``) and outcome then."""
        if self._closed or self._rec is None or self._plan_scale is None:
            return
        d = None if plan is None else {"r": plan.r, "thrust": plan.thrust}
        log_replan(self._rec, {**event, "t_apply": t_start}, d, self._plan_scale)

    def update(self, frame: Frame) -> None:
        """Buffer one step (paced to real time × speed); send the buffer as one column batch every ``1/flush_hz`` s."""
        if self._closed or self._rec is None:
            return
        self.n_updates += 1
        self._buf.append(frame)
        if frame.t >= self._next_trail_t:
            self._next_trail_t = frame.t + 0.02
            self._trail.append(np.asarray(frame.pos, dtype=float))
        now = self._pacer.wait(frame.t) if self.realtime else time.perf_counter()
        if now - self._last_flush >= self._flush_dt:
            self._flush(now)

    def _flush(self, now: float | None = None) -> None:
        import rerun as rr

        self._last_flush = time.perf_counter() if now is None else now
        if not self._buf or self._af is None:
            return
        b, self._buf = self._buf, []
        arr = {
            "t": np.array([f.t for f in b]),
            "pos": np.array([f.pos for f in b]),
            "quat": np.array([f.quat for f in b]),
            "pos_est": np.array([f.pos_est for f in b]),
            "P_pos": np.array([f.P_pos for f in b]),
            "pos_ref": np.array([f.pos_ref for f in b]),
            "thrust": np.array([f.thrust for f in b]),
            "energy": np.array([f.energy for f in b]),
            "nis": np.array([f.nis for f in b]),
            "nees": np.array([f.nees for f in b]),
        }
        log_steps(self._rec, self._af, arr)
        log_keepouts(self._rec, self._zones, arr["t"])
        if len(self._trail) >= 2:
            # The trail in chunks: a full chunk is logged once as static, only the live chunk is re-sent.
            strip = rr.LineStrips3D([np.array(self._trail)], colors=[30, 90, 220], radii=0.005)
            if len(self._trail) >= _LIVE_TRAIL_CHUNK:
                self._rec.log(f"world/trail/c{self._trail_chunk}", strip, static=True)
                self._trail_chunk += 1
                self._trail = self._trail[-1:]
                strip = rr.LineStrips3D([np.array(self._trail * 2)], colors=[30, 90, 220], radii=0.005)
            self._rec.set_time("sim_time", duration=float(arr["t"][-1]))
            self._rec.log("world/trail/live", strip)

    def finish(self, status: str) -> None:
        """Send what is buffered and the final status; waits until the server has it."""
        import rerun as rr

        if self._closed or self._rec is None:
            return
        self._flush()
        self._rec.log("run/status", rr.TextDocument(f"flight finished: **{status}**", media_type=rr.MediaType.MARKDOWN),
                      static=True)  # fmt: skip
        self._rec.flush(timeout_sec=10.0)

    def close(self) -> None:
        """Send what is left, disconnect, then stop the viewer's server process."""
        if getattr(self, "_closed", True):
            return
        self._closed = True
        self._finalizer()

    def wait(self, timeout: float | None = None) -> None:
        """Keep the viewer serving (e.g. after the flight) until ``timeout`` [s], :meth:`close` or Ctrl-C."""
        t_end = None if timeout is None else time.monotonic() + timeout
        while not self._closed and self._proc.poll() is None and (t_end is None or time.monotonic() < t_end):
            time.sleep(0.1)

    def __enter__(self) -> RerunLiveObserver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
