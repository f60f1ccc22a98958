"""A synthetic run directory for the viewer and report tests: a helix flown by a fake drone.

Numbers only, no physics: the "drone" converges to the helix with an exponential transient, tilts
towards its acceleration, and its "EKF" estimate is the truth plus seeded noise of the covariance it
reports. Files follow the run-log schema (quadmj.runlog.schema; the log is written by quadmj.runlog's writer) so
that the viewers read them exactly as they read a real flight.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from quadmj.runlog import RunDir

HELIX = {"radius": 1.0, "omega": 0.6, "climb": 0.05, "z0": 1.0}
# As quadmj.sensors.SensorModel.layout() writes it for the IMU + mocap suite.
MEAS_COLUMNS = ["gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z", "mocap_x", "mocap_y", "mocap_z",
                "mocap_qw", "mocap_qx", "mocap_qy", "mocap_qz"]  # fmt: skip


def _quat_towards(acc: np.ndarray) -> np.ndarray:
    """(N, 4) wxyz attitudes whose body z points along acc - g (zero yaw)."""
    z = acc + np.array([0.0, 0.0, 9.81])
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    axis = np.cross(np.array([0.0, 0.0, 1.0]), z)
    s = np.linalg.norm(axis, axis=1, keepdims=True)
    ang = np.arctan2(s[:, 0], z[:, 2])
    axis = np.where(s > 1e-12, axis / np.maximum(s, 1e-12), [1.0, 0.0, 0.0])
    return np.column_stack([np.cos(ang / 2), axis * np.sin(ang / 2)[:, None]])


def write_synthetic_run(
    run_dir: Path,
    n: int = 2000,
    dt: float = 0.002,
    model: str = "os4",
    plan: bool = False,
    seed: int = 0,
    n_rotors: int = 4,
    hover_N: float = 1.594125,
) -> Path:
    """Write meta.json, the log (log/), metrics.json (and plan.json) of an n-step helix flight into ``run_dir``."""
    rng = np.random.default_rng(seed)
    run_dir.mkdir(parents=True, exist_ok=True)
    t = np.arange(n) * dt
    R, w, c, z0 = HELIX["radius"], HELIX["omega"], HELIX["climb"], HELIX["z0"]
    ref = np.column_stack([R * np.cos(w * t), R * np.sin(w * t), z0 + c * t])
    acc = np.column_stack([-R * w**2 * np.cos(w * t), -R * w**2 * np.sin(w * t), np.zeros(n)])
    decay = np.exp(-t / 0.8)[:, None]
    pos = ref + decay * np.array([-0.3, -0.2, -0.1]) + 0.004 * np.column_stack(
        [np.sin(3 * t), np.cos(2 * t), np.sin(t)]
    )
    quat = _quat_towards(acc)
    sig = 0.002 + 0.01 * np.exp(-t / 0.5)  # reported position standard deviation [m]
    P_pos = (sig**2)[:, None, None] * np.eye(3)[None]
    pos_est = pos + sig[:, None] * rng.standard_normal((n, 3))
    vel = np.gradient(pos, dt, axis=0)
    thrust = hover_N + 0.15 * np.sin(np.arange(n_rotors)[None, :] + 2 * t[:, None])
    ns = 7 + 6 + n_rotors
    state = np.zeros((n, ns))
    state[:, :3], state[:, 3:7], state[:, 7:10], state[:, 13:] = pos, quat, vel, thrust
    est = state.copy()
    est[:, :3] = pos_est
    ref_state = state.copy()
    ref_state[:, :3] = ref
    power = 4.0 * thrust.sum(1)
    energy = np.cumsum(power) * dt
    meas = np.full((n, 13), np.nan)
    every = 5  # mocap at 100 Hz on a 500 Hz grid
    meas[:, :6] = 0.01 * rng.standard_normal((n, 6))
    meas[::every, 6:9] = pos[::every] + 0.003 * rng.standard_normal((len(meas[::every]), 3))
    meas[::every, 9:13] = quat[::every]
    nis = np.full(n, np.nan)
    nis[::every] = rng.chisquare(3, len(nis[::every]))
    nees = rng.chisquare(12 + n_rotors, n)
    log = {
        "t": t,
        "state": state,
        "est": est,
        "P_diag": np.tile(sig[:, None] ** 2, (1, 12 + n_rotors)),
        "P_pos": P_pos,
        "ref": ref_state,
        "u_ref": np.tile(hover_N, (n, n_rotors)),
        "ctrl": thrust + 0.01,
        "meas": meas,
        "nis": nis,
        "nis_dof": np.where(np.isnan(nis), 0, 3),
        "nees": nees,
        "rejected": np.zeros(n),
        "power": power,
        "energy": energy,
    }
    RunDir(run_dir).write_log(log)  # the run log's own writer: checked against its schema, in its format
    meta = {
        "status": "running",
        "seed": seed,
        "config": {"reference": {"kind": "plan" if plan else "helix", **HELIX}},
        "model": model,
        "scenario": "synthetic-plan" if plan else "synthetic-helix",
        "dt": dt,
        "versions": {"numpy": np.__version__},
        "git_commit": "0000000",
        "reference": {"kind": "plan" if plan else "helix", **HELIX},
        "reference_path": ref[:: max(1, n // 2000)].tolist(),
        "measurements": {"suite": "imu-mocap", "columns": MEAS_COLUMNS, "mocap_every": every},
        "nq": 7,
        "nv": 6,
        "na": n_rotors,
        "qpos_adr": 0,
    }
    if plan:
        k = np.linspace(0, t[-1], 31)
        r = np.column_stack([R * np.cos(w * k), R * np.sin(w * k), z0 + c * k])
        a = np.column_stack([-R * w**2 * np.cos(w * k), -R * w**2 * np.sin(w * k), np.zeros_like(k)])
        plan_d = {
            "t": k.tolist(),
            "r": r.tolist(),
            "v": np.gradient(r, k, axis=0).tolist(),
            "thrust": (0.65 * (a + [0, 0, 9.81])).tolist(),
            "hold": "foh",
            "tf": float(k[-1]),
            "objective": "energy",
        }
        (run_dir / "plan.json").write_text(json.dumps(plan_d))
        meta["plan_file"] = "plan.json"
    (run_dir / "meta.json").write_text(json.dumps(meta, indent=1))
    err = np.linalg.norm(pos - ref, axis=1)
    metrics = {
        "status": "ok",
        "pos_rmse_m": float(np.sqrt(np.mean(err**2))),
        "pos_max_err_m": float(err.max()),
        "z_mean_err_m": float(np.mean(pos[:, 2] - ref[:, 2])),
        "est_pos_rmse_m": float(np.sqrt(np.mean(np.sum((pos_est - pos) ** 2, 1)))),
        "nees_mean": float(nees.mean()),
        "nees_band_frac": 0.95,
        "nis_rejected": 0,
        "energy_J": float(energy[-1]),
        "rtf": 12.0,
        "nees_dof": 12 + n_rotors,
    }
    (run_dir / "metrics.json").write_text(json.dumps(metrics, indent=1))
    return run_dir


def wait_for(cond: Callable[[], object], timeout: float = 60.0, interval: float = 0.02) -> bool:
    """Poll ``cond`` until it is true or ``timeout`` [s] of wall time passed; return its last value as a bool.

    Viewer tests wait on what they check, not for a fixed time: a loaded host (or two test workers) slows
    every thread, so the deadline is generous and only reached when the condition never comes true.
    """
    t_end = time.monotonic() + timeout
    while not (ok := bool(cond())) and time.monotonic() < t_end:
        time.sleep(interval)
    return ok


def truncate_log(run_dir: Path, keep: float = 0.5, chunk: int = 0) -> Path:
    """Cut one chunk file of the run's log to ``keep`` of its bytes (a copy cut short, a full disk); return it."""
    path = Path(run_dir) / "log" / f"chunk-{chunk:06d}.parquet"
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    return path


