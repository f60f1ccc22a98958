"""The settings and arrays the EKF's compiled stages share (:mod:`.stages`, :mod:`.adapt`, :mod:`.kalman`).

:class:`EkfPack` carries the filter's arrays and settings; :class:`quadmj.estimation.EKF` builds it once. ``ip`` holds
the integers named by :class:`EkfI`, ``fp`` the reals named by :class:`EkfF`, ``cnt`` the counters ``CNT_*``,
``stats`` the last update's outcome by :class:`EkfStat`, ``adapt`` the adaptive parts' state by :class:`EkfAdapt`;
``imu_mocap`` (:class:`ImuMocapModel`) the IMU and motion capture's measurement model. Every entry is read by name.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np

from quadmj.plant.compiled import MjView
from quadmj.plant.linearize import FdModel

__all__ = ["EkfI", "EkfF", "EkfStat", "EkfAdapt", "ImuMocapModel", "LateWork", "EkfPack", "late_work",
           "adapt_initial", "CNT_K", "CNT_REJ_IMU", "CNT_REJ_MOCAP", "CNT_GATE_RESETS", "CNT_STALE",
           "CNT_REJECTED", "CNT_LIN_K", "CNT_REFRESHES", "CNT_POS_DEP", "CNT_LATE_FULL", "N_CNT"]  # fmt: skip


# EkfPack.cnt entries: the step count, rejection and reset counters, and the Jacobian's re-use state (the step of
# its last refresh, the refreshes so far, 1 while the last one showed position-dependent forces such as contacts),
# and the late motion-capture samples whose re-propagation ran in full (stages._fuse_late)
(CNT_K, CNT_REJ_IMU, CNT_REJ_MOCAP, CNT_GATE_RESETS, CNT_STALE, CNT_REJECTED, CNT_LIN_K, CNT_REFRESHES, CNT_POS_DEP,
 CNT_LATE_FULL) = range(10)  # fmt: skip
N_CNT = 10


class EkfI(IntEnum):
    """Integer settings of the filter, by name: positions in :attr:`EkfPack.ip` (one table, see ``jitcache.table``)."""

    NQ = 0
    NV = 1
    NA = 2
    QPOS_ADR = 3
    DOF_ADR = 4
    JACOBIAN_EVERY = 5
    NSUB = 6
    TIMEOUT_IMU = 7
    TIMEOUT_MOCAP = 8
    NEED_SENSORS = 9  # 1: the FD call also gives the sensor Jacobian (imu-mocap suite)
    SUITE = 10
    N_WRENCH = 11
    ACCEL_ADR = 12
    ACCEL_SITE = 13
    BODY = 14
    N_IMU_BIAS = 15
    LATENCY = 16  # motion-capture latency fused at its own time [control steps]; 0: samples fused on arrival


class EkfF(IntEnum):
    """Real settings of the filter, by name: positions in :attr:`EkfPack.fp` (step [s], gate, adaptive levels)."""

    TIMESTEP = 0  # physics timestep [s]
    GATE_FULL = 1  # the full-state update's chi2 gate (the IMU's and motion capture's: ImuMocapModel)
    ADAPT_KEEP = 2  # fading-memory factor of the IMU's mean NIS (exp(-dt / ekf.wrench_adapt_tau))
    ADAPT_NIS = 3  # mean IMU NIS per degree of freedom at which the wrench's process noise starts to rise
    ADAPT_CAP = 4  # a single IMU NIS counts at most this much (one outlier does not raise the level alone)
    DRIFT_KEEP = 5  # fading-memory factor of the IMU's slow mean NIS (exp(-dt / ekf.wrench_drift_tau))
    DRIFT_NIS = 6  # slow mean NIS per dof above which the drift level grows (below it, it shrinks)
    DRIFT_RATE = 7  # the drift level's change per step per unit of relative excess (dt / (0.1 tau))
    DRIFT_ON = 8  # 1.0 when the drift level is on (ekf.wrench_drift > 0), else 0.0
    BIAS_K = 9  # the bias test's CUSUM allowance per motion-capture sample [innovation sigmas] (ekf.bias_test_k)
    BIAS_H = 10  # its alarm threshold (ekf.bias_test_h)
    FBAR_KEEP = 11  # fading-memory factor, per IMU step, of the force's slow mean (exp(-dt / ekf.bias_test_tau))
    MASS = 12  # the vehicle's mass [kg] (a force's specific force)
    MOCAP_DT = 13  # the motion capture's sample period [s]
    JAC_TOL = 14  # re-use the Jacobian while the prior moved less than this from its point (ekf.jacobian_tol; 0: off)


class EkfStat(IntEnum):
    """The last measurement update's outcome, by name: positions in :attr:`EkfPack.stats`.

    The first three are also the layout of the ``out`` array :func:`quadmj.estimation.stages.ekf_update` fills.
    """

    NIS = 0  # NIS of the accepted measurements (NaN when none was accepted)
    DOF = 1  # its degrees of freedom (accepted scalar measurements)
    REJECTED = 2  # measurement groups rejected this step
    NIS_IMU = 3  # the IMU group's NIS against the prior (NaN: absent or not positive definite)
    NIS_MOCAP = 4  # the motion capture's (NaN when there was no sample)
    IMU_REJECTED = 5  # 1 when the IMU group failed its gate
    MOCAP_REJECTED = 6  # 1 when the motion-capture group failed its gate


class EkfAdapt(IntEnum):
    """The adaptive parts' state, by name: positions in :attr:`EkfPack.adapt` (:mod:`quadmj.estimation.adapt`)."""

    FAST_MEAN = 0  # the IMU's fast fading mean NIS per dof
    FAST_LEVEL = 1  # the fast level in [0, 1]
    FAST_STEPS = 2  # steps so far at a fast level > 0
    SLOW_MEAN = 3  # the IMU's slow fading mean NIS per dof
    DRIFT_LEVEL = 4  # the drift level in [0, 1]
    DRIFT_STEPS = 5  # steps so far at a drift level > 0
    CUSUM = 6  # the bias test's CUSUM
    ALARMS = 7  # its alarms so far
    FBAR_X = 8  # the force estimate's slow mean [N, world], x (y and z follow)
    FBAR_Y = 9
    FBAR_Z = 10
    SINCE = 11  # motion-capture samples since the force change became significant


