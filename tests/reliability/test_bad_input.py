"""Bad input battery: every user mistake is one clear line on stderr and exit code 2, never a traceback.

Any run directory a refused command leaves behind stays readable and says how it ended. Warnings are errors
here (``filterwarnings``), so a floating-point warning printed next to the message would fail the test; the
divergence case also runs in a subprocess, where nothing but the CLI's own stderr is seen.
"""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from quadmj.cli import build_parser, main
from quadmj.config import LQRConfig, ScenarioConfig, load_scenario, to_dict
from quadmj.errors import ConfigError, DivergenceError, RunLogError
from quadmj.flight.setup import prepare
from quadmj.flight.sim import fly
from quadmj.plant import Plant, assets_dir
from quadmj.runlog import RunDir, load_run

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


def require_command(command: str) -> None:
    """Fail (never skip) when ``quadmj <command>`` is not registered: a dropped command is a regression.

    Shown to fail: a one-off run with a plugin that drops ``report`` from ``build_parser``'s choices.
    """
    choices = build_parser()._subparsers._group_actions[0].choices  # noqa: SLF001
    assert command in choices, f"quadmj {command} is not registered (registered: {sorted(choices)})"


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
        ("ekf.dist_torque_sigma0_frac=0", r"ekf\.dist_torque_sigma0_frac must be in \(0, 10\]"),
        ("ekf.gyro_bias_sigma0=-0.01", r"ekf\.gyro_bias_sigma0 must be > 0"),
    ],
)
def test_the_parameter_states_refuse_negative_noise(capsys, tmp_path, entry: str, message: str) -> None:
    """The disturbance / IMU-bias states' random walks and priors: a negative intensity or a zero prior is refused."""
    one_line_exit_2(capsys, [*FLY, "--out", str(tmp_path / "r"), "--set", entry], message)
    assert not (tmp_path / "r").exists()


def test_a_control_rate_above_10_khz_is_refused(capsys, tmp_path) -> None:
    """``run.control_dt = 1e-6`` (a typo for 1e-3) flew a 2 s hover in 187 s of wall time; 10 kHz is the bound."""
    one_line_exit_2(capsys, [*FLY, "--out", str(tmp_path / "r"), "--set", "run.control_dt=1e-6"],
                    r"run\.control_dt must be in \[0\.0001, 1\] s, got 1e-06")  # fmt: skip
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(("command", "hidden", "words"), [
    (["sweep", "hover", "--seeds", "0..1", "--seed", "3"], "--seed ", "takes --seeds A..B, not --seed"),
    (["compare", "--duration", "3"], "--duration", "--duration does not apply to quadmj compare"),
])  # fmt: skip
def test_an_option_a_command_refuses_is_not_in_its_help(capsys, command, hidden: str, words: str) -> None:
    """``sweep --help`` listed ``--seed`` and ``compare --help`` ``--duration``, which they refuse: parsed (so that
    the refusal names them), but not listed."""
    with pytest.raises(SystemExit):
        main([command[0], "--help"])
    assert hidden not in capsys.readouterr().out
    one_line_exit_2(capsys, command, re.escape(words))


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


@pytest.mark.parametrize("h", ["0.003", "0.0015", "0.0007"])
def test_physics_step_that_does_not_divide_the_control_step(capsys, tmp_path, h) -> None:
    """dm_control's rule, for a physics step the user chose: none of these divides the 0.002 s control step.

    (The model's own step is shortened to divide the control step instead; see quadmj.flight.sim.substeps.)
    """
    pattern = rf"run\.timestep = {h} s does not divide run\.control_dt = 0\.002 s"
    one_line_exit_2(capsys, [*FLY, "--set", f"run.timestep={h}", "--out", str(tmp_path / "r")], pattern)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("latency", ["0.003", "0.0105"])
def test_mocap_latency_between_two_control_steps(capsys, tmp_path, latency) -> None:
    """A late sample is fused at the step it was taken: a latency between two control steps is refused, not rounded."""
    pattern = rf"sensors\.mocap_latency = {latency} s is not a whole number of control steps of 0\.002 s"
    one_line_exit_2(capsys, [*FLY, "--set", f"sensors.mocap_latency={latency}", "--out", str(tmp_path / "r")], pattern)
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------------------------------------- infeasible problems
def test_infeasible_guidance_problem(capsys, tmp_path) -> None:
    """50 m in 1 s: the planner says why (and the minimum time) and writes no plan."""
    require_command("plan")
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
    r = load_run(run)
    assert r.meta["status"] == "diverged" and r.metrics["status"] == "diverged"
    assert "non-finite" in r.meta["error"] and r.error == r.meta["error"]
    assert 0 < r.n < 1500 and len(r.state) == r.n
    assert not np.isfinite(r.state[-1]).all()  # not reset away


def test_divergence_by_fly_away_api(tmp_path) -> None:
    """A 30 N white force throws the hover away: DivergenceError from the Python API (or status with the flag)."""
    cfg = load_scenario("hover", overrides=["run.duration=3", "noise.force_sigma=30.0"])
    setup = prepare(Plant.from_path(cfg.run.model), cfg)
    with pytest.raises(DivergenceError, match=r"tracking error .* exceeds run\.diverge_distance = 5\.0 m .*partial"):
        fly(setup, run_dir=RunDir.at(tmp_path / "r"))
    run = load_run(tmp_path / "r")
    assert run.meta["status"] == run.metrics["status"] == "diverged"
    res = fly(setup, raise_on_divergence=False)
    assert res.status == "diverged" and len(res.log["t"]) == run.n  # same seed, same end


# ---------------------------------------------------------------------------------------------- truncated logs
@pytest.fixture(scope="module")
def truncated_run(tmp_path_factory) -> Path:
    """A finished hover run whose first log chunk lost its second half (a copy cut short, a full disk)."""
    run = tmp_path_factory.mktemp("trunc") / "run"
    assert main([*FLY, "--out", str(run)]) == 0
    chunk = run / "log" / "chunk-000000.parquet"
    data = chunk.read_bytes()
    chunk.write_bytes(data[: len(data) // 2])
    return run


def test_truncated_log_load_run(truncated_run) -> None:
    with pytest.raises(RunLogError, match=r"log/chunk-000000\.parquet: truncated or corrupt"):
        load_run(truncated_run)
    assert json.loads((truncated_run / "meta.json").read_text())["status"] == "ok"  # the rest stays readable


@pytest.mark.parametrize("command", ["report", "view"])
def test_truncated_log_cli(capsys, truncated_run, command) -> None:
    require_command(command)
    argv = [command, str(truncated_run)] + (["--once", "--timeout", "1"] if command == "view" else [])
    one_line_exit_2(capsys, argv, r"log/chunk-000000\.parquet: truncated or corrupt")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["report", ""], r"RUN_DIR names no directory \(an empty path\)"),  # was ".: meta.json is missing"
        (["view", "", "--once"], r"RUN_DIR names no directory \(an empty path\)"),
        (["report", "{run}", "--out", ""], r"--out names no folder \(an empty path\)"),  # was the default folder
    ],
    ids=["report-empty", "view-empty", "report-out-empty"],
)
def test_empty_paths_of_report_and_view(capsys, truncated_run, argv, message) -> None:
    one_line_exit_2(capsys, [a.format(run=truncated_run) for a in argv], message)
    assert not (truncated_run / "report").exists()


