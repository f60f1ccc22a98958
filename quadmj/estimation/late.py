"""The delayed fusion's low-rank re-propagation: a late sample's correction carried forward as a factor.

A motion-capture sample taken at step ``s`` arrives ``L`` steps later (:mod:`quadmj.estimation.stages`). Fusing it
at ``s`` changes that step's posterior covariance by ``Delta_s = P_new - P_old``, which is of rank 6 (the sample's
six rows): fused after the IMU's update the filter made then (sequential and joint updates agree, the two groups'
noises being independent), ``Delta_s = -U S_m^-1 U'`` where ``U = P_old H_m'`` and ``S_m = H_m U + R_m`` is the
sample's innovation covariance after the IMU's update (:func:`sample_factor`).

The steps since then re-run the same predictions and IMU updates (the same stored Jacobians ``A``, ``H``, the same
readings), so only the difference has to be carried, and it keeps the form ``U C U'``:

* prediction ``P <- A P A' + Q``: ``U <- A U`` (``Q`` cancels);
* an IMU update applied in both chains (gain ``K2`` and innovation covariance ``S2`` of the stored chain):
  ``Phi(P1) - Phi(P2) = (I - K1 H)(P1 - P2)(I - K2 H)'`` for the Kalman update ``Phi`` (an identity of the
  Riccati map), which for ``P1 - P2 = U C U'`` is ``V C~ V'`` with ``V = (I - K2 H) U``, ``Z = H U``,
  ``S1 = S2 + Z C Z'`` (the new chain's innovation covariance) and ``C~ = C - C Z' S1^-1 Z C``;
* the mean's change ``dm`` (first order, as the full re-propagation carries it): ``dp = (I - K2 H) dm +
  V C Z' S1^-1 (nu - H dm)`` after the update, ``nu`` the stored chain's innovation.

Per re-propagated step this is ``O(n 36)`` instead of the ``O(n^3)`` of predicting and updating ``P`` itself; the
current prior's covariance is then ``P_k + U C U'``. The stored priors of the steps in between are left as they
were, each with its pending correction ``U_i C_i U_i'`` beside it (``LateWork.hU``, ``hC``), added only when that
prior is read again: by a later sample taken in between (two samples in flight at once) or a full
re-propagation through it. The factors are held transposed (``U'``, 6 x n): every product is then along
contiguous rows. When the new chain's IMU gate decides otherwise than the stored
one (an update added or dropped, so the difference is no longer of that form), the caller falls back to the full
re-propagation from that step. The result equals the full re-propagation's to round-off
(tests/unit/test_ekf.py, against the NumPy oracle's full re-propagation).
"""

from __future__ import annotations

import numpy as np

from quadmj.dense import chol_solve_rows, cholesky
from quadmj.estimation.kalman import quat_log_conj_mul
from quadmj.estimation.pack import ImuMocapModel, LateWork
from quadmj.jitcache import njit

# Sums may be reordered (vectorized) and multiply-adds fused; NaN and infinity keep their meaning (the gate's test).
_REASSOC = {"reassoc", "contract"}

__all__ = ["sample_factor", "propagate_factor", "factor_update", "add_factor", "keep_factor", "settle_slot"]


@njit
def _sym6(M: np.ndarray) -> None:
    for i in range(6):
        for j in range(i + 1, 6):
            v = 0.5 * (M[i, j] + M[j, i])
            M[i, j] = v
            M[j, i] = v


@njit
def _inverse6(S: np.ndarray, lw: LateWork, out: np.ndarray) -> bool:
    """``out = S^-1`` for a 6 x 6 symmetric positive-definite ``S`` (False when it is not)."""
    if not cholesky(S, lw.m66[3]):
        return False
    for i in range(6):
        for j in range(6):
            out[i, j] = 1.0 if i == j else 0.0
    chol_solve_rows(lw.m66[3], out)
    _sym6(out)
    return True


