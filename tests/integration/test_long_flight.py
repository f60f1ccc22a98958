"""Long flights: memory bounded whatever the duration, a streamed log that survives SIGKILL, the first step early.

The hour-long numbers (peak RSS, wall time, tracking over the hour) are measured by the commands in the README's
"Long flights" section; these tests check the mechanisms on flights short enough for the suite.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from quadmj.config import load_scenario
from quadmj.control.gain_window import segment_bounds
from quadmj.flight.setup import FIRST_SEGMENT_S, SEGMENT_GROWTH, SEGMENT_S, prepare
from quadmj.flight.sim import fly
from quadmj.plant import Plant
from quadmj.runlog import cut_short, load_run, metrics_from_run
from quadmj.runlog.storage import committed_rows

QUADMJ = [sys.executable, "-m", "quadmj"]


def _fly_cli(tmp_path: Path, name: str, *args: str) -> dict:
    out = tmp_path / name
    subprocess.run([*QUADMJ, "fly", *args, "--out", str(out), "--quiet"], check=True, capture_output=True, text=True,
                   timeout=600)  # fmt: skip
    return json.loads((out / "metrics.json").read_text())


def _segments(n: int) -> list[tuple[int, int]]:
    """The segments of an ``n``-step flight at 500 Hz without re-planning (what the flight's set-up makes)."""
    dt = 0.002
    return segment_bounds(n, round(SEGMENT_S / dt), round(FIRST_SEGMENT_S / dt), SEGMENT_GROWTH)


def test_memory_does_not_grow_with_the_flight(tmp_path: Path) -> None:
    """A 120 s hover peaks within 40 MB of a 20 s one (the whole-log design grew 5.1 MB per simulated second:
    510 MB more), and its log is on disk, in segments."""
    short = _fly_cli(tmp_path, "short", "hover", "--duration", "20")
    long = _fly_cli(tmp_path, "long", "hover", "--duration", "120")
    assert short["status"] == long["status"] == "ok"
    assert long["peak_rss_MB"] - short["peak_rss_MB"] < 40.0, (short["peak_rss_MB"], long["peak_rss_MB"])
    assert committed_rows(tmp_path / "long") == 60_000
    # one chunk a segment: 0.5 s, growing by SEGMENT_GROWTH up to 5 s (26 of them)
    assert len(list((tmp_path / "long" / "log").glob("chunk-*.parquet"))) == len(_segments(60_000)) == 26


def test_a_flight_killed_with_sigkill_leaves_its_finished_segments(tmp_path: Path) -> None:
    """SIGKILL mid-flight: every committed chunk reads back, the run says it was cut short, metrics recompute."""
    out = tmp_path / "killed"
    proc = subprocess.Popen([*QUADMJ, "fly", "helix-a", "--duration", "600", "--out", str(out), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            if len(list((out / "log").glob("chunk-*.parquet"))) >= 3 if (out / "log").exists() else False:
                break
            assert proc.poll() is None, "the flight ended before it could be killed"
            time.sleep(0.05)
        else:
            pytest.fail("no chunk was written in 300 s")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "metrics.json").exists()  # killed: the flight never wrote its end
    run = load_run(out)
    assert run.meta["status"] == "running"
    n = committed_rows(out)
    ends = [b for _, b in _segments(300_000)]
    assert n in ends and n >= ends[2], (n, ends[:5])  # whole segments only, three or more of them
    assert run.n == n
    np.testing.assert_allclose(np.diff(run.t), 0.002, rtol=1e-9)
    assert np.all(np.isfinite(run.state))
    msg = cut_short(run)
    assert msg is not None and "cut short" in msg and f"{n} steps" in msg
    m = metrics_from_run(out)
    assert m["steps"] == n and m["pos_rmse_m"] < 0.005
    rep = subprocess.run([*QUADMJ, "report", str(out), "--out", str(tmp_path / "fig")], capture_output=True,
                         text=True, timeout=300)  # fmt: skip
    assert rep.returncode == 0, rep.stderr
    assert rep.stderr.strip() == f"quadmj: notice: {msg}"  # the one line, saying where the flight stopped
    md = (tmp_path / "fig" / "report.md").read_text()
    assert f"status **running** · {n} steps of " in md and f"**Cut short:** {msg}." in md
    assert f"| pos_rmse_m | {m['pos_rmse_m'] * 1e3:.4g} | mm |" in md  # the metrics the committed log gives


def test_window_and_full_schedule_fly_the_same_helix() -> None:
    """The receding window against the full-horizon schedule (the oracle) on 20 s of helix A: the same
    tracking to a micrometre, the same estimate (the gains differ by < 1e-6 relative)."""
    out = {}
    for horizon in ("window", "full"):
        cfg = load_scenario("helix-a", overrides=["run.duration=20", f'lqr.horizon="{horizon}"'])
        res = fly(prepare(Plant.from_path(cfg.run.model), cfg))
        out[horizon] = res
    a, b = out["window"].metrics, out["full"].metrics
    assert abs(a["pos_rmse_m"] - b["pos_rmse_m"]) < 1e-6
    assert abs(a["pos_max_err_m"] - b["pos_max_err_m"]) < 1e-6
    assert a["nees_band_frac"] == b["nees_band_frac"]
    np.testing.assert_allclose(out["window"].log["state"], out["full"].log["state"], rtol=0, atol=1e-6)


def test_the_first_step_comes_early_whatever_the_duration() -> None:
    """Set-up before take-off is one segment's: a 1000 s flight prepares as fast as a 10 s one (within 50 %)."""
    times = {}
    for d in (10.0, 1000.0):
        cfg = load_scenario("helix-a", overrides=[f"run.duration={d}"])
        plant = Plant.from_path(cfg.run.model)
        prepare(plant, cfg)  # warm
        tic = time.perf_counter()
        setup = prepare(plant, cfg)
        times[d] = time.perf_counter() - tic
        assert setup.first.k1 == 250
    assert times[1000.0] < 1.5 * times[10.0] + 0.05, times
