"""The fast re-planner (quadmj.guidance.fast, .ipm): the same optimum as cvxpy + Clarabel, checked, with fallback.

The reference is ``ConvexPlanner`` on the very same problem (energy, first-order hold, the start thrust pinned
when given). Starts are states of a flight in progress: a point of an offline plan, its velocity pushed by a
gust, its acceleration as the current thrust, and a new goal over the time left.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadmj.errors import GuidanceError, GuidanceInaccurate, GuidanceInfeasible
from quadmj.guidance import ipm
from quadmj.guidance.fast import Replanner, Solver
from quadmj.guidance.lcvx import LOSSLESS_RTOL, ConvexPlanner
from quadmj.guidance.limits import Limits

# Limits.for_flight of the shipped airframe (0.65 kg): thrust floor, 45° tilt, bounded thrust rate and change.
FLIGHT = Limits(mass=0.65, thrust_min=4.46355, thrust_max=12.64536, tilt_max_deg=45.0, jerk_max=29.43,
                snap_max=86.5731)  # fmt: skip
# The seed's point mass: no thrust-rate limit, so the end thrusts are free unless pinned.
POINT = Limits(mass=0.65, thrust_min=1.0, thrust_max=14.0)
START, GOAL = np.array([0.0, 0.0, 1.0]), np.array([9.2, 0.0, 1.0])
REL = 1e-6  # the agreement asked of the fast path on the objective


def _flight_states(lim: Limits, nodes: int, n: int, seed: int):
    """``n`` (r0, v0, a0, goal, tf) drawn from a flight in progress (module docstring)."""
    rng = np.random.default_rng(seed)
    base = ConvexPlanner(lim, nodes=nodes).solve(START, GOAL, 3.0)
    for _ in range(n):
        t = rng.uniform(0.0, 2.4)
        r, v, a, _ = base.sample(np.array([t]))
        v0 = v[0] + rng.normal(0.0, 0.4, 3)  # a gust's push
        goal = GOAL + rng.uniform(-1.0, 1.0, 3)
        tf = max(3.0 - t, 0.6) + rng.choice([0.0, 0.5, 1.5])
        yield r[0], v0, a[0], goal, tf


def _same_or_both_infeasible(fast: Replanner, ref: ConvexPlanner, r0, v0, a0, goal, tf) -> str:
    try:
        want = ref.solve(r0, goal, tf, v0, a0=a0)
    except GuidanceInfeasible:
        with pytest.raises(GuidanceInfeasible):
            fast.solve(r0, v0, a0, goal, tf)
        return "infeasible"
    except GuidanceInaccurate:
        # The relaxation is not lossless here (thrust_min binds on a flat arc): neither solver may return a plan.
        with pytest.raises(GuidanceInaccurate):
            fast.solve(r0, v0, a0, goal, tf)
        return "not lossless"
    got = fast.solve(r0, v0, a0, goal, tf)
    assert abs(got.plan.cost - want.cost) <= REL * want.cost, (got.solver, got.fallback, got.plan.cost, want.cost)
    return got.solver.value


@pytest.mark.parametrize("nodes", [50, 100])
def test_same_optimum_as_clarabel_on_random_flight_states(nodes):
    fast = Replanner(FLIGHT, nodes=nodes, warm=False)
    ref = ConvexPlanner(FLIGHT, nodes=nodes, pin_a0=True)
    outcomes = [_same_or_both_infeasible(fast, ref, *s) for s in _flight_states(FLIGHT, nodes, 30, seed=nodes)]
    # Most draws are feasible and solved by the fast path itself; a few are infeasible (a gust too late).
    assert outcomes.count("ipm") >= 20, outcomes
    assert outcomes.count("clarabel") <= 2, outcomes


def test_same_optimum_without_thrust_rate_limits_and_unpinned_start():
    """The seed's point mass: free end thrusts (no snap rows), so every knot is a variable; a0 None too."""
    fast = Replanner(POINT, nodes=40, warm=False)
    rng = np.random.default_rng(3)
    for pinned in (False, True):
        ref = ConvexPlanner(POINT, nodes=40, pin_a0=pinned)
        for _ in range(8):
            r0 = START + rng.uniform(-1, 1, 3)
            goal = GOAL + rng.uniform(-1, 1, 3)
            v0 = rng.normal(0, 0.5, 3)
            a0 = rng.normal(0, 2.0, 3) if pinned else None
            assert _same_or_both_infeasible(fast, ref, r0, v0, a0, goal, rng.uniform(2.5, 5.0)) == "ipm"


