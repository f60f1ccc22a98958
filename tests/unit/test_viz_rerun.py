"""quadmj.viz.rerun_rec: the headless .rrd read back holds every entity with one sample per logged step; the live
stream's servers listen on loopback only, or it refuses."""

from __future__ import annotations

import time
import urllib.request

import numpy as np
import pytest

from quadmj.errors import ConfigError, RunLogError
from quadmj.runlog import load_run
from quadmj.telemetry import frames_from_log
from quadmj.viz import rerun_rec
from quadmj.viz.rerun_rec import ENTITIES, RerunLiveObserver, to_xyzw, write_rrd
from quadmj.viz.scene import airframe

from .conftest_viz import listening_addresses, truncate_log, write_synthetic_run


def _read(path, with_cols=True):
    """entity -> {"rows": temporal rows, "static": static rows, "cols": {column: list of row values}} of an .rrd.

    Time columns (durations) are read as integer nanoseconds.
    """
    import pyarrow as pa
    import rerun.chunk as rc

    out: dict[str, dict] = {}
    for ch in rc.RrdReader(path).stream():
        e = out.setdefault(ch.entity_path.lstrip("/"), {"rows": 0, "static": 0, "cols": {}})
        if ch.is_static:
            e["static"] += ch.num_rows
        else:
            e["rows"] += ch.num_rows
        if not with_cols:
            continue
        rb = ch.to_record_batch()
        for name in rb.schema.names:
            col = rb.column(name)
            if pa.types.is_duration(col.type):
                col = col.cast(pa.int64())
            e["cols"].setdefault(name, []).extend(col.to_pylist())
    return out


@pytest.fixture(scope="module")
def plan_run(tmp_path_factory):
    return write_synthetic_run(tmp_path_factory.mktemp("rrd") / "run", n=1500, plan=True)


def test_quaternion_order_converted_once():
    q_wxyz = np.array([[0.9, 0.1, 0.2, 0.3]])
    assert np.allclose(to_xyzw(q_wxyz), [[0.1, 0.2, 0.3, 0.9]])


def test_rrd_holds_every_entity_with_one_sample_per_step(plan_run):
    run = load_run(plan_run)
    path = write_rrd(plan_run)
    assert path == plan_run / "flight.rrd" and not (plan_run / "flight.rrd.part").exists()
    rec = _read(path)
    for ent in ENTITIES:
        assert rec[ent]["rows"] == run.n, ent
    # NEES everywhere, NIS only where the filter updated (NaN elsewhere is not logged).
    assert rec["plots/nees"]["rows"] == run.n
    assert rec["plots/nis"]["rows"] == int(np.isfinite(run.log["nis"]).sum())
    # Static scene: every airframe geom under the moving frame, reference, whole trail, plan and quivers.
    af = airframe(run.model_path)
    meshes = [e for e in rec if e.startswith("world/quad/geom/")]
    assert len(meshes) == len(af.meshes)
    for ent in ("world/reference", "world/trail", "world/plan/path", "world/plan/thrust"):
        assert rec[ent]["static"] == 1 and rec[ent]["rows"] == 0, ent
    assert rec["world/trail"]["rows"] == 0  # logged once, not per step (that would be O(N^2))


def test_rrd_values_match_the_log(plan_run):
    run = load_run(plan_run)
    rec = _read(write_rrd(plan_run))
    quad = rec["world/quad"]["cols"]
    trans = np.array([r[0] for r in quad["Transform3D:translation"]])
    quat = np.array([r[0] for r in quad["Transform3D:quaternion"]])
    t_ns = np.array(rec["world/quad"]["cols"]["sim_time"])
    order = np.argsort(t_ns)
    assert np.allclose(t_ns[order] * 1e-9, run.t, atol=1e-9)
    assert np.allclose(trans[order], run.pos, atol=1e-6)
    assert np.allclose(quat[order], to_xyzw(run.quat), atol=1e-6)  # Rerun's (x, y, z, w)
    # One arrow per rotor per step, along the rotor axis with length proportional to its thrust.
    vec = rec["world/thrust"]["cols"]["Arrows3D:vectors"]
    assert all(len(v) == 4 for v in vec)
    lengths = np.array([[np.linalg.norm(a) for a in v] for v in vec])
    m_per_N = 2.0 * airframe(run.model_path).size / 3.5126
    assert np.allclose(np.sort(lengths.ravel()), np.sort((run.thrust * m_per_N).ravel()), rtol=1e-5)
    # Tracking error in millimetres, three series per row.
    err = np.array(rec["plots/pos_err_mm"]["cols"]["Scalars:scalars"])
    assert err.shape == (run.n, 3)
    assert np.allclose(np.sort(err[:, 0]), np.sort(1e3 * (run.pos - run.pos_ref)[:, 0]), atol=1e-6)
    # The 3-sigma ellipsoid of an isotropic covariance is a sphere of radius 3 sigma.
    half = np.array([r[0] for r in rec["world/estimate/cov"]["cols"]["Ellipsoids3D:half_sizes"]])
    sig = np.sqrt(run.log["P_pos"][:, 0, 0])
    assert np.allclose(np.sort(half[:, 0]), np.sort(3 * sig), rtol=1e-5)


