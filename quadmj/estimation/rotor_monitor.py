"""Rotor-loss detection: each rotor's effectiveness from the wrench the IMU measures.

A dead rotor is not in the EKF's 16 states: its prediction keeps the rotor's commanded thrust, and the
innovation gates may then reject the measurements that would show the loss, so the estimate coasts on the
model (measured: with rotor 0 at 0 % from t = 2 s on os4, the estimate's own wrench residual stays consistent
with all four rotors until the vehicle tumbles). What shows the loss at once is the wrench the vehicle really
gets. Over a window of control steps the monitor compares

- **measured**: the body force ``m f`` (the accelerometer's specific force ``f``: thrust and drag, no gravity)
  and the body torque ``J alpha + omega x J omega`` (the gyro's rates ``omega`` and their central difference
  ``alpha``), less the rotor drag the model predicts at the estimate's velocity;
- **predicted**: the rotors' wrench ``W diag(s) T + b`` (:attr:`Plant.wrench_map`, :attr:`Plant.wrench_bias`)
  at the forces the actuators are asked for ``T`` (the estimate's rotor states, or the commands),

and solves for each rotor's effectiveness ``s`` by least squares (force rows scaled by 1/m, torque rows by the
inertia's scale). Healthy rotors read 0.9-1.13 over the shipped fault campaign (gusts, wind, IMU biases, mocap
faults; helix B, os4), a rotor at 65 % reads 0.61; a rotor at 0 % reads 0.0 ± 0.03 in the first 50 ms window
after it fails. A rotor is **lost** when its effectiveness stays below :data:`LOST_BELOW` for
:data:`CONFIRM` windows in a row while it is being asked for a real thrust (above :data:`ASKED_MIN` of its
range: a rotor commanded near zero says nothing), every other asked rotor reads in :data:`OTHERS_OK`, and at
most :data:`SATURATED_MAX` of the window's commands sit at a limit (a diverging flight, where every column is
garbage and the commands saturate, is not a rotor loss).

One low window is enough when the EKF's gate rejected the measurements in at least :data:`LOCKED_OUT` of its
rows: the filter's model is then as wrong as the monitor says (a second, independent witness), and the estimate
coasts on the healthy model while the vehicle tumbles, so a second window's wait costs the most. Measured on the
x250 losing rotor 0 in hover: the gyro is gated out from 4 ms after the loss to the gate timeout (0.1 s), a
verdict after one window (0.048 s instead of 0.098 s) cuts the relaxed hover's peak deviation from 1.11 m to
0.39 m. No fault of the reliability campaign gates the IMU out while one rotor reads lost.

**Two rotors lost together** (an opposite pair of a quadrotor: Mueller and D'Andrea's two-propeller case) read
as neither: a single-rotor hypothesis explains 0.24-0.30 of the deficit on the x250, the os4 and the PNPNPN
hexacopter (and on the cf2 without rotors 1 and 3, rotor 3 alone reads -0.86 explaining 0.93). So every pair is
fitted too, its two effectivenesses together (:meth:`RotorMonitor.pair_fit`, from the same normal equations), and
a pair is **lost** when both read below :data:`LOST_BELOW` while asked, the pair explains at least
:data:`EXPLAINED_MIN`, and it leaves at most :data:`PAIR_LEAVES` of what the best single hypothesis leaves (the
simpler explanation wins a tie: the PPNNPN hexacopter's rotor 0 lost reads as its two neighbours at 0.28 each,
explaining 0.89 against 1.00). The same confirmation (two windows, or one when locked out) decides. A single loss
never reads as a pair (the other rotor of every pair fits at about 1), so whenever no pair is lost the single
hypotheses decide exactly as before. **Three** rotors lost together are fitted the same way (every triple, three
unknowns, :meth:`RotorMonitor.triple_fit`), and win only where they leave at most :data:`PAIR_LEAVES` of what the
best pair or single leaves: the x250 without rotors 0, 1 and 2 read as the pair 0, 3 (-0.93 and 0.08) before.

**A force is not a rotor.** A deficit every rotor shares, with no torque missing, is an unmodelled force on the
body: at 4.4 m/s the 27 g cf2's body drag (MuJoCo's fluid forces, which the rotor drag model leaves out; with
``run.aero = false`` every rotor reads 0.99-1.01 there) made every rotor read 0.13-0.22 alone, each explaining
0.89, and rotor 1 was found lost in a healthy fuel-optimal move. So a constant body force
(three unknowns, :meth:`RotorMonitor.force_fit`) is fitted too, and a window whose force leaves at most
:data:`PAIR_LEAVES` of what the best rotor hypothesis (single, pair or triple) leaves gives no verdict: that drag
window's force explains 0.999. A lost rotor leaves its torque: its force explains 0.93 (cf2) and 0.28 (x250) of
the deficit, the rotor's own hypothesis 1.00, so the detections are the ones before (200 x250 helix B losses, 60
PNPNPN hexacopter and 40 cf2 hover losses re-flown: the same detections, peaks and landings).

With the full-state suite (the seed's: no IMU) the measured wrench comes from the measured state instead: the
body rates and the central difference of the world velocity.

Frames and units: body frame for the wrench (force [N], torque [N m] about the centre of mass), world for
velocities; seconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import NamedTuple

import numpy as np

from quadmj.jitcache import njit
from quadmj.plant import Plant
from quadmj.plant.compiled import quat_to_mat

__all__ = ["RotorMonitor", "RotorLoss", "MonitorModel", "MonitorWork", "drop_map", "collective", "hover_margin",
           "monitor_window", "normal_equations", "pair_fits", "LOST_BELOW", "CONFIRM", "LOCKED_OUT", "WINDOW_S",
           "PAIR_LEAVES"]  # fmt: skip

WINDOW_S = 0.05  # a check's window of control steps [s]
STRIDE_S = 0.01  # central-difference half-width for the angular acceleration [s]
LOST_BELOW = 0.3  # effectiveness below which a rotor is taken for lost
CONFIRM = 2  # consecutive windows
LOCKED_OUT = 0.8  # ... or one, when the EKF's gate rejected measurements in this fraction of its rows
ASKED_MIN = 0.1  # a rotor says something only when asked for this fraction of its thrust range
EXPLAINED_MIN = 0.8  # the lost rotor's hypothesis explains at least this fraction of the wrench deficit
PAIR_LEAVES = 0.5  # a pair's hypothesis leaves at most this fraction of what the best single one leaves unexplained
FLYABLE_MARGIN = 0.05  # hover without the rotor must leave every other actuator this fraction of its range
SATURATED_MAX = 0.35  # a window with more of its commands at a limit gives no verdict (a flight going wrong)


class MonitorModel(NamedTuple):
    """What :func:`monitor_window` needs of the vehicle and the flight, built once per monitor (body frame, SI)."""

    qa: int  # the free joint's qpos address
    da: int  # ... and dof address
    nq: int  # qpos size (the velocity's offset in a full state)
    imu: bool  # the measurements start with gyro and accelerometer (else they are the full state)
    h: int  # central-difference half-width [rows]
    dt: float  # control step [s]
    mass: float  # [kg]
    J: np.ndarray  # (3, 3) inertia about the centre of mass [kg m^2]
    drag: np.ndarray  # (6, 6) rotor drag, body twist -> body wrench
    W_rot: np.ndarray  # (6, n_rotors) the rotors' columns of the wrench map
    W_other: np.ndarray  # (6, n_other) the other actuators' columns
    other: np.ndarray  # (n_other,) int64 the other actuators' indices
    b: np.ndarray  # (6,) the actuators' constant wrench (Plant.wrench_bias)
    wts: np.ndarray  # (6,) row weights: 1/m on the force, 1/inertia scale on the torque
    g: np.ndarray  # (3,) gravity [m/s^2, world]
    rotor_cols: np.ndarray  # (n_rotors,) int64 the rotors' actuator indices
    act_ids: np.ndarray  # (na,) int64 the actuators with an activation state
    act0: int  # the first activation's index in a full state
    k_thr: np.ndarray  # (n_rotors,) thrust per unit control [N]
    c_thr: np.ndarray  # (n_rotors,) thrust at zero control [N]
    asked_min: np.ndarray  # (n_rotors,) mean thrust above which a rotor counts as asked [N]
    lo: np.ndarray  # (nu,) control limits
    hi: np.ndarray  # (nu,)


class MonitorWork(NamedTuple):
    """:func:`monitor_window`'s outputs, allocated once per monitor."""

    AtA: np.ndarray  # (n_rotors, n_rotors) normal equations
    Atb: np.ndarray  # (n_rotors,)
    s: np.ndarray  # (n_rotors,) each single-rotor hypothesis's effectiveness
    explained: np.ndarray  # (n_rotors,) ... and the fraction of the wrench deficit it explains
    asked: np.ndarray  # (n_rotors,) int64, 1 when the rotor is asked for thrust in the window
    deficit: np.ndarray  # (1,) |r|^2 of the weighted wrench deficit r against every rotor working
    force_sum: np.ndarray  # (3,) the sum over the rows of r's (weighted) force rows, for the body-force hypothesis


