"""The Python API at the package root: the same flights as the CLI, read back, tabled, reported and swept.

The CLI is a parser over :mod:`quadmj.api`; the test that both give the same run compares every logged array
bit for bit (a flight is deterministic given its seed), ``meta.json``'s config and the metrics' keys.
"""

from __future__ import annotations

import doctest
import hashlib
import json
import re

import numpy as np
import pytest

import quadmj
from quadmj.cli import main
from quadmj.errors import ConfigError


def _log_hash(run) -> str:
    h = hashlib.sha256()
    for k in sorted(run.log):
        if k == "step_us":
            continue
        a = np.ascontiguousarray(run.log[k])
        h.update(k.encode() + str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    return h.hexdigest()


def test_the_api_and_the_cli_write_the_same_run(tmp_path) -> None:
    a, b = tmp_path / "cli", tmp_path / "api"
    code = main(["fly", "helix-b", "--seed", "2", "--duration", "1.5", "--set", "lqr.pos_max=0.02",
                 "--fault", "rotor:0@0.5x0.9", "--quiet", "--out", str(a)])  # fmt: skip
    assert code == 0
    run_b = quadmj.fly("helix-b", seed=2, duration=1.5, set=["lqr.pos_max=0.02"], fault="rotor:0@0.5x0.9", out=b)
    run_a = quadmj.load_run(a)
    assert _log_hash(run_a) == _log_hash(run_b)
    assert run_a.meta["config"] == run_b.meta["config"] and run_a.meta["fault"] == run_b.meta["fault"]
    assert set(run_a.metrics) == set(run_b.metrics)
    for name in ("meta.json", "metrics.json", "flight.rrd"):  # the same files, the recording included
        assert (a / name).is_file() and (b / name).is_file()
    assert run_a.metrics["pos_rmse_m"] == run_b.metrics["pos_rmse_m"]


def test_a_flight_from_python_reads_back_tables_and_reports(tmp_path) -> None:
    run = quadmj.fly("helix-b", seed=3, duration=5, out=tmp_path / "run")
    assert run.status == "ok" and run.metrics["status"] == "ok"
    assert run.metrics["pos_rmse_m"] < 0.01  # helix B tracks to a few mm
    df = run.to_pandas()
    assert len(df) == run.n == 2500
    for col in ("t_s", "pos_x_m", "est_pos_z_m", "ref_pos_y_m", "vel_x_m_s", "thrust_0_N", "nees", "energy_J"):
        assert col in df.columns, col
    # the columns are the log's own numbers: the position error recomputed from them
    err = np.linalg.norm(df[["pos_x_m", "pos_y_m", "pos_z_m"]].to_numpy() -
                         df[["ref_pos_x_m", "ref_pos_y_m", "ref_pos_z_m"]].to_numpy(), axis=1)  # fmt: skip
    np.testing.assert_allclose(err, df["pos_err_m"].to_numpy(), rtol=0, atol=1e-12)
    files = run.report(out=tmp_path / "figs")
    assert files and all(p.is_file() for p in files)
    assert main(["report", str(run.run_dir), "--out", str(tmp_path / "cli-figs")]) == 0
    assert main(["view", str(run.run_dir), "--once", "--timeout", "60", "--speed", "50"]) == 0


def test_a_plan_from_python_is_flown_around_its_keepout_with_replanning(tmp_path) -> None:
    plan = quadmj.plan((0, 0, 1), (3, 1, 1.5), 3, obstacles=["sphere:1.5,0.5,1.25,0.3"])
    assert plan.keepouts == ("sphere:1.5,0.5,1.25,0.3",)
    plan.save(tmp_path / "plan.json")
    again = quadmj.load_plan(tmp_path / "plan.json")
    assert again.keepouts == plan.keepouts and np.array_equal(again.r, plan.r)
    run = quadmj.fly(again, replan=20, out=tmp_path / "run")
    m = run.metrics
    assert run.status == "ok" and m["replans"] > 0
    assert m["goal_err_m"] < 0.02  # reaches its goal (measured ~1 mm)
    assert m["min_clearance_m"] > 0 and not m["keepout_entered"]  # the world's sphere, not the widened one
    assert run.meta["scenario"] == "convex-energy"


def test_a_sweep_from_python_returns_its_table(tmp_path) -> None:
    df = quadmj.sweep("hover", range(4), duration=2, out=tmp_path / "sweep", scheduler="inline")
    assert len(df) == 4 and list(df["seed"]) == [0, 1, 2, 3]
    assert set(df["status"]) == {"ok"}
    assert (tmp_path / "sweep" / "campaign.csv").is_file()
    assert df.attrs["sweep_dir"] == str(tmp_path / "sweep")


def test_the_airframe_is_what_info_prints(capsys) -> None:
    a = quadmj.airframe("x250")
    assert main(["info", "--model", "x250", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == a


@pytest.mark.parametrize(
    ("call", "words"),
    [
        (lambda: quadmj.fly("no-such-scenario"), "unknown scenario"),
        (lambda: quadmj.fly("hover", duration=-1), "run.duration"),
        (lambda: quadmj.fly("hover", fault="rotor:9@1"), "rotor"),
        (lambda: quadmj.fly("hover", replan=20), "re-plans a convex plan"),
        (lambda: quadmj.fly(3.0), "flies a scenario name"),
        (lambda: quadmj.fly("hover", viewer="vizzy"), "vizzy"),
        (lambda: quadmj.plan((0, 0, 1), (1, 1), 2), "goal"),
        (lambda: quadmj.plan((0, 0, 1), (1, 1, 1), 0), "tf"),
        (lambda: quadmj.plan((0, 0, 1), (1, 1, 1), 2, objective="snap"), "objective"),
    ],
)
def test_bad_arguments_are_typed_errors_that_leave_nothing(call, words, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("QUADMJ_RUNS", str(tmp_path / "runs"))
    with pytest.raises((ConfigError, ValueError)) as exc:
        call()
    assert words in str(exc.value)
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_the_api_docstring_examples_run(tmp_path, monkeypatch) -> None:
    from quadmj import api
    from quadmj.guidance import plan

    monkeypatch.setenv("QUADMJ_RUNS", str(tmp_path / "runs"))  # their runs go to the default place
    res = doctest.testmod(api, optionflags=doctest.ELLIPSIS)
    assert res.attempted >= 8 and res.failed == 0
    res = doctest.run_docstring_examples(plan.Plan.save, {}, name="Plan.save") or doctest.testmod(plan)
    assert res.failed == 0


def test_a_saved_plan_is_flown_by_the_cli_as_by_the_api(tmp_path) -> None:
    """``quadmj fly PLAN.json`` (a plan from ``quadmj plan --out`` or ``Plan.save``) flies as ``quadmj.fly(plan)``."""
    plan = quadmj.plan((0, 0, 1), (1.5, 0.5, 1.2), 2)
    plan.save(tmp_path / "p.json")
    assert main(["fly", str(tmp_path / "p.json"), "--hold", "0.8", "--quiet", "--no-rrd", "--out",
                 str(tmp_path / "cli")]) == 0  # fmt: skip
    run_b = quadmj.fly(str(tmp_path / "p.json"), hold=0.8, recording=False, out=tmp_path / "api")
    run_a = quadmj.load_run(tmp_path / "cli")
    assert run_a.status == "ok" and _log_hash(run_a) == _log_hash(run_b)
    assert run_a.meta["config"]["run"]["duration"] == pytest.approx(2.8)  # t_f + hold
    with pytest.raises(ConfigError, match="not of a saved plan"):  # its path is the plan's
        _raise_through(["fly", str(tmp_path / "p.json"), "--goal", "1,1,1"])


def _raise_through(argv) -> None:
    from quadmj.cli import build_parser

    args = build_parser().parse_args(argv)
    args.func(args)


@pytest.mark.parametrize(("kw", "words"), [
    ({"seed": 1.5}, "seed must be a whole number >= 0, got 1.5"),  # int(1.5) flew seed 1
    ({"seed": True}, "seed must be a whole number >= 0, got True"),
    ({"seed": "abc"}, "seed must be a whole number"),  # a ValueError
    ({"duration": "x"}, "duration must be a number, got 'x'"),
    ({"fault": 5}, "fault must be a fault spec"),  # an AttributeError ('int' has no strip)
    ({"model": 5}, "model must be a name or a path, got 5"),  # a TypeError from os.fspath
    ({"viewer": "vlc"}, "viewer must be none, viser or rerun"),  # a ValueError from the enum
])  # fmt: skip
def test_a_wrong_type_is_a_config_error_in_words(tmp_path, kw: dict, words: str) -> None:
    """What a user's code holds is taken as what it is, or refused as a ConfigError naming the argument."""
    from quadmj.errors import ConfigError

    with pytest.raises(ConfigError, match=re.escape(words)):
        quadmj.fly("hover", **{"duration": 1.0, **kw}, out=tmp_path / "r")
    assert not (tmp_path / "r").exists()


def test_numpy_numbers_a_list_of_faults_and_rows_of_a_run_are_taken(tmp_path) -> None:
    """A NumPy float (its repr is no TOML number: refused as 'np.float64(1.0)'), NumPy seeds, a list of faults
    (one flight, the faults joined) and ``Run.rows`` (it returned the log reader's Run, without ``to_pandas``)."""
    run = quadmj.fly("hover", duration=np.float64(1.0), seed=np.int64(2), out=tmp_path / "a")
    assert run.status == "ok" and run.meta["config"]["run"]["duration"] == 1.0
    assert run.rows(slice(0, 10)).to_pandas().shape[0] == 10
    run = quadmj.fly("hover", duration=3.0, fault=["rotor:0@1x0.8", "gust@1.5"], out=tmp_path / "b")
    assert run.status == "ok" and run.meta["fault"]["spec"] == "rotor:0@1x0.8&gust@1.5"
    df = quadmj.sweep("hover", np.arange(2), duration=np.float64(1.0), scheduler="inline", out=tmp_path / "s")
    assert list(df["seed"]) == [0, 1]
    from quadmj.errors import ConfigError

    for what, seeds, words in ((None, [0], "got None"), ("hover", 3, "seeds must be a sequence"),
                               ("hover", [0.5], "seeds must be whole numbers"),
                               ("hover", [1, 1], r"seed given twice: \[1\]")):  # fmt: skip
        with pytest.raises(ConfigError, match=words):
            quadmj.sweep(what, seeds, duration=1.0, scheduler="inline")


def test_a_plan_is_flown_on_the_vehicle_it_was_made_for(tmp_path) -> None:
    """A cf2 plan flown on the default os4 was refused mid-set-up as an infeasible reference (a rotor asked 3.6 N
    of 3.5 N) without naming the mismatch; now in words, and flown on the cf2 as asked."""
    from quadmj.errors import ConfigError

    p = quadmj.plan((0, 0, 1), (1, 0, 1), 2, model="cf2")
    with pytest.raises(ConfigError, match=r"made for a 0\.027 kg vehicle and scene\.xml is 0\.65 kg"):
        quadmj.fly(p, out=tmp_path / "os4")
    assert not (tmp_path / "os4").exists()
    assert quadmj.fly(p, model="cf2", out=tmp_path / "cf2").status == "ok"
