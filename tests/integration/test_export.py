"""``quadmj export c``: the generated C step against its NumPy oracle, flown in the loop, and on an emulated STM32F405.

The laws checked: the C step and the oracle (tests/oracles/lqg_numpy.py) compute the same filter and control per
step (1e-12 in float64; float32 within 1e-4 of float64 on the commands); the closed-form Jacobians are the
derivatives of the model (central differences); the software-in-the-loop flight meets the issue's bars against the
default MuJoCo-EKF stack on the same seed; the Cortex-M4F build gives the host float32 build's commands and fits
its budgets (flash, RAM, 1 ms at 168 MHz).
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest
from oracles.lqg_numpy import AnalyticLqg

from quadmj.config import load_scenario
from quadmj.errors import ModelError
from quadmj.export.cgen import export_c, load_tables
from quadmj.export.model import lqg_spec
from quadmj.export.sil import CStep, fly_sil
from quadmj.plant import Plant

DATA = Path(__file__).resolve().parents[1] / "data"
HAS_ARM = shutil.which("arm-none-eabi-gcc") is not None and shutil.which("qemu-system-arm") is not None


def _cfg(name: str, duration: float, model: str | None = None, seed: int = 0):
    cfg = load_scenario(name)
    run = dataclasses.replace(cfg.run, duration=duration, seed=seed, **({"model": model} if model else {}))
    return dataclasses.replace(cfg, run=run)


def _replay(step, tr: dict, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Commands and estimates of a step fed a recorded trace (the same inputs the SIL flight gave it)."""
    us, xs = [], []
    for k in range(n):
        mc = tr["mocap"][k]
        u = step.step(tr["imu"][k], (mc[:3], mc[3:]) if np.isfinite(mc[0]) else None, float(tr["t"][k]))
        us.append(u.copy())
        xs.append(step.xpost.copy())
    return np.array(us), np.array(xs)


@pytest.fixture(scope="module")
def helix_b(tmp_path_factory):
    """helix B, 3 s, exported in float64 and float32 and flown in the loop (its trace recorded)."""
    base = tmp_path_factory.mktemp("export_hb")
    cfg = _cfg("helix-b", 3.0)
    out = {}
    for real in ("float64", "float32"):
        d = base / real
        export_c(cfg, d, real=real, mode="table")
        m = fly_sil(cfg, controller_dir=d, out=base / f"run_{real}", trace=d / "trace.npz")
        out[real] = (d, m, dict(np.load(d / "trace.npz")))
    return cfg, out


def test_c_step_agrees_with_the_oracle_per_step(helix_b):
    """float64: C and NumPy agree per step to 1e-12 (relative to each entry's scale) on the SIL flight's trace."""
    cfg, out = helix_b
    d, _, tr = out["float64"]
    plant = Plant.from_path(cfg.run.model)
    oracle = AnalyticLqg(lqg_spec(plant, cfg), load_tables(d))
    n = len(tr["t"])
    u_c, x_c = _replay(CStep(d), tr, n)
    u_o, x_o = _replay(oracle, tr, n)
    assert np.array_equal(u_c, tr["u"])  # the replay is the flight's step
    scale_u = np.maximum(np.abs(u_o), 1.0)
    scale_x = np.maximum(np.abs(x_o), 1.0)
    assert np.max(np.abs(u_c - u_o) / scale_u) < 1e-12
    assert np.max(np.abs(x_c - x_o) / scale_x) < 1e-12


def test_float32_follows_float64(helix_b):
    """float32 on the float64 flight's trace: commands within 1e-4 of the range, estimate within 0.1 mm."""
    cfg, out = helix_b
    _, _, tr = out["float64"]
    d32 = out["float32"][0]
    n = len(tr["t"])
    u64, x64 = _replay(CStep(out["float64"][0]), tr, n)
    u32, x32 = _replay(CStep(d32), tr, n)
    plant = Plant.from_path(cfg.run.model)
    span = plant.ctrl_max - plant.ctrl_min
    assert np.max(np.abs(u32 - u64) / span) < 1e-4
    assert np.max(np.abs(x32[:, :3] - x64[:, :3])) < 1e-4


