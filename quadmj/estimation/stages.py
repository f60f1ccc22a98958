"""The estimator's compiled stages on MuJoCo's C API: what the flight loop runs for the EKF every step.

* :func:`~quadmj.estimation.jacobians.ekf_linearize` — the FD Jacobians at the estimate, when due
  (:mod:`quadmj.estimation.jacobians`; re-exported here);
* :func:`ekf_update` — the measurement update: IMU and motion capture (gated per group, stale samples refused,
  gate timeout), or the paper's full-state measurement; a late motion-capture sample is fused at the step it was
  taken (below);
* :func:`ekf_predict` — the nonlinear prediction by ``mj_step`` of the filter's own MjData and the covariance.

Late motion capture (``sensors.mocap_latency`` = ``L`` control steps, ``ekf.delayed_fusion``): a sample taken at
step ``s`` arrives at ``k = s + L``. The filter keeps, for each of the last ``L`` steps, its prior's covariance and
predicted sensor outputs, the Jacobians it used (sensor ``H_sens``, transition ``A``), the IMU reading, the update's
correction and any gate-timeout inflation of ``P``. On arrival it goes back to step ``s``'s prior, fuses the
sample there together with that step's IMU reading (as an on-time filter would have), and re-runs the ``L``
covariance predictions (the stored ``A``) and IMU updates (the stored ``H_sens``) up to step ``k``, carrying the mean's
change along to first order and rewriting the stored steps, so that the next late sample starts from them; then
step ``k``'s own update follows (:func:`_fuse_late`). The Jacobians are not refreshed at the corrected states (a
correction of millimetres). The stored steps form a ring indexed by ``k % L``: the slot of step ``s`` is the one
step ``k`` refills.

:class:`~quadmj.estimation.pack.EkfPack` carries the filter's arrays and settings (re-exported here, with the
adaptive parts of :mod:`.adapt`); :class:`quadmj.estimation.EKF` builds it once. The stats of an update are read
by :class:`~quadmj.estimation.pack.EkfStat` names.
"""

from __future__ import annotations

import numpy as np

from quadmj.estimation.adapt import adapt_wrench_noise, bias_test
from quadmj.estimation.jacobians import disturbance_jacobians, ekf_linearize, jacobian_distance
from quadmj.estimation.kalman import cov_predict_aug, imu_mocap_update, kalman_update
from quadmj.estimation.late import add_factor, factor_update, keep_factor, propagate_factor, sample_factor, settle_slot
from quadmj.estimation.pack import (
    CNT_GATE_RESETS,
    CNT_K,
    CNT_LATE_FULL,
    CNT_LIN_K,
    CNT_POS_DEP,
    CNT_REFRESHES,
    CNT_REJ_IMU,
    CNT_REJ_MOCAP,
    CNT_REJECTED,
    CNT_STALE,
    N_CNT,
    EkfAdapt,
    EkfF,
    EkfI,
    EkfPack,
    EkfStat,
    ImuMocapModel,
    adapt_initial,
)
from quadmj.jitcache import njit
from quadmj.plant import mjc
from quadmj.plant.compiled import apply_drag, get_state, quat_to_mat, set_state, state_add, state_diff
from quadmj.sensors import SuiteCode

__all__ = [
    "EkfI",
    "EkfF",
    "EkfStat",
    "EkfAdapt",
    "ImuMocapModel",
    "adapt_initial",
    "CNT_K",
    "EkfPack",
    "disturbance_jacobians",
    "ekf_linearize",
    "jacobian_distance",
    "CNT_REFRESHES",
    "CNT_LIN_K",
    "CNT_POS_DEP",
    "N_CNT",
    "ekf_update",
    "ekf_prior_sensors",
    "ekf_predict",
    "CNT_REJ_IMU",
    "CNT_REJ_MOCAP",
    "CNT_GATE_RESETS",
    "CNT_STALE",
    "CNT_REJECTED",
    "adapt_wrench_noise",
    "bias_test",
]


