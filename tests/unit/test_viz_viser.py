"""quadmj.viz.viser_app: the live observer is cheap unpaced, paces to real time x speed, pauses, binds loopback,
keeps the trail in frozen chunks; replay loops, restarts and switches runs."""

from __future__ import annotations

import shutil
import threading
import time

import numpy as np
import pytest

from quadmj.errors import ConfigError, RunLogError
from quadmj.runlog import load_run
from quadmj.telemetry import frames_from_log
from quadmj.viz.viser_app import TRAIL_CHUNK, ViserObserver, _replay_info, replay, sample_path

from .conftest_viz import listening_addresses, truncate_log, wait_for, write_synthetic_run


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return load_run(write_synthetic_run(tmp_path_factory.mktemp("viser") / "run", n=5000, plan=True))


@pytest.fixture
def obs():
    o = ViserObserver(port=0, realtime=False)
    yield o
    o.close()


def test_binds_loopback_only_and_stops(obs):
    port = obs.port
    assert obs.url == f"http://127.0.0.1:{port}"
    assert listening_addresses(port) == {"127.0.0.1"}
    obs.close()
    assert wait_for(lambda: listening_addresses(port) == set(), 30)  # the server's socket closes


def test_unpaced_update_is_cheap_and_redraws_at_the_capped_rate(obs, run):
    from quadmj.viz.bench import NullPage

    obs.start(_replay_info(run))
    frames = list(frames_from_log(run.log))
    with NullPage(obs.port):
        t_end = time.monotonic() + 5
        while not obs.server.get_clients() and time.monotonic() < t_end:
            time.sleep(0.02)
        n0 = obs.n_draws  # the page's first full draw
        t0 = time.perf_counter()
        for f in frames:
            obs.update(f)
            time.sleep(2e-5)  # a step of a fast flight: ~0.1 s of wall time in all at least
        wall = time.perf_counter() - t0
        assert obs.n_updates == run.n
        # Redraws are capped at draw_hz (15 Hz unpaced) of wall time, whatever the step rate (+2: the draw in
        # flight when timing starts and the one at its end). That cap is what keeps update O(1) per step.
        assert 1 <= obs.n_draws - n0 <= wall * 15.0 + 2
        obs.finish("ok")
        assert obs._frame_drawn is frames[-1]  # finish always shows the last state


def test_draws_only_while_a_page_is_connected(obs, run):
    from quadmj.viz.bench import NullPage

    obs.start(_replay_info(run))
    frames = list(frames_from_log(run.log))
    for f in frames[:2000]:
        obs.update(f)
    assert obs.n_draws == 0  # nobody watching: nothing sent
    with NullPage(obs.port) as page:
        t_end = time.monotonic() + 5
        while obs.n_draws == 0 and time.monotonic() < t_end:  # a new page gets the latest frame at once
            time.sleep(0.02)
        assert obs.n_draws == 1 and obs._frame_drawn is frames[1999]
        time.sleep(0.3)
        m0 = page.messages
        for f in frames[2000:]:
            obs.update(f)
            time.sleep(1e-4)  # ~0.5 s of wall time: several redraw periods
        assert obs.n_draws > 3
        time.sleep(0.3)
        assert page.messages > m0  # the redraws reached the page


def test_trail_is_sent_in_frozen_chunks(obs, run):
    obs.start(_replay_info(run))
    for f in frames_from_log(run.log):
        obs.update(f)
    obs.finish("ok")
    tr = obs._trail
    # 10 s of flight sampled every 10 ms of flight time, only where the drone moved.
    n = len(tr.points)
    assert 500 <= n <= 1001
    # Chunks share their end points; each frozen one holds exactly TRAIL_CHUNK points and is never re-sent.
    assert tr.chunk_id == (n - 1) // (TRAIL_CHUNK - 1)
    for i in range(tr.chunk_id):
        h = obs.server.scene.get_handle_by_name(f"/trail/c{i}")
        assert h.points.shape == (TRAIL_CHUNK - 1, 2, 3)
        assert np.allclose(h.points[0, 0], tr.points[i * (TRAIL_CHUNK - 1)])
    live = obs.server.scene.get_handle_by_name(f"/trail/c{tr.chunk_id}")
    if n - 1 > tr.chunk_id * (TRAIL_CHUNK - 1):
        assert np.allclose(live.points[-1, 1], tr.points[-1])


