"""Quadrotor guidance by lossless convexification: one cone program, built once, re-solved in ms.

The seed's Problems 1-3 (section I.D) with the quadrotor's constant mass. State ``r, v`` (world, m, m/s);
control ``T`` (world thrust vector, N) with the slack ``σ`` of Problem 2 (Açıkmeşe & Ploen 2007)::

    r'' = T/m + g
    ||T_k|| <= σ_k,   ρ1 <= σ_k <= ρ2              (lossless convexification of ρ1 <= ||T|| <= ρ2)
    n·T_k >= σ_k cos θ_max,  n = world up            (tilt cone)
    ||v_k|| <= v_max,   r_z,k >= z_min
    r_0, v_0, r_N, v_N given; optionally T_0, T_N through a given acceleration a_0, a_N.

Objectives (``Objective``):

- ``energy``: electrical energy by momentum theory, ``P ∝ T^1.5`` (ideal induced power), so
  ``min ∫ σ^1.5 dt`` -- the seed's closing wish "resemble an electrical power optimization more than a
  minimum-fuel problem". ``cvxpy.power(σ, 1.5)`` keeps it a cone program.
- ``fuel``: ``min ∫ σ dt`` (Problem 2's objective).
- ``accel2``: ``min ∫ ||a||² dt``; a reference objective for tests (closed form: a cubic).

Discretization: **exact** for the double integrator under the chosen hold of ``T`` (``Hold``):
``foh`` (default, thrust linear between knots, as the seed's ``u(t) = u_k + (u_k+1 - u_k)τ``)::

    v_k+1 = v_k + Δt/2 (a_k + a_k+1)
    r_k+1 = r_k + Δt v_k + Δt² (a_k/3 + a_k+1/6),      a = T/m + g

or ``zoh`` (thrust constant on each interval): ``v_k+1 = v_k + Δt a_k``, ``r_k+1 = r_k + Δt v_k + Δt²/2 a_k``.
The integral objectives use the trapezoid rule on the knots for ``foh`` (rectangles for ``zoh``);
``accel2`` under ``foh`` is integrated exactly.

The problem is built once with :class:`cvxpy.Parameter` for the endpoints and for every
``Δt``-dependent coefficient (``Δt``, ``Δt/2``, ``Δt²/2``, ``Δt²/3``, ``Δt²/6``, each a separate
parameter multiplying a variable, which keeps it DPP), so a re-solve with new endpoints or a new ``t_f``
skips canonicalization. Internally the control is the specific thrust ``u = T/m`` [m/s²] for scaling.
:class:`ConvexPlanner` screens the speed limit and the floor: it solves without them first (their cones
are ~half the solve time) and falls back to the full problem only if that optimum violates either.

After every solve the losslessness ``max_k (σ_k - ||T_k||)`` is checked against ``1e-6 ρ2``; a loose
relaxation raises :class:`~quadmj.errors.GuidanceInaccurate`, never a silent result. Knot states are
then re-integrated from the thrust with the exact hold (the solver's states must agree within 1 µm),
so a :class:`~quadmj.guidance.plan.Plan` reproduces itself exactly when sampled.

Size: this module is a little over the house's ~600 lines on purpose. Everything in it works on the one
cone program: the builder (``_Core``: its variables, DPP parameters and constraints), the solve and its
losslessness check, the explanation of an infeasible problem (which re-reads the same constraints), the
screening :class:`ConvexPlanner` and the plan read back from the solution. Split, the pieces would hand
``_Core``'s cvxpy handles across modules; about a fifth of the lines is the mathematics above.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from enum import StrEnum

import cvxpy as cp
import numpy as np

from quadmj.errors import GuidanceError, GuidanceInaccurate, GuidanceInfeasible
from quadmj.guidance.defaults import DEFAULT_NODES
from quadmj.guidance.limits import Limits, as_positive, as_vec3, min_time_bound
from quadmj.guidance.plan import Hold, Plan, propagate

__all__ = [
    "Objective",
    "ConvexPlanner",
    "plan_trajectory",
    "FAST_OPTS",
    "CAREFUL_OPTS",
    "DEFAULT_NODES",
    "LOSSLESS_RTOL",
    "STATE_TOL_M",
]

# Losslessness tolerance relative to ρ2, and how far the solver's knot states may sit from the exact
# re-integration of its thrust.
LOSSLESS_RTOL = 1e-6
STATE_TOL_M = 1e-6
LONG_INTERVAL_S = 10.0  # a knot interval longer than this [s] is a t_f far beyond the move's scale
# Clarabel options. The fast pass skips iterative refinement (40 % of the solve time here, and the knot
# states still agree with the exact integration to ~1e-11 m); if that pass ends inaccurate, or its answer
# fails the losslessness or state checks, the solve is repeated once with Clarabel's defaults.
FAST_OPTS: dict = {"solver": cp.CLARABEL, "iterative_refinement_enable": False}
CAREFUL_OPTS: dict = {"solver": cp.CLARABEL}


class Objective(StrEnum):
    """What the convex planner minimizes (see module docstring)."""

    ENERGY = "energy"
    FUEL = "fuel"
    ACCEL2 = "accel2"


def quadrature_weights(nodes: int, hold: Hold) -> np.ndarray:
    """(N+1,) weights of ``∫ f dt ≈ Δt Σ w_k f_k``: trapezoid for ``foh``, left rectangles for ``zoh``."""
    w = np.ones(nodes + 1)
    if hold is Hold.FOH:
        w[0] = w[-1] = 0.5
    else:
        w[-1] = 0.0
    return w


class _Core:
    """Variables, parameters and constraints shared by the fixed-t_f planner and SCvx.

    Parameters
    ----------
    limits : Limits
        Vehicle limits (numbers only).
    nodes : int
        Number of intervals N (N+1 knots).
    objective : Objective
    hold : Hold
    pin_a0, pin_af : bool
        Whether the initial / final acceleration are boundary conditions.
    state_limits : bool
        Include the speed limit and the altitude floor (False builds the screening relaxation).
    """

    def __init__(
        self,
        limits: Limits,
        nodes: int,
        objective: Objective,
        hold: Hold,
        pin_a0: bool,
        pin_af: bool,
        state_limits: bool = True,
    ) -> None:
        N = nodes
        lim = limits
        self.limits, self.nodes, self.objective, self.hold = lim, N, objective, hold
        self.pin_a0, self.pin_af, self.state_limits = pin_a0, pin_af, state_limits
        m, g = lim.mass, lim.g
        self.r = cp.Variable((N + 1, 3), name="r")
        self.v = cp.Variable((N + 1, 3), name="v")
        self.u = cp.Variable((N + 1, 3), name="u")  # specific thrust T/m [m/s^2]
        self.s = cp.Variable(N + 1, name="sigma")  # specific slack σ/m [m/s^2]
        self.p_r0 = cp.Parameter(3, name="r0")
        self.p_rf = cp.Parameter(3, name="rf")
        self.p_v0 = cp.Parameter(3, name="v0")
        self.p_vf = cp.Parameter(3, name="vf")
        self.p_u0 = cp.Parameter(3, name="u0") if pin_a0 else None
        self.p_uf = cp.Parameter(3, name="uf") if pin_af else None
        # Δt-dependent coefficients as separate parameters: each multiplies a variable (DPP).
        # Names are C identifiers: quadmj plan --codegen turns each into a field of the generated code.
        self.p_h = cp.Parameter(nonneg=True, name="dt")
        self.p_h2 = cp.Parameter(nonneg=True, name="dt_half")
        self.p_q2 = cp.Parameter(nonneg=True, name="dt2_half")
        self.p_q3 = cp.Parameter(nonneg=True, name="dt2_third")
        self.p_q6 = cp.Parameter(nonneg=True, name="dt2_sixth")
        r, v, u, s = self.r, self.v, self.u, self.s
        # Gravity tiled to (N, 3): a (3,) constant broadcast onto an (N, 3) expression drops cvxpy
        # onto its slow canonicalization backend.
        G = np.tile(g, (N, 1))
        cons: list = []
        if hold is Hold.FOH:
            cons += [
                v[1:] == v[:-1] + self.p_h2 * (u[:-1] + u[1:]) + self.p_h * G,
                r[1:] == r[:-1] + self.p_h * v[:-1] + self.p_q3 * u[:-1] + self.p_q6 * u[1:] + self.p_q2 * G,
            ]
        else:
            cons += [
                v[1:] == v[:-1] + self.p_h * u[:-1] + self.p_h * G,
                r[1:] == r[:-1] + self.p_h * v[:-1] + self.p_q2 * u[:-1] + self.p_q2 * G,
                # The last knot's thrust is never applied under ZOH; tie it to the previous one.
                u[N] == u[N - 1],
                s[N] == s[N - 1],
            ]
        # Lossless convexification (Problem 2): ||T|| <= σ, ρ1 <= σ <= ρ2; tilt cone on σ.
        cons += [
            cp.norm(u, 2, axis=1) <= s,
            s <= lim.thrust_max / m,
            u[:, 2] >= lim.cos_tilt * s,
            r[0] == self.p_r0,
            v[0] == self.p_v0,
            r[N] == self.p_rf,
            v[N] == self.p_vf,
        ]
        if state_limits:
            cons += [cp.norm(v, 2, axis=1) <= lim.speed_max, r[:, 2] >= lim.z_min]
        if lim.thrust_min > 0:
            cons.append(s >= lim.thrust_min / m)
        # Flyability (Limits.for_flight): bounded thrust rate and its change, starting and ending at rest
        # (the knot before t=0 and after t_f repeat u_0 and u_N). Both are second-order cones, DPP in dt.
        if math.isfinite(lim.jerk_max):
            cons.append(cp.norm(u[1:] - u[:-1], 2, axis=1) <= self.p_h * lim.jerk_max)
        if math.isfinite(lim.snap_max):
            # A flown plan starts and ends in steady flight (hover thrust) unless the caller pins it.
            hover = np.asarray(-g, dtype=float)
            if not pin_a0:
                cons.append(u[0] == hover)
            if not pin_af:
                cons.append(u[N] == hover)
            self.p_hh = cp.Parameter(nonneg=True, name="dt2")
            first = u[1:2] - u[0:1]
            if pin_a0:
                # In flight the thrust already changes at the rate j0: the knot before t = 0 is u_0 - Δt j0
                # (Δt j0 is one parameter, j0dt; zero is the rest this row assumes otherwise).
                self.p_j0 = cp.Parameter((1, 3), name="j0dt")
                first = first - self.p_j0
            du = cp.vstack([first, u[2:] - 2 * u[1:-1] + u[:-2], u[N - 1 : N] - u[N : N + 1]])
            cons.append(cp.norm(du, 2, axis=1) <= self.p_hh * lim.snap_max)
        if pin_a0:
            cons.append(u[0] == self.p_u0)
        if pin_af:
            cons.append(u[N] == self.p_uf)
        self.constraints = cons
        self.weights = quadrature_weights(N, hold)
        self.cost_expr = self._objective_expr()

    def _objective_expr(self) -> cp.Expression:
        """Objective scaled to O(1) with constant weights; the physical cost is computed afterwards."""
        g0, N, w = self.limits.g0, self.nodes, self.weights
        if self.objective is Objective.ENERGY:
            return w @ cp.power(self.s / g0, 1.5) / N
        if self.objective is Objective.FUEL:
            return w @ self.s / (g0 * N)
        a = self.u + np.tile(self.limits.g, (N + 1, 1))
        if self.hold is Hold.FOH:
            # Exact ∫||a||² for linear a: Δt/6 (|a_k|² + |a_k+1|² + |a_k + a_k+1|²).
            e = cp.sum_squares(a[:-1]) + cp.sum_squares(a[1:]) + cp.sum_squares(a[:-1] + a[1:])
            return e / (6 * g0**2 * N)
        return cp.sum_squares(a[:-1]) / (g0**2 * N)

    def set_tf(self, tf: float) -> None:
        """Set every Δt-dependent parameter for final time ``tf`` [s]."""
        self.tf = tf
        dt = tf / self.nodes
        self.p_h.value = dt
        self.p_h2.value = dt / 2
        self.p_q2.value = dt * dt / 2
        self.p_q3.value = dt * dt / 3
        self.p_q6.value = dt * dt / 6
        if math.isfinite(self.limits.snap_max):
            self.p_hh.value = dt * dt
            if self.pin_a0:
                self.p_j0.value = dt * self._j0[None, :]

    def set_boundary(
        self,
        start: np.ndarray,
        goal: np.ndarray,
        v0: np.ndarray,
        vf: np.ndarray,
        a0: np.ndarray | None,
        af: np.ndarray | None,
        j0: np.ndarray | None = None,
    ) -> None:
        """Set the boundary-condition parameters (world frame, SI units).

        ``j0`` [m/s³] is the current thrust rate over the mass (used with a pinned ``a0`` and a bounded thrust
        change; None: 0). ``set_tf`` must follow (the ``j0`` row's parameter is ``Δt j0``).
        """
        self._j0 = np.zeros(3) if j0 is None else np.asarray(j0, dtype=float)
        self.p_r0.value, self.p_rf.value = start, goal
        self.p_v0.value, self.p_vf.value = v0, vf
        self.boundary = (start, goal, v0, vf, a0, af)
        g = self.limits.g
        if self.pin_a0:
            if a0 is None:
                raise GuidanceError("this planner pins the initial acceleration: pass a0")
            self.p_u0.value = a0 - g
        if self.pin_af:
            if af is None:
                raise GuidanceError("this planner pins the final acceleration: pass af")
            self.p_uf.value = af - g

    def physical_cost(self, thrust: np.ndarray, tf: float) -> float:
        """Objective value in physical units (see :class:`Plan` ``cost``) from knot thrusts [N]."""
        dt = tf / self.nodes
        tn = np.linalg.norm(thrust, axis=1)
        if self.objective is Objective.ENERGY:
            return float(dt * self.weights @ tn**1.5)
        if self.objective is Objective.FUEL:
            return float(dt * self.weights @ tn)
        a = thrust / self.limits.mass + self.limits.g
        if self.hold is Hold.FOH:
            e = (a[:-1] ** 2).sum() + (a[1:] ** 2).sum() + ((a[:-1] + a[1:]) ** 2).sum()
            return float(dt * e / 6)
        return float(dt * (a[:-1] ** 2).sum())


def solve_problem(
    problem: cp.Problem, on_infeasible: Callable[[], str], what: str, careful: bool = False, resolver=None
) -> float:
    """Solve with Clarabel; return wall time [ms] or raise a typed error whose message gives the cause.

    Parameters
    ----------
    problem : cvxpy.Problem
        A DPP problem with its parameters set.
    on_infeasible : callable
        Returns the likely cause of infeasibility in words (called only when infeasible).
    what : str
        Name of the problem for messages.
    careful : bool
        Use :data:`CAREFUL_OPTS` at once; otherwise :data:`FAST_OPTS` first and the careful options only
        if the fast pass ends at reduced accuracy.
    resolver : quadmj.guidance.conic.ClarabelResolver, optional
        The problem's re-solver (the same cone program without cvxpy's per-solve reductions): used instead of
        ``problem.solve``.
    """
    t0 = time.perf_counter()
    status = None
    for opts in (CAREFUL_OPTS,) if careful else (FAST_OPTS, CAREFUL_OPTS):
        try:
            if resolver is not None:
                status = resolver.solve(**opts)
            else:
                problem.solve(**opts)
                status = problem.status
        except cp.error.SolverError as exc:
            if opts is CAREFUL_OPTS:
                raise GuidanceInaccurate(f"{what}: Clarabel failed ({exc}); likely cause: badly scaled data") from exc
            continue
        if status in (cp.OPTIMAL, cp.INFEASIBLE, cp.UNBOUNDED):
            break
    ms = (time.perf_counter() - t0) * 1e3
    if status == cp.OPTIMAL:
        return ms
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        raise GuidanceInfeasible(f"{what} is infeasible: {on_infeasible()}")
    if status in (cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE):
        raise GuidanceError(
            f"{what}: the solver reports an unbounded problem, which bounded thrust and fixed endpoints rule "
            "out; likely cause: non-finite or absurdly large inputs"
        )
    raise GuidanceInaccurate(
        f"{what}: the solver stopped at status {status!r} (reduced accuracy); likely cause: poor scaling "
        "(very long or very short t_f for the move, or too many nodes); try fewer nodes or a longer t_f"
    )


def check_boundary(
    limits: Limits,
    start: np.ndarray,
    goal: np.ndarray,
    v0: np.ndarray,
    vf: np.ndarray,
    a0: np.ndarray | None = None,
    af: np.ndarray | None = None,
) -> str | None:
    """Return why boundary conditions violate the limits by themselves, or None."""
    why = limits.hover_problem()
    if why:
        return why
    for name, p in (("start", start), ("goal", goal)):
        if p[2] < limits.z_min - 1e-9:
            return f"the {name} altitude {p[2]:.4g} m is below the floor z_min = {limits.z_min:.4g} m"
    for name, vel in (("v0", v0), ("vf", vf)):
        if np.linalg.norm(vel) > limits.speed_max * (1 + 1e-9):
            return f"|{name}| = {np.linalg.norm(vel):.4g} m/s exceeds speed_max = {limits.speed_max:.4g} m/s"
    for name, acc in (("a0", a0), ("af", af)):
        if acc is None:
            continue
        T = limits.mass * (acc - limits.g)
        tn = float(np.linalg.norm(T))
        if tn > limits.thrust_max * (1 + 1e-9) or tn < limits.thrust_min * (1 - 1e-9):
            return f"{name} needs a thrust of {tn:.4g} N, outside [{limits.thrust_min:.4g}, {limits.thrust_max:.4g}] N"
        if T[2] < tn * limits.cos_tilt - 1e-9 * max(tn, 1.0):
            tilt = math.degrees(math.acos(np.clip(T[2] / max(tn, 1e-300), -1, 1)))
            return f"{name} needs a tilt of {tilt:.3g} deg, beyond tilt_max = {limits.tilt_max_deg:.3g} deg"
    return None


def explain_infeasible(
    limits: Limits,
    start: np.ndarray,
    goal: np.ndarray,
    v0: np.ndarray,
    vf: np.ndarray,
    tf: float,
    a0: np.ndarray | None,
    af: np.ndarray | None,
    feasible_at: Callable[[float], bool] | None,
    extra: str = "",
    words: str | None = None,
) -> str:
    """The likely cause of an infeasible plan, in words, from cheap physical checks.

    ``feasible_at(tf)`` (optional) re-solves at another final time; it tells a too-short ``t_f`` from
    an impossible set of constraints. ``words`` replaces ``limits.describe()`` in the message.
    """
    described = words or limits.describe()
    why = check_boundary(limits, start, goal, v0, vf, a0, af)
    if why:
        return why
    dist = float(np.linalg.norm(goal - start))
    t_lo = min_time_bound(limits, start, goal, v0, vf)
    move = f"this {dist:.3g} m move"
    if tf < t_lo:
        return (
            f"t_f = {tf:.3g} s is too short to reach the goal with {described}: "
            f"{move} needs at least {t_lo:.3g} s"
        )
    if feasible_at is not None:
        t_long = max(3.0 * tf, 3.0 * t_lo, tf + 2.0)
        if feasible_at(t_long):
            return (
                f"t_f = {tf:.3g} s is too short to reach the goal with {described}; {move} is feasible "
                f"with t_f = {t_long:.3g} s (acceleration bound: >= {t_lo:.3g} s); try --free-tf"
            )
        return (
            f"no trajectory meets the limits ({described}, z >= {limits.z_min:.3g} m){extra} "
            f"even with t_f = {t_long:.3g} s; check the boundary velocities and accelerations against the floor "
            "and the tilt limit"
        )
    return f"the limits ({described}){extra} admit no trajectory in t_f = {tf:.3g} s"


class _Stage:
    """A core and the problem built from it."""

    def __init__(self, core: _Core) -> None:
        self.core = core
        self.problem = cp.Problem(cp.Minimize(core.cost_expr), core.constraints)


class ConvexPlanner:
    """Fixed-final-time convex planner, built once and re-solved with new endpoints or ``t_f``.

    Parameters
    ----------
    limits : Limits
        Vehicle limits.
    nodes : int
        Number of intervals N (N+1 knots), >= 2.
    objective : Objective or str
        ``energy`` (default), ``fuel`` or ``accel2``.
    hold : Hold or str
        ``foh`` (default) or ``zoh``: the thrust's hold between knots, integrated exactly.
    pin_a0, pin_af : bool
        Make the initial / final acceleration boundary conditions (``a0`` / ``af`` in :meth:`solve`).
    screen : bool
        Constraint screening (default on): solve first without the speed limit and the altitude floor,
        which are rarely active; if that optimum meets both it is optimal for the full problem (whose
        feasible set it relaxes), otherwise the full problem -- built on first need -- is solved. The
        speed limit's second-order cones are ~40 % of the solve time.

    Notes
    -----
    ``accel2`` does not penalize σ, so the relaxation can be loose there; it reports ``sigma = ||T||``
    and instead checks that ``||T_k|| >= ρ1`` at every knot (the only part of the nonconvex thrust set the
    relaxation could miss), raising :class:`GuidanceInaccurate` if not.
    """

    def __init__(
        self,
        limits: Limits,
        nodes: int = DEFAULT_NODES,
        objective: Objective | str = Objective.ENERGY,
        hold: Hold | str = Hold.FOH,
        pin_a0: bool = False,
        pin_af: bool = False,
        screen: bool = True,
    ) -> None:
        if not isinstance(limits, Limits):
            raise GuidanceError(f"limits must be a Limits, got {type(limits).__name__}")
        if not isinstance(nodes, int | np.integer) or nodes < 2:
            raise GuidanceError(f"nodes must be an integer >= 2, got {nodes!r}")
        try:
            self.objective = Objective(objective)
            self.hold = Hold(hold)
        except ValueError as exc:
            raise GuidanceError(
                f"{exc}; objectives: {[o.value for o in Objective]}, holds: {[h.value for h in Hold]}"
            ) from exc
        self.limits = limits
        self.nodes = int(nodes)
        self._args = (limits, self.nodes, self.objective, self.hold, pin_a0, pin_af)
        self._screen = _Stage(_Core(*self._args, state_limits=False)) if screen else None
        self._full: _Stage | None = None if screen else _Stage(_Core(*self._args))
        self._last: _Stage = self._screen or self._full
        self._bc: tuple = ()
        self.last_solver_ms = math.nan

    @property
    def full(self) -> _Stage:
        """The full problem (built on first use when screening)."""
        if self._full is None:
            self._full = _Stage(_Core(*self._args))
        return self._full

    @property
    def problem(self) -> cp.Problem:
        """The cvxpy problem of the last solve."""
        return self._last.problem

    @property
    def core(self) -> _Core:
        """Variables and parameters of the last solve."""
        return self._last.core

    def _feasible_at(self, tf: float) -> bool:
        stage = self.full
        stage.core.set_boundary(*self._bc)
        stage.core.set_tf(tf)
        try:
            stage.problem.solve(**CAREFUL_OPTS)
        except cp.error.SolverError:
            return False
        return stage.problem.status == cp.OPTIMAL

    def solve(
        self,
        start: Sequence[float],
        goal: Sequence[float],
        tf: float,
        v0: Sequence[float] = (0.0, 0.0, 0.0),
        vf: Sequence[float] = (0.0, 0.0, 0.0),
        a0: Sequence[float] | None = None,
        af: Sequence[float] | None = None,
        explain: bool = True,
        j0: Sequence[float] | None = None,
    ) -> Plan:
        """Plan from ``start`` (velocity ``v0``) to ``goal`` (velocity ``vf``) in ``tf`` seconds.

        Parameters
        ----------
        start, goal : sequence of float
            (3,) positions [m], world frame.
        tf : float
            Final time [s].
        v0, vf : sequence of float
            (3,) boundary velocities [m/s], world frame.
        a0, af : sequence of float, optional
            (3,) boundary accelerations [m/s²] (required when pinned at construction; zero = hover).
        explain : bool
            On infeasibility, diagnose the cause (may cost one more solve at a longer ``t_f``).
        j0 : sequence of float, optional
            (3,) current rate of the acceleration (thrust rate over the mass) [m/s³], world frame, with a pinned
            ``a0``: the bounded thrust change then continues from it instead of from rest (None: rest).

        Returns
        -------
        Plan

        Raises
        ------
        GuidanceError
            Malformed input (NaN, wrong shape, t_f <= 0).
        GuidanceInfeasible
            No trajectory meets the limits; the message gives the likely cause.
        GuidanceInaccurate
            The solver's answer is inaccurate or the relaxation is not lossless.
        """
        bc = _boundary(start, goal, v0, vf, a0, af)
        tf = as_positive("t_f", tf)
        if j0 is not None and not self._args[4]:
            raise GuidanceError("j0 continues the thrust rate from a pinned start: build the planner with pin_a0")
        rate = None if j0 is None else as_vec3("j0", j0)
        why = check_boundary(self.limits, *bc)
        if why:
            raise GuidanceInfeasible(f"{self.objective.value} plan is infeasible: {why}")
        what = f"{self.objective.value} plan"
        self._bc = (*bc, rate)

        def cause() -> str:
            if not explain:
                return f"no trajectory meets the limits in t_f = {tf:.3g} s"
            return explain_infeasible(self.limits, *bc[:4], tf, bc[4], bc[5], self._feasible_at)

        ms = 0.0
        # An infeasible screening relaxation proves the full problem infeasible too.
        for stage in (self._screen, self._full) if self._screen is not None else (self.full,):
            stage = stage or self.full
            self._last = stage
            stage.core.set_boundary(*self._bc)
            stage.core.set_tf(tf)
            ms += solve_problem(stage.problem, cause, what)
            try:
                plan = plan_from_core(stage.core, tf, ms, str(stage.problem.status))
            except GuidanceInaccurate:
                # One careful re-solve before giving up (see FAST_OPTS).
                ms += solve_problem(stage.problem, cause, what, careful=True)
                plan = plan_from_core(stage.core, tf, ms, str(stage.problem.status))
            self.last_solver_ms = float(stage.problem.solver_stats.solve_time or 0.0) * 1e3
            if stage.core.state_limits or _meets_state_limits(plan, self.limits):
                return plan
        raise AssertionError("unreachable: the full problem is always the last stage")


def _meets_state_limits(plan: Plan, lim: Limits) -> bool:
    """Whether a screened plan meets the speed limit and the floor at every knot (1 µm, 1 µm/s slack)."""
    speed = float(np.linalg.norm(plan.v, axis=1).max())
    return speed <= lim.speed_max + STATE_TOL_M and float(plan.r[:, 2].min()) >= lim.z_min - STATE_TOL_M


def _boundary(start, goal, v0, vf, a0, af) -> tuple:
    """Validate boundary conditions; returns arrays (start, goal, v0, vf, a0|None, af|None)."""
    return (
        as_vec3("start", start),
        as_vec3("goal", goal),
        as_vec3("v0", v0),
        as_vec3("vf", vf),
        None if a0 is None else as_vec3("a0", a0),
        None if af is None else as_vec3("af", af),
    )


def plan_from_core(core: _Core, tf: float, solve_ms: float, status: str, obstacles: tuple = ()) -> Plan:
    """Check losslessness and state consistency of a solved core, and package it as a Plan."""
    lim, N = core.limits, core.nodes
    m = lim.mass
    u = np.asarray(core.u.value)
    s = np.asarray(core.s.value)
    thrust = m * u
    tn = np.linalg.norm(thrust, axis=1)
    name = core.objective.value
    if core.objective is Objective.ACCEL2:
        # σ is not in this objective; only ||T|| >= ρ1 could be lost by the relaxation.
        short = float(np.max(lim.thrust_min - tn))
        if short > LOSSLESS_RTOL * lim.thrust_max:
            raise GuidanceInaccurate(
                f"accel2 plan dips {short:.3g} N below thrust_min = {lim.thrust_min:.4g} N (the relaxation is "
                "not lossless without σ in the objective); use energy or fuel"
            )
        sigma, gap = tn, 0.0
    else:
        sigma = m * s
        gap = float(np.max(sigma - tn))
        if gap > LOSSLESS_RTOL * lim.thrust_max:
            k = int(np.argmax(sigma - tn))
            raise GuidanceInaccurate(
                f"{name} plan is not lossless: σ exceeds ||T|| by {gap:.3g} N at knot {k} of {N} "
                f"(tolerance {LOSSLESS_RTOL * lim.thrust_max:.2g} N); likely an arc where the lower bound "
                f"thrust_min = {lim.thrust_min:.4g} N binds and the objective is flat there"
            )
    t = np.linspace(0.0, tf, N + 1)
    acc = u + lim.g
    r0, v0 = np.asarray(core.p_r0.value), np.asarray(core.p_v0.value)
    r, v = propagate(r0, v0, acc, t, core.hold)
    dev = float(max(np.abs(r - core.r.value).max(), np.abs(v - core.v.value).max() * tf))
    if dev > STATE_TOL_M:
        dt = tf / N
        # Intervals of minutes (t_f = 1e5 s): fewer nodes would make them longer, not the problem better scaled.
        cause = "poor scaling, try fewer nodes"
        if dt > LONG_INTERVAL_S:
            cause = (f"t_f = {tf:g} s is very long for the move ({N} intervals of {dt:.3g} s); plan a shorter "
                     "t_f (quadmj plan --free-tf finds the best one)")  # fmt: skip
        raise GuidanceInaccurate(
            f"{name} plan: the solver's knot states sit {dev:.3g} m from the exact integration of its thrust "
            f"(tolerance {STATE_TOL_M:g} m); likely cause: {cause}"
        )
    return Plan(
        t=t, r=r, v=v, thrust=thrust, hold=core.hold.value, sigma=sigma, objective=name, tf=tf, mass=m,
        thrust_min=lim.thrust_min, thrust_max=lim.thrust_max, tilt_max_deg=lim.tilt_max_deg,
        speed_max=lim.speed_max, z_min=lim.z_min, gravity=lim.g, status=status, solve_ms=solve_ms,
        cost=core.physical_cost(thrust, tf), lossless_gap=max(gap, 0.0), obstacles=obstacles,
    )  # fmt: skip


def plan_trajectory(
    limits: Limits,
    start: Sequence[float],
    goal: Sequence[float],
    tf: float,
    v0: Sequence[float] = (0.0, 0.0, 0.0),
    vf: Sequence[float] = (0.0, 0.0, 0.0),
    objective: Objective | str = Objective.ENERGY,
    nodes: int = DEFAULT_NODES,
    hold: Hold | str = Hold.FOH,
) -> Plan:
    """One-shot convenience: build a :class:`ConvexPlanner` and solve once (see its docs)."""
    return ConvexPlanner(limits, nodes=nodes, objective=objective, hold=hold).solve(start, goal, tf, v0, vf)
