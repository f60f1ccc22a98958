"""The compiled control loop (quadmj.flight.loop.fly_chunk) against a plain-Python loop over the same stages.

The reference loop below is the readable specification of one control step (seed Fig. 4 with MuJoCo as
the plant): MuJoCo through its Python bindings, faults queried live, the EKF and the controller through
their Python classes. The compiled loop must reproduce it: same MuJoCo, same noise, same order.
"""

from __future__ import annotations

from collections import deque

import mujoco
import numpy as np
import pytest

from quadmj.config import SensorSuite, load_scenario
from quadmj.faults import FaultSchedule, MocapMode
from quadmj.flight import setup as flight_setup
from quadmj.flight.parts import flight_parts
from quadmj.flight.setup import prepare
from quadmj.flight.sim import fly
from quadmj.plant import Plant, mjc


def _python_loop(setup) -> dict:
    """sim.fly's step order, one Python call at a time (what the compiled loop replaced)."""
    plant, cfg, nsub = setup.plant, setup.cfg, setup.nsub
    whole = setup.schedule()  # every segment's reference rows and gains, as sim.fly flies them
    ref = whole.ref
    N, nu = ref.n, plant.nu
    parts = flight_parts(setup)  # same truth, estimator, controller and noise draws as sim.fly (one draw)
    sensors, truth, d, faults, ekf, ctrl = parts.sensors, parts.truth, parts.d, parts.faults, parts.ekf, parts.ctrl
    ctrl.load(whole)
    tm = truth.model
    w, un = parts.w_noise, parts.u_noise
    xf = d.xfrc_applied[truth.body_id]
    mocap_on = cfg.sensors.suite == SensorSuite.IMU_MOCAP
    stuck_pos, stuck_quat = np.full(3, np.nan), np.full(4, np.nan)
    lat = int(round(cfg.sensors.mocap_latency / cfg.run.control_dt)) if mocap_on else 0
    in_transit: deque = deque()  # motion-capture samples taken and not yet delivered: (step taken, pos, quat)
    log = {"state": np.empty((N, plant.ns)), "est": np.empty((N, plant.ns)), "ctrl": np.empty((N, nu)),
           "nis": np.empty(N), "rejected": np.empty(N), "P": np.empty((N, ekf.nx_filter, ekf.nx_filter)),
           "dist": np.empty((N, len(ekf.dist)))}  # fmt: skip
    for k in range(N):
        tk = ref.t[k]
        faults.at_step(k)
        wind = faults.wind(tk)
        if wind is not None:
            tm.opt.wind[:] = wind
        truth.apply_drag(d, wind)
        xf += w[k]
        mujoco.mj_forward(tm, d)
        mode = faults.mocap(tk) if mocap_on else MocapMode.OK
        meas = sensors.measure(k, d, mocap_ok=mode != MocapMode.DROPOUT)
        if mocap_on and meas.has_mocap:
            if mode == MocapMode.STUCK and np.isnan(stuck_pos[0]):
                meas.has_mocap = False
            elif mode == MocapMode.STUCK:
                meas.mocap_pos[:], meas.mocap_quat[:] = stuck_pos, stuck_quat
            else:
                if mode == MocapMode.GLITCH:
                    meas.mocap_pos += np.asarray(cfg.faults.mocap_glitch)
                    faults.glitch_used()
                stuck_pos[:], stuck_quat[:] = meas.mocap_pos, meas.mocap_quat
        if lat > 0:  # the sample taken now (faults and all) travels; the one taken lat steps ago arrives
            if meas.has_mocap:
                in_transit.append((k, meas.mocap_pos.copy(), meas.mocap_quat.copy()))
            meas.has_mocap = bool(in_transit) and in_transit[0][0] == k - lat
            if meas.has_mocap:
                _, meas.mocap_pos[:], meas.mocap_quat[:] = in_transit.popleft()
        st = ekf.update(meas)
        u = ctrl(k, ekf.x, ekf.dist).copy()
        d.ctrl[:] = np.clip(u + un[k], truth.thrust_min, truth.thrust_max)
        mujoco.mj_forwardSkip(tm, d, mujoco.mjtStage.mjSTAGE_VEL, 1)
        truth.get_state(d, log["state"][k])
        mujoco.mj_Euler(tm, d)
        for _ in range(nsub - 1):
            truth.apply_drag(d, wind)
            xf += w[k]
            mujoco.mj_step(tm, d)
        log["est"][k], log["ctrl"][k], log["P"][k] = ekf.x, u, ekf.P
        log["nis"][k], log["rejected"][k], log["dist"][k] = st.nis, st.rejected, ekf.dist
        ekf.predict(u)
    return log


