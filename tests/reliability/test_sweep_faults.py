"""The sweep's own faults: a worker process killed mid-sweep, and the sweep itself interrupted or killed.

A dead worker's flights are flown again by Dask (bit-identical: the seeds fix every random stream) or, once Dask
gives up on a flight, come back as a ``lost`` row: the table is complete either way. Rows reach the sweep
directory while the flights run (``rows/``), so a Ctrl-C keeps every finished flight (status ``interrupted``,
every output written from them) and a SIGKILL keeps them in ``rows/``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from quadmj.campaign import (
    LOST,
    ROWS_DIR,
    FlightSummary,
    RowLog,
    build_tasks,
    fly_config,
    read_rows,
    run_sweep,
    write_sweep,
)
from quadmj.campaign.tasks import SweepResult
from quadmj.errors import RunLogError

ROOT = Path(__file__).resolve().parents[2]


def _summary(i: int, status: str = "ok") -> FlightSummary:
    return FlightSummary(i, 100 + i, "none", status, None, metrics={"pos_rmse_m": 0.001 * i}, wall_s=0.5)


# ---------------------------------------------------------------------------------------------- incremental rows
def test_rows_are_written_in_batches_and_read_back_as_one_table(tmp_path) -> None:
    """Each flush is one whole Parquet file; a stray .tmp (a batch cut short by a kill) is not read."""
    with RowLog(tmp_path, every_s=3600) as log:  # no timed flush in this test: only the explicit ones
        for i in (2, 0):
            log.add(_summary(i))
        assert log.flush() == 2 and log.flush() == 0  # nothing queued: no empty file
        log.add(_summary(1, "diverged"))
    parts = sorted(p.name for p in (tmp_path / ROWS_DIR).iterdir())
    assert parts == ["part-000001.parquet", "part-000002.parquet"]  # the last row written by close()
    (tmp_path / ROWS_DIR / "part-000003.parquet.tmp").write_bytes(b"PAR1 half a file")
    rows = read_rows(tmp_path)
    assert [(r["index"], r["status"]) for r in rows] == [(0, "ok"), (1, "diverged"), (2, "ok")]
    assert rows[2]["pos_rmse_m"] == 0.002 and rows[0]["worker_deaths"] == 0


def test_a_row_waits_at_most_every_s(tmp_path) -> None:
    """The writer thread writes queued rows on its own (a sweep killed between two flights keeps them)."""
    log = RowLog(tmp_path, every_s=0.1)
    try:
        log.add(_summary(0))
        t_end = time.monotonic() + 5
        while not list((tmp_path / ROWS_DIR).glob("*.parquet")) and time.monotonic() < t_end:
            time.sleep(0.02)
        assert [r["index"] for r in read_rows(tmp_path)] == [0]
    finally:
        log.close()


def test_a_finished_sweep_has_results_parquet_and_no_rows_dir(tmp_path) -> None:
    """write_sweep's table is the complete one: it replaces the batches (the directory as before rows/ existed)."""
    tasks = build_tasks("hover", [0, 1], overrides=["run.duration=1"])
    with RowLog(tmp_path, every_s=3600) as log:
        log.add(_summary(0))
    result = SweepResult(tasks, [_summary(0), _summary(1)], 1.0, {"scheduler": "inline", "workers": 1})
    write_sweep(tmp_path / "s", result)
    assert not (tmp_path / "s" / ROWS_DIR).exists()
    assert [r["index"] for r in read_rows(tmp_path / "s")] == [0, 1]
    assert pq.read_table(tmp_path / "s" / "results.parquet").num_rows == 2
    assert not list((tmp_path / "s").glob("*.tmp"))


def test_a_directory_with_no_rows_is_refused(tmp_path) -> None:
    with pytest.raises(RunLogError, match=r"no results\.parquet and no rows/"):
        read_rows(tmp_path)


# ---------------------------------------------------------------------------------------------- a worker killed
def _kill_a_busy_worker(client, killed: dict):
    """A progress callback that SIGKILLs, after the second row, a worker that has flights assigned."""

    def progress(done: int, total: int, counts: dict) -> None:
        if done == 2 and not killed:
            busy = [a for a, keys in client.processing().items() if keys]
            assert busy, "no worker had a flight assigned: the sweep is too short to kill a worker in"
            pid = client.run(os.getpid)[busy[0]]
            killed.update(addr=busy[0], pid=pid)
            os.kill(pid, signal.SIGKILL)

    return progress


