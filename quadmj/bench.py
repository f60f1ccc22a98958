"""``quadmj bench``: performance ratios measured in one process and one run.

Timed tests are useless on shared, noisy machines; ratios of two measurements taken side by side in
the same run are not. Keys (``--json``):

- ``loop_us``: median wall time of one control step of the full loop at 500 Hz on helix A — the default EKF (its
  FD Jacobian from ``mjd_transitionFD`` re-used while the estimate moves less than ``ekf.jacobian_tol``, at most
  ``ekf.jacobian_every`` steps), TVLQR, sensors, noise, logging and ``mj_step``;
- ``mujoco_us``: median of the bare MuJoCo work of one step of the every-step filter in the same run: one
  ``mjd_transitionFD`` call as the filter makes it plus two ``mj_step`` (truth and EKF prediction), under the
  loop's conditions (MuJoCo's profiling timer callback off, see :mod:`quadmj.plant.mjc`); taken right before
  and right after the timed flight and averaged; ``mujoco_us_timers_on`` is the same with the
  bindings' default timer callback, for scale;
- ``loop_ratio`` = loop_us / mujoco_us (goal <= 1.3);
- ``mujoco_us_own`` / ``loop_ratio_own``: the MuJoCo work the default loop itself does (two ``mj_step`` and the
  FD call at its measured refresh rate, ``jacobian_refresh_frac``) and the loop against it: what is left to
  cut outside MuJoCo;
- ``rtf`` (goal >= 40): real-time factor of the default loop; ``rtf_jac1`` / ``loop_us_jac1`` and ``rtf_jac10`` /
  ``loop_us_jac10``: the same flight with the Jacobian refreshed at every step / every 10 steps, no re-use test
  (``ekf.jacobian_tol = 0``);
- ``loop_us_16state`` / ``rtf_16state``: the same loop with the seed's 16-state filter (``ekf.disturbance`` and
  ``ekf.imu_bias`` off), beside ``loop_us``'s default 28 states (wrench and IMU biases; goal: within 15 %);
- ``filter_us`` / ``filter_us_16state`` (and ``_latency0``), ``filter_ratio``: one filter step alone, default
  against 16 states (``filter_us_jac1``: the default with the Jacobian at every step), the least of repeated
  interleaved blocks (:func:`bench_filter`; robust where ``loop_us``'s
  flight-to-flight spread is not);
- ``loop_us_latency0`` / ``loop_us_latency20``: the same loop with current motion-capture samples and with 20 ms
  late ones (10 control steps re-propagated per sample; ``loop_us`` is at the default ``sensors.mocap_latency``);
- ``window_us``: the receding-horizon gain window's work per control step (reference rows, MuJoCo
  linearization, the recursion over segment + window, spectral radii), on its worker thread, in wall time
  (``window_cpu_us``: the worker thread's CPU time over the same work, without the waits for the GIL or a core);
  ``window_wait_s`` the time the loop waited for it; ``rtf`` is the whole flight's, waits included;
- ``setup_s_cold``: the set-up of the process's first flight (a 1 s one, flown before the timed flights so that
  loading the compiled code is in none of the keys above);
- ``rtf_full`` / ``setup_s_full``: the same flight with the whole schedule computed before take-off
  (``lqr.horizon = "full"``): its loop alone, and the set-up it needed first (``setup_s`` is the window's);
- ``sweep_*``: campaign throughput on a local Dask cluster of 1 and 2 workers (:func:`bench_sweep`);
- guidance and viewer keys when those packages are installed (see their modules).
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from quadmj.campaign import build_tasks, fly_task, run_sweep, start_client
from quadmj.campaign.runner import worker_name
from quadmj.config import load_scenario
from quadmj.errors import QuadmjError
from quadmj.estimation.stages import ekf_predict, ekf_update
from quadmj.flight.setup import build, load_plant
from quadmj.flight.sim import Status, fly
from quadmj.plant import Plant
from quadmj.plant.linearize import Linearizer
from quadmj.plant.mjc import timers_off

__all__ = ["bench_loop", "bench_sweep", "bench_all"]


def bench_mujoco(plant: Plant, state: np.ndarray, ctrl: np.ndarray, reps: int = 3000, timers: bool = False) -> dict:
    """Median µs of one ``mjd_transitionFD`` (A and sensor C, as the EKF calls it) and of two ``mj_step``.

    ``timers`` False measures as the loop runs, with MuJoCo's profiling timer callback off
    (:func:`quadmj.plant.mjc.timers_off`); True measures with the bindings' default callback installed.

    Returns
    -------
    dict
        ``fd_us``, ``steps_us`` (the two steps) and ``total_us`` (the median of their sum) [µs].
    """
    if not timers:
        with timers_off():
            return bench_mujoco(plant, state, ctrl, reps, timers=True)
    m = plant.model
    lin = Linearizer(plant, with_drag=False)
    d1 = plant.make_data(state)
    d2 = plant.make_data(state)
    d1.ctrl[:] = ctrl
    d2.ctrl[:] = ctrl
    fd, st = np.empty(reps), np.empty(reps)
    clock = time.perf_counter
    for i in range(reps):
        t0 = clock()
        mujoco.mjd_transitionFD(m, d1, lin.eps, False, lin.A, None, lin.C, None)
        t1 = clock()
        mujoco.mj_step(m, d1)
        mujoco.mj_step(m, d2)
        fd[i], st[i] = t1 - t0, clock() - t1
        if i % 200 == 199:  # stay near the operating point
            plant.set_state(d1, state)
            plant.set_state(d2, state)
    return {"fd_us": float(np.median(fd) * 1e6), "steps_us": float(np.median(st) * 1e6),
            "total_us": float(np.median(fd + st) * 1e6)}  # fmt: skip


def _filter_steps(pack, imus, has_mocap, pos, quat, full, out, u) -> None:
    """The compiled loop's two filter calls per step (:func:`quadmj.estimation.stages.ekf_update`, ``ekf_predict``)."""
    for k in range(imus.shape[0]):
        ekf_update(pack, True, imus[k], has_mocap[k], pos[k], quat[k], False, full, out)
        ekf_predict(pack, u)