@pytest.mark.parametrize("command", ["report", "view"])
def test_report_or_view_of_what_is_not_one_run(capsys, tmp_path, command) -> None:
    """A sweep directory was 'log: missing (run status: ok)'; a file or a missing path, 'not a run directory'."""
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "meta.json").write_text(json.dumps({"kind": "sweep", "status": "ok", "flights": 2}))
    (sweep / "campaign.csv").write_text("fault,survived\n")
    once = ["--once", "--timeout", "1"] if command == "view" else []
    one_line_exit_2(capsys, [command, str(sweep), *once],
                    r"sweep: a sweep directory \(status ok\), not one flight's run: its results are campaign\.csv")
    one_line_exit_2(capsys, [command, str(tmp_path / "nope"), *once], r"nope: not a run directory \(no such direc")
    one_line_exit_2(capsys, [command, str(sweep / "campaign.csv"), *once], r"\.csv: not a run directory \(a file\)")
    one_line_exit_2(capsys, [command, str(tmp_path), *once], r"meta\.json is missing \(not a run directory written by")
    assert not (sweep / "report").exists()


@pytest.mark.parametrize("only", [["guidance"], ["sweep", "guidance"]])
def test_bench_duration_that_would_do_nothing(capsys, only) -> None:
    """--duration sets the helix A flights of loop and viewers; with only guidance or sweep it was ignored."""
    one_line_exit_2(capsys, ["bench", "--duration", "5", *sum((["--only", o] for o in only), [])],
                    r"--duration sets the helix A flights of the loop and viewers sections; --only .* flies none")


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
        # A later term of a compound spec was not checked (only the earliest onset): it silently never happened.
        (["--fault", "wind:1,0,0&gust@5+1"], r"--fault 'wind:1,0,0&gust@5\+1': 'gust@5\+1' starts at 5 s, not before"),
        (["--seeds", "3..1"], r"--seeds '3\.\.1': range 3\.\.1 is empty"),
        (["--seed", "3"], r"quadmj sweep takes --seeds A\.\.B, not --seed"),
        (["--workers", "0"], r"--workers must be >= 1, got 0"),
        (["--workers", "100000"], r"--workers 100000: this machine has \d+ usable core\(s\); a local cluster runs at"),
        (["--scheduler", ""], r"--scheduler names no address \(an empty string\)"),  # was a local cluster
    ],
)
def test_bad_sweep_options_are_refused_before_any_cluster(capsys, tmp_path, argv, pattern) -> None:
    out = tmp_path / "s"
    one_line_exit_2(capsys, ["sweep", "hover", "--seeds", "0..1", "--duration", "1", "--quiet", "--out", str(out),
                             *argv], pattern)  # fmt: skip
    assert not out.exists()  # refused before a sweep directory (or a cluster) exists


# ---------------------------------------------------------------------------------------------- one flight's fault
FAULT_SYNTAX_RE = r"expected none \| rotor:I\[,J\.\.\.\]@T\[xS\] \| dropout@T\+D"
BAD_FLIGHT_FAULTS = [
    (["--fault", "earthquake@3"], rf"--fault 'earthquake@3': cannot parse 'earthquake@3'; {FAULT_SYNTAX_RE}"),
    (["--fault", ""], r"--fault: empty spec; expected none"),
    (["--fault", "rotor:0@0.2x1.5"], r"--fault 'rotor:0@0\.2x1\.5': the remaining thrust fraction must be in \[0, 1\]"),
    (["--fault", "wind:nan,0,0"], r"--fault 'wind:nan,0,0': wind must be finite, got 'nan'"),
    (["--fault", "wind:1,0,0&wind:0,1,0"], r"sets faults\.wind twice"),
    (["--fault", "rotor:9@0.2x0.8"], r"faults\.rotor_index must be in 0\.\.3, got 9"),  # the airframe's rotors
    # a set of rotors lost together: each index once, at least one, each within the airframe's rotors
    (["--fault", "rotor:1,1@0.2"], r"--fault 'rotor:1,1@0\.2': names rotor 1 twice; each rotor of a set once"),
    (["--fault", "rotor:@0.2"], r"--fault 'rotor:@0\.2': names no rotor; give rotor:I@T or rotor:I,J@T"),
    (["--fault", "rotor:0,9@0.2"], r"faults\.rotor_index must be in 0\.\.3, got \[0, 9\] \(rotor 9\)"),
    # A flight has one fault arm: repeated --fault is refused (in a sweep it is two arms), not joined.
    (["--fault", "none", "--fault", "wind:1,0,0"],
     r"--fault given 2 times: a flight has one fault arm; join faults with & \(--fault 'none&wind:1,0,0'\)"),
    (["--fault", "campaign"], r"--fault campaign is the sweep's set of arms"),
    (["--fault", "wind:1,0,0", "--set", "faults.wind=[0.0, 1.0, 0.0]"],
     r"--fault 'wind:1,0,0' sets faults\.wind, which --set sets too: drop one"),
]  # fmt: skip
FAULT_IDS = ["syntax", "empty", "fraction", "nan", "twice-in-one", "rotor-index", "set-repeats", "set-empty",
             "set-beyond", "repeated", "campaign", "clash"]


@pytest.mark.parametrize(("argv", "pattern"), [
    *BAD_FLIGHT_FAULTS,
    (["--fault", "gust@1+0.5"], r"--fault 'gust@1\+0\.5' starts at 1 s, not before the end of the 1 s flight"),
], ids=[*FAULT_IDS, "after-the-end"])  # fmt: skip
def test_bad_fault_of_one_flight(capsys, tmp_path, argv, pattern) -> None:
    """``quadmj fly --fault``: the sweep's language, refused in one line before any run directory exists."""
    one_line_exit_2(capsys, [*FLY, "--out", str(tmp_path / "r"), *argv], pattern)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(("argv", "pattern"), [
    *BAD_FLIGHT_FAULTS,
    (["--fault", "rotor:0@5x0.8"], r"--fault 'rotor:0@5x0\.8' starts at 5 s, not before the end of the 4\.5 s"),
], ids=[*FAULT_IDS, "after-the-end"])  # fmt: skip
def test_bad_fault_of_a_convex_flight(capsys, tmp_path, argv, pattern, monkeypatch) -> None:
    """``quadmj fly convex --fault``: refused before the plan is solved (the flight lasts --tf + 1.5 s = 4.5 s)."""
    import quadmj.guidance.planner as cp  # where fly convex's flight_plan plans

    monkeypatch.setattr(cp, "make_plan", lambda *a, **k: pytest.fail("refused only after planning"))
    one_line_exit_2(capsys, ["fly", "convex", "--quiet", "--no-rrd", "--out", str(tmp_path / "r"), *argv], pattern)
    assert not (tmp_path / "r").exists()


