"""Keep-out zones for guidance: spheres and vertical (infinite) cylinders, world frame, z up.

A planner's sphere may move at a constant velocity (its centre at plan time ``t`` is ``center + velocity t``):
SCvx then keeps each checkpoint of the path out of the sphere where it is at that checkpoint's time. A
:class:`MovingSphere` is a sphere of the *world* that starts moving at a flight time; a re-planner sees it at
its current position and velocity and predicts it at constant velocity (:meth:`MovingSphere.seen`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadmj.errors import GuidanceError

__all__ = ["Sphere", "Cylinder", "MovingSphere", "Obstacle", "obstacle_from_dict", "parse_obstacle", "planner_zone",
           "keepout_metrics"]  # fmt: skip


def _finite(name: str, x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError) as exc:
        raise GuidanceError(f"{name} must be a number, got {x!r}") from exc
    if not math.isfinite(v):
        raise GuidanceError(f"{name} must be finite, got {v}")
    return v


@dataclass(frozen=True)
class Sphere:
    """Ball to stay out of: ``||r - center|| >= radius``.

    Attributes
    ----------
    center : tuple of float
        (3,) centre [m], world frame.
    radius : float
        Radius [m].
    """

    center: tuple[float, float, float]
    radius: float
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m/s]: the centre at plan time t is center + v t

    def __post_init__(self) -> None:
        c = tuple(_finite("sphere center", x) for x in np.asarray(self.center, dtype=object).reshape(-1))
        if len(c) != 3:
            raise GuidanceError(f"sphere center must be 3 numbers, got {len(c)}")
        r = _finite("sphere radius", self.radius)
        if r <= 0:
            raise GuidanceError(f"sphere radius must be > 0, got {r}")
        v = tuple(_finite("sphere velocity", x) for x in np.asarray(self.velocity, dtype=object).reshape(-1))
        if len(v) != 3:
            raise GuidanceError(f"sphere velocity must be 3 numbers, got {len(v)}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "radius", r)
        object.__setattr__(self, "velocity", v)

    @property
    def moving(self) -> bool:
        """True when the sphere has a velocity."""
        return any(x != 0.0 for x in self.velocity)

    def anchor_at(self, t: np.ndarray) -> np.ndarray:
        """(n, 3) centre [m] at plan times ``t`` (n,) [s]."""
        t = np.asarray(t, dtype=float).reshape(-1, 1)
        return np.array(self.center) + t * np.array(self.velocity)

    def clearance(self, r: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
        """Signed distance of points ``r`` (n, 3) [m] to the surface; negative inside.

        ``t`` (n,) [s]: the plan times of the points (a moving sphere is where it is then); None: at t = 0.
        """
        c = np.array(self.center) if t is None or not self.moving else self.anchor_at(t).reshape(np.shape(r))
        return np.linalg.norm(np.asarray(r, float) - c, axis=-1) - self.radius

    def axes(self) -> np.ndarray:
        """(3,) mask of the world axes the keep-out distance depends on."""
        return np.ones(3)

    @property
    def anchor(self) -> np.ndarray:
        """(3,) point whose masked distance defines the zone [m]."""
        return np.array(self.center)

    def to_dict(self) -> dict:
        """JSON form (``velocity`` only when moving)."""
        d = {"kind": "sphere", "center": list(self.center), "radius": self.radius}
        if self.moving:
            d["velocity"] = list(self.velocity)
        return d

    def __str__(self) -> str:
        x, y, z = self.center
        moving = " moving at ({:g}, {:g}, {:g}) m/s".format(*self.velocity) if self.moving else ""
        return f"sphere at ({x:g}, {y:g}, {z:g}) m, radius {self.radius:g} m{moving}"


@dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder of infinite height to stay out of: ``||(r_x, r_y) - (x, y)|| >= radius``.

    Attributes
    ----------
    x, y : float
        Axis position [m], world frame.
    radius : float
        Radius [m].
    """

    x: float
    y: float
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", _finite("cylinder x", self.x))
        object.__setattr__(self, "y", _finite("cylinder y", self.y))
        r = _finite("cylinder radius", self.radius)
        if r <= 0:
            raise GuidanceError(f"cylinder radius must be > 0, got {r}")
        object.__setattr__(self, "radius", r)

    def clearance(self, r: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
        """Signed horizontal distance of points ``r`` (n, 3) [m] to the surface; negative inside (``t``: unused)."""
        r = np.asarray(r, float)
        return np.hypot(r[..., 0] - self.x, r[..., 1] - self.y) - self.radius

    moving = False

    def anchor_at(self, t: np.ndarray) -> np.ndarray:
        """(n, 3) the anchor at plan times ``t`` (n,) [s] (a cylinder does not move)."""
        return np.broadcast_to(self.anchor, (np.asarray(t).size, 3)).copy()

    def axes(self) -> np.ndarray:
        """(3,) mask of the world axes the keep-out distance depends on."""
        return np.array([1.0, 1.0, 0.0])

    @property
    def anchor(self) -> np.ndarray:
        """(3,) point whose masked distance defines the zone [m]."""
        return np.array([self.x, self.y, 0.0])

    def to_dict(self) -> dict:
        """JSON form."""
        return {"kind": "cylinder", "x": self.x, "y": self.y, "radius": self.radius}

    def __str__(self) -> str:
        return f"cylinder at ({self.x:g}, {self.y:g}) m, radius {self.radius:g} m"


@dataclass(frozen=True)
class MovingSphere:
    """A sphere of the world that moves at constant velocity from a flight time on.

    It stays at ``sphere.center`` until flight time ``t_move`` [s], then moves at ``velocity`` [m/s] (world
    frame). Planners get :meth:`seen`: the sphere as observed at a flight time, predicted at constant velocity.
    """

    sphere: Sphere
    velocity: tuple[float, float, float]
    t_move: float

    def __post_init__(self) -> None:
        v = tuple(_finite("sphere velocity", x) for x in np.asarray(self.velocity, dtype=object).reshape(-1))
        if len(v) != 3:
            raise GuidanceError(f"sphere velocity must be 3 numbers, got {len(v)}")
        t = _finite("sphere start time", self.t_move)
        if t < 0:
            raise GuidanceError(f"a sphere's start time must be >= 0 s, got {t}")
        object.__setattr__(self, "velocity", v)
        object.__setattr__(self, "t_move", t)

    @property
    def radius(self) -> float:
        """Radius [m]."""
        return self.sphere.radius

    def center_at(self, t: np.ndarray) -> np.ndarray:
        """(n, 3) centre [m] at flight times ``t`` (n,) [s]."""
        t = np.asarray(t, dtype=float).reshape(-1, 1)
        return np.array(self.sphere.center) + np.maximum(t - self.t_move, 0.0) * np.array(self.velocity)

    def velocity_at(self, t: float) -> np.ndarray:
        """(3,) velocity [m/s] at flight time ``t`` [s]."""
        return np.array(self.velocity) if t >= self.t_move else np.zeros(3)

    def clearance_at(self, r: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Signed distance [m] of points ``r`` (n, 3) at flight times ``t`` (n,) to the surface; negative inside."""
        return np.linalg.norm(np.asarray(r, float) - self.center_at(t), axis=-1) - self.radius

    def seen(self, t_seen: float, t0: float) -> Sphere:
        """The planner's sphere: observed at flight time ``t_seen``, predicted at constant velocity.

        Its plan time 0 is flight time ``t0``.
        """
        v = self.velocity_at(t_seen)
        c = self.center_at(np.array([t_seen]))[0] + v * (t0 - t_seen)
        return Sphere(tuple(c), self.radius, tuple(v))

    def to_dict(self) -> dict:
        """JSON form."""
        return {"kind": "moving_sphere", "center": list(self.sphere.center), "radius": self.radius,
                "velocity": list(self.velocity), "t_move": self.t_move}  # fmt: skip

    def __str__(self) -> str:
        x, y, z = self.sphere.center
        vx, vy, vz = self.velocity
        return (f"sphere at ({x:g}, {y:g}, {z:g}) m, radius {self.radius:g} m, moving at ({vx:g}, {vy:g}, {vz:g}) "
                f"m/s from t = {self.t_move:g} s")  # fmt: skip


Obstacle = Sphere | Cylinder


def planner_zone(o: Obstacle | MovingSphere, t_seen: float = 0.0, t0: float = 0.0, margin: float = 0.0) -> Obstacle:
    """The keep-out zone a planner uses for a world obstacle seen at flight time ``t_seen`` (plan t = 0 at ``t0``).

    ``margin`` [m] widens it (room for the tracking error: the world's zone is what the vehicle must not enter).
    """
    z = o.seen(t_seen, t0) if isinstance(o, MovingSphere) else o
    if margin <= 0:
        return z
    if isinstance(z, Sphere):
        return Sphere(z.center, z.radius + margin, z.velocity)
    return Cylinder(z.x, z.y, z.radius + margin)


def obstacle_from_dict(d: dict) -> Obstacle:
    """Inverse of ``to_dict``; refuses unknown kinds and keys."""
    if not isinstance(d, dict):
        raise GuidanceError(f"an obstacle must be an object, got {d!r}")
    kind = d.get("kind")
    keys = {"sphere": {"kind", "center", "radius"}, "cylinder": {"kind", "x", "y", "radius"}}
    if kind not in keys:
        raise GuidanceError(f"unknown obstacle kind {kind!r}; valid: sphere, cylinder")
    if set(d) != keys[kind] and not (kind == "sphere" and set(d) == keys[kind] | {"velocity"}):
        raise GuidanceError(f"{kind} needs exactly the keys {sorted(keys[kind])}, got {sorted(d)}")
    if kind == "sphere":
        return Sphere(tuple(d["center"]), d["radius"], tuple(d.get("velocity", (0.0, 0.0, 0.0))))
    return Cylinder(d["x"], d["y"], d["radius"])


def parse_obstacle(text: str) -> Obstacle | MovingSphere:
    """Parse a keep-out zone (metres, world frame).

    ``sphere:X,Y,Z,R``, ``sphere:X,Y,Z,R@T:VX,VY,VZ`` (moving at V m/s from flight time T s: a
    :class:`MovingSphere`) or ``cylinder:X,Y,R``.
    """
    head, at, motion = text.partition("@")
    if at:
        zone = parse_obstacle(head)
        t_txt, colon, v_txt = motion.partition(":")
        if not isinstance(zone, Sphere) or not colon:
            raise GuidanceError(f"obstacle {text!r}: expected sphere:X,Y,Z,R@T:VX,VY,VZ (only spheres move)")
        try:
            t_move, vel = float(t_txt), [float(x) for x in v_txt.split(",")]
        except ValueError as exc:
            raise GuidanceError(f"obstacle {text!r}: numbers expected in @T:VX,VY,VZ") from exc
        if len(vel) != 3:
            raise GuidanceError(f"obstacle {text!r}: the velocity needs 3 numbers, got {len(vel)}")
        return MovingSphere(zone, tuple(vel), t_move)
    kind, _, rest = text.partition(":")
    try:
        nums = [float(s) for s in rest.split(",")] if rest else []
    except ValueError as exc:
        raise GuidanceError(f"obstacle {text!r}: numbers expected after '{kind}:'") from exc
    if kind == "sphere" and len(nums) == 4:
        return Sphere(tuple(nums[:3]), nums[3])
    if kind == "cylinder" and len(nums) == 3:
        return Cylinder(*nums)
    raise GuidanceError(f"obstacle {text!r}: expected sphere:X,Y,Z,R or cylinder:X,Y,R")


def keepout_metrics(specs, pos: np.ndarray, dt: float, placed=()) -> dict:
    """``min_clearance_m``: a flown path's least distance from keep-out zones [m] (negative: ``keepout_entered``).

    ``specs``: :func:`parse_obstacle` texts (``guidance.obstacles``: a moving sphere where it is at each step);
    ``pos`` (N, 3) the body origin's true positions [m, world] at steps ``0 .. N-1`` of ``dt`` [s] (NaN rows skipped);
    ``placed``: zones placed in flight (a viewer's) as ``(zone, k_from, k_to)``, counted over their steps only.
    """
    pos = np.asarray(pos, dtype=float)
    ok = np.all(np.isfinite(pos), axis=1)
    steps = np.arange(len(pos))
    zones = [(parse_obstacle(spec), 0, len(pos)) for spec in specs] + list(placed)
    best, when = np.inf, None
    for o, k_from, k_to in zones:
        sel = ok & (steps >= k_from) & (steps < k_to)
        p, t = pos[sel], dt * steps[sel]
        c = o.clearance_at(p, t) if isinstance(o, MovingSphere) else o.clearance(p)
        if len(c) and float(c.min()) < best:
            best, when = float(c.min()), float(t[int(np.argmin(c))])
    if when is None:
        return {"min_clearance_m": None, "min_clearance_t_s": None, "keepout_entered": None}
    return {"min_clearance_m": best, "min_clearance_t_s": when, "keepout_entered": bool(best < 0)}