CASES = {
    "imu-mocap with faults": [
        "run.duration=1.6", "faults.rotor_start=0.3", "faults.rotor_scale=0.9", "faults.gust_start=0.2",
        "faults.gust_duration=0.5", "faults.gust_speed=[1.0, 0.5, 0.0]", "faults.mocap_dropout_start=0.5",
        "faults.mocap_dropout_duration=0.1", "faults.mocap_stuck_start=0.8", "faults.mocap_stuck_duration=0.2",
        "faults.mocap_glitch_time=0.55", "faults.mocap_glitch=[0.02, 0.0, 0.0]", "faults.wind=[0.3, 0.0, 0.0]",
    ],
    "imu-mocap, disturbance states, rotor loss": [
        "run.duration=1.0", "ekf.disturbance=true", "faults.rotor_start=0.2", "faults.rotor_scale=0.8",
    ],
    "imu-mocap, disturbance and IMU bias states, biased IMU": [
        "run.duration=1.0", "ekf.disturbance=true", "ekf.imu_bias=true", "sensors.gyro_bias=[0.01, 0.0, 0.0]",
        "sensors.accel_bias=[0.0, 0.3, 0.0]",
    ],
    "full state, no drag, disturbance states": [
        "run.duration=1.0", "sensors.suite='full'", "run.aero=false", "ekf.disturbance=true",
    ],
    "full state, no drag": ["run.duration=1.0", "sensors.suite='full'", "run.aero=false"],
    "two physics steps per control step": [
        "run.duration=1.0", "run.control_dt=0.004", "sensors.mocap_rate=50", "sensors.mocap_latency=0.0",
    ],
}  # fmt: skip
# The cases above fly the default sensors.mocap_latency (late samples fused at their own time). Current samples
# (latency 0); 20 ms with every fault (the stuck and glitched samples travel too, the gate timeouts fire); the
# parameter states off the mocap grid (3 steps); two physics steps per control step; fused on arrival
# (ekf.delayed_fusion off).
CASES |= {
    "imu-mocap with faults, current motion capture": [*CASES["imu-mocap with faults"], "sensors.mocap_latency=0.0"],
    "imu-mocap with faults, 20 ms mocap latency": [*CASES["imu-mocap with faults"], "sensors.mocap_latency=0.02"],
    "imu-mocap, disturbance and IMU bias states, 6 ms mocap latency": [
        *CASES["imu-mocap, disturbance and IMU bias states, biased IMU"], "faults.rotor_start=0.2",
        "faults.rotor_scale=0.8", "sensors.mocap_latency=0.006",
    ],
    "two physics steps per control step, 12 ms mocap latency": [
        *CASES["two physics steps per control step"], "sensors.mocap_latency=0.012",
    ],
    "imu-mocap, 10 ms mocap latency fused on arrival": [
        "run.duration=1.0", "sensors.mocap_latency=0.01", "ekf.delayed_fusion=false",
    ],
}  # fmt: skip


# Segments of 0.37 s: the faults' tables, the mocap's stuck sample, the noise draws, the integral state and the
# gains cross segment boundaries (the glitch and the stuck reading sit astride them).
# With late motion capture the delay line and the filter's history cross them too.
SEGMENTED = {"imu-mocap with faults, 0.37 s segments": ("imu-mocap with faults", 0.37),
             "imu-mocap with faults, 20 ms mocap latency, 0.37 s segments":
                 ("imu-mocap with faults, 20 ms mocap latency", 0.37),
             "full state, no drag, 0.37 s segments": ("full state, no drag", 0.37)}  # fmt: skip


