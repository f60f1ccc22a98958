"""Relaxed hover after a rotor loss: the spin-frame LQR that holds the equilibrium, and the controller that flies it.

The equilibrium itself (Mueller and D'Andrea, IJRR 2016: the vehicle spins about a body axis that points up, its
position held and its heading given up) is found on MuJoCo by :mod:`quadmj.control.relaxed_equilibrium`, with its
thrust margin and its refusals; this module holds the vehicle there. Every public name of that module is
re-exported here (``from quadmj.control.relaxed import relaxed_hover`` is the import the flight and the tests use).

What is here: :func:`reduced_state` and :func:`full_state` (the chart between the full state and the LQR's
state), :func:`spin_frame_jacobians`, :func:`relaxed_lqr` and :class:`RelaxedLQR` (the LQR about the equilibrium)
and :class:`RelaxedController` (the flight-time law: position and reduced-attitude hold about a movable axis
point, gain scheduling on the spin while it grows), and :func:`rehearse` (a loss in hover flown on the model
with a controller, before a flight relies on it).

Reduced state and LQR
---------------------
The reduced state ``x`` (``nr = 11 + na``) is the deviation from the equilibrium of the spin-frame quantities of
:mod:`quadmj.control.relaxed_equilibrium`,

``[p_H (3), delta (2), v_H (3), omega_B (3), act (na)]``

(the body origin's position and velocity in the spin frame ``H`` [m, m/s], the world vertical seen in the body
along the basis ``E`` [-], the body rates [rad/s], the rotor states). The heading is left out: turning about the
world vertical is a symmetry of the dynamics, so in the spin frame they are time-invariant and one
infinite-horizon LQR holds the vehicle (chosen over a periodic TVLQR along the orbit: the same law, one DARE
instead of a period's recursion, and its spectral radius is the closed loop's own, with no Floquet monodromy to
form). :func:`relaxed_lqr` linearizes :func:`~quadmj.control.relaxed_equilibrium.spin_frame_derivative` by
central differences (as :func:`quadmj.plant.linearize.continuous` does the tangent state), discretizes it with a
zero-order hold and solves the DARE of :func:`quadmj.control.riccati.dare_gain`.

Weights
-------
Bryson's rule, with the room the equilibrium leaves: the input scale is the relaxed hover's thrust margin (each
remaining rotor's least distance to its limits, a fraction of its range), and the position scale is
:data:`POS_SCALE_M` over the square root of that margin (0.079 m on the x250 without one rotor, margin 48 %;
0.18 m on the os4 without a pair, 9 %): an airframe with little room is asked for less. Measured on losses in
hover and mid helix B (10 seeds, 2026-12-25), against the fixed scales used before (0.2 m, 0.1, a quarter of the
range): the x250's peak deviation in hover fell from 0.39 m to 0.31 m, the hexacopter's from 72 mm to 51 mm, and
the os4's opposite pairs, which swung out 2-4 m on 3 seeds of 20, stayed within 0.23 m; tighter fixed scales
(0.08 m) that suit the x250 tumbled every os4 pair flight. The attitude scale :data:`ATT_MAX` (0.3) lets the
recovery take the relaxed hover's tilt (31 degrees on the x250) without fighting it. These are not the weights
for every airframe (the cf2's recovery from the loss of rotor 1, 2 or 3 is lost with them): a flight keeps them
where :func:`rehearse` finds they recover a loss in hover, else the fixed scales (:mod:`quadmj.flight.relaxed_landing`).

Frames and units: world ``z`` up; body frame of :mod:`quadmj.plant`; metres, seconds, radians, newtons.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import scipy.linalg

from quadmj.control.relaxed_equilibrium import (
    MIN_MARGIN,
    RESIDUAL_TOL,
    SPIN_MAX,
    SPIN_PENALTY,
    NoRelaxedHover,
    RelaxedHover,
    _heading,
    _mat_quat,
    _quat_mat,
    _rot_between,
    _rot_z,
    level_headroom,
    lost_plant,
    relaxed_hover,
    spin_frame_derivative,
    spin_up_schedule,
    yaw_damping,
)
from quadmj.control.relaxed_kernel import relaxed_control
from quadmj.control.relaxed_report import loss_report, opposite_pairs
from quadmj.errors import UncontrollableError
from quadmj.plant import Plant
from quadmj.plant.stepping import substeps

__all__ = [
    "NoRelaxedHover",
    "RelaxedHover",
    "RelaxedLQR",
    "RelaxedController",
    "relaxed_hover",
    "relaxed_lqr",
    "lost_plant",
    "spin_frame_derivative",
    "spin_frame_jacobians",
    "reduced_state",
    "full_state",
    "spin_up_schedule",
    "rehearse",
    "Rehearsal",
    "POS_SCALE_M",
    "ATT_MAX",
    "yaw_damping",
    "level_headroom",
    "opposite_pairs",
    "loss_report",
    "SPIN_MAX",
    "MIN_MARGIN",
    "SPIN_PENALTY",
    "RESIDUAL_TOL",
]


POS_SCALE_M = 0.055  # relaxed_lqr's position scale [m] times the square root of the margin (Weights)
ATT_MAX = 0.3  # relaxed_lqr's scale of the reduced attitude [-] (Weights)


# ---------------------------------------------------------------------- the reduced state (the LQR's chart)
def reduced_state(plant: Plant, eq: RelaxedHover, s: np.ndarray, center: np.ndarray) -> np.ndarray:
    """The reduced deviation ``x`` (11 + na,) of full state ``s`` from ``eq`` about axis point ``center``.

    ``[p_H - rho, delta, v_H - omega e_z x rho, omega_B - omega n, act - act*]`` (module docstring), the heading
    being whatever the vehicle's is.
    """
    m = plant.model
    qa, nq = plant.qpos_adr, m.nq
    R = _quat_mat(s[qa + 3 : qa + 7])
    Rt = _rot_z(-(_heading(R, eq.heading_vec_B) - eq.psi0))
    x = np.empty(11 + m.na)
    x[0:3] = Rt @ (s[qa : qa + 3] - center) - eq.offset_m
    x[3:5] = eq.basis_B.T @ R[2]  # R^T e_z is the third row of R
    o = eq.offset_m  # e_z x rho, written out: np.cross was 40 % of a rehearsal's time
    x[5:8] = Rt @ s[nq : nq + 3] - eq.spin_rate * np.array([-o[1], o[0], 0.0])
    x[8:11] = s[nq + 3 : nq + 6] - eq.spin_rate * eq.axis_B
    x[11:] = s[nq + m.nv :] - eq.ctrl[plant.act_ids]
    return x


def full_state(plant: Plant, eq: RelaxedHover, x: np.ndarray, center: np.ndarray) -> np.ndarray:
    """The full state at heading zero whose :func:`reduced_state` is ``x`` (the chart's inverse)."""
    m = plant.model
    qa, nq = plant.qpos_adr, m.nq
    s = eq.state(plant, center)
    dl = np.asarray(x[3:5], dtype=float)
    n_meas = eq.basis_B @ dl + np.sqrt(max(1.0 - dl @ dl, 0.0)) * eq.axis_B
    R = _rot_between(n_meas, np.array([0.0, 0.0, 1.0]))
    R = _rot_z(eq.psi0 - _heading(R, eq.heading_vec_B)) @ R
    s[qa : qa + 3] = np.asarray(center) + eq.offset_m + x[0:3]
    s[qa + 3 : qa + 7] = _mat_quat(R)
    s[nq : nq + 3] = eq.spin_rate * np.cross([0.0, 0.0, 1.0], eq.offset_m) + x[5:8]
    s[nq + 3 : nq + 6] = eq.spin_rate * eq.axis_B + x[8:11]
    s[nq + m.nv :] = eq.ctrl[plant.act_ids] + x[11:]
    return s


# ---------------------------------------------------------------------- the LQR about it
@dataclass(frozen=True)
class RelaxedLQR:
    """The infinite-horizon discrete LQR about a relaxed hover, in the spin frame (time-invariant there).

    Attributes
    ----------
    eq : RelaxedHover
        The equilibrium.
    A, B : numpy.ndarray
        (nr, nr), (nr, nu_alive) discrete spin-frame model of one control step (zero-order hold), in the LQR's
        state (the reduced state, less the axial rate with ``free_spin``).
    L : numpy.ndarray
        (nu_alive, 11 + na) gain on the reduced state: ``du = L x`` (zero on the axial rate with ``free_spin``).
    alive : numpy.ndarray
        (nu_alive,) actuator indices the gain drives.
    spectral_radius : float
        Largest ``|eig(A + B L)|``: below 1 for a stabilizing gain.
    dt : float
        Control step [s].
    """

    eq: RelaxedHover
    A: np.ndarray
    B: np.ndarray
    L: np.ndarray
    alive: np.ndarray
    spectral_radius: float
    dt: float


def spin_frame_jacobians(plant: Plant, eq: RelaxedHover, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Continuous ``(A_c, B_c)`` of the reduced spin-frame state by central differences of MuJoCo.

    Columns of ``B_c`` for every actuator (a lost rotor's column is zero: its gear is 0 in the model).
    """
    lp = lost_plant(plant, eq.lost)
    d = mujoco.MjData(lp.model)
    c = np.zeros(3)
    nr = 11 + lp.na
    s0 = full_state(lp, eq, np.zeros(nr), c)

    def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return spin_frame_derivative(lp, d, full_state(lp, eq, x, c), u, c, eq.heading_vec_B, eq.basis_B)

    del s0
    A = np.empty((nr, nr))
    B = np.empty((nr, lp.nu))
    for i in range(nr):
        dx = np.zeros(nr)
        dx[i] = eps
        A[:, i] = (f(dx, eq.ctrl) - f(-dx, eq.ctrl)) / (2 * eps)
    for j in range(lp.nu):
        du = np.zeros(lp.nu)
        du[j] = eps
        B[:, j] = (f(np.zeros(nr), eq.ctrl + du) - f(np.zeros(nr), eq.ctrl - du)) / (2 * eps)
    return A, B


def relaxed_lqr(
    plant: Plant,
    eq: RelaxedHover,
    dt: float,
    pos_max: float | np.ndarray | None = None,
    att_max: float = ATT_MAX,
    vel_max: float | np.ndarray = 0.5,
    rate_max: float = 5.0,
    input_max_frac: float | None = None,
    free_spin: bool = False,
) -> RelaxedLQR:
    """The LQR about ``eq`` from MuJoCo's linearization in the spin frame (Bryson's rule).

    Parameters
    ----------
    plant : Plant
        The healthy vehicle (the lost rotors are removed on a copy).
    eq : RelaxedHover
        The equilibrium (:func:`relaxed_hover`).
    dt : float
        Control step [s].
    pos_max : float or numpy.ndarray, optional
        Bryson scale of the position [m] (a (3,) array: per spin-frame axis, the third the world vertical); None:
        :data:`POS_SCALE_M` over the square root of ``eq``'s margin (module docstring, *Weights*).
    att_max, vel_max, rate_max : float
        Bryson scales [-] (of ``delta``, ~rad), [m/s] (or (3,)), [rad/s].
    input_max_frac : float, optional
        Input scale, a fraction of each actuator's range; None: ``eq``'s margin (the room it leaves).
    free_spin : bool
        Leave the rate along the spin axis out of the LQR's state (a :func:`spin_up_schedule` point, where the
        spin is still growing and schedules the gain).

    Raises
    ------
    UncontrollableError
        When the DARE has no stabilizing solution (the spectral radius is not below 1).
    """
    from quadmj.control.riccati import dare_gain

    Ac, Bc = spin_frame_jacobians(plant, eq)
    lp_alive = np.array([j for j in range(plant.nu) if j not in {plant.rotors[i].actuator_id for i in eq.lost}])
    Bc = Bc[:, lp_alive]
    nf = Ac.shape[0]
    # The LQR's state: the reduced state, or (free_spin) without the rate along the spin axis, which then
    # schedules the gains instead of being held (x_lqr = S x, x ~ S^T x_lqr: S's rows are orthonormal).
    S = np.eye(nf)
    if free_spin:
        S = np.delete(S, 10, axis=0)
        S[8:10, 8:11] = eq.basis_B.T
    Ac, Bc = S @ Ac @ S.T, S @ Bc
    nr, m = Bc.shape
    # zero-order hold: expm([[A, B], [0, 0]] dt)
    M = np.zeros((nr + m, nr + m))
    M[:nr, :nr], M[:nr, nr:] = Ac, Bc
    Md = scipy.linalg.expm(M * dt)
    A, B = Md[:nr, :nr], Md[:nr, nr:]
    span = plant.ctrl_max - plant.ctrl_min
    if pos_max is None:
        pos_max = POS_SCALE_M / np.sqrt(eq.margin)
    xmax = np.r_[np.broadcast_to(pos_max, 3), np.full(2, att_max), np.broadcast_to(vel_max, 3),
                 np.full(3 - free_spin, rate_max), span[plant.act_ids]]  # fmt: skip
    Q = np.diag(dt / xmax**2)
    frac = eq.margin if input_max_frac is None else input_max_frac
    R = np.diag(dt / (frac * span[lp_alive]) ** 2)
    try:
        L, _ = dare_gain(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise UncontrollableError(f"{plant.source}: no LQR about the relaxed hover ({exc})") from None
    rho = float(np.max(np.abs(np.linalg.eigvals(A + B @ L))))
    if not rho < 1.0:
        raise UncontrollableError(
            f"{plant.source}: the relaxed hover without rotor(s) {list(eq.lost)} cannot be stabilized: the closed "
            f"loop's spectral radius is {rho:.6f}"
        )
    return RelaxedLQR(eq=eq, A=A, B=B, L=L @ S, alive=lp_alive, spectral_radius=rho, dt=float(dt))


class RelaxedController:
    """Position and reduced-attitude hold about a relaxed hover; reads only a (full) state estimate.

    ``u = u*_j + L_j x_j`` with ``x_j`` the reduced deviation (:func:`reduced_state`) from entry ``j`` about the
    axis point ``center`` [m, world]. Entry ``j`` is the final LQR (:func:`relaxed_lqr` about the relaxed hover)
    once the spin reaches the relaxed hover's, else the :func:`spin_up_schedule` point nearest the present spin
    rate (gain scheduling on the spin: the gyroscopic coupling an LQR relies on grows with it). The lost rotors
    are commanded their lowest control; every command is clipped to its range. The axis point may move
    (:meth:`move_to`, a descent): its velocity [m/s, world] is fed to ``v_H``.

    Parameters
    ----------
    plant : Plant
        The vehicle (healthy model: the lost rotors are known from the gains' equilibria).
    final : RelaxedLQR
        The LQR about the relaxed hover.
    center : numpy.ndarray
        (3,) axis point to hold [m, world].
    schedule : sequence of RelaxedLQR
        LQRs about the spin-up points, in increasing spin (empty: the final LQR from the start).
    """

    def __init__(self, plant: Plant, final: RelaxedLQR, center: np.ndarray,
                 schedule: Sequence[RelaxedLQR] = ()) -> None:  # fmt: skip
        self.plant, self.lqr, self.eq = plant, final, final.eq
        self.entries = [*schedule, final]
        self.rates = np.array([abs(e.eq.spin_rate) for e in self.entries])
        self.sign = 1.0 if self.eq.spin_rate >= 0 else -1.0
        self.center = np.array(center, dtype=float)
        self.center_vel = np.zeros(3)
        self.active = len(self.entries) - 1  # the entry used last (for logs)
        m = plant.model
        # each entry's constants for the compiled step (quadmj.control.relaxed_kernel), and its scratch
        self._args = [(plant.qpos_adr, m.nq, m.nq + m.nv, np.asarray(plant.act_ids, dtype=np.int64),
                       np.ascontiguousarray(e.eq.heading_vec_B, dtype=float), float(e.eq.psi0),
                       np.ascontiguousarray(e.eq.offset_m, dtype=float), np.ascontiguousarray(e.eq.basis_B.T),
                       float(e.eq.spin_rate), np.ascontiguousarray(e.eq.axis_B, dtype=float),
                       np.ascontiguousarray(e.eq.ctrl, dtype=float), np.asarray(e.alive, dtype=np.int64),
                       np.ascontiguousarray(e.L, dtype=float)) for e in self.entries]  # fmt: skip
        self._R, self._x = np.empty((3, 3)), np.empty(11 + m.na)
        self._lo = np.ascontiguousarray(plant.ctrl_min, dtype=float)
        self._hi = np.ascontiguousarray(plant.ctrl_max, dtype=float)

    def move_to(self, center: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Set the axis point [m, world] and its velocity [m/s, world] (zero when not given)."""
        self.center[:] = center
        self.center_vel[:] = 0.0 if velocity is None else velocity

    def spin(self, est: np.ndarray) -> float:
        """The estimate's spin rate about the relaxed hover's axis, in the spin's sense [rad/s]."""
        nq = self.plant.model.nq
        return self.sign * float(est[nq + 3 : nq + 6] @ self.eq.axis_B)

    def __call__(self, est: np.ndarray) -> np.ndarray:
        """Controls (nu,) from a full-state estimate ``est`` (ns,)."""
        p = self.plant
        w = self.spin(est)
        j = len(self.entries) - 1 if w >= self.rates[-1] else int(np.argmin(np.abs(self.rates - w)))
        self.active = j
        u = np.empty(p.nu)
        relaxed_control(np.ascontiguousarray(est, dtype=float), *self._args[j], self.center, self.center_vel, self._lo,
                        self._hi, self._R, self._x, u)  # fmt: skip
        return u


# ---------------------------------------------------------------------- a loss in hover, flown on the model
@dataclass(frozen=True)
class Rehearsal:
    """A loss in hover flown on the model with a relaxed-hover controller (:func:`rehearse`).

    Attributes
    ----------
    peak_m : float
        Largest distance of the body origin from the held point [m] (inf when the vehicle was lost).
    end_m : float
        Its distance at the end of the rehearsal [m] (inf when lost).
    lost : bool
        The vehicle left ``lost_m`` of the held point, or its state stopped being finite.
    """

    peak_m: float
    end_m: float
    lost: bool


def rehearse(
    plant: Plant,
    final: RelaxedLQR,
    schedule: Sequence[RelaxedLQR] = (),
    dt: float | None = None,
    delay_s: float = 0.048,
    horizon_s: float = 4.0,
    lost_m: float = 5.0,
    velocity: np.ndarray | None = None,
    hold_offset: np.ndarray | None = None,
) -> Rehearsal:
    """Fly a loss in hover on the model with the controller of ``final`` and ``schedule``; how far it strays.

    The vehicle hovers at its trim (upright, at rest, rotor states settled) when ``final.eq``'s rotors stop; for
    ``delay_s`` [s] (the rotor monitor's verdict, measured 0.048 s) it is flown on with the trim controls, then
    by :class:`RelaxedController` about the point where it was, fed the model's own state (a perfect estimate),
    for ``horizon_s`` [s], with the rotor drag quadmj applies in flight and no noise. It is a rehearsal on the
    model a flight's estimator predicts with (the lost rotors' gears zero, as the monitor's verdict licenses),
    not the truth: it ranks controllers and says when none recovers; a real flight strays somewhat more (the
    x250: 0.29 m rehearsed, 0.31 m median over 50 seeds).

    Parameters
    ----------
    plant : Plant
        The healthy vehicle.
    final : RelaxedLQR
        The LQR about the relaxed hover (:func:`relaxed_lqr`).
    schedule : sequence of RelaxedLQR
        The spin-up schedule's LQRs, as :class:`RelaxedController` takes them.
    dt : float, optional
        Control step [s]; default ``final.dt``.
    delay_s, horizon_s : float
        From the loss to the controller's take-over, and how long it flies then [s].
    lost_m : float
        Distance from the held point [m] beyond which the vehicle counts as lost (the rehearsal stops).
    velocity : numpy.ndarray, optional
        (3,) velocity of the vehicle when the rotors stop [m/s, world] (a loss mid-manoeuvre); default at rest.
    hold_offset : numpy.ndarray, optional
        (3,) the held point from where the vehicle is when the controller takes over [m, world]; default zero.
    """
    dt = final.dt if dt is None else float(dt)
    lp = lost_plant(plant, final.eq.lost)
    # the flight's physics step under this control step (quadmj.plant.stepping.substeps), on the copy: a model
    # whose own step does not divide dt (a 10 ms MJCF flown at 2 ms) was stepped 10 ms per 2 ms control step
    nsub = substeps(lp, dt)
    qa = plant.qpos_adr
    center = np.array([0.0, 0.0, 1.0])
    x0 = plant.hover_state(center)
    if velocity is not None:
        x0[plant.model.nq : plant.model.nq + 3] = velocity
    d = lp.make_data(x0)
    ctl = RelaxedController(plant, final, center, schedule)
    n_delay = int(round(delay_s / dt))
    peak, dev = 0.0, 0.0
    for k in range(n_delay + int(round(horizon_s / dt))):
        if k == n_delay:  # the controller takes over: the held point from where the vehicle is then
            center = d.qpos[qa : qa + 3] + (0.0 if hold_offset is None else np.asarray(hold_offset, dtype=float))
            ctl.move_to(center)
        u = plant.hover_ctrl if k < n_delay else ctl(plant.get_state(d))
        lp.step(d, u, nsub)
        dev = float(np.linalg.norm(d.qpos[qa : qa + 3] - center))
        if not dev <= lost_m:  # beyond lost_m, or not finite (a NaN anywhere reaches the position in a step)
            return Rehearsal(np.inf, np.inf, True)
        if k >= n_delay:
            peak = max(peak, dev)
    if not np.all(np.isfinite(d.qvel)):  # a NaN born at the last step, not yet in the position
        return Rehearsal(np.inf, np.inf, True)
    return Rehearsal(peak, dev, False)
