"""The estimator: its Kalman algebra against the textbook filter, and its gate."""

from __future__ import annotations

import numpy as np
import pytest
from oracles.ekf_numpy import DelayedFusionReference, update_reference

from quadmj.config import EKFConfig, NoiseConfig, SensorConfig, SensorSuite
from quadmj.estimation import EKF, quat_log
from quadmj.estimation.pack import CNT_LATE_FULL, EkfAdapt
from quadmj.plant import Plant
from quadmj.sensors import Measurement

# Motion-capture samples that are current (sensors.mocap_latency 0): the update of a sample taken this step.
ON_TIME = SensorConfig(mocap_latency=0.0)
# The oracle's A (its own one-sided differences of mj_step through the Python bindings, plus tests/oracles/drag.py)
# against the filter's (mjd_transitionFD plus the compiled drag term): measured apart by at most 7.5e-9 (round-off
# of two differences of step 1e-6); the drag term left out would move the velocity rows by ~3e-4.
A_TOL = 1e-7


def _full_meas(plant: Plant, s: np.ndarray) -> Measurement:
    return Measurement(False, False, True, np.zeros(6), np.zeros(3), np.array([1.0, 0, 0, 0]), s.copy())


@pytest.mark.parametrize("disturbance", [False, True])
def test_ekf_on_a_linear_plant_equals_the_kalman_filter(os4_paper: Plant, disturbance: bool) -> None:
    """In hover with the seed's full-state measurement, the EKF's covariance and estimate follow the textbook KF.

    Near hover the MuJoCo model is linear to first order. Fed the EKF's own FD Jacobian A_k, the standard
    Kalman filter (predict P = A P A' + Q, gain K = P H' (H P H' + R)^-1, Joseph-form update) on the same
    data must reproduce the EKF's covariance to round-off; the estimates agree up to the model's second-order
    terms (the EKF predicts with MuJoCo, the KF with A x). With the disturbance states the KF's state is the
    tangent deviation plus the wrench, and H = [I 0].
    """
    plant = os4_paper
    sensors = SensorConfig(suite=SensorSuite.FULL)
    noise = NoiseConfig()
    s0 = plant.hover_state([0, 0, 1.0])
    ekf = EKF(plant, s0, sensors, noise, EKFConfig(nis_gate=1.0, disturbance=disturbance, imu_bias=False), dt=0.002)
    rng = np.random.default_rng(0)
    from quadmj.sensors import SensorModel

    nx, ne = plant.nx, ekf.nx_filter
    assert ne == nx + (6 if disturbance else 0)
    sig = SensorModel.full_sigmas(plant, sensors)
    Rm = np.diag(sig**2)
    H = np.eye(nx, ne)
    P = ekf.P.copy()
    x_kf = np.zeros(ne)  # KF state: tangent deviation from hover (and the disturbance)
    for _ in range(200):
        y_dev = rng.normal(size=nx) * sig
        y = plant.add(s0, y_dev)
        ekf.update(_full_meas(plant, y))
        A = ekf.A.copy()
        S = H @ P @ H.T + Rm
        K = P @ H.T @ np.linalg.inv(S)
        x_kf = x_kf + K @ (y_dev - H @ x_kf)
        IKH = np.eye(ne) - K @ H
        P = IKH @ P @ IKH.T + K @ Rm @ K.T
        np.testing.assert_allclose(ekf.P, P, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(plant.diff(ekf.x, s0), x_kf[:nx], atol=2e-5)  # second order in |x| ~ 2e-3
        np.testing.assert_allclose(ekf.dist, x_kf[nx:], atol=2e-5)
        ekf.predict(plant.hover_thrust)
        x_kf = A @ x_kf
        P = A @ P @ A.T + ekf.Q


def test_nis_gate_rejects_a_one_metre_glitch(os4: Plant) -> None:
    sensors = ON_TIME
    s0 = os4.hover_state([0, 0, 1.0])
    ekf = EKF(os4, s0, sensors, NoiseConfig(), EKFConfig(), dt=0.002)
    d = os4.make_data(s0)
    import mujoco

    mujoco.mj_forward(os4.model, d)
    sd = d.sensordata
    sl = os4.sensor_slices
    meas = Measurement(True, True, False, np.r_[sd[sl["gyro"]], sd[sl["accel"]]], sd[sl["mocap_pos"]] + [1.0, 0, 0],
                       sd[sl["mocap_quat"]].copy(), np.zeros(os4.ns))  # fmt: skip
    st = ekf.update(meas)
    assert st.rejected == 1 and st.dof == 6  # the IMU passes, the motion capture is refused
    assert np.abs(os4.diff(ekf.x, s0)[:3]).max() < 1e-3


def test_quat_log_is_the_rotation_vector() -> None:
    ang, axis = 0.3, np.array([1.0, 2.0, -2.0]) / 3.0
    q = np.r_[np.cos(ang / 2), np.sin(ang / 2) * axis]
    np.testing.assert_allclose(quat_log(q), ang * axis, atol=1e-15)
    np.testing.assert_allclose(quat_log(-q), ang * axis, atol=1e-15)  # short arc


@pytest.mark.parametrize(
    "states", [{"disturbance": False, "imu_bias": False}, {"disturbance": True, "imu_bias": False},
               {"disturbance": False, "imu_bias": True}, {"disturbance": True, "imu_bias": True}],
    ids=["vehicle", "disturbance", "imu-bias", "both (the default)"],
)
def test_compiled_update_matches_the_numpy_specification(os4: Plant, states: dict) -> None:
    """The compiled update (IMU + mocap, gated and fused) gives the NumPy oracle's update to round-off.

    Two filters fed the same commands stay bit-identical until one updates with the compiled stage and
    the other with ``tests/oracles/ekf_numpy.update_reference``, which linearizes the same prior with its own
    finite differences of MuJoCo (so round-off apart: the state to 1e-11, P to 1e-8 of its largest entry, measured
    3e-12 and 1.1e-9). Every filter configuration the loop flies: the seed's 16 states, with the disturbance states,
    the IMU-bias states and both (the parameter columns of ``C`` and the parameter part of the correction included).
    Shown to fail: a one-off run with the oracle's finite-difference step perturbed (``OracleModel.eps`` 1e-6 -> 1e-3).
    """
    import mujoco

    sensors = ON_TIME
    s0 = os4.hover_state([0.3, -0.2, 1.0], yaw=0.5)
    cfg = EKFConfig(**states)
    a = EKF(os4, s0, sensors, NoiseConfig(), cfg, dt=0.002)
    b = EKF(os4, s0, sensors, NoiseConfig(), cfg, dt=0.002)
    rng = np.random.default_rng(4)
    d = os4.make_data(os4.add(s0, rng.normal(scale=0.01, size=os4.nx)))
    mujoco.mj_forward(os4.model, d)
    sd = d.sensordata
    sl = os4.sensor_slices
    for has_mocap in (False, True):
        for _ in range(3):
            u = os4.hover_thrust + rng.normal(scale=0.05, size=4)
            a.predict(u)
            b.predict(u)
        np.testing.assert_array_equal(a.P, b.P)
        meas = Measurement(True, has_mocap, False, np.r_[sd[sl["gyro"]], sd[sl["accel"]]], sd[sl["mocap_pos"]].copy(),
                           sd[sl["mocap_quat"]].copy(), np.zeros(os4.ns))  # fmt: skip
        st_a = a.update(meas)
        st_b = update_reference(b, meas)
        assert st_a.dof == st_b.dof == (12 if has_mocap else 6)
        np.testing.assert_allclose(st_a.nis, st_b.nis, rtol=1e-9)
        assert np.abs(a.P - b.P).max() <= 1e-8 * np.abs(b.P).max()  # P's entries span 20 decades: as a whole
        np.testing.assert_allclose(os4.diff(a.x, b.x), 0.0, atol=1e-11)
        np.testing.assert_allclose(a.dist, b.dist, atol=1e-10)
        assert np.abs(b.A - a.A).max() <= A_TOL  # the Jacobian of the next prediction
        b.x[:] = a.x  # continue from one state (in place: the compiled stages hold these arrays)
        b.P[:] = a.P
        b.dist[:] = a.dist
        b.A[:] = a.A  # one Jacobian, so that the next predictions are bit-identical again


@pytest.mark.parametrize("name", ["os4", "x250"])
def test_disturbance_jacobians_match_finite_differences(name: str) -> None:
    """The disturbance columns of A (mean prediction) and of C (sensors) are the wrench's true effect.

    Perturbing each disturbance component by 1e-4 (N or N m) and re-running the filter's own MuJoCo
    prediction, and a forward pass with the wrench in ``xfrc_applied``, reproduces the analytic columns
    to the finite difference's truncation (1e-5 relative), at a tilted, spinning, moving state where the
    CoM offset (x250) and the accelerometer's frame matter.
    """
    import mujoco

    from quadmj.estimation import stages

    plant = Plant.from_path(name)
    nx = plant.nx
    dx = np.zeros(nx)
    dx[3:12] = [0.2, -0.1, 0.3, 0.5, -0.3, 0.2, 0.3, 0.2, -0.4]
    s0 = plant.add(plant.hover_state([0.3, -0.2, 1.0], yaw=0.5), dx)
    dist0 = np.array([0.05, -0.02, 0.03, 0.002, -0.001, 0.003])
    u = plant.hover_thrust

    def filt(dist: np.ndarray) -> EKF:
        cfg = EKFConfig(disturbance=True, imu_bias=False)
        e = EKF(plant, s0, SensorConfig(), NoiseConfig(), cfg, dt=plant.timestep)
        e.dist[:] = dist
        return e

    e = filt(dist0)
    stages.ekf_linearize(e.pack)
    A, C = e.A.copy(), e.pack.H_sens.copy()

    def predicted(dist: np.ndarray) -> np.ndarray:
        f = filt(dist)
        f.predict(u)
        return f.x.copy()

    def sensed(dist: np.ndarray) -> np.ndarray:
        d = plant.make_data(s0)
        plant.apply_drag(d)
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, d.qpos[3:7])
        d.xfrc_applied[plant.body_id, :3] += dist[:3]
        d.xfrc_applied[plant.body_id, 3:] += R.reshape(3, 3) @ dist[3:]
        mujoco.mj_forward(plant.model, d)
        return d.sensordata.copy()

    x0, y0 = predicted(dist0), sensed(dist0)
    eps = 1e-4
    for j in range(6):
        dd = dist0.copy()
        dd[j] += eps
        col_A = plant.diff(predicted(dd), x0) / eps
        np.testing.assert_allclose(col_A, A[:nx, nx + j], rtol=1e-5, atol=1e-5 * np.abs(A[:nx, nx + j]).max())
        col_C = (sensed(dd) - y0) / eps
        np.testing.assert_allclose(col_C, C[:, nx + j], rtol=1e-6, atol=1e-9)
    assert np.abs(C[plant.sensor_slices["accel"], nx : nx + 3]).max() > 1.0  # the accelerometer sees the force


