"""Software in the loop: MuJoCo's truth flown by the compiled C step (``quadmj fly SCENARIO --controller c:DIR``).

The truth, its sensors, their noise (one seeded stream per source, the same draws as the default stack's flight
on the same seed), the motion capture's delay line, the process disturbances and the command noise are the
flight's own (:func:`quadmj.flight.sim.flight_parts`); the estimator and the controller are one call of the
generated ``qmj_step`` per control period, through ctypes. The run directory, ``metrics.json`` and the status
are written as any flight's (:mod:`quadmj.runlog`, :class:`quadmj.metrics.MetricsAccumulator`).

Each period ``k`` (the order of :mod:`quadmj.flight.loop`): rotor drag and the disturbance into the truth, a
forward pass, the IMU sample and the motion-capture sample delivered now (taken ``latency`` periods ago); then
``qmj_step(ctx, imu, mocap or NULL, t_k, u)``; the truth advances ``nsub`` physics steps with ``u`` plus command
noise. Memory: one chunk of :data:`CHUNK` periods of log rows at a time.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import time
from pathlib import Path
from typing import Protocol

import mujoco
import numpy as np

from quadmj import signals
from quadmj.config import ReferenceKind, ScenarioConfig, to_dict
from quadmj.errors import ConfigError, DivergenceError
from quadmj.metrics import MetricsAccumulator
from quadmj.plant import Plant
from quadmj.runlog import RunDir, git_commit, versions

__all__ = ["Stepper", "CStep", "fly_sil", "parse_controller", "CHUNK"]

CHUNK = 2500  # control periods of log rows in memory at a time (5 s at 500 Hz)


class Stepper(Protocol):
    """One control period of an LQG: the compiled C step (:class:`CStep`) or its NumPy oracle."""

    xpost: np.ndarray  # (ns,) estimate after the updates (the one the control used)
    Ppost: np.ndarray  # (nx, nx) its error covariance
    nis: float
    nis_dof: int
    rejected: int

    def step(self, imu: np.ndarray | None, mocap: tuple | None, t: float) -> np.ndarray:
        """One period: IMU ``[gyro, accel]`` (6,), motion capture ``(pos, quat)`` or None, time [s] -> command."""
        ...


class CStep:
    """The generated step loaded from ``DIR/build/libqmj.so`` (``make -C DIR host``) through ctypes.

    Parameters
    ----------
    out_dir : str or Path
        A ``quadmj export c`` directory; its shared library is built when missing.
    """

    def __init__(self, out_dir: str | Path) -> None:
        d = Path(out_dir)
        info_path = d / "qmj_export.json"
        if not info_path.is_file():
            raise ConfigError(f"--controller c:{d}: no qmj_export.json there (make one with `quadmj export c`)")
        self.info = json.loads(info_path.read_text())
        lib = d / "build" / "libqmj.so"
        if not lib.is_file():
            from quadmj.export.target import build_host

            build_host(d)
        self.lib = ctypes.CDLL(str(lib))
        self.real = np.float32 if self.info["real"] == "float32" else np.float64
        c_real = ctypes.c_float if self.real == np.float32 else ctypes.c_double
        L = self.lib
        L.qmj_ctx_size.restype = ctypes.c_int
        self.ctx = ctypes.create_string_buffer(L.qmj_ctx_size())
        ptr = ctypes.c_void_p
        L.qmj_init.argtypes = [ptr]
        L.qmj_step.argtypes = [ptr, ptr, ptr, c_real, ptr]
        for name in ("qmj_estimate", "qmj_covariance", "qmj_diagnostics"):
            getattr(L, name).argtypes = [ptr, ptr]
        self.ns, self.nx, self.nu = self.info["ns"], self.info["nx"], self.info["nu"]
        self._imu = np.zeros(6, dtype=self.real)
        self._mocap = np.zeros(7, dtype=self.real)
        self._u = np.zeros(self.nu, dtype=self.real)
        self._x = np.zeros(self.ns, dtype=self.real)
        self._P = np.zeros(self.nx * self.nx, dtype=self.real)
        self._diag = np.zeros(3, dtype=self.real)
        self._c_real = c_real
        L.qmj_init(self.ctx)

    def step(self, imu: np.ndarray | None, mocap: tuple | None, t: float) -> np.ndarray:
        """One ``qmj_step``; returns the command (nu,) as float64 and refreshes the estimate and diagnostics."""
        ip = 0
        if imu is not None:
            self._imu[:] = imu
            ip = self._imu.ctypes.data
        mp = 0
        if mocap is not None:
            self._mocap[:3] = mocap[0]
            self._mocap[3:] = mocap[1]
            mp = self._mocap.ctypes.data
        self.lib.qmj_step(self.ctx, ip or None, mp or None, self._c_real(t), self._u.ctypes.data)
        self.lib.qmj_estimate(self.ctx, self._x.ctypes.data)
        self.lib.qmj_covariance(self.ctx, self._P.ctypes.data)
        self.lib.qmj_diagnostics(self.ctx, self._diag.ctypes.data)
        self.xpost = self._x.astype(float)
        self.Ppost = self._P.astype(float).reshape(self.nx, self.nx)
        self.nis, self.nis_dof, self.rejected = float(self._diag[0]), int(self._diag[1]), int(self._diag[2])
        if self.nis_dof == 0:
            self.nis = float("nan")
        return self._u.astype(float)


def parse_controller(spec: str) -> Path:
    """The directory of ``--controller c:DIR``.

    Raises
    ------
    ConfigError
        Any other form.
    """
    if not spec.startswith("c:") or len(spec) < 3:
        raise ConfigError(f"--controller {spec!r}: expected c:DIR (a `quadmj export c --out DIR` directory)")
    return Path(spec[2:])


def _check_matches(info: dict, plant: Plant, cfg: ScenarioConfig) -> None:
    """Refuse a C step generated for another airframe or control period than the flight's."""
    if Path(info["model"]).resolve() != Path(plant.source).resolve():
        raise ConfigError(f"the C step was generated for {info['model']}, the flight flies {plant.source}")
    if abs(info["dt"] - cfg.run.control_dt) > 1e-12:
        raise ConfigError(f"the C step runs at dt = {info['dt']} s, the flight's run.control_dt is "
                          f"{cfg.run.control_dt} s")
    if info["n"] < round(cfg.run.duration / cfg.run.control_dt):
        raise ConfigError(f"the C step's tables cover {info['n'] * info['dt']:g} s, the flight lasts "
                          f"{cfg.run.duration:g} s (export it for this duration)")  # fmt: skip