@pytest.mark.slow
def test_a_killed_workers_flights_are_flown_again(dask_client) -> None:
    """SIGKILL of a worker mid-sweep: every row present and ``ok``, the dead worker's flights re-run elsewhere,
    bit-identical to the same flight flown in this process; the result names the death."""
    tasks = build_tasks("hover", range(8), overrides=["run.duration=4"])
    killed: dict = {}
    try:
        res = run_sweep(tasks, client=dask_client, progress=_kill_a_busy_worker(dask_client, killed))
    finally:
        dask_client.wait_for_workers(2, timeout=120)  # the nanny's new process, for the other tests
    assert [s.index for s in res.summaries] == list(range(8))
    assert {s.status for s in res.summaries} == {"ok"}
    assert len(res.cluster["lost_workers"]) == 1 and res.cluster["lost_workers"][0]["worker"] == killed["addr"]
    rerun = [s for s in res.summaries if s.worker_deaths]
    assert rerun and [s.index for s in rerun] == res.cluster["lost_workers"][0]["flights"]
    assert all(not s.worker.endswith(f":{killed['pid']}") for s in rerun)  # flown by another process
    _, local = fly_config(tasks[rerun[0].index].cfg)
    assert rerun[0].metrics["pos_rmse_m"] == local.metrics["pos_rmse_m"]


@pytest.mark.slow
def test_a_flight_whose_workers_keep_dying_is_a_lost_row(dask_client) -> None:
    """With Dask's allowed failures at 0 the first death gives the flights up: ``lost`` rows naming KilledWorker,
    the other flights ``ok``, the table still complete."""
    tasks = build_tasks("hover", range(8), overrides=["run.duration=4"])

    def allowed(n: int):
        def set_it(dask_scheduler) -> int:
            old, dask_scheduler.allowed_failures = dask_scheduler.allowed_failures, n
            return old

        return set_it

    old = dask_client.run_on_scheduler(allowed(0))
    killed: dict = {}
    try:
        res = run_sweep(tasks, client=dask_client, progress=_kill_a_busy_worker(dask_client, killed))
    finally:
        dask_client.run_on_scheduler(allowed(old))
        dask_client.wait_for_workers(2, timeout=120)
    assert [s.index for s in res.summaries] == list(range(8))
    lost = [s for s in res.summaries if s.status == LOST]
    assert lost and all("KilledWorker" in s.error and s.worker_deaths == 1 for s in lost)
    assert {s.status for s in res.summaries if s not in lost} == {"ok"}
    assert [s.index for s in lost] == res.cluster["lost_workers"][0]["flights"]


# ---------------------------------------------------------------------------------------------- the sweep interrupted
def _rows_on_disk(out: Path) -> int:
    try:
        return len(read_rows(out))
    except RunLogError:
        return 0


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["sigint", "sigkill"])
def test_a_sweep_stopped_mid_way_keeps_its_finished_rows(tmp_path, sig) -> None:
    """``quadmj sweep`` on a local cluster, stopped once 2 rows are on disk (the signal to the process group, as a
    terminal's Ctrl-C is). SIGINT: exit 130, the one line ``quadmj: interrupted`` (the workers ignore it: no
    traceback of theirs), status ``interrupted``, every output written from the flights done. SIGKILL: status
    ``running`` and ``rows/``, holding at least the rows seen before the kill."""
    out = tmp_path / "s"
    quadmj = str(Path(sys.executable).with_name("quadmj"))
    argv = [quadmj, "sweep", "hover", "--seeds", "0..39", "--duration", "20", "--workers", "2", "--quiet",
            "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # fmt: skip
    try:
        t_end = time.monotonic() + 300
        while (seen := _rows_on_disk(out)) < 2 and proc.poll() is None and time.monotonic() < t_end:
            time.sleep(0.05)
        assert proc.poll() is None, f"the sweep ended before the signal: {proc.communicate()}"
        os.killpg(proc.pid, sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    meta = json.loads((out / "meta.json").read_text())
    rows = read_rows(out)
    assert seen <= len(rows) < 40
    assert [r["status"] for r in rows] == ["ok"] * len(rows)
    if sig == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL and meta["status"] == "running"
        assert not (out / "results.parquet").exists() and (out / ROWS_DIR).is_dir()
        return
    assert proc.returncode == 130 and err.strip().splitlines() == ["quadmj: interrupted"], err
    assert meta["status"] == "interrupted" and not (out / ROWS_DIR).exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and summary["done"] == len(rows) and summary["flights"] == 40
    camp = json.loads((out / "campaign.json").read_text())["rows"]
    assert camp[0]["runs"] == len(rows)  # the campaign table is of the flights done