def bench_filter(plant: Plant, steps: int = 1000, reps: int = 7) -> dict:
    """µs of one filter step as the compiled loop makes it: the default filter against the seed's 16 states.

    Update and prediction, MuJoCo's FD Jacobian and forward passes included, in hover with noisy IMU and 100 Hz
    motion capture, with 10 ms late and with current samples.

    The least of ``reps`` blocks of ``steps`` steps, the filters interleaved block by block: on a shared host a
    flight's median wall time spreads ±40 % from flight to flight, the least block of the same work does not.
    """
    from quadmj.config import EKFConfig, NoiseConfig, SensorConfig
    from quadmj.estimation import EKF
    from quadmj.jitcache import njit

    run = njit(_filter_steps)
    s0 = plant.hover_state([0.0, 0.0, 1.0])
    d = plant.make_data(s0)
    mujoco.mj_forward(plant.model, d)
    sd, sl = d.sensordata, plant.sensor_slices
    rng = np.random.default_rng(0)
    imus = np.r_[sd[sl["gyro"]], sd[sl["accel"]]] + rng.normal(0.0, 0.01, (steps, 6))
    pos = sd[sl["mocap_pos"]] + rng.normal(0.0, 0.003, (steps, 3))
    quat = np.tile(sd[sl["mocap_quat"]], (steps, 1))
    has = np.arange(steps) % 5 == 0
    full, out, u = np.zeros(plant.ns), np.zeros(3), plant.hover_ctrl.copy()
    cases = {}
    for name, cfg in (("", EKFConfig()), ("_16state", EKFConfig(disturbance=False, imu_bias=False))):
        for lat in (0.01, 0.0):
            key = f"filter_us{name}" + ("" if lat else "_latency0")
            cases[key] = EKF(plant, s0, SensorConfig(mocap_latency=lat), NoiseConfig(), cfg, dt=0.002)
    # the Jacobian at every step (no re-use), for scale
    every = EKFConfig(jacobian_every=1, jacobian_tol=0.0)
    cases["filter_us_jac1"] = EKF(plant, s0, SensorConfig(mocap_latency=0.01), NoiseConfig(), every, dt=0.002)
    best = dict.fromkeys(cases, np.inf)
    for _ in range(reps):
        for key, e in cases.items():
            t0 = time.perf_counter()
            run(e.pack, imus, has, pos, quat, full, out, u)
            best[key] = min(best[key], (time.perf_counter() - t0) / steps * 1e6)
    return {**best, "filter_ratio": best["filter_us"] / best["filter_us_16state"]}