def test_stale_samples_and_gate_timeout_match_the_numpy_oracle(os4: Plant) -> None:
    """The stage's control flow beyond the gates, against the oracle: a repeated motion-capture sample is refused
    as stale, and a group rejected for ``gate_timeout`` (here 3 samples) reopens by inflating P.

    A motion-capture fix 0.5 m off the prior is rejected sample after sample (NIS in the thousands against a gate
    near 22) until the timeout scales P by NIS/6; both filters must agree on every counter, P and the state.
    """
    import mujoco

    from quadmj.estimation import stages

    sensors = ON_TIME
    s0 = os4.hover_state([0.0, 0.0, 1.0])
    cfg = EKFConfig(gate_timeout=0.03)  # 3 motion-capture samples at 100 Hz
    a = EKF(os4, s0, sensors, NoiseConfig(), cfg, dt=0.002)
    b = EKF(os4, s0, sensors, NoiseConfig(), cfg, dt=0.002)
    d = os4.make_data(s0)
    mujoco.mj_forward(os4.model, d)
    sd, sl = d.sensordata, os4.sensor_slices
    imu = np.r_[sd[sl["gyro"]], sd[sl["accel"]]]
    for i in range(8):
        for _ in range(5):
            a.predict(os4.hover_ctrl)
            b.predict(os4.hover_ctrl)
        off = np.array([0.5, 0.0, 0.0]) + (1e-6 * i if i != 2 else 1e-6)  # sample 2 repeats sample 1: stale
        meas = Measurement(True, True, False, imu.copy(), sd[sl["mocap_pos"]] + off, sd[sl["mocap_quat"]].copy(),
                           np.zeros(os4.ns))  # fmt: skip
        st_a, st_b = a.update(meas), update_reference(b, meas)
        assert (st_a.dof, st_a.rejected) == (st_b.dof, st_b.rejected)
        np.testing.assert_array_equal(a.pack.cnt, b.pack.cnt)
        # round-off: the 28-state P's entries span 17 decades, so the tolerance is relative to its largest
        np.testing.assert_allclose(a.P, b.P, rtol=1e-9, atol=1e-12 * np.abs(b.P).max())
        np.testing.assert_allclose(os4.diff(a.x, b.x), 0.0, atol=1e-11)
        assert np.abs(b.A - a.A).max() <= A_TOL
        b.x[:], b.P[:], b.A[:] = a.x, a.P, a.A
    assert a.stale_total == 1
    assert a.gate_resets >= 1
    assert a.pack.cnt[stages.CNT_REJECTED] >= 4


