"""Relaxed hover after a rotor loss: the spinning equilibrium found on MuJoCo, its margin and its refusals.

A multicopter that has lost rotors can still hold its position if it gives up its heading. Mueller and
D'Andrea (ICRA 2014, "Stability and control of a quadrocopter despite the complete loss of one, two, or
three propellers"; IJRR 2016, "Relaxed hover solutions for multicopters") define a *relaxed hover* as a
solution that stays substantially in one place and is constant in a frame attached to the vehicle; the
angular velocity is then zero or parallel to gravity. The vehicle spins at a constant rate ``omega``
about a direction ``n`` fixed in the body that points up in the world, the rotors' thrust (fixed in the
body) averages against gravity over a turn, and the yaw reaction of the remaining rotors is balanced by the
airframe's own yaw damping (MuJoCo's fluid forces and quadmj's rotor drag, :mod:`quadmj.plant`).

The equilibrium here is not a hand-written model: it is a root of MuJoCo's own accelerations
(:func:`mujoco.mj_forward`, rotor drag applied as in flight) written in the *spin frame* ``H``, a frame
that turns about the world vertical with the vehicle's heading.

This module finds the equilibrium and says what a loss leaves: :class:`RelaxedHover` (the equilibrium),
:func:`relaxed_hover` (the search), :func:`spin_up_schedule` (the quasi-equilibria on the way to its spin),
:func:`spin_frame_derivative` (MuJoCo's accelerations in the spin frame), :func:`lost_plant` (the damaged
model), :func:`yaw_damping`, :func:`level_headroom`, and the refusal :class:`NoRelaxedHover`; what each loss leaves
(``quadmj info``) is :mod:`quadmj.control.relaxed_report`'s. The LQR that holds the equilibrium and the
controller that flies it are in :mod:`quadmj.control.relaxed`, which re-exports every public name of both.

Spin frame
----------
At the equilibrium the body rotates about the world vertical line through the axis point ``c`` [m, world];
the body origin sits at the offset ``rho`` from it (world frame at heading zero; a few millimetres: the
horizontal part of the thrust turns with the vehicle, so the origin circles with ``|a_h| / omega^2``). The
heading ``psi`` is the azimuth of a body vector ``b`` perpendicular to ``n``, seen in the world. The
spin-frame quantities (``11 + na`` numbers; their deviation from the equilibrium is the LQR's reduced state,
:func:`quadmj.control.relaxed.reduced_state`) are

``[p_H (3), delta (2), v_H (3), omega_B (3), act (na)]``

with ``p_H = Rz(-psi)(p_W - c)`` and ``v_H = Rz(-psi) v_W`` the body origin's position and velocity in the
spin frame, ``delta = E^T R^T e_z`` the world vertical seen in the body along the basis ``E`` (3x2) of the
plane perpendicular to ``n`` (the reduced attitude: zero when ``n`` points up), ``omega_B`` the body rates
and ``act`` the rotor states. The heading is left out: rotating everything about the world vertical is a
symmetry of the dynamics (gravity along ``-z``, fluid forces and rotor drag isotropic in the world), so in
the spin frame the dynamics are time-invariant. Their time derivative is, exactly,

``dp_H = Rz(-psi)(v_W - psi_dot e_z x (p_W - c))``, ``dv_H = Rz(-psi)(a_W - psi_dot e_z x v_W)``,
``d delta = E^T (R^T e_z x omega_B)``, with ``psi_dot`` from ``d(R b)/dt = R (omega_B x b)``,

and ``a_W``, ``d omega_B / dt`` and ``d act / dt`` are MuJoCo's. At the equilibrium all of it is zero: the
accelerations vanish in the spinning frame. :func:`relaxed_hover` finds it by constrained root-finding on
that function (SLSQP for the largest thrust margin, then Newton on the equations alone to 1e-12).

Choosing among relaxed hovers
-----------------------------
The relaxed hovers of a vehicle form a family (a quadrotor without one rotor has two free parameters:
Mueller and D'Andrea's thrust ratio of the opposite rotor and the tilt). quadmj takes the member with the
largest thrust margin (each remaining rotor's least distance to its limits, a fraction of its range: the
room the LQR has to act), with a small penalty on the spin rate so that a vehicle without yaw damping, whose
family reaches any spin rate, spins no faster than the margin needs. The spin rate is bounded by
``spin_max`` (the gyro's range when the MJCF states one). A loss with too little thrust, no yaw damping to
bound the spin, or less than :data:`MIN_MARGIN` of room is refused (:class:`NoRelaxedHover`, with the number
that falls short).

Frames and units: world ``z`` up; body frame of :mod:`quadmj.plant`; metres, seconds, radians, newtons.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.optimize import linprog, minimize

from quadmj.errors import QuadmjError
from quadmj.plant import Plant

__all__ = [
    "NoRelaxedHover",
    "RelaxedHover",
    "relaxed_hover",
    "lost_plant",
    "spin_frame_derivative",
    "spin_up_schedule",
    "yaw_damping",
    "level_headroom",
    "SPIN_MAX",
    "MIN_MARGIN",
    "SPIN_PENALTY",
    "RESIDUAL_TOL",
]

SPIN_MAX = 60.0  # default bound on the spin rate [rad/s] when the MJCF gives the gyro no range
MIN_MARGIN = 0.05  # a relaxed hover with less thrust margin than this (fraction of range) is none
SPIN_PENALTY = 0.02  # margin given up for spinning at spin_max rather than not at all (the family's tie-break)
RESIDUAL_TOL = 1e-11  # Newton stops when every spin-frame acceleration is below this [m/s^2, rad/s^2]


class NoRelaxedHover(QuadmjError, ValueError):
    """No relaxed hover: too little thrust, no yaw damping to bound the spin, or no margin; with the number."""


def _cross(a, b) -> np.ndarray:
    """``a x b`` of two 3-vectors: ``np.cross``'s arithmetic, bit for bit, without its any-axis set-up.

    The equilibrium search evaluates MuJoCo's accelerations some 10^4 times per loss (``quadmj info`` does it
    for every rotor), and ``np.cross`` on 3-vectors cost more than the physics there.
    """
    a0, a1, a2 = np.asarray(a, dtype=float).tolist()
    b0, b1, b2 = np.asarray(b, dtype=float).tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _rot_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b`` (3x3)."""
    v = _cross(a, b)
    s, c = float(np.linalg.norm(v)), float(a @ b)
    if s < 1e-15:
        if c > 0:
            return np.eye(3)
        p = _cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        p /= np.linalg.norm(p)
        return 2.0 * np.outer(p, p) - np.eye(3)
    K = _skew(v / s)
    return np.eye(3) + s * K + (1.0 - c) * K @ K