def fly_sil(
    cfg: ScenarioConfig, stepper: Stepper | None = None, controller_dir: str | Path | None = None,
    out: str | Path | None = None, runs_dir: Path | None = None, trace: str | Path | None = None,
    extra_meta: dict | None = None,
) -> dict:  # fmt: skip
    """Fly ``cfg`` with a compiled C step (or any :class:`Stepper`); write a run directory; return the metrics.

    Parameters
    ----------
    cfg : ScenarioConfig
        The scenario (its airframe, duration, seed, sensors, noise).
    stepper : Stepper, optional
        The step to fly (the tests' oracle); default: :class:`CStep` of ``controller_dir``.
    controller_dir : str or Path, optional
        A ``quadmj export c`` directory.
    out : str or Path, optional
        The run directory (default ``runs/<time>_<scenario>_s<seed>_sil``).
    runs_dir : Path, optional
        Where the default run directory goes.
    trace : str or Path, optional
        Where to write the sensor trace the step saw (``.npz``: ``t``, ``imu`` (n, 6), ``mocap`` (n, 7) NaN where
        none, ``u`` (n, nu) the commands): the emulated target's input (:mod:`quadmj.export.target`). Default: the
        run directory's ``sensor_trace.npz``.
    extra_meta : dict, optional
        ``meta.json`` entries of the request (``fault``: the ``--fault`` flown, as :func:`~quadmj.flight.setup.resolve`
        gives it). The scenario's faults act on the truth and its sensors as in the default stack's flight.

    Returns
    -------
    dict
        ``metrics.json``'s content (``run_dir`` added).
    """
    from quadmj.flight.setup import build, load_plant
    from quadmj.flight.sim import Status
    from quadmj.runlog import default_runs_dir

    plant = load_plant(cfg)
    info = None
    if stepper is None:
        stepper = CStep(controller_dir)
        info = stepper.info
        _check_matches(info, plant, cfg)
    sil = _Sil(build(cfg, plant=plant), stepper, trace is None or bool(trace))  # the default trace: the run's
    meta = {**_sil_meta(sil, f"c:{controller_dir}" if controller_dir else "oracle", info), **(extra_meta or {})}
    radius = cfg.reference.radius if cfg.reference.kind == ReferenceKind.HELIX else None
    acc = MetricsAccumulator(plant.qpos_adr, plant.nx, cfg.run.settle_time, radius)
    status, error = Status.OK, None
    energy, rows = 0.0, None
    run_dir = None
    try:  # from the claim on, an error, Ctrl-C or a terminating signal leaves the run directory with its status
        with signals.deferred():  # claimed and its meta.json written whole: a signal is raised inside the try
            run_dir = RunDir.at(Path(out)) if out else RunDir.create(runs_dir or default_runs_dir(),
                                                                     f"{cfg.name}_s{cfg.run.seed}_sil")  # fmt: skip
            run_dir.write_meta(meta)
        trace = run_dir.path / "sensor_trace.npz" if trace is None else trace
        writer = run_dir.open_log()
        wall0 = time.perf_counter()
        try:
            for k0 in range(0, sil.n, CHUNK):
                rows = _Rows(plant, sil.setup.source.window(k0, min(sil.n, k0 + CHUNK)))
                for k in range(k0, k0 + rows.n):
                    sil.step(k, rows)
                energy = _flush(plant, rows, sil.dt, energy, writer, acc)
        except DivergenceError as exc:
            status, error = Status.DIVERGED, str(exc)
            energy = _flush(plant, rows, sil.dt, energy, writer, acc)
        finally:
            writer.close()
        metrics = acc.result(time.perf_counter() - wall0, status)
        if error:
            metrics["error"] = error
        metrics["controller"] = meta["controller"]
        metrics["nees_dof"] = plant.nx
        with signals.deferred():  # the write-up whole: a signal now is raised once the status is written
            if trace:
                _save_trace(trace, sil)
            run_dir.write_metrics(metrics)
            run_dir.set_status(status, error)
    except BaseException as exc:  # Ctrl-C ("interrupted"), SIGTERM ("terminated"), an error: the log kept, re-raised
        if run_dir is not None:
            with signals.deferred():
                if trace and not Path(trace).exists():  # the steps flown (NaN after), as a finished flight's
                    with contextlib.suppress(OSError):
                        _save_trace(trace, sil)
                run_dir.finish_error(exc, meta)
        raise
    metrics["run_dir"] = str(run_dir.path)
    return metrics


