"""The estimator's Jacobians, compiled: MuJoCo's FD transition and sensor Jacobians at the prior, when due.

* :func:`ekf_linearize` — ``mjd_transitionFD`` at the prior held in the estimator's MjData, with the rotor-drag
  term: the transition ``A`` of one control step and the sensor Jacobian ``H_sens``, and, with the optional
  states, the disturbance columns (:func:`disturbance_jacobians`, in closed form);
* :func:`jacobian_distance` — how far the prior has moved from where the last Jacobian was taken (the re-use test
  of ``ekf.jacobian_tol``); :func:`ekf_linearize` refreshes on the fixed schedule of ``ekf.jacobian_every``, or
  sooner when that distance exceeds the tolerance, a contact acts or the wrench's fast adaptive level is raised.

Called by :func:`quadmj.estimation.stages.ekf_update`'s stages (which re-export these names).
Frames and units: tangent state of :mod:`quadmj.plant`; radians, metres, seconds.
"""

from __future__ import annotations

import numpy as np

from quadmj.estimation.pack import CNT_K, CNT_LIN_K, CNT_POS_DEP, CNT_REFRESHES, EkfAdapt, EkfF, EkfI, EkfPack
from quadmj.jitcache import njit
from quadmj.plant import mjc
from quadmj.plant.linearize import fd_linearize

__all__ = ["disturbance_jacobians", "jacobian_distance", "ekf_linearize"]


@njit
def disturbance_jacobians(e: EkfPack) -> None:
    """The disturbance columns of ``A`` (one physics step) and of the sensor Jacobian ``H_sens``, at the data's state.

    The disturbance ``d = [f_W; tau_B]`` is a wrench at the CoM (``c`` in the body frame). On the free
    joint's generalized forces it acts as ``qfrc = [f_W; [c]x R' f_W + tau_B]``, so ``qacc_d = M^-1 Jd d``
    (MuJoCo's mass matrix, ``mj_solveM``). Semi-implicit Euler: velocity rows ``h qacc_d``, position and
    rotation rows ``h^2 qacc_d``. The accelerometer (site ``s``, offset ``r_W`` from the body origin) reads
    ``R_S' (qacc_lin - [r_W]x R qacc_ang + ...)``; gyro and motion capture do not see ``d`` directly.
    Written into ``Xd`` (6, 6) = ``M^-1 Jd`` and ``H_sens[:, nx:nx + 6]``.
    """
    ip = e.ip
    nx = e.A_fd.shape[0]
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = e.body_xmat[3 * i + j]
    c = e.fd.Ccom  # [c]x
    Jt = e.Jd  # transposed: (6 disturbance inputs, 6 dofs), the layout mj_solveM takes
    Jt[:] = 0.0
    for i in range(3):
        Jt[i, i] = 1.0  # f_W -> linear dofs
        Jt[3 + i, 3 + i] = 1.0  # tau_B -> angular dofs
    for a in range(3):  # f_W component a -> angular dofs: ([c]x R')[:, a]
        for i in range(3):
            s = 0.0
            for k in range(3):
                s += c[i, k] * R[a, k]
            Jt[a, 3 + i] = s
    mjc.mj_solveM(e.mj.mptr, e.mj.dptr, e.Xd.ctypes.data, Jt.ctypes.data, 6)  # row j: qacc per unit input j
    H = e.H_sens
    H[:, nx : nx + 6] = 0.0
    a0 = ip[EkfI.ACCEL_ADR]
    if a0 >= 0:
        Rs = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                Rs[i, j] = e.site_xmat[3 * i + j]
        r = e.site_xpos - e.body_xpos
        for j in range(6):
            x = e.Xd[j]
            w = np.empty(3)  # R qacc_ang
            for i in range(3):
                w[i] = R[i, 0] * x[3] + R[i, 1] * x[4] + R[i, 2] * x[5]
            a_site = np.empty(3)  # qacc_lin - r x (R qacc_ang)... = qacc_lin + (R qacc_ang) x r
            a_site[0] = x[0] + w[1] * r[2] - w[2] * r[1]
            a_site[1] = x[1] + w[2] * r[0] - w[0] * r[2]
            a_site[2] = x[2] + w[0] * r[1] - w[1] * r[0]
            for i in range(3):
                H[a0 + i, nx + j] = Rs[0, i] * a_site[0] + Rs[1, i] * a_site[1] + Rs[2, i] * a_site[2]


@njit
def jacobian_distance(e: EkfPack) -> float:
    """How far the prior moved from the point the Jacobian was last taken at, in the re-use test's units.

    The largest of: the attitude change [rad], the body-rate and velocity changes over 10 rad/s and 10 m/s
    (Euclidean), every other joint's position [rad or m] and velocity (over 10) change, and each actuator's force
    change over its force range. ``A`` depends on the state through the thrust's direction and size (attitude,
    actuator forces: the velocity rows' attitude columns are ``-R [F_B]x / m``, of size ``g``, so a change
    ``dtheta`` moves them by ``g dtheta``), the rates (the gyroscopic and attitude-kinematics blocks, entries of
    size ``|omega|``: a change ``domega`` over the filter's ~0.1 s memory moves the attitude by ``0.1 domega``)
    and the velocity (the fluid forces' damping); it does not depend on the position in free flight. One unit of
    distance therefore moves ``A``'s entries by about that fraction of their size.
    """
    ip = e.ip
    nq, nv = ip[EkfI.NQ], ip[EkfI.NV]
    qa, va = ip[EkfI.QPOS_ADR], ip[EkfI.DOF_ADR]
    x, x0 = e.x, e.lin_x
    dot = 0.0
    for i in range(4):
        dot += x[qa + 3 + i] * x0[qa + 3 + i]
    worst = 2.0 * np.arccos(min(1.0, abs(dot)))
    sw = 0.0
    sv = 0.0
    for i in range(3):
        dv = x[nq + va + i] - x0[nq + va + i]
        dw = x[nq + va + 3 + i] - x0[nq + va + 3 + i]
        sv += dv * dv
        sw += dw * dw
    worst = max(worst, 0.1 * np.sqrt(sw), 0.1 * np.sqrt(sv))
    for i in range(nq):  # other joints (the free joint's 7 coordinates are above)
        if i < qa or i >= qa + 7:
            worst = max(worst, abs(x[i] - x0[i]))
    for i in range(nv):
        if i < va or i >= va + 6:
            worst = max(worst, 0.1 * abs(x[nq + i] - x0[nq + i]))
    for i in range(e.act_force.shape[0]):
        worst = max(worst, abs(e.act_force[i] - e.lin_f[i]) * e.f_scale[i])
    return worst


