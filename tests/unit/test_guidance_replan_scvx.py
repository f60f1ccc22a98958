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
