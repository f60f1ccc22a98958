"""Convex guidance for the point-mass quadrotor of the seed's section I.D (numbers only, no MuJoCo).

- :mod:`~quadmj.guidance.limits`: :class:`Limits` (mass, thrust, tilt, speed, floor, gravity).
- :mod:`~quadmj.guidance.lcvx`: the energy / fuel cone program by lossless convexification, built once.
- :mod:`~quadmj.guidance.seed_fuel`: the seed's Problem 4 as written, its CVX script fixed.
- :mod:`~quadmj.guidance.free_tf`: golden-section search over the final time.
- :mod:`~quadmj.guidance.scvx`: keep-out spheres and cylinders by successive convexification.
- :mod:`~quadmj.guidance.plan`: the :class:`Plan` result, JSON, exact sampling at any rate.
- :mod:`~quadmj.guidance.minsnap`: minimum-snap baseline (Richter, Bry & Roy 2013).
"""

from __future__ import annotations

from quadmj.guidance.free_tf import FreeTfResult, plan_free_tf
from quadmj.guidance.lcvx import ConvexPlanner, Objective, plan_trajectory
from quadmj.guidance.limits import Limits, min_time_bound
from quadmj.guidance.minsnap import MinSnap
from quadmj.guidance.obstacles import Cylinder, Sphere, parse_obstacle
from quadmj.guidance.plan import Hold, Plan, Trajectory, propagate
from quadmj.guidance.scvx import ScvxPlanner, min_clearance
from quadmj.guidance.seed_fuel import SeedFuelPlanner

__all__ = [
    "ConvexPlanner",
    "Cylinder",
    "FreeTfResult",
    "Hold",
    "Limits",
    "MinSnap",
    "Objective",
    "Plan",
    "ScvxPlanner",
    "SeedFuelPlanner",
    "Sphere",
    "Trajectory",
    "min_clearance",
    "min_time_bound",
    "parse_obstacle",
    "plan_free_tf",
    "plan_trajectory",
    "propagate",
]