def test_realtime_pacing_follows_speed(run):
    with ViserObserver(port=0, realtime=True, speed=4.0) as o:
        o.start(_replay_info(run))
        frames = list(frames_from_log(run.log))[:1001]  # 2 s of flight
        t0 = time.perf_counter()
        for f in frames:
            o.update(f)
        wall = time.perf_counter() - t0
    # 2 s of simulated time at 4x real time: 0.5 s of wall time (never less; a loaded machine may add some).
    assert 0.47 <= wall <= 1.0


def test_pause_blocks_update_until_resumed(obs, run):
    obs.start(_replay_info(run))
    frames = list(frames_from_log(run.log))
    obs.update(frames[0])
    obs.set_paused(True)
    done = threading.Event()
    th = threading.Thread(target=lambda: (obs.update(frames[1]), done.set()), daemon=True)
    th.start()
    assert not done.wait(0.4), "a paused viewer must hold the flight"
    obs.set_paused(False)
    assert done.wait(2.0)
    assert obs.n_updates == 2


def test_close_releases_a_paused_update(obs, run):
    obs.start(_replay_info(run))
    frames = list(frames_from_log(run.log))
    obs.set_paused(True)
    done = threading.Event()
    threading.Thread(target=lambda: (obs.update(frames[0]), done.set()), daemon=True).start()
    time.sleep(0.1)
    obs.close()
    assert done.wait(2.0)


def test_live_scenario_picker_only_records_the_choice(obs, run):
    obs.start(dict(_replay_info(run), scenario="helix-a"))
    assert obs._dd_scenario.options[0] == "helix-a"
    obs._on_pick("helix-b")
    assert obs.requested_scenario == "helix-b"
    assert "quadmj fly helix-b" in obs._note.content
    assert obs.take_request() is None  # nothing changes in the running flight


def test_readout_shows_errors_and_status(obs, run):
    obs.start(_replay_info(run))
    frames = list(frames_from_log(run.log))
    for f in frames[:10]:
        obs.update(f)
    obs.finish("ok")
    text = obs._readout.content
    f = frames[9]
    assert f"t = {f.t:.2f} s" in text and "ok" in text
    assert f"position error | {f.pos_err * 1e3:.1f} mm" in text
    assert f"estimate error | {f.est_err * 1e3:.2f} mm" in text


def test_sample_path_keeps_the_ends():
    p = np.column_stack([np.arange(10_000.0), np.zeros(10_000), np.zeros(10_000)])
    s = sample_path(p, 100)
    assert len(s) <= 101 and s[0, 0] == 0 and s[-1, 0] == 9999


def test_replay_once_plays_every_frame_and_closes(run):
    obs = replay(run.path, port=0, once=True, realtime=False, timeout=30)
    assert obs.n_updates == run.n
    assert obs._status == "ok"
    assert listening_addresses(obs.port) == set()


def test_replay_restart_and_switch(tmp_path):
    a = write_synthetic_run(tmp_path / "runs" / "a", n=3000)  # 6 s of flight, played in real time
    b = write_synthetic_run(tmp_path / "runs" / "b", n=400, seed=1)
    seen: list[ViserObserver] = []
    played: list[float] = []  # the flight time of every frame the player hands the viewer, in order

    def ready(o: ViserObserver) -> None:
        update = o.update
        o.update = lambda f: (played.append(f.t), update(f))[1]
        seen.append(o)

    # Ended by closing the observer below; the timeout only bounds a test that failed half-way.
    th = threading.Thread(
        target=lambda: replay(a, port=0, realtime=True, once=False, loop=False, timeout=300, on_ready=ready),
        daemon=True,
    )
    th.start()
    assert wait_for(lambda: seen, 60)
    obs = seen[0]
    try:
        assert wait_for(lambda: obs._frame is not None and obs._frame.t > 1.0)  # a plays, well past its start
        # Both runs of the runs/ folder are offered; a is playing.
        assert sorted(obs._run_options) == ["a", "b"] and obs._current_option == "a"
        n_before, k = obs.n_updates, len(played)
        obs._post("restart")
        # Back near the start of run a, still playing (frames keep coming after the restart's first).
        assert wait_for(lambda: any(t < 0.5 for t in played[k:]))
        assert wait_for(lambda: obs.n_updates > n_before + 1)
        assert obs._current_option == "a"
        obs._on_pick(b.name)
        assert wait_for(lambda: obs._status == "ok")  # b (0.8 s) plays to its end, then holds
        assert obs._current_option == b.name
        assert obs._frame.t == pytest.approx(load_run(b).t[-1])
    finally:
        obs.close()
    th.join(30)
    assert not th.is_alive()


