"""Convex planner: constraints, losslessness, the closed-form cubic, DPP re-use, typed errors."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from quadmj.errors import GuidanceError, GuidanceInfeasible
from quadmj.guidance import ConvexPlanner, Limits, min_time_bound
from quadmj.guidance.limits import _min_time_1d
from quadmj.guidance.naive import naive_energy_plan

LIM = Limits(mass=0.65, thrust_min=0.0, thrust_max=14.0)
START, GOAL = np.array([0.0, 0.0, 1.0]), np.array([6.5, 6.5, 1.0])  # 9.19 m


def _check_limits(plan, lim: Limits, tol: float = 1e-6) -> None:
    tn = np.linalg.norm(plan.thrust, axis=1)
    assert tn.max() <= lim.thrust_max * (1 + tol)
    assert tn.min() >= lim.thrust_min - tol
    assert np.all(plan.thrust[:, 2] >= tn * lim.cos_tilt - tol * lim.thrust_max)
    assert np.linalg.norm(plan.v, axis=1).max() <= lim.speed_max + tol
    assert plan.r[:, 2].min() >= lim.z_min - tol


@pytest.mark.parametrize("objective", ["energy", "fuel"])
@pytest.mark.parametrize("hold", ["foh", "zoh"])
def test_every_constraint_holds_at_every_knot_and_relaxation_is_lossless(objective, hold):
    lim = Limits(mass=0.65, thrust_min=1.0, thrust_max=14.0, tilt_max_deg=30.0, speed_max=5.0, z_min=0.5)
    plan = ConvexPlanner(lim, nodes=40, objective=objective, hold=hold).solve(START, GOAL, 2.6)
    _check_limits(plan, lim)
    # Lossless convexification (Açıkmeşe & Ploen): σ_k = ||T_k|| at the optimum, to 1e-6 ρ2.
    assert plan.lossless_gap <= 1e-6 * lim.thrust_max
    assert np.abs(plan.sigma - np.linalg.norm(plan.thrust, axis=1)).max() <= 1e-6 * lim.thrust_max
    # 2.6 s for 9.2 m is aggressive: energy rides the 30° tilt cone, fuel bangs on thrust_max.
    tn = np.linalg.norm(plan.thrust, axis=1)
    if objective == "energy":
        assert np.degrees(np.arccos(plan.thrust[:, 2] / tn)).max() > 29.9
    else:
        assert tn.max() > 0.999 * lim.thrust_max


def test_accel2_minimum_is_the_closed_form_cubic():
    # With no inequality active, min ∫||a||² with r, v fixed at both ends is the Hermite cubic (r'''' = 0).
    # Its acceleration is linear, so the FOH discretization with the exact quadrature reproduces it exactly.
    lim = Limits(mass=0.65, thrust_min=0.0, thrust_max=40.0, tilt_max_deg=80.0, speed_max=50.0, z_min=-100.0)
    v0, vf, T = np.array([1.0, -0.5, 0.2]), np.array([0.0, 1.0, -0.3]), 3.0
    plan = ConvexPlanner(lim, nodes=30, objective="accel2").solve(START, GOAL, T, v0, vf)
    s = plan.t[:, None] / T
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    cubic = h00 * START + h10 * T * v0 + h01 * GOAL + h11 * T * vf
    assert np.abs(plan.r - cubic).max() < 1e-6
    # Closed-form cost of the cubic: ∫ a² = (12 D² - 12 D T (v0+vf) + 4 T² (v0² + v0 vf + vf²)) / T³ per axis.
    D = GOAL - START
    cost = np.sum(12 * D**2 - 12 * D * T * (v0 + vf) + 4 * T**2 * (v0**2 + v0 * vf + vf**2)) / T**3
    assert plan.cost == pytest.approx(cost, rel=1e-6)


def test_problem_is_dpp_and_resolve_reuses_the_canonicalization():
    planner = ConvexPlanner(LIM, nodes=30)
    planner.solve(START, GOAL, 3.0)
    assert planner.problem.is_dpp()
    compiled = planner.problem._cache.param_prog
    assert compiled is not None
    other = planner.solve(START + 0.3, GOAL - 0.2, 3.4)
    # Same compiled parametric program: the second solve only substituted parameters.
    assert planner.problem._cache.param_prog is compiled
    assert np.abs(other.r[-1] - (GOAL - 0.2)).max() < 1e-6


def test_screening_gives_the_full_problems_plan_when_the_speed_limit_binds():
    # A 3 m/s limit on a 9.2 m move in 3.5 s must bind (mean speed 2.6 m/s): screening falls back to the full problem.
    lim = Limits(mass=0.65, thrust_min=0.0, thrust_max=14.0, speed_max=3.0)
    screened = ConvexPlanner(lim, nodes=30).solve(START, GOAL, 3.5)
    full = ConvexPlanner(lim, nodes=30, screen=False).solve(START, GOAL, 3.5)
    assert np.linalg.norm(full.v, axis=1).max() == pytest.approx(3.0, abs=1e-6)
    assert np.abs(screened.r - full.r).max() < 1e-5
    assert screened.cost == pytest.approx(full.cost, rel=1e-7)


def test_naive_baseline_solves_the_same_problem():
    fast = ConvexPlanner(LIM, nodes=20).solve(START, GOAL, 3.0)
    slow = naive_energy_plan(LIM, START, GOAL, 3.0, nodes=20)
    assert slow.cost == pytest.approx(fast.cost, rel=1e-6)
    assert np.abs(slow.r - fast.r).max() < 1e-4


def test_tf_too_short_names_the_time_and_the_thrust_limit():
    words = r"t_f = 1\.2 s is too short to reach the goal with thrust in \[0, 14\] N"
    with pytest.raises(GuidanceInfeasible, match=words):
        ConvexPlanner(LIM, nodes=20).solve(START, GOAL, 1.2)


def test_tf_above_the_bound_but_infeasible_is_diagnosed_with_a_feasible_time():
    bound = min_time_bound(LIM, START, GOAL, np.zeros(3), np.zeros(3))
    with pytest.raises(GuidanceInfeasible, match="too short .* feasible with t_f ="):
        ConvexPlanner(LIM, nodes=20).solve(START, GOAL, 1.05 * bound)


def test_min_time_bound_is_a_valid_lower_bound():
    # 1-D bang-bang, rest to rest: t = 2 sqrt(D/A).
    assert _min_time_1d(8.0, 0.0, 0.0, -2.0, 2.0) == pytest.approx(4.0)
    bound = min_time_bound(LIM, START, GOAL, np.zeros(3), np.zeros(3))
    with pytest.raises(GuidanceInfeasible):
        ConvexPlanner(LIM, nodes=20).solve(START, GOAL, 0.98 * bound)


@pytest.mark.parametrize(
    ("start", "goal", "v0", "match"),
    [
        ([0, 0, -0.5], [1, 0, 1], [0, 0, 0], "start altitude -0.5 m is below the floor"),
        ([0, 0, 1], [1, 0, 1], [12, 0, 0], r"\|v0\| = 12 m/s exceeds speed_max = 10 m/s"),
    ],
)
def test_infeasible_endpoints_raise_with_the_cause(start, goal, v0, match):
    with pytest.raises(GuidanceInfeasible, match=match):
        ConvexPlanner(LIM, nodes=10).solve(start, goal, 2.0, v0=v0)


def test_a_vehicle_that_cannot_hover_is_refused():
    weak = Limits(mass=0.65, thrust_min=0.0, thrust_max=6.0)  # weight 6.38 N
    with pytest.raises(GuidanceInfeasible, match="cannot hold the weight 6.377 N"):
        ConvexPlanner(weak, nodes=10).solve(START, GOAL, 4.0)


@pytest.mark.parametrize("which", ["start", "goal", "v0", "vf", "tf"])
def test_nan_in_any_input_is_a_typed_error(which):
    args = {"start": START, "goal": GOAL, "v0": np.zeros(3), "vf": np.zeros(3), "tf": 3.0}
    args[which] = math.nan if which == "tf" else np.array([0.0, math.nan, 1.0])
    with pytest.raises(GuidanceError, match="finite"):
        ConvexPlanner(LIM, nodes=10).solve(args["start"], args["goal"], args["tf"], args["v0"], args["vf"])


def test_pinned_hover_accelerations_are_met():
    planner = ConvexPlanner(LIM, nodes=20, pin_a0=True, pin_af=True)
    plan = planner.solve(START, GOAL, 3.0, a0=np.zeros(3), af=np.zeros(3))
    # Hover at both ends: thrust = m g up, the LQG's trim.
    assert np.abs(plan.thrust[0] - [0, 0, LIM.hover_thrust]).max() < 1e-6
    assert np.abs(plan.thrust[-1] - [0, 0, LIM.hover_thrust]).max() < 1e-6


def test_limits_from_a_plant_sum_the_rotors():
    plant = SimpleNamespace(
        mass=0.65, thrust_min=np.zeros(4), thrust_max=np.full(4, 3.5126), gravity=np.array([0, 0, -9.81])
    )
    lim = Limits.from_plant(plant)
    assert lim.thrust_max == pytest.approx(14.0504)
    assert lim.thrust_min == 0.0 and lim.mass == 0.65 and lim.gravity == (0.0, 0.0, -9.81)
    with pytest.raises(GuidanceError, match="gravity must point along world -z"):
        Limits(mass=1.0, thrust_min=0.0, thrust_max=20.0, gravity=(1.0, 0.0, -9.81))
    with pytest.raises(GuidanceError, match="thrust_min < thrust_max"):
        Limits(mass=1.0, thrust_min=5.0, thrust_max=4.0)
    with pytest.raises(GuidanceError, match="cannot read limits"):
        Limits.from_plant(SimpleNamespace(mass=1.0))
