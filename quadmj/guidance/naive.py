"""Benchmark baseline: the energy problem of :mod:`quadmj.guidance.lcvx` written the naive way.

One Python constraint per knot, constants baked in, rebuilt and canonicalized on every call, no
screening -- how the seed's CVX script is structured. Same constraints, objective, hold (FOH) and solver
options as :class:`~quadmj.guidance.lcvx.ConvexPlanner`, so both return the same plan; only for
:func:`quadmj.guidance.bench.bench_guidance`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import cvxpy as cp
import numpy as np

from quadmj.errors import GuidanceInfeasible
from quadmj.guidance.lcvx import FAST_OPTS, quadrature_weights
from quadmj.guidance.limits import Limits, as_positive, as_vec3
from quadmj.guidance.plan import Hold, Plan, propagate

__all__ = ["naive_energy_plan"]


def naive_energy_plan(
    limits: Limits,
    start: Sequence[float],
    goal: Sequence[float],
    tf: float,
    v0: Sequence[float] = (0.0, 0.0, 0.0),
    vf: Sequence[float] = (0.0, 0.0, 0.0),
    nodes: int = 50,
) -> Plan:
    """Build and solve the FOH energy problem with per-knot constraints (world frame, SI units)."""
    a, b, va, vb = as_vec3("start", start), as_vec3("goal", goal), as_vec3("v0", v0), as_vec3("vf", vf)
    tf = as_positive("t_f", tf)
    t0 = time.perf_counter()
    lim, N = limits, nodes
    m, g, dt = lim.mass, lim.g, tf / N
    r = cp.Variable((N + 1, 3))
    v = cp.Variable((N + 1, 3))
    u = cp.Variable((N + 1, 3))
    s = cp.Variable(N + 1)
    cons = [r[0] == a, v[0] == va, r[N] == b, v[N] == vb]
    for k in range(N):
        cons.append(v[k + 1] == v[k] + dt / 2 * (u[k] + u[k + 1]) + dt * g)
        cons.append(r[k + 1] == r[k] + dt * v[k] + dt**2 / 3 * u[k] + dt**2 / 6 * u[k + 1] + dt**2 / 2 * g)
    for k in range(N + 1):
        cons += [
            cp.norm(u[k]) <= s[k],
            s[k] <= lim.thrust_max / m,
            u[k, 2] >= lim.cos_tilt * s[k],
            cp.norm(v[k]) <= lim.speed_max,
            r[k, 2] >= lim.z_min,
        ]
        if lim.thrust_min > 0:
            cons.append(s[k] >= lim.thrust_min / m)
    w = quadrature_weights(N, Hold.FOH)
    cost = sum(w[k] * cp.power(s[k] / lim.g0, 1.5) for k in range(N + 1)) / N
    problem = cp.Problem(cp.Minimize(cost), cons)
    problem.solve(**FAST_OPTS)
    if problem.status != cp.OPTIMAL:
        raise GuidanceInfeasible(f"naive energy plan: solver status {problem.status}")
    ms = (time.perf_counter() - t0) * 1e3
    thrust = m * np.asarray(u.value)
    t = np.linspace(0.0, tf, N + 1)
    rr, vv = propagate(a, va, thrust / m + g, t, Hold.FOH)
    tn = np.linalg.norm(thrust, axis=1)
    return Plan(
        t=t, r=rr, v=vv, thrust=thrust, hold=Hold.FOH.value, sigma=m * np.asarray(s.value), objective="energy",
        tf=tf, mass=m, thrust_min=lim.thrust_min, thrust_max=lim.thrust_max, tilt_max_deg=lim.tilt_max_deg,
        speed_max=lim.speed_max, z_min=lim.z_min, gravity=g, status=str(problem.status), solve_ms=ms,
        cost=float(dt * w @ tn**1.5), lossless_gap=max(float(np.max(m * s.value - tn)), 0.0),
    )  # fmt: skip
