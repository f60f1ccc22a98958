"""``quadmj plan``: convex guidance from the command line, written to a plan JSON (and a figure).

Limits come from the airframe (``--model``, default the shipped one: the limits a plan needs to be flown,
:meth:`Limits.for_flight`, as ``fly convex`` plans, so ``quadmj fly PLAN.json`` flies the plan written; the seed's
``seed-fuel`` keeps the airframe's whole thrust range) or, without MuJoCo, from ``--mass`` and ``--thrust-max``.
Negative coordinates need ``=``: ``--start=-1,0,1``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os

from quadmj.cli.options import parse_vec3
from quadmj.errors import ConfigError, GuidanceError
from quadmj.guidance.defaults import ALPHA_MIN, DEFAULT_ALPHA, DEFAULT_NODES
from quadmj.guidance.free_tf import plan_free_tf
from quadmj.guidance.limits import DEFAULT_SPEED_MAX, DEFAULT_TILT_MAX_DEG, Limits
from quadmj.guidance.obstacles import MovingSphere, parse_obstacle, planner_zone
from quadmj.guidance.plan import Plan
from quadmj.guidance.planner import OBJECTIVES, make_planner, plan_limits
from quadmj.runlog import check_out_dir, check_out_file

__all__ = ["register", "run", "MAX_NODES"]

MAX_NODES = 5000  # a 5000-interval SOCP takes about a second; 100 000 took 30 s and adds nothing at 500 Hz


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``plan`` subcommand."""
    p = sub.add_parser(
        "plan",
        help="plan a minimum-energy (or fuel) trajectory by convex optimization",
        description="Plan a trajectory with the convex guidance of the seed's section I.D and write it as JSON.",
    )
    p.add_argument("--start", required=True, help="start position X,Y,Z [m] (world, z up)")
    p.add_argument("--goal", required=True, help="goal position X,Y,Z [m]")
    p.add_argument("--v0", default="0,0,0", help="initial velocity X,Y,Z [m/s] (default rest)")
    p.add_argument("--vf", default="0,0,0", help="final velocity X,Y,Z [m/s] (default rest)")
    when = p.add_mutually_exclusive_group(required=True)
    when.add_argument("--tf", type=float, help="final time [s]")
    when.add_argument("--free-tf", action="store_true", help="optimize the final time (golden-section search)")
    p.add_argument("--objective", choices=OBJECTIVES, default="energy",
                   help="energy (∫T^1.5, default), fuel (∫|T|) or seed-fuel (the seed's Problem 4)")  # fmt: skip
    p.add_argument("--obstacle", action="append", default=[], metavar="SPEC",
                   help="keep-out zone sphere:X,Y,Z,R, cylinder:X,Y,R or a sphere moving from t = 0 "
                   "sphere:X,Y,Z,R@0:VX,VY,VZ (repeatable; SCvx)")  # fmt: skip
    p.add_argument("--nodes", type=int, default=DEFAULT_NODES, help=f"intervals N (default {DEFAULT_NODES})")
    p.add_argument("--hold", choices=("foh", "zoh"), default="foh", help="thrust hold between knots (default foh)")
    p.add_argument("--model", default=None, help="MJCF path or shipped airframe name; default the shipped airframe")
    p.add_argument("--mass", type=float, help="mass [kg], instead of --model (needs --thrust-max)")
    p.add_argument("--thrust-max", type=float, help="total thrust limit [N], with --mass")
    p.add_argument(
        "--thrust-min", type=float, default=None, help="total thrust lower limit [N], with --mass (default 0)"
    )
    p.add_argument("--tilt-max", type=float, default=DEFAULT_TILT_MAX_DEG,
                   help=f"tilt limit [deg] (default {DEFAULT_TILT_MAX_DEG:g})")  # fmt: skip
    p.add_argument("--speed-max", type=float, default=DEFAULT_SPEED_MAX,
                   help=f"speed limit [m/s] (default {DEFAULT_SPEED_MAX:g})")  # fmt: skip
    p.add_argument("--z-min", type=float, default=0.0, help="altitude floor [m] (default 0)")
    p.add_argument("--alpha", type=float, default=None,
                   help=f"seed-fuel: fuel rate α [kg/(N s)], >= {ALPHA_MIN:g} (default {DEFAULT_ALPHA:g})")  # fmt: skip
    p.add_argument("--out", required=True, help="plan JSON to write")
    p.add_argument("--plot", default=None, metavar="PNG", help="also write a figure of the path and thrust")
    p.add_argument("--codegen", default=None, metavar="DIR",
                   help="also write C sources of this problem for an embedded target (CVXPYgen + QOCO; a new or "
                   "empty DIR, with a README: build, parameters, units)")  # fmt: skip
    p.set_defaults(func=run)