@njit(fastmath=_REASSOC)
def sample_factor(
    P: np.ndarray, H: np.ndarray, h: np.ndarray, mm: ImuMocapModel, lw: LateWork, j: int, hdx: np.ndarray,
    mocap_pos: np.ndarray, mocap_quat: np.ndarray, f: float,
) -> tuple[int, float, float]:  # fmt: skip
    """A late sample fused at its step ``s`` after that step's stored IMU update: its factor and the mean's change.

    ``P`` is step ``s``'s prior, ``H`` and ``h`` its sensor Jacobian and predicted outputs, ``mm`` the measurement
    model, ``j`` its history slot (the stored IMU update's gain ``K2'``, decision) and ``hdx`` its stored correction.
    The sample's gate is against the prior (``S_mm = H_m P H_m' + R_m``), as when it is fused on time. Accepted,
    the sample is fused sequentially after the stored IMU update (the joint update's result, the two groups'
    noises being independent): ``U = P_old H_m'`` with ``P_old = (I - K2 H_i) P``, ``S_m = H_m U + R_m``, the
    innovation ``r = nu_m - H_m dx_old``, the posterior's change ``dp = U S_m^-1 r`` (into ``dp``) and
    ``Delta = -f U S_m^-1 U'`` (into ``U'`` and ``C``; ``f`` the step's gate-timeout factor).

    Returns ``(status, nis_prior, nis_share)``: status 1 accepted, 0 rejected by its gate, -1 a block not positive
    definite (the caller fuses it in full); the sample's NIS against the prior and its share of the joint NIS (its
    NIS given the step's IMU reading).
    """
    ne = P.shape[0]
    Ut, Yt, Sm, C, Lc, r, y = lw.f6n[0], lw.f6n[2], lw.m66[2], lw.m66[0], lw.m66[3], lw.v6[0], lw.v6[1]
    Hm = lw.f6n[1]  # its rows: the position rows of H, then the attitude residual's Jacobian
    for i in range(3):
        Hm[i] = H[mm.rows_mp[i]]
        Hm[3 + i] = mm.H_att[i]
        r[i] = mocap_pos[i] - h[mm.rows_mp[i]]
    quat_log_conj_mul(h[mm.mq0 : mm.mq0 + 4], mocap_quat, lw.v6[3])
    for i in range(3):
        r[3 + i] = lw.v6[3, i]
    for lrow in range(6):  # Y = H_m P (P symmetric: rows of P H_m')
        yl, hl = Yt[lrow], Hm[lrow]
        for c in range(ne):
            yl[c] = 0.0
        for d in range(ne):
            a = hl[d]
            if a != 0.0:
                pd = P[d]
                for c in range(ne):
                    yl[c] += a * pd[c]
    for a in range(6):  # S_mm = H_m P H_m' + R_m
        for b in range(6):
            v = mm.R_mocap[a, b]
            ya = Yt[a]
            hb = Hm[b]
            for c in range(ne):
                v += hb[c] * ya[c]
            Sm[a, b] = v
    _sym6(Sm)
    if not cholesky(Sm, Lc):
        return 0, np.nan, np.nan  # the joint update's gate: a NIS that is not finite fails it
    nis_prior = _nis6(Lc, r, y)
    if not (np.isfinite(nis_prior) and nis_prior <= mm.gate_mocap):
        return 0, nis_prior, np.nan
    if lw.hflag[j, 0] != 0:  # U = P H_m' - K2 (H_i P H_m')
        K2t = lw.h6n[j, 0]
        for lrow in range(6):
            ul, yl = Ut[lrow], Yt[lrow]
            for c in range(ne):
                ul[c] = yl[c]
            for i in range(6):
                hi = H[mm.rows_imu[i]]
                v = 0.0
                for c in range(ne):
                    v += hi[c] * yl[c]
                ki = K2t[i]
                for c in range(ne):
                    ul[c] -= v * ki[c]
    else:
        for lrow in range(6):
            Ut[lrow] = Yt[lrow]
    for a in range(6):  # S_m = H_m U + R_m; r <- nu_m - H_m dx_old
        ha = Hm[a]
        v = 0.0
        for c in range(ne):
            v += ha[c] * hdx[c]
        r[a] -= v
        for b in range(6):
            v = mm.R_mocap[a, b]
            ub = Ut[b]
            for c in range(ne):
                v += ha[c] * ub[c]
            Sm[a, b] = v
    _sym6(Sm)
    if not cholesky(Sm, Lc):
        return -1, nis_prior, np.nan
    share = _nis6(Lc, r, y)  # leaves y = S_m^-1 r
    dp = lw.vn[0]
    for c in range(ne):
        dp[c] = 0.0
    for lrow in range(6):
        yl, ul = y[lrow], Ut[lrow]
        for c in range(ne):
            dp[c] += yl * ul[c]
    if not _inverse6(Sm, lw, C):
        return -1, nis_prior, np.nan
    for a in range(6):
        for b in range(6):
            C[a, b] *= -f
    return 1, nis_prior, share


