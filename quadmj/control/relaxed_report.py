"""What each rotor loss leaves an airframe (``quadmj info``): hover with the heading, a relaxed hover, or neither.

:func:`loss_report` asks, for each rotor and (on a quadrotor) each opposite pair (:func:`opposite_pairs`), whether
the others still hold hover with its heading (:func:`quadmj.estimation.rotor_monitor.hover_margin`), else whether a
relaxed hover exists (:func:`quadmj.control.relaxed_equilibrium.relaxed_hover`), else why not. Re-exported by
:mod:`quadmj.control.relaxed`.

Frames and units: body frame of :mod:`quadmj.plant`; metres; margins as fractions of each actuator's range.
"""

from __future__ import annotations

import numpy as np

from quadmj.control.relaxed_equilibrium import NoRelaxedHover, _thrust_dir, relaxed_hover
from quadmj.plant import Plant

__all__ = ["opposite_pairs", "loss_report"]


def opposite_pairs(plant: Plant) -> list[tuple[int, int]]:
    """Pairs of rotors diametrically opposite about the centre of mass (in the plane across the thrust axis).

    ``|r_i + r_j| < 0.25 * size`` after projecting out the thrust direction; the quadrotor's two-rotor loss case
    of Mueller and D'Andrea (ICRA 2014).
    """
    e = _thrust_dir(plant)
    P = np.eye(3) - np.outer(e, e)
    pos = [P @ r.position_m for r in plant.rotors]
    out = []
    for i in range(len(pos)):
        for j in range(i + 1, len(pos)):
            if np.linalg.norm(pos[i] + pos[j]) < 0.25 * plant.size:
                out.append((i, j))
    return out


def loss_report(plant: Plant, pairs: bool | None = None) -> list[dict]:
    """What the loss of each rotor (and, on a quadrotor, of each opposite pair) leaves (``quadmj info``).

    Each entry: ``lost`` (rotor indices from 0), ``verdict`` (``"hover"``: the others still hold hover with its
    heading, margin from :func:`quadmj.estimation.rotor_monitor.hover_margin`; ``"relaxed"``: a relaxed hover,
    with its spin rate [rad/s], tilt [deg] and margin; ``"none"``: neither, with the reason in words),
    ``hover_margin`` and, where found, ``relaxed`` (:meth:`RelaxedHover.to_dict`).

    ``pairs`` (default: on a quadrotor) adds the opposite pairs (:func:`opposite_pairs`).
    """
    from quadmj.estimation.rotor_monitor import FLYABLE_MARGIN, hover_margin

    sets = [(i,) for i in range(plant.n_rotors)]
    if pairs if pairs is not None else plant.n_rotors == 4:
        sets += opposite_pairs(plant)
    out = []
    for lost in sets:
        hm = hover_margin(plant, plant.rotors[lost[0]].actuator_id) if len(lost) == 1 else -np.inf
        entry = {"lost": list(lost), "hover_margin": float(hm), "relaxed": None, "reason": None}
        if hm >= FLYABLE_MARGIN:
            entry["verdict"] = "hover"
        else:
            try:
                eq = relaxed_hover(plant, lost)
                entry["verdict"] = "relaxed"
                entry["relaxed"] = eq.to_dict()
            except NoRelaxedHover as exc:
                entry["verdict"] = "none"
                entry["reason"] = str(exc).split(": ", 2)[-1]
        out.append(entry)
    return out
