"""Flying on after a rotor loss with no hover left (issue 27): the relaxed hover held from the EKF, then a landing.

Laws checked: the estimator keeps tracking at the spin's rates (gyro and delayed motion capture through the
flight's own EKF, no truth in the loop but the sensors); the spin settles at the rate MuJoCo's yaw damping
allows (the equilibrium's, :func:`quadmj.control.relaxed.relaxed_hover`); the vehicle lands at the point below
at the descent rate (<= 1 m/s).
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from quadmj.config import load_scenario
from quadmj.control.relaxed import RelaxedController, lost_plant, relaxed_hover, relaxed_lqr
from quadmj.estimation import EKF
from quadmj.flight.setup import prepare
from quadmj.flight.sim import fly
from quadmj.plant import Plant
from quadmj.sensors import NoiseStreams, SensorModel, mocap_delay

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.mark.parametrize(("model", "lost"), [("cf2", 0), ("x250", 1)])
def test_the_ekf_tracks_the_spin_and_the_lqr_holds_it(model: str, lost: int) -> None:
    """From the relaxed hover, 4 s with the EKF in the loop (IMU + motion capture at 100 Hz, 10 ms late).

    cf2 spins at 47 rad/s (0.47 rad between motion-capture samples): after the first second the attitude
    error stays below 0.2 deg and the position error below 5 mm (measured 0.05 deg, 0.8 mm), and the vehicle
    stays within 3 cm of the held point (the orbit's own radius is a few mm; measured 9 mm cf2, 23 mm x250).
    """
    cfg = load_scenario("hover")
    p = Plant.from_path(model)
    eq = relaxed_hover(p, [lost])
    ctl = RelaxedController(p, relaxed_lqr(p, eq, cfg.run.control_dt), np.array([0.0, 0.0, 1.0]))
    truth = lost_plant(p, [lost])
    x0 = eq.state(p, ctl.center)
    d = truth.make_data(x0)
    sens = SensorModel(p, cfg.sensors, cfg.run.control_dt, 0, NoiseStreams(0), cfg.faults)
    n = int(4.0 / cfg.run.control_dt)
    sens.draw(n)
    ekf = EKF(lost_plant(p, [lost]), x0.copy(), cfg.sensors, cfg.noise, cfg.ekf, cfg.run.control_dt, 1)
    qa, err_att, err_pos, dev = p.qpos_adr, [], [], []
    for k in range(n):
        truth.apply_drag(d)
        mujoco.mj_forward(truth.model, d)
        meas = sens.measure(k, d)
        if sens.latency > 0:
            meas.has_mocap = mocap_delay(sens.late_ok, sens.late_pos, sens.late_quat, k % sens.latency,
                                         meas.has_mocap, meas.mocap_pos, meas.mocap_quat)  # fmt: skip
        ekf.update(meas)
        u = ctl(ekf.x)
        ekf.predict(u)
        truth.step(d, u, 1)
        dx = p.diff(p.get_state(d), ekf.x)
        err_pos.append(np.linalg.norm(dx[:3]))
        err_att.append(np.degrees(np.linalg.norm(dx[3:6])))
        dev.append(np.linalg.norm(d.qpos[qa : qa + 3] - ctl.center))
    late = slice(int(1.0 / cfg.run.control_dt), None)
    assert max(err_att[late]) < 0.2 and max(err_pos[late]) < 0.005
    assert max(dev) < 0.03
    spin = float(d.qvel[3:6] @ eq.axis_B)
    assert spin == pytest.approx(eq.spin_rate, rel=0.01)


@pytest.mark.parametrize("model", ["x250", str(DATA / "hex6_pnpnpn.xml")])
def test_a_rotor_lost_in_hover_is_landed_in_the_relaxed_hover(model: str) -> None:
    """Rotor 0 at 0 % from 2 s: found in 0.1 s, held in the relaxed hover, landed below at <= 1 m/s.

    Measured (seed 0, 2026-12-25): x250 peak 0.30 m from the held point (the tumble after the loss: the rotor
    opposite the lost one can only push one way until the spin builds), settled 0.84 s after the loss, spin
    -18.72 rad/s (equilibrium -18.71), touchdown 0.59 m/s; the PNPNPN hexacopter peak 0.06 m, touchdown 0.52 m/s.
    """
    plant = Plant.from_path(model)
    over = ["run.duration=4", f'run.model="{model}"'] if model.endswith(".xml") else ["run.duration=4"]
    cfg = load_scenario("hover", overrides=[*over, "faults.rotor_index=0", "faults.rotor_start=2",
                                            "faults.rotor_scale=0"])  # fmt: skip
    res = fly(prepare(plant, cfg), keep_log=True, raise_on_divergence=False)
    m = res.metrics
    assert m["status"] == "rotor_lost_landed", m.get("error")
    assert m["rotor_lost_index"] == 0 and m["rotor_lost_delay_s"] <= 0.2
    assert m["touchdown_speed_m_s"] <= 1.0
    assert m["relaxed_settle_s"] is not None and m["relaxed_peak_dev_m"] < 1.5
    eq = relaxed_hover(plant, [0])
    # with yaw damping the spin is pinned by it (measured x250 -18.67 against -18.71); the PNPNPN hexacopter has
    # none (no fluid model, no rotor drag): its spin is held by the LQR alone and is still converging at the end
    # of the hold (measured 11.9 rad/s against 15.5)
    assert m["spin_rate_rad_s"] == pytest.approx(eq.spin_rate, rel=0.02 if eq.yaw_damping > 1e-9 else 0.35)
    # the log runs to the touchdown (its last row: the state before the step that crossed z = 0), below the hold
    qa = plant.qpos_adr
    end = res.log["state"][-1, qa : qa + 3]
    assert end[2] <= 0.05 and np.linalg.norm(end[:2] - np.array(m["relaxed_hold_m"][:2])) < 0.3


def test_an_opposite_pair_lost_in_hover_is_landed_in_the_relaxed_hover(x250: Plant) -> None:
    """Rotors 0 and 3 (an opposite pair) at 0 % from 2 s: found together, held spinning about the thrust axis,
    landed below (Mueller & D'Andrea's two-propeller case).

    The law: without an opposite pair the two rotors left spin the vehicle up about its thrust axis until the yaw
    damping balances their reaction moment (the equilibrium's -27.85 rad/s; the hold's last second reads about
    -26.4, still converging at the damping's time constant). Measured (seed 0, 2026-12-25): peak 59 mm from the
    held point, touchdown 0.50 m/s, detection 0.048 s after the loss.
    """
    cfg = load_scenario("hover", overrides=["run.duration=4", "faults.rotor_index=[0, 3]", "faults.rotor_start=2",
                                            "faults.rotor_scale=0"])  # fmt: skip
    res = fly(prepare(x250, cfg), keep_log=False, raise_on_divergence=False)
    m = res.metrics
    assert m["status"] == "rotor_lost_landed", m.get("error")
    assert m["rotor_lost_index"] == [0, 3] and 0.0 < m["rotor_lost_delay_s"] <= 0.1
    assert m["relaxed_peak_dev_m"] < 0.2 and m["touchdown_speed_m_s"] <= 1.0
    eq = relaxed_hover(x250, [0, 3])
    assert abs(eq.tilt_deg) < 1.0  # the pair's relaxed hover spins about the thrust axis itself
    assert m["spin_rate_rad_s"] == pytest.approx(eq.spin_rate, rel=0.1)


def test_a_touchdown_faster_than_a_landing_ends_rotor_lost_crashed(tmp_path, capsys, monkeypatch) -> None:
    """A relaxed-hover touchdown above the landing bound is no landing: ``rotor_lost_crashed``, exit 2, the speed.

    The x250's loss in hover touches down at 0.59 m/s (the 0.5 m/s descent, a few cm/s of the spin's orbit);
    with the bound lowered to 0.3 m/s that touchdown is a crash, as the os4 pair's 2.4-4.4 m/s ones are with the
    real bound (1 m/s): the run is written up (its metrics, ``touchdown_speed_m_s`` among them) and the command
    ends as a flight that lost its rotor does, one line and exit 2.
    """
    import quadmj.flight.relaxed_landing as rl
    from quadmj.cli import main
    from quadmj.runlog import load_run

    monkeypatch.setattr(rl, "LANDING_MAX_M_S", 0.3)
    out = tmp_path / "run"
    code = main(["fly", "hover", "--model", "x250", "--fault", "rotor:0@2", "--duration", "4", "--out", str(out),
                 "--quiet", "--no-rrd"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "touched down at 0.5" in err and "a landing is at most 0.3 m/s" in err, err
    run = load_run(out)
    assert run.status == "rotor_lost_crashed"
    assert 0.3 < run.metrics["touchdown_speed_m_s"] <= 1.0 and run.metrics["relaxed_peak_dev_m"] < 1.5


def test_a_relaxed_hover_not_reached_from_hover_is_refused_before_the_attempt(os4: Plant) -> None:
    """The os4 without rotor 0 has a relaxed hover (margin 14 %) that no weighting recovers from hover on the model.

    The flight ends ``rotor_lost`` at the detection, the rehearsal's number in its error, instead of tumbling 5 m
    away 2.5 s later (what every seed of a hover and a helix B flight did when it was attempted).
    """
    cfg = load_scenario("hover", overrides=["run.duration=2", "faults.rotor_index=0", "faults.rotor_start=1",
                                            "faults.rotor_scale=0"])  # fmt: skip
    res = fly(prepare(os4, cfg), keep_log=False, raise_on_divergence=False)
    m = res.metrics
    assert m["status"] == "rotor_lost" and m["rotor_lost_index"] == 0 and m["rotor_lost_delay_s"] <= 0.1
    assert "is not reached from hover" in m["error"] and "more than 5 m" in m["error"], m["error"]
    assert "touchdown_speed_m_s" not in m


def test_a_scheduled_loss_is_solved_ahead_on_a_worker_and_flown_the_same(x250: Plant, monkeypatch) -> None:
    """A flight that schedules a rotor loss finds its relaxed plan on a worker thread from take-off, once; the flight
    is the same as one that finds it at the detection (the plan is a function of the airframe and the lost rotors).
    A loss the others fly on with the heading held starts no solve."""
    import threading

    from quadmj.flight import relaxed_landing as rl

    calls = []
    real = rl._solve

    def spy(plant, lost, dt):
        calls.append(threading.current_thread().name)
        return real(plant, lost, dt)

    monkeypatch.setattr(rl, "_solve", spy)
    cfg = load_scenario("hover", overrides=["run.duration=4", 'run.model="x250"', "faults.rotor_index=0",
                                            "faults.rotor_start=2", "faults.rotor_scale=0"])  # fmt: skip
    keys = ("status", "relaxed_peak_dev_m", "touchdown_speed_m_s", "pos_rmse_m", "relaxed_gains", "spin_rate_rad_s")
    flown = {}
    for ahead in (True, False):
        monkeypatch.setattr(rl, "_SOLVED", {})  # no plan from an earlier test in this process
        if not ahead:
            monkeypatch.setattr(rl, "solve_ahead", lambda plant, lost, dt: None)
        calls.clear()
        m = fly(prepare(x250, cfg), raise_on_divergence=False).metrics
        assert m["status"] == "rotor_lost_landed", m.get("error")
        assert calls == (["quadmj-relaxed-ahead"] if ahead else [threading.current_thread().name]), calls
        flown[ahead] = {k: m[k] for k in keys}
    assert flown[True] == flown[False]

    hexa = Plant.from_path(DATA / "hex6_ppnnpn.xml")  # rotor 1 lost: the others hover with the heading held
    monkeypatch.setattr(rl, "_SOLVED", {})
    calls.clear()
    rl._solve_ahead(hexa, (1,), 0.002, rl._key(hexa, (1,), 0.002))
    assert calls == [] and rl._SOLVED == {}


def test_a_sweep_with_a_rotor_loss_reports_the_landings_and_their_metrics(tmp_path, capsys) -> None:
    """``quadmj sweep hover --model x250 --fault rotor:0@1``: each row says it landed, with the relaxed metrics and
    the weighting flown (``relaxed_gains``, a word); campaign.csv counts the landings, the printed table shows them."""
    import csv

    from quadmj.cli import main

    out = tmp_path / "sweep"
    assert main(["sweep", "hover", "--model", "x250", "--fault", "rotor:0@1", "--seeds", "0..1", "--duration", "5",
                 "--scheduler", "inline", "--quiet", "--out", str(out)]) == 0  # fmt: skip
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [r["status"] for r in rows] == ["rotor_lost_landed"] * 2
    for r in rows:
        assert r["relaxed_gains"] == "margin"  # the x250's weighting (docs/guide/relaxed-hover.md)
        assert 0.0 < float(r["relaxed_peak_dev_m"]) < 0.5 and float(r["touchdown_speed_m_s"]) <= 1.0
        assert float(r["rotor_lost_delay_s"]) < 0.1
    (arm,) = list(csv.DictReader((out / "campaign.csv").open()))
    assert arm["landed"] == "2" and arm["crashed"] == "0" and arm["survived"] == "0"
    assert "landed" in capsys.readouterr().out


def test_a_rotor_lost_on_a_replanned_path_around_a_keepout_is_landed_and_measured(tmp_path) -> None:
    """A convex flight re-planned at 20 Hz around a sphere loses rotor 3 at 1 s: re-planning stops, the relaxed hover
    lands it, and the goal and keep-out metrics cover the landing's rows too (they ended the flight with an
    IndexError: the landing outlasts the plan's rows)."""
    import json

    from quadmj.cli import main

    out = tmp_path / "run"
    assert main(["fly", "convex", "--model", "x250", "--start=0,0,1", "--goal=3,1,1.5", "--tf", "4", "--replan", "20",
                 "--obstacle", "sphere:1.5,0.5,1.25,0.3", "--fault", "rotor:3@1.0", "--no-rrd", "--quiet", "--out",
                 str(out)]) == 0  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "rotor_lost_landed" and m["touchdown_speed_m_s"] <= 1.0
    assert m["keepout_entered"] is False and m["min_clearance_m"] > 0.0
    assert m["final_goal_err_m"] > 0.5  # landed below where it was, not at the goal
    events = [json.loads(line) for line in (out / "replans.jsonl").read_text().splitlines()]
    assert max(e["t"] for e in events) < 1.1  # no re-plan after the loss


def test_a_gust_during_the_relaxed_hold_acts_on_the_vehicle(tmp_path) -> None:
    """The scenario's faults act in the relaxed phase too (its loop is written in Python; it flew still air and a
    clean motion capture): a 3 m/s gust 2 s after the loss moves the vehicle off the held point several times more
    than the calm hold does at the same time, and a motion-capture glitch due then is rejected (it was taken as
    delivered by the segment's fault table, computed before the loss)."""
    import json

    from quadmj.cli import main
    from quadmj.runlog import load_run

    def hold_dev(fault: str) -> tuple[float, dict]:
        out = tmp_path / fault.replace("&", "_").replace(":", "_").replace("@", "_")
        assert main(["fly", "hover", "--model", "x250", "--fault", fault, "--duration", "7", "--no-rrd", "--quiet",
                     "--out", str(out)]) == 0  # fmt: skip
        m = json.loads((out / "metrics.json").read_text())
        assert m["status"] == "rotor_lost_landed"
        r = load_run(out)
        t, pos = np.asarray(r.log["t"]), np.asarray(r.log["state"])[:, :3]
        w = (t > 4.0) & (t < 5.5)
        return float(np.linalg.norm(pos[w] - np.array(m["relaxed_hold_m"]), axis=1).max()), r.metrics

    calm, _ = hold_dev("rotor:1@2")
    gusty, _ = hold_dev("rotor:1@2&gust@4")
    assert gusty > 3 * calm and gusty > 0.05
    _, glitch = hold_dev("rotor:1@2&glitch@4.5")  # due 2.5 s after the loss, inside the segment flying then
    _, clean = hold_dev("rotor:1@2x0")
    assert glitch["nis_rejected"] > clean["nis_rejected"]


def test_the_relaxed_phase_keeps_the_flights_sensor_schedule(tmp_path, x250: Plant) -> None:
    """An IMU bias step due after the detection appears at its own time, and the motion capture keeps its phase.

    The relaxed phase draws its noise from the detection on. Before, the draw's first row was taken for the step
    after the segment already drawn (3250 here, the detection at about 1025): a gyro bias due at 4 s acted from the
    detection, 2 s early, and with a 50 Hz motion capture (every 10th step) the samples came on the wrong steps
    (the detection's step is a whole number of 25-step windows, so a rate dividing 25 steps hid it).
    """
    import json

    from quadmj.cli import main
    from quadmj.runlog import load_run

    out = tmp_path / "run"
    assert main(["fly", "hover", "--model", "x250", "--fault", "rotor:1@2&gyro-bias@4:0.5,0,0", "--duration", "6",
                 "--set", "sensors.mocap_rate=50", "--no-rrd", "--quiet", "--out", str(out)]) == 0  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "rotor_lost_landed"
    r = load_run(out)
    t, meas, state = np.asarray(r.log["t"]), np.asarray(r.log["meas"]), np.asarray(r.log["state"])
    det = m["rotor_lost_detected_s"]
    assert 2.0 < det < 2.2
    k = np.round(t / 0.002).astype(int)
    assert np.all(np.diff(k) == 1)  # one row a step across the detection
    rate = state[:, x250.model.nq + x250.dof_adr + 3]  # the true body rate about x [rad/s]
    offset = meas[:, 0] - rate  # the gyro's error: its noise, then the 0.5 rad/s bias from 4 s on
    onset = t[np.flatnonzero(offset > 0.25)[0]]
    assert onset == pytest.approx(4.0, abs=0.003), onset
    has = np.isfinite(meas[:, 6])
    before, after = {int(x) % 10 for x in k[has & (t < det)]}, {int(x) % 10 for x in k[has & (t > det)]}
    assert len(before) == 1 and after == before, (before, after)
