"""NumPy oracles of the EKF measurement update (production: :func:`quadmj.estimation.stages.ekf_update`).

:func:`update_reference` is the update of a current measurement; :class:`DelayedFusionReference` the update with
late motion capture fused at its own time (production: ``stages._update_late`` and ``stages._fuse_late``).
"""

from __future__ import annotations

import numpy as np

from quadmj.config import SensorSuite
from quadmj.estimation import EKF, UpdateStats, quat_log, stages
from quadmj.sensors import Measurement


def update_reference(ekf: EKF, meas: Measurement) -> UpdateStats:
    """:meth:`quadmj.estimation.EKF.update` in plain NumPy (slow; the oracle of the compiled stage).

    The whole configuration space of the stage: per-group chi-square gates, the stale-sample refusal (a
    motion-capture sample equal to the bit to the previous one), the gate timeout (a group rejected for
    ``timeout`` consecutive samples reopens by inflating P so that its NIS falls to its degrees of freedom),
    and the parameter states (disturbance, IMU biases) corrected with the vehicle's.
    """
    stages.ekf_linearize(ekf.pack)
    cnt, ip = ekf.pack.cnt, ekf.pack.ip
    P = ekf.P
    groups = []  # (name, H, nu, R, gate)
    stale = 0
    if ekf.suite == SensorSuite.IMU_MOCAP:
        if not meas.has_imu:
            return UpdateStats(np.nan, 0, 0)
        has_mocap = meas.has_mocap
        if has_mocap:
            last_p, last_q = ekf.pack.last_mp, ekf.pack.last_mq
            if np.array_equal(meas.mocap_pos, last_p) and np.array_equal(meas.mocap_quat, last_q):
                has_mocap, stale = False, 1
            else:
                last_p[:], last_q[:] = meas.mocap_pos, meas.mocap_quat
        if has_mocap:  # the test for a sensor error acts on the prior first
            bias_test_reference(ekf, P, ekf.pack.C, ekf.h_pred, meas.mocap_pos)
        # C: vehicle columns from mjd_transitionFD, parameter columns analytic
        groups = _imu_mocap_groups(ekf, ekf.pack.C, ekf.h_pred, meas.imu,
                                   (meas.mocap_pos, meas.mocap_quat) if has_mocap else None)  # fmt: skip
    elif meas.has_full:
        groups.append(("full", ekf.pack.H_full, ekf.plant.diff(meas.full, ekf.x), ekf.R_full, ekf.gate_full))
    else:
        return UpdateStats(np.nan, 0, 0)
    dx, nis, dof, group_nis, group_rej = _fuse_groups(P, groups)
    rejected = sum(group_rej.values())
    cnt[stages.CNT_STALE] += stale
    cnt[stages.CNT_REJECTED] += rejected + stale
    if dof:
        nx = ekf.plant.nx
        ekf.plant.add(ekf.x, dx[:nx], out=ekf.x)
        ekf.dist += dx[nx:]
    if ekf.suite == SensorSuite.IMU_MOCAP:
        adapt_reference(ekf, group_nis["imu"])
        # Gate timeouts: consecutive rejections per group; at the timeout, inflate P by the group's NIS / dof.
        for name, c, timeout in (("imu", stages.CNT_REJ_IMU, stages.EkfI.TIMEOUT_IMU),
                                 ("mocap", stages.CNT_REJ_MOCAP, stages.EkfI.TIMEOUT_MOCAP)):  # fmt: skip
            if name not in group_nis:
                continue
            cnt[c] = cnt[c] + 1 if group_rej[name] else 0
            if ip[timeout] > 0 and cnt[c] >= ip[timeout]:
                g = group_nis[name]
                if np.isfinite(g) and g > 6:
                    P *= g / 6
                cnt[stages.CNT_GATE_RESETS] += 1
                cnt[c] = 0
    return UpdateStats(nis, dof, rejected + stale)


