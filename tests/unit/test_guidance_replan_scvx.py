"""SCvx re-planned in flight: a pinned start thrust and rate, warm-started from the last plan (issue 15 item 4)."""

from __future__ import annotations

import numpy as np
import pytest

from quadmj.errors import GuidanceError
from quadmj.guidance.limits import Limits
from quadmj.guidance.obstacles import Sphere
from quadmj.guidance.scvx import ScvxPlanner, min_clearance

FLIGHT = Limits(mass=0.65, thrust_min=4.46355, thrust_max=12.64536, tilt_max_deg=45.0, jerk_max=29.43,
                snap_max=86.5731)  # fmt: skip
START, GOAL = np.array([0.0, 0.0, 1.0]), np.array([9.2, 0.0, 1.0])
ZONES = (Sphere((4.6, 0.2, 1.0), 0.8),)


def test_warm_started_replans_clear_the_zone_in_fewer_iterations_at_the_cold_optimum():
    scvx = ScvxPlanner(FLIGHT, ZONES, nodes=30, pin_a0=True)
    plan = scvx.solve(START, GOAL, 3.5, a0=np.zeros(3))
    rng = np.random.default_rng(0)
    tf = 3.5
    for _ in range(4):
        r, v, a, j = plan.sample(np.array([0.1]))
        tf -= 0.1
        v0 = v[0] + rng.normal(0.0, 0.02, 3)
        cold = scvx.solve(r[0], GOAL, tf, v0, a0=a[0], j0=j[0])
        n_cold = len(scvx.history)
        warm = scvx.solve(r[0], GOAL, tf, v0, a0=a[0], j0=j[0], guess=plan)
        assert len(scvx.history) < n_cold
        # The same local optimum (SCvx stops at a 1e-4 predicted decrease), the zone cleared between knots too.
        assert warm.cost == pytest.approx(cold.cost, rel=1e-3)
        assert min_clearance(warm, ZONES).min() >= -1e-6
        np.testing.assert_allclose(warm.acc[0], a[0], atol=1e-6)
        plan = warm


def test_a0_and_pin_a0_go_together():
    with pytest.raises(GuidanceError, match="pass a0"):
        ScvxPlanner(FLIGHT, ZONES, nodes=10, pin_a0=True).solve(START, GOAL, 3.5)
    with pytest.raises(GuidanceError, match="pin_a0"):
        ScvxPlanner(FLIGHT, ZONES, nodes=10).solve(START, GOAL, 3.5, a0=np.zeros(3))


def test_the_plan_in_force_is_kept_only_while_it_clears_and_the_vehicle_is_near_it():
    """in_force_clears: a plan planned around a zone (widened by the margin) is kept while the deviation is at most
    KEEP_DEVIATION_FRAC of the margin; not when it is more, when the margin is 0, when the plan has ended before
    the take-over, or when a zone placed on its path (or a sphere moving onto it) is seen."""
    from quadmj.guidance.inflight_zones import KEEP_DEVIATION_FRAC, in_force_clears
    from quadmj.guidance.obstacles import MovingSphere, planner_zone

    margin = 0.05
    plan = ScvxPlanner(FLIGHT, tuple(planner_zone(z, 0.0, 0.0, margin) for z in ZONES), nodes=30).solve(
        START, GOAL, 3.5)
    assert min_clearance(plan, tuple(planner_zone(z, 0.0, 0.0, margin) for z in ZONES)).min() >= -1e-9
    t_plan, t_a = 1.0, 1.5  # the plan started at flight time 1 s; the take-over at 1.5 s
    tol = KEEP_DEVIATION_FRAC * margin
    why = in_force_clears(plan, t_plan, t_a, ZONES, 1.45, margin, 0.9 * tol)
    assert why is not None and "kept, SCvx not re-run" in why
    assert in_force_clears(plan, t_plan, t_a, ZONES, 1.45, margin, 1.1 * tol) is None  # too far from it
    assert in_force_clears(plan, t_plan, t_a, ZONES, 1.45, 0.0, 0.0) is None  # no margin: no room
    assert in_force_clears(plan, t_plan, t_plan + 3.6, ZONES, 1.45, margin, 0.0) is None  # ended
    r, _, _, _ = plan.sample(np.array([2.5]))
    on_path = (*ZONES, Sphere(tuple(r[0]), 0.2))  # a zone placed on its path ahead
    assert in_force_clears(plan, t_plan, t_a, on_path, 1.45, margin, 0.0) is None
    # A sphere moving at 1 m/s, seen at 1.45 s, predicted onto that point when the plan passes it (flight time 3.5 s)
    c0 = r[0] - 3.5 * np.array([0.0, 1.0, 0.0])
    moving = MovingSphere(Sphere(tuple(c0), 0.2), (0.0, 1.0, 0.0), 0.0)
    assert in_force_clears(plan, t_plan, t_a, (*ZONES, moving), 1.45, margin, 0.0) is None
    away = MovingSphere(Sphere(tuple(c0), 0.2), (0.0, -1.0, 0.0), 0.0)  # moving away from the path: kept
    assert in_force_clears(plan, t_plan, t_a, (*ZONES, away), 1.45, margin, 0.0) is not None