def test_a_scheduler_address_that_is_not_a_scheduler(capsys, tmp_path) -> None:
    """A web server on 127.0.0.1 given as --scheduler: its HTTP reply read as a 3 EiB frame was a MemoryError."""
    import socket
    import threading

    srv = socket.create_server(("127.0.0.1", 0))

    def serve() -> None:
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            with conn:
                conn.sendall(b"HTTP/1.1 200 OK\r\n\r\n" * 4)

    threading.Thread(target=serve, daemon=True).start()
    address = f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    try:
        one_line_exit_2(capsys, ["sweep", "hover", "--seeds", "0..1", "--duration", "1", "--quiet", "--scheduler",
                                 address, "--out", str(tmp_path / "s")],
                        rf"{re.escape(address)} answered, but not as a Dask scheduler")  # fmt: skip
    finally:
        srv.close()
    assert not (tmp_path / "s").exists()


# ================================================================ issue 14: off the happy path
# ---------------------------------------------------------------------------------------------- declared ranges
def test_every_config_entry_declares_its_range() -> None:
    """Meta-test: a numeric entry without a declared range (or a string without a rule) would accept anything."""
    import typing

    from quadmj.config import SECTIONS

    for sec in SECTIONS:
        cls = typing.get_type_hints(ScenarioConfig)[sec]
        for f in dataclasses.fields(cls):
            typ = typing.get_type_hints(cls)[f.name]
            if typing.get_origin(typ) is tuple and typing.get_args(typ)[-1] is Ellipsis:  # a list of specs
                assert callable(f.metadata.get("parser")), f"{sec}.{f.name} has no parser for its items"
            elif typ in (int, float) or typing.get_origin(typ) is tuple:
                assert "range" in f.metadata, f"{sec}.{f.name} has no declared range"
            elif typ is str:
                assert f.metadata.get("nonempty") or f.metadata.get("choices"), f"{sec}.{f.name} has no rule"
    assert dataclasses.fields(ScenarioConfig)[0].metadata.get("nonempty")  # name


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ("run.seed=-1", r"run\.seed must be in \[0, 9223372036854775807\], got -1$"),
        ("run.seed=9223372036854775808", r"run\.seed must be in \[0, \d+\], got 9223372036854775808"),
        ("noise.force_sigma=-1", r"noise\.force_sigma must be >= 0 N, got -1\.0"),
        ("ekf.q_scale=-1", r"ekf\.q_scale must be >= 0, got -1\.0"),
        ("run.diverge_distance=-1", r"run\.diverge_distance must be > 0 m, got -1\.0"),
        ("ekf.gate_timeout=-0.5", r"ekf\.gate_timeout must be >= 0 s, got -0\.5"),
        ("sensors.mocap_latency=0.2", r"sensors\.mocap_latency must be in \[0, 0\.1\] s, got 0\.2"),
        ("lqr.input_max_frac=0", r"lqr\.input_max_frac must be > 0, got 0\.0"),
        ("lqr.pos_max=0", r"lqr\.pos_max must be > 0 m, got 0\.0"),
        ("ekf.sigma0=1e20", r"ekf\.sigma0 must be in \(0, 1e\+06\], got 1e\+20"),
        ("ekf.jacobian_every=0", r"ekf\.jacobian_every must be in \[1, 1000000\], got 0"),
        ("ekf.nis_gate=1.5", r"ekf\.nis_gate must be in \(0, 1\], got 1\.5"),
        ("reference.tilt_max_deg=95", r"reference\.tilt_max_deg must be in \(0, 90\) deg, got 95\.0"),
        ("reference.radius=-2", r"reference\.radius must be > 0 m, got -2\.0"),
        ("faults.rotor_scale=1.5", r"faults\.rotor_scale must be in \[0, 1\], got 1\.5"),
        ("faults.rotor_index=[]", r"faults\.rotor_index = \[\] names no rotor; give an index or a list"),
        ("faults.rotor_index=[2, 2]", r"faults\.rotor_index = \[2, 2\] names rotor 2 twice"),
        ("faults.rotor_index=[0, -1]", r"faults\.rotor_index\[1\] must be >= 0, got -1$"),
        ("faults.rotor_index=1.5", r"faults\.rotor_index must be an integer or a list of integers, got 1\.5"),
        ("faults.gust_duration=0", r"faults\.gust_duration must be > 0 s, got 0\.0"),
        ("lqr.terminal=\"qq\"", r"lqr\.terminal = 'qq' is not one of \['dare', 'q'\]"),
        ('name=""', r"name must be a non-empty string, got ''"),
        ('run.model=" "', r"run\.model must be a non-empty string, got ' '"),
        ("run.duration=0.003", r"run\.duration = 0\.003 s is shorter than two control steps"),
        ("reference.plan_file=\"p.json\"", r"unknown config key\(s\) reference\.plan_file"),  # was read by nothing
    ],
)
def test_out_of_range_entries_are_refused_naming_key_value_and_range(capsys, tmp_path, entry, message) -> None:
    one_line_exit_2(capsys, [*FLY, "--out", str(tmp_path / "r"), "--set", entry], message)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--seed=-1"], r"run\.seed must be in \[0, \d+\], got -1$"),
        (["--duration=-3"], r"run\.duration must be > 0 s, got -3\.0"),
        (["--config", ""], r"--config names no file"),
        (["--start", "1,2,3"], r"--start: option\(s\) of `quadmj fly convex`, not of a scenario flight"),
        (["--objective", "fuel", "--tf", "2"], r"--tf, --objective: option\(s\) of `quadmj fly convex`"),
        # --paper and an entry of its own: one silently overwrote the other.
        (["--paper", "--sensors", "imu-mocap"],
         r"--paper sets run\.aero=false, sensors\.suite=full, ekf\.disturbance=false .*--sensors imu"),
        (["--paper", "--set", "run.aero=true"], r"--set run\.aero contradicts it: drop one"),
        # Viewer options without a viewer did nothing (a --host 0.0.0.0 that listens nowhere).
        (["--host", "0.0.0.0"], r"--host: option\(s\) of the live viewer, which is off \(--viewer none\)"),
        (["--port", "0", "--speed", "2", "--no-linger"], r"--port, --speed, --no-linger: option\(s\) of the live"),
        (["--viewer", "none", "--speed", "2"], r"--speed: option\(s\) of the live viewer, which is off"),
    ],
)
def test_bad_fly_flags(capsys, tmp_path, argv, message) -> None:
    """A flag is range-checked like its config entry; an option of another command is refused, not ignored."""
    one_line_exit_2(capsys, [*FLY, "--out", str(tmp_path / "r"), *argv], message)
    assert not (tmp_path / "r").exists()


