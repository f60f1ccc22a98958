"""The filter's adaptive parts, compiled: process noise that follows the innovations, and the test for a sensor error.

* :func:`adapt_wrench_noise` — the wrench's adjustable-level process noise (a fast level for a force the model
  lacks, a slow drift level for one that keeps changing a little), from the IMU's NIS;
* :func:`bias_test` — a sequential test on the motion capture for a bias that appeared in flight and was taken for
  a force, and the re-initialization that hands it to the bias states.

Both act on the :class:`~quadmj.estimation.pack.EkfPack`; :mod:`.stages` calls them from the update.
"""

from __future__ import annotations

import numpy as np

from quadmj.estimation.pack import EkfF, EkfI, EkfPack
from quadmj.jitcache import njit

__all__ = ["adapt_wrench_noise", "bias_test"]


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
