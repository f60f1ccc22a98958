"""Linearize the MuJoCo plant by finite differences, in the tangent space of :mod:`quadmj.plant`.

Two linearizations, at any state and input (not only hover):

- :func:`continuous` — ``A_c = df/dx``, ``B_c = df/du`` of the tangent-state derivative
  ``f = [qvel, qacc, act_dot]`` by central differences of :func:`mujoco.mj_forward`, the rotor drag
  re-applied at every perturbed state. This replaces the seed's Simulink "Linear Analysis" step
  (its Sec. II.B.1), which it could do only about hover.
- :class:`Linearizer` — discrete ``x_{k+1} = A x_k + B u_k`` (seed eq. 1) and sensor Jacobians ``C``
  from :func:`mujoco.mjd_transitionFD`, plus the analytic rotor-drag term that ``mjd_transitionFD``
  cannot see (it holds ``xfrc_applied`` fixed). Preallocated; this is the per-step hot path.

:func:`controllability_report` refuses airframes that cannot be stabilized and names the lost
directions in words.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from quadmj.errors import UncontrollableError
from quadmj.jitcache import njit
from quadmj.plant import Plant, _skew, mixer_deficiency, mjc
from quadmj.plant.compiled import MjView, apply_drag, drag_force_jacobian, mj_view, set_state
from quadmj.plant.mjc import timers_off

__all__ = [
    "continuous", "Linearizer", "FdModel", "fd_linearize", "interpolate_knots", "controllability_report",
    "check_controllable",
]  # fmt: skip


class FdModel(NamedTuple):
    """What :func:`fd_linearize` needs besides the data: its settings, the rotor-drag model and scratch.

    Built once per :class:`Linearizer` (the estimator's pack holds its linearizer's).
    """

    eps: float  # finite-difference step in tangent coordinates
    centered: bool  # central differences
    with_drag: bool  # add the analytic rotor-drag Jacobian that mjd_transitionFD cannot see
    has_drag: bool  # the model has rotor drag (its wrench goes into xfrc_applied before a linearization)
    qa: int  # the free joint's qpos address
    va: int  # ... and dof address
    h: float  # physics timestep [s]
    D: np.ndarray  # (6, 6) the rotor-drag map (Plant.drag_matrix)
    Ccom: np.ndarray  # (3, 3) [c]x of the centre of mass in the body frame
    Gt: np.ndarray  # (nx, 6) scratch: the drag's generalized-force Jacobian, transposed
    X: np.ndarray  # (nx, 6) scratch: M^-1 of it


def _tangent_derivative(plant: Plant, d: mujoco.MjData) -> np.ndarray:
    """``[qvel, qacc, act_dot]`` (nx,) after ``mj_forward``."""
    return np.concatenate([d.qvel, d.qacc, d.act_dot])


def continuous(
    plant: Plant, state: np.ndarray, ctrl: np.ndarray, eps: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time Jacobians of the tangent dynamics by central differences of ``mj_forward``.

    Parameters
    ----------
    plant : Plant
        The vehicle.
    state : numpy.ndarray
        (ns,) full state ``[qpos, qvel, act]`` about which to linearize.
    ctrl : numpy.ndarray
        (nu,) rotor thrust commands [N].
    eps : float
        Perturbation size in tangent coordinates.

    Returns
    -------
    A : numpy.ndarray
        (nx, nx) ``d(dx_dot)/d(dx)``.
    B : numpy.ndarray
        (nx, nu) ``d(dx_dot)/du``.

    Notes
    -----
    The attitude error is body-frame, ``R = R_0 exp([dtheta]x)``, so its kinematics are
    ``dtheta_dot = domega - omega_0 x dtheta``; the ``-[omega_0]x`` block is added analytically because
    differencing ``qvel`` alone cannot show it.
    """
    m = plant.model
    d = mujoco.MjData(m)
    nx, nu = plant.nx, plant.nu

    def f(s: np.ndarray, u: np.ndarray) -> np.ndarray:
        plant.set_state(d, s)
        d.ctrl[:] = u
        d.xfrc_applied[:] = 0.0
        plant.apply_drag(d)
        mujoco.mj_forward(m, d)
        return _tangent_derivative(plant, d)

    A = np.zeros((nx, nx))
    B = np.zeros((nx, nu))
    e = np.zeros(nx)
    for i in range(nx):
        e[:] = 0.0
        e[i] = eps
        fp = f(plant.add(state, e), ctrl)
        e[i] = -eps
        fm = f(plant.add(state, e), ctrl)
        A[:, i] = (fp - fm) / (2 * eps)
    for j in range(nu):
        du = np.zeros(nu)
        du[j] = eps
        B[:, j] = (f(state, ctrl + du) - f(state, ctrl - du)) / (2 * eps)
    omega = state[m.nq + 3 : m.nq + 6]
    A[3:6, 3:6] -= _skew(omega)
    return A, B