@njit
def _jacobian_due(e: EkfPack, k: int) -> bool:
    """Refresh the Jacobian at step ``k``? Every ``jacobian_every`` steps, and sooner when the prior moved.

    With ``ekf.jacobian_tol`` = 0 the schedule is the fixed one. Above 0, also when :func:`jacobian_distance` exceeds
    the tolerance, and at every step while the last Jacobian showed a force that depends on the position (a
    contact: its velocity rows' position columns are not zero, as they are in free flight; :func:`_position_dependent`)
    or while the IMU's innovations say the model misses something (the wrench's fast adaptive level is above 0,
    :func:`~quadmj.estimation.adapt.adapt_wrench_noise`: a rotor weakening, a gust): the state then moves in ways
    the last Jacobian did not see (measured: a rotor at 80 % mid helix B peaked at 33.5 mm instead of 20.3 mm on
    one seed of 50 with the distance test alone).
    """
    ip = e.ip
    cnt = e.cnt
    if k == 0 or k - cnt[CNT_LIN_K] >= ip[EkfI.JACOBIAN_EVERY]:
        return True
    tol = e.fp[EkfF.JAC_TOL]
    if tol <= 0.0:
        return False
    if cnt[CNT_POS_DEP] != 0 or e.adapt[EkfAdapt.FAST_LEVEL] > 0.0:
        return True
    return jacobian_distance(e) > tol


@njit
def _position_dependent(e: EkfPack) -> bool:
    """Whether ``A_fd``'s velocity rows have a position column (a contact, a position-dependent field).

    In free flight these entries are zero (to the bit for a single body; rounding of the subtree's centre of mass,
    ~1e-10, for vehicles of several bodies); a contact makes them ``h k / m`` for its stiffness ``k``, of order 1.
    Above 1e-6 counts.
    """
    ip = e.ip
    nv, va = ip[EkfI.NV], ip[EkfI.DOF_ADR]
    A = e.A_fd
    for r in range(nv, A.shape[0]):
        for c in range(va, va + 3):
            if abs(A[r, c]) > 1e-6:
                return True
    return False


@njit
def ekf_linearize(e: EkfPack) -> None:
    """Refresh ``A`` (and the sensor Jacobian ``H_sens``) at the prior held in the estimator's MjData, when due.

    When :func:`_jacobian_due`. ``A`` of one control step (``nsub`` physics steps, the disturbance
    held) is ``[[A1^nsub, sum_i A1^i G1], [0, I]]`` with ``A1`` from :func:`fd_linearize` and ``G1`` the
    disturbance's effect (:func:`disturbance_jacobians`). The finite differences leave MuJoCo's derived fields at
    their last perturbed evaluation; the accelerometer site's rotation, which the update reads
    (:func:`bias_test`), is put back to the prior's.
    """
    ip = e.ip
    k = e.cnt[CNT_K]
    if _jacobian_due(e, k):
        nd = ip[EkfI.N_WRENCH]
        nx = e.A_fd.shape[0]
        if nd > 0:
            disturbance_jacobians(e)  # before the FD call: it leaves the derived fields perturbed
        e.lin_x[:] = e.x
        e.lin_f[:] = e.act_force
        sxm = e.site_xmat.copy()
        fd_linearize(e.mj, e.fd, e.A_fd, e.A_fd, e.H_fd, False, ip[EkfI.NEED_SENSORS] != 0)
        e.site_xmat[:] = sxm
        e.cnt[CNT_LIN_K] = k
        e.cnt[CNT_REFRESHES] += 1
        e.cnt[CNT_POS_DEP] = 1 if _position_dependent(e) else 0
        if ip[EkfI.NEED_SENSORS] != 0:
            e.H_sens[:, :nx] = e.H_fd
        nsub = ip[EkfI.NSUB]
        A = e.A
        if nsub == 1:
            A[:nx, :nx] = e.A_fd
        else:
            M = e.A_fd.copy()
            for _ in range(nsub - 1):
                M = M @ e.A_fd
            A[:nx, :nx] = M
        if nd > 0:
            # G1: one physics step's response to the wrench; held over nsub steps: sum_i A1^i G1.
            h = e.fp[EkfF.TIMESTEP]
            nv = ip[EkfI.NV]
            G = A[:nx, nx : nx + nd]
            G[:] = 0.0
            for j in range(nd):
                for i in range(nv):
                    G[nv + i, j] = h * e.Xd[j, i]
                    G[i, j] = h * h * e.Xd[j, i]
            if nsub > 1:
                G1 = G.copy()
                Mi = np.eye(nx)
                acc = np.zeros((nx, nd))
                for _ in range(nsub):
                    acc += Mi @ G1
                    Mi = Mi @ e.A_fd
                G[:] = acc
            for i in range(nd):
                A[nx + i, nx + i] = 1.0
    e.cnt[CNT_K] = k + 1