def _limits(args: argparse.Namespace) -> Limits:
    """Limits from explicit numbers or from the airframe (the MJCF is the source of truth; see the module docstring)."""
    extra = {"tilt_max_deg": args.tilt_max, "speed_max": args.speed_max, "z_min": args.z_min}
    if args.mass is not None or args.thrust_max is not None:
        if args.model is not None:
            raise ConfigError("give either --model or --mass/--thrust-max, not both")
        if args.mass is None or args.thrust_max is None:
            raise ConfigError("--mass and --thrust-max go together")
        return Limits(mass=args.mass, thrust_min=args.thrust_min or 0.0, thrust_max=args.thrust_max,
                      gravity=(0.0, 0.0, -9.81), **extra)  # fmt: skip
    if args.thrust_min is not None:
        raise ConfigError("--thrust-min goes with --mass and --thrust-max; with --model the limits are the airframe's")
    # Imported here so that guidance itself never needs MuJoCo.
    from quadmj.plant import Plant, default_model_path

    plant = Plant.from_path(args.model if args.model is not None else default_model_path())
    return plan_limits(plant, args.objective, **extra)  # as fly convex plans: fly PLAN.json flies what is written


def _check_figure_format(path: str) -> None:
    """Refuse a ``--plot`` suffix matplotlib cannot write (``p.txt`` was a ValueError traceback after the solve)."""
    from matplotlib.figure import Figure

    kinds = Figure().canvas.get_supported_filetypes()
    suffix = os.path.splitext(path)[1].lstrip(".").lower()
    if suffix and suffix not in kinds:
        raise ConfigError(f"--plot {path}: .{suffix} is not a figure format; use one of {', '.join(sorted(kinds))}")