def test_empty_scenario_name(capsys, tmp_path) -> None:
    one_line_exit_2(capsys, ["fly", "", "--quiet", "--out", str(tmp_path / "r")],
                    r"the scenario name is empty; shipped scenarios: .*hover")  # fmt: skip
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------------------------------------- TOML files
@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"[run]\nseed = -5\n", r"bad\.toml: run\.seed must be in \[0, \d+\], got -5"),
        (b"run = 3\n", r"bad\.toml: \[run\] must be a table \(a section\), got 3"),  # not blamed on --set
        (b"\x88\x00\xff\xfe binary", r"bad\.toml: not UTF-8 text \(byte 0x88 at offset 0\)"),
        (b"[run\nseed = 1\n", r"bad\.toml: malformed TOML"),
        (b"[lqr]\nterminal = 3\n", r"bad\.toml: lqr\.terminal = 3 is not one of"),
    ],
    ids=["negative-seed", "scalar-section", "binary", "malformed", "wrong-type"],
)
def test_bad_config_file_names_the_file(capsys, tmp_path, content, message) -> None:
    """Each --config file is checked on its own, so the error names it (the --set entries come after it)."""
    bad = tmp_path / "bad.toml"
    bad.write_bytes(content)
    one_line_exit_2(capsys, [*FLY, "--config", str(bad), "--out", str(tmp_path / "r")], message)
    assert not (tmp_path / "r").exists()


def test_a_byte_order_mark_is_not_content(capsys, tmp_path) -> None:
    """A UTF-8 file saved with a BOM (Windows editors) was 'malformed TOML: Invalid statement (line 1, column 1)'."""
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf[run]\nseed = 3\n")
    assert load_scenario("hover", bom).run.seed == 3
    assert main([*FLY, "--config", str(bom), "--show-config"]) == 0
    assert "seed = 3" in capsys.readouterr().out
    assert load_scenario(str(bom)).run.seed == 3  # as a scenario file too


@pytest.mark.parametrize(
    ("scenario", "message"),
    [
        ("{tmp}", r": a directory, not a scenario file \(a TOML file or one of .*hover\)"),  # was "unknown scenario"
        ("{tmp}/none.toml", r"none\.toml: scenario file not found \(shipped scenarios: .*hover\)"),
        ("sub/none", r"sub/none: scenario file not found"),
        ("hovr", r"unknown scenario 'hovr'; shipped scenarios: .*hover"),
    ],
    ids=["directory", "missing-toml", "missing-path", "unknown-name"],
)
def test_a_scenario_that_is_not_there(capsys, tmp_path, scenario, message) -> None:
    one_line_exit_2(capsys, ["fly", scenario.format(tmp=tmp_path), "--quiet", "--out", str(tmp_path / "r")], message)
    assert not (tmp_path / "r").exists()


def test_a_relative_model_beside_the_scenario_file(capsys, tmp_path, monkeypatch) -> None:
    """``model = "quad.xml"`` next to the scenario: found beside it from any directory (was 'model file not found')."""
    import shutil

    sub = tmp_path / "sub"
    sub.mkdir()
    shutil.copy(assets_dir() / "quad.xml", sub / "quad.xml")
    (sub / "s.toml").write_text('[run]\nduration = 0.5\nmodel = "quad.xml"\n')
    monkeypatch.chdir(tmp_path)
    assert load_scenario("sub/s.toml").run.model == str(Path("sub") / "quad.xml")
    assert load_scenario("hover", "sub/s.toml").run.model == str(Path("sub") / "quad.xml")  # as a --config file
    (tmp_path / "quad.xml").write_text("<mujoco/>")  # one here keeps its meaning: the current directory's
    assert load_scenario("sub/s.toml").run.model == "quad.xml"


def test_a_section_set_as_a_table_is_merged() -> None:
    """``--set 'run={seed=3}'`` replaced hover's whole [run] (its duration, settle time ...) by the defaults."""
    hover = load_scenario("hover")
    cfg = load_scenario("hover", overrides=["run={seed=3}"])
    assert cfg.run.seed == 3 and dataclasses.replace(cfg.run, seed=hover.run.seed) == hover.run


def test_a_closed_stdout_is_not_a_traceback(tmp_path) -> None:
    """``quadmj fly hover --show-config | head -3``: the reader leaves, quadmj stops quietly (exit 141, as SIGPIPE)."""
    quadmj = str(Path(sys.executable).with_name("quadmj"))
    p = subprocess.Popen([quadmj, "fly", "hover", "--show-config"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         cwd=tmp_path)  # fmt: skip
    p.stdout.close()  # before quadmj writes a line
    with p.stderr:
        err = p.stderr.read().decode()
    assert p.wait(60) == 141 and err == "", err


def test_config_given_twice_applies_both_in_order(capsys, tmp_path) -> None:
    """The first of two --config files was dropped without a word (argparse's last-wins): both apply, in order."""
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text("[run]\nseed = 3\n[lqr]\npos_max = 0.02\n")
    b.write_text("[run]\nseed = 4\n")
    assert main([*FLY, "--config", str(a), "--config", str(b), "--show-config"]) == 0
    out = capsys.readouterr().out
    assert "seed = 4" in out and "pos_max = 0.02" in out
    b.write_text("[run]\nseed = -4\n")
    one_line_exit_2(capsys, [*FLY, "--config", str(a), "--config", str(b)], r"b\.toml: run\.seed must be in")


def test_binary_or_directory_as_scenario_or_config(capsys, tmp_path) -> None:
    binary = tmp_path / "scen.toml"
    binary.write_bytes(bytes(range(256)) * 4)
    one_line_exit_2(capsys, ["fly", str(binary), "--quiet"], r"scen\.toml: not UTF-8 text .*a scenario file is text")
    one_line_exit_2(capsys, [*FLY, "--config", str(tmp_path)], r"config file is not a regular file")
    one_line_exit_2(capsys, [*FLY, "--config", str(tmp_path / "none.toml")], r"none\.toml: config file not found")


# ---------------------------------------------------------------------------------------------- MJCF files
@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\x00\x88binary\xff" * 100, r"bin\.xml: malformed XML at line 1"),
        (b'<mujoco model="quad"><worldbody><body name="b">', r"bin\.xml: malformed XML at line 1, column \d+: no "),
        (b'<mujoco model="\xe9\xff"></mujoco>', r"bin\.xml: malformed XML at line 1"),  # not UTF-8, no declaration
        (b"", r"bin\.xml: malformed XML at line 1, column 0: no element found"),
    ],
    ids=["binary", "truncated", "non-utf8", "empty"],
)
def test_bad_mjcf_file_names_the_file(capsys, tmp_path, content, message) -> None:
    bad = tmp_path / "bin.xml"
    bad.write_bytes(content)
    one_line_exit_2(capsys, ["info", "--model", str(bad)], message)
    one_line_exit_2(capsys, [*FLY, "--model", str(bad), "--out", str(tmp_path / "r")], message)
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------------------------------------- what a machine holds
_IN_MEMORY = (r"control steps; the flight holds its log and gain schedule in memory, about [\d.]+ [TP]B, "
              r"and [\d.]+ [kMGT]?B is available: at most about")  # fmt: skip