def _plus(x0: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """The full state ``x0 (+) dx`` (tangent layout; body-frame rotation vector)."""
    from oracles.lqg_numpy import qexp, qmul

    y = x0.copy()
    y[0:3] += dx[0:3]
    y[3:7] = qmul(x0[3:7], qexp(dx[3:6]))
    y[7:] += dx[6:]
    return y


@pytest.mark.parametrize("model", ["os4", "x2_style.xml", "hex6_pnpnpn.xml", "cf2_wrench_style.xml"])
def test_jacobians_are_the_models_derivatives(model):
    """The closed-form IMU and transition Jacobians match central differences of the model (eps 1e-6)."""
    from quadmj.export.tables import Tables

    path = model if model == "os4" else str(DATA / model)
    rng = np.random.default_rng(3)
    cfg = _cfg("hover", 1.0, path)
    plant = Plant.from_path(path)
    spec = lqg_spec(plant, cfg)
    tb = Tables(np.zeros((1, spec.ns + spec.nu)), 1, np.zeros((1, spec.nu, spec.nz)), 1, "dare", 10, spec.dt)
    o = AnalyticLqg(spec, tb)
    x = plant.hover_state(np.array([0.2, -0.1, 1.0]))
    q = x[3:7] + 0.2 * rng.standard_normal(4)
    x[3:7] = q / np.linalg.norm(q)
    x[7:13] = rng.standard_normal(6)
    x[13:] *= 1.1
    u = plant.hover_ctrl * 1.05
    eps = 1e-6
    _, H = o.imu_model(x, u)
    Hn = np.array([(o.imu_model(_plus(x, eps * e), u)[0] - o.imu_model(_plus(x, -eps * e), u)[0]) / (2 * eps)
                   for e in np.eye(spec.nx)]).T  # fmt: skip
    assert np.allclose(H, Hn, rtol=1e-5, atol=1e-6)
    # the continuous Jacobian inside F: (F - I) / dt less the semi-implicit terms, against the model's rates
    F = o.transition(x, u)
    A = (F - np.eye(spec.nx)) / spec.dt
    A[0:3] -= spec.dt * A[6:9]
    A[3:6] -= spec.dt * A[9:12]

    def rates(y: np.ndarray) -> np.ndarray:
        R, _, _, _, al, aB = o._dyn(y, o._drivers(y, u))
        return np.r_[spec.gravity + R @ aB, al]

    An = np.array([(rates(_plus(x, eps * e)) - rates(_plus(x, -eps * e))) / (2 * eps) for e in np.eye(spec.nx)]).T
    assert np.allclose(A[6:12], An, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_sil_helix_a_meets_the_bars(tmp_path):
    """helix A 30 s seed 0: RMSE <= 1.5 x the default stack's, NEES in band >= 0.85, float32 within 5 % of float64."""
    from quadmj.flight.setup import build
    from quadmj.flight.sim import fly

    cfg = _cfg("helix-a", 30.0)
    base = fly(build(cfg), keep_log=False).metrics["pos_rmse_m"]
    got = {}
    for real in ("float32", "float64"):
        d = tmp_path / real
        export_c(cfg, d, real=real)
        got[real] = fly_sil(cfg, controller_dir=d, out=tmp_path / f"run_{real}",
                            trace=(d / "trace.npz") if real == "float32" else None)  # fmt: skip
    m32, m64 = got["float32"], got["float64"]
    assert m32["status"] == "ok"
    assert m32["pos_rmse_m"] <= 1.5 * base
    assert m32["nees_band_frac"] >= 0.85
    assert abs(m32["pos_rmse_m"] - m64["pos_rmse_m"]) <= 0.05 * m64["pos_rmse_m"]
    assert (tmp_path / "run_float32" / "metrics.json").is_file()
    if HAS_ARM:  # the same export on the emulated STM32F405, on this flight's trace
        from quadmj.export.target import emulate

        rep = emulate(tmp_path / "float32", tmp_path / "float32" / "trace.npz", steps=300, count=6)
        assert rep["max_rel_diff"] <= 1e-5
        assert rep["flash_bytes"] <= 256 * 1024
        assert rep["ram_bytes"] <= 64 * 1024
        assert rep["step_us_max"] <= 1000.0


@pytest.mark.parametrize("name,duration", [("helix-b", 15.0), ("hover", 10.0)])
@pytest.mark.slow
def test_sil_helix_b_and_hover(tmp_path, name, duration):
    """helix B (15 s) and hover (10 s), seed 0: flown, the estimate consistent (NEES in band >= 0.85)."""
    cfg = _cfg(name, duration)
    export_c(cfg, tmp_path / "c")
    m = fly_sil(cfg, controller_dir=tmp_path / "c", out=tmp_path / "run")
    assert m["status"] == "ok"
    assert m["pos_rmse_m"] < 0.01
    assert m["nees_band_frac"] >= 0.85


@pytest.mark.parametrize("xml", sorted(p.name for p in DATA.glob("*.xml")))
def test_held_out_airframes_fly_or_are_refused_in_words(tmp_path, xml):
    """Every held-out airframe: exported and flown 3 s of hover in the loop, or refused naming what is lacking."""
    cfg = _cfg("hover", 3.0, str(DATA / xml))
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, settle_time=1.0))
    try:
        export_c(cfg, tmp_path / "c", mode="dare")
    except ModelError as exc:  # the analytic model's refusal, or the plant's (an uncontrollable airframe)
        assert str(exc).startswith(str(DATA / xml)) and ("cannot" in str(exc) or "differs" in str(exc))
        return
    m = fly_sil(cfg, controller_dir=tmp_path / "c", out=tmp_path / "run")
    assert m["status"] == "ok"
    assert m["pos_rmse_m"] < 0.02