def _and(words: list[str]) -> str:
    """``a and b``, ``a, b and c``."""
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]


@dataclass(frozen=True)
class RotorLoss:
    """A rotor found lost, or a set of rotors found lost together.

    Attributes
    ----------
    lost : tuple of int
        The lost rotors' indices among :attr:`Plant.rotors` (from 0, actuator order): one, or a set.
    names : tuple of str
        Their MJCF names.
    t : float
        When the monitor decided [s].
    each : tuple of float
        Each lost rotor's effectiveness in the window that decided [-] (the set's hypothesis for a set).
    flyable : bool
        Whether the other actuators can still control the vehicle (hover thrust and three torques).
    margin : float
        Hover without them: the others' least margin, a fraction of their range (-inf: no hover).
    """

    lost: tuple[int, ...]
    names: tuple[str, ...]
    t: float
    each: tuple[float, ...]
    flyable: bool
    margin: float

    @property
    def index(self) -> int:
        """The lost rotor (the first of a set)."""
        return self.lost[0]

    @property
    def effectiveness(self) -> float:
        """The lost rotor's effectiveness (the largest of a set's) [-]."""
        return max(self.each)

    def message(self) -> str:
        """One line: which rotor(s), the effectiveness, when, and why the others cannot fly on (when not flyable)."""
        if len(self.lost) == 1:
            line = (f"rotor {self.index} ({self.names[0]}) lost: its effectiveness in the measured wrench is "
                    f"{self.each[0]:.2f} (detected at t = {self.t:.3f} s)")  # fmt: skip
        else:
            who = _and([f"{i} ({n})" for i, n in zip(self.lost, self.names, strict=True)])
            eff = _and([f"{e:.2f}" for e in self.each])
            line = (f"rotors {who} lost together: their effectiveness in the measured wrench is {eff} "
                    f"(detected at t = {self.t:.3f} s)")  # fmt: skip
        if self.flyable:
            return line
        spare = f"{100 * max(self.margin, 0.0):.0f} %"
        why = ("cannot give the hover thrust and torques" if not np.isfinite(self.margin)
               else f"hold hover only with {spare} of their range to spare: no control left")  # fmt: skip
        return f"{line}; the other rotors {why}"

    def metrics(self, onset: float | None, handling: str | None) -> dict:
        """The ``rotor_lost_*`` metrics (index, name and effectiveness: lists for a set).

        ``onset`` [s]: the scheduled fault's time when known (for the delay); ``handling``: how the others made up
        for it (``re-solved`` / ``re-mapped``; None when the flight ended).
        """
        one = len(self.lost) == 1
        return {"rotor_lost_handling": handling if self.flyable else None,
                "rotor_lost_index": self.index if one else list(self.lost),
                "rotor_lost_name": self.names[0] if one else list(self.names), "rotor_lost_detected_s": self.t,
                "rotor_lost_effectiveness": self.each[0] if one else list(self.each),
                "rotor_lost_delay_s": None if onset is None else self.t - onset}  # fmt: skip