_ON_DISK = (r"the log (and recording )?of this flight needs about [\d.]+ [TP]B \([\d.e+]+ control steps x [\d.]+ kB\); "
            r"[\d.]+ [kMGT]?B free on .*: at most about [\d.e+]+ steps fit there")  # fmt: skip


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        ([*FLY, "--duration", "1e9"], _ON_DISK),
        (["sweep", "hover", "--seeds", "0..1", "--duration", "1e7", "--scheduler", "inline", "--quiet"], _IN_MEMORY),
        (["bench", "--only", "loop", "--duration", "1e9"], _IN_MEMORY),
    ],
    ids=["fly", "sweep", "bench"],
)
def test_enormous_duration_is_refused_with_the_estimate(capsys, tmp_path, argv, message) -> None:
    """5e11 control steps would need petabytes: refused before any allocation, the estimate in the message.

    A flight streams its log, so its bound is the disk (log and recording); a sweep's flights and the bench's keep
    their logs in memory, so theirs is the memory.
    """
    line = one_line_exit_2(capsys, [*argv, "--out", str(tmp_path / "r")] if argv[0] != "bench" else argv, message)
    if message is _IN_MEMORY:
        assert "run.duration = 1e+" in line
    assert not (tmp_path / "r").exists()


def test_memory_estimate_matches_the_measured_cost() -> None:
    """The estimate is 11.6 kB per step for the OS4 (10.5 kB measured) and grows with the square of the state."""
    from quadmj.budget import check_flight, flight_bytes

    assert flight_bytes(1, 16) == pytest.approx(11_552)
    assert flight_bytes(50_000, 16) < 1e9  # helix A's 100 s must stay well inside a laptop
    check_flight(100.0, 0.002, 16, available=2_000_000_000)
    with pytest.raises(ConfigError, match=r"about 578 MB, and 100 MB is available: at most about 17 s of flight"):
        check_flight(100.0, 0.002, 16, available=100_000_000)


@pytest.mark.parametrize(
    ("seeds", "extra", "message"),
    [
        ("0..99999999", [], r"--seeds '0\.\.99999999': 100000000 seeds or more, at most 1000000 flights per sweep "
                            r"\(their summaries alone would take about 4\.8 TB"),
        ("0..199999", ["--points", "100000"], r"200000 seed\(s\) x 1 arm\(s\) = 200000 flights: their summaries "
                                              r"\(--points 100000\) need about 802 GB"),
        ("0..1", ["--points", "0"], r"--points must be in \[1, 1000000\], got 0"),
        ("0..99999999999999999999", [], r"seeds must be in \[0, 9223372036854775807\]"),
    ],
)
def test_a_sweep_beyond_the_machine_is_refused_at_once(capsys, tmp_path, seeds, extra, message) -> None:
    """Counted, not listed: 10^8 seeds are refused in milliseconds, before any cluster or directory."""
    import time

    t0 = time.perf_counter()
    one_line_exit_2(capsys, ["sweep", "hover", "--seeds", seeds, "--quiet", "--out", str(tmp_path / "s"), *extra],
                    message)  # fmt: skip
    assert time.perf_counter() - t0 < 5.0  # listing 10^8 integers alone takes longer than this
    assert not (tmp_path / "s").exists()


# ---------------------------------------------------------------------------------------------- --out
def _dangling(tmp_path: Path) -> Path:
    link = tmp_path / "dangling"
    link.symlink_to(tmp_path / "gone")  # was "exists and is not a directory"
    return link


def _bad_outs(tmp_path: Path) -> dict[str, tuple[str, str]]:
    f = tmp_path / "a_file"
    f.write_text("x")
    full = tmp_path / "full"
    full.mkdir()
    (full / "notes.txt").write_text("keep me")
    return {
        "existing-file": (str(f), r"a_file: exists and is a file; a run directory must be a new or empty directory"),
        "non-empty-dir": (str(full), r"full: exists and is not empty \(1 entries: 'notes\.txt'\); a run direc"),
        "under-a-file": (str(f / "sub"), r"a_file is not a directory, so nothing can be created under it"),
        "dev-null": ("/dev/null", r"--out /dev/null: exists and is not a directory"),
        "dangling-link": (str(_dangling(tmp_path)), r"dangling: a symbolic link to .*gone, which does not exist"),
        "read-only": ("/proc/quadmj-run", r"--out /proc/quadmj-run: cannot create anything in /proc"),
        "empty": ("", r"--out names no directory \(an empty path\)"),
    }


@pytest.mark.parametrize(
    "kind", ["existing-file", "non-empty-dir", "under-a-file", "dev-null", "dangling-link", "read-only", "empty"]
)
def test_bad_out_is_refused_before_the_gains(capsys, tmp_path, monkeypatch, kind) -> None:
    """Checked before any work: the gain schedule (prepare) must never be reached."""
    import quadmj.flight.rundir as cf

    def no_work(*a, **k):
        pytest.fail("--out was checked only after the gains were computed")

    monkeypatch.setattr(cf, "prepare", no_work)
    out, message = _bad_outs(tmp_path)[kind]
    one_line_exit_2(capsys, ["fly", "helix-a", "--quiet", "--no-rrd", "--out", out], message)
    if kind == "non-empty-dir":  # nothing written beside (or over) what was there
        assert sorted(p.name for p in Path(out).iterdir()) == ["notes.txt"]


@pytest.mark.skipif(sys.platform != "linux", reason="chmod and chattr semantics are Linux's")
def test_read_only_directory_as_out(capsys, tmp_path) -> None:
    """A directory nothing can be created in, for whoever runs the suite (``make test`` runs as root).

    A user gets mode 0555 (EACCES); root, who ignores modes, gets the immutable attribute (``chattr +i``: EPERM
    even for root). Shown to fail: a one-off run with ``quadmj.runlog.directory._unwritable`` patched to None.
    """
    import os

    ro = tmp_path / "ro"
    ro.mkdir()
    root = os.geteuid() == 0
    if root:
        r = subprocess.run(["chattr", "+i", str(ro)], capture_output=True, text=True)
        assert r.returncode == 0, f"chattr +i (the read-only directory for root) failed: {r.stderr}"
    else:
        ro.chmod(0o555)
    try:
        with pytest.raises(OSError):  # the premise: this process cannot write there
            (ro / "probe").mkdir()
        one_line_exit_2(capsys, [*FLY, "--out", str(ro / "r")],
                        r"cannot create anything in .*ro \((Permission denied|Operation not permitted)\)")  # fmt: skip
        assert not (ro / "r").exists()
    finally:
        if root:
            subprocess.run(["chattr", "-i", str(ro)], check=True)
        else:
            ro.chmod(0o755)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["plan", "--start", "0,0,1", "--goal", "1,0,1", "--tf", "2", "--out", "{tmp}"], r"is a directory; give"),
        (["plan", "--start", "0,0,1", "--goal", "1,0,1", "--tf", "2", "--out", "{file}/p.json"], r"is not a directory"),
        (["plan", "--start", "0,0,1", "--goal", "1,0,1", "--tf", "2", "--out", "{tmp}/p.json", "--plot",
          "{file}/p.png"], r"--plot .*is not a directory"),
        (["compare", "--out", "{file}"], r"exists and is a file"),
        (["fly", "convex", "--out", "/dev/null", "--quiet"], r"--out /dev/null: exists and is not a directory"),
        (["sweep", "hover", "--seeds", "0..1", "--out", "{file}", "--quiet"], r"exists and is a file"),
        (["plan", "--start", "0,0,1", "--goal", "1,0,1", "--tf", "2", "--out", "{tmp}/p.json", "--plot",
          "{tmp}/./p.json"], r"--plot .*p\.json and --out .*p\.json name the same file: the figure would overwrite"),
        (["plan", "--start", "0,0,1", "--goal", "1,0,1", "--tf", "2", "--out", "{tmp}/new/"],
         r"new/: ends with '/', so it names a directory; give a file name"),  # was 'Is a directory' after the solve
        (["plan", "--start", "0,0,1", "--goal", "1,0,1", "--tf", "2", "--out", "{tmp}/p.json", "--plot", "{tmp}/p.txt"],
         r"--plot .*p\.txt: \.txt is not a figure format; use one of .*png"),  # was a matplotlib traceback
        (["compare", "--out", "{full}"], r"full: exists and is not empty \(1 entries: 'notes\.txt'\)"),
        (["fly", "convex", "--quiet", "--out", "{full}"], r"full: exists and is not empty"),
        (["sweep", "hover", "--seeds", "0..1", "--quiet", "--scheduler", "inline", "--out", "{full}"],
         r"full: exists and is not empty"),
    ],
    ids=["plan-dir", "plan-under-file", "plot-under-file", "compare-file", "convex-devnull", "sweep-file",
         "plot-is-out", "plan-trailing-slash", "plot-format", "compare-non-empty", "convex-non-empty",
         "sweep-non-empty"],  # fmt: skip
)
def test_bad_out_of_the_other_commands(capsys, tmp_path, argv, message) -> None:
    f = tmp_path / "a_file"
    f.write_text("x")
    full = tmp_path / "full"
    full.mkdir()
    (full / "notes.txt").write_text("keep me")
    argv = [a.format(tmp=tmp_path, file=f, full=full) for a in argv]
    one_line_exit_2(capsys, argv, message)
    assert not (tmp_path / "p.json").exists()
    assert f.read_text() == "x"
    assert [p.name for p in full.iterdir()] == ["notes.txt"]