def adapt_reference(ekf: EKF, nis_imu: float) -> None:
    """The wrench's adjustable-level process noise (production: ``adapt.adapt_wrench_noise``), from its docstring.

    The IMU's NIS per degree of freedom, capped, in a fading mean; the level ``clip(mean / threshold - 1, 0, 1)``
    sets the parameter diagonal of ``Q`` to ``q_base + level q_adapt + drift q_drift``, where the drift level
    integrates the slow mean's relative excess over its threshold, clipped to [0, 1].
    """
    if not np.isfinite(nis_imu):
        return
    pk, F = ekf.pack, stages.EkfF
    if ekf.n_dist and pk.adapt[6] == 0:  # the force's slow mean, held while the bias test's CUSUM is above 0
        r = pk.fp[F.FBAR_KEEP]
        pk.adapt[8:11] = r * pk.adapt[8:11] + (1 - r) * ekf.dist[:3]
    keep, thr, cap = pk.fp[F.ADAPT_KEEP], pk.fp[F.ADAPT_NIS], pk.fp[F.ADAPT_CAP]
    x = min(nis_imu, cap) / 6
    pk.adapt[0] = keep * pk.adapt[0] + (1 - keep) * x
    level = float(np.clip(pk.adapt[0] / thr - 1, 0, 1))
    pk.adapt[1] = level
    pk.adapt[2] += level > 0
    slow = pk.fp[F.DRIFT_KEEP]
    pk.adapt[3] = slow * pk.adapt[3] + (1 - slow) * x
    if pk.fp[F.DRIFT_ON] > 0 and level == 0:  # held while the fast level acts
        pk.adapt[4] = float(np.clip(pk.adapt[4] + pk.fp[F.DRIFT_RATE] * (pk.adapt[3] / pk.fp[F.DRIFT_NIS] - 1), 0, 1))
    pk.adapt[5] += pk.adapt[4] > 0
    nx = ekf.plant.nx
    idx = np.arange(nx, ekf.nx_filter)
    pk.Q[idx, idx] = pk.q_base + level * pk.q_adapt + pk.adapt[4] * pk.q_drift


def bias_test_reference(ekf: EKF, P: np.ndarray, C: np.ndarray, h: np.ndarray, mocap_pos: np.ndarray) -> None:
    """The test for a sensor error that appeared in flight (production: ``adapt.bias_test``), from its docstring.

    ``df`` = force estimate less its slow mean; counted while ``|df|^2 > 9`` times the force's mean variance;
    ``z = -(nu . df) / sqrt(df' (C_p P C_p' + R_p) df)``; CUSUM ``g = max(0, g + z - k)``; at ``g > h`` with the fast
    level at 0, ``P`` gains three independent rank-one terms — the jump ``[-df (force), R_SW' df / m (accelerometer
    bias)]``, the velocity ``-df T / m`` and the position ``-df T^2 / 2m`` (``T``: the samples since ``df`` became
    significant, times the motion capture's period) — and ``g`` and ``T`` restart.
    """
    pk, F, I = ekf.pack, stages.EkfF, stages.EkfI
    if not (ekf.n_dist and ekf.n_imu_bias):
        return
    a, nx = pk.adapt, ekf.plant.nx
    df = ekf.dist[:3] - a[8:11]
    if not df @ df > 9 * np.trace(P[nx : nx + 3, nx : nx + 3]) / 3:
        a[11] = 0.0
        return
    a[11] += 1
    Cp = C[ekf.rows_mp]
    S = Cp @ P @ Cp.T + ekf.R_mocap[:3, :3]
    z = -((mocap_pos - h[ekf.rows_mp]) @ df) / np.sqrt(df @ S @ df)
    a[6] = max(0.0, a[6] + z - pk.fp[F.BIAS_K])
    if a[6] <= pk.fp[F.BIAS_H] or a[1] > 0:
        return
    m, T = pk.fp[F.MASS], a[11] * pk.fp[F.MOCAP_DT]
    R_ws = pk.site_xmat.reshape(3, 3)
    b0 = nx + pk.ip[I.N_WRENCH] + 3
    jump = np.zeros(P.shape[0])
    jump[nx : nx + 3] = -df
    jump[b0 : b0 + 3] = R_ws.T @ df / m
    vel = np.zeros(P.shape[0])
    vel[6:9] = -df / m * T
    pos = np.zeros(P.shape[0])
    pos[0:3] = -0.5 * df / m * T * T
    P += np.outer(jump, jump) + np.outer(vel, vel) + np.outer(pos, pos)
    a[6] = 0.0
    a[7] += 1
    a[11] = 0.0


