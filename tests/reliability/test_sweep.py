"""Monte Carlo sweeps on Dask: fault specs, seed ranges, statistics, and a sweep end to end through the CLI."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import pytest
from scipy.stats import chi2

from quadmj.campaign import (
    LOST,
    FaultSpec,
    FlightSummary,
    build_tasks,
    consistency,
    fault_response,
    parse_fault,
    parse_faults,
    parse_seeds,
    preflight,
    replot,
    run_sweep,
)
from quadmj.campaign.runner import LOCAL_CLUSTER_CONFIG
from quadmj.cli import main
from quadmj.config import load_scenario
from quadmj.errors import ConfigError
from quadmj.flight.setup import prepare
from quadmj.flight.sim import fly
from quadmj.plant import Plant


# ---------------------------------------------------------------------------------------------- fault specs
@pytest.mark.parametrize(
    ("spec", "overrides", "onset"),
    [
        ("none", (), 0.0),
        ("rotor:0@5.0x0.8", ("faults.rotor_index=0", "faults.rotor_start=5.0", "faults.rotor_scale=0.8"), 5.0),
        ("dropout@10.0+0.5", ("faults.mocap_dropout_start=10.0", "faults.mocap_dropout_duration=0.5"), 10.0),
        ("stuck@10.0+0.5", ("faults.mocap_stuck_start=10.0", "faults.mocap_stuck_duration=0.5"), 10.0),
        ("glitch@10.0:1,0,0", ("faults.mocap_glitch_time=10.0", "faults.mocap_glitch=[1.0, 0.0, 0.0]"), 10.0),
        ("gust@5.0+1.0:3,0,0", ("faults.gust_start=5.0", "faults.gust_duration=1.0",
                                "faults.gust_speed=[3.0, 0.0, 0.0]"), 5.0),  # fmt: skip
        ("wind:2,0,0", ("faults.wind=[2.0, 0.0, 0.0]",), 0.0),
        ("accel-bias:0.7,0,0", ("sensors.accel_bias=[0.7, 0.0, 0.0]",), 0.0),
        ("gyro-bias:0.01,0,0", ("sensors.gyro_bias=[0.01, 0.0, 0.0]",), 0.0),
        ("rotor-noise:0.05", ("noise.rotor_sigma=0.05",), 0.0),
        ("accel-bias@5:0.7,0,0", ("faults.accel_bias_start=5.0", "faults.accel_bias_step=[0.7, 0.0, 0.0]"), 5.0),
        ("gyro-bias@2.5:0,0.01,0", ("faults.gyro_bias_start=2.5", "faults.gyro_bias_step=[0.0, 0.01, 0.0]"), 2.5),
        ("rotor:1@3x0.5&wind:1,0,0", ("faults.rotor_index=1", "faults.rotor_start=3.0", "faults.rotor_scale=0.5",
                                      "faults.wind=[1.0, 0.0, 0.0]"), 0.0),  # fmt: skip
    ],
)
def test_fault_spec_maps_to_config_overrides(spec, overrides, onset) -> None:
    f = parse_fault(spec)
    assert f.label == spec and f.overrides == overrides and f.onset == onset


def test_fault_overrides_reach_the_flight_config() -> None:
    """Each arm's config carries its fault (and only its own); seeds are set per task."""
    tasks = build_tasks("hover", [3, 4], parse_faults(["none", "rotor:2@1.5x0.7", "accel-bias:0.7,0,0"]),
                        overrides=["run.duration=2"])  # fmt: skip
    assert [(t.seed, t.fault.label) for t in tasks][:3] == [(3, "none"), (4, "none"), (3, "rotor:2@1.5x0.7")]
    assert all(t.cfg.run.seed == t.seed and t.cfg.run.duration == 2.0 for t in tasks)
    none, rotor, bias = tasks[0].cfg, tasks[2].cfg, tasks[4].cfg
    assert none.faults.rotor_start < 0 and none.sensors.accel_bias == (0.0, 0.0, 0.0)
    assert (rotor.faults.rotor_index, rotor.faults.rotor_start, rotor.faults.rotor_scale) == (2, 1.5, 0.7)
    assert bias.sensors.accel_bias == (0.7, 0.0, 0.0) and bias.faults.rotor_start < 0