def test_plan_out_in_new_folders_is_written(capsys, tmp_path) -> None:
    """``--out a/b/p.json`` passed the check (creatable) and then failed after the solve: the folders are made."""
    out, png = tmp_path / "a" / "b" / "p.json", tmp_path / "c" / "p.png"
    argv = ["plan", "--start", "0,0,1", "--goal", "1,0,1", "--tf", "2", "--out", str(out), "--plot", str(png)]
    assert main(argv) == 0, capsys.readouterr().err
    assert json.loads(out.read_text())["tf"] == 2.0 and png.stat().st_size > 0


# ---------------------------------------------------------------------------------------------- run directory status
@pytest.mark.parametrize(
    ("entries", "message"),
    [
        (["faults.rotor_index=7", "faults.rotor_start=0.5"], r"faults\.rotor_index must be in 0\.\.3, got 7"),
        (["sensors.mocap_rate=300"], r"sensors\.mocap_rate = 300\.0 Hz is not an integer divisor of the control rate"),
    ],
    ids=["rotor-index", "mocap-rate"],
)
def test_setup_errors_are_refused_before_any_run_directory(capsys, tmp_path, monkeypatch, entries, message) -> None:
    """The set-up's checks run before the gains (preflight): one line, and no run directory at all."""
    import quadmj.flight.rundir as cf

    monkeypatch.setattr(cf, "prepare", lambda *a, **k: pytest.fail("checked only after the gains"))
    one_line_exit_2(capsys, [*FLY, "--out", str(tmp_path / "r"), *sum((["--set", e] for e in entries), [])], message)
    assert not (tmp_path / "r").exists()


@pytest.fixture(scope="module")
def hover_setup():
    cfg = load_scenario("hover", overrides=["run.duration=0.5"])
    return prepare(Plant.from_path(cfg.run.model), cfg)


@pytest.mark.parametrize(
    ("entries", "message"),
    [
        (["faults.rotor_index=7", "faults.rotor_start=0.2"], r"faults\.rotor_index must be in 0\.\.3, got 7"),
        (["sensors.mocap_rate=300"], r"sensors\.mocap_rate = 300\.0 Hz is not an integer divisor"),
        (["sensors.mocap_rate=1000"], r"sensors\.mocap_rate = 1000\.0 Hz is not an integer divisor"),
    ],
    ids=["rotor-index", "mocap-rate", "mocap-faster-than-control"],
)
def test_a_run_directory_always_ends_with_a_status(tmp_path, hover_setup, entries, message) -> None:
    """The rule: once a run directory exists it says how the run ended; a set-up error is ``status: error``.

    fly_to_dir is what fly_config calls after its checks; handing it a set-up the checks would have refused
    is how a set-up error inside the flight's start is reached.
    """
    from quadmj.flight.rundir import fly_to_dir

    bad = dataclasses.replace(hover_setup, cfg=load_scenario("hover", overrides=["run.duration=0.5", *entries]))
    run = tmp_path / "r"
    with pytest.raises(ConfigError, match=message + r".*\(run directory .*r: status error\)"):
        fly_to_dir(bad, str(run))
    meta = json.loads((run / "meta.json").read_text())
    metrics = json.loads((run / "metrics.json").read_text())
    assert meta["status"] == metrics["status"] == "error"
    assert re.search(message, meta["error"]) and meta["error"] == metrics["error"]
    assert meta["config"]["faults"] == to_dict(bad.cfg)["faults"] and meta["seed"] == 0
    with pytest.raises(RunLogError, match=r"/log: missing \(run status: error\)"):
        load_run(run)


def test_an_error_while_finishing_marks_the_run(tmp_path, hover_setup, monkeypatch) -> None:
    """An exception after meta.json said ``running`` (e.g. numerics while writing up) leaves ``status: error``."""
    from quadmj.flight.rundir import fly_to_dir
    from quadmj.metrics import MetricsAccumulator

    def broken(*a, **k):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(MetricsAccumulator, "result", broken)  # the flight's metrics, computed once it has ended
    with pytest.raises(np.linalg.LinAlgError):
        fly_to_dir(hover_setup, str(tmp_path / "r"))
    meta = json.loads((tmp_path / "r" / "meta.json").read_text())
    assert meta["status"] == "error" and meta["error"] == "LinAlgError: Singular matrix"
    assert meta["n_steps"] == 250  # the flight's own meta.json, kept, not replaced


