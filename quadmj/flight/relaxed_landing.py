"""The rest of a flight after a rotor loss the others cannot make up for: relaxed hover, hold, descent, landing.

When the rotor monitor (:mod:`quadmj.estimation.rotor_monitor`) finds a rotor lost (or a set, e.g. an opposite
pair of a quadrotor) and the others cannot hold hover with the heading held, the flight gives the heading up:
from its present state (hover or mid-manoeuvre) the vehicle is held by the spin-frame LQR about the
relaxed hover (:mod:`quadmj.control.relaxed`) at the *held point* for :data:`HOLD_S`; then the held point
descends at :data:`DESCENT_M_S` to the landing point (the point below, on the ground plane ``z = 0``, unless
given), and the flight ends at touchdown (the body origin at the landing point's height) with status
``rotor_lost_landed`` — when the touchdown is at most :data:`LANDING_MAX_M_S`; a faster one is no landing (the
vehicle struck the ground): status ``rotor_lost_crashed``, the speed in the error.

The held point is where the vehicle can stop (:func:`held_point`): the estimate's position when the loss was
found, moved along the estimate's horizontal velocity by the distance it takes to brake from it at
:data:`BRAKE_M_S2` (a vehicle in hover holds where it is; on helix B, 1.26 m/s, 0.32 m ahead). It is the point
the controller holds from the detection on, and the one the deviation metric measures from.

Which gains: :func:`solve` builds the relaxed hover's LQR (and its spin-up schedule) with each weighting of
:data:`WEIGHTS` and rehearses it on the model (:func:`quadmj.control.relaxed.rehearse`): a loss in hover, and losses
at :data:`REHEARSAL_SPEED_M_S` in four directions (each holding where it can stop). Of the weightings whose
recoveries all come back within :data:`REHEARSAL_END_M` of the held point by the end of the hold it keeps the one
whose rehearsed loss in hover strays least (the first of equals); when none recovers at speed, the first that
recovers the loss in hover. When none recovers the loss in hover, the loss is refused before the attempt
(:class:`NoRelaxedHover`, status ``rotor_lost``) with the rehearsal's number and the room the remaining rotors
have while the spin builds (:func:`quadmj.control.relaxed.level_headroom`): the relaxed hover exists but is not
reached from hover.

The phase runs step by step in Python in the order of the compiled loop (:func:`quadmj.flight.loop.fly_chunk`):
truth forces (rotor drag and the process wrench) and a forward pass, the sensors (with the motion capture's
delay line), the EKF update, the control from the estimate only, the truth's steps with the noisy commands,
the EKF prediction. The estimator is told of the loss (the model it predicts with loses the rotor, as the
truth's did), which the monitor's verdict — made from measurements — licenses; the truth is never read but
for the log and the metrics.

Metrics (``metrics.json``): ``relaxed_peak_dev_m`` (largest true distance from the held point during the hold),
``relaxed_excursion_m`` (largest true distance during the hold from where the vehicle truly was at the
detection), ``relaxed_hold_offset_m`` (the held point's distance from the estimate's position at the detection),
``relaxed_settle_s`` (from the loss — the scheduled fault when known, else its detection — to within 0.2 m of
the held point for the rest of the hold), ``spin_rate_rad_s`` (mean true spin rate about the relaxed hover's
axis over the hold's last second), ``touchdown_speed_m_s`` (the centre of mass's true speed at touchdown),
``relaxed_margin``, ``relaxed_gains`` (the weighting kept), ``relaxed_rehearsal_m`` and
``relaxed_rehearsal_moving_m`` (its rehearsed peak deviation from a loss in hover, and the largest of those at speed).

Cost: the equilibrium, its LQRs, the spin-up schedules and the rehearsals take 0.4-1.7 s to find (one rotor of the
shipped airframes and the hexacopter, measured 2026-12-25); they are kept
per airframe, lost rotors and control step for the process (:data:`_SOLVED`), so a sweep's seeds after the first
reuse them. A flight that schedules a rotor loss starts finding them at take-off on a worker thread
(:func:`solve_ahead`): the same plan, found before the detection instead of at it.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import mujoco
import numpy as np

from quadmj import signals
from quadmj.control.relaxed import (
    NoRelaxedHover,
    RelaxedController,
    level_headroom,
    rehearse,
    relaxed_hover,
    relaxed_lqr,
    spin_up_schedule,
)
from quadmj.errors import DivergenceError, UncontrollableError
from quadmj.plant import Plant

__all__ = ["RelaxedPlan", "solve", "solve_ahead", "land", "held_point", "HOLD_S", "DESCENT_M_S", "LANDING_MAX_M_S",
           "BRAKE_M_S2",
           "SETTLE_BAND_M", "WEIGHTS", "REHEARSAL_END_M", "REHEARSAL_SPEED_M_S", "NoRelaxedHover"]  # fmt: skip

HOLD_S = 4.0  # hold at the point where the loss was found [s] before the descent
DESCENT_M_S = 0.5  # descent rate of the held point [m/s]
# a touchdown faster than this [m/s, the CoM's true speed] is no landing (status rotor_lost_crashed)
LANDING_MAX_M_S = 1.0
SETTLE_BAND_M = 0.2  # relaxed_settle_s: within this of the held point [m]
# The braking the held point allows for [m/s^2]: measured, the x250's relaxed-hover LQR held at the detection's
# point from helix B's 1.26 m/s overshoots it by 0.2-0.33 m along the velocity (2.4-4 m/s^2)
BRAKE_M_S2 = 2.5
# relaxed_lqr's weightings, in the order tried (quadmj.control.relaxed, Weights): the margin's rule, and the fixed
# scales used before it, for an airframe whose rehearsal the margin's rule does not recover (the cf2's rotors 1-3)
# The weightings rehearsed (solve keeps the one that recovers best): Bryson scales from the margin; fixed scales;
# the margin's with a tight attitude and loose rates (the tumble is fought through the attitude rows)
WEIGHTS = {"margin": {}, "fixed": {"pos_max": 0.2, "att_max": 0.1, "input_max_frac": 0.25},
           "attitude": {"att_max": 0.05, "rate_max": 2.0}}  # fmt: skip
REHEARSAL_END_M = 0.5  # a rehearsed recovery from hover must end the hold this close to the held point [m]
REHEARSAL_LOST_M = 5.0  # ... and a rehearsal that strays this far from it is over (the default run.diverge_distance)
REHEARSAL_SPEED_M_S = 1.25  # the rehearsals of a loss at speed: helix B's 1.26 m/s, each way of the heading [m/s]
MAX_S = 120.0  # a relaxed phase longer than this ends as a divergence [s]
SCHEDULE_RHO_MAX = 1.0 - 1e-9  # a spin-up point whose closed loop's spectral radius is not below this is left out
_CHUNK = 250  # rows per log chunk

_SOLVED: dict = {}
_AHEAD: dict = {}  # key -> the worker thread solving it ahead of the loss (solve_ahead)
_LOCK = threading.Lock()


@dataclass(frozen=True)
class RelaxedPlan:
    """What the relaxed phase flies with: the equilibrium, its LQR and the spin-up schedule's LQRs.

    ``gains`` names the :data:`WEIGHTS` entry kept; ``rehearsal`` is its :class:`~quadmj.control.relaxed.Rehearsal`.
    """

    eq: object
    final: object
    schedule: tuple
    gains: str = "margin"
    rehearsal: object = None
    moving: tuple = ()


def solve(plant: Plant, lost: tuple[int, ...], dt: float) -> RelaxedPlan:
    """The relaxed hover without ``lost`` and the controllers that recover it (kept per airframe).

    Raises :class:`NoRelaxedHover` when there is none, or when no weighting's rehearsed recovery from hover comes
    back within :data:`REHEARSAL_END_M` (the refusal names the rehearsal's distance and :func:`level_headroom`).
    """
    key = _key(plant, lost, dt)
    with _LOCK:
        ahead = _AHEAD.get(key)
    if ahead is not None:  # being solved ahead: wait for it rather than solve it twice
        ahead.join()
    if key not in _SOLVED:
        try:
            _SOLVED[key] = _solve(plant, lost, dt)
        except NoRelaxedHover as exc:
            _SOLVED[key] = exc
    got = _SOLVED[key]
    if isinstance(got, Exception):
        raise got
    return got


def solve_ahead(plant: Plant, lost: tuple[int, ...], dt: float) -> None:
    """Start :func:`solve` for ``lost`` on a worker thread, so that a later loss of those rotors does not wait.

    For a rotor loss the flight schedules (a simulation knows its faults; the controller is still told only by
    the rotor monitor): :func:`solve` is a function of the airframe, the lost rotors and the control step alone,
    so what the flight does is the same either way, and only when the work is done moves — from the detection,
    where a live viewer stopped for those seconds, to the flight before it. Nothing is started when the others
    can hover without them with the heading held (no relaxed hover is needed) or when it is solved already.
    """
    key = _key(plant, lost, dt)
    with _LOCK:
        if key in _SOLVED or key in _AHEAD:
            return
        t = threading.Thread(target=_solve_ahead, args=(plant, tuple(lost), dt, key), name="quadmj-relaxed-ahead",
                             daemon=True)  # fmt: skip
        _AHEAD[key] = t
    t.start()


def _solve_ahead(plant: Plant, lost: tuple[int, ...], dt: float, key: tuple) -> None:
    from quadmj.estimation.rotor_monitor import FLYABLE_MARGIN, hover_margin

    try:
        if hover_margin(plant, [plant.rotors[i].actuator_id for i in lost]) >= FLYABLE_MARGIN:
            return  # it flies on with the heading held
        try:
            got: object = _solve(plant, lost, dt)
        except NoRelaxedHover as exc:
            got = exc
        _SOLVED[key] = got
    except Exception:  # noqa: BLE001 - solved again (and raised) at the detection, in the loop's thread
        return
    finally:
        with _LOCK:
            _AHEAD.pop(key, None)


def _key(plant: Plant, lost, dt: float) -> tuple:
    """What a relaxed plan is a function of: the airframe, its aerodynamics and time step, the lost rotors, the step."""
    return (plant.source, plant.aero, plant.timestep, tuple(sorted(int(i) for i in lost)), float(dt))


def _solve(plant: Plant, lost: tuple[int, ...], dt: float) -> RelaxedPlan:
    eq = relaxed_hover(plant, lost)
    points = spin_up_schedule(plant, eq)
    plans = []
    for name, kw in WEIGHTS.items():  # each rehearsed; the best of those whose rehearsals all recover is kept
        try:
            final = relaxed_lqr(plant, eq, dt, **kw)
        except UncontrollableError:
            continue
        sched = _schedule(plant, points, dt, kw)
        got = rehearse(plant, final, sched, dt, horizon_s=HOLD_S, lost_m=REHEARSAL_LOST_M)
        moving = ()
        if got.end_m <= REHEARSAL_END_M:  # and at speed, each way of the heading, holding where it can stop
            moving = tuple(rehearse(plant, final, sched, dt, horizon_s=HOLD_S, lost_m=REHEARSAL_LOST_M,
                                    velocity=v, hold_offset=held_point(np.zeros(3), v))
                           for v in _rehearsal_velocities())  # fmt: skip
        plans.append(RelaxedPlan(eq, final, sched, name, got, moving))
    every = [p for p in plans if p.moving and all(r.end_m <= REHEARSAL_END_M for r in p.moving)]
    if every:  # the least rehearsed peak from hover (the first of equals, in the order of WEIGHTS)
        return min(every, key=lambda p: p.rehearsal.peak_m)
    from_hover = [p for p in plans if p.rehearsal.end_m <= REHEARSAL_END_M]
    if from_hover:  # none recovers a loss at speed: the first that recovers one in hover
        return from_hover[0]
    best = min((p.rehearsal for p in plans), key=lambda r: (r.lost, r.end_m), default=None)
    what = ("none has an LQR" if best is None else
            f"each left the held point by more than {REHEARSAL_LOST_M:g} m" if best.lost else
            f"the best ends the hold {best.end_m:.2f} m from the held point")  # fmt: skip
    room = level_headroom(plant, eq.lost)
    raise NoRelaxedHover(
        f"{plant.source}: the relaxed hover without rotor(s) {list(eq.lost)} (margin {100 * eq.margin:.0f} %) "
        f"is not reached from hover: a loss in hover rehearsed on the model with each of the {len(plans)} "
        f"weightings, {what} within {HOLD_S:g} s (within {REHEARSAL_END_M:g} m needed); until the spin builds, "
        f"the remaining rotors hold the weight level with {100 * room:.0f} % of their range to spare"
    )


def _com_speed(plant: Plant, d: mujoco.MjData) -> float:
    """The true speed of the vehicle's centre of mass [m/s].

    The body origin's velocity (the free joint's, world) plus the spin's ``R (omega x c)`` (``c`` the CoM's offset
    from the origin, body frame; ``omega`` the body rates).
    """
    da, qa = plant.dof_adr, plant.qpos_adr
    v = np.array(d.qvel[da : da + 3], dtype=float)
    c = np.asarray(plant.com_offset, dtype=float)
    if np.any(c != 0.0):
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, d.qpos[qa + 3 : qa + 7])
        v += R.reshape(3, 3) @ np.cross(d.qvel[da + 3 : da + 6], c)
    return float(np.linalg.norm(v))


def _rehearsal_velocities() -> list[np.ndarray]:
    """The velocities of the rehearsals at speed: :data:`REHEARSAL_SPEED_M_S` along +-x and +-y [m/s, world]."""
    return [REHEARSAL_SPEED_M_S * np.array([np.cos(a), np.sin(a), 0.0]) for a in np.arange(4) * np.pi / 2]


def _schedule(plant: Plant, points, dt: float, kw: dict) -> tuple:
    """The LQRs (weighted by ``kw``) about the spin-up schedule's ``points``, less those an LQR cannot hold.

    A point is left out when its DARE has no stabilizing solution or its closed loop keeps a mode at 1 to
    rounding (:data:`SCHEDULE_RHO_MAX`): without an opposite pair of a quadrotor, the zero-spin point cannot tilt
    about the remaining arm (no torque there, and no spin yet to couple one in). Its gain, flown, saturated the
    two rotors against each other and tumbled the x250 at the detection (5 m off in 1 s); the next point's
    (4.6 rad/s, spectral radius 0.9994) holds it. The single-rotor schedules (the PNPNPN hexacopter's, 0.996 at
    zero spin) keep every point.
    """
    out = []
    for e in points:
        try:
            lqr = relaxed_lqr(plant, e, dt, free_spin=True, **kw)
        except UncontrollableError:
            continue
        if lqr.spectral_radius < SCHEDULE_RHO_MAX:
            out.append(lqr)
    return tuple(out)


def held_point(position: np.ndarray, velocity: np.ndarray, brake: float = BRAKE_M_S2) -> np.ndarray:
    """Where a vehicle at ``position`` [m, world] moving at ``velocity`` [m/s, world] stops braking at ``brake``.

    The horizontal velocity ``v_h`` only (the vertical is the thrust's, braked at once): ``p + v_h |v_h| /
    (2 brake)`` [m, world]; at rest, the position itself.
    """
    p = np.array(position, dtype=float)
    v = np.array([velocity[0], velocity[1], 0.0], dtype=float)
    return p + v * (np.linalg.norm(v) / (2.0 * brake))


def land(flight, loss, onset: float | None, land_at: np.ndarray | None = None) -> dict:
    """Fly the relaxed phase of ``flight`` (a :class:`quadmj.flight.sim.Flight`) after ``loss`` (its rotors).

    Returns the phase's metrics (module docstring).

    ``onset`` [s]: the scheduled fault's time when known (``relaxed_settle_s`` counts from it). Writes its rows to
    the flight's log and metrics accumulator. Raises :class:`NoRelaxedHover` (none exists) or
    :class:`~quadmj.errors.DivergenceError` (the vehicle left ``run.diverge_distance`` or did not land within
    :data:`MAX_S`).
    """
    plant, cfg = flight.plant, flight.cfg
    dt, nsub = cfg.run.control_dt, flight.setup.nsub
    plan = solve(plant, tuple(loss.lost), dt)
    cols = [plant.rotors[i].actuator_id for i in loss.lost]
    gear0 = plant.model.actuator_gear[cols].copy()
    plant.model.actuator_gear[cols] = 0.0  # the estimator's model loses the rotor(s) (the setup's: restored below)
    ekf = flight.parts.ekf
    if ekf.n_dist:  # the wrench learned for the dead rotor's missing thrust would now count it twice
        ekf.dist[: ekf.n_dist] = 0.0
    try:
        return _fly(flight, plan, loss, onset, land_at, dt, nsub)
    finally:
        plant.model.actuator_gear[cols] = gear0


def _fly(flight, plan: RelaxedPlan, loss, onset, land_at, dt: float, nsub: int) -> dict:
    plant, parts, cfg = flight.plant, flight.parts, flight.cfg
    ekf, truth, d, sensors = parts.ekf, parts.truth, parts.d, parts.sensors
    m, qa, da = truth.model, plant.qpos_adr, plant.dof_adr
    eq = plan.eq
    t0 = float(loss.t)
    # the point held: where the vehicle can stop, from the estimate when the loss was found
    nq = plant.model.nq
    est0 = ekf.x[qa : qa + 3].copy()
    hold = held_point(est0, ekf.x[nq : nq + 3])
    goal = np.array([hold[0], hold[1], 0.0]) if land_at is None else np.asarray(land_at, dtype=float)
    ctl = RelaxedController(plant, plan.final, hold, plan.schedule)
    n_max = int(round(MAX_S / dt))
    k0 = int(round(t0 / dt)) + 1  # the flight step of the relaxed phase's first row
    parts.draw(n_max, at=k0)  # its IMU bias steps and motion-capture samples on the flight's steps
    from quadmj.flight.parts import MocapFaults, sense

    lat = sensors.latency
    mocap_faults = MocapFaults(parts.faults, cfg.faults.mocap_glitch)
    diverge = cfg.run.diverge_distance
    rows = _Rows(_CHUNK, plant, sensors.n_columns, len(ekf.dist))
    parts.faults.glitch_as_at(k0, sensors.mocap_every)  # a glitch due after the detection is still to come
    peak, settle_t, spins, touchdown = 0.0, None, [], None
    excursion, start_p = 0.0, d.qpos[qa : qa + 3].copy()  # where the vehicle truly was at the detection
    for j in range(n_max):
        t = t0 + (j + 1) * dt
        tau = t - t0 - HOLD_S
        center, vel = _held_at(hold, goal, tau)
        ctl.move_to(center, vel)
        # 1. truth forces at x_k, forward pass, sensors
        meas, wind = sense(parts, mocap_faults, j, (k0 + j) % lat if lat > 0 else -1, t)
        # 2. the estimator; 3. the control from the estimate only
        st = ekf.update(meas)
        u = ctl(ekf.x)
        # 4. the truth advances with the noisy commands; the estimator predicts with what was sent
        state = plant.get_state(d)
        d.ctrl[:] = np.clip(u + parts.u_noise[j], plant.ctrl_min, plant.ctrl_max)
        for i in range(nsub):
            if i > 0:
                truth.apply_drag(d, wind)
                d.xfrc_applied[truth.body_id] += parts.w_noise[j]
            mujoco.mj_step(m, d)
        rows.add(t, state, ekf, u, meas, st, eq, center)
        ekf.predict(u)
        # what the metrics see (the truth)
        p = d.qpos[qa : qa + 3]
        dev = float(np.linalg.norm(p - center))
        if not np.all(np.isfinite(d.qpos)) or dev > diverge:
            rows.flush(flight)
            raise DivergenceError(f"relaxed hover lost: {dev:.2f} m from the held point at t = {t:.3f} s")
        if tau <= 0:
            peak = max(peak, dev)
            excursion = max(excursion, float(np.linalg.norm(p - start_p)))
            if dev > SETTLE_BAND_M:
                settle_t = None
            elif settle_t is None:
                settle_t = t
            if tau > -1.0:
                spins.append(ctl.sign * float(d.qvel[da + 3 : da + 6] @ eq.axis_B))
        elif p[2] <= goal[2]:
            touchdown = _com_speed(plant, d)
            break
        if rows.full():
            rows.flush(flight)
    rows.flush(flight)
    if touchdown is None:
        raise DivergenceError(f"no touchdown within {MAX_S:g} s of the loss in the relaxed hover")
    start = onset if onset is not None else t0
    return {
        "relaxed_peak_dev_m": peak,
        "relaxed_excursion_m": excursion,
        "relaxed_hold_offset_m": float(np.linalg.norm(hold - est0)),
        "relaxed_settle_s": None if settle_t is None else settle_t - start,
        "spin_rate_rad_s": float(np.mean(spins)) * (1.0 if eq.spin_rate >= 0 else -1.0) if spins else None,
        "touchdown_speed_m_s": touchdown,
        "relaxed_margin": eq.margin,
        "relaxed_gains": plan.gains,
        "relaxed_rehearsal_m": plan.rehearsal.peak_m,
        "relaxed_rehearsal_moving_m": _finite_or_none(max((r.peak_m for r in plan.moving), default=np.inf)),
        "relaxed_tilt_deg": eq.tilt_deg,
        "relaxed_hold_m": hold.tolist(),
        "relaxed_landing_m": goal.tolist(),
    }


def _held_at(hold: np.ndarray, goal: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """The held point [m, world] and its velocity [m/s] ``tau`` [s] after the hold's end (``tau <= 0``: holding).

    Fixed for :data:`HOLD_S`, then down at :data:`DESCENT_M_S` along the line to 0.2 m below the landing point.
    """
    if tau <= 0:
        return hold, np.zeros(3)
    line = np.r_[goal[:2] - hold[:2], goal[2] - 0.2 - hold[2]]
    length = float(np.linalg.norm(line))
    s = min(1.0, DESCENT_M_S * tau / max(length, 1e-9))
    return hold + s * line, (DESCENT_M_S * line / length if s < 1.0 else np.zeros(3))


def _finite_or_none(x: float) -> float | None:
    """``x``, or None when it is not finite (a rehearsal lost, or none flown)."""
    return float(x) if np.isfinite(x) else None


class _Rows:
    """Log rows of the relaxed phase, in the run log's columns (:func:`quadmj.flight.packs.chunk_rows`'s)."""

    def __init__(self, n: int, plant: Plant, n_meas: int, n_par: int) -> None:
        self.n, self.plant = n, plant
        self.buf: list[tuple] = []
        self.n_meas, self.n_par = n_meas, n_par

    def add(self, t, state, ekf, u, meas, st, eq, center) -> None:
        nx = self.plant.nx
        row = np.full(self.n_meas, np.nan)
        if meas.has_imu:
            row[:6] = meas.imu
            if meas.has_mocap:
                row[6:9], row[9:13] = meas.mocap_pos, meas.mocap_quat
        elif meas.has_full:
            row[:] = meas.full
        ref = eq.state(self.plant, center)
        P = ekf.P
        self.buf.append((t, state.copy(), ekf.x.copy(), ref, eq.ctrl.copy(), u.copy(), row, st.nis, st.dof,
                         st.rejected, ekf.dist.copy(), np.diag(P)[nx : nx + self.n_par].copy(),
                         P[:nx, :nx].copy()))  # fmt: skip

    def full(self) -> bool:
        return len(self.buf) >= self.n

    def flush(self, flight) -> None:
        """The buffered rows to the flight's log, metrics and kept rows."""
        if not self.buf:
            return
        from quadmj.plant.compiled import state_diff_rows

        plant = self.plant
        cols = list(zip(*self.buf, strict=True))
        self.buf = []
        c = {
            "t": np.array(cols[0]), "state": np.array(cols[1]), "est": np.array(cols[2]), "ref": np.array(cols[3]),
            "u_ref": np.array(cols[4]), "ctrl": np.array(cols[5]), "meas": np.array(cols[6]),
            "nis": np.array(cols[7], dtype=float), "nis_dof": np.array(cols[8], dtype=float),
            "rejected": np.array(cols[9], dtype=float),
        }  # fmt: skip
        dist = np.array(cols[10])
        nd = flight.parts.ekf.n_dist
        c["dist"], c["imu_bias"] = dist[:, :nd], dist[:, nd:]
        pd = np.array(cols[11])
        c["P_dist"], c["P_imu_bias"] = pd[:, :nd], pd[:, nd:]
        Ph = np.array(cols[12])
        mm = plant.model
        err = np.empty((len(c["t"]), plant.nx))
        state_diff_rows(mm._address, c["state"], c["est"], mm.nq, mm.nv, err)
        c["nees"] = np.einsum("ni,ni->n", err, np.linalg.solve(Ph, err[..., None])[..., 0])
        c["P_diag"] = np.diagonal(Ph, axis1=1, axis2=2).copy()
        c["P_pos"] = Ph[:, :3, :3].copy()
        c["thrust"] = plant.rotor_thrust(plant.ctrl_force(c["state"], c["ctrl"]))
        c["power"] = plant.power(c["thrust"]).sum(axis=1)
        c["energy"] = flight.energy + np.cumsum(c["power"]) * flight.cfg.run.control_dt
        if flight.step_us is not None:
            c["step_us"] = np.full(len(c["t"]), np.nan)
        # On disk, in the metrics and counted whole: a signal held while the chunk is written is raised after.
        with signals.deferred():
            flight.energy = float(c["energy"][-1])
            if flight.writer is not None:
                flight.writer.append(c)
            flight.acc.add(c)
            flight.keep_positions(int(round(c["t"][0] / flight.cfg.run.control_dt)),
                                  c["state"][:, plant.qpos_adr : plant.qpos_adr + 3])  # fmt: skip
            flight.n_rows += len(c["t"])
            if flight.keep_log:
                flight.kept.append(c)
        if flight.observers:  # live viewers see the spin (the attitude) and the thrust arrows, row by row
            from quadmj.telemetry import Frame

            qa, dt = plant.qpos_adr, flight.cfg.run.control_dt
            k0 = int(round(c["t"][0] / dt))
            for j in range(len(c["t"])):
                S, E = c["state"][j], c["est"][j]
                fr = Frame(k0 + j, float(c["t"][j]), S[qa : qa + 3], S[qa + 3 : qa + 7], E[qa : qa + 3],
                           E[qa + 3 : qa + 7], c["P_pos"][j], c["ref"][j, qa : qa + 3], c["thrust"][j],
                           c["ctrl"][j], float(c["energy"][j]), float(c["nis"][j]), float(c["nees"][j]))  # fmt: skip
                for ob in flight.observers:
                    ob.update(fr)
