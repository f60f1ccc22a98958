"""SIGTERM and SIGHUP end a run the way Ctrl-C does, at any instant, and its write-up is never torn.

The campaign (:func:`signal_campaign`) starts ``quadmj fly`` and sends a signal at random instants of its life —
the set-up, the flight, the write-up and the recording, with a cluster of instants in its last 100 ms — then
reads every run back (:func:`check_run`): a true status in ``meta.json`` and ``metrics.json`` (the same one),
metrics for the rows flown, a recording when there is a log, no temporary file left, one line on stderr and exit
``128 + signum``. Measured at the commit that added it: 50 SIGTERM instants, every run true (see
docs/guide/bad-input.md).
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

from quadmj import signals
from quadmj.errors import Terminated
from quadmj.runlog import load_run, storage

FLY = [sys.executable, "-m", "quadmj", "fly", "hover", "--duration", "1", "--quiet"]
ENV = {**os.environ, "MUJOCO_GL": "egl"}
WORDS = {signal.SIGTERM: "terminated by SIGTERM", signal.SIGHUP: "terminated by SIGHUP", signal.SIGINT: "interrupted"}
STATUS = {signal.SIGTERM: "terminated", signal.SIGHUP: "terminated", signal.SIGINT: "interrupted"}


def check_run(out: Path, sig: int, code: int, err: str) -> str:
    """What the signalled process left, checked; returns how far it got (``none``, ``set-up``, ``flight``, ``done``).

    Raises AssertionError naming what is not true.
    """
    lines = [x for x in err.strip().splitlines() if x]
    assert "Traceback" not in err, err
    if code == 0:  # the signal came after the process had ended its work (or not at all)
        pass
    else:
        assert code in (128 + sig, -sig), (code, err)
        if code == 128 + sig:
            assert lines and lines[-1] == f"quadmj: {WORDS[sig]}", err
            assert len(lines) == 1, err
    if not out.exists():
        return "none"
    strays = [p for p in out.rglob("*") if p.name.endswith((".tmp", ".part"))]
    assert not strays, strays
    meta = json.loads((out / "meta.json").read_text())
    if code == -sig:  # killed before the handler was installed (interpreter start): nothing can be claimed
        raise AssertionError(f"a run directory exists though the process died before quadmj's handler: {meta}")
    assert meta["status"] != "running", meta.get("status")
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == meta["status"], (metrics["status"], meta["status"])
    assert meta["status"] in ("ok", STATUS[sig]), meta["status"]
    if not storage.exists(out):
        return "set-up"
    run = load_run(out, allow_empty=True)
    assert run.status == meta["status"]
    assert metrics["steps"] == run.n_logged, (metrics.get("steps"), run.n_logged)  # metrics of what was flown
    assert (out / "flight.rrd").is_file()
    return "done" if meta["status"] == "ok" else "flight"


@pytest.fixture(scope="module")
def calibration(tmp_path_factory) -> tuple[float, float]:
    """An unsignalled flight: when its run directory is claimed (the set-up starts) and when the process ends [s].

    One for the module's campaigns (they fly the same command on the same machine): the window their instants
    are drawn from, ``(start, life)``.
    """
    cal_out = tmp_path_factory.mktemp("signals") / "calibration"
    t0 = time.monotonic()
    cal = subprocess.Popen([*FLY, "--out", str(cal_out)], env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           text=True)  # fmt: skip
    claimed = None
    while cal.poll() is None:
        if claimed is None and (cal_out / "meta.json").exists():
            claimed = time.monotonic() - t0
        time.sleep(0.01)
    assert cal.returncode == 0, cal.stderr.read()
    life = time.monotonic() - t0
    return max(1.0, (claimed or life / 2) - 0.5), life  # from just before the claim: the flight's own life


def signal_campaign(root: Path, window: tuple[float, float], sig: int, n: int, seed: int = 0,
                    parallel: int = 2) -> dict[str, int]:  # fmt: skip
    """``n`` flights signalled at random instants of ``window`` (:func:`calibration`; a fifth in its last 100 ms).

    Returns the outcome counts (:func:`check_run`).
    """
    rng = np.random.default_rng(seed)
    start, life = window
    late = max(1, n // 5)
    at = np.concatenate([rng.uniform(start, life, n - late), life - rng.uniform(0.0, 0.1, late)])
    counts: dict[str, int] = {}
    for i0 in range(0, n, parallel):
        procs = []
        for i in range(i0, min(n, i0 + parallel)):
            out = root / f"r{i:02d}"
            p = subprocess.Popen([*FLY, "--out", str(out)], env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                 text=True)  # fmt: skip
            procs.append((p, out, at[i], time.monotonic()))
        for p, _, when, born in sorted(procs, key=lambda x: x[2]):
            time.sleep(max(0.0, born + when - time.monotonic()))
            if p.poll() is None:
                p.send_signal(sig)
        for p, out, _, _ in procs:
            _, err = p.communicate(timeout=300)
            got = check_run(out, sig, p.returncode, err)
            counts[got] = counts.get(got, 0) + 1
    return counts


@pytest.mark.slow
def test_sigterm_at_50_random_instants_leaves_true_runs(tmp_path, calibration) -> None:
    """50 SIGTERMs over a flight's life, 10 of them in its last 100 ms: every run reads back true."""
    counts = signal_campaign(tmp_path, calibration, signal.SIGTERM, 50)
    print(f"SIGTERM at 50 instants: {counts}")  # none: before the claim; set-up; flight: cut short; done: ok
    assert sum(counts.values()) == 50
    assert counts.get("flight", 0) + counts.get("done", 0) > 0, counts


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGINT])
def test_other_signals_end_runs_alike(tmp_path, calibration, sig) -> None:
    """SIGHUP (a closed terminal: exit 129, terminated) and Ctrl-C (exit 130, interrupted) at 5 instants each."""
    counts = signal_campaign(tmp_path, calibration, sig, 5, seed=int(sig))
    assert sum(counts.values()) == 5