# ---------------------------------------------------------------------------------------------- honest metrics
def test_settle_time_beyond_the_flight_is_reported_honestly(capsys, tmp_path) -> None:
    """hover's settle time is 2 s: a 1 s flight's statistics cover the whole flight and say so."""
    assert main([*FLY, "--out", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "position RMSE (whole flight)" in out and "after settle" not in out
    assert "run.settle_time = 2 s is not shorter than the 1 s flown" in out
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert m["stats_window"].startswith("whole flight") and m["stats_from_s"] == 0.0
    assert main([*FLY, "--set", "run.duration=3", "--out", str(tmp_path / "r3")]) == 0
    m3 = json.loads((tmp_path / "r3" / "metrics.json").read_text())
    assert m3["stats_window"] == "after settle" and m3["stats_from_s"] == pytest.approx(2.0)
    assert "position RMSE (after settle)" in capsys.readouterr().out


# ---------------------------------------------------------------------------------------------- guidance options
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--objective", "seed-fuel", "--alpha", "1e-30"], r"alpha = 1e-30 kg/\(N s\) is below 1e-12: .*fuel"),
        (["--objective", "seed-fuel", "--alpha", "1e-300"], r"alpha = 1e-300 kg/\(N s\) is below 1e-12"),
        (["--alpha", "0.5"], r"--alpha is the fuel rate of --objective seed-fuel; it does not apply to energy"),
        (["--thrust-min", "3"], r"--thrust-min goes with --mass and --thrust-max"),
        (["--nodes", "100000"], r"--nodes must be in \[2, 5000\], got 100000"),
        # Was "likely cause: poor scaling, try fewer nodes" (fewer nodes: longer intervals still).
        (["--tf", "1e5"], r"likely cause: t_f = 100000 s is very long for the move \(50 intervals of 2e\+03 s\)"),
    ],
)
def test_bad_plan_options(capsys, tmp_path, argv, message) -> None:
    out = tmp_path / "p.json"
    one_line_exit_2(capsys, ["plan", "--start", "0,0,1", "--goal", "5,0,1", "--tf", "3", "--out", str(out), *argv],
                    message)  # fmt: skip
    assert not out.exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["fly", "convex", "--duration", "4"], r"--duration does not apply to quadmj fly convex: the flight"),
        (["fly", "convex", "--set", "run.settle_time=1"], r"--set run\.settle_time: quadmj fly convex sets it"),
        (["fly", "convex", "--show-config"], r"--show-config prints a scenario's config"),
        (["compare", "--tf", "-1"], r"--tf must be a finite time > 0 s, got -1\.0"),
        (["compare", "--duration", "4"], r"--duration does not apply to quadmj compare"),
        (["fly", "convex", "--objective", "minsnap", "--obstacle", "sphere:0.5,0,1,0.2"],
         r"--objective minsnap is the closed-form minimum-snap polynomial: it has no keep-out zones"),
        (["fly", "convex", "--objective", ""], r"--objective '': choose energy, fuel, seed-fuel or minsnap"),  # flew
        # The flights' config is refused before a plan or the output directory exists (compare left an empty one).
        (["compare", "--seed=-3"], r"run\.seed must be in \[0, \d+\], got -3$"),
        (["compare", "--set", "foo.x=1"], r"unknown config key\(s\) foo; valid keys: name, run"),
        (["compare", "--set", "faults.rotor_index=9", "--set", "faults.rotor_start=1"],
         r"faults\.rotor_index must be in 0\.\.3, got 9"),
        (["fly", "convex", "--set", "ekf.q_scale=-1"], r"ekf\.q_scale must be >= 0, got -1\.0"),
        (["fly", "convex", "--port", "9000"], r"--port: option\(s\) of the live viewer, which is off"),
        (["compare", "--host", "0.0.0.0", "--no-linger"], r"--host, --no-linger: option\(s\) of the live viewer"),
    ],
)
def test_convex_flights_refuse_what_they_would_ignore(capsys, tmp_path, argv, message, monkeypatch) -> None:
    import quadmj.guidance.planner as cp  # where fly convex's flight_plan plans

    monkeypatch.setattr(cp, "make_plan", lambda *a, **k: pytest.fail("refused only after planning"))
    one_line_exit_2(capsys, [*argv, "--quiet", "--out", str(tmp_path / "r")] if argv[0] == "fly" else
                    [*argv, "--out", str(tmp_path / "r")], message)  # fmt: skip
    assert not (tmp_path / "r").exists()


def test_fly_convex_minsnap_flies(capsys, tmp_path) -> None:
    """Accepted, so it must work: the min-snap baseline flown alone (an AttributeError after the flight before)."""
    argv = ["fly", "convex", "--objective", "minsnap", "--goal", "1,0,1", "--tf", "1.5", "--quiet", "--no-rrd"]
    assert main([*argv, "--out", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "minsnap plan: 1.00 m in 1.5 s, minimum-snap polynomial" in out
    assert json.loads((tmp_path / "r" / "metrics.json").read_text())["status"] == "ok"


# ---------------------------------------------------------------------------------------------- run logs, plans
@pytest.fixture(scope="module")
def good_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("good") / "run"
    assert main([*FLY, "--out", str(run)]) == 0
    return run


def _edit_meta(key, value):
    def edit(run: Path) -> None:
        meta = json.loads((run / "meta.json").read_text())
        meta[key] = value
        (run / "meta.json").write_text(json.dumps(meta))

    return edit


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda r: (r / "metrics.json").write_bytes(b"\x98\x00" * 50), r"metrics\.json: not UTF-8 text \(byte 0x98"),
        (lambda r: (r / "metrics.json").write_text("[1, 2]"), r"metrics\.json: expected a JSON object, found list"),
        (lambda r: (r / "metrics.json").write_text('{"status": 3}'), r"metrics\.json: 'status' must be a string"),
        (lambda r: (r / "metrics.json").write_text('{"pos_rmse_m": "a"}'), r"'pos_rmse_m' must be a number, got 'a'"),
        (lambda r: (r / "meta.json").write_bytes(b"\xc4garbage"), r"meta\.json: not UTF-8 text \(byte 0xc4"),
        (lambda r: (r / "meta.json").write_text('"x"'), r"meta\.json: expected a JSON object, found str"),
        (_edit_meta("qpos_adr", "x"), r"meta\.json: 'qpos_adr' must be an integer, got 'x'"),
        (_edit_meta("qpos_adr", 99), r"meta\.json: qpos_adr = 99 leaves no free joint in the log's 17 state columns"),
        (_edit_meta("nq", 3), r"meta\.json: nq \+ nv \+ na = 13 does not match the log's 17 state columns"),
        # A flight killed with SIGKILL before its first chunk: meta.json says running, nothing else was written.
        (lambda r: (_edit_meta("status", "running")(r), shutil.rmtree(r / "log"), (r / "metrics.json").unlink()),
         r"log: missing \(run status: running\); the flight never finished a chunk \(killed, or still flying\)$"),
        (lambda r: (_edit_meta("status", "error")(r), _edit_meta("error", "faults.rotor_index must be in 0..3")(r),
                    shutil.rmtree(r / "log")),
         r"log: missing \(run status: error\); the run's error: faults\.rotor_index must be in 0\.\.3$"),
    ],
    ids=["metrics-binary", "metrics-list", "metrics-status", "metrics-type", "meta-binary", "meta-str",
         "meta-type", "meta-layout", "meta-dims", "killed-running", "setup-error"],  # fmt: skip
)
def test_garbage_run_files_for_report(capsys, tmp_path, good_run, edit, message) -> None:
    require_command("report")
    import shutil

    run = tmp_path / "run"
    shutil.copytree(good_run, run)
    edit(run)
    one_line_exit_2(capsys, ["report", str(run)], message)
    assert not (run / "report").exists()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\xff\xfe\x00plan", r"p\.json': not UTF-8 text"),
        (b'{"tf": ', r"p\.json' is not valid JSON"),
        (b"[1, 2, 3]", r"p\.json': a plan must be a JSON object"),
        (b'{"tf": 1}', r"p\.json': plan keys: missing"),
    ],
    ids=["binary", "truncated", "not-an-object", "missing-keys"],
)
def test_bad_plan_json_names_the_file(tmp_path, content, message) -> None:
    from quadmj.errors import GuidanceError
    from quadmj.guidance.plan import Plan

    (tmp_path / "p.json").write_bytes(content)
    with pytest.raises(GuidanceError, match=message):
        Plan.from_json(tmp_path / "p.json")