def bench_loop(duration: float = 20.0, seed: int = 0) -> dict:
    """The control-loop keys, helix A at 500 Hz (first ``duration`` seconds)."""
    cfg = load_scenario("helix-a", overrides=[f"run.duration={duration}", f"run.seed={seed}"])
    plant = load_plant(cfg)
    # A 1 s flight first: the process loads its compiled code (numba's cache) once, ~0.1 s that would otherwise
    # land in the first flight's set-up and first segment (10 us a step of a 20 s flight's window); reported apart.
    cold = build(load_scenario("helix-a", overrides=["run.duration=1", f"run.seed={seed}"]), plant=plant)
    fly(cold)
    setup = build(cfg, plant=plant)
    state0, u0 = setup.first.ref.state[0], setup.first.ref.u[0]
    # Machine speed drifts on shared hosts: the bare-MuJoCo reference is taken right before and right after
    # the timed flight and averaged, so both halves of the ratio see the same machine.
    mj_before = bench_mujoco(plant, state0, u0)
    res = fly(setup, timing=True)
    mj_after = bench_mujoco(plant, state0, u0)
    mj_timers = bench_mujoco(plant, state0, u0, timers=True)["total_us"]
    fixed = {}  # the Jacobian on a fixed schedule, without the re-use test
    for every in (1, 10):
        over = [f"run.duration={duration}", f"run.seed={seed}", f"ekf.jacobian_every={every}", "ekf.jacobian_tol=0"]
        fixed[every] = fly(build(load_scenario("helix-a", overrides=over), plant=plant), timing=True)
    sixteen = ["ekf.disturbance=false", "ekf.imu_bias=false"]
    cfg_d = load_scenario("helix-a", overrides=[f"run.duration={duration}", *sixteen])
    res_d = fly(build(cfg_d, plant=plant), timing=True)
    lat = {}  # what a late motion-capture sample costs: the default's step beside current and 20 ms late samples
    for ms in (0, 20):
        cfg_l = load_scenario("helix-a", overrides=[f"run.duration={duration}", f"sensors.mocap_latency={ms / 1e3}"])
        lat[ms] = float(np.median(fly(build(cfg_l, plant=plant), timing=True).log["step_us"]))
    # The same flight with the whole gain schedule computed before take-off (lqr.horizon = "full").
    cfg_f = load_scenario("helix-a", overrides=[f"run.duration={duration}", f"run.seed={seed}", 'lqr.horizon="full"'])
    setup_f = build(cfg_f, plant=plant)
    res_f = fly(setup_f, timing=True)
    mj = 0.5 * (mj_before["total_us"] + mj_after["total_us"])
    frac = res.metrics["jacobian_refresh_frac"]
    own = 0.5 * sum(b["steps_us"] + frac * b["fd_us"] for b in (mj_before, mj_after))
    loop = float(np.median(res.log["step_us"]))
    return {
        "scenario": f"helix-a, first {duration:g} s, 500 Hz",
        "loop_us": loop,
        "mujoco_us": mj,
        "mujoco_us_before_after": [mj_before["total_us"], mj_after["total_us"]],
        "mujoco_us_timers_on": mj_timers,
        "loop_ratio": loop / mj,
        "jacobian_refresh_frac": frac,
        "mujoco_us_own": own,
        "loop_ratio_own": loop / own,
        "rtf": res.metrics["rtf"],
        "rtf_jac1": fixed[1].metrics["rtf"],
        "loop_us_jac1": float(np.median(fixed[1].log["step_us"])),
        "rtf_jac10": fixed[10].metrics["rtf"],
        "loop_us_jac10": float(np.median(fixed[10].log["step_us"])),
        **bench_filter(plant),
        "loop_us_16state": float(np.median(res_d.log["step_us"])),
        "rtf_16state": res_d.metrics["rtf"],
        "loop_us_latency0": lat[0],
        "loop_us_latency20": lat[20],
        "setup_s": setup.setup_time_s,
        "setup_s_cold": cold.setup_time_s,
        "window_us": res.metrics["window_us_per_step"],
        "window_cpu_us": res.metrics["window_cpu_us_per_step"],
        "window_wait_s": res.metrics["window_wait_s"],
        "rtf_full": res_f.metrics["rtf"],
        "setup_s_full": setup_f.setup_time_s,
        "pos_rmse_m": res.metrics["pos_rmse_m"],
        "pos_rmse_m_full": res_f.metrics["pos_rmse_m"],
    }