def test_the_full_state_gate_times_out_as_the_numpy_oracle(os4: Plant) -> None:
    """The full-state suite's one group has the gate timeout too: a state measured 0.5 m off the prior is rejected
    step after step until ``gate_timeout`` (here 3 steps) inflates P by NIS / dof, and the next one is fused;
    compiled and oracle agree on every counter, P and the state. (Without it a filter the truth left — a rotor
    lost — rejected every sample from then on and the flight diverged on a coasting estimate.)"""
    from quadmj.estimation import stages

    sensors = SensorConfig(suite=SensorSuite.FULL)
    s0 = os4.hover_state([0.0, 0.0, 1.0])
    cfg = EKFConfig(gate_timeout=0.006)  # 3 steps at 500 Hz
    a = EKF(os4, s0, sensors, NoiseConfig(), cfg, dt=0.002)
    b = EKF(os4, s0, sensors, NoiseConfig(), cfg, dt=0.002)
    z = np.zeros(6)
    fused = []
    for i in range(8):
        a.predict(os4.hover_ctrl)
        b.predict(os4.hover_ctrl)
        full = s0.copy()
        full[os4.qpos_adr] += 0.5 + 1e-6 * i
        meas = Measurement(False, False, True, z, z[:3], z[:4], full)
        st_a, st_b = a.update(meas), update_reference(b, meas)
        assert (st_a.dof, st_a.rejected) == (st_b.dof, st_b.rejected)
        np.testing.assert_array_equal(a.pack.cnt, b.pack.cnt)
        np.testing.assert_allclose(a.P, b.P, rtol=1e-9, atol=1e-12 * np.abs(b.P).max())
        np.testing.assert_allclose(os4.diff(a.x, b.x), 0.0, atol=1e-11)
        b.x[:], b.P[:], b.A[:] = a.x, a.P, a.A
        fused.append(st_a.dof > 0)
    assert fused[:3] == [False] * 3 and fused[3]  # rejected 3 times, reopened, then fused
    assert a.gate_resets == 1 and a.pack.cnt[stages.CNT_REJECTED] == 3


