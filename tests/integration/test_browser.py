"""The live viewer in a real browser: a real LQG flight streamed to a ViserObserver, rendered by headless
Chromium (software WebGL). Checks, from the pixels, that the airframe and the paths are drawn where their
layers are on and gone when they are off, and that the page shows the live readout.

Chromium is driven over the DevTools protocol (its debugging port bound to 127.0.0.1, found through the
profile's ``DevToolsActivePort`` file): one page load, then screenshots taken only once the render has
settled — viser fades the scene in, so a fixed time budget catches it half-transparent.
"""

from __future__ import annotations

import base64
import io
import itertools
import json
import os
import shutil
import signal
import subprocess
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from quadmj.config import load_scenario
from quadmj.flight.setup import prepare
from quadmj.flight.sim import fly
from quadmj.plant import Plant
from quadmj.runlog import RunDir
from quadmj.viz.viser_app import COLOR_REFERENCE, COLOR_TRAIL, ViserObserver

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DOCS_SHOT = Path(__file__).resolve().parents[2] / "docs" / "viewer.png"
W, H = 1280, 720
PANEL_X = 860  # viser's control panel occupies the right of the page; the 3-D view is left of it
TOAST = (330, 170)  # (width, height) [px] of the page's top-left corner that viser's notices cover

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(CHROMIUM is None, reason="needs Chromium (Debian package chromium; make sysdeps installs it)"),
]


