"""A real flight SIGKILLed mid-air: its run directory keeps every log chunk committed, and reads, reports and replays.

The process gets no chance to finalize anything (no handler runs on SIGKILL): meta.json stays ``running``,
metrics.json is never written, and the log holds the chunks committed before the kill.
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

from quadmj.cli import main
from quadmj.runlog import cut_short, load_run, metrics_from_run, storage

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def killed_flight(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("killed") / "run"
    quadmj = str(Path(sys.executable).with_name("quadmj"))
    argv = [quadmj, "fly", "hover", "--quiet", "--no-rrd", "--set", "run.duration=120", "--out", str(out)]
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        t_end = time.monotonic() + 300
        while len(storage.chunk_files(out)) < 3 and proc.poll() is None and time.monotonic() < t_end:
            time.sleep(0.01)
        assert proc.poll() is None, f"the flight ended before the kill: {proc.communicate()}"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    return out


def test_the_killed_flight_keeps_its_committed_chunks(killed_flight) -> None:
    meta = json.loads((killed_flight / "meta.json").read_text())
    assert meta["status"] == "running" and not (killed_flight / "metrics.json").exists()
    n = storage.committed_rows(killed_flight)
    run = load_run(killed_flight)
    assert run.n == n >= 3 * 1000 and run.status == "running"
    assert np.all(np.diff(run.t) > 0) and np.isfinite(run.state).all()  # whole chunks only, in order
    assert n < meta["n_steps"]  # cut short
    assert cut_short(run).startswith(f"the run was cut short at t = {run.t[-1]:.3f} s, {n} steps")
    m = metrics_from_run(killed_flight)
    assert m["steps"] == n and m["status"] == "running" and 0 < m["pos_rmse_m"] < 0.05


def test_report_of_the_killed_flight(killed_flight, capsys) -> None:
    assert main(["report", str(killed_flight), "--out", str(killed_flight.parent / "report")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the process ended without finishing: killed or crashed" in err[0], err
    assert (killed_flight.parent / "report" / "report.md").is_file()