@njit
def _report(out: np.ndarray, nis: float, dof: float, rejected: float) -> None:
    """``out`` (3,) of :func:`ekf_update`: the step's NIS, its degrees of freedom and the rejected groups."""
    out[EkfStat.NIS] = nis
    out[EkfStat.DOF] = dof
    out[EkfStat.REJECTED] = rejected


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
    gated update with ``H = I``, its gate timeout the same.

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
            _report(out, np.nan, 0.0, 0.0)
            return
        stale = 0
        if has_mocap and _is_stale(e, mocap_pos, mocap_quat):
            has_mocap = False
            stale = 1
        st = e.stats
        if has_mocap:
            bias_test(e, e.P, e.H_sens, e.h_pred, mocap_pos)
        lw = e.late  # (its arrays are not written: keep is False)
        imu_mocap_update(e.P, e.H_sens, e.h_pred, e.imu_mocap, imu, has_mocap, mocap_pos, mocap_quat, e.dx, st, False,
                         lw.h66[0, 0], lw.hnu[0], lw.h6n[0, 0])  # fmt: skip
        cnt[CNT_STALE] += stale
        rejected = int(st[EkfStat.REJECTED]) + stale
        cnt[CNT_REJECTED] += rejected
        if st[EkfStat.DOF] > 0:
            _add_estimate(e, nq, nv)
        adapt_wrench_noise(e, st[EkfStat.NIS_IMU])
        cnt[CNT_REJ_IMU] = cnt[CNT_REJ_IMU] + 1 if st[EkfStat.IMU_REJECTED] != 0 else 0
        if has_mocap:
            cnt[CNT_REJ_MOCAP] = cnt[CNT_REJ_MOCAP] + 1 if st[EkfStat.MOCAP_REJECTED] != 0 else 0
        if ip[EkfI.TIMEOUT_IMU] > 0 and cnt[CNT_REJ_IMU] >= ip[EkfI.TIMEOUT_IMU]:
            _reopen(e, st[EkfStat.NIS_IMU], 6)
            cnt[CNT_REJ_IMU] = 0
        if ip[EkfI.TIMEOUT_MOCAP] > 0 and cnt[CNT_REJ_MOCAP] >= ip[EkfI.TIMEOUT_MOCAP]:
            _reopen(e, st[EkfStat.NIS_MOCAP], 6)
            cnt[CNT_REJ_MOCAP] = 0
        _report(out, st[EkfStat.NIS], st[EkfStat.DOF], rejected)
        return
    if not has_full:
        _report(out, np.nan, 0.0, 0.0)
        return
    nu = e.nu_full
    state_diff(e.mj.mptr, full, e.x, nq, nv, nu)
    gate = e.fp[EkfF.GATE_FULL]
    nis = kalman_update(e.P, e.H_full, nu, e.R_full, gate, e.dx)
    if not np.isfinite(nis) or nis > gate:
        cnt[CNT_REJECTED] += 1
        # the one group's gate timeout (ekf.gate_timeout in steps: ip[TIMEOUT_MOCAP], counted in CNT_REJ_MOCAP):
        # without it a filter the truth left behind (a rotor lost) rejected every sample from then on
        cnt[CNT_REJ_MOCAP] += 1
        if ip[EkfI.TIMEOUT_MOCAP] > 0 and cnt[CNT_REJ_MOCAP] >= ip[EkfI.TIMEOUT_MOCAP]:
            _reopen(e, nis, nu.shape[0])
            cnt[CNT_REJ_MOCAP] = 0
        _report(out, np.nan, 0.0, 1.0)
        return
    cnt[CNT_REJ_MOCAP] = 0
    _add_estimate(e, nq, nv)
    _report(out, nis, float(nu.shape[0]), 0.0)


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
    e.late.hflag[j, 1] = 0  # the slot's previous step and its pending correction are gone
    e.hh[j] = e.h_pred
    e.hH[j] = e.H_sens
    e.hA[j] = e.A
    e.himu[j] = imu
    e.hk[j] = 1 if has_imu else 0
    e.hf[j] = 1.0
    e.hdx[j] = 0.0
    _store_q(e, j)
    cnt[CNT_STALE] += stale
    if not has_imu:
        cnt[CNT_REJECTED] += rej_m + stale
        _report(out, (nis_m if dof_m > 0 else np.nan), float(dof_m), float(rej_m + stale))
        return
    st = e.stats
    lw = e.late  # the update's S, innovation and gain, for the low-rank re-propagation (quadmj.estimation.late)
    imu_mocap_update(e.P, e.H_sens, e.h_pred, e.imu_mocap, imu, False, mocap_pos, mocap_quat, e.dx, st, True,
                     lw.h66[j, 0], lw.hnu[j], lw.h6n[j, 0])  # fmt: skip
    lw.hflag[j, 0] = 1 if st[EkfStat.IMU_REJECTED] == 0 else 0
    if st[EkfStat.DOF] > 0:
        _add_estimate(e, ip[EkfI.NQ], ip[EkfI.NV])
    e.hdx[j] = e.dx
    adapt_wrench_noise(e, st[EkfStat.NIS_IMU])
    _store_q(e, j)
    rejected = int(st[EkfStat.REJECTED]) + rej_m + stale
    cnt[CNT_REJECTED] += rejected
    cnt[CNT_REJ_IMU] = cnt[CNT_REJ_IMU] + 1 if st[EkfStat.IMU_REJECTED] != 0 else 0
    if ip[EkfI.TIMEOUT_IMU] > 0 and cnt[CNT_REJ_IMU] >= ip[EkfI.TIMEOUT_IMU]:
        e.hf[j] = _reopen(e, st[EkfStat.NIS_IMU], 6)
        cnt[CNT_REJ_IMU] = 0
    dof = int(st[EkfStat.DOF]) + dof_m
    nis = np.nan
    if dof > 0:
        nis = (st[EkfStat.NIS] if st[EkfStat.DOF] > 0 else 0.0) + nis_m
    _report(out, nis, float(dof), float(rejected))