def test_replay_of_a_missing_run_is_a_run_log_error(tmp_path):
    with pytest.raises(RunLogError, match="not a run directory"):
        replay(tmp_path / "nope", port=0, once=True)


def test_bad_options_are_refused():
    with pytest.raises(ConfigError, match="speed"):
        ViserObserver(port=0, speed=0.0)
    with pytest.raises(ConfigError, match="speed"):
        ViserObserver(port=0, speed=0.05)  # below the slider (was a traceback from viser)
    with pytest.raises(ConfigError, match="--host must name an address"):
        ViserObserver(port=0, host="")


def test_view_cli_timeout_prints_the_url_and_exits_0(run, capsys):
    from quadmj.cli import main

    t0 = time.perf_counter()
    assert main(["view", str(run.path), "--port", "0", "--timeout", "0.5"]) == 0
    assert time.perf_counter() - t0 < 5.0
    out = capsys.readouterr().out
    assert "viewer: http://127.0.0.1:" in out
    assert main(["view", str(run.path), "--timeout", "0"]) == 2
    assert "--timeout must be a finite number of seconds > 0" in capsys.readouterr().err


@pytest.fixture
def runs_folder(tmp_path):
    """A runs/ folder of three good runs of different lengths, one truncated log and one garbage meta.json."""
    root = tmp_path / "runs"
    good = {name: write_synthetic_run(root / name, n=n, seed=i) for i, (name, n) in
            enumerate([("a_first", 300), ("b_asked", 500), ("c_last", 700)])}  # fmt: skip
    bad_log = write_synthetic_run(root / "b_truncated", n=200)
    truncate_log(bad_log, 1 / 3)
    bad_meta = write_synthetic_run(root / "z_garbage_meta", n=200)  # sorts last
    (bad_meta / "meta.json").write_bytes(b"\x00\xff not json")
    return good, bad_log, bad_meta


def test_replay_shows_the_run_asked_for_among_siblings_and_lists_corrupt_ones(runs_folder, monkeypatch):
    import quadmj.viz.viser_app as va

    good, bad_log, bad_meta = runs_folder
    played = []
    orig = va._replay_info
    monkeypatch.setattr(va, "_replay_info", lambda r: (played.append(r.path.name), orig(r))[1])
    asked = good["b_asked"]
    obs = replay(asked, port=0, once=True, realtime=False, timeout=30)
    # Only the run asked for played, every step of it, though other runs sort before it.
    assert played == ["b_asked"]
    assert obs.n_updates == 500 and obs._frame.t == pytest.approx(load_run(asked).t[-1])
    assert obs._current_option == "b_asked" and obs._dd_scenario.value == "b_asked"
    # The corrupt siblings are offered as unreadable, not fatal.
    assert sorted(obs._dd_scenario.options) == sorted(
        ["z_garbage_meta (unreadable)", "a_first", "b_asked", "b_truncated (unreadable)", "c_last"]
    )
    assert "meta.json: not UTF-8 text" in obs._unreadable["z_garbage_meta"]
    assert "truncated or corrupt" in obs._unreadable["b_truncated"]


def test_the_picker_switches_only_on_a_pages_choice(obs, runs_folder):
    from viser import GuiEvent

    good, bad_log, _ = runs_folder
    obs.set_mode("replay")
    obs.set_run_options(list(good.values()) + [bad_log], good["b_asked"], {"b_truncated": "log: corrupt"})
    assert obs._dd_scenario.value == "b_asked" and obs.take_request() is None
    # The server setting the value (or new options resetting it) is not a choice.
    obs._dd_scenario.value = "c_last"
    obs._dd_scenario.options = ["a_first", "c_last"]
    assert obs.take_request() is None
    obs.set_run_options(list(good.values()), good["b_asked"])
    # A page's choice is: viser calls the callback with the client that made it.
    obs._dd_scenario.value = "c_last"
    for cb in obs._dd_scenario._impl.update_cb:
        cb(GuiEvent(client_id=7, client=object(), target=obs._dd_scenario))
    assert obs.take_request() == ("switch", good["c_last"])