# ------------------------------------------------------------------ the handler itself, in this process


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_terminating_signal_raises_terminated(sig) -> None:
    """SIGTERM and SIGHUP raise Terminated (a KeyboardInterrupt: the Ctrl-C paths finalize) with exit 128 + signum."""
    with signals.handled(), pytest.raises(Terminated) as exc:
        os.kill(os.getpid(), sig)
        time.sleep(5)  # the handler runs at the next bytecode
    assert isinstance(exc.value, KeyboardInterrupt)
    assert exc.value.exit_code == 128 + sig and str(exc.value) == f"terminated by {signal.Signals(sig).name}"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_deferred_block_is_not_entered_by_a_signal(sig) -> None:
    """A signal inside a deferred block (a file's write and rename) is raised when the block ends, not inside it."""
    done = []
    with signals.handled(), pytest.raises(KeyboardInterrupt) as exc:
        with signals.deferred():
            os.kill(os.getpid(), sig)
            time.sleep(0.2)
            done.append("written")
        done.append("after")  # not reached: raised at the block's end
    assert done == ["written"]
    assert isinstance(exc.value, Terminated) == (sig != signal.SIGINT)


@pytest.mark.parametrize("module, name", [("llvmlite.binding.executionengine", "_raw_object_cache_notify"),
                                          ("importlib._bootstrap", "cb"), ("some.module", "__del__")])  # fmt: skip
def test_a_signal_in_a_callback_that_drops_exceptions_is_sent_again_after_it(module: str, name: str) -> None:
    """A signal landing where an exception would be printed and dropped (numba's LLVM object-cache hook, called from
    C through ctypes; the import system's module-lock weakref callback; a finalizer: the flight would fly on) is not
    raised there but sent again, and ends the run once the callback is over."""
    steps = []
    fake_callback = {"__name__": module, "os": os, "time": time, "signal": signal, "steps": steps}
    exec(f"def {name}():\n    os.kill(os.getpid(), signal.SIGTERM)\n    time.sleep(0.005)\n    steps.append('over')",
         fake_callback)  # fmt: skip
    with signals.handled(), pytest.raises(Terminated):
        fake_callback[name]()
        steps.append("returned")
        time.sleep(5)  # the signal again, 10 ms later
    assert steps == ["over", "returned"]


def test_a_signal_deep_inside_a_finalizer_is_sent_again_after_it() -> None:
    """The signal lands in a function a finalizer calls, not in the finalizer's own frame (measured: a SIGTERM in
    numba's event code, under llvmlite's ``ObjectRef.__del__``, was printed as "Exception ignored" with its
    traceback and dropped, in one of 50 campaign instants): the whole stack is judged, so it is sent again."""
    steps = []
    ns = {"__name__": "numba.core.event", "os": os, "time": time, "signal": signal, "steps": steps}
    exec("def kind():\n    os.kill(os.getpid(), signal.SIGTERM)\n    time.sleep(0.005)\n    steps.append('inner')", ns)
    outer = {"__name__": "llvmlite.binding.ffi", "kind": ns["kind"], "steps": steps}
    exec("def __del__():\n    kind()\n    steps.append('over')", outer)
    with signals.handled(), pytest.raises(Terminated):
        outer["__del__"]()
        steps.append("returned")
        time.sleep(5)  # the signal again, 10 ms later
    assert steps == ["inner", "over", "returned"]