@njit
def _nis6(Lc: np.ndarray, r: np.ndarray, y: np.ndarray) -> float:
    """``r' S^-1 r`` for ``S = Lc Lc'`` (6 x 6); leaves ``y = S^-1 r``."""
    for i in range(6):
        v = r[i]
        for a in range(i):
            v -= Lc[i, a] * y[a]
        y[i] = v / Lc[i, i]
    nis = 0.0
    for i in range(6):
        nis += y[i] * y[i]
    for i in range(5, -1, -1):
        v = y[i]
        for a in range(i + 1, 6):
            v -= Lc[a, i] * y[a]
        y[i] = v / Lc[i, i]
    return nis


@njit(fastmath=_REASSOC)
def propagate_factor(A: np.ndarray, nx: int, lw: LateWork, dp: np.ndarray, dm: np.ndarray) -> None:
    """Prediction through ``A = [[W, G], [0, I]]`` (vehicle ``nx`` rows): ``U <- A U`` and ``dm = A dp``."""
    ne = A.shape[0]
    Ut, T = lw.f6n[0], lw.f6n[2]
    for r in range(nx):
        ar = A[r]
        v = 0.0
        for c in range(ne):
            v += ar[c] * dp[c]
        dm[r] = v
        for j in range(6):
            uj = Ut[j]
            v = 0.0
            for c in range(ne):
                v += ar[c] * uj[c]
            T[j, r] = v
    for r in range(nx, ne):
        dm[r] = dp[r]
    for j in range(6):
        for r in range(nx):
            Ut[j, r] = T[j, r]


@njit(fastmath=_REASSOC)
def _add_ucu(P: np.ndarray, Ut: np.ndarray, C: np.ndarray, T: np.ndarray) -> None:
    """``P <- P + U C U'`` for ``Ut = U'`` (6, n), exactly symmetric (the upper triangle mirrored); ``T`` scratch."""
    ne = P.shape[0]
    for a in range(6):  # T = C U'
        ta = T[a]
        for c in range(ne):
            ta[c] = 0.0
        for l in range(6):
            cal = C[a, l]
            ul = Ut[l]
            for c in range(ne):
                ta[c] += cal * ul[c]
    for a in range(ne):  # P[a, :] += sum_l T[l, a] U[:, l]'
        pa = P[a]
        for l in range(6):
            t = T[l, a]
            ul = Ut[l]
            for b in range(ne):
                pa[b] += t * ul[b]
    for a in range(ne):
        for b in range(a + 1, ne):
            P[b, a] = P[a, b]


@njit
def add_factor(P: np.ndarray, lw: LateWork) -> None:
    """``P <- P + U C U'`` with the current factor (kept exactly symmetric)."""
    _add_ucu(P, lw.f6n[0], lw.m66[0], lw.f6n[2])


@njit
def settle_slot(hP: np.ndarray, lw: LateWork, j: int) -> None:
    """Add history slot ``j``'s pending correction to its stored prior ``hP[j]`` (nothing when none is pending)."""
    if lw.hflag[j, 1] != 0:
        _add_ucu(hP[j], lw.h6n[j, 1], lw.h66[j, 1], lw.f6n[2])
        lw.hflag[j, 1] = 0


@njit
def keep_factor(hP: np.ndarray, lw: LateWork, j: int) -> None:
    """History slot ``j``'s stored prior gets the current factor as its pending correction (any older one added)."""
    settle_slot(hP, lw, j)
    Ut, C, hU, hC = lw.f6n[0], lw.m66[0], lw.h6n[j, 1], lw.h66[j, 1]
    ne = Ut.shape[1]
    for a in range(6):
        for c in range(ne):
            hU[a, c] = Ut[a, c]
        for b in range(6):
            hC[a, b] = C[a, b]
    lw.hflag[j, 1] = 1