def _make_parent(path: str, option: str) -> None:
    """Create the missing folders above an output file (``--out a/b/p.json``: was 'No such file' after the solve)."""
    parent = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(parent, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{option} {path}: cannot create {parent}: {exc.strerror or exc}") from None


def _check_codegen(args: argparse.Namespace) -> None:
    """Refuse ``--codegen`` where it cannot apply, and a DIR that could not be written, before the solve."""
    if args.obstacle:
        raise ConfigError("--codegen writes the convex problem; keep-out zones are solved by SCvx, a sequence of "
                          "them: drop --obstacle")  # fmt: skip
    if args.objective not in ("energy", "fuel"):
        raise ConfigError(f"--codegen writes the energy or fuel problem, not {args.objective}")
    check_out_dir(args.codegen, "--codegen")


def _check_apart(args: argparse.Namespace) -> None:
    """Refuse a ``--codegen`` DIR that is ``--out`` or ``--plot``, or holds them (it must be new or empty)."""
    gen = os.path.realpath(args.codegen)
    for option, path in (("--out", args.out), ("--plot", args.plot)):
        if not path:
            continue
        real = os.path.realpath(path)
        if real == gen:
            raise ConfigError(f"{option} {path} and --codegen {args.codegen} name the same path: one is a file, the "
                              "other a folder; give each its own")  # fmt: skip
        if real.startswith(gen.rstrip(os.sep) + os.sep):
            raise ConfigError(f"{option} {path} lies in --codegen {args.codegen}, which must be a new or empty "
                              "folder of the C sources alone; write it beside the folder")  # fmt: skip


def _temp_beside(path: str) -> str:
    """A new hidden file name beside ``path`` with its suffix (the figure's format is read from it)."""
    import tempfile

    parent, name = os.path.split(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=os.path.splitext(name)[1], dir=parent)
    mask = os.umask(0o022)
    os.umask(mask)
    os.fchmod(fd, 0o666 & ~mask)  # the mode open() would give it (mkstemp's is 0o600)
    os.close(fd)
    return tmp


def _write_outputs(args: argparse.Namespace, plan: Plan, lim: Limits, instance: tuple) -> object | None:
    """Write the plan, the figure and the C sources, all or none: each file is made beside its name, then renamed.

    ``--codegen``'s folder is held (:func:`quadmj.runlog.claimed_folder`) while it is written, so a second
    ``plan --codegen`` into it is refused; the plan and figure are renamed into place only once every output
    is made, so a failure leaves none of them (and never a user's file overwritten by half of one).
    """
    import json

    from quadmj.runlog import atomic_write, claimed_folder

    _make_parent(args.out, "--out")  # checked creatable above; made now that there is a plan to write
    data = (json.dumps(plan.to_dict(), indent=1, allow_nan=False) + "\n").encode("utf-8")
    fig_tmp = None
    gen = None
    try:
        if args.plot:
            from quadmj.guidance.plot import plot_plan

            _make_parent(args.plot, "--plot")
            fig_tmp = _temp_beside(args.plot)
            plot_plan(plan, fig_tmp)
        if args.codegen is not None:
            from quadmj.guidance.codegen import write_codegen

            with claimed_folder(args.codegen, "--codegen", CODEGEN_MARKER, rewrite=False):
                start, goal, v0, vf = instance
                gen = write_codegen(args.codegen, lim, args.nodes, start, goal, plan.tf, v0, vf,
                                    objective=args.objective, hold=args.hold)  # fmt: skip
        try:
            atomic_write(args.out, data)
        except OSError as exc:
            raise ConfigError(f"--out {args.out}: cannot write the plan: {exc.strerror or exc}") from None
        if fig_tmp is not None:
            os.replace(fig_tmp, args.plot)
            fig_tmp = None
    finally:
        if fig_tmp is not None and os.path.exists(fig_tmp):
            os.unlink(fig_tmp)
    return gen


CODEGEN_MARKER = ".quadmj-codegen"  # the hidden lock file of a --codegen folder being written


def run(args: argparse.Namespace) -> int:
    """Plan, write ``--out`` (and ``--plot``), print one summary line; exit 0."""
    start, goal = parse_vec3("start", args.start), parse_vec3("goal", args.goal)
    v0, vf = parse_vec3("v0", args.v0), parse_vec3("vf", args.vf)
    if not 2 <= args.nodes <= MAX_NODES:
        raise ConfigError(f"--nodes must be in [2, {MAX_NODES}], got {args.nodes}")
    if args.alpha is not None and args.objective != "seed-fuel":
        raise ConfigError(f"--alpha is the fuel rate of --objective seed-fuel; it does not apply to {args.objective}")
    check_out_file(args.out)
    if args.plot:
        check_out_file(args.plot, "--plot")
        if os.path.realpath(args.plot) == os.path.realpath(args.out):
            raise ConfigError(f"--plot {args.plot} and --out {args.out} name the same file: the figure would "
                              "overwrite the plan; give the figure its own name (e.g. plan.png)")  # fmt: skip
        _check_figure_format(args.plot)
    if args.codegen is not None:
        _check_codegen(args)
        _check_apart(args)
    if args.tf is not None and not (math.isfinite(args.tf) and args.tf > 0):
        raise ConfigError(f"--tf must be a finite time > 0 s, got {args.tf}")
    zones = [parse_obstacle(s) for s in args.obstacle]
    for spec, z in zip(args.obstacle, zones, strict=True):
        if isinstance(z, MovingSphere) and z.t_move > 0:
            raise ConfigError(
                f"--obstacle {spec}: a plan predicts a sphere's motion from t = 0, and this one starts moving at "
                f"{z.t_move:g} s; fly it with quadmj fly convex ... --replan HZ (re-planned around as it moves), or "
                "give @0"
            )
    obstacles = [planner_zone(z) for z in zones]  # a sphere moving from t = 0 is planned around along its motion
    try:
        lim = _limits(args)
    except GuidanceError as exc:
        raise ConfigError(f"limits: {exc}") from exc
    planner = make_planner(args.objective, lim, obstacles, args.nodes, args.hold, args.alpha)
    if args.free_tf:
        res = plan_free_tf(planner, start, goal, v0, vf)
        plan: Plan = res.plan
        lo, hi = res.bounds
        how = f"free t_f in [{lo:.3g}, {hi:.3g}] s, {len(res.curve)} solves, {res.solve_ms:.0f} ms"
    else:
        plan = planner.solve(start, goal, args.tf, v0, vf)
        how = f"{plan.solve_ms:.1f} ms"
    if args.obstacle:  # the world's zones as given: `quadmj fly PLAN.json` measures its clearance from them
        plan = dataclasses.replace(plan, keepouts=tuple(args.obstacle))
    gen = _write_outputs(args, plan, lim, (start, goal, v0, vf))
    if gen is not None:
        print(f"codegen: C sources of the {args.nodes}-interval {args.objective} re-planning problem "
              f"({len(gen.parameters)} parameters) -> {gen.directory} (how to build: its README.md)")  # fmt: skip
    units = {"energy": "N^1.5 s", "fuel": "N s", "seed-fuel": "N s"}[args.objective]
    print(
        f"plan: {plan.objective}, t_f = {plan.tf:.3f} s ({how}), {plan.nodes + 1} knots, cost {plan.cost:.5g} {units}, "
        f"lossless gap {plan.lossless_gap:.2g} N"
        + (f", {len(obstacles)} keep-out zone(s) cleared" if obstacles else "")
        + f" -> {args.out}"
    )
    return 0
