"""``quadmj fly convex`` and ``quadmj compare``: convex guidance flown end to end by the LQG in MuJoCo.

The seed planned a convex path but "had trouble getting [it] to the time resolution required by the
model". Here a plan is a :class:`quadmj.guidance.Plan` whose ``sample(t)`` reconstructs position,
velocity and acceleration exactly from the hold the solver assumed, so the reference is sampled at the
controller's 500 Hz with no interpolation of states; flatness and ``mj_inverse`` turn its thrust vector
into attitude and rotor commands (:mod:`quadmj.reference`).

Plans to be flown use :meth:`Limits.for_flight`: 90 % of the thrust (the rest is for feedback), a thrust
floor, and bounds on the thrust rate and its change derived from the airframe's body-rate and torque
authority — without them the energy and fuel optima are bang-bang in thrust direction, which a
quadrotor can only follow by rotating instantly.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from quadmj import api, signals
from quadmj.cli.flight import REQUEST_KEYS, check_viewer, printer, request_options
from quadmj.cli.options import add_flight_options, parse_vec3
from quadmj.errors import ConfigError, InfeasibleReference
from quadmj.flight.rundir import fly_config
from quadmj.flight.setup import FlightRequest, Resolved, check, load_plant, resolve
from quadmj.guidance.planner import FLIGHT_OBJECTIVES, flight_plan
from quadmj.plant import Plant
from quadmj.runlog import RunDir, check_out_dir, default_runs_dir, dumps, git_commit, versions

__all__ = ["register", "fly_convex", "run_compare", "flight_plan", "plan_request"]

DEFAULT_START = "0,0,1"
DEFAULT_GOAL = "9.2,0,1"
DEFAULT_TF = 3.0
COMPARED = ("energy", "fuel", "minsnap")  # quadmj compare's plans, each in its own run directory


def _vec(name: str, text: str | None, default: str) -> np.ndarray:
    return parse_vec3(name, text if text is not None else default)


def plan_request(args: argparse.Namespace, tf: float, label: str, command: str) -> Resolved:
    """A plan flight's request from the shared flight options, resolved and checked (before any plan is solved).

    The flight lasts ``tf + --hold`` seconds, its metrics cover all of it, its reference is the plan;
    ``--obstacle`` zones are the world's keep-outs (for re-plans and the clearance metric).
    """
    opts = request_options(args)
    req = FlightRequest(plan_tf=tf, hold=getattr(args, "hold", None), obstacles=tuple(getattr(args, "obstacle", ())),
                        replan=getattr(args, "replan", None), name=label,
                        **{k: opts[k] for k in REQUEST_KEYS})  # fmt: skip
    return resolve(req, command)


def _seed_fuel_hint(label: str, exc: InfeasibleReference) -> InfeasibleReference:
    hint = ""
    if label.endswith("seed-fuel"):
        hint = (" — the seed's Problem 4 has no thrust-rate limit, so its bang-bang thrust cannot be flown "
                "by rotating a quadrotor; plan with --objective energy or fuel")  # fmt: skip
    return InfeasibleReference(f"{label}: {exc}{hint}")


def fly_convex(args: argparse.Namespace) -> int:
    """Plan (energy / fuel / seed-fuel, keep-outs by SCvx) and fly it (:func:`quadmj.fly`); print error and energy.

    With ``--viewer viser`` or ``rerun`` the flight streams live, paced to real time × ``--speed``, with
    the plan's path and its thrust quivers in the scene; then, unless ``--no-linger``, the viewer keeps
    serving (viser replays the run) until Ctrl-C. ``--fault SPEC`` flies the plan with a fault (as ``quadmj fly``).
    """
    check_viewer(args)  # before planning: a bad host or port is one line, never a hang
    if args.show_config:
        raise ConfigError("--show-config prints a scenario's config; quadmj fly convex builds its own from the plan")
    check_out_dir(args.out)
    start = _vec("start", args.start, DEFAULT_START)
    goal = _vec("goal", args.goal, DEFAULT_GOAL)
    tf = args.tf if args.tf is not None else DEFAULT_TF
    objective = args.objective if args.objective is not None else "energy"  # an empty --objective is refused
    if objective not in FLIGHT_OBJECTIVES:
        raise ConfigError(f"--objective {objective!r}: choose energy, fuel, seed-fuel or minsnap")
    if args.replan is not None:
        if not (math.isfinite(args.replan) and args.replan > 0):
            raise ConfigError(f"--replan must be a rate > 0 Hz, got {args.replan:g}")
        if objective not in ("energy", "fuel"):
            raise ConfigError(f"--replan re-plans energy and fuel plans (--objective {objective} is flown as planned)")
    label = f"convex-{objective}"
    # The flight's config is refused before the plan is solved, and the plan is made for the airframe flown.
    res = plan_request(args, tf, label, "quadmj fly convex")
    plant = load_plant(res.cfg)
    check(plant, res.cfg)
    plan = flight_plan(plant, start, goal, tf, objective, args.obstacle, res.cfg.guidance.keepout_margin)
    dist = float(np.linalg.norm(goal - start))

    def head(run) -> str | None:  # the plan's line; a scenario picked in the viewer afterwards has its own
        return _plan_line(plan, objective, dist, tf) if run.scenario == label else None

    def energies(run) -> list[str]:
        if run.scenario != label:
            return []
        return [f"  planned (open-loop) energy      {_open_loop_energy(plant, plan, tf):.1f} J",
                f"  measured energy during the move {_move_energy(run.path, tf):.1f} J"]  # fmt: skip

    opts = request_options(args)
    try:
        api.fly(plan, hold=args.hold, replan=args.replan, out=args.out, on_flown=printer(head, energies), **opts)
    except InfeasibleReference as exc:
        raise _seed_fuel_hint(label, exc) from None
    return 0


def _plan_line(plan, objective: str, dist: float, tf: float) -> str:
    """One line about the plan flown: knots and solver figures for a convex plan, the polynomial for min-snap."""
    head = f"{objective} plan: {dist:.2f} m in {tf:g} s"
    if objective == "minsnap":
        return f"{head}, minimum-snap polynomial (closed form, no solver; the baseline of quadmj compare)"
    return (f"convex {head}, {plan.nodes} knots ({plan.hold}), solved in {plan.solve_ms:.0f} ms, "
            f"lossless gap {plan.lossless_gap:.2e}")  # fmt: skip


def _open_loop_energy(plant: Plant, plan, tf: float) -> float:
    """Momentum-theory energy of the plan's thrust, split evenly over the rotors [J]."""
    t = np.linspace(0.0, tf, 4001)
    _, _, acc, _ = plan.sample(t)
    thrust = plant.mass * np.linalg.norm(acc - plant.gravity, axis=1)
    per = np.repeat((thrust / plant.n_rotors)[:, None], plant.n_rotors, axis=1)
    p = plant.power(per).sum(axis=1)
    return float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(t)))


