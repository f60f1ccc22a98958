"""The relaxed hover's control law, compiled: one step of :class:`quadmj.control.relaxed.RelaxedController`.

The reduced deviation of :func:`quadmj.control.relaxed.reduced_state` (its module docstring: the spin frame's
position and velocity, the reduced attitude, the body rates and the rotor states, about an equilibrium and the
axis point) and the LQR's command ``u* + L x`` clipped to the ranges, in one call. Written out with scalars:
numpy's small-array calls were most of a rehearsal's time (15 per relaxed plan, 2000 steps each).

Frames and units: world ``z`` up, body frame of :mod:`quadmj.plant`; metres, seconds, radians.
"""

from __future__ import annotations

import numpy as np

from quadmj.jitcache import njit
from quadmj.plant.compiled import quat_to_mat

__all__ = ["relaxed_control"]


@njit(nogil=True)
def relaxed_control(
    est: np.ndarray, qa: int, nq: int, nvq: int, act_ids: np.ndarray, hv: np.ndarray, psi0: float,
    offset: np.ndarray, EbT: np.ndarray, spin: float, axis: np.ndarray, ctrl_eq: np.ndarray, alive: np.ndarray,
    L: np.ndarray, center: np.ndarray, cvel: np.ndarray, lo: np.ndarray, hi: np.ndarray, R: np.ndarray,
    x: np.ndarray, u: np.ndarray,
) -> None:  # fmt: skip
    """The command ``u`` (nu,) about one equilibrium from the full-state estimate ``est`` (ns,); ``x`` its chart.

    ``hv`` (3,) the body vector whose azimuth is the heading, ``psi0`` the equilibrium's heading [rad], ``offset``
    (3,) the origin's offset from the axis [m], ``EbT`` (2, 3) the reduced attitude's basis (transposed), ``spin``
    [rad/s] about ``axis`` (3,, body), ``ctrl_eq`` (nu,) the equilibrium's controls, ``alive`` the actuators the
    gain ``L`` (n_alive, 11 + na) drives, ``center`` (3,) the axis point [m, world] moving at ``cvel`` (3,)
    [m/s, world], ``lo`` / ``hi`` the control ranges; ``R`` (3, 3) scratch. Writes ``x`` (11 + na,) and ``u``.
    """
    quat_to_mat(est[qa + 3 : qa + 7], R)
    h0 = R[0, 0] * hv[0] + R[0, 1] * hv[1] + R[0, 2] * hv[2]
    h1 = R[1, 0] * hv[0] + R[1, 1] * hv[1] + R[1, 2] * hv[2]
    a = -(np.arctan2(h1, h0) - psi0)  # the spin frame turns with the vehicle's heading: Rz(a) takes world to it
    c, s = np.cos(a), np.sin(a)
    d0, d1, d2 = est[qa] - center[0], est[qa + 1] - center[1], est[qa + 2] - center[2]
    x[0] = c * d0 - s * d1 - offset[0]
    x[1] = s * d0 + c * d1 - offset[1]
    x[2] = d2 - offset[2]
    for i in range(2):  # the world vertical seen in the body (R's third row) along the basis
        x[3 + i] = EbT[i, 0] * R[2, 0] + EbT[i, 1] * R[2, 1] + EbT[i, 2] * R[2, 2]
    v0, v1, v2 = est[nq] - cvel[0], est[nq + 1] - cvel[1], est[nq + 2] - cvel[2]
    x[5] = c * v0 - s * v1 + spin * offset[1]  # less the orbit's velocity spin e_z x offset
    x[6] = s * v0 + c * v1 - spin * offset[0]
    x[7] = v2
    for i in range(3):
        x[8 + i] = est[nq + 3 + i] - spin * axis[i]
    for i in range(act_ids.size):
        x[11 + i] = est[nvq + i] - ctrl_eq[act_ids[i]]
    for j in range(u.size):
        u[j] = ctrl_eq[j]
    for r in range(alive.size):
        acc = 0.0
        for k in range(x.size):
            acc += L[r, k] * x[k]
        u[alive[r]] += acc
    for j in range(u.size):
        u[j] = min(max(u[j], lo[j]), hi[j])
