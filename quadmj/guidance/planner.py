"""The one planner factory of ``quadmj plan``, ``quadmj fly convex`` and ``quadmj compare``.

An objective names the problem solved: ``energy`` and ``fuel`` by lossless convexification
(:class:`~quadmj.guidance.ConvexPlanner`, or :class:`~quadmj.guidance.ScvxPlanner` around keep-out zones),
``seed-fuel`` the seed's Problem 4 as written (:class:`~quadmj.guidance.SeedFuelPlanner`), and ``minsnap``
the minimum-snap polynomial (:class:`~quadmj.guidance.MinSnap`, closed form, the baseline of ``compare``).
The limits are the caller's: ``plan`` takes them from ``--model`` or ``--mass``/``--thrust-max``, the flights
from what the LQG can follow (:meth:`quadmj.guidance.Limits.for_flight`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from quadmj.errors import ConfigError
from quadmj.guidance.defaults import DEFAULT_ALPHA, DEFAULT_NODES

if TYPE_CHECKING:  # the planners import cvxpy: loaded when a plan is made, not when the CLI starts
    from quadmj.config import ScenarioConfig
    from quadmj.guidance.lcvx import ConvexPlanner
    from quadmj.guidance.limits import Limits
    from quadmj.guidance.minsnap import MinSnap
    from quadmj.guidance.obstacles import Obstacle
    from quadmj.guidance.plan import Plan
    from quadmj.guidance.scvx import ScvxPlanner
    from quadmj.guidance.seed_fuel import SeedFuelPlanner
    from quadmj.plant import Plant

__all__ = ["OBJECTIVES", "FLIGHT_OBJECTIVES", "make_planner", "make_plan", "flight_plan", "plan_limits",
           "KEEPOUT_MARGIN_M", "SCVX_NODES", "scenario_plan"]  # fmt: skip

OBJECTIVES = ("energy", "fuel", "seed-fuel")  # solved by a cone program (quadmj plan --objective)
FLIGHT_OBJECTIVES = (*OBJECTIVES, "minsnap")  # what quadmj fly convex --objective flies

ZERO = (0.0, 0.0, 0.0)
KEEPOUT_MARGIN_M = 0.05  # guidance.keepout_margin's default [m]
SCVX_NODES = 40  # intervals of a plan around keep-out zones (SCvx re-solves the cone program until it converges)


def make_planner(
    objective: str, limits: Limits, obstacles: Sequence[Obstacle] = (), nodes: int = DEFAULT_NODES,
    hold: str = "foh", alpha: float | None = None,
) -> ConvexPlanner | ScvxPlanner | SeedFuelPlanner:  # fmt: skip
    """The planner of a cone-program ``objective`` (one of :data:`OBJECTIVES`), built once, solved on demand.

    Parameters
    ----------
    objective : str
        ``energy``, ``fuel`` or ``seed-fuel``.
    limits : Limits
        Mass, thrust, tilt, speed and floor the plan must respect.
    obstacles : sequence of Obstacle
        Keep-out zones (:func:`quadmj.guidance.parse_obstacle`); any turns ``energy``/``fuel`` into SCvx.
    nodes : int
        Intervals N of the discretization.
    hold : str
        ``foh`` or ``zoh``: the thrust between knots (``seed-fuel`` is first-order hold only).
    alpha : float or None
        ``seed-fuel``'s fuel rate [kg/(N s)]; None: :data:`quadmj.guidance.seed_fuel.DEFAULT_ALPHA`.

    Raises
    ------
    ConfigError
        An unknown objective, or keep-out zones or a zero-order hold with ``seed-fuel``.
    """
    from quadmj.guidance.lcvx import ConvexPlanner
    from quadmj.guidance.scvx import ScvxPlanner
    from quadmj.guidance.seed_fuel import SeedFuelPlanner

    if objective == "seed-fuel":
        if obstacles:
            raise ConfigError("--objective seed-fuel is the seed's Problem 4 as written: it has no keep-out zones")
        if hold != "foh":
            raise ConfigError("--objective seed-fuel uses the seed's first-order hold; drop --hold zoh")
        return SeedFuelPlanner(limits, nodes=nodes, alpha=DEFAULT_ALPHA if alpha is None else alpha)
    if objective not in ("energy", "fuel"):
        raise ConfigError(f"--objective {objective!r}: choose energy, fuel, seed-fuel or minsnap")
    if obstacles:
        return ScvxPlanner(limits, obstacles, nodes=nodes, objective=objective, hold=hold)
    return ConvexPlanner(limits, nodes=nodes, objective=objective, hold=hold)


def make_plan(
    objective: str, limits: Limits, start: np.ndarray, goal: np.ndarray, tf: float,
    obstacles: Sequence[Obstacle] = (), nodes: int = DEFAULT_NODES, hold: str = "foh", alpha: float | None = None,
    v0: Sequence[float] = ZERO, vf: Sequence[float] = ZERO,
) -> Plan | MinSnap:  # fmt: skip
    """A plan from ``start``/``v0`` to ``goal``/``vf`` [m, m/s, world] in ``tf`` seconds for ``objective``.

    ``minsnap`` (one of :data:`FLIGHT_OBJECTIVES`) is the closed-form polynomial, which needs no limits,
    nodes or solver; every other objective is solved by :func:`make_planner`'s planner (same parameters).

    Returns
    -------
    Plan or MinSnap
        Either samples exactly at any time (``sample(t)``).

    Raises
    ------
    ConfigError
        As :func:`make_planner`.
    quadmj.errors.GuidanceError
        The problem is infeasible or the solver fails (the message gives the cause).
    """
    if objective == "minsnap":
        from quadmj.guidance.minsnap import MinSnap

        return MinSnap([start, goal], tf, v0=v0, vf=vf)
    return make_planner(objective, limits, obstacles, nodes, hold, alpha).solve(start, goal, tf, v0, vf)


def plan_limits(plant: Plant, objective: str, **extra):
    """The limits an ``objective`` is planned with on ``plant``.

    Those a flown plan needs (:meth:`Limits.for_flight`), except for ``seed-fuel``, the seed's Problem 4 with the
    airframe's own (:meth:`Limits.from_plant`). ``extra``: the limits that are not the airframe's
    (``tilt_max_deg``, ``speed_max``, ``z_min``). ``quadmj plan`` and :func:`flight_plan` (``fly convex``) plan
    with these, so that ``quadmj fly PLAN.json`` flies what was planned.
    """
    from quadmj.guidance.limits import Limits

    return Limits.from_plant(plant, **extra) if objective == "seed-fuel" else Limits.for_flight(plant, **extra)


def flight_plan(plant: Plant, start, goal, tf: float, objective: str = "energy", obstacles=(),
                margin: float = KEEPOUT_MARGIN_M):  # fmt: skip
    """The plan the LQG will fly on ``plant``: :func:`quadmj.guidance.planner.make_plan` with flyable limits.

    The limits are :meth:`Limits.for_flight` (checked for every objective: the airframe must have the
    headroom to follow a plan), except for ``seed-fuel``, the seed's Problem 4 with its own limits
    (:meth:`Limits.from_plant`). ``obstacles`` are ``sphere:``/``cylinder:`` specs, solved by SCvx on
    :data:`SCVX_NODES` intervals, each widened by ``margin`` [m] (``guidance.keepout_margin``: room for the
    tracking error); ``minsnap``, the closed-form baseline, has no keep-out zones and refuses them. The
    plan keeps the zones as given in :attr:`~quadmj.guidance.plan.Plan.keepouts`.
    """
    from quadmj.guidance.limits import Limits
    from quadmj.guidance.obstacles import parse_obstacle, planner_zone

    flyable = Limits.for_flight(plant)
    if objective == "minsnap":
        if obstacles:
            raise ConfigError(
                "--objective minsnap is the closed-form minimum-snap polynomial: it has no keep-out zones "
                "(--obstacle is solved for the energy and fuel objectives)"
            )
        return make_plan(objective, flyable, start, goal, tf)
    obs = [planner_zone(parse_obstacle(o), margin=margin) for o in obstacles]  # a moving sphere as at take-off
    lim = plan_limits(plant, objective)
    plan = make_plan(objective, lim, start, goal, tf, obs, nodes=SCVX_NODES if obs else DEFAULT_NODES)
    # the world's zones as given (before the margin): what a flight of the plan re-plans around
    return dataclasses.replace(plan, keepouts=tuple(str(o) for o in obstacles)) if obstacles else plan


def scenario_plan(plant: Plant, cfg: ScenarioConfig) -> Plan:
    """The convex plan of a scenario with ``reference.kind = "plan"``.

    From ``reference.position`` to ``reference.goal`` in ``reference.move_time``, objective ``guidance.objective``,
    at the limits the LQG can follow (:meth:`~quadmj.guidance.limits.Limits.for_flight`), as ``fly convex`` plans.
    """
    ref = cfg.reference
    if ref.move_time + 0.5 > cfg.run.duration + 1e-9:
        raise ConfigError(
            f"reference.move_time = {ref.move_time:g} s: run.duration = {cfg.run.duration:g} s must leave 0.5 s after "
            "it (the goal is checked then)"
        )
    g = cfg.guidance
    return flight_plan(plant, np.array(ref.position), np.array(ref.goal), ref.move_time, g.objective, g.obstacles,
                       g.keepout_margin)  # fmt: skip