@pytest.mark.skipif(not HAS_ARM, reason="needs gcc-arm-none-eabi and qemu-system-arm (make sysdeps)")
def test_guidance_codegen_on_the_stm32f405_says_what_does_not_fit(tmp_path):
    """plan --codegen's QOCO C, N = 30, built for the STM32F405 and run: its malloc'ed workspace exceeds the SRAM.

    The failed allocation is reported (not dereferenced) and the build's flash is measured.
    """
    from quadmj.cli import main
    from quadmj.export.guidance_m4 import run_codegen_m4

    gen = tmp_path / "n30"
    assert main(["plan", "--start", "0,0,1", "--goal", "2,1,2", "--tf", "4", "--nodes", "30",
                 "--out", str(tmp_path / "p.json"), "--codegen", str(gen)]) == 0  # fmt: skip
    r = run_codegen_m4(gen)
    assert r["malloc_failed"] > 0
    assert 0 < r["flash_bytes"] < 1024 * 1024


def test_generated_c_is_warning_free_c99(helix_b):
    """The generated sources compile as strict C99 with every common warning an error (host gcc; arm-none-eabi-gcc
    for the Cortex-M4F with -Wdouble-promotion too: no double arithmetic slips into the float32 build)."""
    import subprocess

    for real in ("float32", "float64"):
        d = helix_b[1][real][0]
        for src in ("qmj_step.c", "qmj_tables.c"):
            subprocess.run(["gcc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Wshadow", "-Werror", "-O2", "-c",
                            src, "-o", "/dev/null"], cwd=d, check=True)  # fmt: skip
        if HAS_ARM and real == "float32":
            for src in ("qmj_step.c", "qmj_tables.c"):
                subprocess.run(["arm-none-eabi-gcc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Wshadow",
                                "-Wdouble-promotion", "-Werror", "-O2", "-mcpu=cortex-m4", "-mthumb",
                                "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-c", src, "-o", "/dev/null"], cwd=d,
                               check=True)  # fmt: skip


