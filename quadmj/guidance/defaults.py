"""Guidance defaults the command line needs before any problem is built (no solver is imported here).

The cone programs' modules (:mod:`~quadmj.guidance.lcvx`, :mod:`~quadmj.guidance.seed_fuel`) import cvxpy,
about 0.4 s and 40 MB of every command's start; ``quadmj fly`` needs none of it, so the values its parser and
the other commands' parsers show live here and those modules re-export them.
"""

from __future__ import annotations

__all__ = ["DEFAULT_NODES", "DEFAULT_ALPHA", "ALPHA_MIN"]

DEFAULT_NODES = 50  # intervals N of a plan's discretization
# Fuel rate α [kg/(N s)] of the seed's Problem 4: small, so the mass (and the path) barely changes over a flight.
DEFAULT_ALPHA = 1e-4
# Below this the mass lost over a flight (α ρ2 t_f, ~1e-11 of a 0.65 kg vehicle) is under the solver's
# tolerances: Clarabel then reports the problem infeasible or badly scaled, and the words would blame the
# boundary conditions. α -> 0 is the fuel objective of lcvx, which is what such a request means.
ALPHA_MIN = 1e-12
