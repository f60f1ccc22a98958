"""Re-planning around keep-outs in flight: the SCvx planners of a flight, and the fast re-plan's clearance check.

:class:`~quadmj.guidance.inflight.InFlightGuidance` (its module docstring, item 6) decides *when* a re-plan is
SCvx; this module holds *how*: one :class:`~quadmj.guidance.scvx.ScvxPlanner` per knot count and zone kinds,
built once (cvxpy's canonicalization and Clarabel's data map, ~30 ms each, before take-off for the config's
zones) and shared by the flights of a setup; the SCvx re-plan itself, warm-started from the plan in force and
stopped at its first feasible iterate, at 1x, 1.25x and 1.5x the time left; whether a fast re-plan's whole
path clears the zones (:func:`~quadmj.guidance.scvx.min_clearance`); and whether the plan in force still does
(:func:`in_force_clears`: SCvx is then not re-run).

Frames and units: world, z up; m, m/s, m/s², s.
"""

from __future__ import annotations

import math

import numpy as np

from quadmj.errors import GuidanceError
from quadmj.guidance.limits import Limits
from quadmj.guidance.plan import Plan

__all__ = ["ZonePlanners", "blocked_by", "in_force_clears", "KEEP_DEVIATION_FRAC", "knots_for", "MIN_NODES",
           "SCVX_REPLAN_NODES", "SCVX_NODE_STEPS", "SCVX_TF_FACTORS"]  # fmt: skip

MIN_NODES = 6  # the fewest knots of a re-plan (the thrust-change rows need a few)
SCVX_REPLAN_NODES = 30  # knots of an SCvx re-plan around keep-outs (fewer as the horizon shrinks)
# The knot counts SCvx re-plans use (the largest not finer than the first plan's knots; MIN_NODES last): each is
# built once, before take-off for the config's zones (a build, cvxpy's canonicalization, takes ~30 ms).
SCVX_NODE_STEPS = (30, 24, 18, 12, 9, MIN_NODES)
# An SCvx re-plan due by the clock (not by a zone placed or a goal moved) is not solved while the plan in force
# clears every zone as seen now and the vehicle is within this fraction of guidance.keepout_margin of its
# reference: the zones are widened by the margin for the tracking error, so the world's zones are then still
# cleared by at least the rest of the margin.
KEEP_DEVIATION_FRAC = 0.5
SCVX_TF_FACTORS = (1.0, 1.25, 1.5)  # an SCvx re-plan's final times, in multiples of the time left


def knots_for(tf_left: float, h0: float, cap: int) -> int:
    """Knots of a re-plan over ``tf_left`` [s]: no closer than ``h0`` [s], between ``MIN_NODES`` and ``cap``."""
    return int(min(cap, max(MIN_NODES, math.floor(tf_left / h0 + 1e-9))))


