"""Guidance in the loop: the convex plan re-solved in flight from the EKF's estimate, flown by the TVLQR.

The seed's reason for convex guidance is that it is solved reliably and fast enough to run on board. Here a
plan flight (``quadmj fly convex --replan HZ``, ``guidance.replan_hz``) re-plans at a fixed rate:

1. **From the estimate, never the truth.** At a re-plan step ``k`` the estimate gives the position and
   velocity the new plan starts from, and the thrust the vehicle is producing: the estimate's attitude times
   the body force of its rotor states (or of the last command, for actuators without dynamics), so the plan's
   first knot is what the vehicle is doing and the feed-forward does not jump. The thrust-change row continues
   from the current plan's jerk at that time (:meth:`~quadmj.guidance.fast.Replanner.solve`'s ``j0``).
2. **Shrinking horizon with a floor.** The goal and its deadline stay those of the flight's plan; each re-plan
   covers the time left. Once less than ``guidance.replan_floor_s`` is left, re-planning stops: the last plan is
   flown out to the goal and the goal is held (a plan ends in hover).
3. **Fallbacks, said in the log.** An infeasible re-plan (the vehicle cannot make it in the time left, or the
   estimate breaks a limit) falls back to a free-final-time re-plan (the deadline moves to the best ``t_f``),
   and when that fails too, to holding: the current plan is kept. Each re-plan's outcome is an event
   (``replans.jsonl`` in the run directory, and the viewers' status line).
4. **On the second core, with a stated latency.** A re-plan is computed on a worker thread while the loop flies
   on (the compiled loop releases the GIL): the solve, the reference rows of the new plan (flatness and
   ``mj_inverse``, :class:`~quadmj.reference.ReferenceSource`) and their TVLQR gains. Its plan takes over
   ``guidance.replan_latency_s`` after the estimate it started from (default one re-plan period, 50 ms at 20 Hz:
   the time a vehicle would give its computer), always at the same step, so a flight is reproducible whatever
   the machine's speed. With latency 0 it is computed in the loop's thread and takes over at once.
5. **Gains along the new plan.** The gains of the re-plan's rows come from the backward Riccati recursion (seed
   eqs. 13-15) over those rows plus ``guidance.replan_window_s`` beyond, with the DARE at the window's end as
   terminal cost (solved by doubling, :func:`quadmj.control.riccati.dare_doubling`), MuJoCo linearized at every
   ``guidance.replan_lin_every``-th row and interpolated (:class:`~quadmj.control.gain_window.GainWindow`). The README
   ("Re-planning in flight") gives what each choice costs in gains and in tracking.

6. **Around keep-outs, SCvx at a lower rate.** Each re-plan first tries the fast re-plan, flown when its whole
   path clears every zone by ``guidance.keepout_margin``; else SCvx runs if it is its turn (at most
   ``guidance.scvx_hz``, and at once after the zones or the goal change: :mod:`quadmj.guidance.inflight_zones`),
   else the plan in force is kept (status ``keep``), without a solve until SCvx's next turn (or while it still
   serves at a turn due by the clock: ``in_force_clears``).

Between re-plans the loop flies the rows it was given; the plan in force is continued in the backward
direction by its first interval's cubic, so the rows near a take-over see one smooth plan.

Frames and units: world, z up; m, m/s, m/s², N, s.
"""

from __future__ import annotations

import copy
import math
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from quadmj.config import ScenarioConfig
from quadmj.control.gain_window import GainWindow, Segment
from quadmj.errors import GuidanceError, InfeasibleReference
from quadmj.guidance.fast import Replanner
from quadmj.guidance.inflight_zones import ZonePlanners, blocked_by, in_force_clears, knots_for
from quadmj.guidance.limits import Limits
from quadmj.guidance.plan import Plan
from quadmj.plant import Plant, rotation_matrix
from quadmj.reference import FlatOutputs, ReferenceSource

__all__ = ["InFlightGuidance", "Takeover", "ReplanStatus", "PlanFlat", "estimate_thrust_acc", "EARLIEST_MAX_FACTOR",
           "goal_metrics", "log_takeover", "GOAL_CHECK_S"]  # fmt: skip

EARLIEST_MAX_FACTOR = 4.0  # the free-final-time fallback looks up to this many times the time left


class ReplanStatus(StrEnum):
    """What a re-plan did."""

    REPLAN = "replan"  # re-solved to the goal at its deadline
    FREE_TF = "free_tf"  # the deadline could not be met: re-solved with the best final time (the deadline moved)
    HOLD = "hold"  # no plan found: the current plan is kept
    KEEP = "keep"  # a fast re-plan between SCvx re-plans crossed a keep-out: the plan in force is kept
    IDLE = "idle"  # past the floor, waiting for a goal change: the rows of the plan in force (not a re-plan)


