"""Free final time: golden-section search inside a bracket derived from the limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadmj.errors import GuidanceError, GuidanceInfeasible
from quadmj.guidance import ConvexPlanner, Limits, plan_free_tf
from quadmj.guidance.free_tf import cost_lower_bound

LIM = Limits(mass=0.65, thrust_min=0.0, thrust_max=14.0)
START, GOAL = np.array([0.0, 0.0, 1.0]), np.array([6.5, 6.5, 1.0])


def _cost(planner, tf):
    try:
        return planner.solve(START, GOAL, tf).cost
    except GuidanceInfeasible:
        return math.inf


@pytest.mark.parametrize("objective", ["energy", "fuel"])
def test_free_tf_lies_in_its_bracket_and_beats_its_ends(objective):
    planner = ConvexPlanner(LIM, nodes=30, objective=objective)
    res = plan_free_tf(planner, START, GOAL)
    lo, hi = res.bounds
    assert lo <= res.tf <= hi
    assert res.plan.cost <= _cost(planner, lo) and res.plan.cost <= _cost(planner, hi)
    # The returned plan is the minimum of the reported curve, and the curve brackets it on both sides.
    tfs, costs = np.array(res.curve).T
    assert res.plan.cost == costs.min()
    assert tfs.min() < res.tf < tfs.max()
    # Energy: hover power makes long flights costly, so the optimum is an aggressive ~2.1 s for 9.2 m.
    if objective == "energy":
        assert 1.9 < res.tf < 2.4


def test_cost_lower_bound_holds_on_the_curve():
    # Jensen: cost(t) >= φ(t) for every feasible t, which is what makes the upper end of the bracket valid.
    planner = ConvexPlanner(LIM, nodes=30)
    res = plan_free_tf(planner, START, GOAL)
    for tf, cost in res.curve:
        if math.isfinite(cost):
            assert cost >= cost_lower_bound("energy", LIM, 0.0, tf) * (1 - 1e-9)


def test_free_tf_refuses_objectives_that_decrease_forever_and_degenerate_moves():
    with pytest.raises(GuidanceError, match="grows with t_f"):
        plan_free_tf(ConvexPlanner(LIM, nodes=10, objective="accel2"), START, GOAL)
    with pytest.raises(GuidanceError, match="coincide"):
        plan_free_tf(ConvexPlanner(LIM, nodes=10), START, START)


def test_the_search_ends_with_parabolic_steps_on_a_smooth_cost():
    """Once three finite points bracket the optimum, parabolic steps replace the golden ones: on a smooth cost
    with an infeasible left end (as t_f near the minimum time) the optimum is found to 0.2 % in t_f in at most 9
    evaluations. Regression: the vertex test had its sign reversed, so the last parabolic step of a golden search
    never ran."""
    import math

    from quadmj.guidance.free_tf import _golden, _parabolic_step

    def run(f):
        costs: dict[float, float] = {}

        def cost(t: float) -> float:
            costs[t] = f(t)
            return costs[t]

        return _golden(cost, costs, 1.0, 5.0, 0.04, 30), costs

    def smooth(t: float) -> float:
        return math.inf if t < 1.6 else (t - 2.345) ** 2 + 0.3 * (t - 2.345) ** 3 + 1.0

    best, costs = run(smooth)
    assert abs(best - 2.345) < 0.002 * 2.345 and len(costs) <= 9, (best, sorted(costs))
    pts = {1.0: 3.0, 2.0: 1.0, 3.0: 2.0}  # a convex bracket: its vertex (2.1667) is evaluated
    seen = []
    _parabolic_step(dict(pts), lambda t: seen.append(t) or 0.0, 1.0, 3.0)
    assert len(seen) == 1 and seen[0] == pytest.approx(2.0 - 0.5 * (1 * -1 - 1 * -2) / (1 * -1 + 1 * -2))
