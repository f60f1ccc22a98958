"""Minimum-snap baseline: piecewise polynomials in closed form (Richter, Bry & Roy 2013).

Per axis, M segments between M+1 waypoints, each a polynomial of degree ``2K - 1 = 9`` (K = 5: position
to snap at both ends). Writing segment ``i`` through its endpoint derivatives ``d_i = A_i c_i`` (``A_i``
invertible), the cost ``Σ ∫ (p_i'''')² dt = Σ c_iᵀ Q_i c_i`` becomes ``dᵀ H d`` with
``H = blockdiag(A_i^-T Q_i A_i^-1)``. Shared derivatives at waypoints give continuity up to snap; ordering
the unique derivatives into fixed ``d_F`` and free ``d_P`` (``d = M [d_F; d_P]``) with
``R = Mᵀ H M``, the unconstrained optimum is ``d_P* = -R_PP^-1 R_FPᵀ d_F`` (their eq. 10).

Fixed: position at every waypoint; velocity, acceleration and jerk at both ends (rest and hover by
default). Free: everything else, snap at the ends included -- so a single segment is the degree-7
minimum-snap polynomial (e.g. rest to rest ``x0 + D(35s⁴ - 84s⁵ + 70s⁶ - 20s⁷)``).

No limits are enforced: this is the baseline the convex planners are compared with.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from quadmj.errors import GuidanceError
from quadmj.guidance.limits import Limits, as_positive, as_vec3
from quadmj.guidance.plan import Hold, Plan, propagate

__all__ = ["MinSnap", "K_DERIVS"]

K_DERIVS = 5  # derivatives 0..4 at each segment end; degree 2K - 1 = 9
_DEG = 2 * K_DERIVS - 1
_SNAP = 4


def _falling(j: int, q: int) -> float:
    """``j (j-1) ... (j-q+1)``: the factor of ``t^(j-q)`` in the q-th derivative of ``t^j``."""
    return float(math.perm(j, q)) if j >= q else 0.0


def _endpoint_map(tau: float) -> np.ndarray:
    """(2K, 2K) ``A``: derivatives 0..K-1 at t = 0, then at t = tau, from the coefficients."""
    A = np.zeros((2 * K_DERIVS, _DEG + 1))
    for q in range(K_DERIVS):
        A[q, q] = _falling(q, q)
        for j in range(q, _DEG + 1):
            A[K_DERIVS + q, j] = _falling(j, q) * tau ** (j - q)
    return A


def _snap_hessian(tau: float) -> np.ndarray:
    """(2K, 2K) ``Q`` with ``cᵀ Q c = ∫_0^tau (p'''')² dt``."""
    Q = np.zeros((_DEG + 1, _DEG + 1))
    for j in range(_SNAP, _DEG + 1):
        for k in range(_SNAP, _DEG + 1):
            p = j + k - 2 * _SNAP + 1
            Q[j, k] = _falling(j, _SNAP) * _falling(k, _SNAP) * tau**p / p
    return Q


class MinSnap:
    """Minimum-snap trajectory through waypoints, with :meth:`sample` like :class:`Plan`.

    Parameters
    ----------
    waypoints : array_like
        (M+1, 3) positions [m], world frame; the first is the start, the last the goal.
    tf : float
        Final time [s].
    times : array_like, optional
        (M+1,) waypoint times [s] from 0 to ``tf``; default: proportional to the distance between waypoints.
    v0, vf, a0, af, j0, jf : array_like
        (3,) boundary velocity [m/s], acceleration [m/s²] and jerk [m/s³], world frame (default 0:
        rest, hover).
    """

    objective = "minsnap"

    def __init__(
        self,
        waypoints: Sequence[Sequence[float]],
        tf: float,
        times: Sequence[float] | None = None,
        v0: Sequence[float] = (0.0, 0.0, 0.0),
        vf: Sequence[float] = (0.0, 0.0, 0.0),
        a0: Sequence[float] = (0.0, 0.0, 0.0),
        af: Sequence[float] = (0.0, 0.0, 0.0),
        j0: Sequence[float] = (0.0, 0.0, 0.0),
        jf: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        w = np.array(waypoints, dtype=float)
        if w.ndim != 2 or w.shape[1] != 3 or w.shape[0] < 2 or not np.all(np.isfinite(w)):
            raise GuidanceError("waypoints must be a finite (M+1, 3) array with M >= 1")
        self.tf = as_positive("t_f", tf)
        if times is None:
            seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
            seg = seg if seg.sum() > 0 else np.ones(len(seg))
            times = np.concatenate([[0.0], np.cumsum(seg) / seg.sum() * self.tf])
        knots = np.array(times, dtype=float).reshape(-1)
        if knots.shape != (w.shape[0],) or not np.all(np.diff(knots) > 0) or not np.all(np.isfinite(knots)):
            raise GuidanceError("waypoint times must be finite and strictly increasing, one per waypoint")
        if abs(knots[0]) > 1e-12 or abs(knots[-1] - self.tf) > 1e-9 * self.tf:
            raise GuidanceError(f"waypoint times must run from 0 to t_f = {self.tf}")
        self.waypoints, self.times = w, knots
        ends = {
            "start": [as_vec3("v0", v0), as_vec3("a0", a0), as_vec3("j0", j0)],
            "end": [as_vec3("vf", vf), as_vec3("af", af), as_vec3("jf", jf)],
        }
        self.coef = self._solve(ends)  # (M, 10, 3): per segment, per power, per axis
        self.cost = self._cost()

    def _solve(self, ends: dict) -> np.ndarray:
        """Richter et al.'s closed form, all three axes at once (same H, different d_F)."""
        w, taus = self.waypoints, np.diff(self.times)
        M, K = len(taus), K_DERIVS
        n_unique = (M + 1) * K  # derivative q at waypoint i -> index i*K + q
        fixed = np.zeros(n_unique, dtype=bool)
        values = np.zeros((n_unique, 3))
        for i in range(M + 1):
            fixed[i * K] = True
            values[i * K] = w[i]
        for q in range(1, 4):
            fixed[q], values[q] = True, ends["start"][q - 1]
            fixed[M * K + q], values[M * K + q] = True, ends["end"][q - 1]
        # Selection: segment i's endpoint vector d_i = (derivs at waypoint i, derivs at waypoint i+1).
        Msel = np.zeros((2 * K * M, n_unique))
        for i in range(M):
            for q in range(K):
                Msel[2 * K * i + q, i * K + q] = 1.0
                Msel[2 * K * i + K + q, (i + 1) * K + q] = 1.0
        H = np.zeros((2 * K * M, 2 * K * M))
        Ainv = []
        for i, tau in enumerate(taus):
            Ai = np.linalg.inv(_endpoint_map(tau))
            Ainv.append(Ai)
            H[2 * K * i : 2 * K * (i + 1), 2 * K * i : 2 * K * (i + 1)] = Ai.T @ _snap_hessian(tau) @ Ai
        R = Msel.T @ H @ Msel
        F, P = np.flatnonzero(fixed), np.flatnonzero(~fixed)
        d = values.copy()
        if P.size:
            d[P] = -np.linalg.solve(R[np.ix_(P, P)], R[np.ix_(P, F)] @ values[F])
        dseg = Msel @ d  # (2KM, 3)
        return np.stack([Ainv[i] @ dseg[2 * K * i : 2 * K * (i + 1)] for i in range(M)])

    def _cost(self) -> float:
        """∫ ||snap||² dt over all segments and axes [m²/s⁷]."""
        taus = np.diff(self.times)
        return float(
            sum(np.einsum("ja,jk,ka->", c, _snap_hessian(tau), c) for c, tau in zip(self.coef, taus, strict=True))
        )

    def derivative(self, t: np.ndarray, q: int) -> np.ndarray:
        """q-th time derivative at times ``t`` [s]: (len(t), 3), world frame (clamped to [0, t_f])."""
        tq = np.clip(np.asarray(t, dtype=float).reshape(-1), 0.0, self.tf)
        seg = np.clip(np.searchsorted(self.times, tq, side="right") - 1, 0, len(self.coef) - 1)
        tau = tq - self.times[seg]
        out = np.zeros((tq.size, 3))
        for j in range(q, _DEG + 1):
            out += _falling(j, q) * (tau ** (j - q))[:, None] * self.coef[seg, j]
        return out

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration, jerk at times ``t`` (each (len(t), 3), world frame).

        Like :meth:`Plan.sample`: before 0 the start; after ``t_f`` coasting from the final state with zero
        acceleration (at rest when ``vf = 0``).
        """
        tq = np.asarray(t, dtype=float).reshape(-1)
        if not np.all(np.isfinite(tq)):
            raise GuidanceError("sample times must be finite")
        pos, vel, acc, jerk = (self.derivative(tq, q) for q in range(4))
        after = tq > self.tf
        if np.any(after):
            end_p, end_v = self.derivative(np.array([self.tf]), 0)[0], self.derivative(np.array([self.tf]), 1)[0]
            pos[after] = end_p + end_v * (tq[after] - self.tf)[:, None]
            vel[after] = end_v
            acc[after] = 0.0
            jerk[after] = 0.0
        return pos, vel, acc, jerk

    def snap(self, t: np.ndarray) -> np.ndarray:
        """Snap at times ``t`` [m/s⁴]: (len(t), 3), world frame; zero after ``t_f``."""
        tq = np.asarray(t, dtype=float).reshape(-1)
        out = self.derivative(tq, 4)
        out[tq > self.tf] = 0.0
        return out

    def thrust(self, t: np.ndarray, limits: Limits) -> np.ndarray:
        """Thrust that flies the polynomial, ``m (a - g)`` [N]: (len(t), 3), world frame."""
        return limits.mass * (self.sample(t)[2] - limits.g)

    def to_plan(self, limits: Limits, nodes: int = 50) -> Plan:
        """A :class:`Plan` with the thrust ``m (a - g)`` at ``nodes + 1`` knots under a first-order hold.

        The knot states are the exact integration of that hold from the start (so the plan is
        self-consistent); they differ from the polynomial by the FOH error, ``O(Δt² · snap)``.
        ``cost`` is ``∫||snap||² dt`` [m²/s⁷]; limits are recorded, not enforced.
        """
        if not isinstance(nodes, int | np.integer) or nodes < 2:
            raise GuidanceError(f"nodes must be an integer >= 2, got {nodes!r}")
        t = np.linspace(0.0, self.tf, int(nodes) + 1)
        pos, vel, acc, _ = self.sample(t)
        thrust = limits.mass * (acc - limits.g)
        r, v = propagate(pos[0], vel[0], acc, t, Hold.FOH)
        tn = np.linalg.norm(thrust, axis=1)
        return Plan(
            t=t, r=r, v=v, thrust=thrust, hold=Hold.FOH.value, sigma=tn, objective=self.objective, tf=self.tf,
            mass=limits.mass, thrust_min=limits.thrust_min, thrust_max=limits.thrust_max,
            tilt_max_deg=limits.tilt_max_deg, speed_max=limits.speed_max, z_min=limits.z_min, gravity=limits.g,
            status="closed-form", solve_ms=0.0, cost=self.cost, lossless_gap=0.0,
        )  # fmt: skip