def _save_trace(path, sil: _Sil) -> None:
    """The sensor trace the step saw (``t``, ``imu``, ``mocap``, ``u``; NaN where none or not flown) to ``path``."""
    np.savez(path, t=np.arange(sil.n) * sil.dt, imu=sil.tr_imu, mocap=sil.tr_mc, u=sil.tr_u)


class _Rows:
    """One chunk's log rows (truth, estimate, covariance, controls, measurements, NIS), filled step by step."""

    def __init__(self, plant: Plant, ref) -> None:
        n, ns, nx, nu = len(ref.t), plant.ns, plant.nx, plant.nu
        self.ref, self.n, self.done = ref, n, 0  # ref: the chunk's reference rows; done: rows filled
        self.S, self.E = np.full((n, ns), np.nan), np.full((n, ns), np.nan)  # true and estimated full states
        self.Ph = np.tile(np.eye(nx), (n, 1, 1))  # the estimate's tangent covariance
        self.U = np.full((n, nu), np.nan)  # commands [control units]
        self.M = np.full((n, 13), np.nan)  # IMU (6) and motion capture (3 + 4), NaN where none
        self.nis, self.dof, self.rej = np.full(n, np.nan), np.zeros(n), np.zeros(n)


class _Sil:
    """The truth, its sensors and noise (as the default stack's flight draws them) around a step under test."""

    def __init__(self, setup, stepper: Stepper, tracing: bool) -> None:
        from quadmj.flight.parts import MocapFaults, flight_parts, sense

        self.setup, self.stepper = setup, stepper
        self._sense = sense  # one step's sensing, the relaxed landing's too
        self.parts = flight_parts(setup)  # the same draws as the default stack's flight
        self.truth, self.d, self.sensors = self.parts.truth, self.parts.d, self.parts.sensors
        self.faults = self.parts.faults  # the scenario's faults on the truth and its sensors, as the default stack's
        self.mocap_faults = MocapFaults(self.faults, setup.cfg.faults.mocap_glitch)
        self.m, self.bid = self.truth.model, self.truth.body_id
        self.n, self.dt, self.nsub = setup.n, setup.cfg.run.control_dt, setup.nsub
        self.lo, self.hi = self.truth.ctrl_min, self.truth.ctrl_max
        self.diverge = setup.cfg.run.diverge_distance
        nu = setup.plant.nu
        self.tr_imu = np.full((self.n, 6), np.nan) if tracing else None  # the sensor trace the step saw
        self.tr_mc = np.full((self.n, 7), np.nan) if tracing else None
        self.tr_u = np.full((self.n, nu), np.nan) if tracing else None

    def _forces(self, k: int, wind: np.ndarray | None) -> None:
        """The truth's rotor drag (in ``wind``) and period ``k``'s process wrench on its body (before a MuJoCo pass)."""
        self.truth.apply_drag(self.d, wind)
        self.d.xfrc_applied[self.bid] += self.parts.w_noise[k]

    def step(self, k: int, rows: _Rows) -> None:
        """Control period ``k``: the truth's sensors, the step under test, the truth advanced; row ``k`` logged.

        The scenario's faults act as in the default stack's flight: a rotor's at its step, the wind and gust on
        the truth's drag, the motion capture's dropout, stuck sample and glitch, the IMU's bias steps (in the
        sensors). The C step has no rotor monitor: a rotor lost is flown as the step flies it.
        """
        d, j = self.d, rows.done  # row j of the chunk is period k
        t = k * self.dt
        self.faults.at_step(k)
        # 1. the truth's forces at x_k, a forward pass, the sensors (as the relaxed landing's loop senses)
        lat = self.sensors.latency
        meas, wind = self._sense(self.parts, self.mocap_faults, k, k % lat if lat > 0 else -1, t)
        has = meas.has_mocap
        # 2. the step under test: updates, control, prediction
        u = self.stepper.step(meas.imu, (meas.mocap_pos, meas.mocap_quat) if has else None, k * self.dt)
        self._log(k, j, rows, meas, has, u)
        # 3. the truth advances with the noisy command
        d.ctrl[:] = np.clip(u + self.parts.u_noise[k], self.lo, self.hi)
        for _ in range(self.nsub):
            self._forces(k, wind)
            mujoco.mj_step(self.m, d)
        rows.done = j + 1
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(u))):
            raise DivergenceError(f"the state became non-finite at t = {k * self.dt:.3f} s")
        dist = float(np.linalg.norm(rows.S[j, :3] - rows.ref.state[j, :3]))
        if dist > self.diverge:
            raise DivergenceError(f"tracking error {dist:.2f} m exceeds run.diverge_distance = {self.diverge} m at "
                                  f"t = {k * self.dt:.3f} s")  # fmt: skip

    def _log(self, k: int, j: int, rows: _Rows, meas, has: bool, u: np.ndarray) -> None:
        st, nx = self.stepper, self.setup.plant.nx
        rows.S[j] = self.truth.get_state(self.d)
        rows.E[j] = st.xpost
        rows.Ph[j] = st.Ppost[:nx, :nx]
        rows.U[j] = u
        rows.M[j, :6] = meas.imu
        if has:
            rows.M[j, 6:9], rows.M[j, 9:13] = meas.mocap_pos, meas.mocap_quat
        rows.nis[j], rows.dof[j], rows.rej[j] = st.nis, st.nis_dof, st.rejected
        if self.tr_imu is not None:
            self.tr_imu[k], self.tr_u[k] = meas.imu, u
            if has:
                self.tr_mc[k, :3], self.tr_mc[k, 3:] = meas.mocap_pos, meas.mocap_quat


