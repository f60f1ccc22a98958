"""Rotor loss (issue 13, item 5): the rotor monitor (quadmj.estimation.rotor_monitor) finds a rotor at 0 % from
the wrench the IMU measures; on a quadrotor the flight then ends with status rotor_lost, its log written.

Oracles: the fault's own onset (truth, known to the test only), and the campaign's other faults, none of which
may be taken for a lost rotor.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from quadmj.cli import main
from quadmj.config import load_scenario
from quadmj.faultspec import CAMPAIGN, parse_fault
from quadmj.flight.setup import prepare
from quadmj.flight.sim import fly
from quadmj.plant import Plant
from quadmj.runlog import load_run


@pytest.mark.parametrize(("spec", "suite"), [("rotor:0@2x0", []), ("rotor:2@1.5x0", ["--paper"])])
def test_a_dead_rotor_on_a_quadrotor_ends_the_flight_rotor_lost(capsys, tmp_path, spec, suite) -> None:
    """Detected within 0.2 s of the fault (IMU suite and the seed's full-state suite); one line, exit 2; the
    run directory holds the log up to the detection and status rotor_lost (no divergence, no NaN). With the
    relaxed hover off (``ekf.relaxed_hover = false``; on, the flight lands: tests/integration/test_relaxed_flight)."""
    out = tmp_path / "run"
    code = main(["fly", "hover", "--duration", "5", "--fault", spec, "--out", str(out), "--quiet", "--no-rrd",
                 "--set", "ekf.relaxed_hover=false", *suite])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "lost: its effectiveness in the measured wrench" in err[0], err
    m = json.loads((out / "metrics.json").read_text())
    onset = parse_fault(spec).onset
    assert m["status"] == "rotor_lost" and m["rotor_lost_index"] == int(spec[6])
    assert 0.0 < m["rotor_lost_delay_s"] <= 0.2 and m["rotor_lost_detected_s"] == pytest.approx(onset + m[
        "rotor_lost_delay_s"])  # fmt: skip
    run = load_run(out)
    assert run.status == "rotor_lost" and run.t[-1] >= m["rotor_lost_detected_s"] - 0.05
    assert np.all(np.isfinite(run.pos)) and np.abs(run.pos - run.pos[0]).max() < 1.0  # ended before it fell far


def test_no_fault_of_the_campaign_is_taken_for_a_lost_rotor(os4: Plant) -> None:
    """Every single fault of the campaign (gusts, wind, IMU biases, mocap faults, weak rotors down to 65 %) on a
    short helix B: no rotor found lost; the monitor's least effectiveness of an asked rotor stays above 0.5."""
    for spec in CAMPAIGN:
        f = parse_fault(spec)
        over = [o.replace("=5.0", "=3.0") if "start=5.0" in o or "time=5.0" in o else o for o in f.overrides]
        cfg = load_scenario("helix-b", overrides=["run.duration=6", "run.settle_time=1", *over])
        m = fly(prepare(os4, cfg), keep_log=False, raise_on_divergence=False).metrics
        assert m["status"] == "ok", (spec, m.get("error"))
        assert "rotor_lost_index" not in m, spec


DATA = __import__("pathlib").Path(__file__).resolve().parents[1] / "data"


def test_a_hexacopter_that_can_hover_without_the_rotor_flies_on() -> None:
    """PPNNPN hexacopter (tests/data/hex6_ppnnpn.xml), rotor 1 at 0 % from 2 s: found in 0.1 s, the reference
    allocated and the TVLQR re-solved without it, and the hover goes on (back within 5 cm; measured peak 0.11 m)."""
    plant = Plant.from_path(DATA / "hex6_ppnnpn.xml")
    cfg = load_scenario("hover", overrides=["run.duration=6", f"run.model=\"{DATA / 'hex6_ppnnpn.xml'}\"",
                                            "faults.rotor_index=0", "faults.rotor_start=2", "faults.rotor_scale=0"])
    res = fly(prepare(plant, cfg), keep_log=True, raise_on_divergence=False)
    m = res.metrics
    assert m["status"] == "ok" and m["rotor_lost_handling"] == "re-solved" and m["rotor_lost_delay_s"] <= 0.2
    assert m["pos_max_err_m"] < 0.2
    qa = plant.qpos_adr
    end = res.log["state"][-250:, qa : qa + 3] - res.log["ref"][-250:, qa : qa + 3]
    assert np.linalg.norm(end, axis=1).max() < 0.05  # back on its reference by the end
    # The lost rotor is commanded nothing after the re-solve.
    k = int(round((m["rotor_lost_detected_s"] + 0.01) / cfg.run.control_dt))
    assert np.abs(res.log["ctrl"][k:, plant.rotors[0].actuator_id]).max() == 0.0


def test_a_hexacopter_that_cannot_hover_without_the_rotor_ends_rotor_lost() -> None:
    """PNPNPN hexacopter: without a rotor, hover needs the opposite one at zero (no control left): rotor_lost."""
    from quadmj.estimation.rotor_monitor import hover_margin

    plant = Plant.from_path(DATA / "hex6_pnpnpn.xml")
    assert all(abs(hover_margin(plant, r.actuator_id)) < 1e-9 for r in plant.rotors)
    cfg = load_scenario("hover", overrides=["run.duration=4", f"run.model=\"{DATA / 'hex6_pnpnpn.xml'}\"",
                                            "faults.rotor_index=0", "faults.rotor_start=2", "faults.rotor_scale=0",
                                            "ekf.relaxed_hover=false"])  # heading held (test_relaxed_flight)
    m = fly(prepare(plant, cfg), keep_log=False, raise_on_divergence=False).metrics
    assert m["status"] == "rotor_lost" and "no control left" in m["error"]


def test_a_replanned_flight_that_loses_a_rotor_maps_its_rows_and_reaches_the_goal(tmp_path) -> None:
    """``fly convex --replan 20`` on the PPNNPN hexacopter, rotor 1 at 0 % mid-move: the take-overs' rows after the
    loss are re-allocated too (mapped: a re-plan's window is its own), and the goal is reached within 1 cm."""
    out = tmp_path / "run"
    assert main(["fly", "convex", "--model", str(DATA / "hex6_ppnnpn.xml"), "--start=0,0,1", "--goal=1,0.5,1.1",
                 "--tf", "4", "--replan", "20", "--fault", "rotor:0@1.5x0", "--out", str(out), "--quiet",
                 "--no-rrd"]) == 0  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "ok" and m["rotor_lost_handling"] == "re-mapped" and m["rotor_lost_delay_s"] <= 0.2
    assert m["goal_err_m"] <= 0.01
    run = load_run(out)
    col = Plant.from_path(DATA / "hex6_ppnnpn.xml").rotors[0].actuator_id
    after = run.t >= m["rotor_lost_detected_s"] + 0.01
    assert np.abs(run.log["ctrl"][after, col]).max() == 0.0  # the lost rotor is commanded nothing after it


def test_the_bodys_own_drag_at_speed_is_not_taken_for_a_lost_rotor(tmp_path) -> None:
    """The cf2's fuel-optimal 9.2 m in 3 s: at 4.4 m/s its body drag (MuJoCo's fluid forces, which the rotor drag
    model leaves out; with run.aero = false every rotor reads 0.99-1.01 there) took from
    every rotor alike, each read 0.13-0.22 alone (explaining 0.89) and rotor 1 was found lost at 0.9 s: the flight
    then landed 3.7 m short. A constant body force explains that window's deficit (0.999) and no rotor's torque is
    missing, so the monitor gives no verdict (:meth:`RotorMonitor.force_fit`); the flight reaches its goal as with
    the monitor off (RMSE 2.7 mm, goal error 1.0 mm)."""
    out = tmp_path / "run"
    code = main(["fly", "convex", "--model", "cf2", "--start", "0,0,1", "--goal", "9.2,0,1", "--tf", "3",
                 "--objective", "fuel", "--quiet", "--no-rrd", "--out", str(out)])  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert code == 0 and m["status"] == "ok" and "rotor_lost_index" not in m, m.get("rotor_lost_index")
    assert m["goal_err_m"] < 0.01 and m["pos_rmse_m"] < 0.01


def test_the_body_force_hypothesis_leaves_a_lost_rotors_torque() -> None:
    """A rotor dead in the truth (open loop from hover, the full-state suite): the constant body force explains
    only the force part of the deficit, the rotor's own hypothesis all of it, so the force vetoes nothing. An
    unmodelled body force alone (every rotor's thrust short by the same fraction) is explained by the force."""
    from quadmj.control.relaxed import lost_plant
    from quadmj.estimation.rotor_monitor import RotorMonitor

    def open_loop(plant: Plant, lost: list[int], n: int) -> tuple[np.ndarray, np.ndarray]:
        truth = lost_plant(plant, lost) if lost else plant
        d = truth.make_data(plant.hover_state(np.array([0.0, 0.0, 1.0])))
        rows = []
        for _ in range(n):
            rows.append(plant.get_state(d))
            truth.step(d, plant.hover_ctrl, max(1, int(round(0.002 / plant.timestep))))
        return np.array(rows), np.tile(plant.hover_ctrl, (n, 1))

    for model in ("cf2", "x250", str(DATA / "hex6_pnpnpn.xml")):
        plant = Plant.from_path(model)
        mon = RotorMonitor(plant, 0.002, imu=False)
        S, u = open_loop(plant, [0], mon.window)
        s, ex = mon.effectiveness(S, u, S)
        assert s[0] < 0.1 and ex[0] > 0.95
        assert mon.force_fit() < 0.95 and not mon._force_explains(float(ex[0])), (model, mon.force_fit())
        S, u = open_loop(plant, [], mon.window)
        est, asked = S.copy(), u.copy()  # every rotor asked 1.6x what it gives: a force short along the thrust
        asked[:, [r.actuator_id for r in plant.rotors]] *= 1.6
        est[:, plant.model.nq + plant.model.nv :] *= 1.6  # the rotor states the monitor reads as the forces asked
        s, ex = mon.effectiveness(est, asked, S)
        assert mon.force_fit() > 0.95 and mon._force_explains(float(np.max(ex))), (model, mon.force_fit(), ex)
