"""Guidance timings, all measured in one run (medians: the machine is shared and noisy)."""

from __future__ import annotations

import statistics
import time

import numpy as np

from quadmj.errors import GuidanceError
from quadmj.guidance.fast import Replanner, Solver
from quadmj.guidance.free_tf import plan_free_tf
from quadmj.guidance.lcvx import ConvexPlanner
from quadmj.guidance.limits import Limits
from quadmj.guidance.naive import naive_energy_plan
from quadmj.guidance.obstacles import Cylinder, Sphere
from quadmj.guidance.scvx import ScvxPlanner

__all__ = ["bench_guidance", "bench_replan", "EXAMPLE_LIMITS"]

# The seed-scale airframe used when no limits are given: 0.65 kg, thrust-to-weight 2.2.
EXAMPLE_LIMITS = Limits(mass=0.65, thrust_min=0.0, thrust_max=14.0)


def _ms(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e3


def bench_guidance(limits: Limits | None = None, repeats: int = 15, seed: int = 0) -> dict:
    """Time the guidance layer; returns medians in ms (and one ratio).

    Keys
    ----
    plan_resolve_ms : re-solve of a built N=100 energy planner with new endpoints, wall time (total).
    plan_solver_ms : Clarabel's own time (``solver_stats.solve_time``) for those re-solves.
    plan_first_ms : build (canonicalization) + first solve of a fresh N=100 planner.
    plan_free_tf_ms : golden-section free-t_f search on a built N=100 planner.
    scvx_ms : fresh SCvx planner (N=30, a sphere and a cylinder) built and solved.
    naive_speedup : median naive (per-knot constraints, rebuilt each time, N=100) / plan_resolve_ms.

    Parameters
    ----------
    limits : Limits, optional
        Vehicle limits; default :data:`EXAMPLE_LIMITS`.
    repeats : int
        Re-solves timed for the median (fewer for the slow items).
    seed : int
        Seed of the endpoint perturbations.
    """
    lim = limits or EXAMPLE_LIMITS
    rng = np.random.default_rng(seed)
    start, goal, tf = np.array([0.0, 0.0, 1.0]), np.array([6.5, 6.5, 1.0]), 3.0

    def ends() -> tuple[np.ndarray, np.ndarray]:
        return start + rng.uniform(-0.5, 0.5, 3), goal + rng.uniform(-0.5, 0.5, 3)

    few = max(3, repeats // 5)
    first = [_ms(lambda: ConvexPlanner(lim, nodes=100).solve(*ends(), tf)) for _ in range(few)]
    planner = ConvexPlanner(lim, nodes=100)
    planner.solve(start, goal, tf)
    resolve, solver = [], []
    for _ in range(repeats):
        resolve.append(_ms(lambda: planner.solve(*ends(), tf)))
        solver.append(planner.last_solver_ms)
    free = [_ms(lambda: plan_free_tf(planner, *ends())) for _ in range(few)]
    obstacles = (Sphere((3.0, 3.0, 1.0), 1.0), Cylinder(5.0, 4.5, 0.6))
    scvx = [_ms(lambda: ScvxPlanner(lim, obstacles, nodes=30).solve(start, goal, 4.0)) for _ in range(few)]
    naive = [_ms(lambda: naive_energy_plan(lim, *ends(), tf, nodes=100)) for _ in range(few)]
    med = statistics.median
    return {
        "plan_resolve_ms": med(resolve),
        "plan_solver_ms": med(solver),
        "plan_first_ms": med(first),
        "plan_free_tf_ms": med(free),
        "scvx_ms": med(scvx),
        "naive_speedup": med(naive) / med(resolve),
    }


def flight_limits() -> Limits:
    """:meth:`Limits.for_flight` of the shipped airframe (imports the plant, hence MuJoCo, only when called)."""
    from quadmj.plant import Plant, default_model_path

    return Limits.for_flight(Plant.from_path(default_model_path()))


def _replan_states(plan, n: int, rng: np.random.Generator, period: float = 0.05, noise: float = 0.01):
    """(r0, v0, a0, j0, tf) every ``period`` seconds along ``plan``.

    Its state there with the velocity off by ``noise`` m/s (an estimate's error), its acceleration and jerk as the
    current thrust and thrust rate, and the time left.
    """
    t = period * np.arange(1, n + 1)
    r, v, a, j = plan.sample(t)
    v = v + rng.normal(0.0, noise, v.shape)
    return [(r[i], v[i], a[i], j[i], plan.tf - t[i]) for i in range(n)]


def bench_replan(limits: Limits | None = None, seeds: int = 3, steps: int = 30) -> dict:
    """Re-planning in flight, fast path against cvxpy + Clarabel on the same states, in one run.

    The states are those of ``quadmj fly convex``'s default move (``(0, 0, 1)`` to ``(9.2, 0, 1)`` in 3 s) at
    20 Hz for its first ``steps`` re-plans, each velocity off by 1 cm/s, over ``seeds`` seeds; every re-plan
    starts from the state, the thrust and the thrust rate there (``a0``, ``j0``) and the fast path is warm
    started from its previous solution, as in flight. Times are end to end: from the call with the state to the
    checked :class:`~quadmj.guidance.plan.Plan`.

    Keys
    ----
    replan_ms_n50, replan_ms_n100 : median fast re-plan (``Replanner.solve``), N = 50 and 100.
    replan_ms_n50_cvxpy, replan_ms_n100_cvxpy : median ``ConvexPlanner.solve`` (pinned start) on the same states.
    replan_speedup_n50, replan_speedup_n100 : the cvxpy median over the fast one.
    replan_fallbacks : fast re-plans that fell back to cvxpy (of ``2 seeds steps``).
    replan_cvxpy_failures : cvxpy + Clarabel solves of those states that raised (reduced accuracy).
    replan_iterations_n100 : median interior-point iterations.
    replan_free_tf_ms : median free-final-time re-plan on the fast path (``Replanner.solve_free_tf``), N = 100.
    replan_free_tf_guess_ms : the same in flight at 20 Hz, bracketing the last optimum (``tf_guess``).
    scvx_replan_ms : median SCvx re-plan around a sphere (N = 30), warm-started from the last plan.

    Parameters
    ----------
    limits : Limits, optional
        Default :func:`flight_limits` (the limits ``fly convex`` plans with).
    seeds, steps : int
        Seeds of the velocity errors, and re-plans per seed.
    """
    lim = limits or flight_limits()
    start, goal, tf = np.array([0.0, 0.0, 1.0]), np.array([9.2, 0.0, 1.0]), 3.0
    out: dict = {}
    fallbacks = failures = 0
    med = statistics.median
    for nodes in (50, 100):
        fast = Replanner(lim, nodes=nodes)
        slow = ConvexPlanner(lim, nodes=nodes, pin_a0=True)
        base = fast.solve(start, np.zeros(3), None, goal, tf).plan
        ms_fast, ms_slow, iters = [], [], []
        for seed in range(seeds):
            rng = np.random.default_rng(seed)
            for r0, v0, a0, j0, left in _replan_states(base, steps, rng):
                t0 = time.perf_counter()
                res = fast.solve(r0, v0, a0, goal, left, j0=j0, warm_start=True)
                ms_fast.append((time.perf_counter() - t0) * 1e3)
                iters.append(res.iterations)
                fallbacks += res.solver is not Solver.IPM
                t0 = time.perf_counter()
                try:
                    slow.solve(r0, goal, left, v0, a0=a0, j0=j0)
                except GuidanceError:
                    failures += 1  # Clarabel at reduced accuracy where the fast path's checks passed
                ms_slow.append((time.perf_counter() - t0) * 1e3)
        out[f"replan_ms_n{nodes}"] = med(ms_fast)
        out[f"replan_ms_n{nodes}_cvxpy"] = med(ms_slow)
        out[f"replan_speedup_n{nodes}"] = med(ms_slow) / med(ms_fast)
        if nodes == 100:
            out["replan_iterations_n100"] = med(iters)
            out["replan_free_tf_ms"] = med(
                _ms(lambda g=g, fast=fast: fast.solve_free_tf(start, np.zeros(3), None, g))
                for g in (goal, goal + (0.0, 0.5, 0.0), goal + (0.0, 0.0, 0.5))
            )
            out["replan_free_tf_guess_ms"] = _free_tf_guess_ms(fast, start, goal)
    out["replan_cvxpy_failures"] = failures
    out["replan_fallbacks"] = fallbacks
    out["scvx_replan_ms"] = _scvx_replan_ms(lim)
    return out


def _free_tf_guess_ms(fast: Replanner, start: np.ndarray, goal: np.ndarray, steps: int = 8) -> float:
    """Median free-t_f re-plan at 20 Hz along its own best plan, each bracketing the last optimum."""
    res = fast.solve_free_tf(start, np.zeros(3), None, goal)
    times = []
    for _ in range(steps):
        r, v, a, j = res.plan.sample(np.array([0.05]))
        t0 = time.perf_counter()
        res = fast.solve_free_tf(r[0], v[0], a[0], goal, j0=j[0], tf_guess=res.tf - 0.05)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def _scvx_replan_ms(lim: Limits, steps: int = 6) -> float:
    """Median SCvx re-plan (a sphere on the path, N = 30) at 10 Hz along its own plan, warm-started.

    As in flight: stopped at the first feasible iterate (``first_feasible``, a real-time iteration).
    """
    zones = (Sphere((4.6, 0.2, 1.0), 0.8),)
    goal = np.array([9.2, 0.0, 1.0])
    scvx = ScvxPlanner(lim, zones, nodes=30, pin_a0=True)
    plan = scvx.solve((0.0, 0.0, 1.0), goal, 3.5, a0=np.zeros(3))
    rng = np.random.default_rng(0)
    times = []
    for r0, v0, a0, j0, left in _replan_states(plan, steps, rng, period=0.1, noise=0.02):
        t0 = time.perf_counter()
        plan = scvx.solve(r0, goal, left, v0, a0=a0, j0=j0, guess=plan, first_feasible=True)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)
