"""Re-planning in flight: the energy (or fuel) plan of :mod:`.lcvx` in about a millisecond.

:class:`Replanner` solves exactly the problem of :class:`~quadmj.guidance.lcvx.ConvexPlanner` with the
first-order hold -- same constraints, same objective, same optimum -- from a given position, velocity and
current thrust, and returns the same :class:`~quadmj.guidance.plan.Plan`. What makes it fast:

1. **Condensing.** Under the hold the knot states are linear in the thrusts (``r_N``, ``v_N`` by the exact
   integration of :func:`~quadmj.guidance.plan.propagate`), so the decision variables are the free knots'
   specific thrust and slack only, ``4 (N - 1)`` numbers, and the dynamics become six equality rows (the
   goal's position and velocity). The speed limit and the floor are screened as in ``ConvexPlanner``: they
   are checked on the optimum and, if either is crossed, the full problem is solved by cvxpy.
2. **A banded interior point** (:mod:`.ipm`, compiled): every cone touches at most three consecutive knots,
   so the Newton matrix is banded and its factorization costs ``O(N)``; no canonicalization, no sparse
   bookkeeping, no Python per iteration.

Every solve checks the solver's status, the terminal state of the re-integrated plan, the thrust limits
and the losslessness ``max_k (σ_k - ||T_k||) <= LOSSLESS_RTOL ρ2`` (the relaxation must be tight where
the lossless convexification says it is); when any check fails it falls back to cvxpy + Clarabel
(``ConvexPlanner`` with the same limits), which also gives an infeasible problem its typed
:class:`~quadmj.errors.GuidanceInfeasible` and its explanation. :class:`Replan` says which solver ran
and why.

Frames and units: world, z up; m, m/s, m/s², N, s.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from quadmj.errors import GuidanceError, GuidanceInfeasible
from quadmj.guidance.ipm import STATUS, ipm_solve
from quadmj.guidance.lcvx import (
    DEFAULT_NODES,
    LOSSLESS_RTOL,
    STATE_TOL_M,
    ConvexPlanner,
    Objective,
    check_boundary,
    quadrature_weights,
)
from quadmj.guidance.limits import Limits, as_positive, as_vec3
from quadmj.guidance.plan import Hold, Plan, propagate

__all__ = ["Replanner", "Replan", "Solver", "IPM_TOL", "IPM_MAX_ITER"]

IPM_TOL = 1e-9  # residuals and s'z of the scaled problem (O(1) objective): far below the 1e-6 objective match
IPM_MAX_ITER = 60  # converged solves take 12-25 iterations; more means trouble, and cvxpy decides
# Slack on the thrust limits when checking the fast plan, relative to thrust_max (the solver's own tolerance
# is ~1e-9 of it).
LIMIT_RTOL = 1e-7


class Solver(StrEnum):
    """Which solver produced a :class:`Replan`."""

    IPM = "ipm"  # the compiled banded interior point of quadmj.guidance.ipm
    CLARABEL = "clarabel"  # the fallback: cvxpy + Clarabel (ConvexPlanner)


@dataclass(frozen=True)
class Replan:
    """One re-plan.

    Attributes
    ----------
    plan : Plan
        The plan, knots from ``t = 0`` (the moment of the state it starts from) to ``t_f``.
    solver : Solver
        ``ipm`` (the fast path) or ``clarabel`` (the fallback).
    iterations : int
        Interior-point iterations of the fast path (also when it was not used; 0 if not tried).
    ms : float
        Wall time from the call to the returned plan [ms], fallback included.
    fallback : str
        Why the fast path's answer was not used (empty when ``solver`` is ``ipm``).
    """

    plan: Plan
    solver: Solver
    iterations: int
    ms: float
    fallback: str = ""


class Replanner:
    """The energy (or fuel) plan of ``ConvexPlanner`` (first-order hold), built once for ``nodes``, solved fast.

    Parameters
    ----------
    limits : Limits
        Vehicle limits, typically :meth:`Limits.for_flight` (thrust bounds, tilt, speed, floor, and the thrust
        rate and its change when finite).
    nodes : int
        Intervals N (N+1 knots), >= 2.
    objective : Objective or str
        ``energy`` (default) or ``fuel``. (``fuel`` is often not lossless where ``thrust_min`` binds; the
        check then hands the solve to cvxpy, which raises :class:`~quadmj.errors.GuidanceInaccurate`.)
    warm : bool
        Solve once at construction (fast path and fallback), so that the first re-plan in flight pays
        neither numba's cache load nor cvxpy's canonicalization.

    Notes
    -----
    Boundary conditions match ``ConvexPlanner(limits, nodes, objective, "foh", pin_a0=a0 given)``: with a
    bounded thrust change (``snap_max``) the plan ends in hover, and starts in hover unless ``a0`` is given;
    without it, an unpinned end thrust is free. The fallback planner is that very ``ConvexPlanner``.
    """

    def __init__(
        self,
        limits: Limits,
        nodes: int = DEFAULT_NODES,
        objective: Objective | str = Objective.ENERGY,
        warm: bool = True,
    ) -> None:
        if not isinstance(limits, Limits):
            raise GuidanceError(f"limits must be a Limits, got {type(limits).__name__}")
        if not isinstance(nodes, int | np.integer) or nodes < 2:
            raise GuidanceError(f"nodes must be an integer >= 2, got {nodes!r}")
        try:
            self.objective = Objective(objective)
        except ValueError as exc:
            raise GuidanceError(f"{exc}; the re-planner solves energy or fuel") from exc
        if self.objective is Objective.ACCEL2:
            raise GuidanceError("the re-planner solves energy or fuel, not accel2")
        self.limits, self.nodes = limits, int(nodes)
        N, lim = self.nodes, limits
        self._g0 = lim.g0
        self._scale = lim.mass * lim.g0  # thrust [N] per unit of the scaled variables
        self._snap = math.isfinite(lim.snap_max)
        self._jerk = math.isfinite(lim.jerk_max)
        self._hover = np.array([0.0, 0.0, 1.0])  # scaled hover thrust -g/g0
        self._weights = quadrature_weights(N, Hold.FOH)
        # The velocity and position of the last knot are linear in the knot accelerations:
        # v_N - v_0 = Δt Σ α_k a_k, r_N - r_0 - N Δt v_0 = Δt² Σ β_k a_k (exact under the hold).
        eye = np.eye(N + 1)
        t1 = np.arange(N + 1, dtype=float)
        alpha = np.empty(N + 1)
        beta = np.empty(N + 1)
        for j in range(N + 1):
            r, v = propagate(np.zeros(1), np.zeros(1), eye[j][:, None], t1, Hold.FOH)
            alpha[j], beta[j] = v[-1, 0], r[-1, 0]
        self._alpha, self._beta = alpha / alpha.sum(), beta / beta.sum()
        self._asum, self._bsum = alpha.sum(), beta.sum()
        self._pinned: dict[bool, tuple] = {}
        self._fallback: dict[bool, ConvexPlanner] = {}
        self._last_x: np.ndarray | None = None
        self.last: Replan | None = None
        if warm:
            hover_goal = np.array([0.0, 0.0, 1.0])
            for a0 in (None, np.zeros(3)):
                self.solve((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), a0, hover_goal + (0.3, 0.2, 0.1), 2.0)
                self._planner(a0 is not None).solve(hover_goal, hover_goal + (0.3, 0.2, 0.1), 2.0, a0=a0)

    # -- structure, built once per start pinning ------------------------------------------------

    def _structure(self, pin_a0: bool) -> tuple:
        """Free knots and ball rows for a start that is pinned (or hover / free) -- cached."""
        if pin_a0 in self._pinned:
            return self._pinned[pin_a0]
        N = self.nodes
        fix0 = pin_a0 or self._snap
        fixN = self._snap
        k_lo, k_hi = int(fix0), N - int(fixN)
        nf = k_hi - k_lo + 1
        rows: list[tuple[list[tuple[int, float]], int]] = []  # (terms (knot, coef), kind 0 jerk / 1 snap)
        if self._jerk:
            rows += [([(k + 1, 1.0), (k, -1.0)], 0) for k in range(N)]
        if self._snap:
            rows.append(([(1, 1.0), (0, -1.0)], 1))
            rows += [([(k + 1, 1.0), (k, -2.0), (k - 1, 1.0)], 1) for k in range(1, N)]
            rows.append(([(N - 1, 1.0), (N, -1.0)], 1))
        nb = len(rows)
        bfree = np.full((nb, 3), -1, dtype=np.int64)
        bcoef = np.zeros((nb, 3))
        cfix = np.zeros((nb, 2))  # coefficient of the fixed first / last knot in each row
        kind = np.zeros(nb, dtype=np.int64)
        span = 0
        for i, (terms, kd) in enumerate(rows):
            kind[i] = kd
            ks = [k for k, _ in terms]
            span = max(span, max(ks) - min(ks))
            for j, (k, cf) in enumerate(terms):
                if k_lo <= k <= k_hi:
                    bfree[i, j], bcoef[i, j] = k - k_lo, cf
                elif k == 0:
                    cfix[i, 0] += cf
                else:
                    cfix[i, 1] += cf
        bw = 3 * span + 2  # the thrusts' band once the slacks are eliminated (ipm)
        c = self._weights[k_lo : k_hi + 1] / N  # the objective of lcvx._Core, in the scaled slack
        free = slice(k_lo, k_hi + 1)
        aeq = np.vstack([np.tile(self._alpha[free], (3, 1)), np.tile(self._beta[free], (3, 1))])
        st = (k_lo, k_hi, nf, bfree, bcoef, cfix, kind, bw, np.ascontiguousarray(c), np.ascontiguousarray(aeq))
        self._pinned[pin_a0] = st
        return st

    def _planner(self, pin_a0: bool) -> ConvexPlanner:
        """The cvxpy + Clarabel planner of the same problem (built on first need)."""
        if pin_a0 not in self._fallback:
            self._fallback[pin_a0] = ConvexPlanner(
                self.limits, nodes=self.nodes, objective=self.objective, hold=Hold.FOH, pin_a0=pin_a0
            )
        return self._fallback[pin_a0]

    # -- the solve --------------------------------------------------------------------------------

    def solve(
        self,
        r0: Sequence[float],
        v0: Sequence[float],
        a0: Sequence[float] | None,
        goal: Sequence[float],
        tf: float,
        vf: Sequence[float] = (0.0, 0.0, 0.0),
        warm_start: bool = False,
    ) -> Replan:
        """Plan from position ``r0``, velocity ``v0`` and acceleration ``a0`` to rest-or-``vf`` at ``goal``.

        Parameters
        ----------
        r0, v0 : sequence of float
            (3,) position [m] and velocity [m/s] now, world frame (the estimate, in flight).
        a0 : sequence of float or None
            (3,) acceleration now, ``T/m + g`` [m/s²], world frame: the plan's first knot thrust is
            ``m (a0 - g)``, so the commanded thrust does not jump. None: hover (bounded thrust change) or free.
        goal, vf : sequence of float
            (3,) final position [m] and velocity [m/s], world frame.
        tf : float
            Time to go [s].
        warm_start : bool
            Start the interior point from the last solution's thrusts (same ``nodes``), re-sampled on the new
            knots as if the old plan had been flown for ``t_f,old - t_f``. Off by default: measured, it saves
            no iterations on this problem (module docstring of :mod:`.ipm`).

        Returns
        -------
        Replan

        Raises
        ------
        GuidanceError
            Malformed input.
        GuidanceInfeasible
            No plan meets the limits (diagnosed by the fallback, which says why).
        GuidanceInaccurate
            Neither solver found an accurate, lossless plan.
        """
        t_start = time.perf_counter()
        lim, N, g0 = self.limits, self.nodes, self._g0
        r0, v0 = as_vec3("r0", r0), as_vec3("v0", v0)
        goal, vf = as_vec3("goal", goal), as_vec3("vf", vf)
        a0 = None if a0 is None else as_vec3("a0", a0)
        tf = as_positive("t_f", tf)
        why = check_boundary(lim, r0, goal, v0, vf, a0, None)
        if why:
            raise GuidanceInfeasible(f"{self.objective.value} re-plan is infeasible: {why}")
        pin = a0 is not None
        k_lo, k_hi, nf, bfree, bcoef, cfix, kind, bw, c, aeq = self._structure(pin)
        dt = tf / N
        # Fixed end thrusts (scaled): the start's if pinned, hover where the thrust change is bounded.
        u_first = (a0 - lim.g) / g0 if pin else self._hover
        u_last = self._hover
        # Equality rows: Σ α_k ũ_k = ((v_N - v_0)/Δt - g Σα) / (g0 Σα), and β likewise for the position.
        g = lim.g
        rhs_v = ((vf - v0) / dt - g * self._asum) / (g0 * self._asum)
        rhs_r = ((goal - r0 - N * dt * v0) / dt**2 - g * self._bsum) / (g0 * self._bsum)
        if k_lo == 1:
            rhs_v = rhs_v - self._alpha[0] * u_first
            rhs_r = rhs_r - self._beta[0] * u_first
        if k_hi == N - 1:
            rhs_v = rhs_v - self._alpha[N] * u_last
            rhs_r = rhs_r - self._beta[N] * u_last
        beq = np.concatenate([rhs_v, rhs_r])
        nb = bfree.shape[0]
        bh = np.empty((nb, 4))
        bh[:, 0] = np.where(kind == 0, dt * lim.jerk_max, dt * dt * lim.snap_max) / g0 if nb else 0.0
        bh[:, 1:] = cfix[:, :1] * u_first + cfix[:, 1:] * u_last
        x = self._initial(nf, k_lo, u_first, u_last, tf, warm_start)
        info = np.zeros(6)
        s_max, s_min = lim.thrust_max / self._scale, lim.thrust_min / self._scale
        p = 1.5 if self.objective is Objective.ENERGY else 1.0
        code = ipm_solve(c, p, s_max, s_min, lim.cos_tilt, bfree, bcoef, bh, aeq, beq, bw, x, IPM_MAX_ITER,
                         IPM_TOL, 1, info)  # fmt: skip
        iters = int(info[0])
        reason = "" if code == 0 else f"interior point: {STATUS[code]} after {iters} iterations"
        plan = None
        if not reason:
            plan, reason = self._plan(x, k_lo, k_hi, u_first, u_last, r0, v0, goal, vf, tf, t_start)
        if plan is not None:
            self._last_x = x.copy()
            self._last_tf = tf
            out = Replan(plan=plan, solver=Solver.IPM, iterations=iters, ms=_since(t_start))
        else:
            fb = self._planner(pin).solve(r0, goal, tf, v0, vf, a0=a0)
            out = Replan(plan=fb, solver=Solver.CLARABEL, iterations=iters, ms=_since(t_start), fallback=reason)
        self.last = out
        return out

    def _initial(self, nf: int, k_lo: int, u_first: np.ndarray, u_last: np.ndarray, tf: float, warm: bool):
        """(4 nf,) primal start: the last solution shifted onto the new knots, or a blend of the end thrusts."""
        x = np.empty((nf, 4))
        prev = self._last_x
        if warm and prev is not None and prev.size == 4 * nf:
            # Old knots at t_old = (tf_old - tf) + t_new: interpolate the old thrust there.
            N = self.nodes
            old = prev.reshape(nf, 4)
            t_old = np.linspace(0.0, self._last_tf, N + 1)[k_lo : k_lo + nf]
            t_new = (self._last_tf - tf) + np.linspace(0.0, tf, N + 1)[k_lo : k_lo + nf]
            for i in range(3):
                x[:, i] = np.interp(t_new, t_old, old[:, i])
        else:
            w = np.linspace(0.0, 1.0, nf + 2)[1:-1, None]
            x[:, :3] = (1 - w) * u_first + w * u_last
        lim = self.limits
        lo = lim.thrust_min / self._scale
        x[:, 3] = np.maximum(1.05 * np.linalg.norm(x[:, :3], axis=1), lo) + 0.05
        return x.reshape(-1)

    def _plan(self, x, k_lo, k_hi, u_first, u_last, r0, v0, goal, vf, tf, t_start) -> tuple[Plan | None, str]:
        """The checked plan from the fast solution, or None and why it is refused."""
        lim, N = self.limits, self.nodes
        xv = x.reshape(-1, 4)
        u = np.empty((N + 1, 3))
        s = np.empty(N + 1)
        u[k_lo : k_hi + 1] = xv[:, :3]
        s[k_lo : k_hi + 1] = xv[:, 3]
        if k_lo == 1:
            u[0], s[0] = u_first, np.linalg.norm(u_first)
        if k_hi == N - 1:
            u[N], s[N] = u_last, np.linalg.norm(u_last)
        thrust = self._scale * u
        sigma = self._scale * s
        tn = np.linalg.norm(thrust, axis=1)
        gap = float(np.max(sigma - tn))
        if gap > LOSSLESS_RTOL * lim.thrust_max:
            return None, f"not lossless: σ exceeds ||T|| by {gap:.3g} N"
        slack = LIMIT_RTOL * lim.thrust_max
        if tn.max() > lim.thrust_max + slack or tn.min() < lim.thrust_min - slack:
            return None, "thrust outside its bounds"
        if np.any(thrust[:, 2] < lim.cos_tilt * tn - slack):
            return None, "tilt limit crossed"
        t = np.linspace(0.0, tf, N + 1)
        r, v = propagate(r0, v0, u * self._g0 + lim.g, t, Hold.FOH)
        dev = float(max(np.abs(r[-1] - goal).max(), np.abs(v[-1] - vf).max() * tf))
        if dev > STATE_TOL_M:
            return None, f"final state off by {dev:.3g} m"
        if float(np.linalg.norm(v, axis=1).max()) > lim.speed_max + STATE_TOL_M:
            return None, "speed limit active (screened out of the fast problem)"
        if float(r[:, 2].min()) < lim.z_min - STATE_TOL_M:
            return None, "altitude floor active (screened out of the fast problem)"
        if self.objective is Objective.ENERGY:
            cost = float(tf / N * self._weights @ tn**1.5)
        else:
            cost = float(tf / N * self._weights @ tn)
        plan = Plan(
            t=t, r=r, v=v, thrust=thrust, hold=Hold.FOH.value, sigma=sigma, objective=self.objective.value, tf=tf,
            mass=lim.mass, thrust_min=lim.thrust_min, thrust_max=lim.thrust_max, tilt_max_deg=lim.tilt_max_deg,
            speed_max=lim.speed_max, z_min=lim.z_min, gravity=lim.g, status="optimal", solve_ms=_since(t_start),
            cost=cost, lossless_gap=max(gap, 0.0),
        )  # fmt: skip
        return plan, ""


def _since(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3
