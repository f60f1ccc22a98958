"""Minimum-snap baseline (Richter, Bry & Roy 2013) and the energy saving of the convex plan over it."""

from __future__ import annotations

import numpy as np
import pytest

from quadmj.guidance import ConvexPlanner, Limits, MinSnap

LIM = Limits(mass=0.65, thrust_min=0.0, thrust_max=14.0)  # the shipped airframe's numbers
START, GOAL = np.array([0.0, 0.0, 1.0]), np.array([6.5, 6.5, 1.0])  # 9.19 m


def test_single_segment_is_the_degree_7_minimum_snap_polynomial():
    # Rest to rest (v, a, jerk = 0 at both ends): x0 + D (35 s^4 - 84 s^5 + 70 s^6 - 20 s^7).
    ms = MinSnap([START, GOAL], 3.0)
    t = np.linspace(0.0, 3.0, 31)
    s = (t / 3.0)[:, None]
    poly = START + (GOAL - START) * (35 * s**4 - 84 * s**5 + 70 * s**6 - 20 * s**7)
    assert np.abs(ms.sample(t)[0] - poly).max() < 1e-9
    # Its snap cost: snap = D/T⁴ (840 - 10080 s + 25200 s² - 16800 s³), so ∫ snap² dt = 100800 D² / T⁷.
    D2 = float(np.sum((GOAL - START) ** 2))
    assert ms.cost == pytest.approx(100800 * D2 / 3.0**7, rel=1e-9)


def test_boundary_conditions_and_waypoint_continuity():
    v0, vf, a0 = np.array([1.0, 0.0, 0.5]), np.array([0.0, -1.0, 0.0]), np.array([0.5, 0.2, -1.0])
    mid = np.array([3.0, 4.0, 2.0])
    ms = MinSnap([START, mid, GOAL], 4.0, v0=v0, vf=vf, a0=a0)
    p, v, a, j = ms.sample(np.array([0.0, 4.0]))
    assert np.abs(p - [START, GOAL]).max() < 1e-9
    assert np.abs(v - [v0, vf]).max() < 1e-9
    assert np.abs(a - [a0, np.zeros(3)]).max() < 1e-9
    assert np.abs(j).max() < 1e-8
    tm = ms.times[1]
    assert np.abs(ms.sample(np.array([tm]))[0][0] - mid).max() < 1e-9
    # Derivatives 0..4 match from both sides of the waypoint (segments evaluated at their own ends).
    c0, c1, tau = ms.coef[0], ms.coef[1], tm
    for q in range(5):
        left = sum(np.prod(range(k - q + 1, k + 1)) * tau ** (k - q) * c0[k] for k in range(q, 10))
        right = np.prod(range(1, q + 1)) * c1[q]
        assert np.abs(left - right).max() < 1e-6 * max(1.0, np.abs(right).max()), q


def test_to_plan_flies_the_polynomial_closely():
    ms = MinSnap([START, GOAL], 3.0)
    plan = ms.to_plan(LIM, nodes=100)
    assert np.abs(plan.r - ms.sample(plan.t)[0]).max() < 2e-3  # FOH error O(Δt² snap)
    assert np.abs(plan.thrust[0] - [0.0, 0.0, LIM.hover_thrust]).max() < 1e-9  # hover at rest


def _electrical_energy(accel, tf: float) -> float:
    """∫ Σ P dt with momentum-theory P = 4 (T/4)^1.5 / sqrt(2ρA) per airframe; sqrt(2ρA) = 1 (ratios only)."""
    t = np.linspace(0.0, tf, 30001)
    thrust = np.linalg.norm(LIM.mass * (accel(t) - LIM.g), axis=1)
    return float(np.trapezoid(4 * (thrust / 4) ** 1.5, t))


@pytest.mark.parametrize(("tf", "at_least"), [(3.0, 0.07), (2.5, 0.13)])
def test_energy_plan_uses_less_electrical_energy_than_minimum_snap(tf, at_least):
    # Both fly the same 9.2 m rest-to-rest move, sampled finely from their exact representations.
    # Measured: 8.6 % less in 3 s, 14.6 % in 2.5 s (the faster, the more min-snap's peaky thrust costs).
    plan = ConvexPlanner(LIM, nodes=60).solve(START, GOAL, tf)
    ms = MinSnap([START, GOAL], tf)
    e_plan = _electrical_energy(lambda t: plan.sample(t)[2], tf)
    e_snap = _electrical_energy(lambda t: ms.sample(t)[2], tf)
    assert 1 - e_plan / e_snap > at_least