@pytest.mark.parametrize("case", sorted(CASES) + sorted(SEGMENTED))
def test_compiled_loop_reproduces_the_python_loop(case: str, monkeypatch) -> None:
    """Same MuJoCo (one shared library), same noise, same step order: the logs agree to the last bits.

    Both loops run the same compiled EKF and controller arithmetic, and MuJoCo is one library called
    through two doors (bindings / C API); 1e-12 leaves room only for nothing to be different. The Python loop
    flies the whole flight as one segment; the compiled one flies it segment by segment.
    """
    over = []
    if case in SEGMENTED:
        case, seg_s = SEGMENTED[case]
        monkeypatch.setattr(flight_setup, "SEGMENT_S", seg_s)
        monkeypatch.setattr(flight_setup, "FIRST_SEGMENT_S", seg_s / 2)
        # Every reference row linearized: the window's knots (lqr.lin_every) sit where each batch of rows starts,
        # so segments of another length move the gains by ~1e-6 (tests/unit/test_gain_window.py bounds that).
        over = ["lqr.lin_every=1"]
    cfg = load_scenario("helix-a", overrides=[*CASES[case], *over])
    plant = Plant.from_path(cfg.run.model, aero=cfg.run.aero)
    setup = prepare(plant, cfg)
    ref_log = _python_loop(setup)
    res = fly(setup)
    assert res.status == "ok"
    n0 = int(round(flight_setup.FIRST_SEGMENT_S / cfg.run.control_dt))
    seg = round(flight_setup.SEGMENT_S / cfg.run.control_dt)
    sizes = np.diff([0, *(b for _, b in setup.bounds)])
    assert sizes[0] == min(n0, setup.n) and np.all(sizes[1:-1] <= seg) and len(setup.bounds) > 1  # segment by segment
    log = res.log
    for key in ("state", "est", "ctrl"):
        np.testing.assert_allclose(log[key], ref_log[key], rtol=0, atol=1e-12, err_msg=key)
    np.testing.assert_allclose(log["nis"], ref_log["nis"], rtol=1e-12, equal_nan=True)
    np.testing.assert_array_equal(log["rejected"], ref_log["rejected"])
    nx = plant.nx
    P_ref = np.diagonal(ref_log["P"], axis1=1, axis2=2)
    np.testing.assert_allclose(log["P_diag"], P_ref[:, :nx], rtol=1e-12, atol=0)
    np.testing.assert_allclose(np.c_[log["P_dist"], log["P_imu_bias"]], P_ref[:, nx:], rtol=1e-12, atol=0)
    np.testing.assert_allclose(np.c_[log["dist"], log["imu_bias"]], ref_log["dist"], rtol=0, atol=1e-12)


def test_profiling_timers_are_restored_after_a_flight() -> None:
    """Flights switch MuJoCo's timer callback off (a quarter of a step here) and put it back, re-entrantly."""
    before = mjc.timers_enabled()
    with mjc.timers_off():
        assert not mjc.timers_enabled()
        with mjc.timers_off():
            assert not mjc.timers_enabled()
        assert not mjc.timers_enabled()
    assert mjc.timers_enabled() == before
    cfg = load_scenario("hover", overrides=["run.duration=0.1"])
    plant = Plant.from_path(cfg.run.model)
    fly(prepare(plant, cfg))
    assert mjc.timers_enabled() == before


def test_the_glitch_table_lands_on_the_first_delivered_sample() -> None:
    """The one-shot mocap glitch waits through a dropout and off-sample steps, then marks exactly one step."""
    cfg = load_scenario(
        "hover",
        overrides=["faults.mocap_glitch_time=0.013", "faults.mocap_dropout_start=0.015",
                   "faults.mocap_dropout_duration=0.02"],
    )  # fmt: skip
    plant = Plant.from_path(cfg.run.model)
    t = np.arange(50) * 0.002
    f = FaultSchedule(cfg.faults, plant, 0.002)
    modes = f.mocap_table(t, 5)
    glitch = np.flatnonzero(modes == MocapMode.GLITCH)
    # pending from 0.013 s (step 7); steps 10 (0.020) .. 17 are dropped; the next sample is step 20 (0.040 s)
    assert glitch.tolist() == [20]
    assert np.all(modes[8:18] == MocapMode.DROPOUT)
    assert f.mocap(0.05) == MocapMode.GLITCH  # the table did not consume the live schedule's glitch