def _warm() -> str:
    """Run first in each worker: unpickling it imports this module, hence the flight stack, outside any timing."""
    return worker_name()


def bench_sweep(n_flights: int = 12, duration: float = 4.0, scenario: str = "hover", repeats: int = 3) -> dict:
    """Throughput of the same batch of flights on 1 and on 2 workers of one local cluster.

    The cluster is started and warmed first (imports, and one flight per worker so each holds the gain
    schedule), so the ratio is that of flights, not of start-up. The batch then runs pinned to one worker, then
    spread over both, ``repeats`` times alternately; the best rate of each counts (a shared machine's other load
    only ever slows a run down).

    Returns
    -------
    dict
        ``sweep_speedup_2w`` (goal >= 1.8 on 2 free cores), ``sweep_flights_per_s_1w``, ``sweep_flights_per_s_2w``,
        ``sweep_cluster_start_s`` (start and warm-up of the cluster) and the batch description.
    """
    over = [f"run.duration={duration}"]
    tasks = build_tasks(scenario, range(n_flights), overrides=over)
    warm = build_tasks(scenario, range(1000, 1002), overrides=over)
    rate = {1: 0.0, 2: 0.0}
    t0 = time.perf_counter()
    with start_client(workers=2) as client:
        client.run(_warm)
        addrs = sorted(client.scheduler_info()["workers"])
        pinned = [client.submit(fly_task, w, workers=[a], pure=False) for w, a in zip(warm, addrs, strict=True)]
        client.gather(pinned)
        start = time.perf_counter() - t0
        for _ in range(max(1, repeats)):
            for n in (1, 2):
                res = run_sweep(tasks, client=client, on=addrs[:n])
                bad = [s for s in res.summaries if s.status != Status.OK]
                if bad:
                    raise QuadmjError(f"bench_sweep: flight {bad[0].seed} ended {bad[0].status}: {bad[0].error}")
                rate[n] = max(rate[n], n_flights / res.wall_s)
    return {
        "sweep_batch": f"{n_flights} x {scenario} {duration:g} s, best of {max(1, repeats)}",
        "sweep_flights_per_s_1w": rate[1],
        "sweep_flights_per_s_2w": rate[2],
        "sweep_cluster_start_s": start,
        "sweep_speedup_2w": rate[2] / rate[1],
    }


