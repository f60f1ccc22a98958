"""``quadmj fly``: fly a scenario with the LQG in MuJoCo and write a run directory."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from quadmj.config import ReferenceKind, ScenarioConfig, SensorSuite, load_scenario, scenario_names
from quadmj.errors import ConfigError, QuadmjError
from quadmj.kernels import cache_ready
from quadmj.plant import Plant
from quadmj.runlog import RunDir, default_runs_dir
from quadmj.sim import FlightResult, fly, prepare

__all__ = ["register", "run", "add_flight_options", "scenario_from_args", "Progress", "fly_scenario"]


class Progress:
    """A one-line progress bar on stderr, shown only when a phase takes more than a moment."""

    def __init__(self, quiet: bool = False, stream=None) -> None:
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter()
        self.phase = None
        self.shown = False

    def __call__(self, phase: str, k: int, n: int) -> None:
        """Report ``k`` of ``n`` done in ``phase``."""
        if self.quiet:
            return
        if phase != self.phase:
            self.phase, self.t0 = phase, time.perf_counter()
        if time.perf_counter() - self.t0 < 0.5:
            return
        frac = k / max(n, 1)
        bar = "#" * int(30 * frac)
        self.stream.write(f"\r{phase:<7} [{bar:<30}] {100 * frac:5.1f}%")
        self.stream.flush()
        self.shown = True

    def done(self) -> None:
        """Clear the line."""
        if self.shown and not self.quiet:
            self.stream.write("\r" + " " * 50 + "\r")
            self.stream.flush()
            self.shown = False


def add_flight_options(p: argparse.ArgumentParser) -> None:
    """Options shared by ``fly``, ``sweep`` and ``compare``."""
    p.add_argument("--model", default=None, help="MJCF path or shipped airframe (os4, x250); default from the scenario")
    p.add_argument("--seed", type=int, default=None, help="root seed of every random stream")
    p.add_argument("--duration", type=float, default=None, help="flight length [s]")
    p.add_argument("--sensors", choices=[s.value for s in SensorSuite], default=None, help="measurement suite")
    p.add_argument("--paper", action="store_true", help="the seed's setting: no drag, full-state measurement")
    p.add_argument("--config", default=None, help="a TOML file of overrides (same sections as the scenarios)")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override one entry, e.g. lqr.pos_max=0.01"
    )


def scenario_from_args(name: str | None, args: argparse.Namespace) -> ScenarioConfig:
    """Scenario config from a name and the shared flight options (CLI flags override --set)."""
    over = list(args.set)
    if args.paper:
        over += ["run.aero=false", "sensors.suite=full"]
    if args.model is not None:
        over.append(f"run.model={_toml_str(args.model)}")
    if args.seed is not None:
        over.append(f"run.seed={args.seed}")
    if args.duration is not None:
        over.append(f"run.duration={args.duration}")
    if args.sensors is not None:
        over.append(f"sensors.suite={_toml_str(args.sensors)}")
    return load_scenario(name, args.config, over)


def _toml_str(s: str) -> str:
    return '"' + str(s).replace("\\", "\\\\").replace('"', '\\"') + '"'


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``fly`` subcommand."""
    p = sub.add_parser("fly", help="fly a scenario with the LQG (EKF + TVLQR) in MuJoCo")
    p.add_argument("scenario", help=f"shipped scenario ({', '.join(scenario_names())}), convex, or a TOML path")
    add_flight_options(p)
    p.add_argument("--out", default=None, help="run directory (default: runs/<time>_<scenario>)")
    p.add_argument("--viewer", choices=["none", "viser", "rerun"], default="none", help="live viewer")
    p.add_argument("--port", type=int, default=8080, help="viewer port (0: any free port)")
    p.add_argument("--host", default="127.0.0.1", help="viewer bind address (default 127.0.0.1)")
    p.add_argument("--speed", type=float, default=1.0, help="live playback speed (x real time)")
    p.add_argument("--no-rrd", action="store_true", help="skip the headless Rerun recording")
    p.add_argument(
        "--no-linger", action="store_true", help="viser: exit after the flight (default: replay it)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--show-config", action="store_true", help="print the resolved config as TOML-like lines and exit")
    # Convex guidance options (quadmj fly convex); see quadmj plan --help.
    p.add_argument("--start", default=None, help="convex: start position X,Y,Z [m]")
    p.add_argument("--goal", default=None, help="convex: goal position X,Y,Z [m]")
    p.add_argument("--tf", type=float, default=None, help="convex: final time [s]")
    p.add_argument("--objective", default=None, help="convex: energy | fuel | seed-fuel")
    p.add_argument("--obstacle", action="append", default=[], help="convex: sphere:X,Y,Z,R or cylinder:X,Y,R")
    p.set_defaults(func=run)