def test_plan_starts_at_the_state_and_thrust_and_ends_at_the_goal():
    fast = Replanner(FLIGHT, nodes=50, warm=False)
    r0, v0, a0 = np.array([2.0, 0.3, 1.2]), np.array([3.0, 0.5, -0.2]), np.array([1.5, -0.4, 0.3])
    out = fast.solve(r0, v0, a0, GOAL, 2.5)
    assert out.solver is Solver.IPM and out.fallback == ""
    pos, vel, acc, _ = out.plan.sample(np.array([0.0, 2.5]))
    # No jump in the commanded thrust: the first knot's acceleration is the current one.
    np.testing.assert_allclose(acc[0], a0, atol=1e-12)
    np.testing.assert_allclose(pos[0], r0, atol=1e-12)
    np.testing.assert_allclose(vel[0], v0, atol=1e-12)
    # The exact re-integration reaches the goal at rest (the solver's equality rows, to 1 µm).
    np.testing.assert_allclose(pos[1], GOAL, atol=1e-6)
    np.testing.assert_allclose(vel[1], 0.0, atol=1e-6 / 2.5)
    assert out.plan.lossless_gap <= LOSSLESS_RTOL * FLIGHT.thrust_max
    assert out.ms > 0 and out.iterations > 0


def test_a_too_short_time_is_the_typed_infeasible_error():
    fast = Replanner(FLIGHT, nodes=50, warm=False)
    with pytest.raises(GuidanceInfeasible, match="too short"):
        fast.solve(START, np.zeros(3), np.zeros(3), GOAL, 1.0)


def test_a_start_thrust_beyond_the_limits_is_refused_before_any_solve():
    fast = Replanner(FLIGHT, nodes=50, warm=False)
    with pytest.raises(GuidanceInfeasible, match="a0 needs a thrust"):
        fast.solve(START, np.zeros(3), np.array([0.0, 0.0, 30.0]), GOAL, 3.0)


def test_speed_limit_active_falls_back_to_the_full_problem():
    """The speed limit is screened out of the fast problem; an optimum that crosses it goes to cvxpy."""
    lim = Limits(mass=0.65, thrust_min=4.46355, thrust_max=12.64536, tilt_max_deg=45.0, jerk_max=29.43,
                 snap_max=86.5731, speed_max=4.0)  # fmt: skip
    fast = Replanner(lim, nodes=50, warm=False)
    out = fast.solve(START, np.zeros(3), None, GOAL, 3.5)
    assert out.solver is Solver.CLARABEL and "speed" in out.fallback
    want = ConvexPlanner(lim, nodes=50).solve(START, GOAL, 3.5)
    assert abs(out.plan.cost - want.cost) <= REL * want.cost
    assert np.linalg.norm(out.plan.v, axis=1).max() <= 4.0 + 1e-6


def test_an_unconverged_interior_point_falls_back_and_says_why(monkeypatch):
    import quadmj.guidance.fast as fast_mod

    fast = Replanner(FLIGHT, nodes=50, warm=False)
    monkeypatch.setattr(fast_mod, "IPM_MAX_ITER", 3)
    out = fast.solve(START, np.zeros(3), np.zeros(3), GOAL, 3.0)
    assert out.solver is Solver.CLARABEL
    assert "iteration limit after 3" in out.fallback
    want = ConvexPlanner(FLIGHT, nodes=50, pin_a0=True).solve(START, GOAL, 3.0, a0=np.zeros(3))
    assert abs(out.plan.cost - want.cost) <= REL * want.cost


