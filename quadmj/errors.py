"""Typed errors of quadmj: one small tree, each subclassing a builtin.

The CLI turns any :class:`QuadmjError` into one readable line and exit code 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

__all__ = [
    "QuadmjError",
    "ConfigError",
    "ModelError",
    "UncontrollableError",
    "ReferenceError_",
    "InfeasibleReference",
    "GuidanceError",
    "GuidanceInfeasible",
    "GuidanceInaccurate",
    "DivergenceError",
    "RunLogError",
]


class QuadmjError(Exception):
    """Root of every error a user can cause; printed as one line by the CLI."""


class ConfigError(QuadmjError, ValueError):
    """A scenario, option or argument is malformed, unknown or out of range."""


class ModelError(QuadmjError, ValueError):
    """An MJCF file is missing, malformed, or is not a multirotor quadmj can fly."""


class UncontrollableError(ModelError):
    """The airframe's linearization is not stabilizable; the message names the lost directions."""


class ReferenceError_(QuadmjError, ValueError):  # noqa: N801 - avoid shadowing builtin ReferenceError
    """A reference trajectory is malformed."""


class InfeasibleReference(ReferenceError_):
    """A reference demands more thrust or tilt than the airframe has; names the limit and the time."""


class GuidanceError(QuadmjError, ValueError):
    """A guidance problem is malformed (NaN, bad shapes, inconsistent bounds)."""


class GuidanceInfeasible(GuidanceError):
    """The convex guidance problem has no solution; the message gives the likely cause."""


class GuidanceInaccurate(GuidanceError):
    """The solver returned an inaccurate or non-lossless solution."""


class DivergenceError(QuadmjError, RuntimeError):
    """The simulation diverged (NaN/inf state, MuJoCo warning or fly-away); the partial log is kept."""


class RotorLost(DivergenceError):
    """A rotor stopped giving thrust (found by the rotor monitor) and the others cannot control the vehicle."""


class RunLogError(QuadmjError, ValueError):
    """A run directory or its files are missing, truncated or unreadable."""