def adapt_initial() -> np.ndarray:
    """A fresh :attr:`EkfPack.adapt`: both fading means at 1 (a consistent filter's NIS per dof), the rest 0."""
    a = np.zeros(len(EkfAdapt))
    a[EkfAdapt.FAST_MEAN] = 1.0
    a[EkfAdapt.SLOW_MEAN] = 1.0
    return a


class ImuMocapModel(NamedTuple):
    """The IMU and motion capture's measurement model (:func:`quadmj.estimation.kalman.imu_mocap_update`).

    Built once per filter; the full-state suite carries a zero one (unused).
    """

    rows_imu: np.ndarray  # (6,) int64 rows of the gyro then the accelerometer in sensordata
    rows_mp: np.ndarray  # (3,) int64 rows of the motion-capture position
    mq0: int  # first row of the motion-capture quaternion
    H_att: np.ndarray  # (3, ne) Jacobian of the attitude residual (a rotation vector in the sensor's frame)
    R_imu: np.ndarray  # (6, 6) gyro [rad^2/s^2] and accelerometer [m^2/s^4] noise covariance
    R_mocap: np.ndarray  # (6, 6) motion capture position [m^2] and attitude [rad^2] noise covariance
    gate_imu: float  # chi2 gate of the IMU group (6 dof; inf: no gate)
    gate_mocap: float  # ... of the motion capture's


class LateWork(NamedTuple):
    """The delayed fusion's low-rank re-propagation: per-step history beside ``EkfPack.h*``, and scratch.

    History slot ``k % L`` for step ``k``, as the ``h*`` arrays: ``hnu`` (L, 6) the IMU update's innovation,
    ``h66`` (L, 2, 6, 6) its innovation covariance ``S`` and a pending correction's core ``C``, ``h6n`` (L, 2, 6, ne)
    its gain ``K'`` and the pending correction's factor ``U'``, ``hflag`` (L, 2) int64: 1 when the update was applied
    (the gate passed), 1 when a correction ``U C U'`` of the stored prior ``hP`` is pending (not yet added).
    Scratch (no allocation in the loop): ``Ps`` (ne, ne); ``f6n`` (3, 6, ne): the correction's factor ``U'``, then
    ``V'`` and ``T``; ``m66`` (6, 6, 6): its core ``C`` (``Delta P = U C U'``), then ``Z``, ``S1``, ``Lc``, ``W``,
    ``M``; ``vn`` (2, ne): the mean's changes ``dp``, ``dm``; ``v6`` (4, 6): ``r``, ``y``, ``hd``, ``g``. (Few
    arrays: each array of the filter's pack costs the compiled step time.)
    """

    hnu: np.ndarray
    h66: np.ndarray
    h6n: np.ndarray
    hflag: np.ndarray
    Ps: np.ndarray
    f6n: np.ndarray
    m66: np.ndarray
    vn: np.ndarray
    v6: np.ndarray