def _move_energy(run_dir: Path, tf: float) -> float:
    """Measured rotor energy from t = 0 to t_f [J] (the hold after arrival excluded)."""
    from quadmj.runlog.storage import iter_chunks

    last = 0.0
    for c in iter_chunks(run_dir, names=("t", "energy")):  # the streamed log, one chunk at a time
        t, e = c["t"], c["energy"]
        if len(t) and t[-1] >= tf:
            return float(e[int(np.searchsorted(t, tf))])
        last = float(e[-1]) if len(e) else last
    return last


def run_compare(args: argparse.Namespace) -> int:
    """Fly minimum-energy, minimum-fuel and minimum-snap between the same endpoints with the same LQG.

    With ``--viewer`` the three flights stream one after another to the same viewer (Rerun: one
    recording each); then, unless ``--no-linger``, viser replays the first with a picker of the three.
    """
    from quadmj.viz.live import after_flight, start_viewer

    vopts = check_viewer(args)  # before any work: a bad host or port is one line, never a hang
    tf = args.tf
    check_out_dir(args.out)
    if args.out:
        for objective in COMPARED:
            check_out_dir(Path(args.out) / objective)
    start = _vec("start", args.start, DEFAULT_START)
    goal = _vec("goal", args.goal, DEFAULT_GOAL)
    # The flights' config (and what it asks of the airframe) is refused before any plan or directory exists;
    # the plans are made for the airframe flown (--model or --set run.model).
    flights = {objective: plan_request(args, tf, f"compare-{objective}", "quadmj compare") for objective in COMPARED}
    plant = load_plant(flights["energy"].cfg)
    check(plant, flights["energy"].cfg)
    plans = {objective: flight_plan(plant, start, goal, tf, objective) for objective in COMPARED}
    # The output directory is made once the plans exist: a refused plan leaves nothing behind. It is a run
    # directory of its own (meta.json: kind compare, its status at the end), the three flights inside it.
    rd: RunDir | None = None
    ob = None
    try:
        with signals.deferred():  # claimed and its meta.json written whole (a signal is raised inside the try)
            rd = RunDir.at(Path(args.out)) if args.out else RunDir.create(default_runs_dir(), f"compare_{tf:g}s")
            rd.write_meta({"kind": "compare", "start": start.tolist(), "goal": goal.tolist(), "tf": tf,
                           "model": plant.source, "flights": list(COMPARED), "versions": versions(),
                           "git_commit": git_commit()})  # fmt: skip
        out = rd.path
        ob = start_viewer(vopts, scenarios=[])
        finish = None if args.no_rrd else api._write_recording
        observers = [ob] if ob else []
        results = {}
        for objective, plan in plans.items():
            try:
                results[objective] = fly_config(flights[objective].cfg, str(out / objective), observers, plan=plan,
                                                finish=finish, recording=finish is not None)  # fmt: skip
            except InfeasibleReference as exc:
                raise _seed_fuel_hint(f"compare-{objective}", exc) from None
        rows = _rows(plans, results, plant, tf)
        _write_compare(out, rows, start, goal, tf, plant)
        with signals.deferred():
            rd.set_status("ok")
    except BaseException as exc:
        if ob is not None:
            ob.close()
        if rd is not None:
            with signals.deferred():  # a signal after an error waits for its status
                rd.finish_error(exc, {})
        raise
    after_flight(vopts, ob, results["energy"].run_dir.path)
    return 0


