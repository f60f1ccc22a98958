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


def _brute_min(plan, zone, n: int = 200_001) -> float:
    t = np.linspace(0.0, plan.tf, n)
    return float(zone.clearance(plan.sample(t)[0], t).min())


def test_min_clearance_is_the_least_distance_of_the_exact_path():
    """Against 200,001 samples of the exact hold (sphere, cylinder, moving sphere): the refinement finds the least
    clearance to 1e-7 m; with refine_below = x the answer is on the same side of x as the true one."""
    zones = (Sphere((3.0, 3.0, 1.0), 1.0), Cylinder(5.0, 4.5, 0.6),
             Sphere((1.5, 4.0, 1.0), 0.5, (0.0, -1.0, 0.0)))  # the last moves at 1 m/s  # fmt: skip
    plan = ConvexPlanner(LIM, nodes=30).solve(START, GOAL, 4.0)  # flies through the first two
    for z in zones:
        truth = _brute_min(plan, z)
        got = float(min_clearance(plan, [z])[0])
        assert got == pytest.approx(truth, abs=1e-7)
        for x in (truth - 0.05, truth - 1e-4, truth + 1e-4, truth + 0.05, 0.0):
            fast = float(min_clearance(plan, [z], refine_below=x)[0])
            assert (fast >= x) == (truth >= x), (z, x)


def test_a_warm_started_real_time_iteration_stops_at_its_first_feasible_iterate():
    """first_feasible from the last plan: one subproblem solve, status "feasible", the zone cleared between knots,
    within 1 % of the converged plan's cost; cold, the iteration still runs to convergence."""
    obstacles = (Sphere((3.0, 3.0, 1.0), 1.0),)
    planner = ScvxPlanner(LIM, obstacles, nodes=24)
    first = planner.solve(START, GOAL, 4.0)
    r, v, _, _ = first.sample(np.array([0.2]))
    converged = planner.solve(r[0], GOAL, 3.8, v[0])
    n_converged = len(planner.history)
    rti = planner.solve(r[0], GOAL, 3.8, v[0], guess=first, first_feasible=True)
    assert rti.status == "feasible" and len(planner.history) == 1 < n_converged
    assert np.all(min_clearance(rti, obstacles, per_interval=100) >= -1e-6)
    assert converged.cost <= rti.cost * (1 + 1e-6) and rti.cost <= 1.01 * converged.cost
    cold = planner.solve(r[0], GOAL, 3.8, v[0], first_feasible=True)
    assert cold.status == "converged"
