"""Reference trajectories: time -> full reference state and feed-forward rotor commands.

A :class:`Reference` is sampled exactly on the controller's grid. Its feed-forward comes from
differential flatness (position and yaw are flat outputs of a multirotor), closed with MuJoCo's own
inverse dynamics so that every force the model knows about — rotor drag, the fluid model, an offset
centre of mass — is compensated, not only the seed's drag-free equations:

1. flat outputs ``p, v, a`` and heading ``psi`` on the grid (helix, point-to-point, hover, a convex plan);
2. the thrust direction ``z_B`` is the required force ``m a - m g - F_aero``; with the heading it fixes
   the attitude ``R = [x_B, y_B, z_B]`` (x_B in the vertical plane of the heading);
3. body rates and angular accelerations by central differences of ``R`` along the grid (second order);
4. ``mj_inverse`` at ``(q, v, a)`` gives the generalized force the rotors must supply; steps 2-4 are
   iterated because aerodynamic forces depend on the attitude (from a first guess with the rotor drag);
5. rotor thrusts from the wrench by the airframe's mixer (least squares for more than four rotors), and
   the rotor commands by inverting the exact discrete motor lag.

A reference the airframe cannot fly is refused before flight, naming the limit and the time.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from quadmj.config import ReferenceConfig, ReferenceKind, YawPolicy
from quadmj.errors import ConfigError, InfeasibleReference
from quadmj.plant import Plant, _skew
from quadmj.plant.compiled import flatness_rows
from quadmj.plant.mjc import timers_off
from quadmj.reference_contact import _ContactScreen, _FixedSolids, _inverse_model, _refuse_contact, inverse_by_stages

__all__ = [
    "Reference", "ReferenceSource", "FlatOutputs", "build_reference", "flat_outputs", "helix", "point_to_point",
    "hover", "ramped",
]  # fmt: skip

# Shortest box of the angular-acceleration smoothing [s] (the motor time constant when it is longer).
_SMOOTH_MIN_S = 0.02

# A flat-output source maps times (N,) to position, velocity, acceleration (N, 3) [m, m/s, m/s^2, world].
FlatFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class FlatOutputs:
    """A flat-output trajectory and its description.

    Attributes
    ----------
    fn : callable
        ``fn(t) -> (p, v, a)``, each (len(t), 3), world frame.
    kind : str
        Family name (hover, point, helix, plan, minsnap).
    params : dict
        Parameters, for meta.json.
    yaw_policy : YawPolicy
        How the heading is chosen.
    yaw : float
        Fixed heading [rad].
    """

    fn: FlatFn
    kind: str
    params: dict = field(default_factory=dict)
    yaw_policy: YawPolicy = YawPolicy.FIXED
    yaw: float = 0.0


def hover(position: np.ndarray) -> FlatFn:
    """Hold ``position`` [m, world]."""
    p0 = np.asarray(position, float)

    def fn(t: np.ndarray):
        n = len(t)
        return np.tile(p0, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))

    return fn


def point_to_point(start: np.ndarray, goal: np.ndarray, move_time: float) -> FlatFn:
    """Rest-to-rest minimum-jerk move (quintic in time) from ``start`` to ``goal`` in ``move_time`` seconds."""
    p0, p1 = np.asarray(start, float), np.asarray(goal, float)
    if not move_time > 0:
        raise ConfigError(f"reference.move_time must be > 0 s, got {move_time}")

    def fn(t: np.ndarray):
        s = np.clip(t / move_time, 0.0, 1.0)[:, None]
        inside = ((t >= 0) & (t <= move_time))[:, None]
        pos = p0 + (p1 - p0) * (10 * s**3 - 15 * s**4 + 6 * s**5)
        vel = (p1 - p0) * (30 * s**2 - 60 * s**3 + 30 * s**4) / move_time * inside
        acc = (p1 - p0) * (60 * s - 180 * s**2 + 120 * s**3) / move_time**2 * inside
        return pos, vel, acc

    return fn


def helix(
    center: tuple[float, float], radius: float, period: float, climb_rate: float, height: float,
    climb_period: float = 0.0,
) -> FlatFn:  # fmt: skip
    """Helix about a vertical axis, starting on the path at ``(cx + r, cy, height)`` and turning counter-clockwise.

    With ``climb_period`` ``P > 0`` the climb repeats: ``z = height + (c P / 2 pi) sin(2 pi t / P)``, which starts
    climbing at ``c`` like the steady helix and stays within ``height +- c P / 2 pi`` for any flight length.

    Parameters
    ----------
    center : (float, float)
        Axis position (x, y) [m].
    radius : float
        [m].
    period : float
        Time of one turn [s].
    climb_rate : float
        Vertical speed [m/s].
    height : float
        Start height [m].
    climb_period : float
        Period of the vertical oscillation [s] (0: a steady climb).
    """
    cx, cy = center
    w = 2 * np.pi / period
    wz = 2 * np.pi / climb_period if climb_period > 0 else 0.0

    def fn(t: np.ndarray):
        c, s = np.cos(w * t), np.sin(w * t)
        if wz > 0:
            amp = climb_rate / wz
            z, vz, az = height + amp * np.sin(wz * t), climb_rate * np.cos(wz * t), -climb_rate * wz * np.sin(wz * t)
        else:
            z, vz, az = height + climb_rate * t, np.full_like(t, climb_rate), np.zeros_like(t)
        pos = np.stack([cx + radius * c, cy + radius * s, z], axis=1)
        vel = np.stack([-radius * w * s, radius * w * c, vz], axis=1)
        acc = np.stack([-radius * w * w * c, -radius * w * w * s, az], axis=1)
        return pos, vel, acc

    return fn


def ramped(fn: FlatFn, ramp_time: float) -> FlatFn:
    """``fn`` started from rest: flown along the same path on the warped clock ``phi(t)``.

    ``phi' = s(t / T)`` with the smoothstep ``s(x) = 10 x^3 - 15 x^4 + 6 x^5`` (0 before the start, 1 after
    ``T = ramp_time``), so ``phi = T (2.5 x^4 - 3 x^5 + x^6)`` on the ramp and ``phi = t - T / 2`` after it: the
    vehicle starts at rest at ``fn``'s first point (velocity and acceleration zero) and is on ``fn``'s path at
    full speed, half a ramp behind its clock, from ``T`` on. ``v = fn_v(phi) phi'`` and
    ``a = fn_a(phi) phi'^2 + fn_v(phi) phi''``.
    """
    T = float(ramp_time)

    def warped(t: np.ndarray):
        x = np.clip(np.asarray(t, dtype=float) / T, 0.0, 1.0)
        after = t > T
        phi = np.where(after, t - 0.5 * T, T * (2.5 * x**4 - 3 * x**5 + x**6))
        d1 = np.where(after, 1.0, 10 * x**3 - 15 * x**4 + 6 * x**5)
        d2 = np.where(after | (t < 0), 0.0, (30 * x**2 - 60 * x**3 + 30 * x**4) / T)
        p, v, a = fn(phi)
        return p, v * d1[:, None], a * (d1**2)[:, None] + v * d2[:, None]

    return warped


def flat_outputs(cfg: ReferenceConfig, plan: object | None = None) -> FlatOutputs:
    """The flat-output source described by a ``[reference]`` config (``plan`` for kind plan/minsnap)."""
    kind = cfg.kind
    if kind == ReferenceKind.HOVER:
        fn = hover(np.array(cfg.position))
        params = {"position": list(cfg.position)}
    elif kind == ReferenceKind.POINT:
        fn = point_to_point(np.array(cfg.position), np.array(cfg.goal), cfg.move_time)
        params = {"start": list(cfg.position), "goal": list(cfg.goal), "move_time": cfg.move_time}
    elif kind == ReferenceKind.HELIX:
        fn = helix(cfg.center, cfg.radius, cfg.period, cfg.climb_rate, cfg.height, cfg.climb_period)
        if cfg.ramp_time > 0:
            fn = ramped(fn, cfg.ramp_time)
        params = {
            "center": list(cfg.center),
            "radius": cfg.radius,
            "period": cfg.period,
            "climb_rate": cfg.climb_rate,
            "height": cfg.height,
            "climb_period": cfg.climb_period,
            "ramp_time": cfg.ramp_time,
        }
    elif kind in (ReferenceKind.PLAN, ReferenceKind.MINSNAP):
        if plan is None or not hasattr(plan, "sample"):
            raise ConfigError(f"reference kind {kind.value!r} needs a plan with sample(t)")

        def fn(t: np.ndarray, _plan=plan):
            out = _plan.sample(t)
            return out[0], out[1], out[2]

        params = {"plan": getattr(plan, "objective", kind.value), "tf": float(getattr(plan, "tf", 0.0))}
    else:  # pragma: no cover - enum exhausted
        raise ConfigError(f"unknown reference kind {kind}")
    return FlatOutputs(fn=fn, kind=kind.value, params=params, yaw_policy=cfg.yaw_policy, yaw=cfg.yaw)


@dataclass(frozen=True)
class Reference:
    """A reference sampled on the control grid.

    Attributes
    ----------
    t : numpy.ndarray
        (N,) times [s], ``t[k] = k dt``.
    dt : float
        Control step [s].
    state : numpy.ndarray
        (N, ns) full reference state ``[qpos, qvel, act]`` (act = rotor thrust states [N]).
    u : numpy.ndarray
        (N, nu) feed-forward rotor commands [N].
    acc : numpy.ndarray
        (N, 3) reference acceleration [m/s^2, world].
    tilt : numpy.ndarray
        (N,) angle between body z and world z [rad].
    kind : str
        Source family.
    params : dict
        Source parameters.
    residual : float
        Largest wrench the rotors could not produce in the least-squares mix [N or N m] (0 when flat).
    """

    t: np.ndarray
    dt: float
    state: np.ndarray
    u: np.ndarray
    acc: np.ndarray
    tilt: np.ndarray
    kind: str
    params: dict
    residual: float

    @property
    def n(self) -> int:
        """Number of control steps."""
        return len(self.t)

    def positions(self, plant: Plant) -> np.ndarray:
        """(N, 3) reference positions [m, world]."""
        a = plant.qpos_adr
        return self.state[:, a : a + 3]

    def describe(self) -> dict:
        """JSON-ready description for meta.json."""
        return {"kind": self.kind, **self.params, "n": self.n, "dt": self.dt, "residual": self.residual}


def build_reference(
    plant: Plant,
    flat: FlatOutputs,
    duration: float,
    dt: float,
    tilt_max_deg: float = 60.0,
    iterations: int = 3,
    margin: float = 0.0,
) -> Reference:
    """Sample a flat-output trajectory on the whole control grid and compute its flatness feed-forward.

    The whole flight at once: :meth:`ReferenceSource.window` over every step (a long flight samples its
    reference in windows instead, see :class:`ReferenceSource`).

    Parameters
    ----------
    plant : Plant
        The vehicle (mass, inertia, mixer, limits and aerodynamics all come from its model).
    flat : FlatOutputs
        Position trajectory and heading policy.
    duration : float
        Flight length [s]; the grid is ``k dt`` for ``k = 0 .. round(duration/dt) - 1``.
    dt : float
        Control step [s] (an integer multiple of the model's timestep).
    tilt_max_deg : float
        Largest acceptable tilt [deg].
    iterations : int
        Fixed-point passes between attitude and aerodynamic force, each with MuJoCo's inverse dynamics at every
        row, after a first guess with the rotor drag (:func:`quadmj.plant.compiled.flatness_rows`).
    margin : float
        Fraction of the thrust range kept free for feedback at both ends.

    Raises
    ------
    InfeasibleReference
        When any rotor command leaves the thrust range, or the tilt exceeds ``tilt_max_deg``, naming
        the rotor or limit and the first time it happens.
    """
    src = ReferenceSource(plant, flat, duration, dt, tilt_max_deg, iterations, margin)
    return src.window(0, src.n)


class ReferenceSource:
    """The reference of a whole flight, sampled on the control grid window by window, on demand.

    A window's rows are those of the whole-flight computation (:func:`build_reference` is the window over
    every step): each window is computed on the grid widened by :attr:`halo` steps on both sides (cut at
    the flight's own two padding samples), farther than any central difference, smoothing box and lag
    inversion reaches, so its edges cannot be seen inside it. Only a tangent heading can differ, by a
    whole turn (``np.unwrap`` starts at each window), which leaves the attitude the same to rounding.

    Parameters
    ----------
    plant, flat, duration, dt, tilt_max_deg, iterations, margin
        As :func:`build_reference`.

    Attributes
    ----------
    n : int
        Control steps of the flight.
    halo : int
        Extra grid samples computed on each side of a window.
    """

    def __init__(
        self, plant: Plant, flat: FlatOutputs, duration: float, dt: float, tilt_max_deg: float = 60.0,
        iterations: int = 3, margin: float = 0.0,
    ) -> None:  # fmt: skip
        n = int(round(duration / dt))
        if n < 3:
            raise ConfigError(f"run.duration = {duration} s is shorter than three control steps")
        self.plant, self.flat, self.dt, self.n = plant, flat, float(dt), n
        self.tilt_max_deg, self.iterations, self.margin = tilt_max_deg, max(int(iterations), 1), margin
        # A first-order-hold plan has piecewise-constant jerk, so its body rates jump at the knots and the
        # exact angular acceleration is a train of impulses. The feed-forward spreads each impulse over two
        # motor time constants with a triangular window (a box of one time constant, applied twice): the rotor
        # thrusts then ramp instead of stepping, so inverting the motor lag stays bounded. Smooth references
        # (helices) are not changed by it. Actuators without dynamics get the box of _SMOOTH_MIN_S: their
        # commands would otherwise carry the impulses themselves.
        self.win = max(1, int(round(max(float(plant.motor_tau.max()), _SMOOTH_MIN_S) / dt)) | 1)
        # Reach of one row's dependence on its neighbours. The angular acceleration spans its rates' central
        # difference (1), its own gradient (1) and the two smoothing passes (win // 2 each). The first guess's
        # force reaches through the rates (1). With the CoM off the body origin the origin's acceleration carries
        # the angular acceleration, so every pass's force reaches that far. With the CoM at the origin the force
        # (inverse dynamics m (a - g), the rotor drag, MuJoCo's fluid forces: pointwise in the attitude, velocity
        # and rates) reaches only through the rates (1 per pass), and the angular acceleration enters once, in the
        # last pass's torque. Then the lag inversion (1), plus a margin. (Measured on os4 with three passes from
        # the drag-free force: windows are exact from a left halo of 20; this is 28.)
        # a constant grid's fixed point is solved on this many rows (its two boxes of win samples and a margin)
        self._short = 4 * self.win + 8
        smooth = 2 + 2 * (self.win // 2)
        if np.any(plant.com_offset != 0.0):
            self.halo = 1 + self.iterations * smooth + 8
        else:
            self.halo = 1 + (self.iterations - 1) + smooth + 1 + 8
        self.unchecked_tail = 0  # a window's last rows not checked against the limits (a re-plan's gain-only tail)
        self.dead: tuple[int, ...] = ()  # actuators that give nothing (a lost rotor): allocated zero
        # The heading at t = 0 places the CoM path (see window); computed as the whole grid does it.
        self.yaw0 = float(self._yaw(dt * np.arange(-2, 3))[2])
        self._data = mujoco.MjData(plant.model)
        # The compiled fixed point's inverse dynamics run on a copy of the model without collision detection and
        # sensors: it reads qfrc_inverse only, and a row in contact is refused through the full model
        # (_refuse_contacts), so without a contact the copy's qfrc_inverse is the model's to the bit (tested) at
        # ~20 % less of the window's work.
        self._inv_model = _inverse_model(plant.model)
        self._inv_data = mujoco.MjData(self._inv_model)
        # Without constraints, tendons and flexes in the copy, only the stages qfrc_inverse depends on are run (the
        # RNE, the passive forces): the engine's numbers to rounding at 40 % of mj_inverse's work (tested).
        self._inv_stages = inverse_by_stages(self._inv_model)
        self._screen = _ContactScreen(plant)
        self._solids = _FixedSolids(plant)

    def _yaw(self, tt: np.ndarray, v: np.ndarray | None = None) -> np.ndarray:
        flat = self.flat
        if flat.yaw_policy == YawPolicy.TANGENT:
            if v is None:
                v = flat.fn(tt)[1]
            sp = np.hypot(v[:, 0], v[:, 1])
            raw = np.arctan2(v[:, 1], v[:, 0])
            raw = np.where(sp > 1e-6, raw, flat.yaw)
            return np.unwrap(raw)
        return np.full(len(tt), flat.yaw)

    def replaced(self, flat: FlatOutputs, own_data: bool = False, unchecked_tail: int | None = None,
                 dead: tuple[int, ...] | None = None) -> ReferenceSource:  # fmt: skip
        """The same flight grid along other flat outputs (a re-plan), keeping the take-off heading ``yaw0``.

        ``own_data``: a MuJoCo data of its own (for a source used on another thread than this one's).
        ``unchecked_tail``: a window's last rows whose limits are not checked (a re-plan's rows beyond its period
        only feed gains: the plan is replaced before they are flown). Every row is computed exactly.
        """
        out = copy.copy(self)
        out.flat = flat
        if own_data:
            out._data = mujoco.MjData(self.plant.model)
            out._inv_data = mujoco.MjData(self._inv_model)
        if unchecked_tail is not None:
            out.unchecked_tail = int(max(0, unchecked_tail))
        if dead is not None:  # the wrench allocated without these actuators (they are commanded zero)
            out.dead = tuple(int(i) for i in dead)
        return out

    def positions(self, times: np.ndarray) -> np.ndarray:
        """(len(times), 3) the requested body-origin path [m, world] at ``times`` [s] (the flat source's)."""
        return self.flat.fn(np.asarray(times, dtype=float))[0]

    def describe(self) -> dict:
        """JSON-ready description for meta.json (the residual is a property of computed windows, not here)."""
        return {"kind": self.flat.kind, **self.flat.params, "n": self.n, "dt": self.dt}

    def _flatness(self, p, v, acc, yaw, c, has_offset) -> tuple[np.ndarray, ...]:
        """The flatness fixed point on one grid (:func:`~quadmj.plant.compiled.flatness_rows`), its rows' arrays.

        Returns ``(p_o, quat, v_o, w, a_o, alpha, Rm, F, tau_o, qfrc)``.
        """
        plant, m, d = self.plant, self._inv_model, self._inv_data
        nr, nv = len(p), m.nv
        p_o, v_o, a_o, w, alpha, F, tau_o = (np.empty((nr, 3)) for _ in range(7))
        quat, Rm, qfrc = np.empty((nr, 4)), np.empty((nr, 3, 3)), np.empty((nr, nv))
        with timers_off():  # MuJoCo's profiling clock reads: a fifth of each inverse-dynamics call, never read
            ok = flatness_rows(
                m._address, d._address, d.qpos, d.qvel, d.qacc, d.qfrc_inverse, d.qfrc_passive, m.dof_armature,
                self._inv_stages, plant.qpos_adr, plant.dof_adr, np.ascontiguousarray(p), np.ascontiguousarray(v),
                np.ascontiguousarray(acc), np.ascontiguousarray(yaw, dtype=float), c, has_offset,
                np.ascontiguousarray(plant.drag_matrix), float(plant.mass),
                np.ascontiguousarray(plant.gravity, dtype=float), self.iterations, self.win, self.dt, p_o, quat, v_o,
                w, a_o, alpha, Rm, F, tau_o, qfrc,
            )  # fmt: skip
        if not ok:
            raise InfeasibleReference("the reference thrust is horizontal along the heading: attitude undefined")
        return p_o, quat, v_o, w, a_o, alpha, Rm, F, tau_o, qfrc

    def window(self, k0: int, k1: int) -> Reference:
        """The reference rows of control steps ``k0 .. k1-1`` (``0 <= k0 < k1 <= n``).

        Raises
        ------
        InfeasibleReference
            A limit is broken in these rows (naming it and the first time).
        """
        n, dt, plant, flat = self.n, self.dt, self.plant, self.flat
        if not 0 <= k0 < k1 <= n:
            raise ValueError(f"reference window {k0}..{k1} outside 0..{n}")
        # Grid samples a .. b-1 (step numbers): the flight's own grid is -2 .. n+1 (two padding samples at each
        # end make every central difference two-sided); a window keeps `halo` samples beyond its rows.
        a = max(-2, k0 - self.halo)
        b = min(n + 2, k1 + self.halo)
        tt = dt * np.arange(a, b)
        p, v, acc = flat.fn(tt)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(acc))):
            raise InfeasibleReference("the reference has NaN or infinite positions, velocities or accelerations")
        yaw = self._yaw(tt, v)

        m = self._inv_model
        qa, da = plant.qpos_adr, plant.dof_adr
        # The flat output of a rigid body is its centre of mass. The requested path is the body origin's in level
        # flight at the initial heading, so the CoM path is that path shifted by the CoM offset rotated by that
        # heading; the origin then follows the CoM at the offset rotated by the attitude (exact, any tilt).
        c = np.ascontiguousarray(plant.com_offset, dtype=float)
        has_offset = bool(np.any(c != 0.0))
        if has_offset:
            from scipy.spatial.transform import Rotation  # here: an airframe without a CoM offset does not need it

            p = p + Rotation.from_euler("z", self.yaw0).apply(c)
        # The fixed point between attitude and aerodynamic force, compiled (plant.compiled.flatness_rows): the
        # guess m (acc - g) less the rotor drag at its attitude, then per pass attitude, rates, smoothed angular
        # acceleration, the origin's motion, rotor drag and MuJoCo's inverse dynamics (its passive fluid forces
        # included).
        nr = len(tt)
        # A grid whose flat outputs all repeat its first (a hover, a plan's final hold) has one row repeated: the
        # fixed point is solved on a short grid, and its rows are used when they all agree, entry for entry.
        constant = nr > self._short and all(np.all(x == x[:1]) for x in (p, v, acc, yaw))
        h = self._short
        out = self._flatness(p[:h], v[:h], acc[:h], yaw[:h], c, has_offset) if constant else None
        if out is not None and all(np.all(x == x[:1]) for x in out):
            p_o, quat, v_o, w, a_o, alpha, Rm, F, tau_o, qfrc = (np.repeat(x[:1], nr, axis=0) for x in out)
        else:
            p_o, quat, v_o, w, a_o, alpha, Rm, F, tau_o, qfrc = self._flatness(p, v, acc, yaw, c, has_offset)
        rows = slice(k0 - a, k1 - a)  # grid indices of steps k0 .. k1-1
        self._solids.refuse_inside(tt[rows], p_o[rows])  # by geometry: the ground whatever the contact flags
        self._refuse_contacts(tt, p_o, quat, v_o, w, a_o, alpha)
        T, residual = self._actuator_forces(Rm, F, tau_o, rows)

        # Commands: invert the exact discrete lag T_{k+1} = T_k e^{-dt/tau} + u_k (1 - e^{-dt/tau}) of the
        # actuators that have one; an actuator without dynamics is commanded what it must give. The loop holds
        # step k's command from t_k to t_{k+1} (the truth advances after the control), so u_k is the command
        # that takes T(t_k) to T(t_{k+1}): the inversion between grid samples k and k+1. The grid reaches the
        # sample k1 of the last row's end (it pads the flight by two samples, a window by its halo).
        tau = plant.motor_tau
        with np.errstate(divide="ignore"):
            decay = np.where(tau > 0, np.exp(-dt / np.where(tau > 0, tau, 1.0)), 0.0)
        U = (T[1:] - T[:-1] * decay) / (1 - decay)
        U = U[k0 - a : k1 - a]
        T = T[rows]
        U[:, tau <= 0] = T[:, tau <= 0]

        state = np.zeros((k1 - k0, plant.ns))
        state[:, qa : qa + 3] = p_o[rows]
        state[:, qa + 3 : qa + 7] = quat[rows]
        state[:, m.nq + da : m.nq + da + 3] = v_o[rows]
        state[:, m.nq + da + 3 : m.nq + da + 6] = w[rows]
        state[:, m.nq + m.nv :] = T[:, plant.act_ids]
        tilt = np.arccos(np.clip(Rm[rows, 2, 2], -1.0, 1.0))
        t = tt[rows]

        # Limits are checked on the rows that will be flown (a re-plan's gain-only tail is not: checking it refused
        # plans the airframe flies, the next re-plan replacing those rows first).
        n_ok = max(0, (k1 - k0) - self.unchecked_tail)
        _check_limits(plant, t[:n_ok], U[:n_ok], T[:n_ok], tilt[:n_ok], self.tilt_max_deg, self.margin)
        return Reference(
            t=t, dt=dt, state=state, u=U, acc=a_o[rows].copy(), tilt=tilt, kind=flat.kind, params=flat.params,
            residual=residual,
        )  # fmt: skip


    def _refuse_contacts(self, tt, p_o, quat, v_o, w, a_o, alpha) -> None:
        """Refuse the reference if the vehicle touches something on a row of the grid (raises InfeasibleReference).

        Only the rows where it could (the contact screen's): inverse dynamics again through the bindings, which see
        the contacts (the compiled pass cannot read their count).
        """
        m, d, qa, da = self.plant.model, self._data, self.plant.qpos_adr, self.plant.dof_adr
        for k in self._screen.rows(p_o):
            d.qpos[qa : qa + 3] = p_o[k]
            d.qpos[qa + 3 : qa + 7] = quat[k]
            d.qvel[da : da + 3] = v_o[k]
            d.qvel[da + 3 : da + 6] = w[k]
            d.qacc[da : da + 3] = a_o[k]
            d.qacc[da + 3 : da + 6] = alpha[k]
            mujoco.mj_inverse(m, d)
            if d.ncon:
                _refuse_contact(m, d, float(tt[k]), p_o[k])

    def _actuator_forces(self, Rm, F, tau_o, rows: slice) -> tuple[np.ndarray, float]:
        """Actuator forces (grid rows, nu) from the body wrench, and the wrench residual's maximum over ``rows``.

        The body wrench about the body origin, ``W_o u + b_o = [F_B; tau_B]`` (seed Fig. 2's mixer inverted):
        nearest the trim in range units, and within the control limits where redundant actuators allow.
        """
        plant = self.plant
        com = _skew(plant.com_offset)
        W_o = plant.wrench_map.copy()
        W_o[3:] += com @ W_o[:3]
        b_o = plant.wrench_bias.copy()
        b_o[3:] += com @ b_o[:3]
        Fb = np.einsum("nji,nj->ni", Rm, F)
        wrench = np.concatenate([Fb, tau_o], axis=1)
        dead = list(self.dead)
        if dead:
            W_o[:, dead] = 0.0  # the others give the whole wrench
        T = _allocate(plant, W_o, wrench - b_o)
        if dead:
            T[:, dead] = 0.0
        resid = np.abs(wrench - b_o - T @ W_o.T)
        return T, float(resid[rows].max())