# ---------------------------------------------------------------------------------------------- late motion capture
def _recorded_flight(plant: Plant, n: int, speed: float, seed: int) -> tuple[list, list, list, list]:
    """IMU readings, motion-capture samples and commands of an open-loop flight from hover moving at ``speed``
    [m/s] along x (sensor noise at the shipped sigmas; commands hover plus 0.01 N noise)."""
    import mujoco

    rng = np.random.default_rng(seed)
    dx = np.zeros(plant.nx)
    dx[6] = speed
    d = plant.make_data(plant.add(plant.hover_state([0, 0, 1.0]), dx))
    sl = plant.sensor_slices
    imus, pos, quats, us = [], [], [], []
    for _ in range(n):
        mujoco.mj_forward(plant.model, d)
        sd = d.sensordata
        imus.append(np.r_[sd[sl["gyro"]], sd[sl["accel"]]] + rng.normal(scale=[0.01] * 3 + [0.05] * 3))
        pos.append(sd[sl["mocap_pos"]] + rng.normal(scale=0.0035, size=3))
        quats.append(sd[sl["mocap_quat"]].copy())
        us.append(plant.hover_ctrl + rng.normal(scale=0.01, size=plant.nu))
        d.ctrl[:] = us[-1]
        mujoco.mj_step(plant.model, d)
    return imus, pos, quats, us


