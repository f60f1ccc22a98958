"""The SCvx subproblem re-solved by Clarabel from cvxpy's cached data map (quadmj.guidance.conic).

Measured on the 2-core host (30 knots, one sphere): ``problem.solve`` 10.2 ms, the re-solver 4.7 ms, of which
Clarabel's interior point 4.7 ms (15 iterations): cvxpy's per-solve reductions were half the solve.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from quadmj.guidance.conic import ClarabelResolver
from quadmj.guidance.limits import Limits
from quadmj.guidance.obstacles import Cylinder, Sphere
from quadmj.guidance.scvx import ScvxPlanner

FLIGHT = Limits(mass=0.65, thrust_min=4.46355, thrust_max=12.64536, tilt_max_deg=45.0, jerk_max=29.43,
                snap_max=86.5731)  # fmt: skip


def _values(problem: cp.Problem) -> dict:
    return {v.id: np.array(v.value, dtype=float) for v in problem.variables()}


@pytest.mark.parametrize("zones", [(Sphere((2.0, 0.2, 1.0), 0.5),),
                                   (Sphere((2.0, 0.2, 1.0), 0.5), Cylinder(3.2, -0.3, 0.3))])  # fmt: skip
def test_the_resolver_finds_cvxpys_optimum_on_new_parameters(zones) -> None:
    """Along a whole SCvx solve (new half-spaces, trust radius and path each iteration), then on new boundary
    conditions: the same status, the same objective to 1e-7 and the same checkpoints to 1e-4 m as problem.solve."""
    sc = ScvxPlanner(FLIGHT, zones, nodes=20, pin_a0=True)
    rng = np.random.default_rng(3)
    for trial in range(3):
        start = np.array([0.0, 0.0, 1.0]) + rng.normal(0.0, 0.05, 3)
        sc.solve(start, (4.0, 0.0, 1.2), 3.0 + 0.2 * trial, a0=rng.normal(0.0, 0.3, 3), j0=rng.normal(0.0, 0.5, 3))
        sub = sc.sub
        rs = ClarabelResolver(sub.problem)
        for eta in (0.05, 0.3, 2.0):
            sub.p_eta.value = eta
            status = rs.solve()
            ours, obj = _values(sub.problem), float(sub.problem.objective.value)
            sub.problem.solve(solver=cp.CLARABEL)
            assert status == sub.problem.status == cp.OPTIMAL
            assert obj == pytest.approx(float(sub.problem.value), rel=1e-7, abs=1e-9)
            np.testing.assert_allclose(ours[sub.core.r.id], sub.core.r.value, atol=1e-4)


def test_an_infeasible_parameter_set_is_infeasible_both_ways() -> None:
    sc = ScvxPlanner(FLIGHT, (Sphere((2.0, 0.2, 1.0), 0.5),), nodes=12)
    sc.solve((0.0, 0.0, 1.0), (4.0, 0.0, 1.0), 3.0)
    sub = sc.sub
    rs = ClarabelResolver(sub.problem)
    sub.core.set_boundary(np.zeros(3), np.array([40.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), None, None)
    sub.core.set_tf(1.0)  # 40 m in 1 s at 45 degrees of tilt: no thrust does it
    assert rs.solve() in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE)
    sub.problem.solve(solver=cp.CLARABEL)
    assert sub.problem.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE)


def test_problems_it_cannot_take_are_refused() -> None:
    x = cp.Variable(3, nonneg=True)  # cvxpy replaces an attributed variable by a new one
    p = cp.Parameter(3)
    p.value = np.ones(3)
    with pytest.raises(ValueError, match="unchanged"):
        ClarabelResolver(cp.Problem(cp.Minimize(cp.sum(x)), [x >= p]))
    y = cp.Variable(3)
    with pytest.raises(ValueError, match="quadratic"):
        ClarabelResolver(cp.Problem(cp.Minimize(cp.sum_squares(y - p))))
