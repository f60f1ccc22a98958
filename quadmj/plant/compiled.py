"""The plant's compiled code: state algebra on MuJoCo's C API and the rotor-drag wrench and its Jacobian.

Conventions (:mod:`quadmj.plant`): quaternions (w, x, y, z); full state ``[qpos, qvel, act]``; tangent state
``[dp_W, dtheta_B, v_W, omega_B, act]``. The drag wrench is the H-force of every rotor as one body-frame 6x6 map
``D`` of the twist about the body origin (``Plant.drag_matrix``), written into ``xfrc_applied`` in the world
frame before every physics step; :func:`drag_force_jacobian` is its derivative, which ``mjd_transitionFD``
cannot see (it holds ``xfrc_applied`` fixed).
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from quadmj.jitcache import njit
from quadmj.plant import mjc

__all__ = [
    "MjView",
    "mj_view",
    "quat_to_mat",
    "quat_to_mat_rows",
    "drag_wrench",
    "drag_force_jacobian",
    "state_add",
    "state_diff",
    "state_diff_rows",
    "set_state",
    "get_state",
    "apply_drag",
    "inverse_rows",
    "mat_to_quat_rows",
    "rates_rows",
    "attitude_rows",
    "box_twice_rows",
    "flatness_rows",
]


class MjView(NamedTuple):
    """A MuJoCo model and data as compiled code reads them: the pointers and the vehicle's views of the data.

    Every pack that steps an MjData (the truth's, the estimator's) holds one, built by :func:`mj_view`; the
    arrays are the MjData's own memory, so compiled code and the bindings see the same numbers.
    """

    mptr: int  # mjModel* as an address
    dptr: int  # mjData* as an address
    qpos: np.ndarray  # (nq,)
    qvel: np.ndarray  # (nv,)
    act: np.ndarray  # (na,)
    ctrl: np.ndarray  # (nu,)
    sensordata: np.ndarray  # (nsensordata,)
    xfrc: np.ndarray  # (6,) the vehicle body's row of xfrc_applied: world force [N], torque [N m] at its CoM


def mj_view(model: mujoco.MjModel, data: mujoco.MjData, body: int) -> MjView:
    """The :class:`MjView` of ``data`` (of ``model``), with ``body``'s row of ``xfrc_applied``."""
    return MjView(
        mptr=model._address, dptr=data._address, qpos=data.qpos, qvel=data.qvel, act=data.act, ctrl=data.ctrl,
        sensordata=data.sensordata, xfrc=data.xfrc_applied[body],
    )