def listening_addresses(port: int) -> set[str]:
    """Local IP addresses with a TCP socket in LISTEN state on ``port``, from /proc/net/tcp{,6}.

    IPv4 entries are little-endian hex (``0100007F`` is 127.0.0.1); IPv6 ones are four
    little-endian 32-bit words (``::1`` and ``::ffff:127.0.0.1`` count as loopback).
    """
    import ipaddress

    found = set()
    for table, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            parts = line.split()
            local, state = parts[1], parts[3]
            ip_hex, port_hex = local.split(":")
            if state != "0A" or int(port_hex, 16) != port:
                continue
            raw = bytes.fromhex(ip_hex)
            if v6:
                raw = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
                addr = ipaddress.IPv6Address(raw)
                found.add(str(addr.ipv4_mapped) if addr.ipv4_mapped else str(addr))
            else:
                found.add(str(ipaddress.IPv4Address(raw[::-1])))
    return found


class GrpcCounter:
    """A second client of a Rerun gRPC server that counts what it receives.

    It is the bundled ``rerun`` program's ``download`` command pointed at the server's proxy URL: it
    subscribes like a viewer does and appends every message to an ``.rrd`` file, which
    :meth:`rows` reads (``rerun.chunk.RrdReader``; a message cut off at the end is not yet counted).
    Offline: nothing is fetched but the local stream.
    """

    def __init__(self, grpc_url: str, out_dir: Path) -> None:
        import subprocess

        from quadmj.viz.rerun_rec import rerun_executable

        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._log = open(self.dir / "download.log", "wb")  # noqa: SIM115 - closed in close()
        self.proc = subprocess.Popen([str(rerun_executable()), "download", grpc_url, "-o", str(self.dir)],
                                     stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT)  # fmt: skip

    def rows(self, static: bool = False) -> dict[str, int]:
        """entity -> temporal rows received so far (with ``static``, static rows); {} before anything arrived."""
        import warnings

        import rerun.chunk as rc

        files = list(self.dir.glob("*.rrd"))
        out: dict[str, int] = {}
        if not files:
            return out
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "no footer": the file is still being written
                for ch in rc.RrdReader(files[0]).stream():
                    if ch.is_static == static:
                        e = ch.entity_path.lstrip("/")
                        out[e] = out.get(e, 0) + ch.num_rows
        except Exception:  # noqa: BLE001 - a message being written at the end of the file
            pass
        return out

    def wait_rows(self, entity: str, at_least: int, timeout: float = 30.0, static: bool = False) -> dict[str, int]:
        """Poll :meth:`rows` until ``entity`` has ``at_least`` rows or ``timeout`` [s] passes."""
        import time

        t_end = time.monotonic() + timeout
        while True:
            r = self.rows(static)
            if r.get(entity, 0) >= at_least or time.monotonic() > t_end:
                return r
            time.sleep(0.1)

    def close(self) -> None:
        """End the client."""
        if self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(10)
        self._log.close()