def _allocate(plant: Plant, W: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Controls (N, nu) with ``W u = rhs`` per row: nearest the trim in range units, bounded where needed.

    Only rows whose least-norm answer leaves the limits are re-solved (bounded least squares); with exactly
    as many independent actuators as wrench directions there is nothing to redistribute and they stay as they are.
    """
    U = plant.balanced(W, rhs, about=plant.hover_ctrl)
    lo, hi = plant.ctrl_min, plant.ctrl_max
    bad = np.flatnonzero(np.any(U < lo - 1e-12, axis=1) | np.any(U > hi + 1e-12, axis=1))
    if len(bad) and plant.nu > np.linalg.matrix_rank(W):
        from scipy.optimize import lsq_linear

        for k in bad:
            sol = lsq_linear(W, rhs[k], bounds=(lo, hi), method="bvls")
            if np.linalg.norm(W @ sol.x - rhs[k]) <= 1e-9 * max(1.0, float(np.linalg.norm(rhs[k]))):
                U[k] = sol.x
    return U


def _check_limits(
    plant: Plant, t: np.ndarray, U: np.ndarray, T: np.ndarray, tilt: np.ndarray, tilt_max_deg: float, margin: float
) -> None:
    """Raise :class:`InfeasibleReference` at the first violated limit (rotors in newtons, others in control units)."""
    span = plant.ctrl_max - plant.ctrl_min
    lo = plant.ctrl_min + margin * span
    hi = plant.ctrl_max - margin * span
    rotor_of = {r.actuator_id: r for r in plant.rotors}
    for arr, what in ((U, "command"), (T, "thrust")):
        over = arr > hi + 1e-9
        under = arr < lo - 1e-9
        for bad, lim in ((over, hi), (under, lo)):
            if bad.any():
                k, i = np.argwhere(bad)[0]
                ac, r = plant.actuators[i], rotor_of.get(int(i))
                if r is not None:
                    val, lim_n = r.thrust(arr[k, i]), r.thrust(lim[i])
                    word = "above" if val > lim_n else "below"
                    raise InfeasibleReference(
                        f"the reference needs rotor {r.name} {what} {val:.3f} N, {word} its limit {lim_n:.3f} N, "
                        f"at t = {t[k]:.3f} s"
                    )
                word = "above" if arr[k, i] > lim[i] else "below"
                raise InfeasibleReference(
                    f"the reference needs actuator {ac.name} at control {arr[k, i]:.4g}, {word} its limit "
                    f"{lim[i]:.4g}, at t = {t[k]:.3f} s"
                )
    if np.any(np.degrees(tilt) > tilt_max_deg):
        k = int(np.argmax(np.degrees(tilt) > tilt_max_deg))
        raise InfeasibleReference(
            f"the reference tilts {np.degrees(tilt[k]):.1f} deg, beyond the {tilt_max_deg:g} deg limit, "
            f"at t = {t[k]:.3f} s"
        )