def test_rrd_blueprint_is_stored(plan_run):
    import rerun.chunk as rc

    reader = rc.RrdReader(write_rrd(plan_run))
    assert [s.kind for s in reader.blueprints()] == ["blueprint"]


def test_50000_steps_record_in_seconds(tmp_path):
    # A 100 s flight at 500 Hz. Logging step by step (rr.log per entity per step) takes tens of seconds
    # here; column batches take well under one. The bound leaves a 10x margin for a loaded machine.
    rd = write_synthetic_run(tmp_path / "long", n=50_000)
    t0 = time.perf_counter()
    path = write_rrd(rd)
    elapsed = time.perf_counter() - t0
    assert elapsed < 10.0
    assert _read(path, with_cols=False)["world/quad"]["rows"] == 50_000


def test_corrupt_log_is_a_run_log_error(tmp_path):
    rd = write_synthetic_run(tmp_path / "bad", n=200)
    truncate_log(rd, 1 / 3)
    with pytest.raises(RunLogError, match=r"log/chunk-000000\.parquet: truncated or corrupt"):
        write_rrd(rd)
    assert not (rd / "flight.rrd").exists()


def test_live_stream_binds_loopback_only_and_serves_the_viewer(tmp_path):
    run = load_run(write_synthetic_run(tmp_path / "live", n=600))
    with RerunLiveObserver(realtime=False, flush_hz=50.0) as obs:
        for port in (obs.grpc_port, obs.web_port):
            assert listening_addresses(port) == {"127.0.0.1"}, port
        assert obs.url.startswith(f"http://127.0.0.1:{obs.web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1")
        with urllib.request.urlopen(f"http://127.0.0.1:{obs.web_port}/", timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read(4096).lower()
        info = dict(run.meta, model=run.model_path, reference_path=run.pos_ref.tolist())
        obs.start(info)
        for f in frames_from_log(run.log):
            obs.update(f)
        obs.finish("ok")
        assert obs._buf == []  # everything sent
        pid = obs.pid
    assert obs._proc.poll() is not None, f"viewer process {pid} still running"
    for port in (obs.grpc_port, obs.web_port):
        assert listening_addresses(port) == set()


def test_live_stream_refuses_without_the_bundled_viewer(monkeypatch, tmp_path):
    import rerun_cli

    monkeypatch.setattr(rerun_cli, "__file__", str(tmp_path / "rerun_cli" / "__init__.py"))
    with pytest.raises(ConfigError, match=r"0\.0\.0\.0.*--viewer viser"):
        rerun_rec.rerun_executable()


def test_live_viewer_process_ends_with_the_interpreter():
    # A flight that never calls close() (an exception, a forgotten observer) must not leave the
    # viewer's server running after quadmj exits.
    import os
    import subprocess
    import sys

    code = "from quadmj.viz.rerun_rec import RerunLiveObserver; o = RerunLiveObserver(); print(o.pid, flush=True)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    pid = int(r.stdout.split()[0])
    t_end = time.monotonic() + 5
    while time.monotonic() < t_end:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        try:  # reaped by init once orphaned; a zombie still counts as ended
            if open(f"/proc/{pid}/stat").read().split()[2] == "Z":
                break
        except OSError:
            break
        time.sleep(0.05)
    else:
        raise AssertionError(f"viewer process {pid} outlived its interpreter")


def test_live_stream_reaches_a_second_client_during_the_flight_and_all_of_it_after(tmp_path):
    from .conftest_viz import GrpcCounter

    run = load_run(write_synthetic_run(tmp_path / "live", n=1000, plan=True))
    frames = list(frames_from_log(run.log))
    with RerunLiveObserver(realtime=False, flush_hz=1000.0) as obs:
        counter = GrpcCounter(obs.grpc_url, tmp_path / "received")
        try:
            obs.start(dict(run.meta, model=run.model_path, reference_path=run.pos_ref.tolist(), plan=run.plan))
            for f in frames[:400]:
                obs.update(f)
            obs._flush()
            obs._rec.flush(timeout_sec=10)
            # Live: the first part arrives while the flight is still going (nothing of the rest was sent).
            mid = counter.wait_rows("world/quad", 400)
            assert mid.get("world/quad") == 400, mid
            static = counter.rows(static=True)
            assert static.get("world/plan/thrust") == 1 and static.get("world/plan/path") == 1  # the plan's quivers
            for f in frames[400:]:
                obs.update(f)
            obs.finish("ok")
            assert counter.wait_rows("run/status", 1, static=True).get("run/status") == 1
            got = counter.rows()
            for ent in ENTITIES:
                assert got.get(ent) == run.n, (ent, got.get(ent))
        finally:
            counter.close()


def test_live_stream_is_paced_to_real_time_times_speed(tmp_path):
    run = load_run(write_synthetic_run(tmp_path / "paced", n=1001))
    frames = list(frames_from_log(run.log))  # 2 s of flight
    with RerunLiveObserver(realtime=True, speed=4.0) as obs:
        obs.start(dict(run.meta, model=run.model_path))
        t0 = time.perf_counter()
        for f in frames:
            obs.update(f)
        wall = time.perf_counter() - t0
        obs.finish("ok")
    # 2 s at 4x real time is never less than 0.5 s of wall time (unpaced, these updates take ~0.1 s).
    assert wall >= 0.47, wall


def test_each_flight_is_a_recording_of_its_own(tmp_path):
    run = load_run(write_synthetic_run(tmp_path / "two", n=200))
    with RerunLiveObserver(realtime=False) as obs:
        for name in ("compare-energy", "compare-fuel"):
            obs.start(dict(run.meta, model=run.model_path, scenario=name))
            for f in frames_from_log(run.log):
                obs.update(f)
            obs.finish("ok")
        assert obs.n_flights == 2 and len(obs._recs) == 2
        assert obs._recs[0].get_recording_id() != obs._recs[1].get_recording_id()


def _long_run(base, n_chunks: int):
    """A run of n_chunks x 2500 steps written chunk by chunk (a synthetic chunk repeated, its time shifted)."""
    import json
    import shutil

    from quadmj.runlog import RunDir, storage

    seed = write_synthetic_run(base / "seed", n=2500)
    log = storage.read_arrays(seed)
    rd = RunDir(base / "run")
    rd.path.mkdir(parents=True)
    rd.meta = json.loads((seed / "meta.json").read_text())
    for f in ("meta.json", "metrics.json"):
        shutil.copy(seed / f, rd.path / f)
    with rd.open_log() as w:
        for i in range(n_chunks):
            w.append({**log, "t": log["t"] + i * 5.0})
    return rd.path


def test_rrd_memory_does_not_grow_with_the_flight(tmp_path):
    """A log 5x longer records at the same peak RSS: the log is sent batch by batch and rerun's file sink keeps none.

    Measured for this PR: a 1.8 M-step synthetic run (one hour at 500 Hz, 770 MB of log) peaks at 364 MB, as a
    360 k-step one does; the whole-log writer it replaced peaked at 3.7 GB. Each size in a fresh process (VmHWM).
    """
    import subprocess
    import sys

    probe = (
        "import sys\n"
        "def hwm():\n"
        "    with open('/proc/self/status') as f:\n"
        "        return next(int(x.split()[1]) * 1024 for x in f if x.startswith('VmHWM:'))\n"
        "from quadmj.viz.rerun_rec import write_rrd\n"
        "b = hwm(); write_rrd(sys.argv[1]); print(hwm() - b)\n"
    )
    grow = {}
    for n_chunks in (20, 100):
        rd = _long_run(tmp_path / str(n_chunks), n_chunks)
        out = subprocess.run([sys.executable, "-c", probe, str(rd)], capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stderr[-2000:]  # the probe's own traceback, if it failed
        grow[n_chunks] = int(out.stdout.split()[-1])
        if n_chunks == 100:
            assert _read(rd / "flight.rrd", with_cols=False)["world/quad"]["rows"] == 250_000
    extra_log = 80 * 2500 * 104 * 8  # bytes of the 80 more chunks' arrays (104 float64 per step): 166 MB
    assert grow[100] - grow[20] < 0.25 * extra_log, grow


def test_a_replanned_flight_records_every_replan_at_its_time(tmp_path):
    """``world/plan`` of a re-planned run: the first plan at t = 0, then each re-plan that brought a plan at its
    take-over time (temporal, not static, so the viewer shows the plan in force); ``run/replan`` one line each."""
    import json

    from quadmj.cli import main

    out = tmp_path / "replan"
    assert main(["fly", "convex", "--start=0,0,1", "--goal=2,1,1.5", "--tf", "2", "--replan", "10", "--out",
                 str(out), "--quiet", "--no-rrd"]) == 0  # fmt: skip
    events = [json.loads(line) for line in (out / "replans.jsonl").read_text().splitlines()]
    with_plan = [e for e in events if e["plan"] is not None]
    assert len(events) >= 10 and with_plan
    import pyarrow as pa
    import rerun.chunk as rc

    path = write_rrd(out)
    rec = _read(path, with_cols=False)
    assert rec["world/plan/path"]["static"] == 0
    assert rec["world/plan/path"]["rows"] == 1 + len(with_plan)
    assert rec["run/replan"]["rows"] == len(events)
    times = []
    for ch in rc.RrdReader(path).stream():
        if ch.entity_path.lstrip("/") == "world/plan/path":
            col = ch.to_record_batch().column("sim_time").cast(pa.int64())
            times += [v * 1e-9 for v in col.to_pylist()]
    assert np.allclose(np.sort(times), np.sort([0.0] + [e["t_apply"] for e in with_plan]), atol=1e-6)
