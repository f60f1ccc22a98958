"""The seed's Problem 4 as written (minimum fuel with log-mass), with its CVX script's bugs fixed.

Problem 4 (seed, section I.D), with ``u = thrust/m`` (acceleration command), ``σ = Γ/m``, ``z = log m``
and ``N`` intervals, ``N+1`` knots, ``NΔt = t_f``::

    max  z_N
    s.t. r_k+1 = r_k + Δt/2 (v_k + v_k+1) - Δt²/12 (u_k+1 - u_k)          (sign fixed, see 9 below)
         v_k+1 = v_k + Δt/2 (u_k + u_k+1) + g Δt                           (g the gravity vector, z up)
         z_k+1 = z_k - αΔt/2 (σ_k + σ_k+1)
         ||u_k|| <= σ_k,   0 <= σ_k <= μ2,k [1 - (z_k - z0,k)]
         z0,k = log(m_i - α ρ2 kΔt) <= z_k <= log m_i,   μ2,k = ρ2 exp(-z0,k)
         z_0 = log m_i,  r_z,k >= 0,  r_0, v_0, r_N, v_N given

The bound on ``σ`` is the first-order Taylor expansion of ``ρ2 e^{-z}`` about ``z0,k``; as ``e^{-z}`` is
convex, the tangent lies below it, so the bound is conservative. The objective is scaled by the constant
``1/(α g)`` (it is ``∫σ dt`` in m/s), which does not change the minimizer but keeps Clarabel's tolerances
meaningful for a small ``α``. As written, Problem 4 has no tilt cone, no speed limit, no lower thrust
bound (μ1 = 0) and the floor ``r_z >= 0``; this module keeps it that way.

Fixes to the CVX script of the seed's Fig. 7 (each needed for it to compute Problem 4):

1. No objective: the script never states ``maximize(z(N))``, so CVX solves a feasibility problem. Added.
2. ``v(:,k+1) = ...`` and ``z(1,k+1) = ...`` are assignments, not constraints (``==``): velocity and mass
   dynamics were not imposed. Made equalities.
3. Only ``z(1)`` is fixed: the initial position/velocity and the final conditions ``r(t_f) = ṙ(t_f) = 0``
   are missing. Added (generalized to a goal and a final velocity).
4. ``z(:) >= 0`` means ``m >= 1 kg`` (``z = log m``); it is not in Problem 4 and makes a 0.65 kg vehicle
   infeasible. Removed; the bound ``z_k >= z0,k`` is the right one.
5. ``z_0 = m_t - a*rho2*dt*(k-1)`` is a *mass*, while the text's ``z0`` is a log-mass; ``m_2 = rho2/z_0`` is
   right only because of that (``ρ2 e^{-log m} = ρ2/m``). Renamed: ``m_lo,k`` (mass), ``z0,k = log m_lo,k``,
   ``μ2,k = ρ2 exp(-z0,k)`` as in the text.
6. ``zl = log(m_t)`` is assigned but ``z(1,k) <= z1`` uses the undefined ``z1``. Fixed: ``z_k <= log m_i``.
7. Gravity: Problem 4 writes ``- gΔt`` (g a magnitude) while ``r'' = u + g`` and the script's
   ``+ g_plan*dt`` treat ``g`` as the vector; consistent only if ``g_plan = (0, 0, -9.81)``. We use the world
   gravity vector, z up, and ``+ gΔt`` everywhere.
8. The second loop ``for k=1:N`` has no ``end`` before ``cvx end`` (and ``cvx begin``/``cvx end`` are
   ``cvx_begin``/``cvx_end``). Structural; not applicable in Python.
9. The position update's ``+ Δt²/12 (u_k+1 - u_k)`` has the wrong sign. With the trapezoidal velocity
   update, exact integration of the first-order hold ``u(t) = u_k + (u_k+1 - u_k)τ`` gives
   ``r_k+1 = r_k + Δt/2 (v_k + v_k+1) - Δt²/12 (u_k+1 - u_k)`` (= ``r_k + Δt v_k + Δt²(a_k/3 + a_k+1/6)``);
   the printed sign is the exact response to the time-reversed ramp and misplaces the position by
   ``Δt²/6 |u_k+1 - u_k|`` per step. Fixed (tested against the closed-form integral).
10. Problem 4 says "for k = 0, ..., N" for the dynamics, which would reach knot N+1; they run over
    ``k = 0..N-1``. The script's ``N`` columns span ``(N-1)Δt``; we use ``N+1`` knots with ``NΔt = t_f``.
11. ``m_i - α ρ2 t_f`` must stay positive for ``z0,k`` to exist; checked, with a typed error.

A quadrotor burns no fuel: ``z`` is the paper's bookkeeping. The returned plan's ``thrust`` is
``m_i u_k`` (so ``thrust/mass`` is the planned acceleration and :meth:`Plan.sample` is exact); the thrust
of the paper's variable-mass vehicle, ``exp(z_k) u_k``, differs from it by the relative mass loss
``1 - m_k/m_i <= α ρ2 t_f / m_i``. With a small ``α`` the path agrees with the ``fuel`` objective of
:mod:`quadmj.guidance.lcvx` without its tilt and speed limits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cvxpy as cp
import numpy as np

from quadmj.errors import GuidanceError, GuidanceInaccurate
from quadmj.guidance.defaults import ALPHA_MIN, DEFAULT_ALPHA
from quadmj.guidance.lcvx import (
    DEFAULT_NODES,
    LOSSLESS_RTOL,
    STATE_TOL_M,
    _boundary,
    explain_infeasible,
    quadrature_weights,
    solve_problem,
)
from quadmj.guidance.limits import Limits, as_positive
from quadmj.guidance.plan import Hold, Plan, propagate

__all__ = ["SeedFuelPlanner", "DEFAULT_ALPHA", "ALPHA_MIN", "paper_position_step", "fixed_position_step"]

# Problem 4 has no tilt or speed limit; its plans carry these values to say "not constrained".
UNCONSTRAINED_TILT_DEG = 89.999
UNCONSTRAINED_SPEED = 1e6


def paper_position_step(r: np.ndarray, v0: np.ndarray, v1: np.ndarray, u0: np.ndarray, u1: np.ndarray,
                        dt: float) -> np.ndarray:  # fmt: skip
    """Position update as printed in Problem 4: ``r + Δt/2 (v0 + v1) + Δt²/12 (u1 - u0)`` [m]."""
    return r + dt / 2 * (v0 + v1) + dt**2 / 12 * (u1 - u0)


def fixed_position_step(r: np.ndarray, v0: np.ndarray, v1: np.ndarray, u0: np.ndarray, u1: np.ndarray,
                        dt: float) -> np.ndarray:  # fmt: skip
    """Position update used here: ``r + Δt/2 (v0 + v1) - Δt²/12 (u1 - u0)``, exact for a first-order hold [m]."""
    return r + dt / 2 * (v0 + v1) - dt**2 / 12 * (u1 - u0)


class SeedFuelPlanner:
    """The seed's Problem 4 (fixed ``t_f``), built once with parameters and re-solved.

    Parameters
    ----------
    limits : Limits
        Only ``mass`` (m_i), ``thrust_max`` (ρ2) and ``gravity`` are used: Problem 4 has no tilt, speed or
        lower thrust limit, and its floor is ``r_z >= 0``.
    nodes : int
        Number of intervals N.
    alpha : float
        Fuel rate α [kg/(N s)]: ``ṁ = -α Γ``.
    """

    objective = "seed-fuel"

    def __init__(self, limits: Limits, nodes: int = DEFAULT_NODES, alpha: float = DEFAULT_ALPHA) -> None:
        if not isinstance(limits, Limits):
            raise GuidanceError(f"limits must be a Limits, got {type(limits).__name__}")
        if not isinstance(nodes, int | np.integer) or nodes < 2:
            raise GuidanceError(f"nodes must be an integer >= 2, got {nodes!r}")
        self.limits, self.nodes, self.alpha = limits, int(nodes), as_positive("alpha", alpha)
        if self.alpha < ALPHA_MIN:
            raise GuidanceError(
                f"alpha = {self.alpha:g} kg/(N s) is below {ALPHA_MIN:g}: the mass it burns is lost in the solver's "
                "tolerance; for the alpha -> 0 limit plan with --objective fuel"
            )
        N, g = self.nodes, limits.g
        self.log_mi = math.log(limits.mass)
        self.r = cp.Variable((N + 1, 3), name="r")
        self.v = cp.Variable((N + 1, 3), name="v")
        self.u = cp.Variable((N + 1, 3), name="u")  # acceleration command thrust/m [m/s^2]
        self.s = cp.Variable(N + 1, name="sigma")  # Γ/m [m/s^2]
        self.z = cp.Variable(N + 1, name="z")  # log mass [log kg]
        self.p_r0, self.p_rf = cp.Parameter(3, name="r0"), cp.Parameter(3, name="rf")
        self.p_v0, self.p_vf = cp.Parameter(3, name="v0"), cp.Parameter(3, name="vf")
        self.p_h = cp.Parameter(nonneg=True, name="dt")
        self.p_h2 = cp.Parameter(nonneg=True, name="dt/2")
        self.p_q12 = cp.Parameter(nonneg=True, name="dt^2/12")
        self.p_ah2 = cp.Parameter(nonneg=True, name="alpha dt/2")
        # z0,k, μ2,k and μ2,k (1 + z0,k) depend on Δt through log(m_i - α ρ2 kΔt): one parameter each,
        # so that σ_k <= μ2,k (1 + z0,k) - μ2,k z_k is DPP (parameter times variable only).
        self.p_zlo = cp.Parameter(N + 1, name="z0")
        self.p_mu2 = cp.Parameter(N + 1, nonneg=True, name="mu2")
        self.p_c = cp.Parameter(N + 1, name="mu2(1+z0)")
        r, v, u, s, z = self.r, self.v, self.u, self.s, self.z
        G = np.tile(g, (N, 1))
        cons = [
            r[1:] == r[:-1] + self.p_h2 * (v[:-1] + v[1:]) - self.p_q12 * (u[1:] - u[:-1]),
            v[1:] == v[:-1] + self.p_h2 * (u[:-1] + u[1:]) + self.p_h * G,
            z[1:] == z[:-1] - self.p_ah2 * (s[:-1] + s[1:]),
            cp.norm(u, 2, axis=1) <= s,
            s >= 0,
            s <= self.p_c - cp.multiply(self.p_mu2, z),
            z >= self.p_zlo,
            z <= self.log_mi,
            z[0] == self.log_mi,
            r[:, 2] >= 0,
            r[0] == self.p_r0,
            v[0] == self.p_v0,
            r[N] == self.p_rf,
            v[N] == self.p_vf,
        ]
        # max z_N, scaled by the constant 1/(α g) (a change of units, not of the minimizer).
        self.problem = cp.Problem(cp.Minimize((self.log_mi - z[N]) / (self.alpha * limits.g0)), cons)
        self.log_mass: np.ndarray | None = None

    def set_tf(self, tf: float) -> None:
        """Set every Δt-dependent parameter for final time ``tf`` [s]."""
        lim, N = self.limits, self.nodes
        burn = self.alpha * lim.thrust_max * tf
        if burn >= lim.mass:
            raise GuidanceError(
                f"alpha = {self.alpha:g} kg/(N s) is too large for t_f = {tf:.3g} s: the mass bound "
                f"m_i - α ρ2 t_f = {lim.mass - burn:.3g} kg must stay positive"
            )
        dt = tf / N
        self.p_h.value, self.p_h2.value, self.p_q12.value = dt, dt / 2, dt * dt / 12
        self.p_ah2.value = self.alpha * dt / 2
        m_lo = lim.mass - self.alpha * lim.thrust_max * dt * np.arange(N + 1)
        z_lo = np.log(m_lo)
        mu2 = lim.thrust_max * np.exp(-z_lo)
        self.p_zlo.value, self.p_mu2.value, self.p_c.value = z_lo, mu2, mu2 * (1 + z_lo)

    def _paper_limits(self) -> Limits:
        """Limits with Problem 4's constraints only, for explaining infeasibility."""
        lim = self.limits
        return Limits(mass=lim.mass, thrust_min=0.0, thrust_max=lim.thrust_max,
                      tilt_max_deg=UNCONSTRAINED_TILT_DEG, speed_max=UNCONSTRAINED_SPEED, z_min=0.0,
                      gravity=lim.gravity)  # fmt: skip

    def _feasible_at(self, tf: float) -> bool:
        try:
            self.set_tf(tf)
            self.problem.solve(solver=cp.CLARABEL)
        except (cp.error.SolverError, GuidanceError):
            return False
        return self.problem.status == cp.OPTIMAL

    def solve(
        self,
        start: Sequence[float],
        goal: Sequence[float],
        tf: float,
        v0: Sequence[float] = (0.0, 0.0, 0.0),
        vf: Sequence[float] = (0.0, 0.0, 0.0),
        explain: bool = True,
    ) -> Plan:
        """Solve Problem 4 from ``start``/``v0`` to ``goal``/``vf`` in ``tf`` seconds (world frame, SI).

        ``explain`` (default True) diagnoses an infeasible problem, possibly with one more solve.

        Returns
        -------
        Plan
            With ``hold = "foh"`` on the acceleration, ``thrust = m_i u``, ``sigma = m_i σ`` and
            ``cost = ∫||thrust|| dt`` (trapezoid) [N s]; ``self.log_mass`` holds ``z_k``. Its
            ``tilt_max_deg`` / ``speed_max`` are :data:`UNCONSTRAINED_TILT_DEG` / :data:`UNCONSTRAINED_SPEED`
            (Problem 4 has neither limit).
        """
        bc = _boundary(start, goal, v0, vf, None, None)
        tf = as_positive("t_f", tf)
        self.set_tf(tf)
        self.p_r0.value, self.p_rf.value, self.p_v0.value, self.p_vf.value = bc[:4]
        plim = self._paper_limits()

        def cause() -> str:
            if not explain:
                return f"no trajectory meets Problem 4's constraints in t_f = {tf:.3g} s"
            return explain_infeasible(plim, *bc[:4], tf, None, None, self._feasible_at,
                                      words=f"thrust <= {plim.thrust_max:.3g} N (mass {plim.mass:.3g} kg; Problem 4 "
                                      "has no tilt or speed limit)")  # fmt: skip

        ms = solve_problem(self.problem, cause, "seed-fuel plan (Problem 4)", careful=True)
        return self._package(tf, ms)

    def _package(self, tf: float, ms: float) -> Plan:
        lim, N = self.limits, self.nodes
        u, s = np.asarray(self.u.value), np.asarray(self.s.value)
        un = np.linalg.norm(u, axis=1)
        gap = float(np.max(s - un)) * lim.mass
        if gap > LOSSLESS_RTOL * lim.thrust_max:
            k = int(np.argmax(s - un))
            raise GuidanceInaccurate(
                f"seed-fuel plan is not lossless: σ exceeds ||u|| by {gap / lim.mass:.3g} m/s^2 at knot {k} of {N}"
            )
        t = np.linspace(0.0, tf, N + 1)
        r, v = propagate(self.p_r0.value, self.p_v0.value, u + lim.g, t, Hold.FOH)
        dev = float(max(np.abs(r - self.r.value).max(), np.abs(v - self.v.value).max() * tf))
        if dev > STATE_TOL_M:
            raise GuidanceInaccurate(
                f"seed-fuel plan: solver states sit {dev:.3g} m from the exact integration of its thrust"
            )
        self.log_mass = np.asarray(self.z.value).copy()
        thrust = lim.mass * u
        w = quadrature_weights(N, Hold.FOH)
        return Plan(
            t=t, r=r, v=v, thrust=thrust, hold=Hold.FOH.value, sigma=lim.mass * s, objective=self.objective,
            tf=tf, mass=lim.mass, thrust_min=0.0, thrust_max=lim.thrust_max,
            tilt_max_deg=UNCONSTRAINED_TILT_DEG, speed_max=UNCONSTRAINED_SPEED, z_min=0.0, gravity=lim.g,
            status=str(self.problem.status), solve_ms=ms,
            cost=float(tf / N * w @ np.linalg.norm(thrust, axis=1)), lossless_gap=max(gap, 0.0),
        )  # fmt: skip