def _rot_z(psi: float) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _mat_quat(R: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).ravel())
    return q


def _quat_mat(q: np.ndarray) -> np.ndarray:
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, dtype=float))
    return R.reshape(3, 3)


def _basis(n: np.ndarray) -> np.ndarray:
    """(3, 2) orthonormal basis of the plane perpendicular to unit ``n``."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = a - (a @ n) * n
    e1 /= np.linalg.norm(e1)
    E = np.empty((3, 2))
    E[:, 0], E[:, 1] = e1, _cross(n, e1)
    return E


def lost_plant(plant: Plant, lost: Sequence[int]) -> Plant:
    """A copy of ``plant`` whose rotors ``lost`` (indices among :attr:`Plant.rotors`) give no force or moment.

    The same edit the rotor fault makes to the truth (:mod:`quadmj.faults`: the actuator's gear scaled to 0),
    so MuJoCo's accelerations are those of the damaged vehicle. Rotor drag stays on every hub (the plant's).
    """
    p = plant.copy()
    for i in lost:
        if not 0 <= int(i) < plant.n_rotors:
            raise NoRelaxedHover(f"rotor {i} does not exist: the airframe has rotors 0..{plant.n_rotors - 1}")
        p.model.actuator_gear[plant.rotors[int(i)].actuator_id] = 0.0
    return p


@dataclass(frozen=True)
class RelaxedHover:
    """A relaxed-hover equilibrium found on MuJoCo.

    Attributes
    ----------
    lost : tuple of int
        The lost rotors (indices among :attr:`Plant.rotors`, numbered from 0 in actuator order).
    axis_B : numpy.ndarray
        (3,) unit spin axis ``n`` in the body frame: the world vertical seen in the body.
    spin_rate : float
        Spin rate ``omega`` about ``axis_B`` [rad/s], signed (body rates ``omega * axis_B``; world ``omega e_z``).
    ctrl : numpy.ndarray
        (nu,) controls of the equilibrium (the lost rotors at their lowest control).
    thrust_N : numpy.ndarray
        (n_rotors,) thrust of each rotor [N] (0 for the lost ones).
    offset_m : numpy.ndarray
        (3,) body origin relative to the spin axis point, world frame at heading zero [m] (z part 0).
    quat0 : numpy.ndarray
        (4,) attitude (w, x, y, z) at heading zero.
    heading_vec_B : numpy.ndarray
        (3,) the body vector ``b`` whose world azimuth is the heading.
    basis_B : numpy.ndarray
        (3, 2) basis ``E`` of the body plane perpendicular to ``axis_B`` (the reduced attitude's axes).
    psi0 : float
        Azimuth of ``R0 b`` at heading zero [rad].
    margin : float
        The remaining rotors' least distance to their thrust limits, a fraction of their range.
    tilt_deg : float
        Angle between the spin axis and the rotors' thrust direction at hover [deg].
    residual : float
        Largest spin-frame acceleration of MuJoCo at the found state [m/s^2 or rad/s^2].
    yaw_damping : float
        ``-d tau_n / d omega`` about the spin axis, from MuJoCo at the equilibrium [N m s].
    """

    lost: tuple
    axis_B: np.ndarray
    spin_rate: float
    ctrl: np.ndarray
    thrust_N: np.ndarray
    offset_m: np.ndarray
    quat0: np.ndarray
    heading_vec_B: np.ndarray
    basis_B: np.ndarray
    psi0: float
    margin: float
    tilt_deg: float
    residual: float
    yaw_damping: float

    def state(self, plant: Plant, center: np.ndarray, heading: float = 0.0) -> np.ndarray:
        """Full state ``[qpos, qvel, act]`` on the orbit about the axis point ``center`` [m, world].

        ``heading`` [rad] turns the whole state about the world vertical (the orbit's phase).
        """
        Rz = _rot_z(heading)
        s = np.zeros(plant.ns)
        m = plant.model
        s[: m.nq] = m.qpos0
        qa, nq = plant.qpos_adr, m.nq
        s[qa : qa + 3] = np.asarray(center, dtype=float) + Rz @ self.offset_m
        s[qa + 3 : qa + 7] = _mat_quat(Rz @ _quat_mat(self.quat0))
        s[nq : nq + 3] = self.spin_rate * _cross([0.0, 0.0, 1.0], Rz @ self.offset_m)
        s[nq + 3 : nq + 6] = self.spin_rate * self.axis_B
        s[nq + m.nv :] = self.ctrl[plant.act_ids]
        return s

    def to_dict(self) -> dict:
        """JSON-ready summary (``quadmj info --json``)."""
        return {
            "lost": list(self.lost), "spin_rate_rad_s": self.spin_rate, "axis_B": self.axis_B.tolist(),
            "tilt_deg": self.tilt_deg, "thrust_N": self.thrust_N.tolist(), "margin": self.margin,
            "offset_m": self.offset_m.tolist(), "residual": self.residual, "yaw_damping_Nms": self.yaw_damping,
        }  # fmt: skip


# ---------------------------------------------------------------------- the spin-frame dynamics
def _heading(R: np.ndarray, b: np.ndarray) -> float:
    h = R @ b
    return float(np.arctan2(h[1], h[0]))


def spin_frame_derivative(
    plant: Plant, d: mujoco.MjData, s: np.ndarray, u: np.ndarray, center: np.ndarray, b: np.ndarray, E: np.ndarray
) -> np.ndarray:
    """Time derivative of the spin-frame quantities ``[p_H, delta, v_H, omega_B, act]`` at full state ``s``.

    Parameters
    ----------
    plant : Plant
        The vehicle whose MuJoCo model gives the accelerations (a :func:`lost_plant` for a damaged one).
    d : mujoco.MjData
        Scratch data of ``plant.model``.
    s : numpy.ndarray
        (ns,) full state.
    u : numpy.ndarray
        (nu,) controls.
    center : numpy.ndarray
        (3,) axis point ``c`` [m, world].
    b, E : numpy.ndarray
        (3,) heading vector and (3, 2) reduced-attitude basis in the body frame.

    Returns
    -------
    numpy.ndarray
        (11 + na,) derivative, spin frame ``H`` (the module docstring's formulas), after ``mj_forward`` with the
        rotor drag applied.
    """
    m = plant.model
    plant.set_state(d, s)
    d.ctrl[:] = u
    d.xfrc_applied[:] = 0.0
    plant.apply_drag(d)
    mujoco.mj_forward(m, d)
    qa, nq = plant.qpos_adr, m.nq
    R = _quat_mat(s[qa + 3 : qa + 7])
    w = s[nq + 3 : nq + 6]
    v = s[nq : nq + 3]
    P = s[qa : qa + 3] - center
    h = R @ b
    hd = R @ _cross(w, b)
    psid = (h[0] * hd[1] - h[1] * hd[0]) / (h[0] ** 2 + h[1] ** 2)
    Rt = _rot_z(-np.arctan2(h[1], h[0]))
    ez = np.array([0.0, 0.0, 1.0])
    out = np.empty(11 + m.na)
    out[0:3] = Rt @ (v - psid * _cross(ez, P))
    out[3:5] = E.T @ _cross(R.T @ ez, w)
    out[5:8] = Rt @ (d.qacc[:3] - psid * _cross(ez, v))
    out[8:11] = d.qacc[3:6]
    out[11:] = d.act_dot
    return out


# ---------------------------------------------------------------------- the equilibrium
def _thrust_dir(plant: Plant) -> np.ndarray:
    """Body direction of the rotors' force at the hover trim (body z on a flat airframe)."""
    f = plant.wrench_map[:3] @ plant.hover_ctrl + plant.wrench_bias[:3]
    return f / np.linalg.norm(f)


def _spin_max(plant: Plant) -> float:
    """The gyro's range when the MJCF gives one (its cutoff), else :data:`SPIN_MAX` [rad/s]."""
    m = plant.model
    for i in range(m.nsensor):
        if m.sensor_type[i] == mujoco.mjtSensor.mjSENS_GYRO and m.sensor_cutoff[i] > 0:
            return 0.8 * float(m.sensor_cutoff[i])
    return SPIN_MAX


class _Problem:
    """The root-finding problem on a damaged plant: unknowns ``z = [u_alive, a, b, omega, rho_x, rho_y]``."""

    def __init__(self, lp: Plant, lost: Sequence[int]) -> None:
        self.p = lp
        self.d = mujoco.MjData(lp.model)
        self.lost = tuple(int(i) for i in lost)
        dead = {lp.rotors[i].actuator_id for i in self.lost}
        self.alive = np.array([j for j in range(lp.nu) if j not in dead], dtype=int)
        self.dead = np.array(sorted(dead), dtype=int)
        self.e = _thrust_dir(lp)
        self.E0 = _basis(self.e)
        self.lo, self.hi = lp.ctrl_min[self.alive], lp.ctrl_max[self.alive]
        self.span = self.hi - self.lo
        self.na = len(self.alive)
        self.center = np.zeros(3)

    def unpack(self, z: np.ndarray) -> tuple:
        u = self.p.ctrl_min.copy()  # the lost rotors at their lowest control (they make nothing anyway)
        u[self.alive] = self.lo + z[: self.na] * self.span
        a, b, w, rx, ry = z[self.na : self.na + 5]
        n = self.e + self.E0 @ np.array([a, b])
        n /= np.linalg.norm(n)
        return u, n, w, np.array([rx, ry, 0.0])

    def frame(self, n: np.ndarray) -> tuple:
        R0 = _rot_between(n, np.array([0.0, 0.0, 1.0]))
        E = _basis(n)
        b = E[:, 0]
        return R0, E, b

    def state(self, u: np.ndarray, n: np.ndarray, w: float, rho: np.ndarray, R0: np.ndarray) -> np.ndarray:
        p, m = self.p, self.p.model
        s = np.zeros(p.ns)
        s[: m.nq] = m.qpos0
        qa, nq = p.qpos_adr, m.nq
        s[qa : qa + 3] = self.center + rho
        s[qa + 3 : qa + 7] = _mat_quat(R0)
        s[nq : nq + 3] = w * _cross([0.0, 0.0, 1.0], rho)
        s[nq + 3 : nq + 6] = w * n
        s[nq + m.nv :] = u[p.act_ids]
        return s

    def residual(self, z: np.ndarray) -> np.ndarray:
        """The six spin-frame accelerations ``[dv_H (3), d omega_B (3)]`` at ``z``."""
        u, n, w, rho = self.unpack(z)
        R0, E, b = self.frame(n)
        f = spin_frame_derivative(self.p, self.d, self.state(u, n, w, rho, R0), u, self.center, b, E)
        return f[5:11]

    def jac(self, z: np.ndarray, eps: float = 1e-7) -> np.ndarray:
        J = np.empty((6, len(z)))
        for i in range(len(z)):
            dz = np.zeros(len(z))
            dz[i] = eps
            J[:, i] = (self.residual(z + dz) - self.residual(z - dz)) / (2 * eps)
        return J

    def margin(self, z: np.ndarray) -> float:
        x = z[: self.na]
        return float(np.min(np.minimum(x, 1.0 - x)))


def _limits(plant: Plant, lost: Sequence[int]) -> str | None:
    """Words with the number that falls short when no relaxed hover can exist, else None.

    Two necessary conditions: the remaining rotors can lift the weight, and — where MuJoCo shows no yaw damping —
    their reaction moments can cancel while they do (otherwise the spin has nothing to bound it).
    """
    keep = [r for i, r in enumerate(plant.rotors) if i not in set(lost)]
    weight = float(plant.mass * np.linalg.norm(plant.gravity))
    e = _thrust_dir(plant)
    lift = sum(max(r.thrust_max_N * float(r.axis @ e), 0.0) for r in keep)
    if not keep or lift < weight:
        return (f"too little thrust: the remaining rotors give at most {lift:.4g} N along the thrust axis against "
                f"the weight {weight:.4g} N ({plant.mass:.4g} kg)")  # fmt: skip
    gamma = yaw_damping(plant, lost, e, 5.0)
    if gamma <= 1e-9 * plant.inertia[2, 2]:
        # least |yaw reaction| while lifting the weight (an LP in the thrusts; u = |sum kappa_i T_i|)
        k = np.array([r.yaw_per_thrust_m * float(r.axis @ e) + float(_cross(r.position_m, r.axis) @ e)
                      for r in keep])  # fmt: skip
        lo = np.array([r.thrust_min_N for r in keep])
        hi = np.array([r.thrust_max_N for r in keep])
        az = np.array([float(r.axis @ e) for r in keep])
        nk = len(keep)
        c = np.r_[np.zeros(nk), 1.0]
        A = np.r_[np.c_[k[None], -1.0], np.c_[-k[None], -1.0], np.c_[-az[None], 0.0]]
        res = linprog(c, A_ub=A, b_ub=[0.0, 0.0, -weight], bounds=[*zip(lo, hi, strict=True), (0, None)],
                      method="highs")  # fmt: skip
        least = float(res.fun) if res.status == 0 else np.inf
        if least > 1e-9 * weight * plant.size:
            return (
                f"no yaw damping to bound the spin: MuJoCo shows {gamma:.3g} N m s about the thrust axis, and the "
                f"remaining rotors' reaction moment is at least {least:.4g} N m while they lift the weight"
            )
    return None


def level_headroom(plant: Plant, lost: Sequence[int]) -> float:
    """Room left while the spin builds: the largest headroom of the remaining rotors holding the weight level.

    Before a relaxed hover's spin has built up there is no gyroscopic moment to lean on: the remaining rotors
    must lift the weight along the thrust axis with no moment across it (the yaw reaction is free: it is what
    spins the vehicle up). Returned: the largest ``h`` such that every remaining rotor's thrust stays at least
    ``h`` of its range below its maximum there (an LP in the thrusts) [-]; negative when even the maximum
    cannot (too little thrust), ``-inf`` when no thrusts balance the moments. On the x250 without one rotor the
    two beside it lift it alone with the opposite one at zero: 0.34; on the os4, 0.09.
    """
    keep = [r for i, r in enumerate(plant.rotors) if i not in set(lost)]
    if not keep:
        return -np.inf
    e = _thrust_dir(plant)
    E = _basis(e)
    weight = float(plant.mass * np.linalg.norm(plant.gravity))
    lo = np.array([r.thrust_min_N for r in keep])
    hi = np.array([r.thrust_max_N for r in keep])
    az = np.array([float(r.axis @ e) for r in keep])
    # moment across the thrust axis per newton of each rotor (its lever and its reaction), about the CoM
    mom = np.array([E.T @ (np.cross(r.position_m, r.axis) + r.yaw_per_thrust_m * r.axis) for r in keep]).T
    nk = len(keep)
    c = np.r_[np.zeros(nk), -1.0]  # maximize h
    A_eq = np.r_[np.c_[az[None], 0.0], np.c_[mom, np.zeros(2)]]
    A_ub = np.c_[np.eye(nk), hi - lo]  # T_i + h (hi_i - lo_i) <= hi_i
    res = linprog(c, A_ub=A_ub, b_ub=hi, A_eq=A_eq, b_eq=[weight, 0.0, 0.0],
                  bounds=[*zip(lo, hi, strict=True), (-1.0, 1.0)], method="highs")  # fmt: skip
    return float(res.x[-1]) if res.status == 0 else -np.inf


def yaw_damping(plant: Plant, lost: Sequence[int], axis_B: np.ndarray, omega: float) -> float:
    """``-d tau / d omega`` about ``axis_B`` [N m s] at spin ``omega`` [rad/s], from MuJoCo (fluid + rotor drag).

    Central difference of the body's angular acceleration (times the inertia) along ``axis_B`` at rest in
    level attitude, rotors off: what bounds the spin of a vehicle whose rotors cannot cancel their yaw moment.
    """
    lp = lost_plant(plant, [])
    d = mujoco.MjData(lp.model)
    s = lp.hover_state()
    nq = lp.model.nq
    n = np.asarray(axis_B, dtype=float) / np.linalg.norm(axis_B)

    def tau(w: float) -> float:
        s2 = s.copy()
        s2[nq + 3 : nq + 6] = w * n
        lp.set_state(d, s2)
        d.ctrl[:] = 0.0
        d.xfrc_applied[:] = 0.0
        lp.apply_drag(d)
        mujoco.mj_forward(lp.model, d)
        return float(n @ (lp.inertia @ d.qacc[3:6] + _cross(s2[nq + 3 : nq + 6], lp.inertia @ s2[nq + 3 : nq + 6])))

    h = 1e-3 * max(abs(omega), 1.0)
    return -(tau(omega + h) - tau(omega - h)) / (2 * h)


def relaxed_hover(plant: Plant, lost: Sequence[int], spin_max: float | None = None, starts: int = 8) -> RelaxedHover:
    """The relaxed hover of ``plant`` without rotors ``lost``, found on MuJoCo; or :class:`NoRelaxedHover`.

    Parameters
    ----------
    plant : Plant
        The vehicle (healthy; the lost rotors are removed on a copy, :func:`lost_plant`).
    lost : sequence of int
        Indices of the lost rotors among :attr:`Plant.rotors` (from 0, actuator order).
    spin_max : float, optional
        Largest spin rate allowed [rad/s]; default the gyro's range or :data:`SPIN_MAX`.
    starts : int
        Starting points of the search (spin sign and tilt azimuth): the problem is not convex.

    Returns
    -------
    RelaxedHover
        The member of the family with the largest thrust margin (module docstring), its MuJoCo spin-frame
        accelerations below :data:`RESIDUAL_TOL`.

    Raises
    ------
    NoRelaxedHover
        With the number that falls short: the thrust, the yaw damping, or the margin.
    """
    lost = tuple(sorted(int(i) for i in lost))
    memo = _FOUND.setdefault(plant, {})  # `quadmj info` reports each loss, then rehearses its plan: one search
    key = (lost, spin_max, int(starts))
    if key not in memo:
        try:
            memo[key] = _search(plant, lost, spin_max, starts)
        except NoRelaxedHover as exc:
            memo[key] = exc
    got = memo[key]
    if isinstance(got, NoRelaxedHover):
        raise NoRelaxedHover(*got.args)
    return got


# What relaxed_hover found, per Plant object (it is a function of the vehicle alone; a Plant is not edited after
# its set-up) and per (lost, spin_max, starts): dropped with the Plant.
_FOUND: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _search(plant: Plant, lost: tuple[int, ...], spin_max: float | None, starts: int) -> RelaxedHover:
    """:func:`relaxed_hover`'s search, each time (``lost`` sorted)."""
    if not lost:
        raise NoRelaxedHover("no rotor lost: the vehicle hovers with its heading held")
    why = _limits(plant, lost)
    if why is not None:
        raise NoRelaxedHover(f"{plant.source}: no relaxed hover without rotor(s) {list(lost)}: {why}")
    lp = lost_plant(plant, lost)
    pb = _Problem(lp, lost)
    wmax = float(spin_max if spin_max is not None else _spin_max(plant))
    na = pb.na
    weight = float(plant.mass * np.linalg.norm(plant.gravity))
    # bounds: normalized controls in [0, 1], tilt coordinates within ~70 deg, spin within +-wmax, offset < 1 m
    bounds = [(0.0, 1.0)] * na + [(-3.0, 3.0)] * 2 + [(-wmax, wmax)] + [(-1.0, 1.0)] * 2 + [(-0.5, 0.5)]
    scale_r = np.r_[np.full(3, 1.0 / np.linalg.norm(plant.gravity)), np.full(3, 1.0)]

    def obj(y: np.ndarray) -> float:
        return -y[-1] + SPIN_PENALTY * (y[na + 2] / wmax) ** 2

    def cons_eq(y: np.ndarray) -> np.ndarray:
        return pb.residual(y[:-1]) * scale_r

    def cons_in(y: np.ndarray) -> np.ndarray:
        x, t = y[:na], y[-1]
        return np.concatenate((x - t, 1.0 - x - t))  # np.r_'s values, without its parsing (a hot path)

    # starting points: the weight shared evenly by the remaining rotors, both spin signs, a few tilt azimuths
    k_alive = np.array([lp.actuators[j].wrench[:3] @ pb.e for j in pb.alive])
    share = weight / max(float(np.sum(np.maximum(k_alive, 0) * pb.span)), 1e-12)
    x0 = np.full(na, float(np.clip(share, 0.05, 0.95)))
    # the sense the remaining rotors' reaction moments turn the vehicle at the hover trim first: the way it spins up
    # (with yaw damping the other sense has no relaxed hover; without, it is a tie the first start keeps)
    u_h = lp.hover_ctrl.copy()
    u_h[pb.dead] = 0.0
    yaw_h = float(pb.e @ (lp.wrench_map[3:] @ u_h))
    sgn0 = -1.0 if yaw_h < 0 else 1.0
    best = None
    for j in range(starts):
        az = 2 * np.pi * (j // 2) / max(starts // 2, 1)
        sgn = sgn0 if j % 2 == 0 else -sgn0
        y0 = np.r_[x0, 0.2 * np.cos(az), 0.2 * np.sin(az), sgn * min(10.0, wmax / 2), 0.0, 0.0, 0.0]
        try:
            res = minimize(obj, y0, method="SLSQP", bounds=bounds,
                           constraints=[{"type": "eq", "fun": cons_eq}, {"type": "ineq", "fun": cons_in}],
                           options={"maxiter": 300, "ftol": 1e-10})  # fmt: skip
        except (ValueError, np.linalg.LinAlgError):
            continue
        y = res.x
        r = np.abs(cons_eq(y)).max()
        if r > 1e-5 or not np.all(np.isfinite(y)):
            continue
        m_ = pb.margin(y[:-1])
        # a tie (a family symmetric in the spin's sense: no yaw damping) keeps the earlier start (the spin-up sense
        # first), so the choice does not hang on the last bits of the arithmetic (BLAS threads)
        if best is None or obj(np.r_[y[:-1], m_]) < obj(np.r_[best[:-1], pb.margin(best[:-1])]) - 1e-7:
            best = y
    if best is None:
        raise NoRelaxedHover(
            f"{plant.source}: no relaxed hover without rotor(s) {list(lost)}: the search found no spinning state "
            f"in which MuJoCo's accelerations vanish within the thrust limits (spin up to {wmax:.3g} rad/s)"
        )
    z = _newton(pb, best[:-1])
    margin = pb.margin(z)
    if margin < MIN_MARGIN:
        raise NoRelaxedHover(
            f"{plant.source}: no relaxed hover without rotor(s) {list(lost)} with room to control: the best leaves "
            f"the remaining rotors {100 * margin:.1f} % of their range (at least {100 * MIN_MARGIN:.0f} % needed)"
        )
    return _result(plant, pb, z, margin)


def spin_up_schedule(
    plant: Plant, eq: RelaxedHover, points: int = 6, min_margin: float = MIN_MARGIN
) -> list[RelaxedHover]:
    """Quasi-equilibria on the way to ``eq``'s spin: at each rate ``omega_j = j / points * omega`` (j < points).

    At a spin rate below the relaxed hover's the yaw damping cannot yet balance the rotors' reaction moment, so
    no equilibrium exists there; what can be had is a state in which every spin-frame acceleration vanishes but
    the one along the spin axis, which spins the vehicle up. Each point is the one with the largest thrust margin
    plus spin-up acceleration (the rate gained in 0.5 s weighing as much as the whole range); a loss caught in
    hover or mid-manoeuvre starts near the first (no spin) and is held by each point's LQR
    (:func:`quadmj.control.relaxed.relaxed_lqr` with ``free_spin``) until the spin reaches the relaxed hover's.
    ``residual`` of each entry holds its axial angular acceleration [rad/s^2] (signed with the spin).

    Empty when any point is not found or leaves less than :data:`MIN_MARGIN` (measured: on the shipped
    quadrotors the points below the relaxed hover's spin have no margin — the rotor opposite the lost one must
    stay near zero until the spin balances its moment — and scheduling on them doubled the peak deviation of a
    loss in hover on the x250; on the PNPNPN hexacopter every point keeps ~31 % and the schedule cut the peak
    from 0.94 m to 0.13 m). Then the relaxed hover's LQR acts from the start.
    """
    lp = lost_plant(plant, eq.lost)
    pb = _Problem(lp, eq.lost)
    na = pb.na
    sgn = 1.0 if eq.spin_rate >= 0 else -1.0
    a_ref = abs(eq.spin_rate) / 0.5
    # the equilibrium's own unknowns, from which the search walks down in spin rate
    n_tilt = np.linalg.lstsq(pb.E0, eq.axis_B / (eq.axis_B @ pb.e) - pb.e, rcond=None)[0]
    x_eq = (eq.ctrl[pb.alive] - pb.lo) / pb.span
    y = np.r_[x_eq, n_tilt, eq.offset_m[:2], pb.margin(np.r_[x_eq, 0, 0, 0, 0, 0])]
    scale_r = np.full(3, 1.0 / np.linalg.norm(plant.gravity))
    out = []
    for j in range(points - 1, -1, -1):
        w = eq.spin_rate * j / points

        def full(y: np.ndarray, w: float = w) -> np.ndarray:
            return np.r_[y[: na + 2], w, y[na + 2 : na + 4]]

        def parts(y: np.ndarray) -> tuple:
            z = full(y)
            _, n, _, _ = pb.unpack(z)
            r = pb.residual(z)
            return r, n

        def cons_eq(y: np.ndarray) -> np.ndarray:
            r, n = parts(y)
            return np.r_[r[:3] * scale_r, _basis(n).T @ r[3:]]

        def axial(y: np.ndarray) -> float:
            r, n = parts(y)
            return sgn * float(n @ r[3:])

        def cons_in(y: np.ndarray) -> np.ndarray:
            x, t = y[:na], y[-1]
            return np.r_[x - t, 1.0 - x - t, axial(y)]

        # the orbit's offset within 10 % of the airframe's size: at a low spin a tilted thrust would need a wide
        # circle (|a_h| / omega^2); bounded, the search keeps the thrust near vertical there
        r_max = 0.1 * plant.size
        bounds = [(0.0, 1.0)] * na + [(-3.0, 3.0)] * 2 + [(-r_max, r_max)] * 2 + [(-0.5, 0.5)]

        def cost(y: np.ndarray) -> float:
            return -y[-1] - axial(y) / a_ref

        # from the point above, and from level (no tilt, no offset, the same thrusts): the better feasible one
        level = np.r_[y[:na], 0.0, 0.0, 0.0, 0.0, 0.0]
        found = []
        for y0 in (y, level):
            res = minimize(cost, y0, method="SLSQP", bounds=bounds,
                           constraints=[{"type": "eq", "fun": cons_eq}, {"type": "ineq", "fun": cons_in}],
                           options={"maxiter": 300, "ftol": 1e-10})  # fmt: skip
            ok = np.abs(cons_eq(res.x)).max() < 1e-6 and axial(res.x) >= 0
            if ok and pb.margin(full(res.x)) >= min_margin - 1e-9:
                found.append(res.x)
        if not found:
            return []  # a point without room to control (or not found): the relaxed hover's LQR alone
        y = min(found, key=cost)
        z = full(y)
        out.append(_result(plant, pb, z, pb.margin(z), axial=axial(y)))
    return out[::-1]


def _newton(pb: _Problem, z: np.ndarray) -> np.ndarray:
    """Polish ``z`` onto the equilibrium: least-norm Newton steps on the six equations (quadratic convergence)."""
    z = z.copy()
    for _ in range(30):
        r = pb.residual(z)
        if np.abs(r).max() < RESIDUAL_TOL:
            break
        J = pb.jac(z)
        z = z - np.linalg.lstsq(J, r, rcond=None)[0]
    return z


def _result(plant: Plant, pb: _Problem, z: np.ndarray, margin: float, axial: float | None = None) -> RelaxedHover:
    u, n, w, rho = pb.unpack(z)
    R0, E, b = pb.frame(n)
    resid = float(np.abs(pb.residual(z)).max()) if axial is None else float(axial)
    thrust = plant.rotor_thrust(u)
    thrust[list(pb.lost)] = 0.0
    tilt = float(np.degrees(np.arccos(np.clip(n @ pb.e, -1.0, 1.0))))
    gamma = yaw_damping(plant, pb.lost, n, w)
    return RelaxedHover(lost=pb.lost, axis_B=n, spin_rate=float(w), ctrl=u, thrust_N=thrust, offset_m=rho,
                        quat0=_mat_quat(R0), heading_vec_B=b, basis_B=E, psi0=_heading(R0, b), margin=margin,
                        tilt_deg=tilt, residual=resid, yaw_damping=gamma)  # fmt: skip
