"""A synthetic run directory for the viewer and report tests: a helix flown by a fake drone.

Numbers only, no physics: the "drone" converges to the helix with an exponential transient, tilts
towards its acceleration, and its "EKF" estimate is the truth plus seeded noise of the covariance it
reports. Files follow the run-log schema (quadmj.telemetry, quadmj.runlog) so that the viewers read
them exactly as they read a real flight.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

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
    """Write meta.json, log.npz, metrics.json (and plan.json) of an n-step helix flight into ``run_dir``."""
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
    np.savez(run_dir / "log.npz", **log)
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