# ---------------------------------------------------------------------------------------------- Ctrl-C
def _ctrl_c_when(argv: list[str], ready, cwd: Path, timeout: float = 120.0) -> tuple[int, list[str]]:
    """Run ``quadmj argv`` in its own session, Ctrl-C it (SIGINT to the group) once ``ready()``; (code, stderr)."""
    import os
    import signal
    import time

    quadmj = str(Path(sys.executable).with_name("quadmj"))
    proc = subprocess.Popen([quadmj, *argv], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # fmt: skip
    try:
        t_end = time.monotonic() + timeout
        while not ready() and proc.poll() is None and time.monotonic() < t_end:
            time.sleep(0.05)
        assert proc.poll() is None, f"ended before Ctrl-C: {proc.communicate()}"
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    return proc.returncode, err.strip().splitlines()


def _flying(path: Path, _since: dict = {}) -> bool:  # noqa: B006 - the time ``running`` was first seen
    """True 0.7 s after the first log chunk of a ``running`` run: the loop is under way (a log to keep).

    (``meta.json`` says ``running`` from the directory's claim on, before the flight's own set-up: the chunk is what
    says the loop runs.)
    """
    import time

    if _status(path) != "running" or not any((path / "log").glob("chunk-*.parquet")):
        return False
    t0 = _since.setdefault(str(path), time.monotonic())
    return time.monotonic() - t0 > 0.7


def _status(path: Path) -> str | None:
    try:
        return json.loads((path / "meta.json").read_text()).get("status")
    except (OSError, ValueError):
        return None


@pytest.mark.slow
@pytest.mark.parametrize(
    ("argv", "ready"),
    [
        (["fly", "helix-a", "--duration", "100", "--quiet", "--no-rrd", "--out", "{out}"], _flying),
        (["sweep", "hover", "--seeds", "0..99", "--duration", "2", "--scheduler", "inline", "--quiet", "--out",
          "{out}"], lambda out: _status(out) == "running"),
        (["plan", "--start", "0,0,1", "--goal", "9,0,1", "--free-tf", "--nodes", "3000", "--obstacle",
          "sphere:4,0,1,1", "--out", "{out}.json"], lambda out: False),
        (["compare", "--tf", "60", "--no-rrd", "--out", "{out}"], lambda out: _flying(out / "energy")),
    ],
    ids=["fly", "sweep-inline", "plan", "compare"],
)
def test_ctrl_c_is_exit_130_one_line_and_the_run_is_marked(tmp_path, argv, ready) -> None:
    """Ctrl-C is not an error: exit 130, the one line ``quadmj: interrupted``, the run directory ``interrupted``."""
    import time

    out = tmp_path / "r"
    t0 = time.monotonic()
    solving = argv[0] == "plan"  # a plan has no directory to watch: Ctrl-C 4 s into the solves
    code, err = _ctrl_c_when([a.format(out=out) for a in argv],
                             lambda: ready(out) or (solving and time.monotonic() - t0 > 4), tmp_path)  # fmt: skip
    assert code == 130, err
    assert err == ["quadmj: interrupted"], err
    if argv[0] == "plan":
        assert not Path(f"{out}.json").exists()  # no half-written plan
        return
    assert _status(out) == "interrupted"
    if argv[0] == "compare":  # the directory of the three and the flight under way both say so
        assert _status(out / "energy") == "interrupted" and not (out / "fuel").exists()
    if argv[0] == "fly":
        r = load_run(out)
        assert r.metrics["status"] == "interrupted" and 0 < r.n < 50_000  # the partial log is kept


def test_an_interrupted_sweep_bar_ends_its_line() -> None:
    """Without --quiet the bar is open (no newline) when Ctrl-C comes: quadmj: interrupted was appended to it."""
    import io

    from quadmj.cli.options import sweep_progress

    buf = io.StringIO()
    show = sweep_progress(stream=buf)
    show(2, 6, {"ok": 2})
    show.end()
    show.end()  # once
    assert buf.getvalue().endswith("s left   \n") and buf.getvalue().count("\n") == 1
    done = io.StringIO()
    show = sweep_progress(stream=done)
    show(1, 1, {"ok": 1})
    show.end()  # a finished bar already ended its line
    assert done.getvalue().count("\n") == 1


@pytest.mark.parametrize(
    ("argv", "pattern"),
    [
        (["fly", "convex", "--hold", "-1"], r"--hold must be >= 0\.5 s"),
        (["fly", "convex", "--hold", "nan"], r"--hold must be >= 0\.5 s"),
        (["fly", "helix-a", "--hold", "3"], r"--hold: option\(s\) of `quadmj fly convex`"),
        (["fly", "convex-gust", "--replan", "-3"], r"--replan must be a rate >= 0 Hz"),
        (["fly", "helix-a", "--replan", "20"], r"--replan re-plans a convex plan: helix-a flies a helix reference"),
        (["fly", "convex", "--replan", "20", "--obstacle", "sphere:4,0,1,0.5@1:0,1"],
         r"sphere:4,0,1,0\.5@1:0,1.*the velocity needs 3 numbers"),
        (["fly", "convex", "--obstacle", "cylinder:4,0,0.5@1:0,1,0"], r"only spheres move"),
        (["fly", "convex-gust", "--set", "guidance.goal_change_time=1", "--set", "guidance.replan_hz=0"],
         r"a moved goal is flown by re-planning"),
        (["fly", "convex-goal-move", "--set", "guidance.goal_change_tf=4"], r"is beyond run\.duration"),
        (["fly", "convex-moving-sphere", "--set", 'guidance.obstacles=["box:1,2,3"]'],
         r"guidance\.obstacles\[0\]: obstacle 'box:1,2,3'"),
        (["fly", "convex-moving-sphere", "--set", "guidance.obstacles=3"], r"guidance\.obstacles must be a list"),
        (["fly", "convex-gust", "--set", "guidance.keepout_margin=-0.1"], r"guidance\.keepout_margin must be >= 0"),
    ],
    ids=["hold-negative", "hold-nan", "hold-scenario", "replan-negative", "replan-helix", "moving-velocity",
         "moving-cylinder", "goal-change-no-replan", "goal-change-too-late", "keepout-kind", "keepout-not-list",
         "margin-negative"],
)  # fmt: skip
def test_bad_replanning_input_is_one_line(capsys, tmp_path, argv, pattern) -> None:
    """Re-planning's options and keys (issue 15): refused in one line, exit 2, before a run directory exists."""
    one_line_exit_2(capsys, [*argv, "--quiet", "--no-rrd", "--out", str(tmp_path / "r")], pattern)
    assert not (tmp_path / "r").exists()