@pytest.mark.parametrize("latency", [3, 10])
@pytest.mark.parametrize("aero", [False, True], ids=["no drag, constant Jacobians", "drag, Jacobians every step"])
def test_a_late_sample_is_fused_at_its_own_time(aero: bool, latency: int) -> None:
    """A filter given each motion-capture sample ``latency`` steps late ends where an on-time filter is.

    At a step ``k`` the late filter has fused the samples taken up to ``k - latency``; an on-time filter fed the
    same IMU readings, commands and those samples (each at the step it was taken) is the specification. Without
    drag and with one Jacobian for the whole flight the filter is linear except for MuJoCo's mean, so the late
    filter's first-order re-propagation must agree to second order (measured 7e-9 m with the 16 vehicle states, 3e-7 m
    with the default filter's wrench and IMU biases: the wrench turns with the attitude) and its covariance to the
    bit; with drag and a fresh Jacobian every step the stored Jacobians are a correction of millimetres stale
    (measured 7e-6 m). A filter that fuses each late sample as if it were current (``ekf.delayed_fusion`` off)
    trails the vehicle by the distance flown in the latency, 0.5 m/s x 6-20 ms: 3-10 mm.
    """
    plant = Plant.from_path("os4", aero=aero)
    dt, every, n = plant.timestep, 5, 200
    imus, pos, quats, us = _recorded_flight(plant, n, 0.5, seed=1)
    x0 = plant.add(plant.hover_state([0, 0, 1.0]), np.r_[np.zeros(6), 0.5, np.zeros(plant.nx - 7)])
    # The wrench's adaptive level is off: it is decided from the IMU's NIS against the prior of the moment, which a
    # late sample changes (the on-time filter would raise it at other steps); the oracle test below covers it.
    opts = {"nis_gate": 1.0, "jacobian_every": 1 if aero else 1_000_000, "jacobian_tol": 0.0, "sigma0": 1e-5,
            "wrench_adapt_force": 0.0, "wrench_adapt_torque": 0.0}  # fmt: skip
    late_cfg = SensorConfig(mocap_latency=latency * dt)

    def meas(k: int, s: int | None) -> Measurement:  # IMU of step k, the sample taken at s (None: no sample)
        j = k if s is None else s
        return Measurement(True, s is not None, False, imus[k].copy(), pos[j].copy(), quats[j].copy(),
                           np.zeros(plant.ns))  # fmt: skip

    def on_time(k_end: int) -> EKF:
        b = EKF(plant, x0, ON_TIME, NoiseConfig(), EKFConfig(**opts), dt=dt)
        for k in range(k_end + 1):
            b.update(meas(k, k if k % every == 0 and k <= k_end - latency else None))
            if k < k_end:
                b.predict(us[k])
        return b

    late = EKF(plant, x0, late_cfg, NoiseConfig(), EKFConfig(**opts), dt=dt)
    naive = EKF(plant, x0, late_cfg, NoiseConfig(), EKFConfig(**opts, delayed_fusion=False), dt=dt)
    assert (late.latency, naive.latency) == (latency, 0)
    err_late, err_naive, err_P = 0.0, 0.0, 0.0
    for k in range(n):
        s = k - latency if k >= latency and (k - latency) % every == 0 else None
        late.update(meas(k, s))
        naive.update(meas(k, s))
        if k > 50 and k % 37 == 0:
            ref = on_time(k)
            err_late = max(err_late, np.abs(plant.diff(late.x, ref.x)[:3]).max())
            err_naive = max(err_naive, np.abs(plant.diff(naive.x, ref.x)[:3]).max())
            err_P = max(err_P, np.abs(late.P - ref.P).max() / np.abs(ref.P).max())
        late.predict(us[k])
        naive.predict(us[k])
    assert err_late <= (2e-5 if aero else 1e-6)
    assert err_P <= (1e-3 if aero else 1e-12)
    assert err_naive >= 0.5 * 0.5 * latency * dt  # at least half the distance flown in the latency