def test_a_signal_sent_again_that_lands_while_the_handler_still_runs_is_not_raised_in_the_callback(
    monkeypatch,
) -> None:
    """The re-sent signal can arrive while the handler that re-sends it is still starting its timer's thread (that
    start waits on the new thread: more than the 10 ms on a loaded machine, where this test once failed for it).
    Judged by the frame it landed in (threading's), it was raised there, inside the callback: the run flew on.
    Here it lands there every time: a timer whose start sends it once more before returning."""
    import threading

    timers = []

    class Reentered(threading.Timer):
        def start(self) -> None:
            timers.append(self)
            super().start()
            if len(timers) == 1:
                os.kill(os.getpid(), signal.SIGTERM)  # the handler runs here, inside this start
                time.sleep(0.001)

    monkeypatch.setattr(threading, "Timer", Reentered)
    steps = []
    fake_callback = {"__name__": "importlib._bootstrap", "os": os, "time": time, "signal": signal, "steps": steps}
    exec("def cb():\n    os.kill(os.getpid(), signal.SIGTERM)\n    time.sleep(0.005)\n    steps.append('over')",
         fake_callback)  # fmt: skip
    with signals.handled():
        with pytest.raises(Terminated):
            fake_callback["cb"]()
            steps.append("returned")
            time.sleep(5)
        for t in timers:  # every signal sent again is delivered while the handler is installed (one raises)
            t.join()
        time.sleep(0.05)
    # the first landing's re-send and the second's, judged in the callback too (and more: a re-sent signal that
    # lands while the callback still runs, on a loaded machine, is sent again once more)
    assert len(timers) >= 2
    assert steps == ["over", "returned"]


def test_one_signal_ends_a_run_a_second_does_not_tear_its_write_up() -> None:
    """After the first signal's exception, a second signal is noted, not raised (the write-up runs to its end)."""
    steps = []
    with signals.handled():
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
        except Terminated:
            os.kill(os.getpid(), signal.SIGTERM)  # systemd's repeat, a second kill
            time.sleep(0.2)
            steps.append("metrics.json")
            steps.append("meta.json")
        assert signals.received() == signal.SIGTERM
    assert steps == ["metrics.json", "meta.json"]


def test_an_ignored_signal_stays_ignored() -> None:
    """``nohup``'s SIGHUP: a disposition the process was given as ignored is left so."""
    old = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with signals.handled():
            assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) not in (signal.SIG_DFL, signal.SIG_IGN)
    finally:
        signal.signal(signal.SIGHUP, old)


def test_a_signal_in_the_atomic_write_leaves_no_temporary_file(tmp_path) -> None:
    """The run directory's atomic write holds a signal until the file is renamed into place."""
    from quadmj.runlog import atomic_write

    calls = []
    real = os.replace

    def replace_with_a_signal(a, b):  # the signal arrives between the write and the rename
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.1)
        calls.append("renamed")
        return real(a, b)

    with signals.handled(), pytest.raises(Terminated):
        os.replace = replace_with_a_signal
        try:
            atomic_write(tmp_path / "meta.json", b'{"status": "ok"}')
        finally:
            os.replace = real
    assert calls == ["renamed"]
    assert (tmp_path / "meta.json").read_text() == '{"status": "ok"}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["meta.json"]


@pytest.fixture(scope="module")
def hover_setup():
    """A prepared half-second hover (what fly_config hands fly_to_dir once its checks pass)."""
    from quadmj.config import load_scenario
    from quadmj.flight.setup import prepare
    from quadmj.plant import Plant

    cfg = load_scenario("hover", overrides=["run.duration=0.5"])
    return prepare(Plant.from_path(cfg.run.model), cfg)


@pytest.mark.parametrize("instant", ["before-the-claim", "in-the-claim", "after-the-claim"])
def test_a_signal_at_the_claim_of_the_run_directory_leaves_a_true_status(tmp_path, monkeypatch, hover_setup,
                                                                         instant) -> None:  # fmt: skip
    """A SIGTERM as the run directory is made and claimed (its ``meta.json`` written ``running``) is written up.

    The claim's write holds a signal until ``meta.json`` is in place, then raises it: under load (a slow
    ``fsync``) that is a wide window, and it was outside the flight's finalizing ``try`` (a run left
    ``running``, exit 143). The signal is sent before the claim (the directory made, empty), during its write
    (the exclusive link that creates ``meta.json``) and just after it (before the flight's set-up).
    """
    from quadmj.flight.rundir import fly_to_dir
    from quadmj.runlog import directory

    real_claim, real_link = directory.claim, os.link

    def sigterm() -> None:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)  # the handler runs at the next bytecode

    def claim(path, option="--out"):
        if instant == "before-the-claim":
            sigterm()
        got = real_claim(path, option)
        if instant == "after-the-claim":
            sigterm()
        return got

    def link(a, b):  # only the claim links (meta.json created exclusively)
        real_link(a, b)
        if instant == "in-the-claim":
            sigterm()

    monkeypatch.setattr(directory, "claim", claim)
    monkeypatch.setattr(directory.os, "link", link)
    run = tmp_path / "r"
    with signals.handled(), pytest.raises(Terminated):
        fly_to_dir(hover_setup, str(run))
    meta = json.loads((run / "meta.json").read_text())
    metrics = json.loads((run / "metrics.json").read_text())
    assert meta["status"] == metrics["status"] == "terminated", (meta, metrics)
    assert meta["error"] == metrics["error"] == "terminated by SIGTERM"
    assert sorted(p.name for p in run.iterdir()) == ["meta.json", "metrics.json"]  # no log: none was flown


