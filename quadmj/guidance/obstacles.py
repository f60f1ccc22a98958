"""Keep-out zones for guidance: spheres and vertical (infinite) cylinders, world frame, z up."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadmj.errors import GuidanceError

__all__ = ["Sphere", "Cylinder", "Obstacle", "obstacle_from_dict", "parse_obstacle"]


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

    def __post_init__(self) -> None:
        c = tuple(_finite("sphere center", x) for x in np.asarray(self.center, dtype=object).reshape(-1))
        if len(c) != 3:
            raise GuidanceError(f"sphere center must be 3 numbers, got {len(c)}")
        r = _finite("sphere radius", self.radius)
        if r <= 0:
            raise GuidanceError(f"sphere radius must be > 0, got {r}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "radius", r)

    def clearance(self, r: np.ndarray) -> np.ndarray:
        """Signed distance of points ``r`` (n, 3) [m] to the surface; negative inside."""
        return np.linalg.norm(np.asarray(r, float) - np.array(self.center), axis=-1) - self.radius

    def axes(self) -> np.ndarray:
        """(3,) mask of the world axes the keep-out distance depends on."""
        return np.ones(3)

    @property
    def anchor(self) -> np.ndarray:
        """(3,) point whose masked distance defines the zone [m]."""
        return np.array(self.center)

    def to_dict(self) -> dict:
        """JSON form."""
        return {"kind": "sphere", "center": list(self.center), "radius": self.radius}

    def __str__(self) -> str:
        x, y, z = self.center
        return f"sphere at ({x:g}, {y:g}, {z:g}) m, radius {self.radius:g} m"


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

    def clearance(self, r: np.ndarray) -> np.ndarray:
        """Signed horizontal distance of points ``r`` (n, 3) [m] to the surface; negative inside."""
        r = np.asarray(r, float)
        return np.hypot(r[..., 0] - self.x, r[..., 1] - self.y) - self.radius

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


Obstacle = Sphere | Cylinder


def obstacle_from_dict(d: dict) -> Obstacle:
    """Inverse of ``to_dict``; refuses unknown kinds and keys."""
    if not isinstance(d, dict):
        raise GuidanceError(f"an obstacle must be an object, got {d!r}")
    kind = d.get("kind")
    keys = {"sphere": {"kind", "center", "radius"}, "cylinder": {"kind", "x", "y", "radius"}}
    if kind not in keys:
        raise GuidanceError(f"unknown obstacle kind {kind!r}; valid: sphere, cylinder")
    if set(d) != keys[kind]:
        raise GuidanceError(f"{kind} needs exactly the keys {sorted(keys[kind])}, got {sorted(d)}")
    if kind == "sphere":
        return Sphere(tuple(d["center"]), d["radius"])
    return Cylinder(d["x"], d["y"], d["radius"])


def parse_obstacle(text: str) -> Obstacle:
    """Parse ``sphere:X,Y,Z,R`` or ``cylinder:X,Y,R`` (metres, world frame)."""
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
