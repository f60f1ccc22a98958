"""``quadmj fly``: fly a scenario with the LQG in MuJoCo and write a run directory.

``quadmj fly convex`` (a plan flown end to end) shares this parser and is run by :mod:`quadmj.cli.convex`.
Both take ``--fault SPEC``, once: the sweep's fault language (:mod:`quadmj.faultspec`, ``&`` joins faults),
applied on top of ``--set``, recorded in ``meta.json`` (``fault``) and named in the summary.
"""

from __future__ import annotations

import argparse

from quadmj import api
from quadmj.cli.flight import REQUEST_KEYS, check_viewer, printer, request_options
from quadmj.cli.options import add_fault_option, add_flight_options
from quadmj.config import scenario_names, to_dict
from quadmj.errors import ConfigError
from quadmj.flight.setup import FlightRequest, resolve
from quadmj.runlog import check_out_dir

__all__ = ["register", "run", "CONVEX_OPTIONS"]

CONVEX_OPTIONS = ("start", "goal", "tf", "objective", "obstacle", "hold")  # accepted by `fly convex` only


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``fly`` subcommand."""
    p = sub.add_parser("fly", help="fly a scenario with the LQG (EKF + TVLQR) in MuJoCo")
    p.add_argument("scenario", help=f"shipped scenario ({', '.join(scenario_names())}), convex, a TOML path, or a "
                   "saved plan (PLAN.json, from quadmj plan --out)")  # fmt: skip
    add_flight_options(p)
    add_fault_option(p)
    p.add_argument("--out", default=None, help="run directory (default: runs/<time>_<scenario>)")
    from quadmj.viz.options import add_viewer_options  # the parser is built by the CLI, which ships viz

    add_viewer_options(p, live=True)
    p.add_argument("--no-rrd", action="store_true", help="skip the headless Rerun recording")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar nor notices (a first flight after an install compiles silently, 2-3 min)")
    p.add_argument("--show-config", action="store_true", help="print the resolved config as TOML-like lines and exit")
    p.add_argument("--controller", default=None, metavar="c:DIR",
                   help="fly the compiled C step of `quadmj export c --out DIR` (software in the loop)")  # fmt: skip
    # Convex guidance options (quadmj fly convex); see quadmj plan --help.
    p.add_argument("--start", default=None, help="convex: start position X,Y,Z [m]")
    p.add_argument("--goal", default=None, help="convex: goal position X,Y,Z [m]")
    p.add_argument("--tf", type=float, default=None, help="convex: final time [s]")
    p.add_argument("--objective", default=None, help="convex: energy | fuel | seed-fuel | minsnap (closed form)")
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
    """Fly (:func:`quadmj.fly`); print the summary and the run directory; the viewer serves on unless told not to."""
    if args.scenario == "convex":
        from quadmj.cli.convex import fly_convex  # here: a scenario flight never imports the guidance (cvxpy)

        return fly_convex(args)
    check_viewer(args)  # before any work: a bad host or port is one line, never a hang
    plan_file = args.scenario.lower().endswith(".json")  # a saved plan, flown as fly convex flies it (--hold applies)
    given = [f"--{n}" for n in CONVEX_OPTIONS if getattr(args, n) not in (None, []) and not (plan_file and n == "hold")]
    if given:
        what = "a saved plan's flight (its path and keep-outs are the plan's)" if plan_file else "a scenario flight"
        raise ConfigError(f"{', '.join(given)}: option(s) of `quadmj fly convex`, not of {what} "
                          f"({args.scenario}); a scenario's reference is set in its [reference] section")  # fmt: skip
    opts = request_options(args)
    if args.show_config and plan_file:
        raise ConfigError("--show-config prints a scenario's config; a saved plan's flight builds its own config")
    if args.show_config:
        check_out_dir(args.out)
        res = resolve(FlightRequest(scenario=args.scenario, replan=args.replan,
                                    **{k: opts[k] for k in REQUEST_KEYS}))  # fmt: skip
        for sec, vals in to_dict(res.cfg).items():
            if isinstance(vals, dict):
                print(f"[{sec}]")
                for k, v in vals.items():
                    print(f"{k} = {v!r}")
            else:
                print(f"{sec} = {vals!r}")
        return 0
    if args.controller is not None:  # software in the loop: the generated C step flies (quadmj.export.sil)
        from quadmj.cli.export import fly_controller

        return fly_controller(args, opts)
    api.fly(args.scenario, replan=args.replan, hold=args.hold if plan_file else None, out=args.out, on_flown=printer(),
            **opts)  # fmt: skip
    return 0
