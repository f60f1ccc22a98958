r"""``quadmj sweep``: Monte Carlo flights over seeds and faults, in parallel on Dask.

Examples::

    quadmj sweep helix-a --seeds 0..99                               # baseline, local cluster, all cores
    quadmj sweep helix-b --seeds 0..49 --duration 10 \\
        --fault none --fault rotor:0@5x0.8 --fault gust@5+1:3,0,0    # a fault campaign
    quadmj sweep hover --seeds 0..999 --scheduler tcp://10.0.0.5:8786 # an existing Dask cluster

Every configuration is validated (and the reference checked against the airframe's limits) before a
cluster starts; a bad option is one line on stderr and exit code 2. Flights that diverge or fail are rows
of the results with their status and error; the sweep itself still succeeds. A worker process that dies
costs a re-run of its flights (``worker_deaths`` in their rows). Ctrl-C keeps the flights done (every output
written from them, status ``interrupted``, exit 130), and so do SIGTERM and SIGHUP (status ``terminated``, exit
143 or 129; the cluster closed, nothing leaked); a sweep killed outright keeps the rows in ``rows/``.
"""

from __future__ import annotations

import argparse
import signal

from quadmj import signals
from quadmj.campaign import FAULT_SYNTAX, format_campaign, parse_seeds
from quadmj.campaign.sweep import MAX_POINTS, run_campaign
from quadmj.cli.options import add_flight_options, scenario_from_args
from quadmj.config import scenario_names
from quadmj.errors import ConfigError

__all__ = ["register", "run", "MAX_POINTS"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``sweep`` subcommand."""
    p = sub.add_parser(
        "sweep",
        help="Monte Carlo flights over seeds and faults on Dask (results table, consistency and survival plots)",
        description="Fly a scenario for many seeds and faults in parallel on Dask distributed.",
    )
    p.add_argument("scenario", help=f"shipped scenario ({', '.join(scenario_names())}) or a TOML path")
    p.add_argument("--seeds", default="0..9", help="seeds: A..B (inclusive), A,B,C or a mix (default 0..9)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="campaign arm, repeatable (default none; 'campaign': the standard set): "
                        f"{FAULT_SYNTAX}")  # fmt: skip
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler address (default: a local cluster on 127.0.0.1); 'inline': no Dask, "
                        "one flight after the other in this process")  # fmt: skip
    p.add_argument("--workers", type=int, default=None, help="local cluster processes (default: the usable cores)")
    p.add_argument("--out", default=None, help="sweep directory (default runs/<time>_sweep_<scenario>)")
    p.add_argument("--points", type=int, default=1000, help="samples per flight of the NEES/NIS series (default 1000)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_flight_options(p, refused=("seed",))
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate, start the cluster, fly, write the sweep directory and print the campaign table.

    The campaign itself is :func:`quadmj.campaign.sweep.run_campaign`, the same one :func:`quadmj.sweep` runs.
    """
    if args.seed is not None:
        raise ConfigError("quadmj sweep takes --seeds A..B, not --seed")
    seeds = parse_seeds(args.seeds)
    # The flight options resolve to one base config; each arm's overrides and each seed go on top.
    base = scenario_from_args(args.scenario, args)
    options = {k: v for k, v in vars(args).items() if k != "func"}
    result, rd = run_campaign(base, seeds, list(args.fault), points=args.points, scheduler=args.scheduler,
                              workers=args.workers, out=args.out, quiet=args.quiet, options=options)  # fmt: skip
    print(f"{base.name}: {len(result.summaries)}/{len(result.tasks)} flights in {result.wall_s:.1f} s on "
          f"{result.cluster['workers']} worker(s) ({result.cluster['scheduler']})")  # fmt: skip
    print(format_campaign(_campaign(rd)))
    print(f"sweep directory: {rd.path}")
    if result.interrupted:  # the signal that stopped the flights ends the command: exit 130, 143 or 129
        raise signals.exception_for(signals.received() or signal.SIGINT)
    return 0


def _campaign(rd) -> list[dict]:
    import json

    return json.loads((rd.path / "campaign.json").read_text())["rows"]
