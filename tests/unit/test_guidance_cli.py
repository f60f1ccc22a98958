"""``quadmj plan``: writes a plan (and a figure); a user's mistake is one line on stderr and exit code 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from quadmj import cli
from quadmj.guidance import Plan
from quadmj.guidance.plan import PLAN_KEYS

LIMITS = ["--mass", "0.65", "--thrust-max", "14"]


@pytest.fixture
def plan_cli(monkeypatch):
    # Only this subcommand, so the test does not depend on the other commands' imports.
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("quadmj.cli.plan",))
    return cli.main


def test_plan_is_registered_in_the_cli():
    assert "quadmj.cli.plan" in cli.COMMAND_MODULES


def test_plan_writes_json_and_figure(plan_cli, tmp_path, capsys):
    out, png = tmp_path / "plan.json", tmp_path / "plan.png"
    code = plan_cli(["plan", "--start", "0,0,1", "--goal", "3,2,1.5", "--tf", "2.5", "--nodes", "20", *LIMITS,
                     "--out", str(out), "--plot", str(png)])  # fmt: skip
    assert code == 0
    assert tuple(json.loads(out.read_text())) == PLAN_KEYS
    plan = Plan.from_json(out)
    assert plan.objective == "energy" and plan.tf == 2.5 and plan.nodes == 20
    assert np.abs(plan.r[-1] - [3, 2, 1.5]).max() < 1e-6
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    line = capsys.readouterr().out.strip()
    assert line.startswith("plan: energy, t_f = 2.500 s") and str(out) in line


def test_plan_free_tf_with_obstacle_and_negative_coordinates(plan_cli, tmp_path):
    out = tmp_path / "p.json"
    code = plan_cli(["plan", "--start=-2,0.1,1", "--goal", "2,0.1,1", "--free-tf", "--nodes", "12", *LIMITS,
                     "--obstacle", "cylinder:0,0,1", "--out", str(out)])  # fmt: skip
    assert code == 0
    plan = Plan.from_json(out)
    assert len(plan.obstacles) == 1 and plan.obstacles[0].radius == 1.0
    assert np.hypot(plan.r[:, 0], plan.r[:, 1]).min() >= 1.0 - 1e-6


def test_plan_with_the_shipped_airframe(plan_cli, tmp_path):
    """With an airframe the plan has the limits a flown plan needs (``Limits.for_flight``: 90 % of the thrust, a
    floor of 0.7 mg), as ``fly convex`` plans; the seed's ``seed-fuel`` keeps the whole range (4 x 3.5126 N)."""
    out = tmp_path / "p.json"
    args = ["plan", "--start", "0,0,1", "--goal", "1,0,1", "--tf", "2", "--nodes", "10", "--out", str(out)]
    assert plan_cli(args) == 0
    plan = Plan.from_json(out)
    assert plan.mass == pytest.approx(0.65) and plan.thrust_max == pytest.approx(0.9 * 4 * 3.5126)
    assert plan.thrust_min == pytest.approx(0.7 * 0.65 * 9.81, rel=1e-3)
    assert plan_cli([*args[:-2], "--objective", "seed-fuel", "--out", str(out)]) == 0
    assert Plan.from_json(out).thrust_max == pytest.approx(4 * 3.5126)


@pytest.mark.parametrize("extra", [[], ["--obstacle", "sphere:1.5,0.5,1.25,0.3"], ["--free-tf"]])
def test_a_saved_plan_is_flown_as_planned(tmp_path, extra):
    """``quadmj plan --out p.json`` then ``quadmj fly p.json``: the README's recipe. Planned with the airframe's whole
    thrust range, the flight was refused before take-off (a rotor asked for 6.8 N against its 3.5 N)."""
    import json

    from quadmj.cli import main

    out = tmp_path / ("P.JSON" if extra == ["--free-tf"] else "p.json")  # the suffix in either case
    when = extra if extra == ["--free-tf"] else ["--tf", "3", *extra]
    assert main(["plan", "--start", "0,0,1", "--goal", "3,1,1.5", *when, "--out", str(out)]) == 0
    if extra and extra[0] == "--obstacle":
        assert Plan.from_json(out).keepouts == (extra[1],)  # the zones as given, for the flight's clearance
    run = tmp_path / "run"
    assert main(["fly", str(out), "--quiet", "--no-rrd", "--out", str(run)]) == 0
    m = json.loads((run / "metrics.json").read_text())
    assert m["status"] == "ok" and m["goal_err_m"] < 0.01
    if extra and extra[0] == "--obstacle":
        assert m["min_clearance_m"] > -0.01  # the radius as given, no margin: tracked to within mm of its surface


def test_a_sphere_that_starts_moving_later_is_refused_and_one_moving_from_the_start_is_planned_around(
        plan_cli, tmp_path, capsys):  # fmt: skip
    """A plan predicts a sphere's motion from t = 0: one starting at 0.5 s was planned as if it stood still, and the
    path crossed it at 1.5 s (0.04 m from its centre, radius 0.3 m) while the plan said cleared."""
    from quadmj.guidance.obstacles import parse_obstacle

    out = tmp_path / "p.json"
    base = ["plan", "--start", "0,0,1", "--goal", "3,1,1.5", "--tf", "3", "--out", str(out), "--obstacle"]
    assert plan_cli([*base, "sphere:1.5,1.7,1.25,0.3@0.5:0,-1.2,0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "starts moving at 0.5 s" in err[0] and "--replan" in err[0], err
    assert not out.exists()
    spec = "sphere:1.5,1.7,1.25,0.3@0:0,-0.4,0"
    assert plan_cli([*base, spec]) == 0
    plan = Plan.from_json(out)
    zone = parse_obstacle(spec)
    assert float(zone.clearance_at(plan.r, plan.t).min()) >= -1e-6  # clear of the sphere along its motion


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--start", "0,0", "--goal", "1,0,1", "--tf", "2"], "--start '0,0': expected 3 finite numbers"),
        (["--start", "0,0,1", "--goal", "nan,0,1", "--tf", "2"], "--goal 'nan,0,1'"),
        (["--start", "0,0,1", "--goal", "6.5,6.5,1", "--tf", "1.2"], "t_f = 1.2 s is too short"),
        (["--start", "0,0,1", "--goal", "1,0,1", "--tf", "2", "--obstacle", "cube:1,2,3"], "expected sphere:X,Y,Z,R"),
        (["--start", "0,0,1", "--goal", "1,0,1", "--tf", "nan"], "--tf must be a finite time"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(plan_cli, tmp_path, capsys, args, words):
    code = plan_cli(["plan", *args, *LIMITS, "--out", str(tmp_path / "x.json")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("quadmj: error:") and words in err
    assert not (tmp_path / "x.json").exists()
