"""The plant: any MJCF multirotor, with everything read from the model itself.

A multirotor here is one free-joint body driven by four or more actuators that each push along
a site's axis (the rotor's thrust) and, through the sixth gear entry, make the reaction yaw moment
of that rotor's spin. Mass, inertia, rotor geometry, spin directions, thrust limits, motor lag, the
mixer and the hover trim are all discovered from :class:`mujoco.MjModel`; no vehicle constant is
copied into Python.

Tangent state (written once here, used everywhere)
--------------------------------------------------
quadmj works with two representations of the vehicle state:

*full state* ``s``, shape ``(nq + nv + na,)``
    ``[qpos (nq), qvel (nv), act (na)]`` exactly as MuJoCo stores them. For the free joint
    ``qpos = [p_W (3), q_WB (4, w x y z)]`` and ``qvel = [v_W (3), omega_B (3)]``.

*tangent state* ``dx``, shape ``(nx,) = (2 nv + na,)``
    the difference of two full states, as used by :func:`mujoco.mjd_transitionFD`:
    ``[dp_W (3), dtheta_B (3), dv_W (3), domega_B (3), dT (na)]`` — world position, body-frame
    rotation vector, world linear velocity, body angular velocity and rotor thrust states [N].
    On the seed's airframe this is the paper's 16-entry state (its eq. 3 plus the four rotor
    states of its Sec. II.A), with two deliberate changes: attitude is a rotation vector instead
    of Euler angles (no gimbal lock, and the EKF's error state lives on it) and the rotor state is
    the thrust ``T_i = b Omega_i^2`` instead of ``Omega_i`` (the actuator is then linear).

:meth:`Plant.diff` and :meth:`Plant.add` convert between the two with
:func:`mujoco.mj_differentiatePos` / :func:`mujoco.mj_integratePos`.

Rotor drag
----------
MuJoCo's fluid model (``density``/``viscosity`` in ``<option>``) acts on the body. On top of it
the plant applies the "H-force" of each rotor: ``F_i = -c_h (I - a_i a_i^T) v_i``, opposing the
in-plane air velocity ``v_i`` of rotor ``i`` (axis ``a_i``), with ``c_h`` [N s/m] read from the
MJCF entry ``<custom><numeric name="quadmj_rotor_drag">`` (absent: no rotor drag). The wrench is
linear in the body-frame twist, so it is one constant 6x6 matrix ``drag_matrix`` built at load;
:meth:`Plant.apply_drag` writes it into ``xfrc_applied`` before every physics step.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import mujoco
import numpy as np

from quadmj.errors import ModelError, UncontrollableError
from quadmj.plant.actuators import Actuator, Rotor, mixer_deficiency, read_actuator
from quadmj.plant.compiled import drag_wrench, quat_to_mat_rows
from quadmj.plant.loading import check_xml_text, custom_numeric, load_model, subtree, vehicle_sensors, with_sensors

__all__ = [
    "Rotor",
    "Actuator",
    "Plant",
    "mixer_deficiency",
    "rotation_matrix",
    "default_model_path",
    "assets_dir",
    "DRAG_KEY",
    "RADIUS_KEY",
    "THRUST_FACTOR_KEY",
]

DRAG_KEY = "quadmj_rotor_drag"
_FILTERS = (int(mujoco.mjtDyn.mjDYN_FILTER), int(mujoco.mjtDyn.mjDYN_FILTEREXACT))
RADIUS_KEY = "quadmj_rotor_radius"
THRUST_FACTOR_KEY = "quadmj_thrust_factor"


# The shipped airframes' paths live in quadmj.airframes (source tree and installed wheel alike);
# re-exported here for the callers that import them from the plant.
from quadmj.airframes import NAMED_MODELS, assets_dir, default_model_path, resolve_model_path  # noqa: E402, F401


def rotation_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3), body to world, of unit quaternions ``q`` (..., 4) in MuJoCo's (w, x, y, z) order.

    The formula is written once, in the compiled :func:`quadmj.plant.compiled.quat_to_mat` that the hot path calls;
    this is its NumPy face (no normalization: give unit quaternions).
    """
    q = np.asarray(q, dtype=float)
    rows = np.ascontiguousarray(q.reshape(-1, 4))
    R = np.empty((len(rows), 3, 3))
    quat_to_mat_rows(rows, R)
    return R.reshape(q.shape[:-1] + (3, 3))


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``_skew(a) @ b == np.cross(a, b)``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class Plant:
    """A MuJoCo multirotor and everything quadmj needs to know about it.

    The controller, the estimator and the reference work in MuJoCo's own control units (``ctrl``) and
    activations (``act``); every conversion to forces goes through the wrench map read here, which
    applies each actuator's gain, bias, gear and site frame exactly as MuJoCo does.

    Parameters
    ----------
    model : mujoco.MjModel
        A model with exactly one free-joint body (the only moving body; rigid descendants allowed) whose
        actuators all act through sites on it: rotors (a force along a site axis, with or without a
        reaction moment) and, for wrench-level models, pure body moments.
    source : str
        Where the model came from (for messages and run metadata).
    aero : bool
        False removes the fluid model and rotor drag (the seed's drag-free physics).
    notices : sequence of str
        What was changed at load (sensors added), reported by the CLI and kept in ``meta.json``.

    Attributes
    ----------
    mass : float
        Total mass of the free body's subtree [kg].
    inertia : numpy.ndarray
        (3, 3) composite inertia about the subtree's centre of mass, body frame [kg m^2].
    com_offset : numpy.ndarray
        (3,) centre of mass in the body frame [m] (relative to the free joint's origin, where ``qpos`` sits).
    gravity : numpy.ndarray
        (3,) gravitational acceleration, world frame [m/s^2].
    actuators : tuple[Actuator, ...]
        Every actuator, in MuJoCo's order.
    rotors : tuple[Rotor, ...]
        The thrust-producing actuators, in actuator order.
    wrench_map : numpy.ndarray
        (6, nu) body wrench ``[F_B; tau_B about the CoM]`` per unit of each control.
    wrench_bias : numpy.ndarray
        (6,) body wrench at zero control.
    mixer : numpy.ndarray
        (4, nu) rows ``[F_z, tau_x, tau_y, tau_z]`` of ``wrench_map`` (the seed's U1..U4, Fig. 2).
    ctrl_min, ctrl_max : numpy.ndarray
        (nu,) control limits in the actuators' units.
    hover_ctrl : numpy.ndarray
        (nu,) trim controls: the ``hover`` keyframe's when they hold the weight, else solved.
    thrust_min, thrust_max, hover_thrust : numpy.ndarray
        (n_rotors,) thrust range and trim thrust of each rotor [N].
    act_ids : numpy.ndarray
        (na,) actuator index of each activation state.
    ctrl_headroom : numpy.ndarray
        (nu,) control left above the trim in the direction that adds thrust (rotors), or either way (moments).
    torque_authority : float
        Roll/pitch torque the actuators can add about the trim, the smaller axis [N m].
    ctrl_per_newton : numpy.ndarray
        (nu,) control units per newton of rotor thrust (moment actuators: the rotors' fraction of range).
    motor_tau : numpy.ndarray
        (nu,) time constant of each actuator [s] (0: none).
    rotor_drag : float
        H-force coefficient per rotor [N s/m] (0 when the MJCF has none).
    rotor_radius : float or None
        Rotor radius [m] for momentum-theory power, when the MJCF states it.
    drag_matrix : numpy.ndarray
        (6, 6) body-frame rotor-drag wrench ``[F_B; tau_B about CoM] = drag_matrix @ [v_B; omega_B]``.
    nx, nu, na : int
        Tangent-state, input and activation dimensions (``nx = 2 nv + na``).
    notices : list of str
        What quadmj changed in the model at load or set-up (sensors added, physics step).
    """

    def __init__(
        self, model: mujoco.MjModel, source: str = "<model>", aero: bool = True, notices: Sequence[str] = ()
    ) -> None:
        self.model = model
        self.source = source
        self.aero = aero
        self.notices = list(notices)
        self._pinv_last: tuple[tuple, np.ndarray] | None = None  # balanced()'s last weighted map and its pinv
        if not aero:
            # The seed's physics (its Fig. 2): no air at all, so no fluid forces and no rotor drag.
            model.opt.density = 0.0
            model.opt.viscosity = 0.0
        self._discover()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_path(cls, path: str | os.PathLike | None = None, aero: bool = True) -> Plant:
        """Load a plant from an MJCF path or a shipped airframe's name (default: the OS4 scene).

        Sensors the realistic suite needs and the model lacks are added at load (the file is not touched).
        ``aero=False`` removes the fluid model and rotor drag (the seed's drag-free physics).
        """
        p = resolve_model_path(path)
        model = load_model(p)
        model, notices = with_sensors(model, lambda: mujoco.MjSpec.from_file(str(p)), str(p))
        return cls(model, source=str(p), aero=aero, notices=notices)

    @classmethod
    def from_xml_string(cls, xml: str, source: str = "<string>", aero: bool = True) -> Plant:
        """Load a plant from MJCF text (tests and generated airframes)."""
        check_xml_text(xml, source)  # NaN, infinite or absurd numbers refused before MuJoCo reads them
        try:
            model = mujoco.MjModel.from_xml_string(xml)
        except ValueError as exc:
            raise ModelError(f"{source}: MuJoCo rejected the model: {' '.join(str(exc).split())}") from None
        model, notices = with_sensors(model, lambda: mujoco.MjSpec.from_string(xml), source)
        return cls(model, source=source, aero=aero, notices=notices)

    def _discover(self) -> None:
        """Read everything quadmj needs of the model: joint, rigid body, actuators, sensors, rotor drag, trim.

        Each step refuses what it cannot use, by name.
        """
        self._discover_joint()
        d = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, d)
        # The free body's frame at qpos0: everything below is expressed in it.
        Rb = d.xmat[self.body_id].reshape(3, 3).copy()
        xb = d.xpos[self.body_id].copy()
        self._discover_body(d, Rb, xb)
        self._discover_actuators(d, Rb, xb)
        # Sensors by kind: the first of each kind attached to the vehicle.
        self.sensor_slices = vehicle_sensors(self.model, set(self.bodies))
        self._discover_drag()
        self._discover_trim()

    def _discover_joint(self) -> None:
        """The free joint, its body and addresses; the engine options quadmj needs (gravity along -z, integrator)."""
        m = self.model
        src = self.source
        free = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        if len(free) != 1:
            raise ModelError(f"{src}: a multirotor needs exactly one free joint, found {len(free)}")
        if m.nv != 6:
            raise ModelError(f"{src}: only the free joint may move (nv = {m.nv}, expected 6)")
        jnt = free[0]
        self.body_id = int(m.jnt_bodyid[jnt])
        if np.any(m.body_mass < 0) or np.any(m.body_inertia < 0):
            raise ModelError(f"{src}: negative mass or inertia")
        if not m.opt.timestep > 0:
            raise ModelError(f"{src}: the physics timestep must be > 0, got {m.opt.timestep}")
        g = m.opt.gravity
        if not np.linalg.norm(g) > 0:
            raise ModelError(
                f"{src}: gravity is zero; quadmj hovers against gravity along world -z (the hover thrust direction "
                f"and the trim are undefined without it)"
            )
        if not (g[2] < 0 and np.hypot(g[0], g[1]) <= 1e-9 * np.linalg.norm(g)):
            raise ModelError(f"{src}: gravity must point along world -z (z up), got {np.round(g, 6).tolist()} m/s^2")
        if m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
            # mjd_transitionFD (the linearization) and the compiled loop do not take RK4; implicitfast is MuJoCo's
            # recommended integrator and is as stable on the model's velocity-dependent forces (fluid drag).
            m.opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
            self.notices.append(
                "integrator implicitfast instead of the model's RK4 (mjd_transitionFD, which linearizes the "
                "plant, does not support RK4)"
            )
        self.qpos_adr = int(m.jnt_qposadr[jnt])
        self.dof_adr = int(m.jnt_dofadr[jnt])
        self.bodies = subtree(m, self.body_id)
        self._refuse_engine_options()

    def _discover_body(self, d: mujoco.MjData, Rb: np.ndarray, xb: np.ndarray) -> None:
        """Mass, inertia about the centre of mass and the CoM offset of the rigid subtree, in the body frame."""
        m, src = self.model, self.source
        self.mass = float(m.body_subtreemass[self.body_id])
        if not self.mass > 0:
            raise ModelError(f"{src}: the free body has no mass")
        com_w = d.subtree_com[self.body_id].copy()
        # Composite inertia of the rigid subtree about its centre of mass (parallel-axis theorem).
        I_w = np.zeros((3, 3))
        for b in self.bodies:
            Rib = d.ximat[b].reshape(3, 3)
            r = d.xipos[b] - com_w
            I_w += Rib @ np.diag(m.body_inertia[b]) @ Rib.T + m.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
        self.inertia = Rb.T @ I_w @ Rb
        if np.min(np.linalg.eigvalsh(self.inertia)) <= 0:
            raise ModelError(f"{src}: the vehicle's inertia is not positive definite: {np.round(self.inertia, 9)}")
        self.com_offset = Rb.T @ (com_w - xb)  # CoM in the body frame [m]
        self.gravity = m.opt.gravity.copy()
        self.timestep = float(m.opt.timestep)

    def _discover_actuators(self, d: mujoco.MjData, Rb: np.ndarray, xb: np.ndarray) -> None:
        """Every actuator as MuJoCo applies it, the rotors among them, their limits, lags and the wrench map."""
        m, src = self.model, self.source
        acts, rotors = [], []
        for a in range(m.nu):
            act, rotor = read_actuator(m, src, a, d, Rb, xb, self.bodies, self.com_offset)
            acts.append(act)
            if rotor is not None:
                rotors.append(rotor)
        if not rotors:
            raise ModelError(f"{src}: no actuator pushes the vehicle (every gear's force part is zero)")
        self.actuators = tuple(acts)
        self.rotors = tuple(rotors)
        self.n_rotors = len(rotors)
        self.rotor_ids = np.array([r.actuator_id for r in rotors], dtype=int)
        self.nu = m.nu
        self.na = m.na
        self.nx = 2 * m.nv + m.na
        self.ns = m.nq + m.nv + m.na
        self.act_ids = np.full(m.na, -1, dtype=int)
        for ac in acts:
            if ac.act_index >= 0:
                self.act_ids[ac.act_index] = ac.actuator_id
        if np.any(self.act_ids < 0):
            raise ModelError(f"{src}: the model has activation states that belong to no rotor")
        self.ctrl_min = np.array([ac.ctrl_min for ac in acts])
        self.ctrl_max = np.array([ac.ctrl_max for ac in acts])
        self.motor_tau = np.array([ac.tau_s for ac in acts])
        self.act_tau = self.motor_tau[self.act_ids]
        self.thrust_min = np.array([r.thrust_min_N for r in rotors])
        self.thrust_max = np.array([r.thrust_max_N for r in rotors])
        self._k = np.array([r.thrust_per_ctrl_N for r in rotors])
        self._c = np.array([r.thrust_at_zero_N for r in rotors])

        # Wrench map: controls -> body wrench about the CoM (seed Fig. 2's U1..U4 generalized to any layout).
        self.wrench_map = np.stack([ac.wrench for ac in acts], axis=1)
        self.wrench_bias = np.sum([ac.bias_wrench for ac in acts], axis=0)
        self.mixer = self.wrench_map[[2, 3, 4, 5], :]

    def _discover_drag(self) -> None:
        """Rotor drag (H-force) as one body-frame 6x6 map of the twist [v_B; omega_B] about the body origin."""
        m, src = self.model, self.source
        self.rotor_drag = (custom_numeric(m, DRAG_KEY) or 0.0) if self.aero else 0.0
        self.rotor_radius = custom_numeric(m, RADIUS_KEY)
        self.thrust_factor = custom_numeric(m, THRUST_FACTOR_KEY)
        if not np.isfinite(self.rotor_drag) or self.rotor_drag < 0:
            raise ModelError(f"{src}: {DRAG_KEY} must be >= 0, got {self.rotor_drag}")
        if self.rotor_radius is not None and not (np.isfinite(self.rotor_radius) and self.rotor_radius > 0):
            raise ModelError(f"{src}: {RADIUS_KEY} must be > 0, got {self.rotor_radius}")
        D = np.zeros((6, 6))
        for r in self.rotors:
            P = np.eye(3) - np.outer(r.axis, r.axis)
            r_o = r.position_m + self.com_offset  # rotor relative to the body origin (qvel's reference point)
            # Velocity of the rotor hub: v_B + omega_B x r_o = [I, -skew(r_o)] @ twist.
            Vi = np.hstack([np.eye(3), -_skew(r_o)])
            Fi = -self.rotor_drag * P @ Vi
            D[:3] += Fi
            D[3:] += _skew(r.position_m) @ Fi
        self.drag_matrix = D
        self.has_drag = bool(self.rotor_drag > 0)
        self._zero3 = np.zeros(3)

    def _discover_trim(self) -> None:
        """The hover trim and what is left around it: headroom, torque authority, control units per newton."""
        m, src = self.model, self.source
        # Controllability of the wrench first: on a deficient airframe the later steps (the trim) would fail
        # with an error that does not say what the airframe lacks.
        words = mixer_deficiency(self.mixer)
        if words is not None:
            raise UncontrollableError(f"{src}: {words}")
        self.hover_key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "hover")
        self.hover_ctrl = self._trim()
        self.hover_thrust = self.rotor_thrust(self.hover_ctrl)
        # Room above the trim for each control, in the direction that adds thrust (rotors) or either way.
        room = np.minimum(self.ctrl_max - self.hover_ctrl, self.hover_ctrl - self.ctrl_min)
        room[self.rotor_ids] = (self.thrust_max - self.hover_thrust) / np.abs(self._k)
        self.ctrl_headroom = room
        # Roll/pitch torque the actuators can add about the trim [N m] (the smaller axis; half of a pair's swing).
        self.torque_authority = min(float(np.abs(self.mixer[1 + i]) @ room) / 2.0 for i in range(2))
        # Control units per newton of rotor thrust: how a thrust noise [N] reads in each control. A moment
        # actuator gets the same fraction of its range as the rotors' thrust noise is of theirs.
        per_n = (self.ctrl_max - self.ctrl_min) / float(np.sum(self.thrust_max - self.thrust_min))
        per_n[self.rotor_ids] = 1.0 / np.abs(self._k)
        self.ctrl_per_newton = per_n

    def _refuse_engine_options(self) -> None:
        """Refuse what makes MuJoCo move the vehicle other than by its rotors against its weight, by name.

        The trim, the reference and the limits assume the full weight acts and every actuator pushes: gravity
        disabled or compensated, actuation disabled, or the body held by an equality constraint would each
        make them silently wrong.
        """
        m, src = self.model, self.source
        flags = int(m.opt.disableflags)
        off = {mujoco.mjtDisableBit.mjDSBL_GRAVITY: "gravity", mujoco.mjtDisableBit.mjDSBL_ACTUATION: "actuation"}
        for bit, what in off.items():
            if flags & int(bit):
                raise ModelError(
                    f'{src}: <flag {what}="disable"/> turns {what} off; quadmj flies rotors against gravity'
                )
        for b in self.bodies:
            if m.body_gravcomp[b] != 0:
                name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}"
                raise ModelError(
                    f"{src}: body {name!r} has gravcomp {m.body_gravcomp[b]:g}: the rotors must carry the "
                    f"vehicle's whole weight (remove gravcomp)"
                )
        group_off = int(m.opt.disableactuator)
        for a in range(m.nu):
            grp = int(m.actuator_group[a])
            if 0 <= grp < 31 and group_off & (1 << grp):
                name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a) or f"actuator{a}"
                raise ModelError(
                    f"{src}: actuator {name!r} is in group {grp}, which <option actuatorgroupdisable> turns off"
                )
        no_eq = mujoco.mjtDisableBit.mjDSBL_EQUALITY | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        if not flags & int(no_eq):
            for e in range(m.neq):
                if m.eq_active0[e]:
                    kind = mujoco.mjtEq(int(m.eq_type[e])).name[5:].lower()
                    name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_EQUALITY, e)
                    label = f"{kind} {name!r}" if name else kind
                    raise ModelError(
                        f"{src}: the model has an active equality constraint ({label}); a multirotor flies free"
                    )

    def hover_wrench(self) -> np.ndarray:
        """(6,) body wrench about the CoM the actuators must supply in level hover: the weight, no moment."""
        return np.concatenate([-self.mass * self.gravity, np.zeros(3)])

    def _trim(self) -> np.ndarray:
        """Hover trim controls: the ``hover`` keyframe's when they hold the weight, else solved within the limits."""
        target = self.hover_wrench() - self.wrench_bias
        weight = float(self.mass * np.linalg.norm(self.gravity))
        W, lo, hi = self.wrench_map, self.ctrl_min, self.ctrl_max
        if self.hover_key >= 0:
            u = self.model.key_ctrl[self.hover_key].copy()
            err = W @ u - target
            inside = np.all(u >= lo - 1e-9) and np.all(u <= hi + 1e-9)
            holds = np.linalg.norm(err[:3]) <= 1e-3 * weight and np.linalg.norm(err[3:]) <= 1e-3 * weight * self.size
            if inside and holds:
                return u
            self.notices.append(
                f"the 'hover' keyframe's controls do not hold the vehicle (wrench off by "
                f"{np.linalg.norm(err[:3]):.3g} N, {np.linalg.norm(err[3:]):.3g} N m"
                f"{'' if inside else ', outside the control range'}): not used, the trim is solved"
            )
            self.hover_key = -1
        # The controls nearest the middle of their ranges, each measured in its own half-range (so that rotors
        # encoded differently share the load as their ranges allow); where that leaves the limits, bounded
        # least squares.
        u = self.balanced(W, target)
        if np.any(u < lo - 1e-12) or np.any(u > hi + 1e-12):
            from scipy.optimize import lsq_linear

            u = lsq_linear(W, target, bounds=(lo, hi), method="bvls").x
        err = W @ u - target
        if np.linalg.norm(err[:3]) > 1e-6 * weight or np.linalg.norm(err[3:]) > 1e-6 * weight * self.size:
            up = W[:3] @ np.where(W[2] > 0, hi, lo) + self.wrench_bias[:3]
            if up[2] < weight:
                raise ModelError(
                    f"{self.source}: the rotors cannot hold the weight: at most {up[2]:.4g} N of thrust up against "
                    f"{weight:.4g} N ({self.mass:.4g} kg)"
                )
            raise ModelError(
                f"{self.source}: no hover trim within the control limits: the best leaves "
                f"{np.linalg.norm(err[:3]):.3g} N and {np.linalg.norm(err[3:]):.3g} N m unbalanced "
                f"(controls {np.round(u, 4).tolist()})"
            )
        return u

    def balanced(self, W: np.ndarray, rhs: np.ndarray, about: np.ndarray | None = None) -> np.ndarray:
        """Controls ``u`` with ``W u = rhs`` nearest ``about`` (default: the middle of the ranges) in range units.

        Minimizes ``sum(((u - about) / half_range)^2)`` subject to ``W u = rhs``; ``rhs`` may be (6,) or
        (N, 6) (rows), and so is the result ``(nu,)`` or ``(N, nu)``. With as many independent controls as
        wrench directions the answer is the unique one.
        """
        mid = 0.5 * (self.ctrl_min + self.ctrl_max) if about is None else about
        half = 0.5 * (self.ctrl_max - self.ctrl_min)
        Wd = W * half
        r = np.asarray(rhs, dtype=float)
        # The least-norm solution through the pseudo-inverse (lstsq's own cut-off): one small SVD, then a product
        # per row (lstsq on a window's thousands of right-hand sides took 10 us a row on the gain window's thread).
        key = (Wd.shape, Wd.tobytes())
        hit = self._pinv_last  # (key, pinv) of the last map asked: a flight's windows ask the same one
        if hit is not None and hit[0] == key:
            pinv = hit[1]
        else:
            pinv = np.linalg.pinv(Wd, rcond=np.finfo(float).eps * max(Wd.shape))
            self._pinv_last = (key, pinv)  # one assignment: safe to read from the gain window's thread
        v = (r - mid @ W.T) @ pinv.T
        return mid + v * half

    @property
    def size(self) -> float:
        """Characteristic size [m]: the largest rotor distance from the CoM (at least 1 cm)."""
        return max(0.01, max(float(np.linalg.norm(r.position_m)) for r in self.rotors))

    # ------------------------------------------------------------------ actuator forces
    def rotor_thrust(self, ctrl: np.ndarray) -> np.ndarray:
        """Thrust of each rotor [N] for controls (or activations) ``ctrl`` (..., nu): ``k u + c`` per rotor."""
        u = np.asarray(ctrl, dtype=float)[..., self.rotor_ids]
        return u * self._k + self._c

    def ctrl_force(self, state: np.ndarray, ctrl: np.ndarray) -> np.ndarray:
        """What drives each actuator's force (..., nu): its activation where it has one, else its control."""
        out = np.array(ctrl, dtype=float, copy=True)
        if self.na:
            out[..., self.act_ids] = np.asarray(state)[..., self.model.nq + self.model.nv :]
        return out

    def use_timestep(self, h: float) -> None:
        """Run the physics at step ``h`` [s] instead of the model's (``run.timestep`` or the step rule)."""
        if not h > 0:
            raise ModelError(f"{self.source}: the physics timestep must be > 0, got {h}")
        self.model.opt.timestep = h
        self.timestep = float(h)

    def copy(self) -> Plant:
        """An independent plant on a copy of the model (the truth's, so faults never reach the estimator)."""
        import copy

        new = Plant.__new__(Plant)
        new.__dict__.update(self.__dict__)
        new.model = copy.deepcopy(self.model)
        new.notices = list(self.notices)
        return new

    # ------------------------------------------------------------------ data and state
    def make_data(self, state: np.ndarray | None = None) -> mujoco.MjData:
        """New MjData at ``state`` (full), else at rest in the hover trim (the keyframe's pose when it is used)."""
        d = mujoco.MjData(self.model)
        self.set_state(d, self.hover_state() if state is None else state)
        d.ctrl[:] = self.hover_ctrl
        mujoco.mj_forward(self.model, d)
        return d

    def hover_state(self, position: np.ndarray | None = None, yaw: float = 0.0) -> np.ndarray:
        """Full state at rest in hover at ``position`` [m, world] with heading ``yaw`` [rad]."""
        s = np.zeros(self.ns)
        m = self.model
        s[: m.nq] = m.qpos0
        if self.hover_key >= 0:
            s[: m.nq] = m.key_qpos[self.hover_key]
        if position is not None:
            s[self.qpos_adr : self.qpos_adr + 3] = position
        s[self.qpos_adr + 3 : self.qpos_adr + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        s[m.nq + m.nv :] = self.hover_ctrl[self.act_ids]
        return s

    def get_state(self, d: mujoco.MjData, out: np.ndarray | None = None) -> np.ndarray:
        """Full state ``[qpos, qvel, act]`` of ``d`` (copied into ``out`` when given)."""
        m = self.model
        if out is None:
            out = np.empty(self.ns)
        out[: m.nq] = d.qpos
        out[m.nq : m.nq + m.nv] = d.qvel
        out[m.nq + m.nv :] = d.act
        return out

    def set_state(self, d: mujoco.MjData, s: np.ndarray) -> None:
        """Write a full state into ``d`` (no forward pass)."""
        m = self.model
        d.qpos[:] = s[: m.nq]
        d.qvel[:] = s[m.nq : m.nq + m.nv]
        d.act[:] = s[m.nq + m.nv :]

    def diff(self, s_a: np.ndarray, s_b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Tangent difference ``s_a (-) s_b`` (nx,): the ``dx`` with ``add(s_b, dx) == s_a``."""
        m = self.model
        nq, nv = m.nq, m.nv
        if out is None:
            out = np.empty(self.nx)
        dq = out[:nv]
        mujoco.mj_differentiatePos(m, dq, 1.0, s_b[:nq], s_a[:nq])
        out[nv:] = s_a[nq:] - s_b[nq:]
        return out

    def add(self, s: np.ndarray, dx: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Full state ``s (+) dx``: integrate the tangent displacement ``dx`` (nx,) from ``s``."""
        m = self.model
        nq, nv = m.nq, m.nv
        if out is None:
            out = s.copy()
        elif out is not s:
            out[:] = s
        q = out[:nq]
        mujoco.mj_integratePos(m, q, dx[:nv], 1.0)
        out[nq:] += dx[nv:]
        return out

    def position(self, s: np.ndarray) -> np.ndarray:
        """World position [m] of the body origin in a full state (a view)."""
        return s[self.qpos_adr : self.qpos_adr + 3]

    def quaternion(self, s: np.ndarray) -> np.ndarray:
        """Attitude quaternion (w, x, y, z), body to world, of a full state (a view)."""
        return s[self.qpos_adr + 3 : self.qpos_adr + 7]

    def rotor_states(self, s: np.ndarray) -> np.ndarray:
        """Activation states of a full state (a view): the lagged actuators' ``act``, in control units.

        :meth:`rotor_thrust` of :meth:`ctrl_force` gives newtons; empty when no actuator has dynamics.
        """
        return s[self.model.nq + self.model.nv :]

    # ------------------------------------------------------------------ forces
    def apply_drag(self, d: mujoco.MjData, wind: np.ndarray | None = None) -> None:
        """Write this state's rotor-drag wrench into ``d.xfrc_applied`` (call before each physics step).

        Uses ``qpos``/``qvel`` of ``d`` directly, so it is valid right after ``set_state`` or a step.
        ``wind`` (3,) is the world air velocity [m/s]; drag acts on the velocity relative to the air.
        """
        if not self.has_drag:
            d.xfrc_applied[self.body_id] = 0.0
            return
        # Hot path (twice per control step): one compiled kernel instead of a dozen NumPy calls.
        a, v = self.qpos_adr, self.dof_adr
        drag_wrench(
            d.qpos[a + 3 : a + 7], d.qvel[v : v + 3], d.qvel[v + 3 : v + 6], self._zero3 if wind is None else wind,
            self.drag_matrix, d.xfrc_applied[self.body_id],
        )  # fmt: skip

    def step(self, d: mujoco.MjData, ctrl: np.ndarray, nsub: int = 1) -> None:
        """Advance ``d`` by ``nsub`` physics steps holding ``ctrl`` [N], rotor drag applied every step."""
        d.ctrl[:] = ctrl
        for _ in range(nsub):
            self.apply_drag(d)
            mujoco.mj_step(self.model, d)

    # ------------------------------------------------------------------ reports
    def power(self, thrust: np.ndarray, density: float | None = None) -> np.ndarray:
        """Ideal induced power of each rotor by momentum theory, ``P = T^1.5 / sqrt(2 rho A)`` [W].

        Parameters
        ----------
        thrust : numpy.ndarray
            (..., n_rotors) rotor thrusts [N]; negative values count as zero.
        density : float, optional
            Air density [kg/m^3]; defaults to the model's ``<option density>`` or 1.225.
        """
        rho = density if density is not None else (self.model.opt.density or 1.225)
        radius = self.rotor_radius if self.rotor_radius else 0.1
        area = np.pi * radius**2
        return np.clip(thrust, 0.0, None) ** 1.5 / np.sqrt(2.0 * rho * area)
