"""The estimator's compiled stages on MuJoCo's C API: what the flight loop runs for the EKF every step.

* :func:`ekf_linearize` — the FD Jacobian at the estimate (``mjd_transitionFD`` with the rotor-drag term) and,
  with the optional states, the disturbance and bias columns;
* :func:`ekf_update` — the measurement update: IMU and motion capture (gated per group, stale samples refused,
  gate timeout), or the paper's full-state measurement; a late motion-capture sample is fused at the step it was
  taken (below);
* :func:`ekf_predict` — the nonlinear prediction by ``mj_step`` of the filter's own MjData and the covariance.

Late motion capture (``sensors.mocap_latency`` = ``L`` control steps, ``ekf.delayed_fusion``): a sample taken at
step ``s`` arrives at ``k = s + L``. The filter keeps, for each of the last ``L`` steps, its prior's covariance and
predicted sensor outputs, the Jacobians it used (sensor ``C``, transition ``A``), the IMU reading, the update's
correction and any gate-timeout inflation of ``P``. On arrival it goes back to step ``s``'s prior, fuses the
sample there together with that step's IMU reading (as an on-time filter would have), and re-runs the ``L``
covariance predictions (the stored ``A``) and IMU updates (the stored ``C``) up to step ``k``, carrying the mean's
change along to first order and rewriting the stored steps, so that the next late sample starts from them; then
step ``k``'s own update follows (:func:`_fuse_late`). The Jacobians are not refreshed at the corrected states (a
correction of millimetres). The stored steps form a ring indexed by ``k % L``: the slot of step ``s`` is the one
step ``k`` refills.

:class:`EkfPack` carries the filter's arrays and settings; :class:`quadmj.estimation.EKF` builds it once.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np

from quadmj import mjc
from quadmj.estimation.kalman import cov_predict_aug, imu_mocap_update, kalman_update
from quadmj.jitcache import njit
from quadmj.linearize import fd_linearize
from quadmj.plant.compiled import apply_drag, get_state, quat_to_mat, set_state, state_add, state_diff
from quadmj.sensors import SuiteCode

__all__ = [
    "EkfI",
    "EkfF",
    "CNT_K",
    "EkfPack",
    "disturbance_jacobians",
    "ekf_linearize",
    "ekf_update",
    "ekf_prior_sensors",
    "ekf_predict",
    "CNT_REJ_IMU",
    "CNT_REJ_MOCAP",
    "CNT_GATE_RESETS",
    "CNT_STALE",
    "CNT_REJECTED",
]


# EkfPack.cnt entries
CNT_K, CNT_REJ_IMU, CNT_REJ_MOCAP, CNT_GATE_RESETS, CNT_STALE, CNT_REJECTED = range(6)


class EkfI(IntEnum):
    """Integer settings of the filter, by name: positions in :attr:`EkfPack.ip` (one table, see ``jitcache.table``)."""

    NQ = 0
    NV = 1
    NA = 2
    QPOS_ADR = 3
    DOF_ADR = 4
    MOCAP_QUAT_ADR = 5
    JACOBIAN_EVERY = 6
    NSUB = 7
    TIMEOUT_IMU = 8
    TIMEOUT_MOCAP = 9
    WITH_DRAG = 10
    NEED_C = 11
    SUITE = 12
    HAS_DRAG = 13
    CENTERED = 14
    N_WRENCH = 15
    ACCEL_ADR = 16
    ACCEL_SITE = 17
    BODY = 18
    N_IMU_BIAS = 19
    LATENCY = 20  # motion-capture latency fused at its own time [control steps]; 0: samples fused on arrival


class EkfF(IntEnum):
    """Real settings of the filter, by name: positions in :attr:`EkfPack.fp` (FD ``eps``, step [s], chi2 gates)."""

    EPS = 0
    TIMESTEP = 1
    GATE_IMU = 2
    GATE_MOCAP = 3
    GATE_FULL = 4
    ADAPT_KEEP = 5  # fading-memory factor of the IMU's mean NIS (exp(-dt / ekf.wrench_adapt_tau))
    ADAPT_NIS = 6  # mean IMU NIS per degree of freedom at which the wrench's process noise starts to rise
    ADAPT_CAP = 7  # a single IMU NIS counts at most this much (one outlier does not raise the level alone)
    DRIFT_KEEP = 8  # fading-memory factor of the IMU's slow mean NIS (exp(-dt / ekf.wrench_drift_tau))
    DRIFT_NIS = 9  # slow mean NIS per dof above which the drift level grows (below it, it shrinks)
    DRIFT_RATE = 10  # the drift level's change per step per unit of relative excess (dt / (0.1 tau))
    DRIFT_ON = 11  # 1.0 when the drift level is on (ekf.wrench_drift > 0), else 0.0
    BIAS_K = 12  # the bias test's CUSUM allowance per motion-capture sample [innovation sigmas] (ekf.bias_test_k)
    BIAS_H = 13  # its alarm threshold (ekf.bias_test_h)
    FBAR_KEEP = 14  # fading-memory factor, per IMU step, of the force's slow mean (exp(-dt / ekf.bias_test_tau))
    MASS = 15  # the vehicle's mass [kg] (a force's specific force)
    MOCAP_DT = 16  # the motion capture's sample period [s]


class EkfPack(NamedTuple):
    """Everything the compiled EKF stages read and write (see :class:`quadmj.estimation.EKF`).

    Settings: ``ip`` holds the integers named by :class:`EkfI`, ``fp`` the reals named by :class:`EkfF`
    (built by name with :func:`quadmj.jitcache.table`, read as ``ip[EkfI.NSUB]``).

    The error state is the vehicle's tangent state (``nx``) followed by the parameter states ``dist``:
    ``n_wrench`` (0 or 6) external force at the CoM [N, world] and torque [N m, body], then ``n_imu_bias``
    (0 or 6) gyro [rad/s] and accelerometer [m/s^2] biases in their sensor frames; constants or random walks.
    ``P``, ``A``, ``Q``, ``C`` (sensor Jacobian, ``nsensordata x (nx + n_par)``), ``H_att`` and ``H_full``
    have that width; ``A_fd`` and ``C_fd`` are the vehicle part from ``mjd_transitionFD``.

    The ``h*`` arrays are the last ``L = ip[EkfI.LATENCY]`` steps of the delayed-fusion history, slot ``k % L``
    for step ``k`` (one unused slot when ``L`` is 0): ``hP`` (L, ne, ne) the prior covariance, ``hh``
    (L, nsensordata) the sensor outputs predicted at the prior, ``hC`` (L, nsensordata, ne) and ``hA`` (L, ne, ne)
    the Jacobians used, ``himu`` (L, 6) the IMU reading, ``hk`` (L,) 1 when there was one, ``hdx`` (L, ne) the
    update's correction (tangent), ``hf`` (L,) the gate-timeout factor applied to ``P`` after it (1: none).

    ``q_base``, ``q_adapt``, ``q_drift`` and ``adapt`` are the wrench's adjustable-level process noise
    (:func:`adapt_wrench_noise`): the parameter block of ``Q``'s diagonal is ``q_base + level q_adapt + drift
    q_drift``; ``hq``
    (L, n_par) keeps each step's, so that a re-propagation predicts with the level of the step it re-runs.
    """

    mptr: int
    dptr: int
    qpos: np.ndarray
    qvel: np.ndarray
    act: np.ndarray
    ctrl: np.ndarray
    sensordata: np.ndarray
    xfrc: np.ndarray
    x: np.ndarray
    P: np.ndarray
    A: np.ndarray
    A_fd: np.ndarray
    C: np.ndarray
    C_fd: np.ndarray
    dist: np.ndarray
    Jd: np.ndarray
    Xd: np.ndarray
    site_xpos: np.ndarray
    site_xmat: np.ndarray
    body_xpos: np.ndarray
    body_xmat: np.ndarray
    body_xipos: np.ndarray  # (3,) the body's own centre of mass [m, world] (where xfrc_applied acts)
    subtree_com: np.ndarray  # (3,) the vehicle's centre of mass [m, world] (where the estimated wrench acts)
    h_pred: np.ndarray
    Q: np.ndarray
    dx: np.ndarray
    stats: np.ndarray
    Gt: np.ndarray
    X: np.ndarray
    Ccom: np.ndarray
    D: np.ndarray
    zero3: np.ndarray
    R_imu: np.ndarray
    R_mocap: np.ndarray
    H_att: np.ndarray
    rows_imu: np.ndarray
    rows_mp: np.ndarray
    last_mp: np.ndarray
    last_mq: np.ndarray
    R_full: np.ndarray
    H_full: np.ndarray
    nu_full: np.ndarray
    cnt: np.ndarray
    hP: np.ndarray
    hh: np.ndarray
    hC: np.ndarray
    hA: np.ndarray
    himu: np.ndarray
    hk: np.ndarray
    hf: np.ndarray
    hdx: np.ndarray
    hq: np.ndarray  # (L, n_par) the parameter block of Q's diagonal that step's prediction used (its level's)
    q_base: np.ndarray  # (n_par,) the parameter states' own per-step random-walk variances
    q_adapt: np.ndarray  # (n_par,) the wrench's per-step variances at the full adaptive level (biases: 0)
    q_drift: np.ndarray  # (n_par,) ... at the full drift level (the force's only)
    # (12,) [the IMU's fast fading mean NIS per dof, the fast level in [0, 1], steps at a fast level > 0,
    #        the slow mean, the drift level in [0, 1], steps at a drift level > 0,
    #        the bias test's CUSUM, its alarms so far, the force estimate's slow mean (3) [N, world],
    #        the motion-capture samples since the force change became significant]
    adapt: np.ndarray
    ip: np.ndarray  # (len(EkfI),) int64, by EkfI
    fp: np.ndarray  # (len(EkfF),) float64, by EkfF


@njit
def disturbance_jacobians(e: EkfPack) -> None:
    """The disturbance columns of ``A`` (one physics step) and of the sensor Jacobian, at the data's state.

    The disturbance ``d = [f_W; tau_B]`` is a wrench at the CoM (``c`` in the body frame). On the free
    joint's generalized forces it acts as ``qfrc = [f_W; [c]x R' f_W + tau_B]``, so ``qacc_d = M^-1 Jd d``
    (MuJoCo's mass matrix, ``mj_solveM``). Semi-implicit Euler: velocity rows ``h qacc_d``, position and
    rotation rows ``h^2 qacc_d``. The accelerometer (site ``s``, offset ``r_W`` from the body origin) reads
    ``R_S' (qacc_lin - [r_W]x R qacc_ang + ...)``; gyro and motion capture do not see ``d`` directly.
    Written into ``A_fd``-sized scratch: ``Xd`` (6, 6) = ``M^-1 Jd`` and ``C[:, nx:]``.
    """
    ip = e.ip
    nx = e.A_fd.shape[0]
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = e.body_xmat[3 * i + j]
    c = e.Ccom  # [c]x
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
    mjc.mj_solveM(e.mptr, e.dptr, e.Xd.ctypes.data, Jt.ctypes.data, 6)  # row j: qacc per unit input j
    C = e.C
    C[:, nx : nx + 6] = 0.0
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
                C[a0 + i, nx + j] = Rs[0, i] * a_site[0] + Rs[1, i] * a_site[1] + Rs[2, i] * a_site[2]


@njit
def ekf_linearize(e: EkfPack) -> None:
    """Refresh ``A`` (and the sensor Jacobian ``C``) at the prior held in the estimator's MjData.

    Every ``jacobian_every`` updates. ``A`` of one control step (``nsub`` physics steps, the disturbance
    held) is ``[[A1^nsub, sum_i A1^i G1], [0, I]]`` with ``A1`` from :func:`fd_linearize` and ``G1`` the
    disturbance's effect (:func:`disturbance_jacobians`).
    """
    ip = e.ip
    k = e.cnt[CNT_K]
    if k % ip[EkfI.JACOBIAN_EVERY] == 0:
        nd = ip[EkfI.N_WRENCH]
        nx = e.A_fd.shape[0]
        if nd > 0:
            disturbance_jacobians(e)  # before the FD call: it leaves the derived fields perturbed
        fd_linearize(
            e.mptr, e.dptr, e.fp[EkfF.EPS], ip[EkfI.CENTERED] != 0, e.A_fd, e.A_fd, e.C_fd, False,
            ip[EkfI.NEED_C] != 0, ip[EkfI.WITH_DRAG] != 0, e.qpos, e.qvel, ip[EkfI.QPOS_ADR], ip[EkfI.DOF_ADR], e.D,
            e.Ccom, e.Gt, e.X, e.fp[EkfF.TIMESTEP],
        )  # fmt: skip
        if ip[EkfI.NEED_C] != 0:
            e.C[:, :nx] = e.C_fd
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


@njit
def adapt_wrench_noise(e: EkfPack, nis_imu: float) -> None:
    """Adjustable-level process noise on the wrench states, from this step's IMU NIS (against the prior).

    Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking and Navigation* (2001), sec. 11.2:
    a maneuver shows as innovations larger than their covariance says, and the process noise is raised while it
    lasts. Here the IMU's NIS per degree of freedom (capped at ``ADAPT_CAP`` per sample) is averaged with a
    fading memory (``ADAPT_KEEP``; mean 1 when the filter is consistent); the level is
    ``clip(mean / ADAPT_NIS - 1, 0, 1)`` and the wrench's per-step random-walk variance ``q_base + level
    q_adapt + drift q_drift`` (the slow drift level, below), used by the next prediction. A force or torque the
    model lacks (a weak rotor, a gust) reaches the
    accelerometer and gyro at once, so its states open within milliseconds — also while the motion capture is
    out — and close again once the wrench is learned; undisturbed, the level stays 0 and the filter is the
    one of constant (or slowly wandering) parameters.

    A bias that appears in flight raises the IMU's innovations as a force does, so the fast level lets the
    wrench take it; the motion capture then tells the two apart (:func:`bias_test`), against the force's slow mean
    kept here (``FBAR_KEEP``; held while the test's CUSUM is above 0, so that a phantom does not become the
    reference it is measured against).
    """
    fp, a = e.fp, e.adapt
    if not np.isfinite(nis_imu):
        return
    if e.ip[EkfI.N_WRENCH] > 0 and a[6] == 0.0:
        rf = fp[EkfF.FBAR_KEEP]
        for i in range(3):
            a[8 + i] = rf * a[8 + i] + (1.0 - rf) * e.dist[i]
    x = min(nis_imu, fp[EkfF.ADAPT_CAP]) / 6.0
    r = fp[EkfF.ADAPT_KEEP]
    a[0] = r * a[0] + (1.0 - r) * x
    lvl = min(1.0, max(0.0, a[0] / fp[EkfF.ADAPT_NIS] - 1.0))
    a[1] = lvl
    if lvl > 0.0:
        a[2] += 1.0
    # The drift level: a persistent small excess (a force that keeps changing a little, as a wind's drag does
    # along a path) never reaches the fast threshold. It is integrated instead: the slow mean's relative excess
    # over DRIFT_NIS moves the level (a 10 % excess fills it in one tau), so it settles where the innovations are
    # back near DRIFT_NIS, and falls back to 0 in a consistent flight (mean NIS per dof 1). It walks the force
    # only (q_drift) and is held while the fast level acts (measured: integrating through a 65 % rotor's
    # transient tipped one of 50 flights into divergence).
    rs = fp[EkfF.DRIFT_KEEP]
    a[3] = rs * a[3] + (1.0 - rs) * x
    if fp[EkfF.DRIFT_ON] > 0.0 and lvl == 0.0:  # off with ekf.wrench_drift = 0; held while the fast level acts
        a[4] = min(1.0, max(0.0, a[4] + fp[EkfF.DRIFT_RATE] * (a[3] / fp[EkfF.DRIFT_NIS] - 1.0)))
    if a[4] > 0.0:
        a[5] += 1.0
    nx = e.A_fd.shape[0]
    for i in range(e.q_base.shape[0]):
        e.Q[nx + i, nx + i] = e.q_base[i] + lvl * e.q_adapt[i] + a[4] * e.q_drift[i]


@njit
def _same_block(r: int, c: int, nx: int) -> bool:
    """Whether tangent entries ``r`` and ``c`` are in the same one of: position (0:3), velocity (6:9), parameters."""
    br = 0 if r < 3 else (1 if r < 9 else (2 if r >= nx else 3))
    bc = 0 if c < 3 else (1 if c < 9 else (2 if c >= nx else 3))
    return br == bc


@njit
def bias_test(e: EkfPack, P: np.ndarray, C: np.ndarray, h: np.ndarray, mocap_pos: np.ndarray) -> None:
    """Is the force the filter just learned a phantom of a sensor error? A sequential test on the motion capture.

    A bias that appears in flight moves the accelerometer's reading as a force ``df`` would, and the fast level
    (:func:`adapt_wrench_noise`) lets the wrench take it. The prediction then moves the vehicle by ``df`` — the
    controller cancels it, moving the truth the other way — so the motion capture sees the vehicle fall behind
    the prediction, against ``df``. A real force the wrench has not fully learned leaves the vehicle ahead of the
    prediction, along ``df``. So the evidence of a sample is ``z = -(nu . df) / sqrt(df' S df)``, its position
    innovation ``nu`` at the prior (covariance ``S = C_p P C_p' + R_p``) against ``df`` (the force estimate less its
    slow mean [N, world]), in its own sigmas: N(0, 1) under a right model, positive for a phantom. It is
    counted only while ``df`` is beyond 3 sigma of the force estimate's uncertainty.

    Page's CUSUM (Page 1954; Basseville & Nikiforov 1993, ch. 2) sums it: ``g = max(0, g + z - BIAS_K)``. At
    ``g > BIAS_H`` (with the fast level at 0: the IMU explained) the alarm re-initializes along the hypothesis,
    as Willsky & Jones' (1976) jump detection does, with ``P += v v'``: one sigma for the whole jump along its
    signature — the force by ``-df`` and the accelerometer bias by ``R_SW df / m`` (the one direction that keeps
    their sum, which the IMU pins), and the velocity and position by what the phantom's cancellation did to the
    truth since the force changed ``T`` ago (``-a T`` and ``-a T^2 / 2``, ``a = df / m``; ``T``: the samples since
    ``df`` became significant), as three independent terms. The motion capture then moves the error from the force
    to the bias as far as it shows. ``g`` is reset. ``P`` is the prior the sample is fused at (in place, before the
    update). The accelerometer's frame ``R_SW`` is the current prior's (a late sample's step is 10 ms older).
    """
    ip = e.ip
    if ip[EkfI.N_WRENCH] == 0 or ip[EkfI.N_IMU_BIAS] == 0:
        return
    fp = e.fp
    nx = e.A_fd.shape[0]
    a = e.adapt
    df = np.empty(3)
    for i in range(3):
        df[i] = e.dist[i] - a[8 + i]
    dd = df[0] * df[0] + df[1] * df[1] + df[2] * df[2]
    var_f = (P[nx, nx] + P[nx + 1, nx + 1] + P[nx + 2, nx + 2]) / 3.0
    if not dd > 9.0 * var_f:
        a[11] = 0.0
        return
    a[11] += 1.0  # samples since the force change became significant: how long a phantom has acted
    ne = P.shape[0]
    rows = e.rows_mp
    w = np.zeros(ne)  # C_p' df
    nud = 0.0
    for i in range(3):
        r = rows[i]
        nud += (mocap_pos[i] - h[r]) * df[i]
        for j in range(ne):
            w[j] += C[r, j] * df[i]
    s = 0.0
    for i in range(ne):
        wi = w[i]
        if wi != 0.0:
            acc = 0.0
            for j in range(ne):
                acc += P[i, j] * w[j]
            s += wi * acc
    R = e.R_mocap
    for i in range(3):
        for j in range(3):
            s += df[i] * R[i, j] * df[j]
    if not s > 0.0:
        return
    a[6] = max(0.0, a[6] - nud / np.sqrt(s) - fp[EkfF.BIAS_K])
    if a[6] <= fp[EkfF.BIAS_H] or a[1] > 0.0:
        return
    # the alarm: one sigma for the whole jump along its signature (tangent: position 0:3, velocity 6:9, world)
    v = np.zeros(ne)
    Rs = e.site_xmat  # R_WS, row-major
    m = fp[EkfF.MASS]
    T = a[11] * fp[EkfF.MOCAP_DT]
    b0 = nx + ip[EkfI.N_WRENCH] + 3
    for i in range(3):
        v[i] = -0.5 * df[i] / m * T * T
        v[6 + i] = -df[i] / m * T
        v[nx + i] = -df[i]
        v[b0 + i] = (Rs[i] * df[0] + Rs[3 + i] * df[1] + Rs[6 + i] * df[2]) / m
    # three independent terms: the jump (force -> bias), and what it did to the velocity and to the position
    for r in range(ne):
        if v[r] != 0.0:
            for c in range(ne):
                if v[c] != 0.0 and _same_block(r, c, nx):
                    P[r, c] += v[r] * v[c]
    a[6] = 0.0
    a[7] += 1.0
    a[11] = 0.0


@njit
def _store_q(e: EkfPack, j: int) -> None:
    """History slot ``j`` keeps the parameter block of ``Q``'s diagonal the next prediction uses."""
    nx = e.A_fd.shape[0]
    for r in range(e.hq.shape[1]):
        e.hq[j, r] = e.Q[nx + r, nx + r]


@njit
def _scale_P(e: EkfPack, f: float) -> None:
    for i in range(e.P.shape[0]):
        for j in range(e.P.shape[1]):
            e.P[i, j] *= f


@njit
def _reopen(e: EkfPack, nis: float, dof: int) -> float:
    """Gate timeout: inflate P so that a locked-out group's NIS drops to its degrees of freedom; returns the factor."""
    f = 1.0
    if np.isfinite(nis) and nis > dof:
        f = nis / dof
        _scale_P(e, f)
    e.cnt[CNT_GATE_RESETS] += 1
    return f


@njit
def _is_stale(e: EkfPack, mocap_pos: np.ndarray, mocap_quat: np.ndarray) -> bool:
    """A motion-capture sample identical to the bit to the last one delivered (kept as the last one otherwise)."""
    same = True
    for i in range(3):
        if mocap_pos[i] != e.last_mp[i]:
            same = False
    for i in range(4):
        if mocap_quat[i] != e.last_mq[i]:
            same = False
    if not same:
        e.last_mp[:] = mocap_pos
        e.last_mq[:] = mocap_quat
    return same


@njit
def ekf_update(
    e: EkfPack, has_imu: bool, imu: np.ndarray, has_mocap: bool, mocap_pos: np.ndarray, mocap_quat: np.ndarray,
    has_full: bool, full: np.ndarray, out: np.ndarray,
) -> None:  # fmt: skip
    """Correct the prior with this step's measurements (seed eqs. 20-22, gated); ``out = [nis, dof, rejected]``.

    Linearizes at the prior first. IMU + motion capture: a motion-capture sample identical to the bit to
    the previous one is stale (a frozen tracker; real samples carry noise) and refused; each group has an
    NIS gate and a gate timeout (PX4 EKF2-style recovery, see :class:`quadmj.estimation.EKF`). Full state: one
    gated update with ``H = I``.

    With a motion-capture latency of ``L > 0`` steps (``ip[EkfI.LATENCY]``) the delivered sample is the one taken
    ``L`` steps ago and is fused at that step (:func:`_update_late`).
    """
    ip = e.ip
    if ip[EkfI.SUITE] == SuiteCode.IMU_MOCAP and ip[EkfI.LATENCY] > 0:
        _update_late(e, has_imu, imu, has_mocap, mocap_pos, mocap_quat, out)
        return
    ekf_linearize(e)
    nq, nv = ip[EkfI.NQ], ip[EkfI.NV]
    cnt = e.cnt
    if ip[EkfI.SUITE] == SuiteCode.IMU_MOCAP:
        if not has_imu:
            out[0], out[1], out[2] = np.nan, 0.0, 0.0
            return
        stale = 0
        if has_mocap and _is_stale(e, mocap_pos, mocap_quat):
            has_mocap = False
            stale = 1
        st = e.stats
        if has_mocap:
            bias_test(e, e.P, e.C, e.h_pred, mocap_pos)
        imu_mocap_update(
            e.P, e.C, e.h_pred, e.rows_imu, e.rows_mp, ip[EkfI.MOCAP_QUAT_ADR], e.H_att, imu, has_mocap, mocap_pos,
            mocap_quat, e.R_imu, e.R_mocap, e.fp[EkfF.GATE_IMU], e.fp[EkfF.GATE_MOCAP], e.dx, st,
        )  # fmt: skip
        cnt[CNT_STALE] += stale
        rejected = int(st[2]) + stale
        cnt[CNT_REJECTED] += rejected
        if st[1] > 0:
            _add_estimate(e, nq, nv)
        adapt_wrench_noise(e, st[3])
        cnt[CNT_REJ_IMU] = cnt[CNT_REJ_IMU] + 1 if st[5] != 0 else 0
        if has_mocap:
            cnt[CNT_REJ_MOCAP] = cnt[CNT_REJ_MOCAP] + 1 if st[6] != 0 else 0
        if ip[EkfI.TIMEOUT_IMU] > 0 and cnt[CNT_REJ_IMU] >= ip[EkfI.TIMEOUT_IMU]:
            _reopen(e, st[3], 6)
            cnt[CNT_REJ_IMU] = 0
        if ip[EkfI.TIMEOUT_MOCAP] > 0 and cnt[CNT_REJ_MOCAP] >= ip[EkfI.TIMEOUT_MOCAP]:
            _reopen(e, st[4], 6)
            cnt[CNT_REJ_MOCAP] = 0
        out[0], out[1], out[2] = st[0], st[1], rejected
        return
    if not has_full:
        out[0], out[1], out[2] = np.nan, 0.0, 0.0
        return
    nu = e.nu_full
    state_diff(e.mptr, full, e.x, nq, nv, nu)
    gate = e.fp[EkfF.GATE_FULL]
    nis = kalman_update(e.P, e.H_full, nu, e.R_full, gate, e.dx)
    if not np.isfinite(nis) or nis > gate:
        cnt[CNT_REJECTED] += 1
        out[0], out[1], out[2] = np.nan, 0.0, 1.0
        return
    _add_estimate(e, nq, nv)
    out[0], out[1], out[2] = nis, float(nu.shape[0]), 0.0


@njit
def _update_late(
    e: EkfPack, has_imu: bool, imu: np.ndarray, has_mocap: bool, mocap_pos: np.ndarray, mocap_quat: np.ndarray,
    out: np.ndarray,
) -> None:  # fmt: skip
    """:func:`ekf_update` with late motion capture: the sample (taken ``L`` steps ago) at its own time, then this step.

    The delivered sample is checked for staleness on arrival, fused at step ``k - L`` and the estimate brought back
    to step ``k`` (:func:`_fuse_late`); then the filter linearizes at the corrected prior, stores step ``k`` in the
    history and fuses this step's IMU reading. The IMU gate timeout acts at the current step (its inflation of
    ``P`` is stored and re-applied by later re-propagations); the motion capture's at the sample's step.
    ``out = [nis, dof, rejected]``: the IMU's NIS now plus the motion capture's share of the joint NIS at its
    step (its NIS given that step's IMU reading), their degrees of freedom and the rejected groups.
    """
    ip = e.ip
    cnt = e.cnt
    lat = ip[EkfI.LATENCY]
    k = cnt[CNT_K]
    stale = 0
    if has_mocap and _is_stale(e, mocap_pos, mocap_quat):
        has_mocap = False
        stale = 1
    if has_mocap and k < lat:
        has_mocap = False  # taken before the filter's first step: nothing to fuse it into
    nis_m, dof_m, rej_m = 0.0, 0, 0
    if has_mocap:
        nis_m, dof_m, rej_m = _fuse_late(e, mocap_pos, mocap_quat)
    ekf_linearize(e)
    # step k's prior and what its update and prediction use, for the late samples still to come
    j = k % lat
    e.hP[j] = e.P
    e.hh[j] = e.h_pred
    e.hC[j] = e.C
    e.hA[j] = e.A
    e.himu[j] = imu
    e.hk[j] = 1 if has_imu else 0
    e.hf[j] = 1.0
    e.hdx[j] = 0.0
    _store_q(e, j)
    cnt[CNT_STALE] += stale
    if not has_imu:
        cnt[CNT_REJECTED] += rej_m + stale
        out[0], out[1], out[2] = (nis_m if dof_m > 0 else np.nan), float(dof_m), float(rej_m + stale)
        return
    st = e.stats
    imu_mocap_update(
        e.P, e.C, e.h_pred, e.rows_imu, e.rows_mp, ip[EkfI.MOCAP_QUAT_ADR], e.H_att, imu, False, mocap_pos,
        mocap_quat, e.R_imu, e.R_mocap, e.fp[EkfF.GATE_IMU], e.fp[EkfF.GATE_MOCAP], e.dx, st,
    )  # fmt: skip
    if st[1] > 0:
        _add_estimate(e, ip[EkfI.NQ], ip[EkfI.NV])
    e.hdx[j] = e.dx
    adapt_wrench_noise(e, st[3])
    _store_q(e, j)
    rejected = int(st[2]) + rej_m + stale
    cnt[CNT_REJECTED] += rejected
    cnt[CNT_REJ_IMU] = cnt[CNT_REJ_IMU] + 1 if st[5] != 0 else 0
    if ip[EkfI.TIMEOUT_IMU] > 0 and cnt[CNT_REJ_IMU] >= ip[EkfI.TIMEOUT_IMU]:
        e.hf[j] = _reopen(e, st[3], 6)
        cnt[CNT_REJ_IMU] = 0
    dof = int(st[1]) + dof_m
    nis = np.nan
    if dof > 0:
        nis = (st[0] if st[1] > 0 else 0.0) + nis_m
    out[0], out[1], out[2] = nis, float(dof), float(rejected)


@njit
def _fuse_late(e: EkfPack, mocap_pos: np.ndarray, mocap_quat: np.ndarray) -> tuple[float, int, int]:
    """Fuse a motion-capture sample taken ``L`` steps ago at its step ``s = k - L``, and re-propagate to step ``k``.

    Restores the covariance of step ``s``'s prior and fuses the sample with that step's IMU reading at that prior
    (gated per group as on time; the motion capture's gate timeout counts here). The change ``dp`` of step
    ``s``'s posterior is then carried forward, step by step with the stored Jacobians: the covariance exactly
    (``P <- A P A' + Q``, then the stored IMU reading fused with the stored ``C``), the mean to first order
    (``dm = A dp`` for the next prior, predicted sensor outputs ``+ C dm``, and ``dp = dm + dx_new - dx_old`` from
    the IMU update), rewriting each step's stored prior and correction. Finally the current prior moves by ``dm``
    and its sensor outputs are recomputed by a forward pass (the next linearization is at it). Returns ``(nis,
    dof, rejected)`` of the motion capture's share. The sample's test for a sensor error (:func:`bias_test`) acts
    on the restored prior, so the re-propagation carries its re-initialization forward.

    The mean's first order is what the stored Jacobians give anyway; re-running MuJoCo's prediction at every
    re-propagated step instead changed no flight metric in its 4th digit (helix A and B at 10 and 20 ms) and cost
    25-45 % more (README, "The LQG").
    """
    ip = e.ip
    cnt = e.cnt
    nq, nv = ip[EkfI.NQ], ip[EkfI.NV]
    nx = e.A_fd.shape[0]
    ne = e.P.shape[0]
    lat = ip[EkfI.LATENCY]
    k = cnt[CNT_K]
    s = k - lat
    j = s % lat
    if e.hk[j] == 0:  # no IMU reading at that step, so no update then (as on time): the sample is dropped
        return 0.0, 0, 0
    P = e.P
    P[:] = e.hP[j]
    st = e.stats
    nis_m, dof_m, rej_m = 0.0, 0, 0
    bias_test(e, P, e.hC[j], e.hh[j], mocap_pos)
    imu_mocap_update(
        P, e.hC[j], e.hh[j], e.rows_imu, e.rows_mp, ip[EkfI.MOCAP_QUAT_ADR], e.H_att, e.himu[j], True, mocap_pos,
        mocap_quat, e.R_imu, e.R_mocap, e.fp[EkfF.GATE_IMU], e.fp[EkfF.GATE_MOCAP], e.dx, st,
    )  # fmt: skip
    dp = np.empty(ne)  # the correction of the posterior, tangent
    dm = np.zeros(ne)  # ... of the next prior
    for r in range(ne):
        dp[r] = e.dx[r] - e.hdx[j, r]
    if e.hf[j] != 1.0:
        _scale_P(e, e.hf[j])
    if st[6] == 0:
        dof_m = 6
        nis_m = st[0] - (st[3] if st[5] == 0 else 0.0)  # the joint NIS less the IMU's: the sample's share
    else:
        rej_m = 1
    cnt[CNT_REJ_MOCAP] = cnt[CNT_REJ_MOCAP] + 1 if st[6] != 0 else 0
    if ip[EkfI.TIMEOUT_MOCAP] > 0 and cnt[CNT_REJ_MOCAP] >= ip[EkfI.TIMEOUT_MOCAP]:
        _reopen(e, st[4], 6)
        cnt[CNT_REJ_MOCAP] = 0
    for i in range(s + 1, k + 1):  # the steps since, each from its stored prior
        A = e.hA[(i - 1) % lat]
        for r in range(nx, ne):  # that step's process noise (the wrench's level as it was then)
            e.Q[r, r] = e.hq[(i - 1) % lat, r - nx]
        cov_predict_aug(P, A, e.Q, nx)
        for r in range(nx):
            v = 0.0
            for c in range(ne):
                v += A[r, c] * dp[c]
            dm[r] = v
        for r in range(nx, ne):
            dm[r] = dp[r]
        if i == k:
            break
        j = i % lat
        e.hP[j] = P
        C = e.hC[j]
        h = e.hh[j]
        for r in range(C.shape[0]):
            v = 0.0
            for c in range(ne):
                v += C[r, c] * dm[c]
            h[r] += v
        if e.hk[j] != 0:
            imu_mocap_update(
                P, C, h, e.rows_imu, e.rows_mp, ip[EkfI.MOCAP_QUAT_ADR], e.H_att, e.himu[j], False, mocap_pos,
                mocap_quat, e.R_imu, e.R_mocap, e.fp[EkfF.GATE_IMU], e.fp[EkfF.GATE_MOCAP], e.dx, st,
            )  # fmt: skip
            for r in range(ne):
                dp[r] = dm[r] + e.dx[r] - e.hdx[j, r]
            e.hdx[j] = e.dx
        else:
            dp[:] = dm
        if e.hf[j] != 1.0:
            _scale_P(e, e.hf[j])
    # the current prior, corrected; MuJoCo at it (the linearization and this step's IMU update follow)
    state_add(e.mptr, e.x, dm, nq, nv)
    for r in range(nx, ne):
        e.dist[r - nx] += dm[r]
    set_state(e.qpos, e.qvel, e.act, e.x)
    ekf_prior_sensors(e)
    return nis_m, dof_m, rej_m


@njit
def _add_estimate(e: EkfPack, nq: int, nv: int) -> None:
    """Apply the correction ``dx``: the vehicle state on its manifold, the disturbance by addition."""
    state_add(e.mptr, e.x, e.dx, nq, nv)
    nx = e.A_fd.shape[0]
    for i in range(e.dist.shape[0]):
        e.dist[i] += e.dx[nx + i]


@njit
def ekf_prior_sensors(e: EkfPack) -> None:
    """Forward pass at the prior and its predicted sensor outputs ``h_pred`` (before any FD call).

    With IMU bias states the predicted gyro and accelerometer readings include the estimated biases.
    """
    mjc.mj_forward(e.mptr, e.dptr)
    e.h_pred[:] = e.sensordata
    if e.ip[EkfI.N_IMU_BIAS] > 0:
        nd = e.ip[EkfI.N_WRENCH]
        for i in range(6):
            e.h_pred[e.rows_imu[i]] += e.dist[nd + i]


@njit
def ekf_predict(e: EkfPack, u: np.ndarray) -> None:
    """Seed eqs. 17-18: the estimate through ``mj_step``, the covariance through the last Jacobian.

    The mean is stepped from the estimate with the command ``u`` [N] and the model's rotor drag;
    ``P <- A P A' + Q``; then the prior's sensor outputs are computed.
    """
    ip = e.ip
    set_state(e.qpos, e.qvel, e.act, e.x)
    e.ctrl[:] = u
    nd = ip[EkfI.N_WRENCH]
    for _ in range(ip[EkfI.NSUB]):
        apply_drag(e.qpos, e.qvel, ip[EkfI.QPOS_ADR], ip[EkfI.DOF_ADR], e.zero3, e.D, ip[EkfI.HAS_DRAG] != 0, e.xfrc)
        if nd > 0:
            # the estimated disturbance: world force at the CoM, body torque turned to the world frame
            q = e.qpos[ip[EkfI.QPOS_ADR] + 3 : ip[EkfI.QPOS_ADR] + 7]
            R = np.empty((3, 3))
            quat_to_mat(q, R)
            # xfrc_applied acts at the body's own centre of mass; the wrench is the vehicle's, at the subtree's
            # (where its Jacobian puts it): the force's moment about the body's CoM is added (r x f, world), which
            # matters when mass sits on child bodies (before, that airframe's filter diverged)
            rx = e.subtree_com[0] - e.body_xipos[0]
            ry = e.subtree_com[1] - e.body_xipos[1]
            rz = e.subtree_com[2] - e.body_xipos[2]
            f = e.dist
            for i in range(3):
                e.xfrc[i] += f[i]
                e.xfrc[3 + i] += R[i, 0] * f[3] + R[i, 1] * f[4] + R[i, 2] * f[5]
            e.xfrc[3] += ry * f[2] - rz * f[1]
            e.xfrc[4] += rz * f[0] - rx * f[2]
            e.xfrc[5] += rx * f[1] - ry * f[0]
        mjc.mj_step(e.mptr, e.dptr)
    get_state(e.qpos, e.qvel, e.act, e.x)
    cov_predict_aug(e.P, e.A, e.Q, e.A_fd.shape[0])
    ekf_prior_sensors(e)
