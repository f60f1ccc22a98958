"""Scheduled faults: rotor loss (one rotor or a set), motion-capture dropout / stuck reading / glitch, gusts, wind.

Faults act on the truth only (its own MjModel copy and its sensor stream); the estimator is never told.
The schedule is part of the scenario config and so is recorded in meta.json.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from quadmj.config import FaultConfig
from quadmj.errors import ConfigError
from quadmj.plant import Plant

__all__ = ["MocapMode", "FaultSchedule"]


class MocapMode(IntEnum):
    """What the motion-capture system delivers at a step."""

    OK = 0
    DROPOUT = 1
    STUCK = 2
    GLITCH = 3


class FaultSchedule:
    """Per-step fault state of a flight.

    Parameters
    ----------
    cfg : FaultConfig
        The schedule.
    truth : Plant
        The true vehicle (its model is modified for rotor faults and wind; never the estimator's).
    dt : float
        Control step [s].
    """

    def __init__(self, cfg: FaultConfig, truth: Plant, dt: float) -> None:
        self.cfg = cfg
        self.truth = truth
        self.dt = dt
        self.rotors = cfg.rotor_set  # the rotors that fail (indices among truth.rotors), together
        if cfg.rotor_start >= 0:
            beyond = [i for i in self.rotors if not 0 <= i < truth.n_rotors]
            if beyond:
                got = cfg.rotor_index if len(self.rotors) == 1 else f"{list(self.rotors)} (rotor {beyond[0]})"
                raise ConfigError(f"faults.rotor_index must be in 0..{truth.n_rotors - 1}, got {got}")
            if not 0 <= cfg.rotor_scale <= 1:
                raise ConfigError(f"faults.rotor_scale must be in [0, 1], got {cfg.rotor_scale}")
        self._rotor_k = int(round(cfg.rotor_start / dt)) if cfg.rotor_start >= 0 else -1
        self._gear0 = truth.model.actuator_gear.copy()
        self.steady_wind = np.array(cfg.wind, dtype=float)
        self.gust = np.array(cfg.gust_speed, dtype=float)
        self.active = (
            cfg.rotor_start >= 0 or cfg.mocap_dropout_start >= 0 or cfg.mocap_stuck_start >= 0
            or cfg.mocap_glitch_time >= 0 or cfg.gust_start >= 0 or bool(np.any(self.steady_wind))
        )  # fmt: skip
        self.has_wind = cfg.gust_start >= 0 or bool(np.any(self.steady_wind))
        self._glitch_done = False

    def at_step(self, k: int) -> None:
        """Apply model changes due at step ``k`` (rotor degradation: every rotor of the set at once)."""
        if k == self._rotor_k:
            for r in self.rotors:
                i = self.truth.rotors[r].actuator_id
                self.truth.model.actuator_gear[i] = self._gear0[i] * self.cfg.rotor_scale

    def wind(self, t: float) -> np.ndarray | None:
        """World air velocity [m/s] at time ``t`` (steady wind plus a 1 - cos gust), or None when calm."""
        if not self.has_wind:
            return None
        w = self.steady_wind.copy()
        c = self.cfg
        if c.gust_start >= 0 and c.gust_start <= t <= c.gust_start + c.gust_duration:
            w += self.gust * 0.5 * (1 - np.cos(2 * np.pi * (t - c.gust_start) / c.gust_duration))
        return w

    def mocap(self, t: float) -> MocapMode:
        """Motion-capture mode at time ``t``."""
        c = self.cfg
        if c.mocap_dropout_start >= 0 and c.mocap_dropout_start <= t < c.mocap_dropout_start + c.mocap_dropout_duration:
            return MocapMode.DROPOUT
        if c.mocap_stuck_start >= 0 and c.mocap_stuck_start <= t < c.mocap_stuck_start + c.mocap_stuck_duration:
            return MocapMode.STUCK
        if c.mocap_glitch_time >= 0 and not self._glitch_done and t >= c.mocap_glitch_time:
            return MocapMode.GLITCH
        return MocapMode.OK

    def glitch_used(self) -> None:
        """Mark the one-shot position glitch as delivered."""
        self._glitch_done = True

    def glitch_as_at(self, k: int, mocap_every: int) -> None:
        """Set the one-shot glitch's state to what it was when control step ``k`` began.

        Delivered when a motion-capture sample (a step that is a multiple of ``mocap_every``) neither dropped nor
        stuck came at or after its time and before ``k``. A loop that takes over mid-segment (the relaxed landing)
        calls it: the segment's table (:meth:`mocap_table` with ``carry``) has marked a glitch due later in the
        segment as delivered.
        """
        c = self.cfg
        if c.mocap_glitch_time < 0:
            return
        self._glitch_done = False
        first = int(np.ceil(c.mocap_glitch_time / self.dt - 1e-9))
        for kk in range(first, k):
            if kk % mocap_every == 0 and self.mocap(kk * self.dt) == MocapMode.GLITCH:
                self._glitch_done = True
                return

    # ------------------------------------------------------------------ whole-flight tables (compiled loop)
    @property
    def rotor_step(self) -> int:
        """Control step at which the rotor fault edits the model (-1: none)."""
        return self._rotor_k

    def wind_table(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) world air velocity [m/s] at each control time ``t`` (zeros when calm): :meth:`wind` per step."""
        out = np.zeros((len(t), 3))
        if self.has_wind:
            for k, tk in enumerate(t):
                out[k] = self.wind(float(tk))
        return out

    def mocap_table(self, t: np.ndarray, mocap_every: int, k0: int = 0, carry: bool = False) -> np.ndarray:
        """(N,) :class:`MocapMode` of each control step, as :meth:`mocap` and :meth:`glitch_used` play out.

        The one-shot glitch is pending from its time on and lands on the first motion-capture sample that is
        neither dropped nor stuck; the table marks that step only. ``t[0]`` is control step ``k0`` (motion
        capture samples the steps that are multiples of ``mocap_every``). With ``carry`` the delivered glitch
        stays delivered, so consecutive segments' tables make one flight's; otherwise the live schedule is
        left as it was.
        """
        out = np.zeros(len(t), dtype=np.int64)
        saved = self._glitch_done
        try:
            for i, tk in enumerate(t):
                mode = self.mocap(float(tk))
                if mode == MocapMode.GLITCH:
                    if (k0 + i) % mocap_every == 0:
                        self.glitch_used()
                    else:
                        mode = MocapMode.OK
                out[i] = mode
        finally:
            if not carry:
                self._glitch_done = saved
        return out