@njit
def _fuse_late(e: EkfPack, mocap_pos: np.ndarray, mocap_quat: np.ndarray) -> tuple[float, int, int]:
    """Fuse a motion-capture sample taken ``L`` steps ago at its step ``s = k - L``, and re-propagate to step ``k``.

    Restores the covariance of step ``s``'s prior and fuses the sample with that step's IMU reading at that prior
    (gated per group as on time; the motion capture's gate timeout counts here). The change of step ``s``'s
    posterior is then carried forward with the stored Jacobians to the current prior: the covariance exactly
    (as if ``P <- A P A' + Q`` and the stored IMU readings were re-run with the stored ``C``), the mean to first
    order (``dm = A dp`` for the next prior, predicted sensor outputs ``+ C dm``, ``dp = dm + dx_new - dx_old``
    from the IMU update), rewriting each step's stored prior and correction. The covariance's change is of rank 6
    and is carried as a factor (:mod:`quadmj.estimation.late`, ``O(n^2)`` a step); the full re-propagation
    (:func:`_repropagate`, ``O(n^3)`` a step) takes over where that form does not hold: a bias-test alarm or the
    motion capture's gate timeout at ``s`` (``P`` changed otherwise than by the sample), or an IMU gate that
    decides otherwise on the corrected chain. Finally the current prior moves by ``dm`` and its sensor outputs
    are recomputed by a forward pass (the next linearization is at it). Returns ``(nis, dof, rejected)`` of the
    motion capture's share. The sample's test for a sensor error (:func:`bias_test`) acts on the restored prior.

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
    lw = e.late
    settle_slot(e.hP, lw, j)
    Ps = lw.Ps
    Ps[:] = e.hP[j]
    st = e.stats
    alarms = e.adapt[EkfAdapt.ALARMS]
    bias_test(e, Ps, e.hH[j], e.hh[j], mocap_pos)
    dp, dm = lw.vn[0], lw.vn[1]
    dm[:] = 0.0
    status, nis_prior, share = -1, np.nan, np.nan
    if e.adapt[EkfAdapt.ALARMS] == alarms:  # (an alarm changed P otherwise than the sample does: in full)
        status, nis_prior, share = sample_factor(Ps, e.hH[j], e.hh[j], e.imu_mocap, lw, j, e.hdx[j], mocap_pos,
                                                 mocap_quat, e.hf[j])  # fmt: skip
    fast = status >= 0
    if not fast:  # the joint update on the restored prior, as on time
        imu_mocap_update(Ps, e.hH[j], e.hh[j], e.imu_mocap, e.himu[j], True, mocap_pos, mocap_quat, e.dx, st, False,
                         lw.h66[j, 0], lw.hnu[j], lw.h6n[j, 0])  # fmt: skip
        status = 0 if st[EkfStat.MOCAP_REJECTED] != 0 else 1
        nis_prior = st[EkfStat.NIS_MOCAP]
        # the joint NIS less the IMU's: the sample's share
        share = st[EkfStat.NIS] - (st[EkfStat.NIS_IMU] if st[EkfStat.IMU_REJECTED] == 0 else 0.0)
        for r in range(ne):
            dp[r] = e.dx[r] - e.hdx[j, r]
    nis_m, dof_m, rej_m = (share, 6, 0) if status == 1 else (0.0, 0, 1)
    cnt[CNT_REJ_MOCAP] = cnt[CNT_REJ_MOCAP] + 1 if rej_m != 0 else 0
    reopen = ip[EkfI.TIMEOUT_MOCAP] > 0 and cnt[CNT_REJ_MOCAP] >= ip[EkfI.TIMEOUT_MOCAP]
    if fast and reopen:  # the step's posterior is inflated: its change is not of low rank
        fast = False
        imu_mocap_update(Ps, e.hH[j], e.hh[j], e.imu_mocap, e.himu[j], True, mocap_pos, mocap_quat, e.dx, st, False,
                         lw.h66[j, 0], lw.hnu[j], lw.h6n[j, 0])  # fmt: skip
        for r in range(ne):
            dp[r] = e.dx[r] - e.hdx[j, r]
    if fast and rej_m == 1:  # the sample rejected: the step's update is the one the filter made then
        return nis_m, dof_m, rej_m
    if not fast:
        cnt[CNT_LATE_FULL] += 1
        e.P[:] = Ps
        if e.hf[j] != 1.0:
            _scale_P(e, e.hf[j])
        if reopen:
            _reopen(e, nis_prior, 6)
            cnt[CNT_REJ_MOCAP] = 0
        _repropagate(e, s, k, mocap_pos, mocap_quat)
    else:
        rows, gate = e.imu_mocap.rows_imu, e.imu_mocap.gate_imu
        full = False
        i = s + 1
        while True:  # the steps since, each from its stored prior, on the factor
            propagate_factor(e.hA[(i - 1) % lat], nx, lw, dp, dm)
            if i == k:
                break
            jj = i % lat
            keep_factor(e.hP, lw, jj)  # the stored prior's correction, added when it is read again
            H = e.hH[jj]
            h = e.hh[jj]
            for r in range(H.shape[0]):
                v = 0.0
                for c in range(ne):
                    v += H[r, c] * dm[c]
                h[r] += v
            if e.hk[jj] != 0:
                if not factor_update(H, rows, gate, lw, jj, dm, dp, e.hdx[jj]):
                    # the gate decides otherwise on the corrected chain: the rest in full, from this step's prior
                    cnt[CNT_LATE_FULL] += 1
                    settle_slot(e.hP, lw, jj)
                    e.P[:] = e.hP[jj]
                    _repropagate_update(e, jj, mocap_pos, mocap_quat)
                    _repropagate(e, i, k, mocap_pos, mocap_quat)
                    full = True
                    break
            else:
                dp[:] = dm
            if e.hf[jj] != 1.0:
                for a in range(6):
                    for b in range(6):
                        lw.m66[0, a, b] *= e.hf[jj]
            i += 1
        if not full:
            add_factor(e.P, lw)
    # the current prior, corrected; MuJoCo at it (the linearization and this step's IMU update follow)
    state_add(e.mj.mptr, e.x, dm, nq, nv)
    for r in range(nx, ne):
        e.dist[r - nx] += dm[r]
    set_state(e.mj.qpos, e.mj.qvel, e.mj.act, e.x)
    ekf_prior_sensors(e)
    return nis_m, dof_m, rej_m


@njit
def _repropagate_update(e: EkfPack, j: int, mocap_pos: np.ndarray, mocap_quat: np.ndarray) -> None:
    """The stored IMU reading of history slot ``j`` fused at ``e.P`` (that step's corrected prior), in full.

    ``dm`` (``e.late``) is the mean's change at the prior; ``dp`` receives it after the update. The slot's
    correction and kept update are rewritten, the gate-timeout factor re-applied.
    """
    lw = e.late
    dp, dm = lw.vn[0], lw.vn[1]
    if e.hk[j] != 0:
        st = e.stats
        imu_mocap_update(e.P, e.hH[j], e.hh[j], e.imu_mocap, e.himu[j], False, mocap_pos, mocap_quat, e.dx, st, True,
                         lw.h66[j, 0], lw.hnu[j], lw.h6n[j, 0])  # fmt: skip
        lw.hflag[j, 0] = 1 if st[EkfStat.IMU_REJECTED] == 0 else 0
        for r in range(e.P.shape[0]):
            dp[r] = dm[r] + e.dx[r] - e.hdx[j, r]
        e.hdx[j] = e.dx
    else:
        dp[:] = dm
    if e.hf[j] != 1.0:
        _scale_P(e, e.hf[j])


@njit
def _repropagate(e: EkfPack, i: int, k: int, mocap_pos: np.ndarray, mocap_quat: np.ndarray) -> None:
    """The full re-propagation from step ``i``'s corrected posterior (``e.P``, mean change ``dp``) to step ``k``.

    Each step from its stored prior: ``P <- A P A' + Q`` with the stored Jacobian and that step's process noise,
    the mean's change ``dm = A dp``, the stored prior and sensor outputs rewritten, the stored IMU reading fused
    (:func:`_repropagate_update`). Leaves ``e.P`` the current prior and ``dm`` its mean change (``e.late.vn``).
    """
    lat = e.ip[EkfI.LATENCY]
    nx = e.A_fd.shape[0]
    ne = e.P.shape[0]
    lw = e.late
    dp, dm = lw.vn[0], lw.vn[1]
    P = e.P
    while True:
        i += 1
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
            return
        j = i % lat
        e.hP[j] = P
        lw.hflag[j, 1] = 0
        H = e.hH[j]
        h = e.hh[j]
        for r in range(H.shape[0]):
            v = 0.0
            for c in range(ne):
                v += H[r, c] * dm[c]
            h[r] += v
        _repropagate_update(e, j, mocap_pos, mocap_quat)


@njit
def _add_estimate(e: EkfPack, nq: int, nv: int) -> None:
    """Apply the correction ``dx``: the vehicle state on its manifold, the disturbance by addition."""
    state_add(e.mj.mptr, e.x, e.dx, nq, nv)
    nx = e.A_fd.shape[0]
    for i in range(e.dist.shape[0]):
        e.dist[i] += e.dx[nx + i]


@njit
def ekf_prior_sensors(e: EkfPack) -> None:
    """Forward pass at the prior and its predicted sensor outputs ``h_pred`` (before any FD call).

    With IMU bias states the predicted gyro and accelerometer readings include the estimated biases.
    """
    mjc.mj_forward(e.mj.mptr, e.mj.dptr)
    e.h_pred[:] = e.mj.sensordata
    if e.ip[EkfI.N_IMU_BIAS] > 0:
        nd = e.ip[EkfI.N_WRENCH]
        for i in range(6):
            e.h_pred[e.imu_mocap.rows_imu[i]] += e.dist[nd + i]


@njit
def ekf_predict(e: EkfPack, u: np.ndarray) -> None:
    """Seed eqs. 17-18: the estimate through ``mj_step``, the covariance through the last Jacobian.

    The mean is stepped from the estimate with the command ``u`` [N] and the model's rotor drag;
    ``P <- A P A' + Q``; then the prior's sensor outputs are computed.
    """
    ip = e.ip
    set_state(e.mj.qpos, e.mj.qvel, e.mj.act, e.x)
    e.mj.ctrl[:] = u
    nd = ip[EkfI.N_WRENCH]
    for _ in range(ip[EkfI.NSUB]):
        apply_drag(e.mj.qpos, e.mj.qvel, ip[EkfI.QPOS_ADR], ip[EkfI.DOF_ADR], e.zero3, e.fd.D, e.fd.has_drag, e.mj.xfrc)
        if nd > 0:
            # the estimated disturbance: world force at the CoM, body torque turned to the world frame
            q = e.mj.qpos[ip[EkfI.QPOS_ADR] + 3 : ip[EkfI.QPOS_ADR] + 7]
            R = np.empty((3, 3))
            quat_to_mat(q, R)
            # xfrc_applied acts at the body's own centre of mass; the wrench is the vehicle's, at the subtree's
            # (where its Jacobian puts it): the force's moment about the body's CoM is added (r x f, world), which
            # matters when mass sits on child bodies
            rx = e.subtree_com[0] - e.body_xipos[0]
            ry = e.subtree_com[1] - e.body_xipos[1]
            rz = e.subtree_com[2] - e.body_xipos[2]
            f = e.dist
            for i in range(3):
                e.mj.xfrc[i] += f[i]
                e.mj.xfrc[3 + i] += R[i, 0] * f[3] + R[i, 1] * f[4] + R[i, 2] * f[5]
            e.mj.xfrc[3] += ry * f[2] - rz * f[1]
            e.mj.xfrc[4] += rz * f[0] - rx * f[2]
            e.mj.xfrc[5] += rx * f[1] - ry * f[0]
        mjc.mj_step(e.mj.mptr, e.mj.dptr)
    get_state(e.mj.qpos, e.mj.qvel, e.mj.act, e.x)
    cov_predict_aug(e.P, e.A, e.Q, e.A_fd.shape[0])
    ekf_prior_sensors(e)
