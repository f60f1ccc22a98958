"""Vehicle limits for guidance, input validation, and a physical lower bound on the flight time.

Guidance sees the airframe only through :class:`Limits`: a point mass with a gimballed total thrust
(the seed's single-rotor model, section I.D). The numbers come from the plant (which reads them from the
MJCF) via :meth:`Limits.from_plant`; this module never imports MuJoCo.

Frames: world, z up; gravity along -z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadmj.errors import GuidanceError

__all__ = [
    "Limits",
    "DEFAULT_TILT_MAX_DEG",
    "DEFAULT_SPEED_MAX",
    "as_vec3",
    "as_positive",
    "min_time_bound",
]

# A 40° tilt keeps the thrust's vertical share above cos 40° = 0.77, well inside the attitude range the
# hover-linearized LQR tracks; 10 m/s is beyond what an indoor/near-field lab move needs.
DEFAULT_TILT_MAX_DEG = 40.0
DEFAULT_SPEED_MAX = 10.0


def as_vec3(name: str, value: Any) -> np.ndarray:
    """Return ``value`` as a finite float (3,) array or raise :class:`GuidanceError` naming ``name``."""
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise GuidanceError(f"{name} must be 3 numbers, got {value!r}") from exc
    if arr.shape != (3,):
        raise GuidanceError(f"{name} must be 3 numbers, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise GuidanceError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def as_positive(name: str, value: Any) -> float:
    """Return ``value`` as a finite float > 0 or raise :class:`GuidanceError` naming ``name``."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise GuidanceError(f"{name} must be a number, got {value!r}") from exc
    if not (math.isfinite(x) and x > 0):
        raise GuidanceError(f"{name} must be finite and > 0, got {x}")
    return x


