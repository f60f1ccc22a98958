"""Bad input battery: every user mistake is one clear line on stderr and exit code 2, never a traceback.

Any run directory a refused command leaves behind stays readable and says how it ended. Warnings are errors
here (``filterwarnings``), so a floating-point warning printed next to the message would fail the test; the
divergence case also runs in a subprocess, where nothing but the CLI's own stderr is seen.
"""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from quadmj.cli import build_parser, main
from quadmj.config import LQRConfig, ScenarioConfig, load_scenario
from quadmj.errors import DivergenceError, RunLogError
from quadmj.plant import Plant, assets_dir
from quadmj.runlog import RunDir, load_run
from quadmj.sim import fly, prepare

pytestmark = pytest.mark.filterwarnings("error")

# --set run.duration=1 (not --duration, which would override a later --set run.duration=nan).
FLY = ["fly", "hover", "--quiet", "--no-rrd", "--set", "run.duration=1"]


def one_line_exit_2(capsys, argv: list[str], pattern: str) -> str:
    """Run the CLI in-process; assert exit 2 and exactly one stderr line matching ``pattern``."""
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1, err
    assert err[0].startswith("quadmj: error: "), err[0]
    assert re.search(pattern, err[0]), err[0]
    return err[0]


def subprocess_exit_2(argv: list[str], pattern: str, cwd: Path) -> str:
    """The same through a fresh interpreter: the whole stderr of the process is the one line."""
    code = "import sys; from quadmj.cli import main; sys.exit(main(sys.argv[1:]))"
    p = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, cwd=cwd, timeout=120)
    err = p.stderr.strip().splitlines()
    assert p.returncode == 2, p.stderr
    assert len(err) == 1, p.stderr
    assert re.search(pattern, err[0]), err[0]
    return err[0]


# ---------------------------------------------------------------------------------------------- NaN / inf
@pytest.mark.parametrize(
    "entry",
    [
        "run.duration=nan",
        "run.settle_time=inf",
        "reference.radius=inf",
        "reference.position=[0.0, nan, 1.0]",
        "sensors.gyro_sigma=nan",
        "sensors.accel_bias=[inf, 0.0, 0.0]",
        "noise.torque_sigma=-inf",
        "lqr.pos_max=nan",
        "ekf.sigma0=inf",
        "faults.wind=[nan, 0.0, 0.0]",
        "faults.gust_start=inf",
    ],
)
def test_nan_or_inf_in_any_section_is_refused(capsys, tmp_path, entry) -> None:
    key = entry.split("=")[0]
    one_line_exit_2(capsys, [*FLY, "--out", str(tmp_path / "r"), "--set", entry],
                    rf"{re.escape(key)}(\[\d\])? must be finite")  # fmt: skip
    assert not (tmp_path / "r").exists()  # refused before any run directory was made


def test_nan_and_inf_in_a_config_file_are_refused(capsys, tmp_path) -> None:
    """TOML has ``nan`` and ``inf`` literals; a --config file carrying them is refused like --set."""
    bad = tmp_path / "bad.toml"
    bad.write_text("[sensors]\nmocap_pos_sigma = nan\n")
    one_line_exit_2(capsys, [*FLY, "--config", str(bad)], r"sensors\.mocap_pos_sigma must be finite")
    bad.write_text("[faults]\ngust_speed = [3.0, inf, 0.0]\n")
    one_line_exit_2(capsys, [*FLY, "--config", str(bad)], r"faults\.gust_speed\[1\] must be finite")


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ("ekf.dist_force_rw=-1", r"ekf\.dist_force_rw must be >= 0"),
        ("ekf.accel_bias_rw=-0.1", r"ekf\.accel_bias_rw must be >= 0"),
        ("ekf.dist_torque_sigma0=0", r"ekf\.dist_torque_sigma0 must be > 0"),
        ("ekf.gyro_bias_sigma0=-0.01", r"ekf\.gyro_bias_sigma0 must be > 0"),
    ],
)
def test_the_parameter_states_refuse_negative_noise(capsys, tmp_path, entry: str, message: str) -> None:
    """The disturbance / IMU-bias states' random walks and priors: a negative intensity or a zero prior is refused."""
    one_line_exit_2(capsys, [*FLY, "--out", str(tmp_path / "r"), "--set", entry], message)
    assert not (tmp_path / "r").exists()


def test_a_variance_that_overflows_is_refused(capsys) -> None:
    """1e200 is finite, but its square (the EKF's covariance entry) is not: refused, not an OverflowError."""
    one_line_exit_2(capsys, [*FLY, "--set", "noise.force_sigma=1e200"], r"noise\.force_sigma .* variance overflows")