def bench_replan_flight(hz: float = 20.0) -> dict:
    """``rtf_replan20``: a convex flight re-planned at ``hz`` (headless), beside the same plan flown as planned.

    ``replan_keepout_wait_frac``: the fraction of an 11.5 s flight around a keep-out sphere (re-planned at ``hz``:
    SCvx at ``guidance.scvx_hz``, fast re-plans between) for which the loop waited for its re-plans.

    The move is 0,0,1 -> 5,2,1.5 in 3 s on os4 (+ 1.5 s hold); both flights in this run, same seed. Also the
    re-plans' wall time (median and max, from the estimate to rows and gains ready) and tracking.
    """
    from quadmj.config import GuidanceConfig, ReferenceConfig, ReferenceKind, RunConfig, ScenarioConfig
    from quadmj.flight.setup import build, load_plant
    from quadmj.flight.sim import fly
    from quadmj.guidance.planner import flight_plan

    def cfg(rate: float) -> ScenarioConfig:
        return ScenarioConfig(run=RunConfig(duration=4.5, settle_time=0.0), reference=ReferenceConfig(
            kind=ReferenceKind.PLAN), guidance=GuidanceConfig(replan_hz=rate))  # fmt: skip

    plant = load_plant(cfg(0.0))
    plan = flight_plan(plant, [0.0, 0.0, 1.0], [5.0, 2.0, 1.5], 3.0)

    fly(build(cfg(hz), plan, plant=plant), keep_log=False)  # warm: caches loaded, solvers built
    off = fly(build(cfg(0.0), plan, plant=plant), keep_log=False).metrics
    m = fly(build(cfg(hz), plan, plant=plant), keep_log=False).metrics
    # Around a keep-out: `fly convex --start=0,0,1 --goal=4,2,1.5 --tf 10 --replan 20 --obstacle sphere:2,1,1.25,0.4`.
    zone = "sphere:2,1,1.25,0.4"
    ko_cfg = ScenarioConfig(run=RunConfig(duration=11.5, settle_time=0.0), reference=ReferenceConfig(
        kind=ReferenceKind.PLAN), guidance=GuidanceConfig(replan_hz=hz, obstacles=(zone,)))  # fmt: skip
    ko_plan = flight_plan(plant, [0.0, 0.0, 1.0], [4.0, 2.0, 1.5], 10.0, obstacles=(zone,))
    ko = fly(build(ko_cfg, ko_plan, plant=plant), keep_log=False).metrics
    return {
        "replan_keepout_wait_frac": ko["replan_wait_s"] / ko_cfg.run.duration,
        "replan_keepout_scvx": ko["replan_scvx"], "replan_keepout_kept": ko["replan_kept"],
        "replan_keepout_ms_median": ko["replan_ms_median"],
        f"rtf_replan{hz:g}": m["rtf"], "rtf_replan_offline": off["rtf"],
        "replan_flight_ms_median": m["replan_ms_median"],
        "replan_flight_ms_max": m["replan_ms_max"], "replan_flight_wait_s": m["replan_wait_s"],
        "replan_flight_rmse_mm": 1e3 * m["pos_rmse_m"], "offline_flight_rmse_mm": 1e3 * off["pos_rmse_m"],
        "replan_flight_energy_vs_offline": m["energy_J"] / off["energy_J"] - 1.0,
        "replan_flight_goal_err_mm": None if m["goal_err_m"] is None else 1e3 * m["goal_err_m"],
    }  # fmt: skip


def bench_all(duration: float = 20.0, sections: tuple[str, ...] = ("loop", "guidance", "viewers", "sweep")) -> dict:
    """Every requested benchmark section available in this installation: ``{"sections": {name: {key: value}}}``."""
    out: dict = {}
    if "loop" in sections:
        out["loop"] = bench_loop(duration)
    if "guidance" in sections:
        try:
            from quadmj.guidance.bench import bench_guidance, bench_replan
        except ImportError:
            pass
        else:
            # The offline planners, then re-planning in flight (replan_ms_n50, replan_ms_n100, ..._cvxpy).
            out["guidance"] = {**bench_guidance(), **bench_replan(), **bench_replan_flight()}
    if "viewers" in sections:
        try:
            from quadmj.viz.bench import bench_viz
        except ImportError:
            pass
        else:
            out["viewers"] = bench_viz(duration)
    if "sweep" in sections:
        out["sweep"] = bench_sweep()
    return {"sections": out}
