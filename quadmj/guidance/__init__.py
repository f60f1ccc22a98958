"""Convex guidance for the point-mass quadrotor of the seed's section I.D (numbers only, no MuJoCo).

- :mod:`~quadmj.guidance.limits`: :class:`Limits` (mass, thrust, tilt, speed, floor, gravity).
- :mod:`~quadmj.guidance.lcvx`: the energy / fuel cone program by lossless convexification, built once.
- :mod:`~quadmj.guidance.seed_fuel`: the seed's Problem 4 as written, its CVX script fixed.
- :mod:`~quadmj.guidance.free_tf`: golden-section search over the final time.
- :mod:`~quadmj.guidance.scvx`: keep-out spheres and cylinders by successive convexification.
- :mod:`~quadmj.guidance.plan`: the :class:`Plan` result, JSON, exact sampling at any rate.
- :mod:`~quadmj.guidance.minsnap`: minimum-snap baseline (Richter, Bry & Roy 2013).
- :mod:`~quadmj.guidance.fast`: :class:`Replanner`, the same plan re-solved in flight in about a millisecond
  (compiled interior point of :mod:`~quadmj.guidance.ipm`, cvxpy + Clarabel as fallback).
- :mod:`~quadmj.guidance.codegen`: C sources of the re-planning problem (``quadmj plan --codegen``).
"""

from __future__ import annotations

import importlib

# Where each public name lives. Imported on first use (PEP 562): the cone programs import cvxpy, which a
# flight without guidance never needs.
_HOME = {
    "FreeTfResult": "free_tf", "plan_free_tf": "free_tf", "ConvexPlanner": "lcvx", "Objective": "lcvx",
    "plan_trajectory": "lcvx", "Limits": "limits", "min_time_bound": "limits", "MinSnap": "minsnap",
    "Cylinder": "obstacles", "Sphere": "obstacles", "parse_obstacle": "obstacles", "Hold": "plan", "Plan": "plan",
    "Trajectory": "plan", "propagate": "plan", "ScvxPlanner": "scvx", "min_clearance": "scvx",
    "SeedFuelPlanner": "seed_fuel", "Replan": "fast", "Replanner": "fast", "Solver": "fast",
}  # fmt: skip


def __getattr__(name: str):
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module 'quadmj.guidance' has no attribute {name!r}")
    return getattr(importlib.import_module(f"quadmj.guidance.{home}"), name)


__all__ = [
    "ConvexPlanner",
    "Cylinder",
    "FreeTfResult",
    "Hold",
    "Limits",
    "MinSnap",
    "Objective",
    "Plan",
    "Replan",
    "Replanner",
    "ScvxPlanner",
    "SeedFuelPlanner",
    "Solver",
    "Sphere",
    "Trajectory",
    "min_clearance",
    "min_time_bound",
    "parse_obstacle",
    "plan_free_tf",
    "plan_trajectory",
    "propagate",
]
