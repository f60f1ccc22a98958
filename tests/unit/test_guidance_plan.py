"""Plan: exact reconstruction of the hold, sampling at controller rate, JSON round trip."""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.polynomial import Polynomial

from quadmj.errors import GuidanceError
from quadmj.guidance import ConvexPlanner, Limits, Plan, Sphere
from quadmj.guidance.plan import PLAN_KEYS

LIM = Limits(mass=0.65, thrust_min=0.0, thrust_max=14.0)
START, GOAL = np.array([0.0, 0.0, 1.0]), np.array([4.0, -2.0, 2.5])


@pytest.fixture(scope="module", params=["foh", "zoh"])
def plan(request) -> Plan:
    return ConvexPlanner(LIM, nodes=40, hold=request.param).solve(START, GOAL, 2.5, v0=[0.5, 0.0, 0.0])


def _integrate_independently(p: Plan) -> tuple[np.ndarray, np.ndarray]:
    """Integrate thrust/mass + g under the stated hold with numpy polynomials, knot by knot from the start."""
    a = p.thrust / p.mass + p.gravity
    r, v = [p.r[0].copy()], [p.v[0].copy()]
    for k in range(p.nodes):
        dt = p.t[k + 1] - p.t[k]
        rk, vk = np.empty(3), np.empty(3)
        for i in range(3):
            slope = (a[k + 1, i] - a[k, i]) / dt if p.hold == "foh" else 0.0
            acc = Polynomial([a[k, i], slope])
            vel = acc.integ(lbnd=0.0, k=v[-1][i])
            pos = vel.integ(lbnd=0.0, k=r[-1][i])
            rk[i], vk[i] = pos(dt), vel(dt)
        r.append(rk)
        v.append(vk)
    return np.array(r), np.array(v)


def test_integrating_thrust_with_the_hold_reproduces_every_knot(plan):
    # The plan's states are what its thrust produces under its hold: r'' = T/m + g, exactly.
    r, v = _integrate_independently(plan)
    assert np.abs(r - plan.r).max() < 1e-6
    assert np.abs(v - plan.v).max() < 1e-6
    # ... and that integration lands on the requested goal at rest.
    assert np.abs(r[-1] - GOAL).max() < 1e-6
    assert np.abs(v[-1]).max() < 1e-6


def test_sample_at_500hz_is_the_exact_hold(plan):
    t = np.arange(0.0, plan.tf, 1 / 500)
    pos, vel, acc, jerk = plan.sample(t)
    # At the knots: the stored states and thrust/mass + g.
    pk, vk, ak, _ = plan.sample(plan.t)
    assert np.abs(pk - plan.r).max() < 1e-9
    assert np.abs(vk - plan.v).max() < 1e-9
    assert np.abs(ak[:-1] - plan.acc[:-1]).max() < 1e-9
    # Kinematic consistency: central differences of position and velocity (exact for cubics up to h^2 jerk').
    h = 1e-5
    p1, v1, _, _ = plan.sample(t + h)
    p0, v0, _, _ = plan.sample(np.maximum(t - h, 0.0))
    inner = (t > h) & (t < plan.tf - h)
    inner &= np.min(np.abs(t[:, None] - plan.t[None, :]), axis=1) > 2 * h  # away from FOH jerk steps
    assert np.abs((p1 - p0)[inner] / (2 * h) - vel[inner]).max() < 1e-6
    assert np.abs((v1 - v0)[inner] / (2 * h) - acc[inner]).max() < 1e-6
    if plan.hold == "zoh":
        assert np.all(jerk == 0.0)
    else:
        # Piecewise-constant jerk equal to the slope of the acceleration between knots.
        k = np.clip(np.searchsorted(plan.t, t, side="right") - 1, 0, plan.nodes - 1)
        slope = (plan.acc[k + 1] - plan.acc[k]) / np.diff(plan.t)[k][:, None]
        assert np.abs(jerk - slope).max() < 1e-9


def test_sample_after_tf_rests_at_goal_with_hover_acceleration(plan):
    pos, vel, acc, jerk = plan.sample(np.array([plan.tf + 0.1, plan.tf + 5.0]))
    assert np.abs(pos - GOAL).max() < 1e-6
    assert np.abs(vel).max() < 1e-6
    assert np.all(acc == 0.0) and np.all(jerk == 0.0)


def test_json_round_trip_has_exactly_the_keys(tmp_path, plan):
    path = tmp_path / "plan.json"
    plan.to_json(path)
    d = json.loads(path.read_text())
    assert tuple(d) == PLAN_KEYS
    back = Plan.from_json(path)
    for key in ("t", "r", "v", "thrust", "sigma", "gravity"):
        assert np.array_equal(getattr(back, key), getattr(plan, key)), key
    assert (back.hold, back.objective, back.tf, back.cost) == (plan.hold, plan.objective, plan.tf, plan.cost)
    t = np.linspace(0, plan.tf, 77)
    assert np.array_equal(back.sample(t)[2], plan.sample(t)[2])


def test_json_obstacles_and_refusals(tmp_path, plan):
    d = plan.to_dict()
    d["obstacles"] = [Sphere((1.0, 2.0, 3.0), 0.5).to_dict()]
    back = Plan.from_dict(d)
    assert back.obstacles == (Sphere((1.0, 2.0, 3.0), 0.5),)
    bad = dict(d, extra=1)
    with pytest.raises(GuidanceError, match="unknown \\['extra'\\]"):
        Plan.from_dict(bad)
    missing = {k: v for k, v in d.items() if k != "thrust"}
    with pytest.raises(GuidanceError, match="missing \\['thrust'\\]"):
        Plan.from_dict(missing)
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(GuidanceError, match="not valid JSON"):
        Plan.from_json(tmp_path / "broken.json")


def test_plan_refuses_nan(plan):
    d = plan.to_dict()
    d["thrust"][3][1] = float("nan")
    with pytest.raises(GuidanceError, match="thrust has non-finite"):
        Plan.from_dict(d)
    with pytest.raises(GuidanceError, match="finite"):
        plan.sample(np.array([0.0, np.nan]))


def test_guidance_needs_no_mujoco():
    # Layering: guidance takes numbers from the plant, never MuJoCo itself (a fresh interpreter checks it).
    import subprocess
    import sys

    code = "import sys, quadmj.guidance, quadmj.guidance.bench; assert 'mujoco' not in sys.modules"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
