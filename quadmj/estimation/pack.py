"""The settings and arrays the EKF's compiled stages share (:mod:`.stages`, :mod:`.adapt`): one pack per filter.

:class:`EkfPack` carries the filter's arrays and settings; :class:`quadmj.estimation.EKF` builds it once. ``ip`` holds
the integers named by :class:`EkfI`, ``fp`` the reals named by :class:`EkfF`; ``cnt`` the counters ``CNT_*``.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np

__all__ = ["EkfI", "EkfF", "EkfPack", "CNT_K", "CNT_REJ_IMU", "CNT_REJ_MOCAP", "CNT_GATE_RESETS", "CNT_STALE",
           "CNT_REJECTED"]  # fmt: skip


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
    work: np.ndarray  # (ne,) a work vector of adapt.bias_test
    # (12,) [the IMU's fast fading mean NIS per dof, the fast level in [0, 1], steps at a fast level > 0,
    #        the slow mean, the drift level in [0, 1], steps at a drift level > 0,
    #        the bias test's CUSUM, its alarms so far, the force estimate's slow mean (3) [N, world],
    #        the motion-capture samples since the force change became significant]
    adapt: np.ndarray
    ip: np.ndarray  # (len(EkfI),) int64, by EkfI
    fp: np.ndarray  # (len(EkfF),) float64, by EkfF