@dataclass(frozen=True)
class Takeover:
    """A computed re-plan, ready to be flown from step ``k_apply``.

    Attributes
    ----------
    k_estimate, k_apply : int
        The step of the estimate it started from, and the step its rows start.
    seg : Segment
        Reference rows and TVLQR gains of steps ``k_apply .. seg.k1 - 1``.
    plan : Plan or None
        The new plan (its times from ``t_start``), None when holding.
    t_start : float
        Flight time of the plan's ``t = 0`` [s].
    event : dict
        JSON-ready record of the re-plan (``replans.jsonl``).
    """

    k_estimate: int
    k_apply: int
    seg: Segment
    plan: Plan | None
    t_start: float
    event: dict


class PlanFlat:
    """The flat outputs (position, velocity, acceleration) of a plan started at flight time ``t0``.

    Before ``t0`` the plan is continued backward by its first interval's cubic (same position, velocity,
    acceleration and jerk at ``t0``), so reference rows near the take-over are computed on one smooth curve;
    after the plan's ``t_f`` it coasts at its final velocity (at rest at the goal), as :meth:`Plan.sample`.
    """

    def __init__(self, plan: Plan, t0: float) -> None:
        self.plan, self.t0 = plan, float(t0)
        p, v, a, j = plan.sample(np.zeros(1))
        self._p0, self._v0, self._a0, self._j0 = p[0], v[0], a[0], j[0]

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n, 3) position [m], velocity [m/s] and acceleration [m/s²] at flight times ``t`` [s], world frame."""
        tau = np.asarray(t, dtype=float) - self.t0
        p, v, a, _ = self.plan.sample(tau)
        before = tau < 0
        if np.any(before):
            s = tau[before][:, None]
            p[before] = self._p0 + self._v0 * s + self._a0 * s**2 / 2 + self._j0 * s**3 / 6
            v[before] = self._v0 + self._a0 * s + self._j0 * s**2 / 2
            a[before] = self._a0 + self._j0 * s
        return p, v, a


def estimate_thrust_acc(plant: Plant, x_hat: np.ndarray, u_last: np.ndarray) -> np.ndarray:
    """``T/m + g`` [m/s², world] of the thrust the estimate says the vehicle produces.

    The body force of the actuators (their estimated activations where lagged, else the last command; the
    airframe's wrench map) rotated by the estimated attitude. Rotor drag and the fluid model are not in it: the
    plan's thrust is the rotors'.
    """
    qa = plant.qpos_adr
    force = plant.wrench_map[:3] @ plant.ctrl_force(x_hat, u_last) + plant.wrench_bias[:3]
    R = rotation_matrix(x_hat[qa + 3 : qa + 7] / np.linalg.norm(x_hat[qa + 3 : qa + 7]))
    return R @ force / plant.mass + plant.gravity


class InFlightGuidance:
    """Re-plans a plan flight from the estimate at ``guidance.replan_hz`` (module docstring).

    Parameters
    ----------
    plant : Plant
        The controller's model.
    cfg : ScenarioConfig
        The flight (``guidance`` section; ``lqr`` for the gains).
    source : ReferenceSource
        The flight's reference source (its grid; re-plans get their own copies).
    plan : Plan
        The plan flown from take-off (``t = 0`` at take-off): its goal, final velocity and ``t_f`` are the
        mission's.
    limits : Limits
        The limits re-plans respect (:meth:`Limits.for_flight`, as the first plan's).
    nsub : int
        Physics steps per control step.
    """

    def __init__(self, plant: Plant, cfg: ScenarioConfig, source: ReferenceSource, plan: Plan, limits: Limits,
                 nsub: int) -> None:  # fmt: skip
        g = cfg.guidance
        if g.replan_hz <= 0:
            raise GuidanceError("in-flight guidance needs guidance.replan_hz > 0")
        self.plant, self.cfg, self.nsub = plant, cfg, nsub
        self.dt = source.dt
        self.n = source.n
        self.period = max(1, int(round(1.0 / (g.replan_hz * self.dt))))
        self.latency = self.period if g.replan_latency_s < 0 else int(round(g.replan_latency_s / self.dt))
        self.floor_s = float(g.replan_floor_s)
        self.thrust_from_estimate = g.replan_thrust == "estimate"
        self.limits = limits
        # The mission, as planned at take-off (each flight starts from it).
        self.plan0, self.t_goal0 = plan, float(plan.tf)
        self.goal0, self.vf0 = np.array(plan.r[-1], dtype=float), np.array(plan.v[-1], dtype=float)
        # Keep-out zones of the world: every re-plan is then SCvx around them as seen at the estimate's time.
        from quadmj.guidance.obstacles import parse_obstacle

        self._cfg_obstacles = tuple(parse_obstacle(o) for o in g.obstacles)
        self.scvx_every = max(1, int(round(g.replan_hz / g.scvx_hz)))  # SCvx at every n-th re-plan around keep-outs
        # The solvers, built once and shared by the flights of a setup (a sweep's seeds).
        self.replanner = Replanner(limits, nodes=g.replan_nodes, objective=plan.objective, warm=True)
        self.nodes = int(g.replan_nodes)
        self.h0 = float(plan.tf) / plan.nodes  # the first plan's knot spacing [s]: re-plans keep at least it
        self._replanners = {self.nodes: self.replanner}
        # Re-plans compute their rows on their own source (own MjData: they run on the worker thread).
        self._flat0 = source.flat
        self.zone_planners = ZonePlanners(limits, plan.objective, self.h0)
        if self._cfg_obstacles:  # the SCvx subproblems the flight can meet, built now rather than in flight
            from quadmj.guidance.obstacles import planner_zone

            zones = tuple(planner_zone(o, 0.0, 0.0, g.keepout_margin) for o in self._cfg_obstacles)
            self.zone_planners.prebuild(zones, self.t_goal0)
        # The window's tail beyond the flown rows feeds only gains: its limits are not checked, and every row is
        # exact (a right halo shortened by the tail would linearize garbage rows after a moved goal: negative
        # rotor commands at the window's end, no stabilizing terminal cost).
        self.w_steps = max(1, int(round(g.replan_window_s / self.dt)))
        self.lin_every = g.replan_lin_every
        self._begin(source)

    def _begin(self, source: ReferenceSource) -> None:
        """Every field of one flight's re-planning, from the mission as planned (the constructor's and :meth:`fresh`'s).

        ``source``: the flight's reference source; the re-plans' rows come from a copy with its own MuJoCo data.
        """
        self.goal, self.vf, self.t_goal = self.goal0.copy(), self.vf0.copy(), self.t_goal0  # t_goal: the deadline
        self.plan, self.t_plan = self.plan0, 0.0  # the plan in force and its start [s, flight time]
        # A moved goal: guidance.goal_change_* (at a flight time) or request_goal (a viewer's drag, any thread).
        self._lock = threading.Lock()
        self._pending: tuple[np.ndarray, float | None] | None = None
        self.goal_changes = 0
        self._scheduled_done = False
        self.interactive = False  # a viewer may move the goal: re-planning never ends before the flight
        self.idle_ticks = 0
        self.world_obstacles = self._cfg_obstacles  # plus those placed in flight (request_zones)
        self.placed_zones: tuple = ()
        self.zone_history: list[tuple[int, tuple]] = []  # (step taken, the zones placed then), in order
        self._pending_zones = None
        self._zones: tuple = ()  # the planner's zones of the last job (as seen then, widened by the margin)
        self._zone_jobs = 0  # re-plans flown around keep-outs (every scvx_every-th is SCvx)
        self._scvx_due = True  # the next re-plan around keep-outs is SCvx (the zones or the goal changed)
        self._blocked = False  # a fast re-plan since the last SCvx one met a keep-out
        self.source = source.replaced(self._flat(self.plan0, 0.0), own_data=True, unchecked_tail=self.w_steps)
        self.window = GainWindow(self.plant, self.source, self.cfg.lqr, self.nsub, self.w_steps,
                                 lin_every=self.lin_every, rho_every=self.period)  # fmt: skip
        self.active = True
        self.next_submit = self.period  # the first re-plan one period after take-off
        self.events: list[dict] = []
        self.job_ms: list[float] = []
        self.solve_ms: list[float] = []
        self.wait_s = 0.0
        self._future: Future | None = None
        self._inline: Takeover | None = None
        self.k_apply: int | None = None
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="quadmj-replan") if self.latency > 0 else None

    @classmethod
    def for_flight(cls, plant: Plant, cfg: ScenarioConfig, source: ReferenceSource, plan: object | None,
                   nsub: int) -> InFlightGuidance:  # fmt: skip
        """The re-planner of a plan flight (``guidance.replan_hz > 0``), or a ConfigError saying why not."""
        from quadmj.config import ReferenceKind
        from quadmj.errors import ConfigError

        if cfg.reference.kind != ReferenceKind.PLAN or not isinstance(plan, Plan):
            raise ConfigError("guidance.replan_hz > 0 re-plans a convex plan in flight: fly it with quadmj fly convex")
        if plan.objective not in ("energy", "fuel"):
            raise ConfigError(f"guidance.replan_hz re-plans energy and fuel plans, not {plan.objective!r}")
        if getattr(plan, "obstacles", None) and not cfg.guidance.obstacles:
            raise ConfigError("guidance.replan_hz: the plan avoids keep-out zones; name them in guidance.obstacles so "
                              "that re-plans avoid them too")  # fmt: skip
        return cls(plant, cfg, source, plan, Limits.for_flight(plant), nsub)

    def fresh(self) -> InFlightGuidance:
        """A re-planner for a new flight of the same setup (a sweep's next seed).

        The built solvers are shared (their warm starts cleared, so every flight's re-plans are the same
        function of its estimates); every field of the flight is new (:meth:`_begin`).
        """
        out = copy.copy(self)
        for rp in self._replanners.values():
            rp._last_x.clear()
        out._begin(self.source)
        return out

    # -- what the loop asks ------------------------------------------------------------------------

    def _flat(self, plan: Plan, t0: float) -> FlatOutputs:
        f = self._flat0
        return FlatOutputs(fn=PlanFlat(plan, t0), kind=f.kind, params=f.params, yaw_policy=f.yaw_policy, yaw=f.yaw)

    def next_stop(self, k: int) -> int | None:
        """The next step at or after ``k`` where the loop must call :meth:`at_step` (None: none left)."""
        steps = []
        if self.k_apply is not None:
            steps.append(self.k_apply)
        if self.active:
            steps.append(self.next_submit)
        steps = [s for s in steps if s >= k]
        return min(steps) if steps else None

    def at_step(self, k: int, x_hat: np.ndarray, u_last: np.ndarray, x_ref: np.ndarray) -> tuple[Takeover | None, bool]:
        """At a stop: collect the re-plan due now, then start the next one (or end re-planning).

        ``x_hat`` is the estimate at step ``k`` (the prior before its measurement), ``u_last`` the last command,
        ``x_ref`` the reference row of step ``k`` (full states).

        Returns
        -------
        takeover : Takeover or None
            The re-plan to fly from step ``k`` (its rows ``k .. takeover.seg.k1 - 1``).
        done : bool
            True once re-planning is over (no re-plan pending or due): the rows after the last take-over's
            follow the plan in force (:meth:`rest`).
        """
        out = None
        if self.k_apply is not None and k == self.k_apply:
            out = self._collect()
        if out is not None:  # the reference row of step k is the take-over's first (the caller's is the old one)
            x_ref = out.seg.ref.state[0]
        if self.active and k == self.next_submit:
            moved = self._take_goal(k)
            self._take_zones(k)
            idle = self.t_goal - (k + self.latency) * self.dt < self.floor_s
            if k + self.latency >= self.n or (idle and not self._may_move(k)):
                self.active = False
            else:
                self.next_submit = k + self.period
                self._submit(k, *(np.array(a, dtype=float) for a in (x_hat, u_last, x_ref)), idle=idle and not moved)
                if self.latency == 0:
                    out = self._collect()  # at once (a collect and a submit never share a step otherwise)
        return out, (not self.active and self.k_apply is None)

    def request_goal(self, goal: np.ndarray, tf: float | None = None) -> None:
        """Move the goal (thread-safe; a viewer's drag): the next re-plan flies to ``goal`` [m, world].

        ``tf`` [s] is the time allowed from that re-plan's take-over (None: ``guidance.goal_change_tf``); when the
        vehicle cannot make it, the free-final-time fallback finds the earliest time it can.
        """
        g = np.asarray(goal, dtype=float).reshape(3)
        if not np.all(np.isfinite(g)):
            raise GuidanceError(f"a goal must be finite, got {g.tolist()}")
        if tf is not None and not (math.isfinite(tf) and tf > 0):
            raise GuidanceError(f"a goal's time must be > 0 s, got {tf!r}")
        with self._lock:
            self._pending = (g, tf)

    def request_zones(self, zones) -> None:
        """Keep-out zones placed in flight (thread-safe; a viewer's).

        With the config's, they are what the next re-plans avoid (by SCvx; each a
        :class:`~quadmj.guidance.obstacles.Sphere`, ``Cylinder`` or ``MovingSphere``). Each call replaces the zones
        of the last (an empty sequence removes them).
        """
        from quadmj.guidance.obstacles import Cylinder, MovingSphere, Sphere

        zs = tuple(zones)
        bad = [z for z in zs if not isinstance(z, Sphere | Cylinder | MovingSphere)]
        if bad:
            raise GuidanceError(f"a keep-out zone must be a Sphere, Cylinder or MovingSphere, got {bad[0]!r}")
        with self._lock:
            self._pending_zones = zs

    def _take_zones(self, k: int) -> None:
        with self._lock:
            zs, self._pending_zones = self._pending_zones, None
        if zs is not None:
            self._scvx_due = True
            self.placed_zones = zs
            self.world_obstacles = self._cfg_obstacles + zs
            self.zone_history.append((k, zs))

    def placed_intervals(self, n_rows: int) -> list[tuple[object, int, int]]:
        """Zones placed in flight and the steps they were in force, ``(zone, k_from, k_to)`` (``k_to`` excluded).

        From the step a placement was taken (the vehicle may have been where a zone is put before it was put)
        until the next placement replaced it, or the flight's end (``n_rows``).
        """
        out = []
        for i, (k, zs) in enumerate(self.zone_history):
            k_to = self.zone_history[i + 1][0] if i + 1 < len(self.zone_history) else n_rows
            out += [(z, k, min(k_to, n_rows)) for z in zs if k < n_rows]
        return out

    def _may_move(self, k: int) -> bool:
        """Whether the goal may still move (keep ticking past the floor)."""
        with self._lock:
            if self._pending is not None:
                return True
        if self.interactive:
            return True
        gd = self.cfg.guidance
        return not self._scheduled_done and gd.goal_change_time >= 0 and k * self.dt < gd.goal_change_time

    def _take_goal(self, k: int) -> bool:
        """Apply a pending goal change at the submit of step ``k`` (the job reads the goal and deadline)."""
        gd = self.cfg.guidance
        with self._lock:
            pend, self._pending = self._pending, None
        if not self._scheduled_done and 0 <= gd.goal_change_time <= k * self.dt:
            self._scheduled_done = True
            if pend is None:  # a viewer's request at the same tick wins
                pend = (np.array(gd.goal_change, dtype=float), None)
        if pend is None:
            return False
        goal, tf = pend
        self.goal = goal
        self.vf = np.zeros(3)  # hover at the moved goal
        self.t_goal = (k + self.latency) * self.dt + (gd.goal_change_tf if tf is None else float(tf))
        self.goal_changes += 1
        self._scvx_due = True
        return True

    def close(self) -> None:
        """Stop the worker (idempotent)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    # -- a re-plan ---------------------------------------------------------------------------------

    def _submit(self, k: int, x_hat: np.ndarray, u_last: np.ndarray, x_ref: np.ndarray, idle: bool = False) -> None:
        self.k_apply = k + self.latency
        job = self._idle_job if idle else self._job
        if self._pool is None:
            self._inline = job(k, x_hat, u_last, x_ref)
        else:
            self._future = self._pool.submit(job, k, x_hat, u_last, x_ref)

    def _collect(self) -> Takeover:
        if self._pool is None:
            out = self._inline
        else:
            tic = time.perf_counter()
            out = self._future.result()  # re-raises the job's exception in the loop's thread
            self.wait_s += time.perf_counter() - tic
            self._future = None
        self._inline = None
        self.k_apply = None
        # The take-over: from now on this is the plan in force (the next job continues its jerk).
        if out.plan is not None:
            self.plan, self.t_plan = out.plan, out.t_start
        if out.event["status"] == ReplanStatus.IDLE.value:
            self.idle_ticks += 1
            return out
        self.events.append(out.event)
        self.job_ms.append(out.event["job_ms"])
        if out.event.get("solve_ms") is not None:
            self.solve_ms.append(out.event["solve_ms"])
        return out

    def _job(self, k: int, x_hat: np.ndarray, u_last: np.ndarray, x_ref: np.ndarray) -> Takeover:
        tic = time.perf_counter()
        p, lim = self.plant, self.limits
        qa, nq, da = p.qpos_adr, p.model.nq, p.dof_adr
        t, k_apply = k * self.dt, k + self.latency
        t_a = k_apply * self.dt  # the new plan's t = 0: the step it takes over
        # Where the vehicle will be when the plan takes over: the plan in force there, plus the estimate's
        # deviation from the reference now (held over the latency; with latency 0, the estimate itself).
        ps, vs, accs, js = self.plan.sample(np.array([t - self.t_plan, t_a - self.t_plan]))
        a_now, pa, va, aa, ja = accs[:1], ps[1], vs[1], accs[1], js[1]
        dp = x_hat[qa : qa + 3] - x_ref[qa : qa + 3]
        dv = x_hat[nq + da : nq + da + 3] - x_ref[nq + da : nq + da + 3]  # free joint: world-frame velocity
        r0, v0 = pa + dp, va + dv
        j0 = ja if t_a - self.t_plan < self.plan.tf else np.zeros(3)
        a_est = estimate_thrust_acc(p, x_hat, u_last)
        # The thrust the new plan starts from: the plan in force's at the take-over (the feed-forward then
        # commanded), or, with guidance.replan_thrust = "estimate", the estimate's now (feedback included)
        # carried over the latency by the plan's change.
        a_start = (a_est + (aa - a_now[0])) if self.thrust_from_estimate else aa
        a0, projected = lim.into_cone(a_start)
        tf_left = self.t_goal - t_a
        event: dict = {"t": t, "k": k, "k_apply": k_apply, "t_apply": t_a, "start": r0.tolist(), "v0": v0.tolist(),
                       "a0": a0.tolist(), "a0_projected": projected, "a_est": a_est.tolist(),
                       "deviation_m": float(np.linalg.norm(dp)), "goal": self.goal.tolist(),
                       "tf_left": tf_left}  # fmt: skip
        plan, status, solver, reason, iters, solve_ms = None, ReplanStatus.REPLAN, "", "", 0, None
        new_goal_t = None
        rp_n = self._replanner_for(tf_left)
        t1 = time.perf_counter()
        if self.world_obstacles:
            from quadmj.guidance.obstacles import planner_zone

            margin = self.cfg.guidance.keepout_margin
            self._zones = tuple(planner_zone(o, t, t_a, margin) for o in self.world_obstacles)
            tick = self._scvx_due or self._zone_jobs % self.scvx_every == 0  # SCvx's turn, if the fast one fails
            self._zone_jobs += 1
            if self._blocked and not tick:  # the last fast re-plan met a keep-out: so would this one, most likely
                status, solver = ReplanStatus.KEEP, ""
                reason = "the last fast re-plan met a keep-out: the plan in force is kept until SCvx's next turn"
            else:  # the fast re-plan first: when it clears every zone it is the optimum SCvx would converge to
                plan, status, solver, reason, iters, new_goal_t = self._convex_job(rp_n, t_a, r0, v0, a0, j0, tf_left)
                plan, status, reason = self._clear_or_keep(plan, status, reason)
                self._blocked = plan is None
                keep = None if self._scvx_due or plan is not None or not tick else in_force_clears(  # still serves
                    self.plan, self.t_plan, t_a, self.world_obstacles, t, margin, event["deviation_m"])
                if keep is not None:
                    status, solver, reason = ReplanStatus.KEEP, "", "; ".join(r for r in (reason, keep) if r)
                elif plan is None and tick:
                    fast_reason = reason
                    plan, status, solver, reason, iters, new_goal_t = self._scvx_job(t_a, r0, v0, a0, j0, tf_left)
                    reason = "; ".join(r for r in (fast_reason, reason) if r)
                    self._blocked = False
                if tick:
                    self._scvx_due = plan is None and keep is None  # a hold tries again at the next re-plan
            event["zones"] = [z.to_dict() for z in self._zones]
        else:
            plan, status, solver, reason, iters, new_goal_t = self._convex_job(rp_n, t_a, r0, v0, a0, j0, tf_left)
        solve_ms = (time.perf_counter() - t1) * 1e3
        event["nodes"] = plan.nodes if plan is not None else (None if self.world_obstacles else rp_n.nodes)
        k_end = min(self.n, k_apply + self.period)
        t2 = time.perf_counter()
        seg = None
        if plan is not None:
            in_force = self.window.source
            self.window.replace(k_apply, self.source.replaced(self._flat(plan, t_a)))
            try:
                seg = self.window.segment(k_apply, k_end)
            except InfeasibleReference as exc:  # the airframe cannot fly the new plan's rows: keep the old plan
                status, plan = ReplanStatus.HOLD, None
                reason = (reason + "; " if reason else "") + f"new plan's reference refused: {exc}"
                self.window.replace(k_apply, in_force)
        if seg is None:
            seg = self.window.segment(k_apply, k_end)  # holding: along the plan in force
        elif new_goal_t is not None:
            self.t_goal = new_goal_t
        event["gains_ms"] = (time.perf_counter() - t2) * 1e3
        event.update(status=status.value, solver=solver, reason=reason, iterations=iters, solve_ms=solve_ms,
                     t_goal=self.t_goal, tf=None if plan is None else float(plan.tf),
                     job_ms=(time.perf_counter() - tic) * 1e3)  # fmt: skip
        return Takeover(k, k_apply, seg, plan, t_a, event)

    def _convex_job(self, rp_n: Replanner, t_a: float, r0, v0, a0, j0, tf_left: float):
        """The fast convex re-plan, its fallbacks (earliest t_f, Clarabel) or a hold.

        Returns (plan or None, status, solver, reason, iterations, the new deadline or None).
        """
        plan, status, solver, reason, iters, new_goal_t = None, ReplanStatus.REPLAN, "", "", 0, None
        try:  # the fast path at the deadline
            rp = rp_n.solve(r0, v0, a0, self.goal, tf_left, self.vf, j0=j0, warm_start=True, fallback=False)
            plan, solver, iters = rp.plan, rp.solver.value, rp.iterations
        except GuidanceError as exc:
            reason = f"{type(exc).__name__}: {exc}"
            plan = self._earliest(rp_n, r0, v0, a0, j0, tf_left)  # free final time, fast path
            if plan is not None:
                status, solver = ReplanStatus.FREE_TF, "free_tf"
                new_goal_t = t_a + float(plan.tf)  # the deadline moves to the earliest reachable one
            else:  # last: cvxpy + Clarabel at the deadline (a limit the fast problem screens out may be active)
                try:
                    rp = self.replanner.solve(r0, v0, a0, self.goal, tf_left, self.vf, j0=j0, explain=False)
                    plan, solver, iters = rp.plan, rp.solver.value, rp.iterations
                except GuidanceError as exc2:
                    status = ReplanStatus.HOLD
                    reason += (f"; no plan with t_f up to {EARLIEST_MAX_FACTOR:g}x the time left; Clarabel: "
                               f"{type(exc2).__name__}: {exc2}")  # fmt: skip
        return plan, status, solver, reason, iters, new_goal_t

    def _clear_or_keep(self, plan: Plan | None, status: ReplanStatus, reason: str):
        """A fast re-plan around keep-outs: flown when its path clears every zone (``self._zones``), else kept out.

        Returns (plan or None, status, reason).
        """
        why = None if plan is None else blocked_by(plan, self._zones)
        if why is None:
            return plan, status, reason
        return None, ReplanStatus.KEEP, (reason + "; " if reason else "") + why

    def _scvx_job(self, t_a: float, r0, v0, a0, j0, tf_left: float):
        """SCvx around the keep-outs of the last job (``self._zones``), warm-started from the plan in force.

        :meth:`ZonePlanners.solve`: a moving sphere is predicted at its velocity; when the deadline cannot be met,
        at 1.25x and 1.5x the time left (the deadline moves), else a hold. Returns as :meth:`_convex_job`.
        """
        guess = self.plan if self.t_plan + self.plan.tf >= t_a + 1e-9 else None
        plan, factor, reason, iters = self.zone_planners.solve(self._zones, r0, v0, a0, j0, self.goal, self.vf,
                                                                tf_left, guess)  # fmt: skip
        if plan is None:
            return None, ReplanStatus.HOLD, "scvx", reason, 0, None
        if factor == 1.0:
            return plan, ReplanStatus.REPLAN, "scvx", reason, iters, None
        return plan, ReplanStatus.FREE_TF, "scvx", reason, iters, t_a + float(plan.tf)

    def _idle_job(self, k: int, x_hat: np.ndarray, u_last: np.ndarray, x_ref: np.ndarray) -> Takeover:
        """Past the floor while the goal may still move: the next period's rows along the plan in force."""
        tic = time.perf_counter()
        k_apply = k + self.latency
        seg = self.window.segment(k_apply, min(self.n, k_apply + self.period))
        event = {"t": k * self.dt, "k": k, "k_apply": k_apply, "status": ReplanStatus.IDLE.value,
                 "job_ms": (time.perf_counter() - tic) * 1e3}  # fmt: skip
        return Takeover(k, k_apply, seg, None, k_apply * self.dt, event)

    def _replanner_for(self, tf_left: float) -> Replanner:
        """The re-planner whose knots are no closer than the first plan's (fewer knots as the horizon shrinks).

        With a bounded thrust change the plan's thrust may bend by ``snap_max h`` at each knot: on finer knots a
        plan that was feasible on the first plan's grid can become infeasible (measured: the first plan's own
        tail, re-solved on 50 knots with 1 s to go). Re-planners of fewer knots are built on first use (cheap:
        no cvxpy); the Clarabel fallback is the full one's.
        """
        n = knots_for(tf_left, self.h0, self.nodes)
        rp = self._replanners.get(n)
        if rp is None:
            rp = self._replanners[n] = Replanner(self.limits, nodes=n, objective=self.replanner.objective, warm=False)
        return rp

    def _earliest(self, rp: Replanner, r0, v0, a0, j0, tf_left: float) -> Plan | None:
        """The plan of the earliest feasible final time above ``tf_left`` (free final time, fast path only).

        A ladder ``tf_left * 1.25^i`` finds a feasible ``t_f``, then bisection between it and the last infeasible
        one to 2 % (about 8 solves of ~1 ms). The earliest, not the energy optimum: the deadline moves as little
        as the vehicle allows.
        """
        lo, hi, best = max(tf_left, self.floor_s), None, None
        f, f_max = lo, EARLIEST_MAX_FACTOR * lo
        while f < f_max:
            f = min(1.25 * f, f_max)
            try:
                best = rp.solve(r0, v0, a0, self.goal, f, self.vf, j0=j0, fallback=False).plan
                hi = f
                break
            except GuidanceError:
                lo = f
        if best is None:
            return None
        while hi - lo > 0.02 * hi:
            mid = 0.5 * (lo + hi)
            try:
                best = rp.solve(r0, v0, a0, self.goal, mid, self.vf, j0=j0, fallback=False).plan
                hi = mid
            except GuidanceError:
                lo = mid
        return best

    def flat_in_force(self) -> FlatOutputs:
        """The flat outputs of the plan in force (flight time)."""
        return self._flat(self.plan, self.t_plan)

    def rest(self, k0: int, k1: int) -> Segment:
        """Rows and gains of ``k0 .. k1-1`` along the plan in force (after the last re-plan), in the caller's thread."""
        return self.window.segment(k0, k1)

    def metrics(self) -> dict:
        """``replans`` (re-plans flown), their outcomes and times [ms]."""
        st = [e["status"] for e in self.events]
        job = np.array(self.job_ms) if self.job_ms else np.zeros(0)
        sol = np.array(self.solve_ms) if self.solve_ms else np.zeros(0)
        return {
            "replans": len(self.events),
            "replan_free_tf": st.count(ReplanStatus.FREE_TF.value),
            "replan_holds": st.count(ReplanStatus.HOLD.value),
            "replan_kept": st.count(ReplanStatus.KEEP.value),
            "replan_scvx": sum(1 for e in self.events if e.get("solver") == "scvx"),
            "replan_fallback_clarabel": sum(1 for e in self.events if e.get("solver") == "clarabel"),
            "replan_ms_max": float(job.max()) if len(job) else None,
            "replan_ms_median": float(np.median(job)) if len(job) else None,
            "replan_solve_ms_max": float(sol.max()) if len(sol) else None,
            "replan_solve_ms_median": float(np.median(sol)) if len(sol) else None,
            "replan_wait_s": self.wait_s,
            "replan_hz": self.cfg.guidance.replan_hz,
            "replan_latency_s": self.latency * self.dt,
            "goal_deadline_s": self.t_goal,
            "goal_changes": self.goal_changes,
        }


GOAL_CHECK_S = 0.5  # goal_err_m: distance from the goal this long after the plan's deadline [s]


def goal_metrics(plan: Plan, guide: InFlightGuidance | None, dt: float, pos: np.ndarray, n_rows: int) -> dict:
    """``goal_err_m``: the true position's distance from the goal at its deadline + :data:`GOAL_CHECK_S`.

    The goal and deadline are the plan's, or the re-planner's at the end (a moved goal, a moved deadline);
    ``pos`` (N, 3) the true positions [m] of the flown steps (``n_rows`` of them), ``dt`` the control step [s].
    """
    goal = np.asarray(plan.r[-1] if guide is None else guide.goal, dtype=float)
    deadline = float(guide.t_goal if guide is not None else plan.tf)
    k = int(round((deadline + GOAL_CHECK_S) / dt))
    err = float(np.linalg.norm(pos[k] - goal)) if k < n_rows and np.all(np.isfinite(pos[k])) else None
    final = float(np.linalg.norm(pos[n_rows - 1] - goal)) if n_rows else None
    return {"goal_err_m": err, "goal_check_s": deadline + GOAL_CHECK_S, "final_goal_err_m": final}


def log_takeover(to: Takeover, log, observers) -> None:
    """A take-over to ``replans.jsonl`` and to the observers that listen.

    ``log``: an open text file or None (the line holds the plan); observers get ``replan(event, plan, t_start)``.
    """
    import json

    ev = to.event
    if log is not None:
        rec = {**ev, "plan": to.plan.to_dict() if to.plan is not None else None}
        log.write(json.dumps(rec, default=float) + "\n")
        log.flush()
    for ob in observers:
        fn = getattr(ob, "replan", None)
        if fn is not None:
            fn(ev, to.plan, to.t_start)