def test_nan_in_a_sweep_is_refused_before_any_cluster(capsys, tmp_path) -> None:
    one_line_exit_2(capsys, ["sweep", "hover", "--seeds", "0..1", "--set", "reference.radius=nan", "--out",
                             str(tmp_path / "s")], r"reference\.radius must be finite")  # fmt: skip
    assert not (tmp_path / "s").exists()


# ---------------------------------------------------------------------------------------------- unknown keys
def test_unknown_key_lists_the_valid_ones(capsys) -> None:
    line = one_line_exit_2(capsys, [*FLY, "--set", "lqr.pos_maxx=0.01"], r"unknown config key\(s\) lqr\.pos_maxx")
    valid = line.split("valid keys in [lqr]: ")[1].split(", ")
    assert valid == [f.name for f in dataclasses.fields(LQRConfig)]


def test_unknown_section_lists_the_sections(capsys, tmp_path) -> None:
    bad = tmp_path / "typo.toml"
    bad.write_text("[sensor]\ngyro_sigma = 0.02\n")
    line = one_line_exit_2(capsys, [*FLY, "--config", str(bad)], r"unknown config key\(s\) sensor;")
    assert line.endswith(", ".join(f.name for f in dataclasses.fields(ScenarioConfig)))


# ---------------------------------------------------------------------------------------------- models
@pytest.mark.parametrize(
    ("old", "new"),
    [
        ('mass="0.65"', 'mass="-0.65"'),
        ('diaginertia="7.5e-3 7.5e-3 1.3e-2"', 'diaginertia="-7.5e-3 -7.5e-3 -1.3e-2"'),
        ('diaginertia="7.5e-3 7.5e-3 1.3e-2"', 'diaginertia="-7.5e-3 7.5e-3 1.3e-2"'),
    ],
    ids=["negative-mass", "negative-inertia", "one-negative-inertia"],
)
def test_negative_mass_or_inertia_in_the_mjcf_is_refused(capsys, tmp_path, old, new) -> None:
    src = (assets_dir() / "quad.xml").read_text()
    assert src.count(old) == 1  # the edit below really lands
    bad = tmp_path / "bad.xml"
    bad.write_text(src.replace(old, new))
    pattern = r"bad\.xml: MuJoCo rejected the model: .*(mass and inertia|inertia must satisfy)"
    line = one_line_exit_2(capsys, [*FLY, "--model", str(bad), "--out", str(tmp_path / "r")], pattern)
    assert "line 45" in line  # points at the body
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("dt", ["0.003", "0.001", "0.0025"])
def test_control_step_not_a_multiple_of_the_physics_step(capsys, dt) -> None:
    """dm_control's rule: 0.003, 0.001 and 0.0025 s are not integer multiples of the 0.002 s timestep."""
    pattern = rf"run\.control_dt = {dt} s is not an integer multiple of the model's timestep 0\.002 s"
    one_line_exit_2(capsys, [*FLY, "--set", f"run.control_dt={dt}"], pattern)


# ---------------------------------------------------------------------------------------------- infeasible problems
def test_infeasible_guidance_problem(capsys, tmp_path) -> None:
    """50 m in 1 s: the planner says why (and the minimum time) and writes no plan."""
    if "plan" not in build_parser()._subparsers._group_actions[0].choices:  # noqa: SLF001
        pytest.skip("quadmj plan is not registered")
    out = tmp_path / "x.json"
    one_line_exit_2(capsys, ["plan", "--start", "0,0,1", "--goal", "50,0,1", "--tf", "1", "--out", str(out)],
                    r"infeasible: t_f = 1 s is too short .* needs at least \d+ s")  # fmt: skip
    assert not out.exists()


@pytest.mark.parametrize(
    ("entries", "pattern"),
    [
        # r = 1 m in 1 s: 39.5 m/s^2 centripetal, beyond the OS4's 2.2 thrust-to-weight.
        (["reference.period=1.0", "reference.tilt_max_deg=89"], r"needs rotor rotor\d command .* above its limit"),
        # Helix B tilts 9.6 deg; a 5 deg tilt limit refuses it.
        (["reference.tilt_max_deg=5"], r"tilts 9\.6 deg, beyond the 5 deg limit, at t = "),
    ],
    ids=["thrust", "tilt"],
)
def test_helix_beyond_the_airframe_is_refused_before_flight(capsys, tmp_path, entries, pattern) -> None:
    argv = ["fly", "helix-b", "--duration", "2", "--quiet", "--no-rrd", "--out", str(tmp_path / "r")]
    one_line_exit_2(capsys, [*argv, *sum((["--set", e] for e in entries), [])], pattern)
    assert not (tmp_path / "r").exists()  # refused before the flight: no run directory


