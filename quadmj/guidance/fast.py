"""Re-planning in flight: the energy (or fuel) plan of :mod:`.lcvx` in about a millisecond.

:class:`Replanner` solves exactly the problem of :class:`~quadmj.guidance.lcvx.ConvexPlanner` with the
first-order hold -- same constraints, same objective, same optimum -- from a given position, velocity and
current thrust, and returns the same :class:`~quadmj.guidance.plan.Plan`. What makes it fast:

1. **Condensing.** Under the hold the knot states are linear in the thrusts (``r_N``, ``v_N`` by the exact
   integration of :func:`~quadmj.guidance.plan.propagate`), so the decision variables are the free knots'
   specific thrust and slack only (``4 (N - 1)`` numbers with both end thrusts fixed), and the dynamics become
   six equality rows (the goal's position and velocity). The speed limit and the floor are screened as in
   ``ConvexPlanner``: they are checked on the optimum and, if either is crossed, cvxpy solves the full problem.
2. **A banded interior point** (:mod:`.ipm`, compiled): every cone touches at most three consecutive knots,
   so the Newton matrix is banded and its factorization costs ``O(N)``; no canonicalization, no sparse
   bookkeeping, no Python per iteration.
3. **Warm start** (optional): the last solution, re-sampled after the elapsed time, starts the next solve.

In flight the start is the estimate's position and velocity, the commanded thrust (``a0``: the first knot, so
the command does not jump) and its rate (``j0``: the thrust-change row continues from it; from rest, a tight
shrinking-horizon re-plan turned infeasible within a second). Measured (README, "Re-planning in flight"):
about 0.7-0.9 ms at N = 50 and 1.4-1.9 ms at N = 100 end to end, 10-17x faster than cvxpy + Clarabel on the
same states in the same run, the same optimum to ~1e-9.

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
from typing import NamedTuple

import numpy as np

from quadmj.errors import GuidanceError, GuidanceInfeasible
from quadmj.guidance.free_tf import FreeTfResult, plan_free_tf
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
from quadmj.jitcache import njit

__all__ = ["Replanner", "Replan", "Solver", "IPM_TOL", "IPM_MAX_ITER"]

IPM_TOL = 1e-8  # residuals, and s'z relative to the objective (scaled to O(1)): 100x below the 1e-6 asked
IPM_MAX_ITER = 60  # converged solves take 8-16 iterations (infeasible ones stop at ~12); more means trouble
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
        # One integration with the unit accelerations of every knot as columns gives all the coefficients.
        r, v = propagate(np.zeros(N + 1), np.zeros(N + 1), np.eye(N + 1), np.arange(N + 1, dtype=float), Hold.FOH)
        alpha, beta = v[-1].copy(), r[-1].copy()
        self._alpha, self._beta = alpha / alpha.sum(), beta / beta.sum()
        self._asum, self._bsum = alpha.sum(), beta.sum()
        self._pinned: dict[bool, _Structure] = {}
        self._fallback: dict[bool, ConvexPlanner] = {}
        self._p = 1.5 if self.objective is Objective.ENERGY else 1.0  # objective exponent
        self._last_x: dict[bool, tuple[np.ndarray, float]] = {}  # last fast solution and its t_f, per pinning
        self.last: Replan | None = None
        if warm:
            hover_goal = np.array([0.0, 0.0, 1.0])
            for a0 in (None, np.zeros(3)):
                self.solve((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), a0, hover_goal + (0.3, 0.2, 0.1), 2.0)
                self._planner(a0 is not None).solve(hover_goal, hover_goal + (0.3, 0.2, 0.1), 2.0, a0=a0)

    # -- structure, built once per start pinning ------------------------------------------------

    def _structure(self, pin_a0: bool) -> _Structure:
        """Free knots and ball rows for a start that is pinned (or hover / free) -- cached."""
        if pin_a0 in self._pinned:
            return self._pinned[pin_a0]
        N = self.nodes
        key = (N, bool(pin_a0), self._snap, self._jerk)
        shared = _STRUCTURES.get(key)  # a function of these alone: shared by re-planners of the same shape
        if shared is not None:
            self._pinned[pin_a0] = shared
            return shared
        k_lo, k_hi = int(pin_a0 or self._snap), N - int(self._snap)
        rows: list[tuple[list[tuple[int, float]], int]] = []  # (terms (knot, coef), kind 0 jerk / 1 snap)
        if self._jerk:
            rows += [([(k + 1, 1.0), (k, -1.0)], 0) for k in range(N)]
        j0_row = len(rows) if (self._snap and pin_a0) else -1  # the row that continues the current thrust rate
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
                else:
                    cfix[i, 0 if k == 0 else 1] += cf
        free = slice(k_lo, k_hi + 1)
        st = _Structure(
            k_lo=k_lo, k_hi=k_hi, bfree=bfree, bcoef=bcoef, cfix=cfix, kind=kind, j0_row=j0_row,
            bw=3 * span + 2,  # the thrusts' band once the slacks are eliminated (ipm)
            c=np.ascontiguousarray(self._weights[free] / N),  # the objective of lcvx._Core, in the scaled slack
            aeq=np.ascontiguousarray(np.vstack([np.tile(a[free], (3, 1)) for a in (self._alpha, self._beta)])),
        )  # fmt: skip
        self._pinned[pin_a0] = _STRUCTURES[key] = st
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
        j0: Sequence[float] | None = None,
        warm_start: bool = False,
        fallback: bool = True,
        explain: bool = True,
    ) -> Replan:
        """Plan from position ``r0``, velocity ``v0`` and acceleration ``a0`` to ``goal`` at ``vf`` in ``tf``.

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
        j0 : sequence of float, optional
            (3,) rate of ``a0`` now [m/s³], world frame, with ``a0`` given: the bounded thrust change continues
            from it instead of from rest (``ConvexPlanner.solve``'s ``j0``). None: rest.
        warm_start : bool
            Start the interior point from the last fast solution's thrusts (same start pinning), re-sampled on
            the new knots as if the old plan had been flown for ``t_f,old - t_f`` (a shrinking horizon).
            Measured along a re-planned flight it saves 1-2 of ~11 iterations.
        fallback : bool
            When the fast path's answer fails a check, solve with cvxpy + Clarabel (default). False raises
            :class:`~quadmj.errors.GuidanceInfeasible` naming the failed check instead: a search over ``t_f``
            (:meth:`solve_free_tf`) treats such a point as infeasible.
        explain : bool
            Let the fallback diagnose an infeasible problem (may cost one more solve at a longer ``t_f``).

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
        lim, N = self.limits, self.nodes
        r0, v0 = as_vec3("r0", r0), as_vec3("v0", v0)
        goal, vf = as_vec3("goal", goal), as_vec3("vf", vf)
        a0 = None if a0 is None else as_vec3("a0", a0)
        tf = as_positive("t_f", tf)
        if j0 is not None and a0 is None:
            raise GuidanceError("j0 continues the thrust rate of a given a0: pass a0 too")
        rate = np.zeros(3) if j0 is None else as_vec3("j0", j0)
        why = check_boundary(lim, r0, goal, v0, vf, a0, None)
        if why:
            raise GuidanceInfeasible(f"{self.objective.value} re-plan is infeasible: {why}")
        pin = a0 is not None
        st = self._structure(pin)
        # Fixed end thrusts (scaled): the start's if pinned, hover where the thrust change is bounded.
        u_first = (a0 - lim.g) / self._g0 if pin else self._hover
        prev = self._last_x.get(pin) if warm_start else None
        beq, bh, x = _prepare(
            st.k_lo, st.k_hi, st.cfix, st.kind, st.j0_row, N, tf, r0, v0, goal, vf, u_first, self._hover, rate,
            self._g0, lim.jerk_max, lim.snap_max, lim.thrust_min / self._scale, self._alpha, self._beta,
            self._asum, self._bsum, np.empty(0) if prev is None else prev[0], 0.0 if prev is None else prev[1],
        )  # fmt: skip
        info = np.zeros(6)
        code = ipm_solve(st.c, self._p, lim.thrust_max / self._scale, lim.thrust_min / self._scale, lim.cos_tilt,
                         st.bfree, st.bcoef, bh, st.aeq, beq, st.bw, x, IPM_MAX_ITER, IPM_TOL, 1, info)  # fmt: skip
        iters = int(info[0])
        plan, reason = None, f"interior point: {STATUS[code]} after {iters} iterations"
        if code == 0:
            plan, reason = self._plan(x, st, u_first, r0, v0, goal, vf, tf, t_start)
        if plan is not None:
            self._last_x[pin] = (x, tf)
            out = Replan(plan=plan, solver=Solver.IPM, iterations=iters, ms=_since(t_start))
        elif not fallback:
            raise GuidanceInfeasible(f"the fast re-planner found no plan in t_f = {tf:.4g} s ({reason})")
        else:
            fb = self._planner(pin).solve(r0, goal, tf, v0, vf, a0=a0, explain=explain,
                                          j0=None if j0 is None else rate)  # fmt: skip
            out = Replan(plan=fb, solver=Solver.CLARABEL, iterations=iters, ms=_since(t_start), fallback=reason)
        self.last = out
        return out

    def solve_free_tf(
        self,
        r0: Sequence[float],
        v0: Sequence[float],
        a0: Sequence[float] | None,
        goal: Sequence[float],
        vf: Sequence[float] = (0.0, 0.0, 0.0),
        j0: Sequence[float] | None = None,
        rtol: float = 0.04,
        tf_guess: float | None = None,
    ) -> FreeTfResult:
        """The best ``t_f`` too: :func:`~quadmj.guidance.free_tf.plan_free_tf` with every evaluation on the fast path.

        A ``t_f`` where the fast path finds no checked plan counts as infeasible in the search (no fallback
        per point: the search only needs to know where plans are). If the fast search finds none at all, the
        same search runs on cvxpy + Clarabel, which finds the plan or raises the diagnosed
        :class:`~quadmj.errors.GuidanceInfeasible`.

        Parameters
        ----------
        r0, v0, a0, goal, vf, j0
            As :meth:`solve` (world frame; m, m/s, m/s², m/s³).
        rtol : float
            The golden-section search's relative bracket width (see ``plan_free_tf``).
        tf_guess : float, optional
            Where the optimum was last time [s] (in flight: the last free-t_f plan's minus the time flown):
            the search brackets ``[0.9, 1.12]`` times it first, and the full bracket only if the optimum is
            not inside.

        Returns
        -------
        FreeTfResult
        """
        fixed = _FixedStart(self, a0, j0)
        if tf_guess is not None:
            guess = as_positive("tf_guess", tf_guess)
            try:
                return plan_free_tf(fixed, r0, goal, v0, vf, rtol=rtol, bracket=(0.9 * guess, 1.12 * guess))
            except GuidanceInfeasible:
                pass
        try:
            return plan_free_tf(fixed, r0, goal, v0, vf, rtol=rtol)
        except GuidanceInfeasible:
            slow = self._planner(a0 is not None)
            return plan_free_tf(_FixedStart(slow, a0, j0), r0, goal, v0, vf, rtol=rtol)

    def _plan(self, x, st: _Structure, u_first, r0, v0, goal, vf, tf, t_start) -> tuple[Plan | None, str]:
        """The checked plan from the fast solution, or None and why it is refused."""
        lim, N = self.limits, self.nodes
        t = np.linspace(0.0, tf, N + 1)
        thrust, sigma, r, v, stats = _finish(x, st.k_lo, st.k_hi, u_first, self._hover, self._scale, lim.g, r0, v0,
                                             t, lim.cos_tilt, self._weights, self._p)  # fmt: skip
        gap, tn_max, tn_min, tilt, speed, z_low, cost = stats
        if gap > LOSSLESS_RTOL * lim.thrust_max:
            return None, f"not lossless: σ exceeds ||T|| by {gap:.3g} N"
        slack = LIMIT_RTOL * lim.thrust_max
        if tn_max > lim.thrust_max + slack or tn_min < lim.thrust_min - slack:
            return None, "thrust outside its bounds"
        if tilt > slack:
            return None, "tilt limit crossed"
        dev = float(max(np.abs(r[-1] - goal).max(), np.abs(v[-1] - vf).max() * tf))
        if dev > STATE_TOL_M:
            return None, f"final state off by {dev:.3g} m"
        if speed > lim.speed_max + STATE_TOL_M:
            return None, "speed limit active (screened out of the fast problem)"
        if z_low < lim.z_min - STATE_TOL_M:
            return None, "altitude floor active (screened out of the fast problem)"
        plan = Plan(
            t=t, r=r, v=v, thrust=thrust, hold=Hold.FOH.value, sigma=sigma, objective=self.objective.value, tf=tf,
            mass=lim.mass, thrust_min=lim.thrust_min, thrust_max=lim.thrust_max, tilt_max_deg=lim.tilt_max_deg,
            speed_max=lim.speed_max, z_min=lim.z_min, gravity=lim.g, status="optimal", solve_ms=_since(t_start),
            cost=cost, lossless_gap=max(gap, 0.0),
        )  # fmt: skip
        return plan, ""


class _FixedStart:
    """``plan_free_tf``'s planner interface (``solve(start, goal, tf, v0, vf, explain)``) for one start thrust."""

    def __init__(self, planner: Replanner | ConvexPlanner, a0, j0) -> None:
        self.planner, self.a0, self.j0 = planner, a0, j0
        self.limits, self.objective = planner.limits, planner.objective

    def solve(self, start, goal, tf, v0, vf, explain: bool = True) -> Plan:
        if isinstance(self.planner, Replanner):
            out = self.planner.solve(start, v0, self.a0, goal, tf, vf, j0=self.j0, fallback=False)
            return out.plan
        return self.planner.solve(start, goal, tf, v0, vf, a0=self.a0, explain=explain, j0=self.j0)


# Structures by (nodes, start pinned, thrust change bounded, thrust rate bounded); never written once built.
_STRUCTURES: dict[tuple[int, bool, bool, bool], _Structure] = {}


class _Structure(NamedTuple):
    """What a start pinning fixes: free knots ``k_lo..k_hi``, the ball rows (:mod:`.ipm`), the objective."""

    k_lo: int
    k_hi: int
    bfree: np.ndarray  # (nb, 3) free-knot index of each ball row's terms, -1 for none or a fixed knot
    bcoef: np.ndarray  # (nb, 3) their coefficients
    cfix: np.ndarray  # (nb, 2) coefficients of the fixed first / last knot
    kind: np.ndarray  # (nb,) 0 thrust-rate row, 1 thrust-change row
    j0_row: int  # the first thrust-change row when the start is pinned (it carries Δt j0), else -1
    bw: int  # half-bandwidth of the Newton matrix
    c: np.ndarray  # (nf,) objective weights of the free slacks
    aeq: np.ndarray  # (6, nf) equality rows


@njit
def _prepare(k_lo, k_hi, cfix, kind, j0_row, N, tf, r0, v0, goal, vf, u_first, u_last, j0, g0, jerk_max, snap_max,
             s_min, alpha, beta, asum, bsum, prev, tf_prev):  # fmt: skip
    """The solve's data: equality right-hand side ``beq`` (6,), ball constants ``bh`` (nb, 4), primal start ``x``.

    Equality rows (gravity along -z): ``Σ α_k ũ_k = ((v_N - v_0)/Δt + g0 Σα e_z) / (g0 Σα)`` and the same with
    ``β`` for ``(r_N - r_0 - N Δt v_0)/Δt²``, fixed knots moved to the right. The start is the previous
    solution ``prev`` (4 nf,) re-sampled at ``t + tf_prev - tf`` when given, else a blend of the end thrusts,
    with the slack 5 % above the thrust's norm (and above ``s_min``).
    """
    dt = tf / N
    beq = np.empty(6)
    for i in range(3):
        gi = -g0 if i == 2 else 0.0
        rv = ((vf[i] - v0[i]) / dt - gi * asum) / (g0 * asum)
        rr = ((goal[i] - r0[i] - N * dt * v0[i]) / (dt * dt) - gi * bsum) / (g0 * bsum)
        if k_lo == 1:
            rv -= alpha[0] * u_first[i]
            rr -= beta[0] * u_first[i]
        if k_hi == N - 1:
            rv -= alpha[N] * u_last[i]
            rr -= beta[N] * u_last[i]
        beq[i] = rv
        beq[3 + i] = rr
    nb = kind.shape[0]
    bh = np.empty((nb, 4))
    for k in range(nb):
        bh[k, 0] = (dt * jerk_max if kind[k] == 0 else dt * dt * snap_max) / g0
        for i in range(3):
            bh[k, 1 + i] = cfix[k, 0] * u_first[i] + cfix[k, 1] * u_last[i]
        if k == j0_row:
            for i in range(3):
                bh[k, 1 + i] -= dt * j0[i] / g0
    nf = k_hi - k_lo + 1
    x = np.empty(4 * nf)
    if prev.shape[0] == 4 * nf:
        t_old = np.linspace(0.0, tf_prev, N + 1)[k_lo : k_hi + 1]
        t_new = np.linspace(0.0, tf, N + 1)[k_lo : k_hi + 1] + (tf_prev - tf)
        for i in range(3):
            x[i::4] = np.interp(t_new, t_old, prev[i::4])
    else:
        for f in range(nf):
            w = (f + 1) / (nf + 1)
            for i in range(3):
                x[4 * f + i] = (1.0 - w) * u_first[i] + w * u_last[i]
    for f in range(nf):
        nrm = math.sqrt(x[4 * f] ** 2 + x[4 * f + 1] ** 2 + x[4 * f + 2] ** 2)
        x[4 * f + 3] = max(1.05 * nrm, s_min) + 0.05
    return beq, bh, x


@njit
def _finish(x, k_lo, k_hi, u_first, u_last, scale, g, r0, v0, t, cos_t, weights, p):
    """Thrust and σ [N] at every knot, the knot states by the exact hold, and what the checks need.

    Returns ``thrust, sigma`` (N+1, 3), (N+1,); ``r, v`` (N+1, 3) as :func:`~quadmj.guidance.plan.propagate`
    computes them; and ``(max(σ - ||T||), max ||T||, min ||T||, max(cos θ ||T|| - T_z), max ||v||, min r_z,
    cost)`` with the cost ``Δt Σ w_k ||T_k||^p`` (trapezoid).
    """
    n1 = t.shape[0]
    N = n1 - 1
    thrust = np.empty((n1, 3))
    sigma = np.empty(n1)
    for k in range(n1):
        if k_lo <= k <= k_hi:
            f = 4 * (k - k_lo)
            for i in range(3):
                thrust[k, i] = scale * x[f + i]
            sigma[k] = scale * x[f + 3]
        else:
            u = u_first if k == 0 else u_last
            for i in range(3):
                thrust[k, i] = scale * u[i]
            sigma[k] = scale * math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
    gap = -math.inf
    tn_max = -math.inf
    tn_min = math.inf
    tilt = -math.inf
    cost = 0.0
    mass = scale / -g[2]
    acc = np.empty((n1, 3))
    for k in range(n1):
        tn = math.sqrt(thrust[k, 0] ** 2 + thrust[k, 1] ** 2 + thrust[k, 2] ** 2)
        gap = max(gap, sigma[k] - tn)
        tn_max = max(tn_max, tn)
        tn_min = min(tn_min, tn)
        tilt = max(tilt, cos_t * tn - thrust[k, 2])
        cost += weights[k] * tn**p
        for i in range(3):
            acc[k, i] = thrust[k, i] / mass + g[i]
    cost *= t[N] / N
    # The exact hold, summed in the order of propagate's cumsum.
    r = np.empty((n1, 3))
    v = np.empty((n1, 3))
    for i in range(3):
        r[0, i] = r0[i]
        v[0, i] = v0[i]
    for k in range(N):
        h = t[k + 1] - t[k]
        for i in range(3):
            v[k + 1, i] = v[k, i] + h / 2 * (acc[k, i] + acc[k + 1, i])
            r[k + 1, i] = r[k, i] + (h * v[k, i] + h**2 * (acc[k, i] / 3 + acc[k + 1, i] / 6))
    speed = 0.0
    z_low = math.inf
    for k in range(n1):
        speed = max(speed, math.sqrt(v[k, 0] ** 2 + v[k, 1] ** 2 + v[k, 2] ** 2))
        z_low = min(z_low, r[k, 2])
    return thrust, sigma, r, v, (gap, tn_max, tn_min, tilt, speed, z_low, cost)


def _since(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3
