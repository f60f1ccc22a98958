"""The physics step under a control period: quadmj's rule (:func:`substeps`), applied to a :class:`Plant`."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from quadmj.errors import ConfigError

if TYPE_CHECKING:
    from quadmj.plant import Plant

__all__ = ["substeps"]


def substeps(plant: Plant, control_dt: float, timestep: float = 0.0) -> int:
    """Physics steps per control step, choosing the physics step by quadmj's rule (applied to ``plant``).

    The control period is the user's (``run.control_dt``); the physics step follows it:

    * ``timestep > 0`` (``run.timestep``) overrides the model's step; it must divide the control period;
    * otherwise the model's step is kept when the control period is an integer multiple of it;
    * otherwise the physics runs at the largest step not above the model's that divides the control period
      (``control_dt / ceil(control_dt / h)``): a 10 ms model flown at 2 ms control runs its physics at 2 ms.
      Never coarser than the model's own step, so the model's stability margin is kept.

    Every change of step is added to ``plant.notices`` (printed, and kept in ``meta.json``).
    """
    if not (control_dt > 0 and np.isfinite(control_dt)):
        raise ConfigError(f"run.control_dt must be > 0 s, got {control_dt}")
    if not (timestep >= 0 and np.isfinite(timestep)):
        raise ConfigError(f"run.timestep must be >= 0 s (0: the model's), got {timestep}")
    h = float(timestep) if timestep > 0 else plant.timestep
    ratio = control_dt / h
    n = int(round(ratio))
    fits = n >= 1 and abs(ratio - n) <= 1e-9 * max(ratio, 1.0)
    if timestep > 0 and not fits:
        raise ConfigError(
            f"run.timestep = {timestep} s does not divide run.control_dt = {control_dt} s (ratio {ratio:.6g}); "
            f"choose control_dt / n for a whole n"
        )
    if not fits:
        n = max(1, int(np.ceil(ratio - 1e-9)))
        h = control_dt / n
    if abs(h - plant.timestep) > 1e-15:
        old = plant.timestep
        why = "run.timestep" if timestep > 0 else f"to divide the {control_dt * 1e3:g} ms control period"
        plant.use_timestep(h)
        plant.notices.append(f"physics step {h * 1e3:.4g} ms instead of the model's {old * 1e3:.4g} ms ({why})")
    return n
