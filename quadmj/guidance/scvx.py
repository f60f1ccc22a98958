"""Keep-out zones by successive convexification (SCvx; Mao, Szmuk & Açıkmeşe 2016).

The convex problem of :mod:`quadmj.guidance.lcvx` plus non-convex keep-outs ``d_j(r_k) >= R_j`` for
spheres (``d = ||r - c||``) and vertical cylinders (``d`` = horizontal distance to the axis). Each
iteration linearizes every keep-out about the previous iterate ``r̄`` -- a half-space per knot,
``n̂_kᵀ (r_k - c) + ν_k >= R_j + margin_j`` with ``n̂_k = (r̄_k - c)/||r̄_k - c||`` (masked to x, y for a
cylinder) -- adds a virtual buffer ``ν >= 0`` with the exact L1 penalty ``λ Σν``, and a trust region
``||r_k - r̄_k|| <= η``. Steps are accepted by the SCvx ratio
``ρ = (J(x̄) - J(x*)) / (J(x̄) - L(x*))`` of the actual (``J``, penalty on the true keep-out violation)
to the predicted (``L``, penalty on ``ν``) decrease, and ``η`` shrinks or grows with ``ρ``.

The keep-outs are imposed at the knots and at the midpoints of the intervals (an affine function of
the knot variables under the exact hold), which halves the chords the path can cut between checks.
For a ball or a cylinder the tangent half-space lies outside the zone, so the linearization is
conservative: a checkpoint that meets it with ``ν = 0`` clears the zone, ``J <= L`` and ``ρ >= 1`` once
the iterate is feasible. Keep-outs are thus met at every checkpoint of an accepted iterate with ``ν = 0``.

Between checkpoints, the exact hold is sampled (:func:`min_clearance`: 20 samples per interval, each
local minimum refined by golden-section search); if the path dips into a zone there -- it does where
several consecutive checkpoints ride the surface, so that the path between them is a chord -- that
zone's margin grows by 1.5x the shortfall (+10 µm) and the iteration resumes from the current iterate,
its merit re-evaluated under the new margin. The first margin is the sagitta ``ℓ²/(8R)`` of a chord
``ℓ = 0.75 D/N`` between checkpoints (half an interval at 1.5x the mean speed along the straight line
of length D): a few millimetres for a 9 m move at N = 30, which usually spares the fix-up iterations.
The radii are taken as given; inflate them for a physical safety distance.

The initial guess is the straight line, bent sideways by a half-sine of amplitude ``0.2 R`` when it
passes within ``0.05 R`` of a centre or axis, where the normals would be undefined or symmetric.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from quadmj.errors import GuidanceError, GuidanceInaccurate, GuidanceInfeasible
from quadmj.guidance.conic import ClarabelResolver
from quadmj.guidance.free_tf import GOLDEN
from quadmj.guidance.lcvx import (
    Objective,
    _boundary,
    _Core,
    _meets_state_limits,
    check_boundary,
    explain_infeasible,
    plan_from_core,
    solve_problem,
)
from quadmj.guidance.limits import Limits, as_positive, as_vec3
from quadmj.guidance.obstacles import Cylinder, Obstacle, Sphere
from quadmj.guidance.plan import Hold, Plan

__all__ = ["ScvxPlanner", "ScvxStep", "min_clearance", "SAMPLES_PER_INTERVAL"]

# Fine resampling used for the between-knot check.
SAMPLES_PER_INTERVAL = 20
# Clearance shortfall tolerated at the knots and between them [m].
CLEARANCE_TOL = 1e-6
# The golden-section refinement stops when its bracket is this short [s] (0.1 µm of path at 1 m/s).
REFINE_TOL_S = 1e-7
# A fix-up widens a margin by 1.5x the shortfall plus this floor, so it does not chase micro-metres.
FIXUP_FLOOR_M = 1e-5
# Convergence: predicted decrease below this fraction of the (normalized) cost, or a step below this size.
CONVERGED_RTOL = 1e-4
CONVERGED_STEP_M = 1e-3
# A virtual buffer below this [m] is none (the solver's own accuracy).
NU_TOL = 1e-6


@dataclass(frozen=True)
class ScvxStep:
    """One SCvx iteration: trust radius [m], actual/predicted decrease ratio, accepted, max buffer [m]."""

    eta: float
    rho: float
    accepted: bool
    max_nu: float
    cost: float


def min_clearance(plan: Plan, obstacles: Sequence[Obstacle], per_interval: int = SAMPLES_PER_INTERVAL,
                  refine_below: float = math.inf) -> np.ndarray:  # fmt: skip
    """Smallest clearance [m] to each obstacle along the exact path (:meth:`Plan.sample`), knots included.

    The path is sampled ``per_interval`` times per knot interval; every local minimum of the samples that the
    path could dip below the least sample at (the clearance falls at most at the relative speed between
    samples) is then refined by a golden-section search on its two neighbouring sub-intervals (one new
    evaluation per step, all minima at once, until the bracket is below :data:`REFINE_TOL_S`), so a dip between
    samples is measured, not missed.

    ``refine_below`` [m]: refine only where the clearance could fall below it; elsewhere the least sample is
    returned, which then lies above ``refine_below`` however the path dips (a check ``clearance >= x`` passes the
    same with ``refine_below = x``, at a fraction of the cost).
    """
    t = np.linspace(0.0, plan.tf, plan.nodes * per_interval + 1)
    pos, vel, acc, _ = plan.sample(t)
    h = float(t[1] - t[0])
    # Between samples the clearance falls at most at the speed: |v(t)| <= max|v_i| + max|a_i| h + max|j| h²/2 on
    # a sample spacing h (the jerk is bounded by the acceleration's change over a knot interval).
    jerk = float(np.linalg.norm(np.diff(acc, axis=0), axis=1).max()) / h if len(acc) > 1 else 0.0
    v_bound = float(np.linalg.norm(vel, axis=1).max() + np.linalg.norm(acc, axis=1).max() * h + jerk * h * h / 2)
    out = []
    for o in obstacles:  # a moving sphere is measured where it is at each sample's time
        c = o.clearance(pos, t)
        best = float(c.min())
        # Refine only the local minima that could dip below the least sample (a moving sphere adds its speed).
        dip = (v_bound + float(np.linalg.norm(getattr(o, "velocity", (0.0, 0.0, 0.0))))) * h
        low = c[1:-1] - dip < min(best, refine_below)
        i = np.flatnonzero((c[1:-1] <= c[:-2]) & (c[1:-1] <= c[2:]) & low) + 1
        if i.size:
            best = min(best, _golden_min(plan, o, t[i - 1], t[i + 1]))
        out.append(best)
    return np.array(out)


def _golden_min(plan: Plan, o: Obstacle, lo: np.ndarray, hi: np.ndarray) -> float:
    """Least clearance [m] of ``o`` on the brackets ``[lo, hi]`` [s] (each holds one local minimum)."""
    knots, r, v, acc = plan.t, plan.r, plan.v, plan.acc  # the path inside [0, t_f], as Plan.sample, lean
    jerk = np.diff(acc, axis=0) / np.diff(knots)[:, None] if plan.hold == Hold.FOH.value else np.zeros((plan.nodes, 3))

    def f(tt: np.ndarray) -> np.ndarray:
        k = np.clip(np.searchsorted(knots, tt, side="right") - 1, 0, plan.nodes - 1)
        tau = (tt - knots[k])[:, None]
        p = r[k] + tau * (v[k] + tau * (acc[k] / 2 + tau * jerk[k] / 6))
        return o.clearance(p, tt)

    a, b = hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo)
    fa, fb = f(a), f(b)
    steps = int(math.ceil(math.log(REFINE_TOL_S / max(float(np.max(hi - lo)), REFINE_TOL_S)) / math.log(GOLDEN)))
    for _ in range(max(steps, 1)):
        left = fa < fb  # the minimum is in [lo, b]: b <- a, a new; else in [a, hi]: a <- b, b new
        lo, hi = np.where(left, lo, a), np.where(left, b, hi)
        new = np.where(left, hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo))
        fn = f(new)
        a, fa, b, fb = (np.where(left, new, b), np.where(left, fn, fb), np.where(left, a, new),
                        np.where(left, fa, fn))  # fmt: skip
    return float(min(fa.min(), fb.min()))


def _perpendicular(d: np.ndarray) -> np.ndarray:
    """A horizontal unit vector perpendicular to ``d`` (x if ``d`` is vertical)."""
    p = np.cross(d, [0.0, 0.0, 1.0])
    n = np.linalg.norm(p)
    return p / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])


class _Subproblem:
    """The convex SCvx subproblem: the LCvx core, linearized keep-outs with buffers, a trust region.

    Keep-outs are imposed at the knots and at the interval midpoints, whose position under the hold is
    affine in the knot variables: ``r(t_k + Δt/2) = r_k + Δt/2 v_k + Δt² (5 a_k + a_k+1)/48`` (FOH) or
    ``+ Δt²/8 a_k`` (ZOH); the Δt-dependent coefficients are parameters (DPP).
    """

    def __init__(self, planner: ScvxPlanner, state_limits: bool) -> None:
        lim, N, n_obs = planner.limits, planner.nodes, len(planner.obstacles)
        core = self.core = _Core(lim, N, planner.objective, planner.hold, planner.pin_a0, False, state_limits)
        self.p_rbar = cp.Parameter((N + 1, 3), name="rbar")
        self.p_eta = cp.Parameter(nonneg=True, name="eta")
        self.p_m5 = cp.Parameter(nonneg=True, name="5dt^2/48")
        self.p_m1 = cp.Parameter(nonneg=True, name="dt^2/48")
        self.p_m8 = cp.Parameter(nonneg=True, name="dt^2/8")
        r, v, u, G = core.r, core.v, core.u, np.tile(lim.g, (N, 1))
        if planner.hold is Hold.FOH:
            mid_expr = r[:-1] + core.p_h2 * v[:-1] + self.p_m5 * u[:-1] + self.p_m1 * u[1:] + self.p_m8 * G
        else:
            mid_expr = r[:-1] + core.p_h2 * v[:-1] + self.p_m8 * u[:-1] + self.p_m8 * G
        # A variable for the midpoints: the half-space normals (parameters) then multiply a variable only.
        mid = cp.Variable((N, 3), name="r_mid")
        self.checkpoints = cp.vstack([r, mid])  # (2N+1, 3): knots, then midpoints
        M = 2 * N + 1
        self.p_A = [cp.Parameter((M, 3), name=f"n{j}") for j in range(n_obs)]
        self.p_b = [cp.Parameter(M, name=f"b{j}") for j in range(n_obs)]
        # ν >= 0 as constraints (not the variable attribute): the variables then reach the cone program as they
        # are, so that quadmj.guidance.conic re-solves it without cvxpy's reductions.
        self.nu = [cp.Variable(M, name=f"nu{j}") for j in range(n_obs)]
        cons = [*core.constraints, mid == mid_expr, *(nu >= 0 for nu in self.nu)]
        for A, b, nu in zip(self.p_A, self.p_b, self.nu, strict=True):
            cons.append(cp.sum(cp.multiply(A, self.checkpoints), axis=1) + nu >= b)
        cons.append(cp.norm(core.r - self.p_rbar, 2, axis=1) <= self.p_eta)
        self.buffer = sum(cp.sum(nu) for nu in self.nu)
        self.problem = cp.Problem(cp.Minimize(core.cost_expr + planner.penalty * self.buffer), cons)
        self._resolver: ClarabelResolver | None | bool = None  # built at the first solve (False: not possible)

    @property
    def resolver(self) -> ClarabelResolver | None:
        """The subproblem's re-solver without cvxpy's per-solve reductions (:mod:`quadmj.guidance.conic`)."""
        if self._resolver is None:
            try:
                self._resolver = ClarabelResolver(self.problem)
            except ValueError:
                self._resolver = False
        return self._resolver or None

    def set_flight(self, bc: tuple, tf: float) -> None:
        """Boundary conditions and every Δt-dependent parameter."""
        self.core.set_boundary(*bc)
        self.core.set_tf(tf)
        dt = tf / self.core.nodes
        self.p_m5.value, self.p_m1.value, self.p_m8.value = 5 * dt * dt / 48, dt * dt / 48, dt * dt / 8


class ScvxPlanner:
    """Plan around keep-out zones by SCvx; one subproblem built once and re-solved per iteration.

    Parameters
    ----------
    limits : Limits
    obstacles : sequence of Sphere or Cylinder
        Keep-out zones (world frame).
    nodes : int
        Number of intervals N.
    objective : str
        ``energy`` (default) or ``fuel``.
    hold : str
        ``foh`` (default) or ``zoh``.
    penalty : float
        Weight λ of the virtual buffer per metre per knot; above the keep-outs' multipliers the penalty
        is exact (the objective is normalized to ~1, see :mod:`lcvx`).
    max_iters : int
        Cap on SCvx iterations (across margin fix-ups).
    margin : float, optional
        First keep-out margin [m] for every zone; default the half-chord sagitta (module docstring).
        ``0`` relies on the between-knot fix-ups alone.
    pin_a0 : bool
        Make the initial acceleration a boundary condition (``a0``, and optionally ``j0``, in :meth:`solve`):
        a re-plan in flight starts from the current thrust.
    """

    def __init__(
        self,
        limits: Limits,
        obstacles: Sequence[Obstacle],
        nodes: int = 30,
        objective: Objective | str = Objective.ENERGY,
        hold: Hold | str = Hold.FOH,
        penalty: float = 1e3,
        max_iters: int = 40,
        margin: float | None = None,
        pin_a0: bool = False,
    ) -> None:
        self.pin_a0 = bool(pin_a0)
        if not isinstance(limits, Limits):
            raise GuidanceError(f"limits must be a Limits, got {type(limits).__name__}")
        obstacles = tuple(obstacles)
        if not obstacles or not all(isinstance(o, Sphere | Cylinder) for o in obstacles):
            raise GuidanceError("ScvxPlanner needs one or more Sphere/Cylinder obstacles")
        if not isinstance(nodes, int | np.integer) or nodes < 2:
            raise GuidanceError(f"nodes must be an integer >= 2, got {nodes!r}")
        try:
            self.objective = Objective(objective)
            self.hold = Hold(hold)
        except ValueError as exc:
            raise GuidanceError(str(exc)) from exc
        if self.objective is Objective.ACCEL2:
            raise GuidanceError("ScvxPlanner supports the energy and fuel objectives")
        self.limits, self.obstacles, self.nodes = limits, obstacles, int(nodes)
        self.penalty = as_positive("penalty", penalty)
        if margin is not None and not (math.isfinite(margin) and margin >= 0):
            raise GuidanceError(f"margin must be a finite length >= 0 m, got {margin}")
        self.margin = margin
        self.max_iters = int(max_iters)
        # Screening as in ConvexPlanner: the speed limit and the floor are left out until the converged
        # path violates one of them; then the full subproblem (built on first need) takes over.
        self._screen = _Subproblem(self, state_limits=False)
        self._full: _Subproblem | None = None
        self.sub = self._screen
        self.history: list[ScvxStep] = []
        self.margins = np.zeros(len(obstacles))  # [m], widened by between-knot fix-ups
        self._t_cp = self._checkpoint_times(1.0)  # checkpoint plan times [s] of the flight being solved
        self.fixups = 0

    # -- linearization -----------------------------------------------------------------------------

    def _linearize(self, pts: np.ndarray) -> None:
        """Set the half-space parameters about the iterate's checkpoints ``pts`` (2N+1, 3).

        A moving sphere's half-space at a checkpoint is about its centre at that checkpoint's time.
        """
        for j, o in enumerate(self.obstacles):
            anchor = o.anchor_at(self._t_cp) if o.moving else o.anchor
            d = (pts - anchor) * o.axes()
            n = np.linalg.norm(d, axis=1, keepdims=True)
            fallback = _perpendicular(pts[self.nodes] - pts[0]) * o.axes()
            nhat = np.where(n > 1e-9, d / np.maximum(n, 1e-300), fallback / np.linalg.norm(fallback))
            self.sub.p_A[j].value = nhat
            off = np.sum(nhat * anchor, axis=1) if o.moving else nhat @ o.anchor
            self.sub.p_b[j].value = o.radius + self.margins[j] + off

    def _violation(self, r: np.ndarray) -> float:
        """Σ_j Σ_k max(0, R_j + margin_j - d_j(r_k)) [m]: the true keep-out violation at the checkpoints."""
        return float(sum(np.maximum(0.0, self.margins[j] - o.clearance(r, self._t_cp)).sum()
                         for j, o in enumerate(self.obstacles)))  # fmt: skip

    def _checkpoint_times(self, tf: float) -> np.ndarray:
        """(2N+1,) plan times [s] of the checkpoints: the knots, then the interval midpoints."""
        h = tf / self.nodes
        return np.concatenate([h * np.arange(self.nodes + 1), h * (np.arange(self.nodes) + 0.5)])

    def initial_guess(self, start: np.ndarray, goal: np.ndarray, tf: float = 1.0) -> np.ndarray:
        """Straight line from start to goal, bent sideways where it passes near a centre or axis.

        A moving sphere is taken where it is when the line, flown in ``tf`` [s], passes.
        """
        s = np.linspace(0.0, 1.0, self.nodes + 1)[:, None]
        line = start + s * (goal - start)
        bend = _perpendicular(goal - start)
        for o in self.obstacles:
            if float(o.clearance(line, s[:, 0] * tf).min()) + o.radius < 0.05 * o.radius:
                line = line + 0.2 * o.radius * np.sin(np.pi * s) * bend
        return line

    # -- solve -------------------------------------------------------------------------------------

    def solve(
        self,
        start: Sequence[float],
        goal: Sequence[float],
        tf: float,
        v0: Sequence[float] = (0.0, 0.0, 0.0),
        vf: Sequence[float] = (0.0, 0.0, 0.0),
        explain: bool = True,
        a0: Sequence[float] | None = None,
        j0: Sequence[float] | None = None,
        guess: Plan | None = None,
        first_feasible: bool = False,
    ) -> Plan:
        """Plan around the obstacles from ``start``/``v0`` to ``goal``/``vf`` in ``tf`` seconds.

        Parameters
        ----------
        start, goal, v0, vf : sequence of float
            (3,) boundary positions [m] and velocities [m/s], world frame.
        tf : float
            Final time [s].
        explain : bool
            On infeasibility of the limits alone, say why.
        a0, j0 : sequence of float, optional
            (3,) acceleration [m/s²] and its rate [m/s³] now (``a0`` required with ``pin_a0``; ``j0`` as in
            :meth:`ConvexPlanner.solve`).
        guess : Plan, optional
            Warm start (a re-plan in flight): the first linearization is about this plan's path, sampled on the
            new knots after ``guess.tf - tf`` seconds of flight (a shrinking horizon), instead of the bent
            straight line.
        first_feasible : bool
            Return the first accepted iterate that meets every check of a converged one (no virtual buffer, the
            state limits, the keep-outs between knots), with ``status = "feasible"``: a real-time iteration
            (Diehl, Bock & Schlöder 2005). In flight, warm-started from the plan in force, each re-plan then
            carries the iteration one step on; every plan flown is safe, the optimum is approached across
            re-plans. Without a ``guess`` the iteration runs to convergence.

        Returns
        -------
        Plan
            A local optimum (SCvx) with ``status = "converged"`` and ``obstacles`` set; every keep-out is
            met at every knot and on the fine resampling between knots.

        Raises
        ------
        GuidanceInfeasible
            The start or goal is inside a zone, the limits alone are infeasible, or the zones leave no
            path (the virtual buffer stays positive).
        GuidanceInaccurate
            No convergence within ``max_iters``.
        """
        bc, tf, rate = self._checked_boundary(start, goal, v0, vf, a0, j0, tf)
        rbar = self._begin(bc, rate, tf, guess)
        return self._iterate(bc, rate, tf, rbar, explain, first_feasible and guess is not None)

    def _checked_boundary(self, start, goal, v0, vf, a0, j0, tf: float) -> tuple[tuple, float, np.ndarray | None]:
        """The boundary conditions, the final time and the thrust rate, refused when the ends are not admissible."""
        if self.pin_a0 and a0 is None:
            raise GuidanceError("this planner pins the initial acceleration: pass a0")
        if a0 is not None and not self.pin_a0:
            raise GuidanceError("a0 is a boundary condition only with pin_a0=True")
        bc = _boundary(start, goal, v0, vf, a0, None)
        tf = as_positive("t_f", tf)
        rate = None if j0 is None else as_vec3("j0", j0)
        if rate is not None and not self.pin_a0:
            raise GuidanceError("j0 continues the thrust rate from a pinned start: build the planner with pin_a0")
        a, b = bc[0], bc[1]
        why = check_boundary(self.limits, *bc)
        if why:
            raise GuidanceInfeasible(f"{self.objective.value} plan around obstacles is infeasible: {why}")
        for o in self.obstacles:
            for name, p, when in (("start", a, 0.0), ("goal", b, tf)):
                if float(o.clearance(p[None], np.array([when]))[0]) <= 0:
                    at = f" at t = {when:g} s" if o.moving else ""
                    raise GuidanceInfeasible(f"the {name} {p.tolist()} lies inside the keep-out {o}{at}")
        return bc, tf, rate

    def _begin(self, bc: tuple, rate: np.ndarray | None, tf: float, guess: Plan | None) -> np.ndarray:
        """Reset the iteration (margins, screening subproblem, history, checkpoints); the first path (N + 1, 3)."""
        a, b, N = bc[0], bc[1], self.nodes
        # First margin: the sagitta of a half-interval chord at 1.5x the mean speed along the line.
        half_chord = 0.75 * float(np.linalg.norm(b - a)) / N
        first = [half_chord**2 / (8 * o.radius) if self.margin is None else self.margin for o in self.obstacles]
        self.margins = np.array(first)
        self.sub = self._screen
        self.sub.set_flight((*bc, rate), tf)
        self.history = []
        self._t_cp = self._checkpoint_times(tf)
        if guess is not None:
            shift = max(0.0, guess.tf - tf)
            rbar = guess.sample(np.linspace(0.0, tf, N + 1) + shift)[0]
            rbar[0], rbar[-1] = a, b
            return rbar
        return self.initial_guess(a, b, tf)

    def _iterate(self, bc: tuple, rate: np.ndarray | None, tf: float, rbar: np.ndarray, explain: bool,
                 first_feasible: bool = False) -> Plan:  # fmt: skip
        """SCvx from the path ``rbar``: trust-region steps until convergence, then the checks of a converged plan.

        With ``first_feasible``, an accepted step without virtual buffer counts as converged.
        """
        a, b = bc[0], bc[1]
        lim = self.limits
        pts = np.vstack([rbar, 0.5 * (rbar[:-1] + rbar[1:])])
        eta = max(2.0 * max(o.radius for o in self.obstacles) + 1.0, float(np.linalg.norm(b - a)))
        eta_max = 10.0 * (float(np.linalg.norm(b - a)) + eta)
        j_bar = cost_bar = math.inf  # the straight line is not dynamically feasible: accept the first step
        t0 = time.perf_counter()
        what = f"{self.objective.value} SCvx subproblem"

        def cause() -> str:
            if not explain:
                return f"no trajectory meets the limits in t_f = {tf:.3g} s"
            return explain_infeasible(lim, *bc[:4], tf, bc[4], None, None, extra=" and the trust region")

        best: Plan | None = None
        self.fixups = 0
        for _ in range(self.max_iters):
            sub = self.sub
            self._linearize(pts)
            sub.p_rbar.value = rbar
            sub.p_eta.value = eta
            solve_problem(sub.problem, cause, what, resolver=sub.resolver)
            r = np.asarray(sub.core.r.value)
            new_pts = np.asarray(sub.checkpoints.value)
            cost = float(sub.core.cost_expr.value)
            max_nu = float(max(np.max(nu.value) for nu in sub.nu))
            j_new = cost + self.penalty * self._violation(new_pts)
            l_new = cost + self.penalty * max(0.0, float(sub.buffer.value))  # ν >= 0 to the solver's accuracy
            predicted = j_bar - l_new
            # A predicted decrease below the convergence tolerance is none: the ratio of two round-offs would
            # reject a converged step (then halve the trust region to nothing).
            negligible = predicted <= CONVERGED_RTOL * max(1.0, abs(j_bar))
            rho = (j_bar - j_new) / predicted if math.isfinite(j_bar) and not negligible else 1.0
            accepted = rho >= 0.0 or not math.isfinite(j_bar)
            self.history.append(ScvxStep(eta=eta, rho=rho, accepted=accepted, max_nu=max_nu, cost=cost))
            if not accepted:
                eta *= 0.5
                if eta < 1e-6:
                    break
                continue
            step = float(np.linalg.norm(r - rbar, axis=1).max())
            small = predicted <= CONVERGED_RTOL * max(1.0, abs(j_bar)) or step <= CONVERGED_STEP_M
            converged = math.isfinite(j_bar) and small
            early = first_feasible and not converged and max_nu <= NU_TOL
            converged = converged or early
            rbar, pts, j_bar, cost_bar = r, new_pts, j_new, cost
            eta = min(eta * 2.0, eta_max) if rho >= 0.7 else (eta * 0.5 if rho < 0.1 else eta)
            if not converged:
                continue
            if max_nu > NU_TOL:
                self._no_path(sub, tf, max_nu)
            status = "feasible" if early else "converged"
            plan = plan_from_core(sub.core, tf, (time.perf_counter() - t0) * 1e3, status, self.obstacles)
            if not sub.core.state_limits and not _meets_state_limits(plan, lim):
                # Screening missed an active speed limit or floor: continue on the full subproblem.
                if self._full is None:
                    self._full = _Subproblem(self, state_limits=True)
                self.sub = self._full
                self.sub.set_flight((*bc, rate), tf)
                j_bar = math.inf
                continue
            clear = min_clearance(plan, self.obstacles, refine_below=-CLEARANCE_TOL)
            if np.all(clear >= -CLEARANCE_TOL):
                best = plan
                break
            # The path grazes a zone between knots: widen that margin by the shortfall and resume.
            self.fixups += 1
            self.margins = self.margins + np.where(clear < 0, 1.5 * -clear + FIXUP_FLOOR_M, 0.0)
            j_bar = cost_bar + self.penalty * self._violation(pts)  # the merit of x̄ under the new margins
        if best is None:
            raise GuidanceInaccurate(
                f"SCvx did not converge in {self.max_iters} iterations ({self.fixups} margin fix-ups, trust radius "
                f"{eta:.3g} m); try more nodes or a longer t_f"
            )
        return best

    def _no_path(self, sub, tf: float, max_nu: float) -> None:
        """Converged with a positive virtual buffer: the zones leave no path. Raises GuidanceInfeasible."""
        N = self.nodes
        k = int(np.argmax(np.max([nu.value for nu in sub.nu], axis=0)))
        where = f"knot {k}" if k <= N else f"the midpoint after knot {k - N - 1}"
        raise GuidanceInfeasible(
            f"the keep-out zones leave no path in t_f = {tf:.3g} s with {self.limits.describe()}: SCvx converged with "
            f"a virtual buffer of {max_nu:.3g} m at {where} of {N}; try a longer t_f or move the zones"
        )
