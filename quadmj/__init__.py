"""quadmj: a guidance, navigation and control lab for quadrotors on MuJoCo.

Conventions, written once (see :mod:`quadmj.plant` for the tangent state):

- World frame: z up, gravity along -z. Body frame: x forward, z along the rotors' thrust.
- Quaternions are MuJoCo's ``(w, x, y, z)`` everywhere in quadmj (viser uses the same order;
  Rerun and SciPy use ``(x, y, z, w)`` and are converted at their boundary only).
"""

from __future__ import annotations

__version__ = "0.1.0"

from quadmj.errors import QuadmjError  # noqa: E402

__all__ = ["QuadmjError", "__version__"]