class ScenePage:
    """A websocket client standing in for a browser page on a viser server, keeping what it is told.

    It speaks viser's wire format (a zstd-compressed msgpack batch of messages, then raw buffers) and
    keeps the scene node names and the text of every GUI update it receives. Used where a real
    browser is not needed to know what a page was sent (the browser test renders it).

    Parameters
    ----------
    port : int
        The viser server's port on 127.0.0.1.
    """

    def __init__(self, port: int) -> None:
        import threading

        import msgspec
        import viser
        from websockets.sync.client import connect

        self.names: set[str] = set()
        self.texts: list[str] = []
        self.types: set[str] = set()
        self._ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None,
                           open_timeout=10)  # fmt: skip
        camera = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [3.0, -3.0, 2.0],
                  "fov": 1.0, "near": 0.01, "far": 1000.0, "image_height": 720, "image_width": 1280,
                  "look_at": [0.0, 0.0, 1.0], "up_direction": [0.0, 0.0, 1.0]}  # fmt: skip
        self._ws.send(msgspec.msgpack.encode(camera))
        self._thread = threading.Thread(target=self._read, name="quadmj-scene-page", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        import msgspec
        import zstandard
        from websockets.exceptions import ConnectionClosed

        dz = zstandard.ZstdDecompressor()
        try:
            for raw in self._ws:
                n_inner = int.from_bytes(raw[0:8], "little")
                n_comp = int.from_bytes(raw[8:16], "little")
                batch = msgspec.msgpack.decode(dz.decompress(raw[16 : 16 + n_comp], max_output_size=n_inner))
                for m in batch.get("messages", ()):
                    self._keep(m)
        except (ConnectionClosed, OSError):
            pass

    def _keep(self, m: dict) -> None:
        self.types.add(str(m.get("type")))
        if isinstance(m.get("name"), str):
            self.names.add(m["name"])

        def texts(x) -> None:
            if isinstance(x, str):
                self.texts.append(x)
            elif isinstance(x, dict):
                for v in x.values():
                    texts(v)
            elif isinstance(x, list | tuple):
                for v in x:
                    texts(v)

        if "Gui" in str(m.get("type")):
            texts(m)

    def close(self) -> None:
        """Disconnect."""
        self._ws.close()
        self._thread.join(5.0)
