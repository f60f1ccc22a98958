"""Convex guidance flown end to end by the LQG at the controller's rate (the seed's unfinished Sec. III.D)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from quadmj.cli import main
from quadmj.cli.convex import flight_plan
from quadmj.guidance import Limits
from quadmj.plant import Plant
from quadmj.runlog import load_run


def test_flyable_limits_come_from_the_airframe(os4: Plant, x250: Plant) -> None:
    """Thrust rate bound = 3 rad/s x g; its change from 15 % of the roll/pitch authority; stiffer x250, larger snap."""
    a, b = Limits.for_flight(os4), Limits.for_flight(x250)
    assert a.jerk_max == pytest.approx(3.0 * 9.81)
    assert a.thrust_max == pytest.approx(0.9 * os4.thrust_max.sum())
    assert b.snap_max > a.snap_max  # x250: smaller inertia, more torque per newton of headroom


def test_compare_energy_beats_minsnap_and_tracks(tmp_path, capsys, monkeypatch) -> None:
    """9.2 m rest-to-rest in 3 s: the minimum-energy plan uses less *measured* rotor energy than minimum-snap.

    Measured here: about 5 % (open loop without the flyability limits the saving is ~8 %). Without ``--out`` the
    three flights go into one ``runs/<time>_compare_3s`` directory that says it is a compare one and ended ``ok``.
    """
    from quadmj.errors import RunLogError
    from quadmj.runlog import load_run

    monkeypatch.setenv("QUADMJ_RUNS", str(tmp_path / "runs"))
    assert main(["compare", "--no-rrd"]) == 0
    (out,) = (tmp_path / "runs").iterdir()
    assert out.name.endswith("_compare_3s")
    parent = json.loads((out / "meta.json").read_text())
    assert parent["kind"] == "compare" and parent["status"] == "ok" and parent["flights"] == ["energy", "fuel",
                                                                                                 "minsnap"]  # fmt: skip
    with pytest.raises(RunLogError, match="a quadmj compare directory .status ok., not one flight's run"):
        load_run(out)
    summary = json.loads((out / "compare.json").read_text())
    rows = {r["objective"]: r for r in summary["plans"]}
    assert set(rows) == {"energy", "fuel", "minsnap"}
    assert rows["energy"]["measured_energy_J"] < rows["minsnap"]["measured_energy_J"]
    assert rows["energy"]["energy_vs_minsnap"] < -0.02
    for r in rows.values():
        assert r["status"] == "ok"
        assert r["pos_rmse_m"] < 0.005  # the LQG follows each plan within 5 mm RMSE
        # The flight spends what the plan said it would, to 3 %.
        assert r["measured_energy_J"] == pytest.approx(r["planned_energy_J"], rel=0.03)
    assert "energy" in capsys.readouterr().out
    for name in rows:  # every run directory names only files it has (the minimum-snap plan has no plan.json)
        meta = json.loads((out / name / "meta.json").read_text())
        if "plan_file" in meta:
            assert (out / name / meta["plan_file"]).is_file(), name
    assert "plan_file" not in json.loads((out / "minsnap" / "meta.json").read_text())


def test_fly_convex_with_a_keep_out_sphere(tmp_path, capsys) -> None:
    out = tmp_path / "run"
    code = main(["fly", "convex", "--start", "0,0,1", "--goal", "4,0,1", "--tf", "3", "--obstacle",
                 "sphere:2,0,1,0.5", "--out", str(out), "--quiet", "--no-rrd"])  # fmt: skip
    assert code == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["plan_file"] == "plan.json"
    plan = json.loads((out / "plan.json").read_text())
    r = np.array(plan["r"])
    assert np.min(np.linalg.norm(r - [2, 0, 1], axis=1)) >= 0.5 - 1e-6  # every knot outside the sphere
    flown = load_run(out).pos
    assert np.min(np.linalg.norm(flown - [2, 0, 1], axis=1)) > 0.45  # and the flight stays out too (5 cm slack)


def test_seed_fuel_plan_is_refused_with_the_reason(capsys) -> None:
    """The seed's Problem 4 has no thrust-rate limit: its bang-bang plan cannot be flown, and the error says so."""
    code = main(["fly", "convex", "--objective", "seed-fuel", "--goal", "4,0,1", "--tf", "3", "--quiet", "--no-rrd"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "thrust-rate limit" in err[0]


def test_plans_for_every_objective(os4: Plant) -> None:
    for obj in ("energy", "fuel", "minsnap"):
        plan = flight_plan(os4, np.array([0, 0, 1.0]), np.array([3, 1, 1.5]), 3.0, obj)
        p, v, a, _ = plan.sample(np.array([0.0, 3.0]))
        np.testing.assert_allclose(p[0], [0, 0, 1], atol=1e-6)
        np.testing.assert_allclose(p[1], [3, 1, 1.5], atol=1e-6)
        np.testing.assert_allclose(v, 0.0, atol=1e-6)


def test_replanning_around_a_keep_out_is_scvx_at_its_rate_and_fast_between(tmp_path, capsys) -> None:
    """--replan 20 around a sphere: at guidance.scvx_hz (5 Hz: every 4th re-plan) SCvx, or the plan in force kept
    where it still clears the zones as seen and the vehicle is near it; the fast convex re-plan between, flown
    only when it clears; every plan flown clears the planner's zones between knots, the vehicle stays out of the
    sphere, and the re-plans kept because a fast one crossed the zone are said. With no margin (no room for the
    tracking error) nothing is kept at a tick: SCvx at every 4th re-plan."""
    from quadmj.guidance.inflight_zones import KEEP_DEVIATION_FRAC
    from quadmj.guidance.obstacles import obstacle_from_dict
    from quadmj.guidance.plan import Plan
    from quadmj.guidance.scvx import min_clearance

    argv = ["fly", "convex", "--start=0,0,1", "--goal=4,2,1.5", "--tf", "4", "--replan", "20", "--obstacle",
            "sphere:2,1,1.25,0.4", "--quiet", "--no-rrd"]  # fmt: skip
    bare = tmp_path / "no-margin"
    assert main([*argv, "--out", str(bare), "--set", "guidance.keepout_margin=0"]) == 0
    events = [json.loads(line) for line in (bare / "replans.jsonl").read_text().splitlines()]
    scvx = [e for e in events if e["solver"] == "scvx"]
    assert not any("SCvx not re-run" in e["reason"] for e in events)
    assert len(scvx) >= 3 and np.diff([e["k"] for e in scvx]).max() <= 4 * (events[1]["k"] - events[0]["k"])

    out = tmp_path / "run"
    assert main([*argv, "--out", str(out)]) == 0
    assert "by SCvx" in capsys.readouterr().out
    events = [json.loads(line) for line in (out / "replans.jsonl").read_text().splitlines()]
    scvx = [e for e in events if e["solver"] == "scvx"]
    kept = [e for e in events if e["status"] == "keep"]
    in_force = [e for e in kept if "SCvx not re-run" in e["reason"]]
    assert scvx and in_force and len(scvx) <= len(events) // 4 + 2
    period = events[1]["k"] - events[0]["k"]
    # every fourth re-plan at least: SCvx, or the plan in force kept near the vehicle
    ticks = sorted(e["k"] for e in scvx + in_force)
    assert np.diff(ticks).max() <= 4 * period
    assert all(e["deviation_m"] <= KEEP_DEVIATION_FRAC * 0.05 for e in in_force)  # guidance.keepout_margin
    flown = [e for e in events if e["plan"] is not None]
    assert any(e["solver"] == "ipm" for e in flown)  # fast re-plans were flown (once past the sphere)
    for e in flown:
        zones = [obstacle_from_dict(z) for z in e["zones"]]
        assert np.all(min_clearance(Plan.from_dict(e["plan"]), zones, per_interval=50) >= -1e-6), e["k"]
    for e in kept:
        assert e["plan"] is None and "keep-out" in e["reason"]
    m = json.loads((out / "metrics.json").read_text())
    assert m["replan_scvx"] == len(scvx) and m["replan_kept"] == len(kept)
    assert m["keepout_entered"] is False and m["min_clearance_m"] > 0.0


def test_compare_shows_each_flights_status_and_does_not_compare_one_that_did_not_end_ok(tmp_path, capsys) -> None:
    """An arm that lost a rotor (or did not end ok) flew another path: its energy was printed as a saving against
    minimum-snap (+14.6 %, a landing 3.7 m short) with no status shown. Each row now says its status; its energy is
    not compared (None in compare.json, '—' in the table), and the table says which arms were not."""
    from types import SimpleNamespace

    from quadmj.cli.convex import _write_compare

    def row(objective: str, status: str, energy: float) -> dict:
        return {"objective": objective, "planned_energy_J": 4.0, "measured_energy_J": energy,
                "measured_energy_total_J": energy, "pos_rmse_m": 0.002, "pos_max_err_m": 0.005,
                "est_pos_rmse_m": 0.001, "status": status, "run_dir": str(tmp_path / objective)}  # fmt: skip

    rows = [row("energy", "ok", 3.8), row("fuel", "rotor_lost_landed", 4.6), row("minsnap", "ok", 4.0)]
    _write_compare(tmp_path, rows, np.zeros(3), np.ones(3), 3.0, SimpleNamespace(source="cf2.xml"))
    got = {r["objective"]: r for r in json.loads((tmp_path / "compare.json").read_text())["plans"]}
    assert got["energy"]["energy_vs_minsnap"] == pytest.approx(-0.05)
    assert got["fuel"]["energy_vs_minsnap"] is None and got["minsnap"]["energy_vs_minsnap"] == 0.0
    out = capsys.readouterr().out
    fuel = next(line for line in out.splitlines() if line.strip().startswith("fuel"))
    assert "—" in fuel and fuel.endswith("rotor_lost_landed")
    assert "not compared: fuel did not end ok" in out