def _sil_meta(sil: _Sil, controller: str, info: dict | None) -> dict:
    """``meta.json`` of a SIL flight: the default stack's entries, the controller and what the export was."""
    setup, plant, m, n, dt = sil.setup, sil.setup.plant, sil.m, sil.n, sil.dt
    cfg = setup.cfg
    return {
        "scenario": cfg.name, "seed": cfg.run.seed, "config": to_dict(cfg), "model": plant.source, "dt": dt,
        "nsub": sil.nsub, "timestep": plant.timestep, "control_rate_hz": 1.0 / dt,
        "model_notices": list(plant.notices), "n_steps": n, "nq": m.nq, "nv": m.nv, "na": m.na,
        "qpos_adr": plant.qpos_adr, "dof_adr": plant.dof_adr, "rotor_names": [r.name for r in plant.rotors],
        "reference": setup.source.describe(),
        "reference_path": setup.source.positions(np.linspace(0.0, (n - 1) * dt, min(n, 2000))).tolist(),
        "measurements": sil.sensors.layout(), "controller": controller, "export": info, "versions": versions(),
        "git_commit": git_commit(),
    }  # fmt: skip


def _flush(plant: Plant, rows: _Rows | None, dt: float, energy: float, writer, acc) -> float:
    """Write a chunk's filled rows (schema of :mod:`quadmj.runlog.schema`); return the energy so far [J]."""
    m = 0 if rows is None else rows.done
    if m == 0:
        return energy
    from quadmj.plant.compiled import state_diff_rows

    ref, S, E, Ph = rows.ref, rows.S, rows.E, rows.Ph
    c = {"t": ref.t[:m].copy(), "state": S[:m], "est": E[:m], "ref": ref.state[:m].copy(), "u_ref": ref.u[:m].copy(),
         "ctrl": rows.U[:m], "meas": rows.M[:m], "nis": rows.nis[:m], "nis_dof": rows.dof[:m],
         "rejected": rows.rej[:m]}  # fmt: skip
    mm = plant.model
    err = np.empty((m, plant.nx))
    state_diff_rows(mm._address, np.ascontiguousarray(S[:m]), np.ascontiguousarray(E[:m]), mm.nq, mm.nv, err)
    P = Ph[:m]
    c["nees"] = np.einsum("ni,ni->n", err, np.linalg.solve(P, err[..., None])[..., 0])
    c["P_diag"] = np.diagonal(P, axis1=1, axis2=2).copy()
    c["P_pos"] = P[:, :3, :3].copy()
    c["thrust"] = plant.rotor_thrust(plant.ctrl_force(c["state"], c["ctrl"]))
    c["power"] = plant.power(c["thrust"]).sum(axis=1)
    c["energy"] = energy + np.cumsum(c["power"]) * dt
    writer.append(c)
    acc.add(c)
    return float(c["energy"][-1])
