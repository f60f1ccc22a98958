"""Free final time: golden-section search over ``t_f`` on a planner built once.

The seed's Problems 1 and 2 optimize over ``t_f`` too.
Each evaluation re-solves the same DPP problem with new Δt parameters (see :mod:`quadmj.guidance.lcvx`),
so the search costs one solve per point and no canonicalization. The bracket comes from the limits:

- lower: :func:`~quadmj.guidance.limits.min_time_bound` (bang-bang along the move, a relaxation);
- upper: with ``Σ_k w_k Δt T_z,k = m (v_N,z - v_0,z + g t_f)`` (exact for both holds) and ``T_z >= 0``,
  Jensen's inequality gives ``cost(t_f) >= φ(t_f)``: ``φ = m^1.5 t_f^-0.5 (g t_f + Δv_z)^1.5`` for the
  energy objective and ``φ = m (g t_f + Δv_z)`` for fuel. The optimum cannot lie where ``φ`` exceeds the
  cost of a feasible probe, so ``t_hi`` solves ``φ(t_hi) = cost(t_probe)``.

Infeasible evaluations count as ``+inf``; ties move the bracket right, which is where feasibility lies.
Once three finite points bracket the optimum, successive parabolic interpolation replaces the golden steps
(the cost is smooth there); if the golden phase ends first (the bracket narrower than ``rtol``), one last
solve at the vertex of the parabola through the best point and its neighbours sharpens the optimum. The
best plan evaluated is returned.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadmj.errors import GuidanceError, GuidanceInfeasible
from quadmj.guidance.limits import Limits, as_vec3, min_time_bound
from quadmj.guidance.plan import Plan

__all__ = ["FreeTfResult", "plan_free_tf", "cost_lower_bound", "curve_array", "GOLDEN"]

GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0  # 0.618...


@dataclass(frozen=True)
class FreeTfResult:
    """Outcome of the free-final-time search.

    Attributes
    ----------
    plan : Plan
        The best plan found.
    curve : tuple of (float, float)
        Every evaluated ``(t_f [s], cost)``, sorted by ``t_f``; ``inf`` marks an infeasible ``t_f``.
    bounds : tuple of float
        The bracket ``(t_lo, t_hi)`` [s] the search started from.
    solve_ms : float
        Total wall time of all evaluations, infeasible ones included [ms].
    """

    plan: Plan
    curve: tuple[tuple[float, float], ...]
    bounds: tuple[float, float]
    solve_ms: float

    @property
    def tf(self) -> float:
        """Best final time [s]."""
        return self.plan.tf


def cost_lower_bound(objective: str, limits: Limits, dvz: float, tf: float) -> float:
    """``φ(t_f)``: a lower bound on the cost of any feasible plan in ``tf`` seconds (module docstring).

    Parameters
    ----------
    objective : str
        ``energy`` [N^1.5 s], or ``fuel`` / ``seed-fuel`` [N s].
    limits : Limits
        Mass and gravity are used.
    dvz : float
        ``v_N,z - v_0,z`` [m/s].
    tf : float
        Final time [s].
    """
    impulse = limits.mass * (limits.g0 * tf + dvz)  # Σ w Δt T_z [N s]
    if impulse <= 0:
        return 0.0
    if objective == "energy":
        return tf * (impulse / tf) ** 1.5
    return impulse


def _upper_bound(objective: str, limits: Limits, dvz: float, t_probe: float, cost_probe: float) -> float:
    """Largest ``t`` with ``φ(t) <= cost_probe`` (φ increases beyond ``max(0, Δv_z/2g)``)."""
    lo, hi = t_probe, 2.0 * t_probe
    while cost_lower_bound(objective, limits, dvz, hi) <= cost_probe:
        lo, hi = hi, 2.0 * hi
        if hi > 1e6:
            raise GuidanceError("free t_f: the cost does not grow with t_f; give t_f explicitly")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if cost_lower_bound(objective, limits, dvz, mid) <= cost_probe:
            lo = mid
        else:
            hi = mid
    return hi


def plan_free_tf(
    planner: Any,
    start: Sequence[float],
    goal: Sequence[float],
    v0: Sequence[float] = (0.0, 0.0, 0.0),
    vf: Sequence[float] = (0.0, 0.0, 0.0),
    rtol: float = 0.04,
    max_evals: int = 30,
    bracket: tuple[float, float] | None = None,
) -> FreeTfResult:
    """Minimize the planner's cost over ``t_f`` by golden-section search.

    Parameters
    ----------
    planner : ConvexPlanner, SeedFuelPlanner or ScvxPlanner
        Any planner with ``limits``, ``objective`` and ``solve(start, goal, tf, v0, vf, explain) -> Plan``.
        Objectives: ``energy``, ``fuel``, ``seed-fuel`` (``accel2`` decreases forever with ``t_f``).
    start, goal, v0, vf : sequence of float
        (3,) boundary conditions, world frame [m, m/s].
    rtol : float
        Stop the golden-section phase when the bracket is narrower than ``rtol`` times its midpoint.
        Near the optimum the cost is flat (quadratic in ``t_f``): 4 % in ``t_f`` is ~0.1 % in cost, and the
        parabolic step narrows it further.
    max_evals : int
        Cap on the number of solves.
    bracket : tuple of float, optional
        ``(lo, hi)`` [s] to search instead of the bounds of the module docstring (``lo`` is raised to the
        minimum-time bound): a re-plan in flight brackets the last optimum. If no point in it is feasible, or
        the best is the first or last point evaluated (the optimum may lie outside), :class:`GuidanceInfeasible`
        is raised so the caller can search the full bracket.

    Returns
    -------
    FreeTfResult
    """
    objective = str(getattr(planner.objective, "value", planner.objective))
    if objective not in ("energy", "fuel", "seed-fuel"):
        raise GuidanceError(
            f"free t_f needs an objective that grows with t_f (energy, fuel, seed-fuel), not {objective}"
        )
    if not (0 < rtol < 1):
        raise GuidanceError(f"rtol must be in (0, 1), got {rtol}")
    lim: Limits = planner.limits
    a, b, va, vb = as_vec3("start", start), as_vec3("goal", goal), as_vec3("v0", v0), as_vec3("vf", vf)
    t_lo = min_time_bound(lim, a, b, va, vb)
    if t_lo <= 0:
        raise GuidanceError("free t_f: start and goal coincide with equal velocities; the optimum is t_f -> 0")
    plans: dict[float, Plan] = {}
    costs: dict[float, float] = {}
    total_ms = 0.0

    def cost(tf: float) -> float:
        nonlocal total_ms
        if tf in costs:
            return costs[tf]
        t0 = time.perf_counter()
        try:
            p = planner.solve(a, b, tf, va, vb, explain=False)
        except GuidanceInfeasible:
            costs[tf] = math.inf
            return math.inf
        finally:
            total_ms += (time.perf_counter() - t0) * 1e3
        plans[tf], costs[tf] = p, p.cost
        return p.cost

    if bracket is not None:
        lo, hi = max(float(bracket[0]), t_lo), float(bracket[1])
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise GuidanceError(f"free t_f: bracket must be finite with lo < hi (above {t_lo:.4g} s), got {bracket}")
        best = _golden(cost, costs, lo, hi, rtol, max_evals)
        ts = sorted(costs)
        # Bracketed: a costlier (or infeasible) point evaluated on each side of the best, so by unimodality the
        # optimum lies between them; a best at either end of what was evaluated may hide one beyond.
        if best is None or best in (ts[0], ts[-1]):
            raise GuidanceInfeasible(f"free t_f: no bracketed optimum in [{lo:.4g}, {hi:.4g}] s")
        return FreeTfResult(plan=plans[best], curve=tuple(sorted(costs.items())), bounds=(lo, hi), solve_ms=total_ms)
    # A feasible probe: the cheapest t_f grows from the bound by 1.5x until the solver agrees.
    t_probe = 1.5 * t_lo
    for _ in range(8):
        if math.isfinite(cost(t_probe)):
            break
        t_probe *= 1.6
    else:
        raise GuidanceInfeasible(
            f"free t_f: no feasible t_f up to {t_probe:.3g} s (lower bound {t_lo:.3g} s) with {lim.describe()}"
        )
    dvz = float(vb[2] - va[2])
    t_hi = max(_upper_bound(objective, lim, dvz, t_probe, costs[t_probe]), t_probe)
    _golden(cost, costs, t_lo, t_hi, rtol, max_evals, probe=t_probe)
    best = min(plans, key=lambda t: costs[t])
    curve = tuple(sorted(costs.items()))
    return FreeTfResult(plan=plans[best], curve=curve, bounds=(t_lo, t_hi), solve_ms=total_ms)


def _golden(cost, costs: dict[float, float], lo: float, hi: float, rtol: float, max_evals: int,
            probe: float | None = None) -> float | None:  # fmt: skip
    """Golden-section search of ``cost`` on ``[lo, hi]``, then parabolic steps; the best feasible ``t_f`` seen.

    The golden phase runs until the optimum is bracketed by finite points, then successive parabolic
    interpolation takes over (the cost is smooth there). ``probe``, an already evaluated point, replaces an
    interior point when it sits near one (saves a solve). The parabolic phase starts once three evaluated points
    ``a < b < c`` are finite with ``f(b)`` the least: each step solves at the vertex of their parabola and keeps
    the three points around the best, until the vertex moves by less than ``rtol / 4`` of ``t_f`` or the bracket
    is narrower than ``rtol`` (measured on the bench's N = 100 moves: 8 solves instead of 11, the same optimum).
    """
    c = hi - GOLDEN * (hi - lo)
    d = lo + GOLDEN * (hi - lo)
    if probe is not None:
        if abs(probe - d) <= 0.05 * (hi - lo):
            d = probe
        elif abs(probe - c) <= 0.05 * (hi - lo):
            c = probe
    fc, fd = cost(c), cost(d)
    while hi - lo > rtol * 0.5 * (hi + lo) and len(costs) < max_evals:
        if _bracket(costs, lo, hi) is not None:
            _parabolic(cost, costs, lo, hi, rtol, max_evals)
            break
        # Keep the better interior point; its mirror in the shrunk bracket is the next probe
        # (exactly the golden point when the pair is golden).
        if fc < fd:
            hi, keep, fkeep = d, c, fc
        else:
            # Ties (both infeasible) move right, towards feasibility.
            lo, keep, fkeep = c, d, fd
        new = lo + hi - keep
        fnew = cost(new)
        (c, fc), (d, fd) = sorted([(keep, fkeep), (new, fnew)])
    else:
        _parabolic_step(costs, cost, lo, hi)
    feasible = [t for t, f in costs.items() if math.isfinite(f)]
    return min(feasible, key=costs.__getitem__) if feasible else None


def _bracket(costs: dict[float, float], lo: float, hi: float) -> tuple[float, float, float] | None:
    """The best evaluated point in ``[lo, hi]`` and its two neighbours when all three are finite and it is least."""
    pts = sorted(t for t in costs if lo <= t <= hi)
    if len(pts) < 3:
        return None
    k = min(range(len(pts)), key=lambda i: costs[pts[i]])
    if k == 0 or k == len(pts) - 1:
        return None
    a, b, c = pts[k - 1], pts[k], pts[k + 1]
    if not all(math.isfinite(costs[t]) for t in (a, b, c)):
        return None
    return a, b, c


def _parabolic(cost, costs: dict[float, float], lo: float, hi: float, rtol: float, max_evals: int) -> None:
    """Successive parabolic interpolation from a finite bracket (see :func:`_golden`)."""
    while len(costs) < max_evals:
        br = _bracket(costs, lo, hi)
        if br is None:
            return
        a, b, c = br
        if c - a <= rtol * b:
            return
        x = _vertex(a, b, c, costs[a], costs[b], costs[c])
        if x is None or not (a < x < c) or x in costs:
            return
        cost(x)
        if abs(x - b) < 0.25 * rtol * b:
            return


def _vertex(a: float, b: float, c: float, fa: float, fb: float, fc: float) -> float | None:
    """The vertex of the parabola through ``(a, fa), (b, fb), (c, fc)``, ``a < b < c``; None unless it is convex.

    The denominator is negative exactly when the parabola opens upward (``f(b)`` below the chord).
    """
    den = (b - a) * (fb - fc) - (b - c) * (fb - fa)
    if den >= 0:
        return None
    return b - 0.5 * ((b - a) ** 2 * (fb - fc) - (b - c) ** 2 * (fb - fa)) / den


def _parabolic_step(costs: dict[float, float], cost, lo: float, hi: float) -> None:
    """One evaluation at the vertex of the parabola through the best point and its two neighbours."""
    pts = sorted((t, f) for t, f in costs.items() if math.isfinite(f))
    if len(pts) < 3:  # no interior best to fit (none at all when every point was infeasible)
        return
    k = min(range(len(pts)), key=lambda i: pts[i][1])
    if k == 0 or k == len(pts) - 1:
        return
    (a, fa), (b, fb), (c, fc) = pts[k - 1], pts[k], pts[k + 1]
    x = _vertex(a, b, c, fa, fb, fc)
    if x is not None and max(a, lo) < x < min(c, hi) and abs(x - b) > 1e-3 * b:
        cost(x)


def curve_array(result: FreeTfResult) -> np.ndarray:
    """(n, 2) array of the evaluated ``(t_f, cost)`` pairs."""
    return np.array(result.curve, dtype=float)