def test_a_signal_while_a_log_chunk_is_written_leaves_it_in_the_log_once(tmp_path, monkeypatch, hover_setup) -> None:
    """A SIGTERM during a chunk's write: raised once the chunk is committed and counted in the metrics, and the
    unfinished segment's rows are not written again (the campaign found a run whose log held its 250 rows twice
    beside metrics of 250 steps: the signal was raised between the log's append and the metrics' count)."""
    import pyarrow.parquet as pq

    from quadmj.flight.rundir import fly_to_dir
    from quadmj.runlog import storage

    real = pq.write_table
    sent = []

    def write_with_a_signal(*a, **k):
        real(*a, **k)
        if not sent:  # the first chunk only
            sent.append(True)
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)

    monkeypatch.setattr(storage.pq, "write_table", write_with_a_signal)
    run = tmp_path / "r"
    with signals.handled(), pytest.raises(Terminated):
        fly_to_dir(hover_setup, str(run))
    assert sent
    meta = json.loads((run / "meta.json").read_text())
    metrics = json.loads((run / "metrics.json").read_text())
    assert meta["status"] == metrics["status"] == "terminated"
    got = load_run(run, allow_empty=True)
    t = got.log["t"]
    assert np.all(np.diff(t) > 0), f"{len(t)} rows, t from {t[0]} to {t[-1]}"  # each step once
    assert metrics["steps"] == got.n_logged == len(t) > 0, (metrics["steps"], got.n_logged)
    assert metrics["sim_time_s"] == pytest.approx(t[-1] + hover_setup.cfg.run.control_dt)


def test_a_signal_at_the_claim_of_a_sweep_directory_leaves_a_true_status(tmp_path, monkeypatch) -> None:
    """A SIGTERM during the sweep directory's claim: status terminated, raised once written (no flight flown)."""
    import quadmj
    from quadmj.runlog import directory

    real_link = os.link

    def link(a, b):  # only the claim links (meta.json created exclusively)
        real_link(a, b)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)

    monkeypatch.setattr(directory.os, "link", link)
    out = tmp_path / "sweep"
    with pytest.raises(Terminated):
        quadmj.sweep("hover", range(1), duration=0.5, out=out, scheduler="inline")
    meta = json.loads((out / "meta.json").read_text())
    assert meta["status"] == "terminated" and meta["error"] == "terminated by SIGTERM", meta
    assert meta["kind"] == "sweep" and meta["seeds"] == [0]  # the sweep's own meta.json, written before the raise


@pytest.mark.slow
@pytest.mark.parametrize("scheduler", [["--scheduler", "inline"], ["--workers", "1"]], ids=["inline", "local-cluster"])
def test_a_sweep_ended_by_sigterm_keeps_its_rows_and_writes_its_results(tmp_path, scheduler) -> None:
    """SIGTERM once flights have come back: every finished row kept, the summary and results written, status
    terminated, one line, exit 143, no leaked semaphore (the cluster closed, its workers ended)."""
    import pyarrow.parquet as pq

    out = tmp_path / "sweep"
    # Enough flights that the sweep is still running when its first rows are on disk (41 one-second hovers end in
    # about 2 s inline on this host: before the signal could come).
    p = subprocess.Popen([sys.executable, "-m", "quadmj", "sweep", "hover", "--seeds", "0..400", "--duration", "1",
                          "--quiet", "--out", str(out), *scheduler], env=ENV, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.monotonic() + 400
    while time.monotonic() < deadline and p.poll() is None:  # until the first rows are on disk
        if any((out / "rows").glob("*.parquet")) if (out / "rows").is_dir() else False:
            break
        time.sleep(0.2)
    assert p.poll() is None, p.communicate()
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 143, err
    assert err.strip().splitlines()[-1] == "quadmj: terminated by SIGTERM", err
    assert "Traceback" not in err and "leaked" not in err, err
    meta = json.loads((out / "meta.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    assert meta["status"] == "terminated" and summary["interrupted"] is True
    rows = pq.read_table(out / "results.parquet").num_rows
    assert rows == summary["done"] and 0 < rows < 401
    assert not (out / "rows").exists()  # every batch is in results.parquet
