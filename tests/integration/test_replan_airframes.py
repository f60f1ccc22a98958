"""The fast re-planner on every shipped airframe's flight limits (read from its MJCF), against cvxpy + Clarabel."""

from __future__ import annotations

import numpy as np
import pytest

from quadmj.airframes import NAMED_MODELS, default_model_path, resolve_model_path
from quadmj.guidance.fast import Replanner, Solver
from quadmj.guidance.lcvx import ConvexPlanner
from quadmj.guidance.limits import Limits
from quadmj.plant import Plant

MODELS = [str(default_model_path()), *sorted(NAMED_MODELS)]


@pytest.mark.parametrize("model", MODELS)
def test_fast_path_matches_clarabel_on_each_airframe(model):
    """Masses from 27 g to 0.8 kg: the scaled problem (thrust over m g0) keeps the solver's tolerances meaningful."""
    lim = Limits.for_flight(Plant.from_path(resolve_model_path(model)))
    fast = Replanner(lim, nodes=50, warm=False)
    ref = ConvexPlanner(lim, nodes=50, pin_a0=True)
    start, goal, a0 = np.array([0.0, 0.0, 1.0]), np.array([3.0, 1.0, 1.5]), np.array([0.2, -0.1, 0.1])
    out = fast.solve(start, np.zeros(3), a0, goal, 3.0)
    want = ref.solve(start, goal, 3.0, a0=a0)
    assert out.solver is Solver.IPM, out.fallback
    assert abs(out.plan.cost - want.cost) <= 1e-6 * want.cost