def _observers(args: argparse.Namespace) -> list:
    if args.viewer == "viser":
        from viz.viser_app import ViserObserver

        ob = ViserObserver(port=args.port, host=args.host, realtime=True, speed=args.speed)
        print(f"viewer: {ob.url}  (open it in a browser; Ctrl-C stops the flight)", flush=True)
        return [ob]
    if args.viewer == "rerun":
        from viz.rerun_rec import RerunLiveObserver

        ob = RerunLiveObserver(host=args.host)
        print(f"viewer: {ob.url}", flush=True)
        return [ob]
    return []


def fly_scenario(
    cfg: ScenarioConfig, out: str | None = None, observers=(), progress: Progress | None = None, plan=None,
    rrd: bool = True,
) -> FlightResult:  # fmt: skip
    """Prepare and fly ``cfg``, writing a run directory (and ``flight.rrd`` when the viewers are installed)."""
    plant = Plant.from_path(cfg.run.model, aero=cfg.run.aero)
    if progress is not None and not progress.quiet and not cache_ready():
        print("quadmj: compiling the flight loop (first run after an install or an update: about a minute)",
              file=sys.stderr, flush=True)  # fmt: skip
    setup = prepare(plant, cfg, plan=plan, progress=progress)
    run_dir = RunDir.at(Path(out)) if out else RunDir.create(default_runs_dir(), f"{cfg.name}_s{cfg.run.seed}")
    try:
        result = fly(setup, observers=observers, run_dir=run_dir, progress=progress)
    finally:
        if progress is not None:
            progress.done()
        if rrd:
            _write_rrd(run_dir)
    return result


def _write_rrd(run_dir: RunDir) -> None:
    """Headless Rerun recording of every run (viz is optional for the core)."""
    try:
        from viz.rerun_rec import write_rrd
    except ImportError:
        return
    try:
        write_rrd(run_dir.path)
    except QuadmjError as exc:
        print(f"quadmj: warning: no flight.rrd: {exc}", file=sys.stderr)


def summary_table(result: FlightResult) -> str:
    """A short human summary of a flight's metrics."""
    m = result.metrics

    def mm(key: str) -> str:
        v = m.get(key)
        return "-" if v is None else f"{1000 * v:.2f} mm"

    def num(key: str, fmt: str = ".3g") -> str:
        v = m.get(key)
        return "-" if v is None else format(v, fmt)

    rows = [
        ("status", m.get("status", "?")),
        ("position RMSE (after settle)", mm("pos_rmse_m")),
        ("max position error", mm("pos_max_err_m")),
        ("mean z error", mm("z_mean_err_m")),
        ("EKF position RMSE", mm("est_pos_rmse_m")),
        (f"NEES mean (dof {m.get('nees_dof', '?')})", num("nees_mean")),
        ("NEES in 95% band", num("nees_band_frac", ".2f")),
        ("NIS rejections", num("nis_rejected", "d")),
        ("rotor energy", num("energy_J", ".1f") + " J"),
        ("real-time factor", num("rtf", ".1f")),
    ]
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"  {a:<{w}}  {b}" for a, b in rows)


def run(args: argparse.Namespace) -> int:
    """Fly; print the summary and the run directory."""
    if args.scenario == "convex":
        from quadmj.commands_convex import fly_convex

        return fly_convex(args)
    cfg = scenario_from_args(args.scenario, args)
    if args.show_config:
        from quadmj.config import to_dict

        for sec, vals in to_dict(cfg).items():
            if isinstance(vals, dict):
                print(f"[{sec}]")
                for k, v in vals.items():
                    print(f"{k} = {v!r}")
            else:
                print(f"{sec} = {vals!r}")
        return 0
    if cfg.reference.kind in (ReferenceKind.PLAN, ReferenceKind.MINSNAP):
        raise ConfigError("plan references are flown with `quadmj fly convex` (or `quadmj compare`)")
    progress = Progress(args.quiet)
    observers = _observers(args)
    result = fly_scenario(cfg, args.out, observers, progress, rrd=not args.no_rrd)
    print(f"{cfg.name}: {cfg.reference.kind.value} on {Path(result.meta.get('model', '')).name}, "
          f"{cfg.run.duration:g} s at {1 / cfg.run.control_dt:g} Hz, sensors {cfg.sensors.suite.value}")  # fmt: skip
    print(summary_table(result))
    print(f"run directory: {result.run_dir.path}")
    if args.viewer == "viser" and not args.no_linger:
        from viz.viser_app import replay

        ob = observers[0]
        port = ob.port
        ob.close()
        print(f"flight done; replaying it at http://{args.host}:{port} (Ctrl-C to quit)", flush=True)
        try:
            replay(result.run_dir.path, port=port, host=args.host)
        except KeyboardInterrupt:
            pass
    return 0