class Linearizer:
    """Discrete-time FD linearization through :func:`mujoco.mjd_transitionFD`, preallocated.

    Parameters
    ----------
    plant : Plant
        The vehicle.
    eps : float
        Finite-difference step in tangent coordinates (MuJoCo's recommendation is ~1e-6).
    centered : bool
        Central differences (twice the cost, more accurate).
    with_drag : bool
        Add the analytic rotor-drag Jacobian that ``mjd_transitionFD`` misses.

    Notes
    -----
    The integrator must be one ``mjd_transitionFD`` accepts (Euler or implicitfast; not RK4).
    The scratch data is owned here, so calling :meth:`at` never touches a caller's MjData.
    """

    def __init__(self, plant: Plant, eps: float = 1e-6, centered: bool = False, with_drag: bool = True):
        self.plant = plant
        m = plant.model
        if m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
            from quadmj.errors import ModelError

            raise ModelError(f"{plant.source}: mjd_transitionFD does not support the RK4 integrator")
        self.eps = eps
        self.centered = centered
        self.with_drag = with_drag and plant.has_drag
        nx, nu, ns = plant.nx, plant.nu, m.nsensordata
        self.A = np.zeros((nx, nx))
        self.B = np.zeros((nx, nu))
        self.C = np.zeros((ns, nx))
        self.D = np.zeros((ns, nu))
        self.fd = FdModel(
            eps=eps, centered=centered, with_drag=self.with_drag, has_drag=plant.has_drag, qa=plant.qpos_adr,
            va=plant.dof_adr, h=m.opt.timestep, D=plant.drag_matrix, Ccom=_skew(plant.com_offset),
            Gt=np.zeros((nx, 6)), X=np.zeros((nx, 6)),
        )  # fmt: skip
        self.data = mujoco.MjData(m)
        self._view = mj_view(m, self.data, plant.body_id)

    def at_data(self, d: mujoco.MjData, with_B: bool = True, with_C: bool = False) -> None:
        """Linearize at the state and ctrl held in ``d`` (whose xfrc must hold the nominal drag).

        Fills ``self.A`` and, on request, ``self.B`` and ``self.C``. ``d``'s state is left unchanged.
        Runs :func:`fd_linearize` (``mjd_transitionFD`` plus the compiled rotor-drag term),
        the same call the estimator makes.
        """
        p = self.plant
        fd_linearize(mj_view(p.model, d, p.body_id), self.fd, self.A, self.B, self.C, with_B, with_C)

    def along(
        self, states: np.ndarray, ctrls: np.ndarray, nsub: int = 1, progress=None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Discrete ``(A_k, B_k)`` of one control step (``nsub`` physics steps) at every row of ``states``.

        Each point as :meth:`at` does it, compiled (:func:`linearize_points`);
        ``progress(k, N)`` is called every 2000 points.
        """
        p = self.plant
        states = np.ascontiguousarray(states, dtype=float)
        ctrls = np.ascontiguousarray(ctrls, dtype=float)
        N, nx, nu = len(states), p.nx, p.nu
        A = np.empty((N, nx, nx))
        B = np.empty((N, nx, nu))
        with timers_off():
            for k0 in range(0, N, 2000):
                if progress is not None:
                    progress(k0, N)
                linearize_points(
                    self._view, self.fd, states, ctrls, k0, min(N, k0 + 2000), nsub, self.A, self.B, self.C, A, B
                )
        return A, B

    def at(
        self, state: np.ndarray, ctrl: np.ndarray, with_B: bool = True, with_C: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Linearize at a full state and ctrl; returns views ``(A, B)`` (copy them to keep)."""
        d = self.data
        self.plant.set_state(d, state)
        d.ctrl[:] = ctrl
        mujoco.mj_forward(self.plant.model, d)
        self.plant.apply_drag(d)
        self.at_data(d, with_B=with_B, with_C=with_C)
        return self.A, self.B


# ---------------------------------------------------------------------- controllability
_STATE_WORDS = (
    "x position", "y position", "z position", "roll", "pitch", "yaw",
    "x velocity", "y velocity", "z velocity", "roll rate", "pitch rate", "yaw rate",
)  # fmt: skip


def controllability_report(plant: Plant) -> dict:
    """Stabilizability of the hover linearization, with the lost directions in words.

    Uses the PBH test ``rank [lambda I - A, B] = nx`` for every eigenvalue with ``Re(lambda) >= 0`` of
    the continuous hover linearization, and the mixer's rank to phrase the cause.

    Returns
    -------
    dict
        ``controllable`` (bool), ``message`` (str), ``uncontrollable_modes`` (list of str).
    """
    words = mixer_deficiency(plant.mixer)
    A, B = continuous(plant, plant.hover_state(), plant.hover_ctrl)
    nx = plant.nx
    lost = []
    for lam in np.linalg.eigvals(A):
        if lam.real < -1e-9:
            continue
        pbh = np.hstack([lam * np.eye(nx) - A, B.astype(complex)])
        sv = np.linalg.svd(pbh, compute_uv=False)
        if sv[-1] < 1e-8 * max(sv[0], 1.0):
            # Left null vector of [lam I - A, B] names the mode the inputs cannot reach.
            U, _, _ = np.linalg.svd(pbh)
            w = np.abs(U[:, -1])
            k = int(np.argmax(w[:12]))
            lost.append(_STATE_WORDS[k])
    lost = sorted(set(lost))
    ok = not lost and words is None
    if ok:
        msg = "stabilizable at hover: every mode is reachable from the rotors"
    elif words is not None:
        msg = words
    else:
        msg = f"not stabilizable at hover: {', '.join(lost)} cannot be controlled"
    return {"controllable": ok, "message": msg, "uncontrollable_modes": lost}


def check_controllable(plant: Plant) -> None:
    """Raise :class:`UncontrollableError` with the report's words if the airframe cannot be stabilized."""
    rep = controllability_report(plant)
    if not rep["controllable"]:
        raise UncontrollableError(f"{plant.source}: {rep['message']}")


# -- compiled: finite differences of MuJoCo with the rotor-drag term ---------------------------------
@njit
def fd_linearize(
    mj: MjView, fd: FdModel, A: np.ndarray, B: np.ndarray, C: np.ndarray, with_B: bool, with_C: bool
) -> None:
    """``mjd_transitionFD`` at the data's state and ctrl into ``A`` (and ``B``, ``C``), plus the rotor-drag term.

    ``mjd_transitionFD`` holds ``xfrc_applied`` fixed, so the drag's dependence on the state is added
    analytically (:func:`quadmj.plant.compiled.drag_force_jacobian`, solved with MuJoCo's mass matrix).
    Semi-implicit Euler: ``v+ = v + h a``, ``q+ = q (+) h v+``, so the drag acceleration enters the
    velocity rows with ``h`` and the position rows with ``h^2``. ``tests/oracles/drag.py`` holds its NumPy form.
    """
    mptr, dptr, qpos, qvel, qa, va, h = mj.mptr, mj.dptr, mj.qpos, mj.qvel, fd.qa, fd.va, fd.h
    Gt, X = fd.Gt, fd.X
    bp = B.ctypes.data if with_B else 0
    cp = C.ctypes.data if with_C else 0
    mjc.mjd_transitionFD(mptr, dptr, fd.eps, np.uint8(1 if fd.centered else 0), A.ctypes.data, bp, cp, 0)
    if not fd.with_drag:
        return
    drag_force_jacobian(qpos[qa + 3 : qa + 7], qvel[va : va + 3], qvel[va + 3 : va + 6], fd.D, fd.Ccom, Gt)
    nx = Gt.shape[0]
    nv = Gt.shape[1]
    mjc.mj_solveM(mptr, dptr, X.ctypes.data, Gt.ctypes.data, nx)
    hh = h * h
    for i in range(nv):
        for j in range(nx):
            A[nv + i, j] += h * X[j, i]
            A[i, j] += hh * X[j, i]


@njit(nogil=True)  # releases the GIL: viewer threads run meanwhile
def linearize_points(
    mj: MjView, fd: FdModel, states: np.ndarray, us: np.ndarray, k0: int, k1: int, nsub: int, A1: np.ndarray,
    B1: np.ndarray, C1: np.ndarray, A: np.ndarray, B: np.ndarray,
) -> None:
    """Discrete ``(A_k, B_k)`` of one control step at reference points ``k0 .. k1-1`` (the gain schedule's).

    At each point: the state and feed-forward into the data, a forward pass, the rotor drag of that state
    into ``xfrc_applied``, then :func:`fd_linearize`. With ``nsub`` physics steps per control step the input
    is held: ``A = A1^nsub``, ``B = sum_i A1^i B1``.
    """
    zero3 = np.zeros(3)
    nx = A1.shape[0]
    for k in range(k0, k1):
        set_state(mj.qpos, mj.qvel, mj.act, states[k])
        mj.ctrl[:] = us[k]
        mjc.mj_forward(mj.mptr, mj.dptr)
        apply_drag(mj.qpos, mj.qvel, fd.qa, fd.va, zero3, fd.D, fd.has_drag, mj.xfrc)
        fd_linearize(mj, fd, A1, B1, C1, True, False)
        if nsub == 1:
            A[k] = A1
            B[k] = B1
        else:
            Ai = np.eye(nx)
            acc = np.zeros_like(B1)
            for _ in range(nsub):
                acc += Ai @ B1
                Ai = Ai @ A1
            A[k] = Ai
            B[k] = acc


@njit(nogil=True)  # releases the GIL: the gain window's worker thread
def interpolate_knots(knots: np.ndarray, KA: np.ndarray, KB: np.ndarray, A: np.ndarray, B: np.ndarray) -> None:
    """``(A_k, B_k)`` at every row ``0 .. len(A)-1`` from linearizations at the rows ``knots``: the cubic between.

    ``knots`` are sorted, the first 0, the last ``len(A) - 1``; each row between gets the cubic through its four
    nearest knots (Lagrange; the three or two there are on a short grid).

    A knot's row is its linearization exactly, and so is a row whose nearest knots hold one and the same
    linearization (a hover's re-used one): the cubic through equal values is that value, copied rather than summed
    (the rows then repeat exactly, which the recursion's fixed point needs, :func:`~quadmj.control.riccati.
    riccati_augmented`). The cubic's error is of the fourth order in the knots' spacing where ``(A, B)`` is smooth
    along the reference (the gain window states the gains' measured difference).
    """
    nk = len(knots)
    npts = min(4, nk)
    j = 0
    w = np.zeros(4)
    same = np.zeros(nk, dtype=np.bool_)  # same[i]: knot i's linearization equals knot i-1's, entry for entry
    for i in range(1, nk):
        same[i] = np.array_equal(KA[i], KA[i - 1]) and np.array_equal(KB[i], KB[i - 1])
    # Flat rows: each output entry is the same sum, 0 + w0 K0 + w1 K1 + ..., in the order of the knots, over whole
    # rows at once (the loop over the entries runs innermost and vectorizes).
    KAf, KBf = KA.reshape(nk, -1), KB.reshape(nk, -1)
    Af, Bf = A.reshape(len(A), -1), B.reshape(len(B), -1)
    for k in range(len(A)):
        while j < nk - 2 and knots[j + 1] <= k:
            j += 1
        if k == knots[j] or k == knots[nk - 1]:
            i = j if k == knots[j] else nk - 1
            A[k] = KA[i]
            B[k] = KB[i]
            continue
        j0 = min(max(j - (npts // 2 - 1), 0), nk - npts)
        flat = True
        for a in range(1, npts):
            flat = flat and same[j0 + a]
        if flat:
            A[k] = KA[j0]
            B[k] = KB[j0]
            continue
        for a in range(npts):
            wa = 1.0
            for b in range(npts):
                if b != a:
                    wa *= (k - knots[j0 + b]) / (knots[j0 + a] - knots[j0 + b])
            w[a] = wa
        _weighted_rows(KAf, j0, npts, w, Af[k])
        _weighted_rows(KBf, j0, npts, w, Bf[k])


@njit(inline="always")
def _weighted_rows(K: np.ndarray, j0: int, npts: int, w: np.ndarray, out: np.ndarray) -> None:
    """``out = 0 + w[0] K[j0] + ... + w[npts-1] K[j0+npts-1]``, added in that order (rows of a flat (nk, c) array)."""
    if npts == 4:
        w0, w1, w2, w3 = w[0], w[1], w[2], w[3]
        K0, K1, K2, K3 = K[j0], K[j0 + 1], K[j0 + 2], K[j0 + 3]
        for c in range(out.shape[0]):
            out[c] = (((0.0 + w0 * K0[c]) + w1 * K1[c]) + w2 * K2[c]) + w3 * K3[c]
        return
    for c in range(out.shape[0]):
        v = 0.0
        for a in range(npts):
            v += w[a] * K[j0 + a, c]
        out[c] = v