@dataclass(frozen=True)
class Limits:
    """Point-mass limits used by every guidance problem.

    Attributes
    ----------
    mass : float
        Vehicle mass [kg].
    thrust_min, thrust_max : float
        Bounds on the total collective thrust magnitude [N] (ρ1, ρ2 in the seed's Problem 2).
    tilt_max_deg : float
        Largest angle between the thrust vector and world up [deg].
    speed_max : float
        Largest speed ``||v||`` [m/s].
    z_min : float
        Altitude floor for the position ``r_z`` [m], world frame.
    gravity : tuple of float
        (3,) gravitational acceleration in the world frame [m/s^2]; must point along -z.
    jerk_max : float
        Largest ``||d(T/m)/dt||`` [m/s^3] (thrust rate; ``inf``: the seed's point mass, no limit).
    snap_max : float
        Largest change of that rate ``||d^2(T/m)/dt^2||`` [m/s^4], also from and to rest (``inf``: no limit).
        A quadrotor turns its thrust by rotating: the thrust rate bounds the body rates and its change the
        torques, so a plan that is to be *flown* needs both (:meth:`for_flight`).
    """

    mass: float
    thrust_min: float
    thrust_max: float
    tilt_max_deg: float = DEFAULT_TILT_MAX_DEG
    speed_max: float = DEFAULT_SPEED_MAX
    z_min: float = 0.0
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    jerk_max: float = math.inf
    snap_max: float = math.inf

    def __post_init__(self) -> None:
        for name in ("jerk_max", "snap_max"):
            x = float(getattr(self, name))
            if math.isnan(x) or x <= 0:
                raise GuidanceError(f"{name} must be > 0 (inf for no limit), got {x}")
            object.__setattr__(self, name, x)
        # Validate at the edge: every planner trusts these numbers afterwards.
        for name in ("mass", "thrust_max", "tilt_max_deg", "speed_max"):
            object.__setattr__(self, name, as_positive(name, getattr(self, name)))
        for name in ("thrust_min", "z_min"):
            x = float(getattr(self, name))
            if not math.isfinite(x):
                raise GuidanceError(f"{name} must be finite, got {x}")
            object.__setattr__(self, name, x)
        if self.thrust_min < 0 or self.thrust_min >= self.thrust_max:
            raise GuidanceError(
                f"need 0 <= thrust_min < thrust_max, got {self.thrust_min:.4g} N and {self.thrust_max:.4g} N"
            )
        if self.tilt_max_deg >= 90.0:
            raise GuidanceError(f"tilt_max_deg must be < 90 (thrust must point up), got {self.tilt_max_deg}")
        g = as_vec3("gravity", self.gravity)
        g0 = float(np.linalg.norm(g))
        if not (g[2] < 0 and math.hypot(g[0], g[1]) <= 1e-9 * g0):
            raise GuidanceError(f"gravity must point along world -z, got {g.tolist()}")
        object.__setattr__(self, "gravity", (float(g[0]), float(g[1]), float(g[2])))

    @classmethod
    def from_plant(
        cls,
        plant: Any,
        *,
        tilt_max_deg: float = DEFAULT_TILT_MAX_DEG,
        speed_max: float = DEFAULT_SPEED_MAX,
        z_min: float = 0.0,
    ) -> Limits:
        """Build limits from any object with ``mass``, ``thrust_min``, ``thrust_max`` and ``gravity``.

        Parameters
        ----------
        plant : object
            Typically :class:`quadmj.plant.Plant`: ``mass`` [kg]; ``thrust_min`` / ``thrust_max`` per-rotor
            arrays [N], summed here to the collective bounds; ``gravity`` (3,) [m/s^2] world.
        tilt_max_deg, speed_max, z_min : float
            Limits that are not properties of the airframe [deg, m/s, m].
        """
        try:
            lo = float(np.sum(np.asarray(plant.thrust_min, dtype=float)))
            hi = float(np.sum(np.asarray(plant.thrust_max, dtype=float)))
            return cls(
                mass=float(plant.mass),
                thrust_min=lo,
                thrust_max=hi,
                tilt_max_deg=tilt_max_deg,
                speed_max=speed_max,
                z_min=z_min,
                gravity=tuple(np.asarray(plant.gravity, dtype=float).reshape(3)),
            )
        except AttributeError as exc:
            raise GuidanceError(f"cannot read limits from {type(plant).__name__}: {exc}") from exc

    @classmethod
    def for_flight(
        cls,
        plant: Any,
        *,
        thrust_frac: float = 0.9,
        thrust_min_frac: float = 0.7,
        tilt_max_deg: float = 45.0,
        rate_max: float = 3.0,
        torque_frac: float = 0.15,
        speed_max: float = DEFAULT_SPEED_MAX,
        z_min: float = 0.0,
    ) -> Limits:
        """Limits for a plan the LQG will fly on ``plant`` (a :class:`quadmj.plant.Plant`), from its own numbers.

        Keeps ``1 - thrust_frac`` of the collective thrust for feedback and at least ``thrust_min_frac`` of
        the hover thrust (a vanishing thrust vector leaves the attitude undefined); bounds the thrust rate by
        ``rate_max`` [rad/s] of body rate at hover (``jerk_max = rate_max g``) and its change by
        ``torque_frac`` of the largest roll/pitch angular acceleration the rotors can give about hover
        (``snap_max = g alpha``), ``alpha = min over roll, pitch of sum_i |arm_i| (T_max - T_hover)_i / (2 I)``.
        """
        base = cls.from_plant(plant, tilt_max_deg=tilt_max_deg, speed_max=speed_max, z_min=z_min)
        g0 = base.g0
        # Control left above the trim (per unit, as the mixer is): rotors toward more thrust, moments either way.
        head = np.asarray(plant.ctrl_headroom, dtype=float)
        inertia = np.diag(np.asarray(plant.inertia, dtype=float))
        mixer = np.asarray(plant.mixer, dtype=float)
        alpha = min(float(np.abs(mixer[1 + i]) @ head) / 2.0 / inertia[i] for i in range(2))
        return cls(
            mass=base.mass, thrust_min=max(base.thrust_min, thrust_min_frac * base.hover_thrust),
            thrust_max=thrust_frac * base.thrust_max,
            tilt_max_deg=tilt_max_deg, speed_max=speed_max, z_min=z_min, gravity=base.gravity,
            jerk_max=rate_max * g0, snap_max=torque_frac * alpha * g0,
        )  # fmt: skip

    @property
    def g(self) -> np.ndarray:
        """(3,) gravity vector [m/s^2], world frame."""
        return np.array(self.gravity)

    @property
    def g0(self) -> float:
        """Gravity magnitude [m/s^2]."""
        return float(-self.gravity[2])

    @property
    def hover_thrust(self) -> float:
        """Collective thrust that balances gravity [N]."""
        return self.mass * self.g0

    @property
    def cos_tilt(self) -> float:
        """Cosine of the tilt limit."""
        return math.cos(math.radians(self.tilt_max_deg))

    def into_cone(self, a0: np.ndarray) -> tuple[np.ndarray, bool]:
        """``a0`` moved into the thrust cone (magnitude and tilt limits), and whether it had to move.

        ``a0`` [m/s², world] is ``T/m + g`` (a re-plan's start from the estimate's thrust).
        """
        T = self.mass * (a0 - self.g)
        tn = float(np.linalg.norm(T))
        lo, hi = self.thrust_min * (1 + 1e-6), self.thrust_max * (1 - 1e-6)
        moved = False
        if tn < 1e-9:
            return np.array([0.0, 0.0, lo / self.mass]) + self.g, True
        if T[2] / tn < self.cos_tilt + 1e-9:
            horiz = np.hypot(T[0], T[1])
            hdir = T[:2] / horiz if horiz > 0 else np.array([1.0, 0.0])
            c = self.cos_tilt + 1e-6
            s = math.sqrt(max(0.0, 1 - c * c))
            T = tn * np.array([s * hdir[0], s * hdir[1], c])
            moved = True
        if tn < lo or tn > hi:
            T = T * (min(max(tn, lo), hi) / tn)
            moved = True
        return T / self.mass + self.g, moved

    def describe(self) -> str:
        """One-line summary in words, used in error messages."""
        return (
            f"thrust in [{self.thrust_min:.3g}, {self.thrust_max:.3g}] N, tilt <= {self.tilt_max_deg:.3g} deg, "
            f"speed <= {self.speed_max:.3g} m/s (mass {self.mass:.3g} kg)"
        )

    def hover_problem(self) -> str | None:
        """Return why the vehicle cannot hover within its limits, or None if it can."""
        if self.thrust_max <= self.hover_thrust:
            return (
                f"thrust_max = {self.thrust_max:.4g} N cannot hold the weight "
                f"{self.hover_thrust:.4g} N of {self.mass:.4g} kg"
            )
        if self.thrust_min >= self.hover_thrust:
            return (
                f"thrust_min = {self.thrust_min:.4g} N exceeds the weight {self.hover_thrust:.4g} N: "
                "the vehicle cannot stop climbing"
            )
        return None