def test_fuel_where_thrust_min_binds_is_not_lossless_and_is_not_returned():
    """Minimum fuel coasts at thrust_min, where σ can exceed ||T||: never returned as a plan from either solver."""
    lim = Limits(mass=0.65, thrust_min=5.0, thrust_max=14.0)
    fast = Replanner(lim, nodes=40, objective="fuel", warm=False)
    try:
        out = fast.solve(START, np.zeros(3), None, GOAL, 6.0)
    except GuidanceInaccurate as exc:
        assert "not lossless" in str(exc)
    else:
        assert out.plan.lossless_gap <= LOSSLESS_RTOL * lim.thrust_max


def test_bad_construction_and_input_are_typed_errors():
    with pytest.raises(GuidanceError, match="nodes"):
        Replanner(FLIGHT, nodes=1)
    with pytest.raises(GuidanceError, match="energy or fuel"):
        Replanner(FLIGHT, objective="accel2")
    fast = Replanner(FLIGHT, nodes=10, warm=False)
    with pytest.raises(GuidanceError, match="t_f"):
        fast.solve(START, np.zeros(3), None, GOAL, -1.0)
    with pytest.raises(GuidanceError, match="finite"):
        fast.solve(START, [math.nan, 0, 0], None, GOAL, 3.0)


def test_a_shrinking_horizon_continues_the_thrust_rate_with_the_same_optimum():
    """Re-plans at 20 Hz along the last plan (its state, acceleration and jerk at 0.05 s, a small push), warm
    started: every one is the fast path's, with ConvexPlanner's optimum (its j0 row too), and none is infeasible
    -- from rest (no j0) the same tight 3 s move became infeasible within 1.5 s."""
    fast = Replanner(FLIGHT, nodes=50, warm=False)
    ref = ConvexPlanner(FLIGHT, nodes=50, pin_a0=True)
    for with_j0 in (False, True):
        rng = np.random.default_rng(5)
        plan, tf = fast.solve(START, np.zeros(3), None, GOAL, 3.0).plan, 3.0
        try:
            _shrink(fast, ref, rng, plan, tf, with_j0)
        except GuidanceInfeasible:
            assert not with_j0
        else:
            assert with_j0


def _shrink(fast, ref, rng, plan, tf, with_j0):
    for k in range(30):
        r, v, a, j = plan.sample(np.array([0.05]))
        tf -= 0.05
        v0 = v[0] + rng.normal(0.0, 0.01, 3)
        out = fast.solve(r[0], v0, a[0], GOAL, tf, j0=j[0] if with_j0 else None, warm_start=True)
        assert out.solver is Solver.IPM, out.fallback
        if k % 6 == 0 and with_j0:
            want = ref.solve(r[0], GOAL, tf, v0, a0=a[0], j0=j[0])
            assert abs(out.plan.cost - want.cost) <= REL * want.cost
        # The commanded thrust and its rate carry on: the new plan's first knot is the old plan's point.
        np.testing.assert_allclose(out.plan.acc[0], a[0], atol=1e-12)
        plan = out.plan


def test_j0_needs_a_pinned_start():
    with pytest.raises(GuidanceError, match="a0"):
        Replanner(FLIGHT, nodes=10, warm=False).solve(START, np.zeros(3), None, GOAL, 3.0, j0=np.ones(3))
    with pytest.raises(GuidanceError, match="pin_a0"):
        ConvexPlanner(FLIGHT, nodes=10).solve(START, GOAL, 3.0, j0=np.ones(3))


# -- the compiled pieces, against their definitions ----------------------------------------------


def _interior(rng) -> np.ndarray:
    v = rng.normal(size=3)
    return np.r_[np.linalg.norm(v) + rng.uniform(0.01, 2.0), v]