class ZonePlanners:
    """The SCvx planners of a re-planned flight around keep-outs, one per knot count and zone kinds.

    Parameters
    ----------
    limits : Limits
        The limits re-plans respect.
    objective : str
        The first plan's (``energy`` or ``fuel``).
    h0 : float
        The first plan's knot spacing [s]: re-plans keep at least it.
    """

    def __init__(self, limits: Limits, objective: str, h0: float) -> None:
        self.limits, self.objective, self.h0 = limits, objective, float(h0)
        self._by_key: dict[tuple, object] = {}

    def prebuild(self, zones: tuple, t_goal: float) -> None:
        """Build every planner a flight to a deadline ``t_goal`` [s] can meet around ``zones`` (before take-off)."""
        top = knots_for(t_goal, self.h0, SCVX_REPLAN_NODES)
        for q in SCVX_NODE_STEPS:
            if q <= top:
                self.planner(q, zones)

    def planner(self, n: int, zones: tuple):
        """The planner of ``n`` knots for zones of these kinds (built on first need), set to ``zones`` as seen now."""
        from quadmj.guidance.scvx import ScvxPlanner

        key = (n, tuple(type(z).__name__ for z in zones))  # a subproblem per knot count and zone kinds
        sc = self._by_key.get(key)
        if sc is None:
            sc = self._by_key[key] = ScvxPlanner(self.limits, zones, nodes=n, objective=self.objective, pin_a0=True)
            sc.sub.resolver  # noqa: B018 -- cvxpy's canonicalization and Clarabel's data map, now (~30 ms)
        sc.obstacles = zones  # the same kinds, where they are seen now (the subproblem's parameters)
        return sc

    def solve(self, zones: tuple, r0, v0, a0, j0, goal, vf, tf_left: float,
              guess: Plan | None) -> tuple[Plan | None, float, str, int]:  # fmt: skip
        """SCvx around ``zones`` from ``r0``/``v0`` with thrust ``a0`` and its rate ``j0`` to ``goal``/``vf``.

        Warm-started from ``guess`` (the plan in force) and stopped at the first feasible iterate (a real-time
        iteration: :meth:`ScvxPlanner.solve`'s ``first_feasible``), at :data:`SCVX_TF_FACTORS` times ``tf_left``
        [s] in turn. Returns (the plan or None, the factor it was found at, why the earlier ones failed,
        iterations).
        """
        n = knots_for(tf_left, self.h0, SCVX_REPLAN_NODES)
        sc = self.planner(max(q for q in SCVX_NODE_STEPS if q <= n), zones)
        reasons = []
        for factor in SCVX_TF_FACTORS:
            try:
                plan = sc.solve(r0, goal, factor * tf_left, v0, vf, explain=False, a0=a0, j0=j0, guess=guess,
                                first_feasible=True)  # fmt: skip
            except GuidanceError as exc:
                reasons.append(f"t_f {factor * tf_left:.3g} s: {type(exc).__name__}: {exc}")
                continue
            return plan, factor, "; ".join(reasons), len(sc.history)
        return None, math.nan, "; ".join(reasons), 0


def in_force_clears(plan: Plan, t_plan: float, t_a: float, obstacles: tuple, t_seen: float, margin: float,
                    deviation: float) -> str | None:  # fmt: skip
    """Why the plan in force may be kept instead of an SCvx re-plan due by the clock, or None: re-plan.

    It may when it has not ended by the take-over ``t_a`` [s], the deviation from the reference now is at most
    ``KEEP_DEVIATION_FRAC * margin`` [m], and its whole path clears every zone as seen at ``t_seen`` [s] (widened
    by ``margin``; a moving sphere predicted at its velocity, in the time of the plan, which started at
    ``t_plan``). ``margin = 0`` leaves no room: always re-plan.
    """
    from quadmj.guidance.obstacles import planner_zone
    from quadmj.guidance.scvx import min_clearance

    tol = KEEP_DEVIATION_FRAC * margin
    if margin <= 0.0 or deviation > tol or t_plan + float(plan.tf) < t_a:
        return None
    zones = tuple(planner_zone(o, t_seen, t_plan, margin) for o in obstacles)
    clear = min_clearance(plan, zones, refine_below=0.0)
    if not np.all(clear >= 0.0):
        return None
    return (f"the plan in force clears every keep-out as seen now (widened by the margin) and the vehicle is "
            f"{1e3 * deviation:.1f} mm from it (at most {1e3 * tol:.1f}): kept, SCvx not re-run")  # fmt: skip


def blocked_by(plan: Plan, zones: tuple) -> str | None:
    """Why a fast re-plan may not be flown around ``zones`` (its path enters one: by how much), or None: it clears."""
    from quadmj.guidance.scvx import min_clearance

    clear = min_clearance(plan, zones, refine_below=0.0)
    if np.all(clear >= 0.0):
        return None
    j = int(np.argmin(clear))
    return (f"the fast re-plan enters the keep-out {zones[j]} (widened by the margin) by "
            f"{-1e3 * float(clear[j]):.1f} mm: the plan in force is kept until SCvx's next turn")  # fmt: skip
