"""NumPy oracle of the flatness fixed point (:func:`quadmj.plant.compiled.flatness_rows`).

The same iteration in array code with MuJoCo's own bindings (``mujoco.mj_inverse`` row by row) and SciPy's
rotations: attitude from the force and heading, body rates by central differences of the rotations, their
``np.gradient`` smoothed by two edge-padded boxes, the origin's motion from the CoM offset, the rotor drag
``D [R' v; w]`` and the inverse dynamics. Written independently of the compiled helpers.
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation


def _attitude(F: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    z = F / np.linalg.norm(F, axis=1, keepdims=True)
    cdir = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
    y = np.cross(z, cdir)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=2)


def _rates(Rm: np.ndarray, h: float) -> np.ndarray:
    w = np.empty((len(Rm), 3))
    w[1:-1] = Rotation.from_matrix(np.einsum("nji,njk->nik", Rm[:-2], Rm[2:])).as_rotvec() / (2 * h)
    w[0] = Rotation.from_matrix(Rm[0].T @ Rm[1]).as_rotvec() / h
    w[-1] = Rotation.from_matrix(Rm[-2].T @ Rm[-1]).as_rotvec() / h
    return w


def _box_twice(x: np.ndarray, win: int) -> np.ndarray:
    h = win // 2
    for _ in range(2):
        pad = np.pad(x, ((h, h), (0, 0)), mode="edge")
        x = np.stack([np.convolve(pad[:, j], np.ones(win) / win, "valid") for j in range(x.shape[1])], axis=1)
    return x


def flatness_numpy(plant, p, v, acc, yaw, iterations: int, win: int, dt: float, guess: bool = True) -> dict:
    """Rows of the fixed point for the CoM path ``p, v, acc`` (N, 3) [m, m/s, m/s², world] and ``yaw`` (N,).

    ``guess``: start from the drag-free force less the rotor drag at its attitude and rates (else from the drag-free
    force). Returns ``p_o, quat, v_o, w, a_o, alpha, F, tau_o`` (the body origin's pose and twist and their rates,
    the rotors' world force [N] and body torque about the origin [N m]).
    """
    m = plant.model
    d = mujoco.MjData(m)
    qa, da = plant.qpos_adr, plant.dof_adr
    c, Dm = plant.com_offset, plant.drag_matrix
    F = plant.mass * (acc - plant.gravity)
    if guess:
        Rm = _attitude(F, yaw)
        w = _rates(Rm, dt)
        v_o = v - np.cross(np.einsum("nij,nj->ni", Rm, w), Rm @ c)
        wrench_b = np.concatenate([np.einsum("nji,nj->ni", Rm, v_o), w], axis=1) @ Dm.T
        F = F - np.einsum("nij,nj->ni", Rm, wrench_b[:, :3])
    for _ in range(iterations):
        Rm = _attitude(F, yaw)
        w = _rates(Rm, dt)
        alpha = np.gradient(w, dt, axis=0)
        if win > 1:
            alpha = _box_twice(alpha, win)
        quat = Rotation.from_matrix(Rm).as_quat(scalar_first=True)
        quat *= np.sign(quat[:, :1] + (quat[:, :1] == 0))  # any sign: compared up to it
        r_w = Rm @ c
        w_w = np.einsum("nij,nj->ni", Rm, w)
        al_w = np.einsum("nij,nj->ni", Rm, alpha)
        p_o = p - r_w
        v_o = v - np.cross(w_w, r_w)
        a_o = acc - np.cross(al_w, r_w) - np.cross(w_w, np.cross(w_w, r_w))
        wrench_b = np.concatenate([np.einsum("nji,nj->ni", Rm, v_o), w], axis=1) @ Dm.T
        f_drag = np.einsum("nij,nj->ni", Rm, wrench_b[:, :3])
        tau_drag = wrench_b[:, 3:] + np.cross(c, wrench_b[:, :3])
        qfrc = np.empty((len(p), m.nv))
        for k in range(len(p)):
            d.qpos[qa : qa + 3], d.qpos[qa + 3 : qa + 7] = p_o[k], quat[k]
            d.qvel[da : da + 3], d.qvel[da + 3 : da + 6] = v_o[k], w[k]
            d.qacc[da : da + 3], d.qacc[da + 3 : da + 6] = a_o[k], alpha[k]
            mujoco.mj_inverse(m, d)
            qfrc[k] = d.qfrc_inverse
        F = qfrc[:, da : da + 3] - f_drag
    tau_o = qfrc[:, da + 3 : da + 6] - tau_drag
    return {"p_o": p_o, "quat": quat, "v_o": v_o, "w": w, "a_o": a_o, "alpha": alpha, "F": F, "tau_o": tau_o}