@njit(fastmath=_REASSOC)
def factor_update(
    H: np.ndarray, rows: np.ndarray, gate: float, lw: LateWork, j: int, dm: np.ndarray, dp: np.ndarray,
    hdx: np.ndarray,
) -> bool:  # fmt: skip
    """The IMU update of history slot ``j`` carried on the factor; False when the new chain's gate decides otherwise.

    ``H`` is the step's sensor Jacobian (``rows`` its IMU rows), ``gate`` the IMU's chi-square gate, ``dm`` the mean's
    change at the prior; writes the change after the update into ``dp``. The stored chain's ``S2``, ``nu``, ``K2'``
    and gate decision are read from slot ``j`` and replaced by the new chain's (a later late sample starts from
    them), ``hdx`` (that slot's stored correction) moved by the correction's change. On False nothing is written
    (the caller re-runs the step in full).
    """
    ne = lw.f6n[0].shape[1]
    Ut, Vt = lw.f6n[0], lw.f6n[1]
    C, Z, S1, W, M = lw.m66[0], lw.m66[1], lw.m66[2], lw.m66[4], lw.m66[5]
    r, y, Hd, g = lw.v6[0], lw.v6[1], lw.v6[2], lw.v6[3]
    S2, nu2, K2t = lw.h66[j, 0], lw.hnu[j], lw.h6n[j, 0]
    for i in range(6):  # H dm, the innovation's change, Z = H U
        hr = H[rows[i]]
        v = 0.0
        for c in range(ne):
            v += hr[c] * dm[c]
        r[i] = nu2[i] - v
        Hd[i] = v
        for l in range(6):
            ul = Ut[l]
            v = 0.0
            for c in range(ne):
                v += hr[c] * ul[c]
            Z[i, l] = v
    for i in range(6):  # M = Z C
        for l in range(6):
            v = 0.0
            for a in range(6):
                v += Z[i, a] * C[a, l]
            M[i, l] = v
    for i in range(6):  # S1 = S2 + Z C Z'
        for l in range(6):
            v = S2[i, l]
            for a in range(6):
                v += M[i, a] * Z[l, a]
            S1[i, l] = v
    _sym6(S1)
    Lc = lw.m66[3]
    if not cholesky(S1, Lc):
        return False
    nis = _nis6(Lc, r, y)  # y = S1^-1 r
    ok_new = np.isfinite(nis) and nis <= gate
    if ok_new != (lw.hflag[j, 0] != 0):
        return False
    if ok_new:
        for i in range(6):  # W = S1^-1 Z C
            for l in range(6):
                W[i, l] = M[i, l]
        chol_solve_rows(Lc, W)
        for l in range(6):  # g = C Z' S1^-1 r = M' y
            v = 0.0
            for i in range(6):
                v += M[i, l] * y[i]
            g[l] = v
        for c in range(ne):  # dp = dm - K2 H dm (the V g term below)
            v = dm[c]
            for i in range(6):
                v -= K2t[i, c] * Hd[i]
            dp[c] = v
        for l in range(6):  # V = (I - K2 H) U = U - K2 Z; dp += V g
            vl, ul = Vt[l], Ut[l]
            for c in range(ne):
                vl[c] = ul[c]
            for i in range(6):
                z = Z[i, l]
                ki = K2t[i]
                for c in range(ne):
                    vl[c] -= z * ki[c]
            gl = g[l]
            for c in range(ne):
                dp[c] += gl * vl[c]
        for i in range(6):  # K1' = K2' + W V'
            ki = K2t[i]
            for l in range(6):
                w = W[i, l]
                vl = Vt[l]
                for c in range(ne):
                    ki[c] += w * vl[c]
        for a in range(6):  # C <- C - (Z C)' S1^-1 Z C
            for b in range(6):
                v = 0.0
                for i in range(6):
                    v += M[i, a] * W[i, b]
                C[a, b] -= v
        _sym6(C)
        for c in range(ne):
            hdx[c] += dp[c] - dm[c]
        for l in range(6):
            Ut[l] = Vt[l]
    else:  # rejected in both chains: no update, the factor and the mean's change go on as they are
        for c in range(ne):
            dp[c] = dm[c]
    for i in range(6):
        nu2[i] = r[i]
        for l in range(6):
            S2[i, l] = S1[i, l]
    return True