def test_campaign_expands_to_every_fault_kind() -> None:
    labels = [f.label for f in parse_faults(["campaign"])]
    kinds = {lab.split("@")[0].split(":")[0] for lab in labels}
    assert kinds == {"none", "rotor", "dropout", "stuck", "glitch", "accel-bias", "gyro-bias", "gust", "wind",
                     "rotor-noise"}  # fmt: skip


@pytest.mark.parametrize(
    ("spec", "pattern"),
    [
        ("rotor:0@", "cannot parse"),  # rotor:0@5 is a rotor lost outright; a missing time is not
        ("rotor:0@5x1.2", r"fraction must be in \[0, 1\]"),
        ("dropout@-1+0.5", "start time must be >= 0"),
        ("dropout@1+0", "duration must be > 0"),
        ("glitch@1:1,0", "must be X,Y,Z"),
        ("wind:nan,0,0", "must be finite"),
        ("rotor-noise:-0.1", "must be >= 0"),
        ("accel-bias@-1:0.7,0,0", "bias onset must be >= 0"),
        ("gyro-bias@2:0.01", "must be X,Y,Z"),
        ("accel-bias@2:0.1,0,0&accel-bias@3:0.1,0,0", "sets faults.accel_bias_start, faults.accel_bias_step twice"),
        ("earthquake@3", "cannot parse"),
        ("wind:1,0,0&wind:2,0,0", "sets faults.wind twice"),
        ("", "empty spec"),
    ],
)
def test_bad_fault_spec_is_refused(spec, pattern) -> None:
    with pytest.raises(ConfigError, match=pattern):
        parse_fault(spec)


def test_fault_after_the_flight_and_bad_rotor_are_refused_before_flying() -> None:
    with pytest.raises(ConfigError, match="not before the end of the 2 s flight"):
        build_tasks("hover", [0], [parse_fault("rotor:0@2x0.8")], overrides=["run.duration=2"])
    tasks = build_tasks("hover", [0], [parse_fault("rotor:7@1x0.8")], overrides=["run.duration=2"])
    with pytest.raises(ConfigError, match=r"rotor_index must be in 0\.\.3"):
        preflight(tasks)


def test_every_timed_term_must_start_before_the_end() -> None:
    """A compound spec's onset is its earliest term (0 with a wind); each timed term is checked on its own."""
    f = parse_fault("wind:1,0,0&rotor:0@3x0.5&dropout@1+0.5")
    assert f.onset == 0.0 and f.timed == (("rotor:0@3x0.5", 3.0), ("dropout@1+0.5", 1.0))
    f.check_within(3.5)
    with pytest.raises(ConfigError, match=r"'rotor:0@3x0\.5' starts at 3 s, not before the end of the 3 s flight"):
        f.check_within(3.0)
    parse_fault("wind:1,0,0&gyro-bias:0.01,0,0").check_within(1e-3)  # nothing timed: nothing to miss


@pytest.mark.parametrize(
    ("text", "seeds"), [("0..3", [0, 1, 2, 3]), ("5", [5]), ("0..2,9", [0, 1, 2, 9]), ("7,3", [7, 3])]
)
def test_seed_syntax(text, seeds) -> None:
    assert parse_seeds(text) == seeds


@pytest.mark.parametrize("text", ["3..1", "a..b", "-1..3", "1,1", ""])
def test_bad_seeds_are_refused(text) -> None:
    with pytest.raises(ConfigError):
        parse_seeds(text)


