"""The seed's Problem 4 (log-mass minimum fuel): its own constraints, the FOH sign fix, agreement with fuel."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.polynomial import Polynomial

from quadmj.errors import GuidanceError
from quadmj.guidance import ConvexPlanner, Limits, SeedFuelPlanner
from quadmj.guidance.seed_fuel import fixed_position_step, paper_position_step

LIM = Limits(mass=0.65, thrust_min=0.0, thrust_max=14.0, tilt_max_deg=80.0, speed_max=50.0)
START, GOAL = np.array([0.0, 0.0, 1.0]), np.array([4.0, 2.0, 2.0])


def test_position_update_sign_against_the_exact_first_order_hold():
    # Exact: integrate a linear u(t) twice. The printed "+Δt²/12 (u1 - u0)" misses by Δt²/6 |u1 - u0|.
    rng = np.random.default_rng(4)
    r, v0, u0, u1 = rng.normal(size=(4, 3))
    dt = 0.3
    g = np.array([0.0, 0.0, -9.81])
    exact = np.array([
        Polynomial([u0[i] + g[i], (u1[i] - u0[i]) / dt]).integ(lbnd=0, k=v0[i]).integ(lbnd=0, k=r[i])(dt)
        for i in range(3)
    ])  # fmt: skip
    v1 = v0 + dt / 2 * (u0 + u1) + g * dt
    assert np.abs(fixed_position_step(r, v0, v1, u0, u1, dt) - exact).max() < 1e-12
    err = paper_position_step(r, v0, v1, u0, u1, dt) - exact
    assert np.allclose(err, dt**2 / 6 * (u1 - u0), atol=1e-12)


@pytest.fixture(scope="module")
def solved():
    planner = SeedFuelPlanner(LIM, nodes=30, alpha=1e-3)
    plan = planner.solve(START, GOAL, 2.5)
    return planner, plan


def test_solution_satisfies_problem_4(solved):
    planner, plan = solved
    N, dt, a, m_i = planner.nodes, plan.tf / planner.nodes, planner.alpha, LIM.mass
    u, s, z = planner.u.value, planner.s.value, planner.log_mass
    r, v = planner.r.value, planner.v.value
    tol = 1e-6
    assert np.abs(r[1:] - fixed_position_step(r[:-1], v[:-1], v[1:], u[:-1], u[1:], dt)).max() < tol
    assert np.abs(v[1:] - (v[:-1] + dt / 2 * (u[:-1] + u[1:]) + LIM.g * dt)).max() < tol
    assert np.abs(z[1:] - (z[:-1] - a * dt / 2 * (s[:-1] + s[1:]))).max() < tol
    assert np.all(np.linalg.norm(u, axis=1) <= s + tol) and np.all(s >= -tol)
    z_lo = np.log(m_i - a * LIM.thrust_max * dt * np.arange(N + 1))
    mu2 = LIM.thrust_max * np.exp(-z_lo)
    assert np.all(s <= mu2 * (1 - (z - z_lo)) + tol)
    assert np.all(z >= z_lo - tol) and np.all(z <= math.log(m_i) + tol)
    assert z[0] == pytest.approx(math.log(m_i), abs=tol)
    assert r[:, 2].min() >= -tol
    assert np.abs(r[0] - START).max() < tol and np.abs(r[-1] - GOAL).max() < tol
    assert np.abs(v[0]).max() < tol and np.abs(v[-1]).max() < tol
    # The lossless slack and a strictly burning mass: fuel used = α ∫Γ dt > 0.
    assert plan.lossless_gap <= 1e-6 * LIM.thrust_max
    assert z[-1] < z[0]


def test_small_alpha_path_agrees_with_the_fuel_objective():
    # As α -> 0 the mass is constant and max z_N is min ∫σ dt: the `fuel` problem without tilt/speed limits.
    seed = SeedFuelPlanner(LIM, nodes=30, alpha=1e-6).solve(START, GOAL, 2.5)
    fuel = ConvexPlanner(LIM, nodes=30, objective="fuel").solve(START, GOAL, 2.5)
    assert np.abs(seed.r - fuel.r).max() < 1e-3
    assert seed.cost == pytest.approx(fuel.cost, rel=1e-5)


def test_alpha_that_would_burn_the_whole_mass_is_refused():
    with pytest.raises(GuidanceError, match="must stay positive"):
        SeedFuelPlanner(LIM, nodes=10, alpha=0.05).solve(START, GOAL, 2.0)