def _late_against_oracle(os4: Plant, cfg: EKFConfig, lat: int, every: int, imus, pos, quats, us) -> EKF:
    """The compiled late filter and the NumPy oracle's full re-propagation on one recorded flight, step by step.

    Every counter, NIS, the state and P must agree at every step; returns the compiled filter.
    """
    dt = os4.timestep
    x0 = os4.add(os4.hover_state([0, 0, 1.0]), np.r_[np.zeros(6), 0.3, np.zeros(os4.nx - 7)])
    a = EKF(os4, x0, SensorConfig(mocap_latency=lat * dt), NoiseConfig(), cfg, dt=dt)
    ref = DelayedFusionReference(EKF(os4, x0, ON_TIME, NoiseConfig(), cfg, dt=dt), lat)
    b = ref.ekf
    assert a.latency == lat
    for k in range(len(imus)):
        s = k - lat
        has = s >= 0 and s % every == 0
        j = s if has else k
        meas = Measurement(True, has, False, imus[k].copy(), pos[j].copy(), quats[j].copy(), np.zeros(os4.ns))
        st_a = a.update(meas)
        st_b = ref.update(meas)
        assert (st_a.dof, st_a.rejected) == (st_b.dof, st_b.rejected), k
        np.testing.assert_allclose(st_a.nis, st_b.nis, rtol=1e-7, equal_nan=True, err_msg=str(k))
        np.testing.assert_array_equal(a.pack.cnt[:CNT_LATE_FULL], b.pack.cnt[:CNT_LATE_FULL])
        # P's entries span 1e-20 .. 3e-3: compared as a whole. The two updates round differently and 28 states with
        # weakly observable biases amplify it (1e-8 after the gates' inflations); a stored Jacobian one step off
        # would differ by ~1e-4.
        assert np.abs(a.P - b.P).max() <= 1e-7 * np.abs(b.P).max(), k
        np.testing.assert_allclose(os4.diff(a.x, b.x), 0.0, atol=1e-7, err_msg=str(k))
        np.testing.assert_allclose(a.dist, b.dist, atol=1e-7, err_msg=str(k))
        a.predict(us[k])
        ref.predict(us[k])
    return a


def test_delayed_fusion_matches_the_numpy_oracle(os4: Plant) -> None:
    """The compiled delayed fusion, step by step against ``tests/oracles/ekf_numpy.DelayedFusionReference``.

    Every branch the loop can take: 7 steps of latency with a sample every 5 (two samples in flight at once), the
    disturbance and IMU-bias states, a repeated (stale) sample, two motion-capture samples 5 cm off (rejected: the
    motion capture's gate timeout, 2 samples at ``gate_timeout`` 0.02 s, reopens it at the sample's step), and
    accelerometer readings 1 m/s^2 off for 11 steps until the IMU's timeout (10 steps) inflates P at the current
    step — an inflation the later re-propagations must replay. Both filters must agree on every counter, NIS, the
    state and P at every step.
    """
    lat, every, n = 7, 5, 130
    imus, pos, quats, us = _recorded_flight(os4, n, 0.3, seed=2)
    for k in (60, 65):
        pos[k] = pos[k] + [0.05, 0.0, 0.0]  # rejected samples: the second reopens the gate (at step 65)
    pos[40] = pos[35]  # sample 40 repeats sample 35: stale
    quats[40] = quats[35]
    for k in range(95, 106):
        imus[k] = imus[k] + [0, 0, 0, 1.0, 0, 0]  # IMU rejected: its timeout fires at step 104
    cfg = EKFConfig(gate_timeout=0.02, disturbance=True, imu_bias=True, sigma0=1e-5)
    a = _late_against_oracle(os4, cfg, lat, every, imus, pos, quats, us)
    assert a.stale_total == 1
    assert a.gate_resets >= 2  # the motion capture's (at a late sample's step, on its arrival) and the IMU's (step 104)
    assert 1 <= a.late_full_total < 25  # the reopened sample ran in full, the others on the low-rank factor


def test_the_low_rank_re_propagation_falls_back_where_the_gate_flips(os4: Plant) -> None:
    """IMU gates at their median NIS: the corrected chain's innovations often fall on the other side of the gate.

    Half the IMU readings are rejected, and a late sample's correction moves the later steps' innovations by
    ``H dm``, so the re-propagated chain keeps or drops updates the stored one did not — the case the low-rank
    form cannot carry (:mod:`quadmj.estimation.late`), re-run in full from that step. Both paths must agree with
    the oracle's full re-propagation; both must be taken.
    """
    lat, every = 7, 5
    imus, pos, quats, us = _recorded_flight(os4, 200, 0.3, seed=5)
    cfg = EKFConfig(nis_gate=0.5, gate_timeout=0.0, disturbance=True, imu_bias=True, sigma0=1e-5)
    a = _late_against_oracle(os4, cfg, lat, every, imus, pos, quats, us)
    samples = (200 - lat - 1) // every + 1
    assert 0 < a.late_full_total < samples, (a.late_full_total, samples)