# ---------------------------------------------------------------------------------------------- statistics
def test_fault_response_peak_and_recovery() -> None:
    t = np.arange(0, 5, 0.01)
    err = np.full_like(t, 0.01)
    err[(t >= 2.0) & (t < 2.7)] = 0.2  # out of 5 cm from 2.0 to 2.69 s
    r = fault_response(t, err, onset=2.0)
    assert r["fault_peak_err_m"] == 0.2
    assert r["recovery_time_s"] == pytest.approx(0.7)  # first sample back inside, 2.70 s, minus the onset
    assert fault_response(t, np.full_like(t, 0.01), 2.0)["recovery_time_s"] == 0.0  # never left
    err[-1] = 0.06
    assert np.isnan(fault_response(t, err, 2.0)["recovery_time_s"])  # out at the end: not recovered


def _synthetic(rng, runs: int, m: int, dof: int, scale: float) -> list[FlightSummary]:
    t = np.arange(m) * 0.1
    out = []
    for i in range(runs):
        out.append(FlightSummary(
            i, i, "none", "ok", None, t=t, nees=scale * rng.chisquare(dof, m), nis=scale * rng.chisquare(12, m),
            nis_dof=np.full(m, 12.0), pos_err=np.zeros(m), dof=dof,
        ))  # fmt: skip
    return out


def test_consistency_band_holds_95_percent_for_a_consistent_filter() -> None:
    """Chi-square NEES/NIS samples (seeded): the per-step average across 20 runs lies in its band ~95 % of the time.

    400 steps: a binomial(400, 0.95) fraction has sigma 1.1 %, so >= 0.9 is a 4.5-sigma margin. The same samples
    scaled by 1.5 (an overconfident filter) leave the band [0.85, 1.16] (R = 20, dof 16) almost always.
    """
    rng = np.random.default_rng(0)
    c = consistency(_synthetic(rng, 20, 400, 16, 1.0))
    assert c.runs.tolist() == [20] * 400
    # The band: chi2.ppf([0.025, 0.975], R dof) / (R dof), R = 20 runs, dof 16.
    assert (c.anees_lo[0], c.anees_hi[0]) == pytest.approx(chi2.ppf([0.025, 0.975], 320) / 320, rel=1e-12)
    assert c.anis_lo[0] == pytest.approx(chi2.ppf(0.025, 240) / 240, rel=1e-12)
    assert 0.9 <= c.nees_frac <= 1.0 and 0.9 <= c.nis_frac <= 1.0
    bad = consistency(_synthetic(np.random.default_rng(0), 20, 400, 16, 1.5))
    assert bad.nees_frac < 0.05 and bad.nis_frac < 0.05


def test_consistency_counts_only_runs_alive() -> None:
    """A run that ended early (diverged) drops out of the average and of the band's degrees of freedom."""
    rng = np.random.default_rng(1)
    runs = _synthetic(rng, 4, 50, 16, 1.0)
    short = runs[0]
    for name in ("t", "nees", "nis", "nis_dof", "pos_err"):
        setattr(short, name, getattr(short, name)[:20])
    c = consistency(runs)
    assert c.runs[:20].tolist() == [4] * 20 and c.runs[20:].tolist() == [3] * 30
    assert c.anees[30] == pytest.approx(np.mean([r.nees[30] for r in runs[1:]]) / 16)