# ---------------------------------------------------------------------------------------------- divergence
@pytest.mark.slow
def test_mid_run_divergence_cli(tmp_path) -> None:
    """A 1e12 N random force: the state goes non-finite within 0.05 s.

    MuJoCo's auto-reset is disabled in the truth, so the NaN is seen (the last logged state is NaN, not a state
    silently reset to qpos0) and becomes the typed DivergenceError: one line, exit 2, partial log kept with
    status ``diverged`` in meta.json and metrics.json.
    """
    run = tmp_path / "run"
    subprocess_exit_2([*FLY, "--set", "run.duration=3", "--set", "noise.force_sigma=1e12", "--out", str(run)],
                      rf"the state became non-finite at t = 0\.0\d+ s \(partial log in {re.escape(str(run))}\)",
                      tmp_path)  # fmt: skip
    meta, log, metrics = load_run(run)
    assert meta["status"] == "diverged" and metrics["status"] == "diverged"
    assert "non-finite" in meta["error"]
    assert 0 < len(log["t"]) < 1500 and len(log["state"]) == len(log["t"])
    assert not np.isfinite(log["state"][-1]).all()  # not reset away


def test_divergence_by_fly_away_api(tmp_path) -> None:
    """A 30 N white force throws the hover away: DivergenceError from the Python API (or status with the flag)."""
    cfg = load_scenario("hover", overrides=["run.duration=3", "noise.force_sigma=30.0"])
    setup = prepare(Plant.from_path(cfg.run.model), cfg)
    with pytest.raises(DivergenceError, match=r"tracking error .* exceeds run\.diverge_distance = 5\.0 m .*partial"):
        fly(setup, run_dir=RunDir.at(tmp_path / "r"))
    meta, log, metrics = load_run(tmp_path / "r")
    assert meta["status"] == metrics["status"] == "diverged"
    res = fly(setup, raise_on_divergence=False)
    assert res.status == "diverged" and len(res.log["t"]) == len(log["t"])  # same seed, same end


# ---------------------------------------------------------------------------------------------- truncated logs
@pytest.fixture(scope="module")
def truncated_run(tmp_path_factory) -> Path:
    """A finished hover run whose log.npz lost its second half (a copy cut short, a full disk)."""
    run = tmp_path_factory.mktemp("trunc") / "run"
    assert main([*FLY, "--out", str(run)]) == 0
    data = (run / "log.npz").read_bytes()
    (run / "log.npz").write_bytes(data[: len(data) // 2])
    return run


def test_truncated_log_load_run(truncated_run) -> None:
    with pytest.raises(RunLogError, match=r"log\.npz: truncated or corrupt"):
        load_run(truncated_run)
    assert json.loads((truncated_run / "meta.json").read_text())["status"] == "ok"  # the rest stays readable


@pytest.mark.parametrize("command", ["report", "view"])
def test_truncated_log_cli(capsys, truncated_run, command) -> None:
    if command not in build_parser()._subparsers._group_actions[0].choices:  # noqa: SLF001
        pytest.skip(f"quadmj {command} is not registered (viz helper)")
    argv = [command, str(truncated_run)] + (["--once", "--timeout", "1"] if command == "view" else [])
    one_line_exit_2(capsys, argv, r"log\.npz: truncated or corrupt")


def test_corrupt_meta_json(tmp_path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "meta.json").write_text('{"status": "ok", ')
    with pytest.raises(RunLogError, match=r"meta\.json: unreadable JSON"):
        load_run(run)


# ---------------------------------------------------------------------------------------------- sweep options
@pytest.mark.parametrize(
    ("argv", "pattern"),
    [
        (["--fault", "earthquake@3"], r"--fault 'earthquake@3': cannot parse 'earthquake@3'; expected none \|"),
        (["--fault", "rotor:9@0.5x0.8"], r"faults\.rotor_index must be in 0\.\.3, got 9"),
        (["--fault", "gust@5+1"], r"starts at 5 s, not before the end of the 1 s flight"),
        (["--seeds", "3..1"], r"--seeds '3\.\.1': range 3\.\.1 is empty"),
        (["--seed", "3"], r"quadmj sweep takes --seeds A\.\.B, not --seed"),
        (["--workers", "0"], r"--workers must be >= 1, got 0"),
    ],
)
def test_bad_sweep_options_are_refused_before_any_cluster(capsys, tmp_path, argv, pattern) -> None:
    out = tmp_path / "s"
    one_line_exit_2(capsys, ["sweep", "hover", "--seeds", "0..1", "--duration", "1", "--quiet", "--out", str(out),
                             *argv], pattern)  # fmt: skip
    assert not out.exists()  # refused before a sweep directory (or a cluster) exists