def _fuse_groups(P: np.ndarray, groups: list) -> tuple[np.ndarray, float, int, dict, dict]:
    """Gate each group ``(name, H, nu, R, gate)`` on its own NIS, fuse the accepted ones in one update (P in place).

    Returns the correction ``dx`` (zero when nothing was accepted), the fused NIS (NaN then) and its degrees of
    freedom, and each group's NIS against the prior and whether it was rejected.
    """
    accepted, group_nis, group_rej = [], {}, {}
    for name, H, nu, R, gate in groups:
        S = H @ P @ H.T + R
        nis = float(nu @ np.linalg.solve(S, nu))
        group_nis[name] = nis
        group_rej[name] = not np.isfinite(nis) or nis > gate
        if not group_rej[name]:
            accepted.append((H, nu, R))
    if not accepted:
        return np.zeros(P.shape[0]), np.nan, 0, group_nis, group_rej
    H = np.vstack([a[0] for a in accepted])
    nu = np.concatenate([a[1] for a in accepted])
    R = _blockdiag([a[2] for a in accepted])
    PHt = P @ H.T
    S = H @ PHt + R
    K = np.linalg.solve(S, PHt.T).T
    P_new = P - K @ S @ K.T
    P[:] = 0.5 * (P_new + P_new.T)  # in place: the compiled stages hold this array
    return K @ nu, float(nu @ np.linalg.solve(S, nu)), len(nu), group_nis, group_rej


def _imu_mocap_groups(ekf: EKF, C: np.ndarray, h_pred: np.ndarray, imu: np.ndarray, mocap: tuple | None) -> list:
    """The IMU group (and the motion capture's, ``mocap = (pos, quat)``) of the imu-mocap suite at a prior."""
    groups = [("imu", C[ekf.rows_imu], imu - h_pred[ekf.rows_imu], ekf.R_imu, ekf.gate_imu)]
    if mocap is not None:
        nu = np.empty(6)
        nu[:3] = mocap[0] - h_pred[ekf.rows_mp]
        nu[3:] = quat_log(_quat_conj_mul(h_pred[ekf.sl_mq], mocap[1]))
        groups.append(("mocap", np.vstack([C[ekf.rows_mp], ekf.H_att]), nu, ekf.R_mocap, ekf.gate_mocap))
    return groups