class RotorMonitor:
    """Per-rotor effectiveness from the measured wrench, window by window (module docstring).

    Parameters
    ----------
    plant : Plant
        The controller's model (its rotors, wrench map, inertia, mass, rotor drag).
    dt : float
        Control step [s].
    imu : bool
        The measurement vector starts with the gyro [rad/s] and accelerometer [m/s^2] (imu-mocap suite);
        False: it is the full state (the seed's suite).
    """

    def __init__(self, plant: Plant, dt: float, imu: bool) -> None:
        self.plant, self.dt, self.imu = plant, float(dt), bool(imu)
        self.window = max(8, int(round(WINDOW_S / dt)))
        self.stride = max(1, int(round(STRIDE_S / dt)))
        m = plant.model
        self.qa, self.da, self.nq = plant.qpos_adr, plant.dof_adr, m.nq
        self.rotor_cols = np.array([r.actuator_id for r in plant.rotors], dtype=int)
        W = plant.wrench_map  # about the centre of mass, body frame
        other = np.setdiff1d(np.arange(plant.nu), self.rotor_cols).astype(np.int64)
        self._low = np.zeros(len(plant.rotors), dtype=int)  # consecutive low windows per rotor
        nr = len(plant.rotors)
        self._work = MonitorWork(AtA=np.empty((nr, nr)), Atb=np.empty(nr), s=np.empty(nr), explained=np.empty(nr),
                                 asked=np.empty(nr, dtype=np.int64), deficit=np.empty(1),
                                 force_sum=np.zeros(3))  # fmt: skip
        # the two-rotor hypotheses (every pair) and their consecutive low windows
        self.pairs = [(i, j) for i in range(nr) for j in range(i + 1, nr)]
        self._pair_i = np.array([i for i, _ in self.pairs], dtype=np.int64)  # the pairs' members, as index arrays
        self._pair_j = np.array([j for _, j in self.pairs], dtype=np.int64)
        self._pair_s = np.full((len(self.pairs), 2), np.nan)  # pair_fits' outputs, re-used every window
        self._pair_ex = np.zeros(len(self.pairs))
        self._low_pair = np.zeros(len(self.pairs), dtype=int)
        # the three-rotor hypotheses (a vehicle with four or more rotors), tried after the pairs
        self.triples = [tuple(c) for c in combinations(range(nr), 3)] if nr >= 4 else []
        self._tri = np.array(self.triples, dtype=np.int64).reshape(-1, 3)
        self._low_triple = np.zeros(len(self.triples), dtype=int)
        self._model = MonitorModel(
            qa=self.qa, da=self.da, nq=self.nq, imu=self.imu, h=self.stride, dt=self.dt, mass=plant.mass,
            J=np.ascontiguousarray(plant.inertia, dtype=float),
            drag=np.ascontiguousarray(plant.drag_matrix, dtype=float),
            W_rot=np.ascontiguousarray(W[:, self.rotor_cols], dtype=float),
            W_other=np.ascontiguousarray(W[:, other], dtype=float), other=other,
            b=np.asarray(plant.wrench_bias, dtype=float),
            wts=np.r_[np.full(3, 1.0 / plant.mass), np.full(3, 1.0 / float(np.sqrt(np.diag(plant.inertia)).mean()))],
            g=np.asarray(plant.gravity, dtype=float), rotor_cols=self.rotor_cols.astype(np.int64),
            act_ids=np.asarray(plant.act_ids, dtype=np.int64), act0=int(m.nq + m.nv),
            k_thr=np.array([r.thrust_per_ctrl_N for r in plant.rotors], dtype=float),
            c_thr=np.array([r.thrust_at_zero_N for r in plant.rotors], dtype=float),
            # a rotor is "asked" when its mean thrust in the window is above this [N]
            asked_min=plant.thrust_min + ASKED_MIN * (plant.thrust_max - plant.thrust_min),
            lo=plant.ctrl_min, hi=plant.ctrl_max,
        )  # fmt: skip
        self.rotor_cols = self._model.rotor_cols
        self.lost: RotorLoss | None = None
        self.last: np.ndarray | None = None  # the last window's effectiveness per rotor
        self._rows = 0  # the last window's rows in its normal equations
        # Can the vehicle fly without rotor i, or without a pair: the others hold hover with room to control
        # (hover_margin). Found when a loss is confirmed (or asked for): a flight that loses no rotor never needs
        # the linear programs, nor scipy.optimize's import (0.2 s of every flight's start).
        self._margins: np.ndarray | None = None
        self._pair_margins: dict[tuple[int, ...], float] = {}

    @property
    def margins(self) -> np.ndarray:
        """(n_rotors,) :func:`hover_margin` without each rotor (the fraction of range the others keep)."""
        if self._margins is None:
            self._margins = np.array([hover_margin(self.plant, int(col)) for col in self.rotor_cols])
        return self._margins

    def check(self, t: np.ndarray, est: np.ndarray, ctrl: np.ndarray, meas: np.ndarray,
              rejected: np.ndarray | None = None) -> RotorLoss | None:  # fmt: skip
        """Check one window of rows; the loss the first time one is confirmed, else None.

        Rows: times ``t`` (n,) [s], estimates ``est`` (n, ns), commands ``ctrl`` (n, nu), measurements ``meas``
        (n, m), and (optional) the EKF's rejected measurement groups per row ``rejected`` (n,): a low window
        whose rows the filter mostly rejected confirms at once (module docstring). One compiled call
        (:func:`monitor_window`).
        """
        if self.lost is not None:
            return None
        sat = self._window(est, ctrl, meas)
        if not np.isfinite(sat):  # too few rows, or a row not finite (a flight diverging): no verdict
            return None
        p, w = self.plant, self._work
        s, explained, asked = w.s, w.explained, w.asked > 0
        self.last = s.copy()
        # Commands at their limits: the controller is fighting something (or diverging), the fit says nothing.
        # Measured: a 90 % rotor during a mocap outage, diverging, read one rotor below 0.3 only in windows
        # with 75-95 % of the commands saturated; a rotor at 0 % is found before most commands saturate.
        if sat > SATURATED_MAX:
            self._low[:] = 0
            return None
        locked = rejected is not None and len(rejected) > 0 and float(np.mean(rejected > 0)) >= LOCKED_OUT
        need = 1 if locked else CONFIRM
        # Two rotors lost together (an opposite pair of a quadrotor): the pair's fit reads both lost and explains
        # the deficit. A single loss never reads so (the other rotor of any pair fits at ~1), so the single
        # hypotheses below decide exactly as before whenever no pair does.
        single = float(np.max(np.where(asked, explained, 0.0)))
        triple = self._triple_hit(asked, single)
        if triple is not None:  # three lost together: read so only when no pair (nor single) explains it as well
            self._low[:] = 0
            self._low_pair[:] = 0
            return self._confirm_set(self.triples, self._low_triple, *triple, need, float(t[-1]))
        self._low_triple[:] = 0
        pair = self._pair_hit(asked, single)
        if pair is not None:
            self._low[:] = 0
            return self._confirm_set(self.pairs, self._low_pair, *pair, need, float(t[-1]))
        self._low_pair[:] = 0
        best = int(np.argmax(np.where(asked, explained, -1.0)))  # the hypothesis that explains most
        hit = bool(asked[best] and s[best] < LOST_BELOW and explained[best] >= EXPLAINED_MIN)
        hit = hit and not self._force_explains(float(explained[best]))
        self._low[:] = 0 if not hit else np.where(np.arange(len(s)) == best, self._low + 1, 0)
        if self._low[best] < need:
            return None
        margin = float(self.margins[best])
        self.lost = RotorLoss((best,), (p.rotors[best].name,), float(t[-1]), (float(s[best]),),
                              bool(margin >= FLYABLE_MARGIN), margin)  # fmt: skip
        return self.lost

    def _confirm_set(self, sets: list, low: np.ndarray, k: int, s_set: np.ndarray, ex: float, need: int,
                     t: float) -> RotorLoss | None:  # fmt: skip
        """The loss of set ``k`` of ``sets`` (explaining ``ex``) once it reads low ``need`` windows in a row, else None.

        Counts this window in ``low`` (the other sets' counts reset); a window a body force explains as well
        (:meth:`_force_explains`) counts for none.
        """
        if self._force_explains(ex):
            low[:] = 0
            return None
        low[:] = np.where(np.arange(len(sets)) == k, low + 1, 0)
        if low[k] < need:
            return None
        lost = sets[k]
        margin = self._pair_margin(lost)
        self.lost = RotorLoss(lost, tuple(self.plant.rotors[i].name for i in lost), t,
                              tuple(float(x) for x in s_set), bool(margin >= FLYABLE_MARGIN), margin)  # fmt: skip
        return self.lost

    def force_fit(self) -> float:
        """The last window's body-force hypothesis: the fraction of the wrench deficit a constant force explains.

        Every rotor works and an unmodelled force, constant in the body frame over the window (three
        least-squares unknowns), acts: the body's own drag at speed, which the rotor drag model leaves out, reads
        so (a 27 g cf2 at 4.4 m/s: every rotor read 0.13-0.22 alone, explaining 0.89 each). A lost rotor leaves its
        torque, which no force explains.
        """
        w = self._work
        rr, n = float(w.deficit[0]), self._rows
        return float(w.force_sum @ w.force_sum) / (n * rr) if rr > 0.0 and n > 0 else 0.0

    def _force_explains(self, ex_set: float) -> bool:
        """Whether the body-force hypothesis leaves at most :data:`PAIR_LEAVES` of what the rotor set's leaves.

        Then the window is no verdict: the simpler physical explanation of a deficit without the set's torque.
        """
        return (1.0 - self.force_fit()) <= PAIR_LEAVES * (1.0 - ex_set)

    def pair_fit(self) -> tuple[np.ndarray, np.ndarray]:
        """The last window's two-rotor hypotheses: ``(s, explained)``, (n_pairs, 2) and (n_pairs,), over :attr:`pairs`.

        Hypothesis (i, j): every rotor works but rotors i and j, whose effectiveness is fitted together (two
        least-squares unknowns, the others held at 1); ``explained`` is the fraction of the wrench deficit
        (against all rotors working) the fit removes. From the normal equations of the window last checked.
        """
        s_out, ex = self._pair_fits()
        return s_out.copy(), ex.copy()

    def _pair_fits(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`pair_fit` into the monitor's own arrays (over-written by the next window's)."""
        w = self._work
        pair_fits(w.AtA, w.Atb, float(w.deficit[0]), self._pair_i, self._pair_j, self._pair_s, self._pair_ex)
        return self._pair_s, self._pair_ex

    def _pair_hit(self, asked: np.ndarray, single: float) -> tuple[int, np.ndarray, float] | None:
        """The pair hypothesis that reads both rotors lost and explains the deficit (the most so): ``(k, s, ex)``.

        ``single``: the fraction of the deficit the best single-rotor hypothesis explains; the pair must leave at
        most :data:`PAIR_LEAVES` of what that one leaves (the simpler explanation wins a tie: on a hexacopter,
        rotor 0 of PPNNPN lost reads as its two neighbours at 0.28 together, explaining 0.89 against the single
        hypothesis' 1.00). None when no pair does.
        """
        s_pair, ex = self._pair_fits()
        both = asked[self._pair_i] & asked[self._pair_j]
        ok = both & np.all(s_pair < LOST_BELOW, axis=1) & (ex >= EXPLAINED_MIN)
        ok &= (1.0 - ex) <= PAIR_LEAVES * (1.0 - single)
        if not ok.any():
            return None
        k = int(np.argmax(np.where(ok, ex, -1.0)))
        return k, s_pair[k].copy(), float(ex[k])

    def triple_fit(self) -> tuple[np.ndarray, np.ndarray]:
        """The last window's three-rotor hypotheses: ``(s, explained)``, (n_triples, 3) and (n_triples,).

        Over :attr:`triples`, as :meth:`pair_fit` (three unknowns, the others held at 1; NaN where the three
        columns are nearly dependent: not separable).
        """
        w = self._work
        a = w.Atb - w.AtA.sum(axis=1)  # a_i . r, r the deficit against every rotor working
        rr = float(w.deficit[0])
        T = self._tri  # (n_triples, 3) the triples' members
        G = w.AtA[T[:, :, None], T[:, None, :]]  # (n_triples, 3, 3) each triple's normal equations
        b = a[T]
        scale = np.prod(np.abs(np.diagonal(G, axis1=1, axis2=2)), axis=1)
        ok = np.all(np.isfinite(G), axis=(1, 2)) & (np.abs(np.linalg.det(G)) > 1e-12 * scale)
        s_out = np.full((len(T), 3), np.nan)
        ex = np.zeros(len(T))
        if ok.any():
            d = np.linalg.solve(G[ok], b[ok][..., None])[..., 0]
            s_out[ok] = 1.0 + d
            ex[ok] = np.einsum("ij,ij->i", b[ok], d) / rr if rr > 0.0 else 0.0
        return s_out, ex

    def _triple_hit(self, asked: np.ndarray, single: float) -> tuple[int, np.ndarray, float] | None:
        """The three-rotor hypothesis that reads all three lost and explains the deficit: ``(k, s, ex)``, or None.

        ``single``: the most a single hypothesis explains; with the pairs' most, the three must leave at most
        :data:`PAIR_LEAVES` of what that leaves (the simpler explanation wins a tie, as for pairs). Measured on the
        x250 without rotors 0, 1 and 2: the best pair (0, 3) reads -0.93 and 0.08, the three read 0 each.
        """
        if not self.triples or not np.any(asked & (self._work.s < LOST_BELOW)):
            return None  # no rotor reads low alone: three lost would read so (a healthy window costs no fit)
        smaller = max(single, float(np.max(self._pair_fits()[1], initial=0.0)))
        s_set, ex = self.triple_fit()
        ok = np.array([bool(np.all(asked[list(c)])) for c in self.triples])
        ok &= np.all(s_set < LOST_BELOW, axis=1) & (ex >= EXPLAINED_MIN)
        ok &= (1.0 - ex) <= PAIR_LEAVES * (1.0 - smaller)
        if not ok.any():
            return None
        k = int(np.argmax(np.where(ok, ex, -1.0)))
        return k, s_set[k].copy(), float(ex[k])

    def _pair_margin(self, pair: tuple[int, ...]) -> float:
        """Hover without the set: the others' least margin (:func:`hover_margin`), kept per set."""
        if pair not in self._pair_margins:
            self._pair_margins[pair] = hover_margin(self.plant, [int(self.rotor_cols[i]) for i in pair])
        return self._pair_margins[pair]

    def effectiveness(self, est: np.ndarray, ctrl: np.ndarray, meas: np.ndarray) -> tuple | None:
        """The window's fit under each single-rotor hypothesis: ``(s, explained)`` per rotor, or None.

        Hypothesis i: every rotor works but rotor i, whose effectiveness ``s_i`` is fitted alone (one least-squares
        unknown); ``explained_i`` is the fraction of the window's wrench deficit (against all rotors working) it
        explains. With more rotors than wrench directions (a hexacopter) a fit of every rotor at once is
        underdetermined in hover; one unknown at a time is not. None: too few rows, or a row not finite.
        """
        if not np.isfinite(self._window(est, ctrl, meas)):
            return None
        return self._work.s.copy(), self._work.explained.copy()

    def _window(self, est: np.ndarray, ctrl: np.ndarray, meas: np.ndarray) -> float:
        """:func:`monitor_window` on the rows into the work arrays; NaN: too few rows or a row not finite."""
        if len(est) < 2 * self.stride + 3:
            return np.nan
        self._rows = len(est) - 2 * self.stride  # the rows the normal equations sum over
        return monitor_window(est, ctrl, meas, self._model, self._work)


@njit
def pair_fits(AtA: np.ndarray, Atb: np.ndarray, rr: float, pi: np.ndarray, pj: np.ndarray, s_out: np.ndarray,
              ex: np.ndarray) -> None:  # fmt: skip
    """Every pair hypothesis of one window from its normal equations (:meth:`RotorMonitor.pair_fit`), in place.

    ``AtA`` (n, n), ``Atb`` (n,): the window's normal equations in the rotors' effectiveness; ``rr``: the squared
    deficit against every rotor working; ``pi``, ``pj`` (n_pairs,): the pairs. Writes ``s_out`` (n_pairs, 2), the
    pair's effectiveness (NaN where its two columns are nearly parallel: not separable), and ``ex`` (n_pairs,),
    the fraction of the deficit the pair's fit removes (its 2 x 2 normal equations solved by Cramer's rule).
    """
    for k in range(pi.size):
        i, j = pi[k], pj[k]
        ai = Atb[i] - AtA[i].sum()  # a_i . r, r the deficit against every rotor working
        aj = Atb[j] - AtA[j].sum()
        gii, gjj, gij, gji = AtA[i, i], AtA[j, j], AtA[i, j], AtA[j, i]
        det = gii * gjj - gij * gji
        if not det > 1e-12 * gii * gjj:
            s_out[k, 0] = s_out[k, 1] = np.nan
            ex[k] = 0.0
            continue
        d0 = (gjj * ai - gij * aj) / det
        d1 = (gii * aj - gji * ai) / det
        s_out[k, 0], s_out[k, 1] = 1.0 + d0, 1.0 + d1
        ex[k] = (ai * d0 + aj * d1) / rr if rr > 0.0 else 0.0


@njit
def monitor_window(est: np.ndarray, ctrl: np.ndarray, meas: np.ndarray, mdl: MonitorModel, work: MonitorWork) -> float:
    """One window of :class:`RotorMonitor` in one call; returns the fraction of commands at a limit.

    Computes the forces asked for (activations where the actuator has one), the single-rotor hypotheses
    (``work.s``, ``work.explained``) and which rotors are asked for thrust (``work.asked``). NaN: a row not finite.
    """
    rotor_cols, act_ids, act0, lo, hi = mdl.rotor_cols, mdl.act_ids, mdl.act0, mdl.lo, mdl.hi
    k_thr, c_thr, asked_min = mdl.k_thr, mdl.c_thr, mdl.asked_min
    AtA, Atb, s_out, expl_out, asked_out = work.AtA, work.Atb, work.s, work.explained, work.asked
    n, nu = ctrl.shape
    nr = rotor_cols.shape[0]
    force = np.empty((n, nu))
    n_sat = 0
    for k in range(n):
        for j in range(nu):
            force[k, j] = ctrl[k, j]
            if ctrl[k, j] >= hi[j] - 1e-9 or ctrl[k, j] <= lo[j] + 1e-9:
                n_sat += 1
        for a in range(act_ids.shape[0]):
            force[k, act_ids[a]] = est[k, act0 + a]
    for i in range(nr):
        m = 0.0
        for k in range(n):
            m += k_thr[i] * force[k, rotor_cols[i]] + c_thr[i]
        asked_out[i] = 1 if m / n > asked_min[i] else 0
    btb = normal_equations(est, force, meas, mdl, AtA, Atb, work.force_sum)
    if not np.isfinite(btb):
        return np.nan
    rr = btb
    for a in range(nr):
        rr -= 2.0 * Atb[a]
        for c in range(nr):
            rr += AtA[a, c]
    rr = max(rr, 0.0)
    work.deficit[0] = rr
    for a in range(nr):
        aa = AtA[a, a]
        if aa <= 0.0:
            return np.nan
        ar = Atb[a]
        for c in range(nr):
            ar -= AtA[a, c]  # a_i . r, with r = b - A 1 the deficit against every rotor working
        s_out[a] = 1.0 + ar / aa
        expl_out[a] = (ar * ar / aa) / rr if rr > 0.0 else 0.0
    return n_sat / (n * nu)


@njit
def normal_equations(
    est: np.ndarray, force: np.ndarray, meas: np.ndarray, mdl: MonitorModel, AtA: np.ndarray, Atb: np.ndarray,
    force_sum: np.ndarray,
) -> float:
    """Normal equations ``AtA s = Atb`` of ``W diag(s) T = measured wrench - b - other actuators``.

    Over rows ``h .. n-h-1``; returns ``b^T b`` (NaN when a row is not finite: a flight diverging). ``force_sum``
    (3,) receives the sum over the rows of the deficit's force rows, ``b - W T`` (weighted): the body-force
    hypothesis's fit (:meth:`RotorMonitor.force_fit`).

    Row k: the body force ``m f`` (IMU: the accelerometer's ``f``; else from the measured world velocity's central
    difference and gravity) and torque ``J alpha + w x J w`` (``alpha``: central difference over ``h`` rows of
    the gyro, or of the measured body rates), less the rotor drag ``drag @ [R^T v; w]`` at the estimate's
    velocity; each of the 6 rows weighted by ``wts``.
    """
    qa, da, nq, imu, h, dt, mass = mdl.qa, mdl.da, mdl.nq, mdl.imu, mdl.h, mdl.dt, mdl.mass
    J, drag, b, wts, g = mdl.J, mdl.drag, mdl.b, mdl.wts, mdl.g
    W_rot, W_other, other, rotor_cols = mdl.W_rot, mdl.W_other, mdl.other, mdl.rotor_cols
    n = est.shape[0]
    nr = rotor_cols.shape[0]
    AtA[:, :] = 0.0
    Atb[:] = 0.0
    force_sum[:] = 0.0
    btb = 0.0
    need = np.zeros(6)
    x = np.zeros(6)
    R = np.zeros((3, 3))
    w = np.zeros(3)
    al = np.zeros(3)
    f = np.zeros(3)
    Jw = np.zeros(3)
    col = np.zeros((6, nr))
    for k in range(h, n - h):
        quat_to_mat(est[k, qa + 3 : qa + 7], R)  # the estimate's quaternion is kept unit by the filter
        for i in range(3):
            if imu:
                w[i] = meas[k, i]
                al[i] = (meas[k + h, i] - meas[k - h, i]) / (2 * h * dt)
                f[i] = mass * meas[k, 3 + i]
            else:
                w[i] = meas[k, nq + da + 3 + i]
                al[i] = (meas[k + h, nq + da + 3 + i] - meas[k - h, nq + da + 3 + i]) / (2 * h * dt)
        if not imu:  # body force from the world acceleration: R^T m (a - g)
            for i in range(3):
                s_ = 0.0
                for j in range(3):
                    a_j = (meas[k + h, nq + da + j] - meas[k - h, nq + da + j]) / (2 * h * dt)
                    s_ += R[j, i] * mass * (a_j - g[j])
                f[i] = s_
        for i in range(3):  # the drag's input: body velocity (from the estimate) and rates
            s_ = 0.0
            for j in range(3):
                s_ += R[j, i] * est[k, nq + da + j]
            x[i] = s_
            x[3 + i] = w[i]
        for i in range(3):
            s_ = 0.0
            for j in range(3):
                s_ += J[i, j] * w[j]
            Jw[i] = s_
        for i in range(6):
            dr = 0.0
            for j in range(6):
                dr += drag[i, j] * x[j]
            if i < 3:
                need[i] = f[i] - dr - b[i]
            else:
                a3 = i - 3
                tj = 0.0
                for j in range(3):
                    tj += J[a3, j] * al[j]
                cr = w[(a3 + 1) % 3] * Jw[(a3 + 2) % 3] - w[(a3 + 2) % 3] * Jw[(a3 + 1) % 3]
                need[i] = tj + cr - dr - b[i]
            for j in range(other.shape[0]):
                need[i] -= W_other[i, j] * force[k, other[j]]
        for i in range(6):
            for j in range(nr):
                col[i, j] = W_rot[i, j] * force[k, rotor_cols[j]] * wts[i]
            need[i] *= wts[i]
        for i in range(3):
            r_ = need[i]
            for j in range(nr):
                r_ -= col[i, j]
            force_sum[i] += r_
        for a in range(nr):
            for c in range(nr):
                s_ = 0.0
                for i in range(6):
                    s_ += col[i, a] * col[i, c]
                AtA[a, c] += s_
            s_ = 0.0
            for i in range(6):
                s_ += col[i, a] * need[i]
            Atb[a] += s_
        for i in range(6):
            btb += need[i] * need[i]
    ok = np.isfinite(btb)
    for a in range(nr):
        ok = ok and np.isfinite(Atb[a])
        for c in range(nr):
            ok = ok and np.isfinite(AtA[a, c])
    return btb if ok else np.nan


def drop_map(plant: Plant, rotor: int | Sequence[int]) -> np.ndarray:
    """(nu, nu) re-allocation without rotor ``rotor`` (its index among :attr:`Plant.rotors`, or several).

    ``P u`` gives the same thrust and torques as ``u`` (:attr:`Plant.mixer` rows) from the other actuators, the
    lost ones commanded 0 (the least-norm controls that do);
    :func:`quadmj.control.gain_window.remap_controls` applies it.
    """
    M = plant.mixer
    rotors = [rotor] if np.isscalar(rotor) else list(rotor)
    cols = [plant.rotors[int(r)].actuator_id for r in rotors]
    Mr = M.copy()
    Mr[:, cols] = 0.0
    P = np.linalg.pinv(Mr) @ M
    P[cols, :] = 0.0  # exactly nothing for the lost ones (the pseudo-inverse leaves ~1e-16)
    return P


def collective(plant: Plant, P: np.ndarray) -> np.ndarray:
    """(nu,) the working rotors' hover direction after a loss (``P`` of :func:`drop_map`), largest entry 1.

    The direction :func:`quadmj.control.tracking.lqr_control` gives up first when a command passes its limit.
    """
    c = np.maximum(P @ plant.hover_ctrl, 0.0)
    return c / max(float(c.max()), 1e-12)


def hover_margin(plant: Plant, col: int | Sequence[int]) -> float:
    """How far inside their limits the actuators but ``col`` (one index, or several) stay giving the hover wrench.

    The largest margin, a fraction of each actuator's range, with which they give the hover thrust and three
    torques (:attr:`Plant.mixer`); negative or -inf: they cannot.

    A linear program (HiGHS). A quadrotor without a rotor has no hover (the rows cannot all be met: -inf); a
    PNPNPN hexacopter has one only with the opposite rotor at zero (margin 0: it cannot be controlled there, as
    the literature on multirotor fault tolerance says); a PPNNPN one keeps a margin (Du, Quan and Cai).
    """
    from scipy.optimize import linprog

    M = plant.mixer
    rhs = M @ plant.hover_ctrl
    dead = {int(col)} if np.isscalar(col) else {int(c) for c in col}
    keep = [j for j in range(plant.nu) if j not in dead]
    lo, hi = plant.ctrl_min[keep], plant.ctrl_max[keep]
    span = hi - lo
    n = len(keep)
    # variables: x (n controls), t; maximize t s.t. M x = rhs, lo + t span <= x <= hi - t span
    c = np.r_[np.zeros(n), -1.0]
    A_eq = np.c_[M[:, keep], np.zeros(4)]
    A_ub = np.r_[np.c_[-np.eye(n), span], np.c_[np.eye(n), span]]
    b_ub = np.r_[-lo, hi]
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=rhs, bounds=[(None, None)] * (n + 1), method="highs")
    return float(-res.fun) if res.status == 0 else -np.inf
