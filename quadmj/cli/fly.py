"""``quadmj fly``: fly a scenario with the LQG in MuJoCo and write a run directory.

``quadmj fly convex`` (a plan flown end to end) shares this parser and is run by :mod:`quadmj.cli.convex`.
Both take ``--fault SPEC``, once: the sweep's fault language (:mod:`quadmj.faultspec`, ``&`` joins faults),
applied on top of ``--set``, recorded in ``meta.json`` (``fault``) and named in the summary.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from quadmj.cli.flight import after_flight, check_viewer, fly_scenario, picked_flight, start_viewer, summary_table
from quadmj.cli.options import (
    Progress,
    add_fault_option,
    add_flight_options,
    fault_meta,
    flight_fault,
    scenario_from_args,
)
from quadmj.config import ReferenceKind, scenario_names, to_dict
from quadmj.errors import ConfigError
from quadmj.runlog import check_out_dir

__all__ = ["register", "run", "CONVEX_OPTIONS"]

CONVEX_OPTIONS = ("start", "goal", "tf", "objective", "obstacle", "hold")  # accepted by `fly convex` only


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``fly`` subcommand."""
    p = sub.add_parser("fly", help="fly a scenario with the LQG (EKF + TVLQR) in MuJoCo")
    p.add_argument("scenario", help=f"shipped scenario ({', '.join(scenario_names())}), convex, or a TOML path")
    add_flight_options(p)
    add_fault_option(p)
    p.add_argument("--out", default=None, help="run directory (default: runs/<time>_<scenario>)")
    from quadmj.viz.options import add_viewer_options  # the parser is built by the CLI, which ships viz

    add_viewer_options(p, live=True)
    p.add_argument("--no-rrd", action="store_true", help="skip the headless Rerun recording")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--show-config", action="store_true", help="print the resolved config as TOML-like lines and exit")
    # Convex guidance options (quadmj fly convex); see quadmj plan --help.
    p.add_argument("--start", default=None, help="convex: start position X,Y,Z [m]")
    p.add_argument("--goal", default=None, help="convex: goal position X,Y,Z [m]")
    p.add_argument("--tf", type=float, default=None, help="convex: final time [s]")
    p.add_argument("--objective", default=None, help="convex: energy | fuel | seed-fuel")
    p.add_argument("--hold", type=float, default=None, metavar="S",
                   help="convex: hover at the goal S seconds after t_f (default 1.5; longer to drag the goal in the "
                   "viewer with --replan)")  # fmt: skip
    p.add_argument("--obstacle", action="append", default=[],
                   help="convex: sphere:X,Y,Z,R, sphere:X,Y,Z,R@T:VX,VY,VZ (moving from T s) or cylinder:X,Y,R; "
                   "with --replan, re-plans avoid it by SCvx where it is seen then")  # fmt: skip
    p.add_argument(
        "--replan",
        type=float,
        default=None,
        metavar="HZ",
        help="re-plan in flight from the estimate HZ times a second (guidance.replan_hz): fly convex, or a scenario "
        "of a plan (reference.kind = plan; 0 flies its plan as planned)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Fly; print the summary and the run directory."""
    if args.scenario == "convex":
        from quadmj.cli.convex import fly_convex  # here: a scenario flight never imports the guidance (cvxpy)

        return fly_convex(args)
    vopts = check_viewer(args)  # before any work: a bad host or port is one line, never a hang
    given = [f"--{n}" for n in CONVEX_OPTIONS if getattr(args, n) not in (None, [])]
    if given:
        raise ConfigError(f"{', '.join(given)}: option(s) of `quadmj fly convex`, not of a scenario flight "
                          f"({args.scenario}); a scenario's reference is set in its [reference] section")  # fmt: skip
    fault = flight_fault(args)  # the sweep's language; its overrides go on top of --set
    extra = list(fault.overrides) if fault else []
    if args.replan is not None:
        if not (math.isfinite(args.replan) and args.replan >= 0):
            raise ConfigError(f"--replan must be a rate >= 0 Hz (0: no re-planning), got {args.replan:g}")
        extra.append(f"guidance.replan_hz={args.replan!r}")
    cfg = scenario_from_args(args.scenario, args, extra)
    if args.replan and cfg.reference.kind != ReferenceKind.PLAN:
        raise ConfigError(f"--replan re-plans a convex plan: {args.scenario} flies a {cfg.reference.kind.value} "
                          "reference (quadmj fly convex, or a scenario with reference.kind = \"plan\")")  # fmt: skip
    if fault is not None:
        fault.check_within(cfg.run.duration)
    check_out_dir(args.out)
    if args.show_config:
        for sec, vals in to_dict(cfg).items():
            if isinstance(vals, dict):
                print(f"[{sec}]")
                for k, v in vals.items():
                    print(f"{k} = {v!r}")
            else:
                print(f"{sec} = {vals!r}")
        return 0
    if cfg.reference.kind == ReferenceKind.MINSNAP:
        raise ConfigError("minimum-snap references are flown with `quadmj fly convex --objective minsnap`")
    progress = Progress(args.quiet)
    ob = start_viewer(vopts)
    if ob is not None and vopts.linger:
        ob.flies_picks = True  # a scenario picked in the page is flown there (after_flight)
    try:
        meta = fault_meta(args.fault[0], fault) if fault else None
        result = fly_scenario(cfg, args.out, [ob] if ob else [], progress, rrd=not args.no_rrd, meta=meta)
    except BaseException:
        if ob is not None:
            ob.close()
        raise
    print(f"{cfg.name}: {cfg.reference.kind.value} on {Path(result.meta.get('model', '')).name}, "
          f"{cfg.run.duration:g} s at {1 / cfg.run.control_dt:g} Hz, sensors {cfg.sensors.suite.value}")  # fmt: skip
    print(summary_table(result, fault))
    print(f"run directory: {result.run_dir.path}")
    after_flight(vopts, ob, result.run_dir.path, picked_flight(args, rrd=not args.no_rrd))
    return 0