def test_picking_an_unreadable_run_keeps_the_current_one_playing(runs_folder, tmp_path):
    from quadmj.runlog import storage

    good, bad_log, bad_meta = runs_folder
    # A run that only fails when loaded (the probe reads no array), made before the replay starts so that the
    # 1.4 s run picked from is still playing when it is picked; kept out of the folder, offered by hand below.
    arr = tmp_path / "elsewhere" / "d_bad_array"
    write_synthetic_run(arr, n=200)
    d = storage.read_arrays(arr)
    d["state"] = d["state"][:, :3]
    shutil.rmtree(arr / storage.LOG_DIR)
    storage.write_arrays(arr, d)  # past the writer's schema check, as a damaged file would be
    seen: list[ViserObserver] = []
    th = threading.Thread(  # ended by closing the observer; the timeout only bounds a test that failed half-way
        target=lambda: replay(good["c_last"], port=0, realtime=True, loop=False, timeout=300, on_ready=seen.append),
        daemon=True,
    )
    th.start()
    assert wait_for(lambda: seen and seen[0].n_updates > 10, 60)
    obs = seen[0]
    try:
        obs._on_pick("b_truncated (unreadable)")  # listed unreadable by the probe: not even tried
        assert obs.take_request() is None and "b_truncated** cannot be replayed" in obs._note.content
        assert obs._dd_scenario.value == "c_last"
        # The run that fails when loaded is marked when it fails.
        obs._run_options["d_bad_array"] = arr
        k, t_pick = obs.n_updates, obs._frame.t
        obs._on_pick("d_bad_array")
        assert wait_for(lambda: "d_bad_array" in obs._unreadable)
        # The reader names the run and what is wrong with its state array (its shape against meta.json's layout).
        why = obs._unreadable["d_bad_array"]
        assert "d_bad_array" in why and "state" in why, why
        # Played on from where it was (a restart would go back to t = 0), however fast the refusal came: the
        # player marks the run between two frames, so the next frame is waited for.
        assert wait_for(lambda: obs.n_updates > k)
        assert obs._current_option == "c_last" and obs._frame.t >= t_pick > 0
    finally:
        obs.close()
    th.join(30)
    assert not th.is_alive()


def test_a_scenario_picked_in_the_page_is_flown_there(runs_folder):
    """With the CLI's after_flight: a pick during the live flight flies when it ends; a pick in the replay
    (Fly) ends the replay, keeps the page's server, and flies; then that flight's run replays. A pick that
    cannot fly is one line and the previous run plays on."""
    from types import SimpleNamespace

    from quadmj.errors import ConfigError
    from quadmj.viz.live import after_flight
    from quadmj.viz.options import ViewerKind

    good, _, _ = runs_folder
    obs = ViserObserver(port=0, realtime=False, scenarios=["hover", "helix-a"])
    obs.flies_picks = True
    obs.start(dict(_replay_info(load_run(good["a_first"])), scenario="hover"))
    obs._on_pick("helix-a")  # during the live flight
    assert "Next: **helix-a**" in obs._note.content and obs.take_request() is None
    flown: list[str] = []

    def next_flight(name, ob):
        assert ob is obs and ob.mode == "live"
        flown.append(name)
        if name == "broken":
            raise ConfigError("cannot fly that")
        return good["c_last"] if name == "helix-a" else good["b_asked"]

    vopts = SimpleNamespace(linger=True, viewer=ViewerKind.VISER)
    th = threading.Thread(target=after_flight, args=(vopts, obs, good["a_first"], next_flight), daemon=True)
    th.start()
    try:
        # The viewer switches its mode, then fills the Fly picker: both are waited for.
        assert wait_for(lambda: flown and obs.mode == "replay" and "hover" in obs._dd_fly.options)
        assert flown == ["helix-a"] and obs.mode == "replay" and obs._dd_fly.visible
        assert "hover" in obs._dd_fly.options
        obs._queue_flight("broken")  # the Fly picker in the replay: at once
        assert wait_for(lambda: len(flown) >= 2)
        assert flown == ["helix-a", "broken"]
        assert wait_for(lambda: obs.mode == "replay")
        assert obs.mode == "replay" and not obs._closed  # the last good run replays on
        obs._queue_flight("hover")
        assert wait_for(lambda: len(flown) >= 3)
        assert flown == ["helix-a", "broken", "hover"]
    finally:
        obs.close()
        th.join(10)
    assert not th.is_alive()