@pytest.mark.parametrize(("sig", "code", "status"), [("SIGTERM", 143, "terminated"), ("SIGINT", 130, "interrupted")])
def test_a_sil_flight_ended_by_a_signal_keeps_its_log_and_says_so(tmp_path, sig, code, status):
    """``fly --controller`` ended mid-flight by SIGTERM or Ctrl-C: exit 128 + signal, one line, the run directory's
    status and metrics say how it ended, and the chunks flown read back."""
    import json
    import signal
    import subprocess
    import sys
    import time

    from quadmj.runlog import load_run

    cfg = _cfg("hover", 60.0)
    export_c(cfg, tmp_path / "c", mode="dare")
    out = tmp_path / "run"
    quadmj = str(Path(sys.executable).with_name("quadmj"))
    proc = subprocess.Popen([quadmj, "fly", "hover", "--controller", f"c:{tmp_path / 'c'}", "--duration", "60",
                             "--no-rrd", "--quiet", "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
    try:
        t_end = time.monotonic() + 120
        while not any((out / "log").glob("chunk-*.parquet")) and proc.poll() is None and time.monotonic() < t_end:
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(getattr(signal, sig))
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert proc.returncode == code, err
    assert err.strip().splitlines() == [f"quadmj: {'interrupted' if sig == 'SIGINT' else 'terminated by SIGTERM'}"]
    meta = json.loads((out / "meta.json").read_text())
    assert meta["status"] == status and meta["controller"].startswith("c:")
    run = load_run(out, need_metrics=True)
    assert run.metrics["status"] == status and run.n >= 250  # a chunk of the flight at least, kept
    tr = np.load(out / "sensor_trace.npz")  # the steps flown, NaN after: the input of export m4 still
    assert np.isfinite(tr["u"][:250]).all() and np.isnan(tr["u"][-1]).all()


def test_a_sil_flight_flies_the_scenarios_faults(tmp_path):
    """``fly --controller`` with ``--fault``: the fault acts on the truth and its sensors as in the default stack's
    flight (it was dropped: the C step flew a calm hover and the run said nothing of the fault). A gust at 1 s
    moves the hovering vehicle by centimetres where the calm flight stays within millimetres; a glitch at 1 s is
    one rejected motion-capture sample; the run's meta.json and summary name the fault."""
    import json

    from quadmj.cli import main

    cfg = _cfg("hover", 3.0)
    export_c(cfg, tmp_path / "c", mode="dare")
    calm = fly_sil(cfg, controller_dir=tmp_path / "c", out=tmp_path / "calm")
    gusty = fly_sil(dataclasses.replace(cfg, faults=dataclasses.replace(cfg.faults, gust_start=1.0)),
                    controller_dir=tmp_path / "c", out=tmp_path / "gust")  # fmt: skip
    assert calm["status"] == "ok" and calm["pos_max_err_m"] < 0.01
    assert gusty["pos_max_err_m"] > 3 * calm["pos_max_err_m"] and gusty["pos_max_err_m"] > 0.02
    glitch = fly_sil(dataclasses.replace(cfg, faults=dataclasses.replace(cfg.faults, mocap_glitch_time=1.0)),
                     controller_dir=tmp_path / "c", out=tmp_path / "glitch")  # fmt: skip
    assert glitch["nis_rejected"] >= 1 > calm["nis_rejected"] and glitch["pos_max_err_m"] < 0.01
    out = tmp_path / "cli"
    assert main(["fly", "hover", "--controller", f"c:{tmp_path / 'c'}", "--duration", "3", "--fault", "gust@1",
                 "--no-rrd", "--out", str(out)]) == 0  # fmt: skip
    meta = json.loads((out / "meta.json").read_text())
    assert meta["fault"]["label"] == "gust@1" and meta["controller"].startswith("c:")
    m = json.loads((out / "metrics.json").read_text())
    assert m["pos_max_err_m"] == pytest.approx(gusty["pos_max_err_m"], rel=1e-12)  # the same flight as the API's