# ---------------------------------------------------------------------------------------------- the bias test
def _phantom_run(os4: Plant, late: bool) -> tuple[EKF, EKF, list]:
    """Two filters carrying a learned force of 0.4 N (x) that the motion capture contradicts: each sample 1 cm
    behind the prediction against it (the signature of an accelerometer bias taken for a force), the IMU as
    predicted. One filter runs the compiled stages, the other the NumPy oracle (on time, or delayed by 7 steps)."""
    lat = 7 if late else 0
    cfg = EKFConfig()  # the default: wrench and IMU biases, the bias test on
    a = EKF(os4, os4.hover_state([0, 0, 1.0]), SensorConfig(mocap_latency=lat * 0.002), NoiseConfig(), cfg, 0.002)
    b = EKF(os4, os4.hover_state([0, 0, 1.0]), ON_TIME, NoiseConfig(), cfg, 0.002)
    ref = DelayedFusionReference(b, lat) if late else None
    for e in (a, b):
        e.dist[:3] = [0.4, 0.0, 0.0]
    rng = np.random.default_rng(1)
    taken: list = []  # (pos, quat) of each step's mocap sample, delivered lat steps later
    log = []
    for k in range(80):
        u = os4.hover_ctrl + rng.normal(scale=0.002, size=os4.nu)
        a.predict(u)
        b.predict(u)
        imu = a.h_pred[a.rows_imu] + rng.normal(scale=1e-4, size=6)
        taken.append((a.h_pred[a.rows_mp] - [0.01, 0.0, 0.0], a.h_pred[a.sl_mq].copy()))
        s = k - lat
        has = s >= 0 and s % 5 == 0
        pos, quat = taken[s] if has else taken[k]
        meas = Measurement(True, has, False, imu, pos.copy(), quat.copy(), np.zeros(os4.ns))
        st_a = a.update(meas)
        st_b = ref.update(meas) if late else update_reference(b, meas)
        assert (st_a.dof, st_a.rejected) == (st_b.dof, st_b.rejected), k
        counts = [EkfAdapt.ALARMS, EkfAdapt.SINCE]  # alarms, samples since df
        np.testing.assert_array_equal(a.pack.adapt[counts], b.pack.adapt[counts])
        cusum = EkfAdapt.CUSUM
        np.testing.assert_allclose(a.pack.adapt[cusum], b.pack.adapt[cusum], rtol=1e-9, atol=1e-12)
        # The bias test reads the accelerometer site's rotation at the prior, on time (the FD call's perturbed
        # evaluation is undone after it) and late (the test runs before that call): measured 2e-11.
        tol_P, tol_d = 1e-7, 1e-9
        assert np.abs(a.P - b.P).max() <= tol_P * np.abs(b.P).max(), k
        np.testing.assert_allclose(a.dist, b.dist, atol=tol_d, err_msg=str(k))
        log.append((a.bias_alarms, a.dist.copy()))
    return a, b, log


@pytest.mark.parametrize("late", [False, True], ids=["on time", "7 steps late"])
def test_the_bias_test_matches_the_numpy_oracle_and_moves_the_force_to_the_bias(os4: Plant, late: bool) -> None:
    """``adapt.bias_test`` against ``tests/oracles/ekf_numpy.bias_test_reference``, on time and through the delayed
    fusion (its re-initialization must be carried forward by the re-propagation): every counter, P and the
    parameter states agree at every step. And it does what it is for: the CUSUM reaches its threshold (8) within
    a few samples 1 cm behind (each about +2.5 sigma against the force), the alarm fires, and the motion capture
    then moves the phantom force into the accelerometer bias (0.4 N / 0.65 kg = 0.62 m/s^2): the force estimate
    falls below half its start and the x bias rises past 0.2 m/s^2 within the 80 steps."""
    a, _, log = _phantom_run(os4, late)
    assert a.bias_alarms >= 1
    first = next(k for k, (n, _) in enumerate(log) if n >= 1)
    assert first <= 40 + (7 if late else 0), first  # the late samples' evidence arrives 7 steps later
    f_x, b_x = a.dist[0], a.dist[a.n_dist + 3]
    assert f_x < 0.2 and b_x > 0.2, a.dist