@njit(fastmath=False)
def quat_to_mat(q: np.ndarray, R: np.ndarray) -> None:
    """Rotation matrix (3, 3) of unit quaternion q (w, x, y, z), body to world, written into R."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)


@njit
def quat_to_mat_rows(q: np.ndarray, R: np.ndarray) -> None:
    """:func:`quat_to_mat` of each row: ``q`` (n, 4) unit quaternions (w, x, y, z) into ``R`` (n, 3, 3)."""
    for k in range(q.shape[0]):
        quat_to_mat(q[k], R[k])


@njit
def drag_wrench(
    q: np.ndarray, v: np.ndarray, omega: np.ndarray, wind: np.ndarray, D: np.ndarray, out: np.ndarray
) -> None:
    """Rotor-drag wrench in the world frame: ``out = [R f_B; R tau_B]``, ``[f_B; tau_B] = D [R'(v - wind); omega]``.

    Parameters
    ----------
    q : numpy.ndarray
        (4,) attitude quaternion.
    v : numpy.ndarray
        (3,) world velocity of the body origin [m/s].
    omega : numpy.ndarray
        (3,) body rates [rad/s].
    wind : numpy.ndarray
        (3,) world air velocity [m/s].
    D : numpy.ndarray
        (6, 6) body-frame drag map of :class:`quadmj.plant.Plant`.
    out : numpy.ndarray
        (6,) ``xfrc_applied`` row to write (world force [N], world torque about the CoM [N m]).
    """
    R = np.empty((3, 3))
    quat_to_mat(q, R)
    tw = np.empty(6)
    wb = np.empty(6)
    _drag_body(R, v, wind, omega, D, tw, wb)
    for i in range(3):
        out[i] = R[i, 0] * wb[0] + R[i, 1] * wb[1] + R[i, 2] * wb[2]
        out[3 + i] = R[i, 0] * wb[3] + R[i, 1] * wb[4] + R[i, 2] * wb[5]


@njit
def _drag_body(
    R: np.ndarray, v: np.ndarray, wind: np.ndarray, omega: np.ndarray, D: np.ndarray, tw: np.ndarray, wb: np.ndarray
) -> None:
    """Body drag wrench ``wb = D tw``, ``tw = [R'(v - wind); omega]`` (both (6,), written; ``R`` body to world)."""
    for i in range(3):
        tw[i] = R[0, i] * (v[0] - wind[0]) + R[1, i] * (v[1] - wind[1]) + R[2, i] * (v[2] - wind[2])
        tw[3 + i] = omega[i]
    for i in range(6):  # by loops: a BLAS matvec call costs more than these 36 products
        s = 0.0
        for j in range(6):
            s += D[i, j] * tw[j]
        wb[i] = s


@njit
def drag_force_jacobian(
    q: np.ndarray, v: np.ndarray, w: np.ndarray, D: np.ndarray, C: np.ndarray, Gt: np.ndarray
) -> None:
    """Transpose (nx, 6) of the generalized rotor-drag force's Jacobian that a frozen-``xfrc`` FD misses.

    Checked against the NumPy oracle ``tests/oracles/drag.py`` (``frozen_seen=True``) before its
    ``M^-1``: the caller solves with MuJoCo's mass matrix (``mj_solveM``). ``C`` is ``[c]x`` of the CoM.
    """
    T = np.empty((7, 3, 3))  # one scratch allocation: R, [vb]x, [f_b]x, [tau_b]x, Dt, R Dvf, Dvf [vb]x - [f_b]x
    R, Svb, Sf, St, Dt, RD, M = T[0], T[1], T[2], T[3], T[4], T[5], T[6]
    quat_to_mat(q, R)
    vb0 = R[0, 0] * v[0] + R[1, 0] * v[1] + R[2, 0] * v[2]  # v_B = R' v
    vb1 = R[0, 1] * v[0] + R[1, 1] * v[1] + R[2, 1] * v[2]
    vb2 = R[0, 2] * v[0] + R[1, 2] * v[1] + R[2, 2] * v[2]
    _skew_into(vb0, vb1, vb2, Svb)
    fb = np.empty(6)  # [f_b; tau_b] = D [v_B; omega]
    for i in range(6):
        fb[i] = D[i, 0] * vb0 + D[i, 1] * vb1 + D[i, 2] * vb2 + D[i, 3] * w[0] + D[i, 4] * w[1] + D[i, 5] * w[2]
    _skew_into(fb[0], fb[1], fb[2], Sf)
    _skew_into(fb[3], fb[4], fb[5], St)
    for i in range(3):
        for j in range(3):
            dt = D[3 + i, j]  # Dt = Dvt + [c]x Dvf
            rd = 0.0
            m = -Sf[i, j]
            for k in range(3):
                dt += C[i, k] * D[k, j]
                rd += R[i, k] * D[k, j]
                m += D[i, k] * Svb[k, j]
            Dt[i, j] = dt
            RD[i, j] = rd
            M[i, j] = m
    Gt[:] = 0.0
    for i in range(3):
        for j in range(3):
            g1 = 0.0  # R (-[f_b]x + Dvf [v_B]x)
            g2 = -St[i, j]  # Dt [v_B]x - ([tau_b]x + [c]x [f_b]x)
            g3 = 0.0  # R Dvf R'
            g4 = 0.0  # Dt R'
            g5 = 0.0  # R Dwf
            g6 = D[3 + i, 3 + j]  # Dwt + [c]x Dwf
            for k in range(3):
                g1 += R[i, k] * M[k, j]
                g2 += Dt[i, k] * Svb[k, j] - C[i, k] * Sf[k, j]
                g3 += RD[i, k] * R[j, k]
                g4 += Dt[i, k] * R[j, k]
                g5 += R[i, k] * D[k, 3 + j]
                g6 += C[i, k] * D[k, 3 + j]
            Gt[3 + j, i] = g1
            Gt[3 + j, 3 + i] = g2
            Gt[6 + j, i] = g3
            Gt[6 + j, 3 + i] = g4
            Gt[9 + j, i] = g5
            Gt[9 + j, 3 + i] = g6


@njit
def _skew_into(a0: float, a1: float, a2: float, S: np.ndarray) -> None:
    """``S = [a]x`` (3, 3) in place."""
    S[0, 0], S[0, 1], S[0, 2] = 0.0, -a2, a1
    S[1, 0], S[1, 1], S[1, 2] = a2, 0.0, -a0
    S[2, 0], S[2, 1], S[2, 2] = -a1, a0, 0.0


@njit
def state_add(mptr: int, s: np.ndarray, dx: np.ndarray, nq: int, nv: int) -> None:
    """``s <- s (+) dx`` in place (``mj_integratePos`` on qpos, plain sum on qvel and act)."""
    mjc.mj_integratePos(mptr, s.ctypes.data, dx.ctypes.data, 1.0)
    for i in range(s.shape[0] - nq):
        s[nq + i] += dx[nv + i]


@njit
def state_diff(mptr: int, s_a: np.ndarray, s_b: np.ndarray, nq: int, nv: int, out: np.ndarray) -> None:
    """``out = s_a (-) s_b`` (``mj_differentiatePos`` on qpos): the ``dx`` with ``s_b (+) dx == s_a``."""
    mjc.mj_differentiatePos(mptr, out.ctypes.data, 1.0, s_b.ctypes.data, s_a.ctypes.data)
    for i in range(s_a.shape[0] - nq):
        out[nv + i] = s_a[nq + i] - s_b[nq + i]


@njit
def state_diff_rows(mptr: int, S_a: np.ndarray, S_b: np.ndarray, nq: int, nv: int, out: np.ndarray) -> None:
    """Row-wise :func:`state_diff`: ``out[i] = S_a[i] (-) S_b[i]`` (the NEES errors of a whole flight)."""
    for i in range(S_a.shape[0]):
        state_diff(mptr, S_a[i], S_b[i], nq, nv, out[i])


@njit
def set_state(qpos: np.ndarray, qvel: np.ndarray, act: np.ndarray, s: np.ndarray) -> None:
    """Write a full state ``s = [qpos, qvel, act]`` into MjData views (no forward pass)."""
    nq, nv = qpos.shape[0], qvel.shape[0]
    for i in range(nq):
        qpos[i] = s[i]
    for i in range(nv):
        qvel[i] = s[nq + i]
    for i in range(act.shape[0]):
        act[i] = s[nq + nv + i]


@njit
def get_state(qpos: np.ndarray, qvel: np.ndarray, act: np.ndarray, s: np.ndarray) -> None:
    """Read MjData views into a full state ``s = [qpos, qvel, act]``."""
    nq, nv = qpos.shape[0], qvel.shape[0]
    for i in range(nq):
        s[i] = qpos[i]
    for i in range(nv):
        s[nq + i] = qvel[i]
    for i in range(act.shape[0]):
        s[nq + nv + i] = act[i]


@njit
def apply_drag(
    qpos: np.ndarray, qvel: np.ndarray, qa: int, va: int, wind: np.ndarray, D: np.ndarray, has_drag: bool,
    xfrc: np.ndarray,
) -> None:  # fmt: skip
    """:meth:`quadmj.plant.Plant.apply_drag`: the rotor-drag wrench of this state into the body's xfrc row."""
    if has_drag:
        drag_wrench(qpos[qa + 3 : qa + 7], qvel[va : va + 3], qvel[va + 3 : va + 6], wind, D, xfrc)
    else:
        xfrc[:] = 0.0


@njit(nogil=True)  # releases the GIL: the gain window's worker computes references while the loop flies
def inverse_rows(
    mptr: int, dptr: int, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray, qfrc_inverse: np.ndarray,
    qfrc_passive: np.ndarray, armature: np.ndarray, stages: bool, qa: int, va: int, p: np.ndarray, quat: np.ndarray,
    v: np.ndarray, w: np.ndarray, a: np.ndarray, alpha: np.ndarray, out: np.ndarray,
) -> None:  # fmt: skip
    """MuJoCo's inverse dynamics at every row: free-joint pose ``(p, quat)``, twist ``(v, w)``, its rate ``(a, alpha)``.

    Rows are world position [m], quaternion (w, x, y, z), world velocity [m/s], body rates [rad/s], world
    acceleration [m/s^2] and body angular acceleration [rad/s^2]; ``out`` (N, nv) receives ``qfrc_inverse``.
    The other joints stay where the data holds them. (Contacts are the caller's: :mod:`quadmj.reference`
    refuses a reference along which the vehicle touches anything.)

    ``stages``: only the stages of ``mj_inverse`` that ``qfrc_inverse`` depends on in a model without constraints,
    tendons or flexes (the caller's to decide, :func:`quadmj.reference_contact.inverse_by_stages`): kinematics,
    ``mj_comPos``, ``mj_comVel``, ``mj_passive`` and ``mj_rne`` with the acceleration term, which is
    ``M qacc + qfrc_bias`` without the armature ``mj_makeM`` adds to ``M``. So ``qfrc_inverse = rne + armature qacc -
    qfrc_passive``, the engine's up to rounding, without the mass matrix and its factor, the actuator transmissions,
    the constraint stages and a second RNE pass (60 % of ``mj_inverse`` here). False: ``mj_inverse`` itself.
    """
    nv = out.shape[1]
    for k in range(p.shape[0]):
        for i in range(3):
            qpos[qa + i] = p[k, i]
            qvel[va + i] = v[k, i]
            qvel[va + 3 + i] = w[k, i]
            qacc[va + i] = a[k, i]
            qacc[va + 3 + i] = alpha[k, i]
        for i in range(4):
            qpos[qa + 3 + i] = quat[k, i]
        if stages:
            mjc.mj_kinematics(mptr, dptr)
            mjc.mj_comPos(mptr, dptr)
            mjc.mj_comVel(mptr, dptr)
            mjc.mj_passive(mptr, dptr)
            mjc.mj_rne(mptr, dptr, np.int32(1), qfrc_inverse.ctypes.data)
            for i in range(nv):
                out[k, i] = qfrc_inverse[i] + armature[i] * qacc[i] - qfrc_passive[i]
        else:
            mjc.mj_inverse(mptr, dptr)
            for i in range(nv):
                out[k, i] = qfrc_inverse[i]


@njit
def mat_to_quat_rows(Rm: np.ndarray, out: np.ndarray) -> None:
    """Unit quaternions (N, 4) (w, x, y, z) of rotation matrices (N, 3, 3), body to world.

    Shepperd's method with the largest of ``(R00, R11, R22, trace)`` choosing the branch, which fixes the
    sign: that branch's component is positive (the rule of SciPy's ``Rotation.from_matrix``, so a reference
    keeps the sign convention it always had).
    """
    for k in range(Rm.shape[0]):
        r = Rm[k]
        tr = r[0, 0] + r[1, 1] + r[2, 2]
        i = 0
        best = r[0, 0]
        if r[1, 1] > best:
            i, best = 1, r[1, 1]
        if r[2, 2] > best:
            i, best = 2, r[2, 2]
        if tr > best:
            i = 3
        if i == 3:
            w, x, y, z = 1.0 + tr, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
        elif i == 0:
            w, x, y, z = r[2, 1] - r[1, 2], 1.0 + 2.0 * r[0, 0] - tr, r[1, 0] + r[0, 1], r[2, 0] + r[0, 2]
        elif i == 1:
            w, x, y, z = r[0, 2] - r[2, 0], r[1, 0] + r[0, 1], 1.0 + 2.0 * r[1, 1] - tr, r[2, 1] + r[1, 2]
        else:
            w, x, y, z = r[1, 0] - r[0, 1], r[2, 0] + r[0, 2], r[2, 1] + r[1, 2], 1.0 + 2.0 * r[2, 2] - tr
        n = np.sqrt(w * w + x * x + y * y + z * z)
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = w / n, x / n, y / n, z / n


@njit
def _rotvec_between(Ra: np.ndarray, Rb: np.ndarray, out: np.ndarray, j: int, scale: float) -> None:
    """``out[j] = scale * log(Ra' Rb)`` (a body-frame rotation vector [rad]) for rotations under pi."""
    # The five entries of Ra' Rb that the log needs, by hand: `Ra.T @ Rb` was a BLAS call and an allocation per row
    # (a quarter of a fixed-point pass without MuJoCo's share).
    m01, m02, m10, m12, m20, m21 = (_col_dot(Ra, Rb, 0, 1), _col_dot(Ra, Rb, 0, 2), _col_dot(Ra, Rb, 1, 0),
                                    _col_dot(Ra, Rb, 1, 2), _col_dot(Ra, Rb, 2, 0), _col_dot(Ra, Rb, 2, 1))  # fmt: skip
    tr = _col_dot(Ra, Rb, 0, 0) + _col_dot(Ra, Rb, 1, 1) + _col_dot(Ra, Rb, 2, 2)
    vx, vy, vz = 0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01)
    s = np.sqrt(vx * vx + vy * vy + vz * vz)  # sin(angle)
    c = 0.5 * (tr - 1.0)  # cos(angle)
    f = np.arctan2(s, c) / s if s > 1e-300 else 1.0  # angle / sin(angle), -> 1 at 0
    out[j, 0], out[j, 1], out[j, 2] = scale * f * vx, scale * f * vy, scale * f * vz


@njit(inline="always")
def _col_dot(Ra: np.ndarray, Rb: np.ndarray, i: int, j: int) -> float:
    """``(Ra' Rb)[i, j]``: column ``i`` of ``Ra`` dotted with column ``j`` of ``Rb`` (both (3, 3))."""
    return Ra[0, i] * Rb[0, j] + Ra[1, i] * Rb[1, j] + Ra[2, i] * Rb[2, j]


@njit
def rates_rows(Rm: np.ndarray, h: float, out: np.ndarray) -> None:
    """Body rates (N, 3) [rad/s] by central differences of rotations (N, 3, 3) on a grid of step ``h`` [s].

    ``w_k = log(R_{k-1}' R_{k+1}) / 2h``; the two ends one-sided (``N >= 2``).
    """
    n = Rm.shape[0]
    for k in range(1, n - 1):
        _rotvec_between(Rm[k - 1], Rm[k + 1], out, k, 0.5 / h)
    _rotvec_between(Rm[0], Rm[1], out, 0, 1.0 / h)
    _rotvec_between(Rm[n - 2], Rm[n - 1], out, n - 1, 1.0 / h)


@njit
def attitude_rows(force: np.ndarray, yaw: np.ndarray, out: np.ndarray) -> bool:
    """Rotations (N, 3, 3) with ``z_B`` along ``force`` (N, 3) and ``x_B`` in the vertical plane of ``yaw`` (N,).

    ``y_B = z_B x c / |z_B x c|`` with ``c = (cos yaw, sin yaw, 0)``, ``x_B = y_B x z_B``; columns of ``out``.
    False (and ``out`` partly written) when the thrust is horizontal along the heading (attitude undefined).
    """
    for k in range(force.shape[0]):
        fx, fy, fz = force[k, 0], force[k, 1], force[k, 2]
        nf = np.sqrt(fx * fx + fy * fy + fz * fz)
        zx, zy, zz = fx / nf, fy / nf, fz / nf
        cx, cy = np.cos(yaw[k]), np.sin(yaw[k])
        yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx  # z x (cx, cy, 0)
        ny = np.sqrt(yx * yx + yy * yy + yz * yz)
        if ny < 1e-9:
            return False
        yx, yy, yz = yx / ny, yy / ny, yz / ny
        xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx  # y x z
        out[k, 0, 0], out[k, 1, 0], out[k, 2, 0] = xx, xy, xz
        out[k, 0, 1], out[k, 1, 1], out[k, 2, 1] = yx, yy, yz
        out[k, 0, 2], out[k, 1, 2], out[k, 2, 2] = zx, zy, zz
    return True


@njit
def box_twice_rows(x: np.ndarray, win: int, out: np.ndarray) -> None:
    """Two passes of a centred box of ``win`` (odd) samples along axis 0, the ends padded with the edge rows.

    The same sums as ``np.convolve(np.pad(x, win // 2, mode="edge"), ones(win) / win, "valid")`` twice. Each output
    is the sum of its ``win`` inputs in their order from 0 (then divided by ``win``), as a row-by-row loop adds them,
    so the numbers do not depend on where a window of rows starts (a running sum's rounding would); the sums run
    over whole columns at once, one offset at a time.
    """
    n, m = x.shape
    h = win // 2
    col = np.empty(n)
    acc = np.empty(n)
    for j in range(m):
        for k in range(n):
            col[k] = x[k, j]
        for _ in range(2):
            _box_column(col, h, acc)
            for k in range(n):
                col[k] = acc[k] / win
        for k in range(n):
            out[k, j] = col[k]


@njit
def _box_column(src: np.ndarray, h: int, acc: np.ndarray) -> None:
    """``acc[k] = sum_{d=-h..h} src[clamp(k + d)]`` (``clamp`` to ``0 .. n-1``), added in the order of ``d``."""
    n = src.shape[0]
    for k in range(n):
        acc[k] = 0.0
    first, last = src[0], src[n - 1]
    for d in range(-h, h + 1):
        lo = min(n, max(0, -d))  # rows k < lo read before the first sample
        hi = max(lo, min(n, n - d))  # rows k >= hi read after the last
        for k in range(lo):
            acc[k] += first
        mid, shifted = acc[lo:hi], src[lo + d : hi + d]  # views: indices from 0, so the loop vectorizes
        for i in range(hi - lo):
            mid[i] += shifted[i]
        for k in range(hi, n):
            acc[k] += last


@njit(nogil=True)  # releases the GIL: a re-plan's worker computes its rows while the loop flies
def flatness_rows(
    mptr: int, dptr: int, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray, qfrc_inverse: np.ndarray,
    qfrc_passive: np.ndarray, armature: np.ndarray, stages: bool, qa: int, va: int, p: np.ndarray, v: np.ndarray,
    acc: np.ndarray, yaw: np.ndarray, c: np.ndarray, has_offset: bool, Dm: np.ndarray, mass: float, g: np.ndarray,
    iterations: int, win: int, dt: float, p_o: np.ndarray, quat: np.ndarray, v_o: np.ndarray, w: np.ndarray,
    a_o: np.ndarray, alpha: np.ndarray, Rm: np.ndarray, F: np.ndarray, tau_o: np.ndarray, qfrc: np.ndarray,
) -> bool:  # fmt: skip
    """The differential-flatness fixed point of :meth:`quadmj.reference.ReferenceSource.window`, on N rows.

    From the CoM path ``p, v, acc`` [m, m/s, m/s², world] and heading ``yaw`` [rad]: a first guess of the force the
    rotors supply, ``F = m (acc - g) - R f_drag`` with the rotor drag ``D [R' v_o; w]`` at the attitude and rates of
    the drag-free force ``m (acc - g)`` (the rigid body in still air, no MuJoCo call; skipped without rotor drag);
    then ``iterations`` passes: attitude with ``z_B`` along ``F`` (``Rm``), body rates by central differences
    (``w``), their gradient smoothed by two boxes of ``win`` samples (``alpha``, body frame), the body origin's pose,
    velocity and acceleration from the CoM offset ``c`` [m, body], the rotor drag (body wrench about the origin),
    MuJoCo's inverse dynamics at every row (:func:`inverse_rows`; ``stages`` as there, ``qfrc_passive`` and
    ``armature`` the inverse data's and model's) and the force the rotors must supply
    ``F = qfrc_inverse[force] - R f_drag`` [N, world]. Writes the last pass's rows into the output arrays and
    ``tau_o`` [N m, body, about the origin], the rotors' torque. False when the thrust is horizontal along the
    heading (attitude undefined).

    The guess leaves out only what MuJoCo adds to the rigid body (its fluid and other passive forces), so the passes
    start closer to the fixed point than from the drag-free force: three passes from it land 2-40 times nearer than
    three from the drag-free force (measured on the shipped airframes' helices; ``tests/unit/test_flatness_rows.py``
    checks it and bounds the rows' change, docs/guide/lqg.md states it). Two passes from it do not: helix B's gains
    then move by 7e-5.
    """
    n = p.shape[0]
    raw = np.empty((n, 3))
    tau_drag = np.empty((n, 3))
    f_drag = np.empty((n, 3))
    # per-row scratch, allocated once
    tw, wb = np.empty(6), np.empty(6)
    s3 = np.empty((8, 3))
    r_w, w_w, al_w, wr, ar, wwr, fw, cf = s3[0], s3[1], s3[2], s3[3], s3[4], s3[5], s3[6], s3[7]
    zero3 = np.zeros(3)
    for k in range(n):
        for i in range(3):
            F[k, i] = mass * (acc[k, i] - g[i])
    if np.any(Dm != 0.0):  # the first guess: the rotor drag at the drag-free force's attitude and rates
        if not attitude_rows(F, yaw, Rm):
            return False
        rates_rows(Rm, dt, w)
        for k in range(n):
            R = Rm[k]
            for i in range(3):
                v_o[k, i] = v[k, i]
            if has_offset:  # the origin's velocity (the CoM's less w x r); the acceleration is not needed here
                _mat_vec(R, c, r_w)
                _mat_vec(R, w[k], w_w)
                _cross(w_w, r_w, wr)
                for i in range(3):
                    v_o[k, i] -= wr[i]
            _drag_body(R, v_o[k], zero3, w[k], Dm, tw, wb)
            _mat_vec(R, wb[:3], fw)
            for i in range(3):
                F[k, i] -= fw[i]
    for _ in range(iterations):
        if not attitude_rows(F, yaw, Rm):
            return False
        rates_rows(Rm, dt, w)
        # np.gradient's rule: central inside, one-sided at the two ends.
        for i in range(3):
            raw[0, i] = (w[1, i] - w[0, i]) / dt
            raw[n - 1, i] = (w[n - 1, i] - w[n - 2, i]) / dt
            for k in range(1, n - 1):
                raw[k, i] = (w[k + 1, i] - w[k - 1, i]) / (2.0 * dt)
        if win > 1:
            box_twice_rows(raw, win, alpha)
        else:
            alpha[:, :] = raw
        mat_to_quat_rows(Rm, quat)
        for k in range(n):
            R = Rm[k]
            if has_offset:
                _mat_vec(R, c, r_w)
                _mat_vec(R, w[k], w_w)
                _mat_vec(R, alpha[k], al_w)
                _cross(w_w, r_w, wr)
                _cross(al_w, r_w, ar)
                _cross(w_w, wr, wwr)
                for i in range(3):
                    p_o[k, i] = p[k, i] - r_w[i]
                    v_o[k, i] = v[k, i] - wr[i]
                    a_o[k, i] = acc[k, i] - ar[i] - wwr[i]
            else:
                for i in range(3):
                    p_o[k, i], v_o[k, i], a_o[k, i] = p[k, i], v[k, i], acc[k, i]
            # Rotor drag at this attitude (still air): body wrench D [R' v_o; w], world force R f_B.
            _drag_body(R, v_o[k], zero3, w[k], Dm, tw, wb)
            _mat_vec(R, wb[:3], fw)
            _cross(c, wb[:3], cf)
            for i in range(3):
                f_drag[k, i] = fw[i]
                tau_drag[k, i] = wb[3 + i] + cf[i]
        inverse_rows(mptr, dptr, qpos, qvel, qacc, qfrc_inverse, qfrc_passive, armature, stages, qa, va, p_o, quat, v_o,
                     w, a_o, alpha, qfrc)  # fmt: skip
        for k in range(n):
            for i in range(3):
                F[k, i] = qfrc[k, va + i] - f_drag[k, i]
    for k in range(n):
        for i in range(3):
            tau_o[k, i] = qfrc[k, va + 3 + i] - tau_drag[k, i]
    return True


@njit
def _mat_vec(R: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """``out = R x`` for (3, 3) ``R`` and (3,) ``x``."""
    for i in range(3):
        out[i] = R[i, 0] * x[0] + R[i, 1] * x[1] + R[i, 2] * x[2]


@njit
def _cross(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """``out = a x b`` for (3,) vectors (``out`` distinct from both)."""
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