def test_nt_scaling_maps_z_and_s_to_the_same_point():
    """Nesterov-Todd: W = η (2 r r' - J) with W z = W⁻¹ s (= λ), and W⁻² = (2 jw jw' - J) / η²."""
    rng = np.random.default_rng(0)
    J = np.diag([1.0, -1.0, -1.0, -1.0])
    for _ in range(20):
        s, z = _interior(rng), _interior(rng)
        r, jw = np.empty(4), np.empty(4)
        eta = ipm.nt_scaling(s, z, r, jw)
        W = eta * (2 * np.outer(r, r) - J)
        np.testing.assert_allclose(W @ z, np.linalg.solve(W, s), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(np.linalg.inv(W @ W), (2 * np.outer(jw, jw) - J) / eta**2, rtol=1e-8, atol=1e-10)


def test_soc_step_is_the_distance_to_the_cone_boundary():
    rng = np.random.default_rng(1)
    for _ in range(50):
        u, d = _interior(rng), rng.normal(size=4) * 3
        a = ipm.soc_step(u, d)
        if math.isinf(a):
            # d keeps u inside for every step: check a long one.
            w = u + 1e6 * d
            assert w[0] >= np.linalg.norm(w[1:]) - 1e-6 * abs(w[0])
            continue
        inside, outside = u + 0.999 * a * d, u + 1.001 * a * d
        assert inside[0] > np.linalg.norm(inside[1:])
        assert outside[0] < np.linalg.norm(outside[1:])


def test_free_final_time_on_the_fast_path_finds_clarabels_optimum():
    from quadmj.guidance.free_tf import plan_free_tf

    fast = Replanner(FLIGHT, nodes=50, warm=False)
    got = fast.solve_free_tf(START, np.zeros(3), None, GOAL)
    want = plan_free_tf(ConvexPlanner(FLIGHT, nodes=50), START, GOAL)
    # The same golden-section points, each solved to 1e-6: the same t_f and cost.
    assert got.tf == pytest.approx(want.tf, rel=1e-6)
    assert abs(got.plan.cost - want.plan.cost) <= REL * want.plan.cost


def test_without_fallback_a_failed_fast_path_is_reported_not_replaced(monkeypatch):
    import quadmj.guidance.fast as fast_mod

    fast = Replanner(FLIGHT, nodes=50, warm=False)
    monkeypatch.setattr(fast_mod, "IPM_MAX_ITER", 3)
    with pytest.raises(GuidanceInfeasible, match="fast re-planner found no plan"):
        fast.solve(START, np.zeros(3), np.zeros(3), GOAL, 3.0, fallback=False)


@pytest.mark.slow
@pytest.mark.parametrize("nodes", [50, 100])
def test_same_optimum_campaign_of_300_flight_states(nodes):
    """The campaign behind the README's claim: 300 seeded flight states per N, every feasible one solved by the
    fast path to Clarabel's optimum (1e-6), every infeasible one reported as GuidanceInfeasible."""
    fast = Replanner(FLIGHT, nodes=nodes, warm=False)
    ref = ConvexPlanner(FLIGHT, nodes=nodes, pin_a0=True)
    outcomes = [_same_or_both_infeasible(fast, ref, *s) for s in _flight_states(FLIGHT, nodes, 300, seed=7 + nodes)]
    assert outcomes.count("ipm") >= 0.7 * len(outcomes), {k: outcomes.count(k) for k in set(outcomes)}
    assert outcomes.count("clarabel") <= 0.01 * len(outcomes)


def test_free_final_time_from_the_last_optimum_searches_less_and_finds_the_same():
    """In flight the last optimum, minus the time flown, brackets the new one: fewer solves, the same plan (the
    search's own tolerance, 4 % in t_f, is ~1e-4 in cost); a guess far off falls back to the full search."""
    fast = Replanner(FLIGHT, nodes=50, warm=False)
    first = fast.solve_free_tf(START, np.zeros(3), None, GOAL)
    r, v, a, j = first.plan.sample(np.array([0.05]))
    full = fast.solve_free_tf(r[0], v[0], a[0], GOAL, j0=j[0])
    near = fast.solve_free_tf(r[0], v[0], a[0], GOAL, j0=j[0], tf_guess=first.tf - 0.05)
    assert len(near.curve) < len(full.curve)
    assert near.plan.cost == pytest.approx(full.plan.cost, rel=2e-4)
    far = fast.solve_free_tf(r[0], v[0], a[0], GOAL, j0=j[0], tf_guess=2.0 * first.tf)
    assert far.tf == full.tf and far.plan.cost == full.plan.cost