def late_work(nh: int, ne: int) -> LateWork:
    """A zeroed :class:`LateWork` for ``nh`` history slots and ``ne`` error states."""
    return LateWork(
        hnu=np.zeros((nh, 6)), h66=np.zeros((nh, 2, 6, 6)), h6n=np.zeros((nh, 2, 6, ne)),
        hflag=np.zeros((nh, 2), dtype=np.int64), Ps=np.zeros((ne, ne)), f6n=np.zeros((3, 6, ne)),
        m66=np.zeros((6, 6, 6)), vn=np.zeros((2, ne)), v6=np.zeros((4, 6)),
    )  # fmt: skip


class EkfPack(NamedTuple):
    """Everything the compiled EKF stages read and write (see :class:`quadmj.estimation.EKF`).

    Settings: ``ip`` holds the integers named by :class:`EkfI`, ``fp`` the reals named by :class:`EkfF`
    (built by name with :func:`quadmj.jitcache.table`, read as ``ip[EkfI.NSUB]``).

    The error state is the vehicle's tangent state (``nx``) followed by the parameter states ``dist``:
    ``n_wrench`` (0 or 6) external force at the CoM [N, world] and torque [N m, body], then ``n_imu_bias``
    (0 or 6) gyro [rad/s] and accelerometer [m/s^2] biases in their sensor frames; constants or random walks.
    ``P``, ``A``, ``Q``, ``H_sens`` (the sensor Jacobian, ``nsensordata x (nx + n_par)``), ``imu_mocap.H_att`` and
    ``H_full`` have that width; ``A_fd`` and ``H_fd`` are the vehicle part from ``mjd_transitionFD`` (its ``A``
    and ``C``).

    The ``h*`` arrays are the last ``L = ip[EkfI.LATENCY]`` steps of the delayed-fusion history, slot ``k % L``
    for step ``k`` (one unused slot when ``L`` is 0): ``hP`` (L, ne, ne) the prior covariance, ``hh``
    (L, nsensordata) the sensor outputs predicted at the prior, ``hH`` (L, nsensordata, ne) and ``hA`` (L, ne, ne)
    the Jacobians used, ``himu`` (L, 6) the IMU reading, ``hk`` (L,) 1 when there was one, ``hdx`` (L, ne) the
    update's correction (tangent), ``hf`` (L,) the gate-timeout factor applied to ``P`` after it (1: none).

    ``q_base``, ``q_adapt``, ``q_drift`` and ``adapt`` are the wrench's adjustable-level process noise
    (:func:`adapt_wrench_noise`): the parameter block of ``Q``'s diagonal is ``q_base + level q_adapt + drift
    q_drift``; ``hq`` (L, n_par) keeps each step's, so that a re-propagation predicts with the level of the step it
    re-runs.
    """

    mj: MjView  # the filter's own MjData (its prediction steps it)
    x: np.ndarray
    P: np.ndarray
    A: np.ndarray
    A_fd: np.ndarray
    H_sens: np.ndarray
    H_fd: np.ndarray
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
    stats: np.ndarray  # (len(EkfStat),) by EkfStat
    fd: FdModel  # the filter's linearizer: FD settings, rotor-drag model (its D drives the prediction too), scratch
    zero3: np.ndarray
    imu_mocap: ImuMocapModel
    last_mp: np.ndarray
    last_mq: np.ndarray
    R_full: np.ndarray
    H_full: np.ndarray
    nu_full: np.ndarray
    cnt: np.ndarray
    hP: np.ndarray
    hh: np.ndarray
    hH: np.ndarray
    hA: np.ndarray
    himu: np.ndarray
    hk: np.ndarray
    hf: np.ndarray
    hdx: np.ndarray
    hq: np.ndarray  # (L, n_par) the parameter block of Q's diagonal that step's prediction used (its level's)
    late: LateWork  # the low-rank re-propagation's history and scratch
    q_base: np.ndarray  # (n_par,) the parameter states' own per-step random-walk variances
    q_adapt: np.ndarray  # (n_par,) the wrench's per-step variances at the full adaptive level (biases: 0)
    q_drift: np.ndarray  # (n_par,) ... at the full drift level (the force's only)
    work: np.ndarray  # (ne,) a work vector of adapt.bias_test
    lin_x: np.ndarray  # (ns,) the prior the Jacobian was last taken at
    lin_f: np.ndarray  # (nu,) ... and its actuator forces (MuJoCo's actuator_force, the actuators' units)
    act_force: np.ndarray  # (nu,) view of the filter's actuator_force (current after each forward pass)
    f_scale: np.ndarray  # (nu,) 1 / each actuator's force range (what one unit of the re-use distance is)
    adapt: np.ndarray  # (len(EkfAdapt),) by EkfAdapt
    ip: np.ndarray  # (len(EkfI),) int64, by EkfI
    fp: np.ndarray  # (len(EkfF),) float64, by EkfF