class Browser:
    """Headless Chromium with one page, driven over the DevTools protocol."""

    def __init__(self, profile: Path, timeout: float = 30.0) -> None:
        from websockets.sync.client import connect

        cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--no-first-run", "--mute-audio",
               "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
               f"--user-data-dir={profile}", f"--window-size={W},{H}", "about:blank"]  # fmt: skip
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        self._ids = itertools.count(1)
        try:
            port_file = profile / "DevToolsActivePort"
            t_end = time.monotonic() + timeout
            while not (port_file.is_file() and port_file.read_text().strip()):
                if time.monotonic() > t_end or self.proc.poll() is not None:
                    raise RuntimeError("chromium did not open its debugging port")
                time.sleep(0.05)
            port = int(port_file.read_text().split()[0])
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
                page = next(t for t in json.load(r) if t["type"] == "page")
            self.ws = connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=10)
        except BaseException:
            self.close()
            raise
        self.call("Emulation.setDeviceMetricsOverride", width=W, height=H, deviceScaleFactor=1, mobile=False)

    def call(self, method: str, **params) -> dict:
        """Send one command and return its result (events in between are skipped)."""
        i = next(self._ids)
        self.ws.send(json.dumps({"id": i, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(timeout=60))
            if msg.get("id") == i:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg["result"]

    def text(self) -> str:
        """The page's visible text."""
        return self.js("document.body.innerText") or ""

    def wait_text(self, needle: str, timeout: float = 45.0) -> str:
        t_end = time.monotonic() + timeout
        while True:
            txt = self.text()
            if needle in txt or time.monotonic() > t_end:
                return txt
            time.sleep(0.2)

    def js(self, expression: str):
        """Evaluate JavaScript in the page; returns its (JSON) value."""
        return self.call("Runtime.evaluate", expression=expression, returnByValue=True)["result"].get("value")

    def click_checkbox(self, label: str) -> bool:
        """Click the checkbox of the GUI row labelled ``label``, as a user would."""
        return bool(self.js(_CLICK_CHECKBOX % json.dumps(label)))

    def screenshot(self) -> np.ndarray:
        data = self.call("Page.captureScreenshot", format="png")["data"]
        return np.asarray(Image.open(io.BytesIO(base64.b64decode(data))).convert("RGB"), dtype=int)

    def settled_screenshot(self, timeout: float = 40.0, interval: float = 0.6) -> np.ndarray:
        """A screenshot once two in a row agree (fades and late websocket updates finished)."""
        prev = self.screenshot()
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            time.sleep(interval)
            cur = self.screenshot()
            if np.count_nonzero(np.any(np.abs(cur - prev) > 8, axis=2)) < 50:
                return cur
            prev = cur
        return prev

    def close(self) -> None:
        ws = getattr(self, "ws", None)
        if ws is not None:
            ws.close()
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)


# Find the GUI row whose label is exactly the text, then the checkbox input within its nearest ancestors.
_CLICK_CHECKBOX = """(() => {
  const label = %s;
  const el = [...document.querySelectorAll("*")].find(e => e.children.length === 0 && e.textContent.trim() === label);
  for (let n = el, i = 0; n && i < 6; n = n.parentElement, i++) {
    const box = n.querySelector('input[type="checkbox"]');
    if (box) { box.click(); return true; }
  }
  return false;
})()"""


def _near(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 45) -> np.ndarray:
    """Pixels of the 3-D view within ``tol`` of ``rgb`` in every channel (the renderer's colour management
    shifts a line's colour by up to ~35 per channel).

    The view is the page left of viser's control panel, less the top-left corner where viser shows its
    "software WebGL" notice (it has an orange bar).
    """
    near = np.all(np.abs(img[:, :PANEL_X] - np.array(rgb)) <= tol, axis=2)
    near[:TOAST[1], : TOAST[0]] = False
    return near


def _keep(img: np.ndarray, path: Path) -> None:
    Image.fromarray(img.astype(np.uint8)).save(path)


def _toggle(browser: Browser, obs: ViserObserver, label: str, group: str, visible: bool) -> None:
    """Click a layer checkbox in the page and wait until the viewer has applied it."""
    assert browser.click_checkbox(label), label
    t_end = time.monotonic() + 10
    while obs._groups[group].visible != visible:
        assert time.monotonic() < t_end, f"the click on {label!r} did not reach the viewer"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A 3 s helix A flight flown with the viewer attached (unpaced), the viewer still serving.

    With QUADMJ_UPDATE_DOCS=1 the flight is 12 s (a longer arc for the README's picture).
    """
    duration = 12.0 if os.environ.get("QUADMJ_UPDATE_DOCS") == "1" else 3.0
    cfg = load_scenario("helix-a", overrides=[f"run.duration={duration}"])
    plant = Plant.from_path(cfg.run.model, aero=cfg.run.aero)
    obs = ViserObserver(port=0, realtime=False)
    run_dir = RunDir.at(tmp_path_factory.mktemp("browser") / "helix")
    result = fly(prepare(plant, cfg), observers=[obs], run_dir=run_dir)
    yield obs, result
    obs.close()


def test_viewer_draws_the_flight_and_its_readout(live, tmp_path):
    obs, result = live
    assert obs.n_updates == len(result.log["t"]) and obs._status == "ok"
    assert obs.url.startswith("http://127.0.0.1:")
    browser = Browser(tmp_path / "profile")
    try:
        browser.call("Page.navigate", url=obs.url)
        # The live readout, with the last step's time and errors, is on the page.
        last_t = float(result.log["t"][-1])
        text = browser.wait_text(f"t = {last_t:.2f} s")
        assert f"t = {last_t:.2f} s" in text
        assert "position error" in text and "estimate error" in text

        browser.js("document.querySelector('.mantine-Notification-closeButton')?.click()")  # the WebGL notice
        on = browser.settled_screenshot()
        _keep(on, tmp_path / "on.png")  # kept in pytest's tmp dir for a post-mortem
        # Airframe layer off (clicked in the page): pixels change only around the drone, at the path's end.
        _toggle(browser, obs, "Airframe", "/quad", False)
        no_quad = browser.settled_screenshot()
        _keep(no_quad, tmp_path / "no_airframe.png")
        changed = np.any(np.abs(on[:, :PANEL_X] - no_quad[:, :PANEL_X]) > 40, axis=2)
        ys, xs = np.nonzero(changed)
        assert len(xs) > 200, len(xs)
        assert np.ptp(xs) < 300 and np.ptp(ys) < 300, (np.ptp(xs), np.ptp(ys))  # one compact object
        _toggle(browser, obs, "Airframe", "/quad", True)

        # Path layers off: pixels of the path colours vanish (the 3 s helix is a 54 deg arc of 2 m radius, a
        # visible length of line). Comparing on/off leaves out other things of similar colour (blue props).
        _toggle(browser, obs, "Flown trail", "/trail", False)
        _toggle(browser, obs, "Reference", "/reference", False)
        no_paths = browser.settled_screenshot()
        _keep(no_paths, tmp_path / "no_paths.png")
        for color in (COLOR_TRAIL, COLOR_REFERENCE):
            was, now = _near(on, color), _near(no_paths, color)
            assert (was & ~now).sum() > 60, (color, int(was.sum()), int(now.sum()))
            assert not (now & ~was).any(), color  # nothing of that colour appeared instead
    finally:
        browser.close()

    # The README's screenshot is this render; QUADMJ_UPDATE_DOCS=1 refreshes docs/viewer.png.
    if os.environ.get("QUADMJ_UPDATE_DOCS") == "1":
        DOCS_SHOT.parent.mkdir(exist_ok=True)
        Image.fromarray(on.astype(np.uint8)).save(DOCS_SHOT, optimize=True)
        assert DOCS_SHOT.stat().st_size < 300_000


class _PauseAt:
    """An observer ahead of the viewer that presses its Pause once the flight reaches ``t`` [s]."""

    def __init__(self, viewer: ViserObserver, t: float) -> None:
        self.viewer, self.t, self.fired = viewer, t, False

    def start(self, info: dict) -> None:
        pass

    def update(self, frame) -> None:
        if not self.fired and frame.t >= self.t:
            self.fired = True
            self.viewer.set_paused(True)  # the viewer's next update holds the flight here

    def finish(self, status: str) -> None:
        pass


DOCS_CONVEX_SHOT = DOCS_SHOT.parent / "img" / "convex-flight.png"  # the README's and the docs' picture


def test_a_live_convex_flight_shows_its_plan_and_thrust_quivers(tmp_path):
    """``quadmj fly convex --viewer viser``'s flight, held mid-way by the viewer's Pause: the page shows the
    live readout, and the plan's path (green) and thrust quivers (red) are drawn — they vanish when the
    plan's layer is clicked off."""
    import threading

    from quadmj.cli import build_parser
    from quadmj.cli.convex import flight_plan, plan_request
    from quadmj.flight.rundir import fly_config
    from quadmj.viz.viser_app import COLOR_PLAN, COLOR_PLAN_THRUST

    tf = 2.5
    args = build_parser().parse_args(["fly", "convex", "--tf", str(tf)])
    plant = Plant.from_path("os4")
    plan = flight_plan(plant, np.array([0.0, 0.0, 1.0]), np.array([2.5, 1.0, 1.6]), tf)
    cfg = plan_request(args, tf, "convex-energy", "quadmj fly convex").cfg  # the plan, then a hold at the goal
    obs = ViserObserver(port=0, realtime=True, speed=1.0, scenarios=[])
    box: dict = {}

    def flight() -> None:
        try:
            box["result"] = fly_config(cfg, str(tmp_path / "run"), [_PauseAt(obs, 1.2), obs], plan=plan,
                                       recording=False)  # fmt: skip
        except BaseException as exc:  # noqa: BLE001 - reported below
            box["error"] = exc

    th = threading.Thread(target=flight, daemon=True)
    th.start()
    browser = None
    try:
        t_end = time.monotonic() + 240  # the first flight after a kernel change compiles the loop
        while not (obs.paused and obs._frame_drawn is not None) and th.is_alive() and time.monotonic() < t_end:
            time.sleep(0.05)
        assert obs.paused and obs._frame_drawn is not None, box
        held = obs._frame_drawn.t
        browser = Browser(tmp_path / "profile")
        browser.call("Page.navigate", url=obs.url)
        text = browser.wait_text(f"t = {held:.2f} s")
        assert f"t = {held:.2f} s" in text and "flying" in text  # live, not a replay
        assert "convex plan" in text  # the legend names the plan's layer
        browser.js("document.querySelector('.mantine-Notification-closeButton')?.click()")  # the WebGL notice
        # The rotor thrust arrows are red too and the reference runs along the plan's path (on top of it):
        # off, so that what the plan's layer draws is seen and compared alone.
        layers = [("Rotor thrust", "/thrust_rotors"), ("Total thrust", "/thrust_total"), ("Reference", "/reference")]
        for label, group in layers:
            _toggle(browser, obs, label, group, False)
        on = browser.settled_screenshot()
        _keep(on, tmp_path / "convex_on.png")
        _toggle(browser, obs, "Plan and its thrust", "/plan", False)
        off = browser.settled_screenshot()
        _keep(off, tmp_path / "convex_no_plan.png")
        for color, least in ((COLOR_PLAN, 60), (COLOR_PLAN_THRUST, 150)):
            was, now = _near(on, color), _near(off, color)
            gone = int((was & ~now).sum())
            assert gone > least, (color, int(was.sum()), int(now.sum()))
            # Nothing of that colour appeared instead, but for a few pixels of the red nose a quiver hid.
            assert int((now & ~was).sum()) <= max(10, gone // 20), color
        _toggle(browser, obs, "Plan and its thrust", "/plan", True)
        for label, group in layers:
            _toggle(browser, obs, label, group, True)
        shot = browser.settled_screenshot()
        _keep(shot, tmp_path / "convex_all.png")
    finally:
        if browser is not None:
            browser.close()
        obs.speed = 10.0
        obs.set_paused(False)  # the rest of the flight, then the run is finalized
        th.join(60)
        obs.close()
    assert "error" not in box, box.get("error")
    result = box["result"]
    assert result.status == "ok" and obs.n_updates == result.metrics["steps"]  # the CLI streams its log: none kept
    if os.environ.get("QUADMJ_UPDATE_DOCS") == "1":
        DOCS_CONVEX_SHOT.parent.mkdir(exist_ok=True)
        Image.fromarray(shot.astype(np.uint8)).save(DOCS_CONVEX_SHOT, optimize=True)
        assert DOCS_CONVEX_SHOT.stat().st_size < 300_000


def _replanned_live_flight(tmp_path, goal, tf: float, extra: list[str], pause_t: float):
    """A live re-planned convex flight from (0, 0, 1) to ``goal`` on os4 (``fly convex --replan 20`` + ``extra``),
    flown on a thread with a viser viewer, held by the viewer's Pause at ``pause_t`` [s].

    Returns ``(obs, thread, box)``; ``box["result"]`` (or ``box["error"]``) when the thread ends. Waits until the
    flight is held (the first flight after a kernel change compiles the loop).
    """
    import threading

    from quadmj.cli import build_parser
    from quadmj.cli.convex import plan_request
    from quadmj.flight.rundir import fly_config
    from quadmj.guidance.planner import flight_plan

    args = build_parser().parse_args(["fly", "convex", "--tf", str(tf), "--replan", "20", *extra])
    plan = flight_plan(Plant.from_path("os4"), np.array([0.0, 0.0, 1.0]), np.asarray(goal, dtype=float), tf)
    cfg = plan_request(args, tf, "convex-energy", "quadmj fly convex").cfg
    obs = ViserObserver(port=0, realtime=True, speed=1.0, scenarios=[])
    hold = _PauseAt(obs, pause_t)
    box: dict = {"plan": plan}

    def flight() -> None:
        try:
            box["result"] = fly_config(cfg, str(tmp_path / "run"), [hold, obs], plan=plan, recording=False)
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            box["error"] = exc

    th = threading.Thread(target=flight, daemon=True)
    th.start()
    t_end = time.monotonic() + 240
    while not (obs.paused and obs._frame_drawn is not None) and th.is_alive() and time.monotonic() < t_end:
        time.sleep(0.05)
    return obs, th, box


def _end_flight(obs: ViserObserver, th, browser) -> None:
    """Close the browser, fly the rest of a held live flight fast, and stop its viewer."""
    if browser is not None:
        browser.close()
    obs.speed = 10.0
    obs.set_paused(False)
    th.join(120)
    obs.close()


# A msgpack encoder for the few types a viser client message holds (maps, strings, float arrays), and a second
# connection of the page to its viser server sending what the gizmo sends when a user drags and drops it.
_DRAG_GOAL = """(async () => {
  const [name, pos, proto] = %s;
  const enc = [];
  const u8 = b => enc.push(b & 255);
  const str = s => { const b = new TextEncoder().encode(s);
    if (b.length < 32) u8(0xa0 | b.length); else { u8(0xd9); u8(b.length); } b.forEach(u8); };
  const f64 = x => { const d = new DataView(new ArrayBuffer(8)); d.setFloat64(0, x); u8(0xcb);
    for (let i = 0; i < 8; i++) u8(d.getUint8(i)); };
  const val = v => typeof v === "string" ? str(v) : Array.isArray(v) ? (u8(0x90 | v.length), v.forEach(val)) : f64(v);
  const pack = o => { enc.length = 0; const k = Object.keys(o); u8(0x80 | k.length);
    k.forEach(key => { str(key); val(o[key]); }); return new Uint8Array(enc); };
  const ws = new WebSocket(location.href.replace(/^http/, "ws"), [proto]);
  ws.binaryType = "arraybuffer";
  await new Promise((ok, bad) => { ws.onopen = ok; ws.onerror = bad; });
  ws.send(pack({type: "TransformControlsDragStartMessage", name, owner: ""}));
  ws.send(pack({type: "TransformControlsUpdateMessage", name, wxyz: [1, 0, 0, 0], position: pos, owner: ""}));
  ws.send(pack({type: "TransformControlsDragEndMessage", name, owner: ""}));
  await new Promise(r => setTimeout(r, 500));
  ws.close();
  return true;
})()"""


def test_a_goal_dragged_in_the_browser_is_flown_to(tmp_path):
    """``fly convex --replan 20 --viewer viser``: the page shows the draggable goal; a drop sent from the page
    (the messages viser's gizmo sends on a drag) re-plans from the estimate, the new plan is drawn at once and
    the vehicle arrives at the dropped goal (goal_err_m, measured from the moved goal, within 1 cm)."""
    import viser

    # after the first plan's arrival (t_f 2.5 s): the goal is dropped while it hovers
    obs, th, box = _replanned_live_flight(tmp_path, [2.0, 1.0, 1.5], 2.5, ["--hold", "6"], 3.0)
    browser = None
    new_goal = [1.0, -1.0, 1.2]
    try:
        assert obs.paused and obs._goal_gizmo is not None, box
        assert np.allclose(obs._goal_gizmo.position, [2.0, 1.0, 1.5], atol=1e-6)
        browser = Browser(tmp_path / "profile")
        browser.call("Page.navigate", url=obs.url)
        text = browser.wait_text("drag it")
        assert "drag it" in text  # the legend names the draggable goal
        before = obs.n_replans
        sent = browser.call("Runtime.evaluate", expression=_DRAG_GOAL % json.dumps(["/goal", new_goal,
                            f"viser-v{viser.__version__}"]), awaitPromise=True, returnByValue=True)  # fmt: skip
        assert sent["result"].get("value") is True, sent
        t_end = time.monotonic() + 10
        while not obs.goal_requests and time.monotonic() < t_end:
            time.sleep(0.05)
        assert obs.goal_requests and np.allclose(obs.goal_requests[0], new_goal)
        obs.set_paused(False)
        # The re-plan to the dropped goal takes over one period later; the page shows its note.
        t_end = time.monotonic() + 30
        while obs.n_replans == before and time.monotonic() < t_end:
            time.sleep(0.05)
        assert obs.n_replans > before
        obs.set_paused(True)
        text = browser.wait_text("re-plan")
        assert "re-plan" in text
        browser.js("document.querySelector('.mantine-Notification-closeButton')?.click()")
        _keep(browser.settled_screenshot(), tmp_path / "goal_dragged.png")
    finally:
        _end_flight(obs, th, browser)
    assert "error" not in box, box.get("error")
    m = box["result"].metrics
    assert m["status"] == "ok" and m["goal_changes"] == 1
    assert m["goal_err_m"] is not None and m["goal_err_m"] <= 0.01, m["goal_err_m"]
    assert m["goal_deadline_s"] > 3.0  # the moved goal's deadline, after the drop


def test_a_keepout_placed_in_the_browser_is_flown_around(tmp_path):
    """A live re-planned flight: the page's "Add keep-out sphere" button (a real click) places a sphere on the
    path, halfway to the goal; the re-plans after it go around it (SCvx first) and the flown path stays out."""
    from quadmj.guidance.obstacles import Sphere
    from quadmj.runlog import load_run

    tf = 3.0
    obs, th, box = _replanned_live_flight(tmp_path, [3.0, 0.0, 1.0], tf, [], 0.3)
    plan = box["plan"]
    browser = None
    try:
        assert obs.paused, box
        browser = Browser(tmp_path / "profile")
        browser.call("Page.navigate", url=obs.url)
        browser.wait_text("Add keep-out sphere")
        clicked = browser.js("""(() => { const b = [...document.querySelectorAll("button")].find(
            e => e.textContent.trim() === "Add keep-out sphere"); if (!b || b.disabled) return false;
            b.click(); return true; })()""")
        assert clicked
        t_end = time.monotonic() + 10
        while not obs.placed_zones and time.monotonic() < t_end:
            time.sleep(0.05)
        assert len(obs.placed_zones) == 1
        zone = obs.placed_zones[0]
        assert zone.radius == pytest.approx(0.3) and abs(zone.center[0] - 1.5) < 0.1  # halfway, on the path
        assert "keep-out 1 placed" in browser.wait_text("keep-out 1 placed")
    finally:
        _end_flight(obs, th, browser)
    assert "error" not in box, box.get("error")
    m = box["result"].metrics
    assert m["status"] == "ok" and m["goal_err_m"] <= 0.01
    # The placed sphere counts in the flight's clearance metric, from the step it was taken.
    assert m["min_clearance_m"] is not None and m["min_clearance_m"] > 0.0 and m["keepout_entered"] is False
    events = [json.loads(x) for x in (tmp_path / "run" / "replans.jsonl").read_text().splitlines()]
    after = [e for e in events if e.get("zones")]
    # The first re-plan after it is SCvx (the fast re-plan crosses the sphere on the path), and every plan flown
    # from then on clears the zone (widened by the margin) between its knots.
    from quadmj.guidance.obstacles import obstacle_from_dict
    from quadmj.guidance.plan import Plan
    from quadmj.guidance.scvx import min_clearance

    assert after and after[0]["solver"] == "scvx" and after[0]["plan"] is not None
    for e in after:
        if e["plan"] is not None:
            zs = [obstacle_from_dict(z) for z in e["zones"]]
            assert min_clearance(Plan.from_dict(e["plan"]), zs).min() >= -1e-6, e["k"]
    t_first = min(e["t_apply"] for e in after)
    run = load_run(tmp_path / "run")
    flown = run.pos[run.t >= t_first]
    assert Sphere(zone.center, zone.radius).clearance(flown).min() > 0.0  # the true path kept out
    assert Sphere(zone.center, zone.radius).clearance(plan.sample(np.linspace(0, tf, 301))[0]).min() < 0  # the
    # first plan went through it