# ---------------------------------------------------------------------------------------------- sweeps on Dask
@pytest.mark.slow
def test_sweep_cli_end_to_end(tmp_path, capsys, dask_client) -> None:
    """``quadmj sweep`` on a running scheduler: one row per flight, failures are rows, every output is written.

    Arms: the baseline and a total loss of rotor 0 at 0.5 s with the relaxed hover off (the flight must end:
    ``rotor_lost`` rows, not a lost sweep; the landing is tested on its own). The baseline rows must equal the
    same flights flown in this process bit for bit (the workers' cached gain schedule changes nothing).
    """
    out = tmp_path / "sweep"
    addr = dask_client.scheduler.address
    code = main(["sweep", "hover", "--seeds", "0..2", "--duration", "2", "--fault", "none", "--fault",
                 "rotor:0@0.5x0", "--set", "ekf.relaxed_hover=false", "--scheduler", addr, "--out", str(out),
                 "--quiet"])  # fmt: skip
    printed = capsys.readouterr().out
    assert code == 0
    assert "rotor:0@0.5x0" in printed and "0/3" in printed and "3/3" in printed  # campaign table: survivals
    table = pq.read_table(out / "results.parquet").to_pylist()
    csv = pcsv.read_csv(out / "results.csv").to_pylist()
    assert len(table) == 6 and len(csv) == 6  # one row per flight, none lost
    for a, b in zip(table, csv, strict=True):
        assert (a["seed"], a["fault"], a["status"]) == (b["seed"], b["fault"], b["status"])
        assert a["pos_rmse_m"] == pytest.approx(b["pos_rmse_m"], rel=1e-12)
    for key in ("seed", "fault", "status", "error", "pos_rmse_m", "nees_mean", "fault_peak_err_m",
                "recovery_time_s", "nis_rejected"):  # fmt: skip
        assert key in table[0], key
    rows = {(r["fault"], r["seed"]): r for r in table}
    assert all(rows[("none", s)]["status"] == "ok" for s in range(3))
    lost = [rows[("rotor:0@0.5x0", s)] for s in range(3)]
    # A dead rotor on a quadrotor: found by the rotor monitor and ended as rotor_lost (it used to fly on until the
    # tracking error passed run.diverge_distance)
    assert all(r["status"] == "rotor_lost" and "lost: its effectiveness" in r["error"] for r in lost)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["status"] == "ok" and meta["seeds"] == [0, 1, 2]
    arm = next(a for a in meta["faults"] if a["fault"] == "rotor:0@0.5x0")
    assert arm["overrides"] == ["faults.rotor_index=0", "faults.rotor_start=0.5", "faults.rotor_scale=0.0"]
    assert arm["config"]["faults"]["rotor_scale"] == 0.0
    camp = {r["fault"]: r for r in json.loads((out / "campaign.json").read_text())["rows"]}
    assert camp["none"]["survived"] == 3 and camp["rotor:0@0.5x0"]["survived"] == 0
    for png in ("rmse.png", "consistency.png", "survival.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    for png in ("rmse.png", "consistency.png", "survival.png"):
        (out / png).unlink()
    assert all(f.read_bytes()[:4] == b"\x89PNG" for f in replot(out))  # figures redrawn from the stored results
    cons = np.load(out / "consistency.npz")
    assert cons["none/anees"].shape == cons["none/t"].shape and len(cons["none/t"]) > 10
    # Same flight in this process: identical metrics (determinism across processes and the setup cache).
    cfg = load_scenario("hover", overrides=["run.duration=2", "run.seed=1"])
    local = fly(prepare(Plant.from_path(cfg.run.model), cfg)).metrics
    assert rows[("none", 1)]["pos_rmse_m"] == local["pos_rmse_m"]
    assert rows[("none", 1)]["nees_mean"] == local["nees_mean"]


@pytest.mark.slow
def test_an_exception_in_a_worker_is_a_row(tmp_path, dask_client) -> None:
    """A flight whose model vanished before it flew raises ModelError in the worker: a ``crashed`` row with the
    error; the other flight of the sweep is unaffected."""
    model = tmp_path / "gone.xml"
    shutil.copy(Plant.from_path("os4").source, model)
    good = build_tasks("hover", [0], overrides=["run.duration=1"])
    bad = build_tasks("hover", [0], [FaultSpec("none")], overrides=["run.duration=1", f'run.model="{model}"'])
    model.unlink()
    tasks = [good[0], type(bad[0])(1, 0, bad[0].fault, bad[0].cfg, bad[0].stride)]
    res = run_sweep(tasks, client=dask_client)
    assert [s.index for s in res.summaries] == [0, 1]
    ok, crashed = res.summaries
    assert ok.status == "ok" and len(ok.t) > 0
    assert crashed.status == "crashed" and "ModelError" in crashed.error and "not found" in crashed.error
    assert crashed.status != LOST  # the worker survived; only the flight failed


@pytest.mark.slow
def test_local_cluster_listens_on_localhost_only(dask_client) -> None:
    """Scheduler, workers and the scheduler's HTTP endpoint bind 127.0.0.1 (not 0.0.0.0, not the busy 8787)."""
    info = dask_client.scheduler_info()
    assert info["address"].startswith("tcp://127.0.0.1:")
    assert len(info["workers"]) == 2 and all(a.startswith("tcp://127.0.0.1:") for a in info["workers"])
    host, port = dask_client.run_on_scheduler(lambda dask_scheduler: (dask_scheduler.http_server.address,
                                                                      dask_scheduler.http_server.port))  # fmt: skip
    assert host == "127.0.0.1" and port != 8787
    threads = {w["nthreads"] for w in info["workers"].values()}
    assert threads == {1}  # one thread per worker process: flights do not share an interpreter


@pytest.mark.slow
def test_local_cluster_runs_without_the_bookkeeping_nobody_reads(dask_client) -> None:
    """No statistical profiler in the workers (no dashboard shows it) and a 1 s event-loop tick in every process.

    distributed's defaults (a stack sample every 10 ms, a tick every 20 ms) cost two idle workers and their
    scheduler 8 CPU-s a minute; ``LOCAL_CLUSTER_CONFIG``'s 2.
    """
    assert LOCAL_CLUSTER_CONFIG == {"distributed.worker.profile.enabled": False,
                                    "distributed.admin.tick.interval": "1s"}  # fmt: skip
    workers = dask_client.run(lambda dask_worker: ("profile" in dask_worker.periodic_callbacks,
                                                   dask_worker._tick_interval))  # fmt: skip
    assert len(workers) == 2 and set(workers.values()) == {(False, 1.0)}, workers
    assert dask_client.run_on_scheduler(lambda dask_scheduler: dask_scheduler._tick_interval) == 1.0


@pytest.mark.parametrize("spec", ["accel-bias:0.7,0,0", "gyro-bias@1:0.01,0,0"])
def test_an_imu_fault_without_an_imu_is_refused(spec: str) -> None:
    """The seed's full-state suite (``--paper``) has no IMU: a bias there would silently never happen."""
    with pytest.raises(ConfigError, match="an IMU bias needs the imu-mocap suite"):
        load_scenario("helix-b", overrides=["sensors.suite='full'", *parse_fault(spec).overrides])
    load_scenario("helix-b", overrides=list(parse_fault(spec).overrides))  # the imu-mocap suite takes it


@pytest.mark.parametrize("spec", ["dropout@1+0.5", "stuck@1.5+0.5", "glitch@1:1,0,0", "glitch@1:0.5,0,0&stuck@2"])
def test_a_motion_capture_fault_without_a_motion_capture_is_refused(spec: str) -> None:
    """The full-state suite measures the whole state, with no motion capture: its dropout, stuck sample and glitch
    were accepted, named in the run, and flown as a fault-free flight (the metrics bit for bit the same)."""
    with pytest.raises(ConfigError, match="a motion-capture fault needs the imu-mocap suite"):
        load_scenario("helix-b", overrides=["sensors.suite='full'", *parse_fault(spec).overrides])
    load_scenario("helix-b", overrides=list(parse_fault(spec).overrides))  # the imu-mocap suite takes it


def test_a_results_column_of_words_and_numbers_is_written_as_words() -> None:
    """The results table takes each column's type from its values: numbers (ints with floats as floats), words,
    and a column a later metric fills with a word in one row and a number in another as words (pyarrow refused
    the mixed column and the sweep's write-up failed); None stays missing."""
    from quadmj.campaign.output import _table

    t = _table([{"a": 1, "b": "margin", "c": 0.5}, {"a": 2.5, "b": None, "c": "fixed"}, {"a": None}])
    assert t.column("a").to_pylist() == [1.0, 2.5, None]
    assert t.column("b").to_pylist() == ["margin", None, None]
    assert t.column("c").to_pylist() == ["0.5", "fixed", None]
