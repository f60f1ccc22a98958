"""Guidance timings, all measured in one run (medians: the machine is shared and noisy)."""

from __future__ import annotations

import statistics
import time

import numpy as np

from quadmj.guidance.free_tf import plan_free_tf
from quadmj.guidance.lcvx import ConvexPlanner
from quadmj.guidance.limits import Limits
from quadmj.guidance.naive import naive_energy_plan
from quadmj.guidance.obstacles import Cylinder, Sphere
from quadmj.guidance.scvx import ScvxPlanner

__all__ = ["bench_guidance", "EXAMPLE_LIMITS"]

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