def _rows(plans: dict, results: dict, plant: Plant, tf: float) -> list[dict]:
    """compare.json's rows: each plan's planned and measured energy and its tracking."""
    rows = []
    for objective, plan in plans.items():
        res = results[objective]
        m = res.metrics
        rows.append({
            "objective": objective,
            "planned_energy_J": _open_loop_energy(plant, plan, tf),
            "measured_energy_J": _move_energy(res.run_dir.path, tf),
            "measured_energy_total_J": m["energy_J"],
            "pos_rmse_m": m["pos_rmse_m"],
            "pos_max_err_m": m["pos_max_err_m"],
            "est_pos_rmse_m": m["est_pos_rmse_m"],
            "status": m["status"],
            "run_dir": str(res.run_dir.path),
        })  # fmt: skip
    return rows


def _write_compare(out: Path, rows: list[dict], start: np.ndarray, goal: np.ndarray, tf: float, plant: Plant) -> None:
    """``compare.json`` and the printed table: each plan's energy against the minimum-snap baseline's."""
    snap = next(r for r in rows if r["objective"] == "minsnap")
    for r in rows:
        # A flight that did not end ok (a rotor lost, a landing) flew another path: its energy is not compared.
        both = r["status"] == "ok" and snap["status"] == "ok"
        r["energy_vs_minsnap"] = r["measured_energy_J"] / snap["measured_energy_J"] - 1.0 if both else None
        r["planned_vs_minsnap"] = r["planned_energy_J"] / snap["planned_energy_J"] - 1.0
    summary = {
        "start": start.tolist(), "goal": goal.tolist(), "tf": tf, "model": plant.source,
        "distance_m": float(np.linalg.norm(goal - start)), "plans": rows,
    }  # fmt: skip
    (out / "compare.json").write_text(dumps(summary))
    print(f"{summary['distance_m']:.2f} m rest-to-rest in {tf:g} s on {Path(plant.source).name}, same LQG for all:")
    head = f"{'plan':<8} {'planned J':>10} {'measured J':>11} {'vs min-snap':>12} {'RMSE mm':>8} {'max mm':>7}"
    print(f"  {head}  status")
    for r in rows:
        vs = "—" if r["energy_vs_minsnap"] is None else f"{100 * r['energy_vs_minsnap']:+.2f}%"
        print(f"  {r['objective']:<8} {r['planned_energy_J']:>10.2f} {r['measured_energy_J']:>11.2f} "
              f"{vs:>12} {1000 * r['pos_rmse_m']:>8.2f} {1000 * r['pos_max_err_m']:>7.2f}  {r['status']}")  # fmt: skip
    failed = [r["objective"] for r in rows if r["status"] != "ok"]
    if failed:
        print(f"  not compared: {', '.join(failed)} did not end ok (see each flight's metrics.json)")
    print(f"compare.json: {out / 'compare.json'}")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``compare`` subcommand (``fly convex`` is parsed by ``fly``, :mod:`quadmj.cli.fly`)."""
    p = sub.add_parser("compare", help="fly min-energy, min-fuel and min-snap plans with the same LQG; compare.json")
    p.add_argument("--start", default=None, help=f"start X,Y,Z [m] (default {DEFAULT_START})")
    p.add_argument("--goal", default=None, help=f"goal X,Y,Z [m] (default {DEFAULT_GOAL})")
    p.add_argument("--tf", type=float, default=DEFAULT_TF, help=f"move time [s] (default {DEFAULT_TF:g})")
    p.add_argument("--out", default=None, help="output directory (default runs/<time>_compare_<tf>s): meta.json (kind "
                   "compare, with its status), compare.json and a run directory per plan")
    p.add_argument("--no-rrd", action="store_true", help="skip the Rerun recordings")
    add_flight_options(p, refused=("duration",))  # each flight lasts --tf + its hold
    from quadmj.viz.options import add_viewer_options  # the parser is built by the CLI, which ships viz

    add_viewer_options(p, live=True)
    p.set_defaults(func=run_compare)