def _thrust_support(lim: Limits, d: np.ndarray) -> float:
    """Support function ``max T·d`` over the admissible thrust set (ball shell ∩ tilt cone) [N]."""
    psi = math.acos(float(np.clip(d[2], -1.0, 1.0)))  # angle between d and world up
    theta = math.radians(lim.tilt_max_deg)
    if psi <= theta:
        return lim.thrust_max
    off = psi - theta  # angle from d to the nearest cone generator
    if off <= math.pi / 2:
        return lim.thrust_max * math.cos(off)
    return lim.thrust_min * math.cos(off)


def _min_time_1d(dx: float, v0: float, vf: float, lo: float, hi: float) -> float:
    """Minimum time of ``x'' = a``, ``a in [lo, hi]``, from (0, v0) to (dx, vf): one switch, bang-bang."""
    if not (lo < 0 < hi):
        return 0.0
    best = math.inf
    for a1, a2 in ((hi, lo), (lo, hi)):
        # Phase 1 at a1 from v0 to vm, phase 2 at a2 from vm to vf; their distances sum to dx.
        coef = 1.0 / (2 * a1) - 1.0 / (2 * a2)
        rhs = dx + v0 * v0 / (2 * a1) - vf * vf / (2 * a2)
        if rhs / coef < 0:
            continue
        for vm in (math.sqrt(rhs / coef), -math.sqrt(rhs / coef)):
            t1, t2 = (vm - v0) / a1, (vf - vm) / a2
            if t1 >= -1e-12 and t2 >= -1e-12:
                best = min(best, max(t1, 0.0) + max(t2, 0.0))
    return 0.0 if math.isinf(best) else best


def min_time_bound(
    lim: Limits, start: np.ndarray, goal: np.ndarray, v0: np.ndarray, vf: np.ndarray
) -> float:
    """Lower bound on the flight time of any admissible trajectory [s].

    Along a unit direction ``d`` the acceleration ``a·d`` lies in ``[min, max]`` of ``T·d/m + g·d``
    over the admissible thrust set, and ``|v·d| <= speed_max``; the 1-D minimum-time (bang-bang)
    problem along ``d`` is a relaxation, so its time bounds ``t_f`` from below. The bound is the
    largest over the displacement direction and the world axes.
    """
    dr = np.asarray(goal, float) - np.asarray(start, float)
    dirs = [np.eye(3)[i] for i in range(3)]
    if np.linalg.norm(dr) > 0:
        dirs.append(dr / np.linalg.norm(dr))
    g = lim.g
    bound = 0.0
    for d in dirs:
        hi = _thrust_support(lim, d) / lim.mass + float(g @ d)
        lo = -_thrust_support(lim, -d) / lim.mass + float(g @ d)
        dx = float(dr @ d)
        bound = max(bound, _min_time_1d(dx, float(v0 @ d), float(vf @ d), lo, hi), abs(dx) / lim.speed_max)
    return bound
