"""SCvx keep-outs: every zone cleared at the knots and on a fine resampling of the exact hold."""

from __future__ import annotations

import numpy as np
import pytest

from quadmj.errors import GuidanceInfeasible
from quadmj.guidance import ConvexPlanner, Cylinder, Limits, ScvxPlanner, Sphere, min_clearance

LIM = Limits(mass=0.65, thrust_min=0.0, thrust_max=14.0)
START, GOAL = np.array([0.0, 0.0, 1.0]), np.array([6.5, 6.5, 1.0])


def test_two_zones_on_the_straight_path_are_cleared_between_knots():
    obstacles = (Sphere((3.0, 3.0, 1.0), 1.0), Cylinder(5.0, 4.5, 0.6))
    # Without keep-outs the energy plan flies through both (so the test can fail).
    free = ConvexPlanner(LIM, nodes=30).solve(START, GOAL, 4.0)
    assert np.all(min_clearance(free, obstacles) < -0.2)
    plan = ScvxPlanner(LIM, obstacles, nodes=30).solve(START, GOAL, 4.0)
    assert plan.obstacles == obstacles and plan.status == "converged"
    # 100 samples per interval of the exact FOH reconstruction: no zone is entered anywhere.
    assert np.all(min_clearance(plan, obstacles, per_interval=100) >= -1e-6)
    assert np.abs(plan.r[-1] - GOAL).max() < 1e-6
    assert plan.lossless_gap <= 1e-6 * LIM.thrust_max
    # The detour costs energy, but not much (a sphere of 1 m and a cylinder of 0.6 m on a 9.2 m path).
    assert free.cost < plan.cost < 1.1 * free.cost


def test_a_centre_on_the_straight_line_is_handled_by_the_bent_initial_guess():
    centre = (START + GOAL) / 2
    obstacles = (Sphere(tuple(centre), 1.2),)
    planner = ScvxPlanner(LIM, obstacles, nodes=24)
    guess = planner.initial_guess(START, GOAL)
    assert np.linalg.norm(guess - centre, axis=1).min() > 0.2  # no knot sits on the centre
    plan = planner.solve(START, GOAL, 4.0)
    assert np.all(min_clearance(plan, obstacles, per_interval=100) >= -1e-6)


def test_a_path_wrapping_a_zone_triggers_the_between_knot_fix_up():
    # Start and goal behind a 1.5 m cylinder: several knots ride its surface and the exact path between
    # them is a chord that cuts in; the fix-up widens the margin until the fine resampling is clear.
    obstacles = (Cylinder(0.0, 0.0, 1.5),)
    planner = ScvxPlanner(LIM, obstacles, nodes=8, margin=0.0)  # no head start: the fix-up must do it
    plan = planner.solve([-2.0, 0.1, 1.0], [2.0, 0.1, 1.0], 4.0)
    assert planner.fixups >= 1 and planner.margins[0] > 0
    assert np.all(min_clearance(plan, obstacles, per_interval=200) >= -1e-6)
    assert obstacles[0].clearance(plan.r).min() >= planner.margins[0] - 1e-6  # the knots keep the margin


def test_start_inside_a_zone_is_infeasible():
    with pytest.raises(GuidanceInfeasible, match="start .* lies inside the keep-out sphere"):
        ScvxPlanner(LIM, (Sphere((0.0, 0.0, 1.2), 0.5),), nodes=10).solve(START, GOAL, 4.0)


def test_a_binding_speed_limit_moves_scvx_onto_the_full_subproblem():
    # Mean speed 2.3 m/s over a 9.2 m detour in 4 s: a 3 m/s limit binds, which the screened subproblem omits.
    lim = Limits(mass=0.65, thrust_min=0.0, thrust_max=14.0, speed_max=3.0)
    obstacles = (Sphere((3.0, 3.0, 1.0), 1.0),)
    planner = ScvxPlanner(lim, obstacles, nodes=20)
    plan = planner.solve(START, GOAL, 4.0)
    assert planner.sub.core.state_limits
    assert np.linalg.norm(plan.v, axis=1).max() <= 3.0 + 1e-6
    assert np.all(min_clearance(plan, obstacles, per_interval=100) >= -1e-6)