class DelayedFusionReference:
    """Late motion capture fused at its own time, in NumPy: the oracle of the compiled delayed-fusion update.

    Drives an :class:`EKF` built *without* delayed fusion (its compiled stages only linearize and predict) and
    keeps its own history of the last ``latency`` steps in Python. A sample delivered at step ``k`` was taken at
    ``s = k - latency``: the prior covariance of step ``s`` is restored and the sample fused with that step's IMU
    reading; the change of the posterior is carried to step ``k`` through the stored Jacobians (the covariance
    exactly, the mean to first order), each step's stored IMU reading re-fused; then step ``k``'s IMU reading.
    The IMU's gate-timeout inflations are replayed where they happened; the motion capture's gate counts at the
    sample's step. Call :meth:`update` and :meth:`predict` once per control step, in order.
    """

    def __init__(self, ekf: EKF, latency: int) -> None:
        assert ekf.latency == 0 and latency > 0
        self.ekf, self.lat, self.k = ekf, latency, 0
        self.hist: dict[int, dict] = {}

    def update(self, meas: Measurement) -> UpdateStats:
        """The step's update: a late sample (if any) at its own step, then this step's IMU reading."""
        e, k, lat = self.ekf, self.k, self.lat
        cnt, ip = e.pack.cnt, e.pack.ip
        stale = 0
        has_mocap = meas.has_mocap
        if has_mocap:
            last_p, last_q = e.pack.last_mp, e.pack.last_mq
            if np.array_equal(meas.mocap_pos, last_p) and np.array_equal(meas.mocap_quat, last_q):
                has_mocap, stale = False, 1
            else:
                last_p[:], last_q[:] = meas.mocap_pos, meas.mocap_quat
        share = (0.0, 0, 0)
        if has_mocap and k >= lat and self.hist[k - lat]["has_imu"]:
            share = self._fuse_late(meas.mocap_pos.copy(), meas.mocap_quat.copy())
        stages.ekf_linearize(e.pack)
        h = {"P": e.P.copy(), "h": e.h_pred.copy(), "C": e.pack.C.copy(), "A": e.A.copy(), "imu": meas.imu.copy(),
             "has_imu": meas.has_imu, "dx": np.zeros(e.nx_filter), "f": 1.0, "Q": e.pack.Q.copy()}  # fmt: skip
        self.hist[k] = h
        self.hist.pop(k - lat, None)
        self.k += 1
        cnt[stages.CNT_STALE] += stale
        if not meas.has_imu:
            cnt[stages.CNT_REJECTED] += share[2] + stale
            return UpdateStats(share[0] if share[1] else np.nan, share[1], share[2] + stale)
        groups = _imu_mocap_groups(e, e.pack.C, e.h_pred, meas.imu, None)
        dx, nis, dof, group_nis, group_rej = _fuse_groups(e.P, groups)
        nx = e.plant.nx
        e.plant.add(e.x, dx[:nx], out=e.x)
        e.dist += dx[nx:]
        h["dx"] = dx
        rejected = int(group_rej["imu"]) + share[2] + stale
        cnt[stages.CNT_REJECTED] += rejected
        adapt_reference(e, group_nis["imu"])
        h["Q"] = e.pack.Q.copy()  # what this step's prediction uses (a re-propagation predicts with it)
        c = stages.CNT_REJ_IMU
        cnt[c] = cnt[c] + 1 if group_rej["imu"] else 0
        if ip[stages.EkfI.TIMEOUT_IMU] > 0 and cnt[c] >= ip[stages.EkfI.TIMEOUT_IMU]:
            g = group_nis["imu"]
            if np.isfinite(g) and g > 6:
                h["f"] = g / 6
                e.P[:] *= h["f"]
            cnt[stages.CNT_GATE_RESETS] += 1
            cnt[c] = 0
        dof_all = dof + share[1]
        nis_all = (nis if dof else 0.0) + share[0] if dof_all else np.nan
        return UpdateStats(nis_all, dof_all, rejected)

    def predict(self, u: np.ndarray) -> None:
        """The filter's prediction (compiled: MuJoCo's mean and ``P <- A P A' + Q``)."""
        self.ekf.predict(u)

    def _fuse_late(self, pos: np.ndarray, quat: np.ndarray) -> tuple[float, int, int]:
        e, k, lat = self.ekf, self.k, self.lat
        cnt, ip = e.pack.cnt, e.pack.ip
        nx = e.plant.nx
        s = k - lat
        hs = self.hist[s]
        P = hs["P"].copy()
        bias_test_reference(e, P, hs["C"], hs["h"], pos)
        dx, nis, dof, group_nis, group_rej = _fuse_groups(P, _imu_mocap_groups(e, hs["C"], hs["h"], hs["imu"],
                                                                               (pos, quat)))  # fmt: skip
        dp = dx - hs["dx"]
        P *= hs["f"]
        share = (nis - (0.0 if group_rej["imu"] else group_nis["imu"]), 6, 0) if not group_rej["mocap"] else (0.0, 0, 1)
        c = stages.CNT_REJ_MOCAP
        cnt[c] = cnt[c] + 1 if group_rej["mocap"] else 0
        if ip[stages.EkfI.TIMEOUT_MOCAP] > 0 and cnt[c] >= ip[stages.EkfI.TIMEOUT_MOCAP]:
            g = group_nis["mocap"]
            if np.isfinite(g) and g > 6:
                P *= g / 6
            cnt[stages.CNT_GATE_RESETS] += 1
            cnt[c] = 0
        for i in range(s + 1, k + 1):
            A = self.hist[i - 1]["A"]
            P = A @ P @ A.T + self.hist[i - 1]["Q"]
            P = 0.5 * (P + P.T)
            dm = A @ dp
            if i == k:
                break
            hi = self.hist[i]
            hi["P"] = P.copy()
            hi["h"] = hi["h"] + hi["C"] @ dm
            dp = dm
            if hi["has_imu"]:
                dx, *_ = _fuse_groups(P, _imu_mocap_groups(e, hi["C"], hi["h"], hi["imu"], None))
                dp = dm + dx - hi["dx"]
                hi["dx"] = dx
            P *= hi["f"]
        e.plant.add(e.x, dm[:nx], out=e.x)
        e.dist += dm[nx:]
        e.P[:] = P
        e.plant.set_state(e.d, e.x)
        stages.ekf_prior_sensors(e.pack)  # the current prior's sensor outputs (MuJoCo's forward pass)
        return share


def _blockdiag(blocks: list[np.ndarray]) -> np.ndarray:
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    i = 0
    for b in blocks:
        k = b.shape[0]
        out[i : i + k, i : i + k] = b
        i += k
    return out


def _quat_conj_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``conj(a) * b`` for (w, x, y, z) quaternions: the rotation from a to b in a's frame."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw + ax * bx + ay * by + az * bz,
            aw * bx - ax * bw - ay * bz + az * by,
            aw * by + ax * bz - ay * bw - az * bx,
            aw * bz - ax * by + ay * bx - az * bw,
        ]
    )
