"""The installable package: a wheel holds every airframe and scenario and flies from any directory.

Its first flight, in a scratch numba cache, also shows the compiled loop cached on disk after it (one compile
for both tests).

Offline by construction: the wheel is built from a copy of the tree with the project's own setuptools
(``--no-build-isolation --no-index``), and the fresh virtual environment gets the project's dependencies
through a ``.pth`` line naming this environment's ``site-packages`` (``.pth`` files inside that directory,
such as the editable install's finder, are not processed from there, so the only ``quadmj`` the new
environment can import is the installed wheel's; the test checks that).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import time
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# What the build reads: the package sources, the top-level airframes the build maps into quadmj/assets.
TREE = ("pyproject.toml", "README.md", "quadmj", "viz", "assets")


def _copy_tree(dst: Path) -> None:
    for name in TREE:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc"))
        else:
            shutil.copy2(src, dst / name)


def _run(cmd: list[str], cwd: Path, env: dict | None = None, timeout: float = 300.0) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))} exited {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    return r


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """Build the wheel from a copy of the working tree (the build writes build/ and egg-info beside it)."""
    src = tmp_path_factory.mktemp("src")
    _copy_tree(src)
    dist = tmp_path_factory.mktemp("dist")
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "--no-index",
          "-w", str(dist), str(src)], cwd=src)  # fmt: skip
    wheels = sorted(dist.glob("quadmj-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """A fresh venv holding only the wheel; the dependencies come from this environment by a .pth line."""
    venv = tmp_path_factory.mktemp("venv")
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=venv)
    py = venv / "bin" / "python"
    purelib = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=venv)
                   .stdout.strip())  # fmt: skip
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", "--no-index", str(wheel)],
         cwd=venv)  # fmt: skip
    # After the install: pip must not see this environment's (editable) quadmj as one to replace.
    (purelib / "quadmj_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return venv


def _env(tmp: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "QUADMJ_", "VIRTUAL_ENV"))}
    # A fresh install compiles the loop once (~1 min on 2 cores): its cache goes to a scratch directory,
    # not into the installed package.
    env["NUMBA_CACHE_DIR"] = str(tmp / "numba")
    return env


def test_wheel_holds_every_module_airframe_and_scenario(wheel) -> None:
    """Every .py of quadmj/ and viz/, every MJCF of assets/ and every scenario TOML is in the wheel."""
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {f"quadmj/assets/{p.name}" for p in (ROOT / "assets").glob("*.xml")}
    expected |= {f"quadmj/scenarios/{p.name}" for p in (ROOT / "quadmj" / "scenarios").glob("*.toml")}
    # viz/ installs as quadmj/viz (mapped in pyproject.toml)
    for pkg, dest in (("quadmj", ""), ("viz", "quadmj/")):
        found = (f for f in (ROOT / pkg).rglob("*.py") if "__pycache__" not in f.parts)
        expected |= {dest + f.relative_to(ROOT).as_posix() for f in found}
    assert "quadmj/viz/viser_app.py" in expected
    shipped = {"scene.xml", "quad.xml", "x250.xml", "x250_scene.xml", "cf2.xml", "cf2_scene.xml"}
    assert {f"quadmj/assets/{n}" for n in shipped} <= expected
    assert "quadmj/scenarios/helix-cf2.toml" in expected
    missing = sorted(expected - names)
    assert not missing, f"not in the wheel: {missing}"
    # Nothing lands at the top level of site-packages besides quadmj and the metadata (no generic `viz`).
    tops = {n.split("/")[0] for n in names}
    assert tops == {"quadmj", wheel.name.split("-py3")[0] + ".dist-info"}, tops


@pytest.fixture(scope="module")
def first_flight(installed, tmp_path_factory) -> dict:
    """The installed wheel's first flight (a 1 s hover from another directory), numba's cache probed around it.

    In a scratch ``NUMBA_CACHE_DIR`` the flight compiles the loop (1-2 min on 2 idle cores, many more on busy
    ones): one compile for the two tests that need a first flight, the install's
    (:func:`test_installed_wheel_reports_and_flies_from_another_directory`) and the cache's
    (:func:`test_the_compiled_loop_is_cached_on_disk_after_a_flight`). ``cache_ready`` is asked in a fresh process
    before the flight and in another after it.
    """
    tmp = tmp_path_factory.mktemp("first_flight")
    env = _env(tmp)
    work = tmp / "elsewhere"
    work.mkdir()
    probe = [str(installed / "bin" / "python"), "-c", "from quadmj.flight import loop; print(loop.cache_ready())"]
    before = _run(probe, cwd=work, env=env).stdout.strip()
    indexes_before = sorted(p.name for p in (tmp / "numba").rglob("*.nbi"))
    out = tmp / "run"
    t0 = time.perf_counter()
    _run([str(installed / "bin" / "quadmj"), "fly", "hover", "--duration", "1", "--quiet", "--out", str(out)],
         cwd=work, env=env, timeout=1800)  # fmt: skip
    wall = time.perf_counter() - t0
    after = _run(probe, cwd=work, env=env).stdout.strip()
    return {"before": before, "indexes_before": indexes_before, "after": after, "out": out, "wall": wall,
            "work": work, "env": env, "cache": tmp / "numba"}  # fmt: skip


def test_installed_wheel_reports_and_flies_from_another_directory(installed, first_flight) -> None:
    """``quadmj info --json`` and a 1 s hover from a directory that is not the repository's."""
    exe = installed / "bin" / "quadmj"
    py = installed / "bin" / "python"
    env, work = first_flight["env"], first_flight["work"]
    where = _run([str(py), "-c", "import quadmj, quadmj.airframes as a; print(quadmj.__file__); print(a.assets_dir())"],
                 cwd=work, env=env).stdout.split()  # fmt: skip
    # The installed copy, not the source tree's, and its airframes are the packaged ones.
    assert Path(where[0]).is_relative_to(installed), where
    assert Path(where[1]) == Path(where[0]).parent / "assets", where
    # The viewers install as quadmj.viz, inside the installed package; no top-level `viz` is importable.
    code = "import importlib.util, quadmj.viz.viser_app as v; print(v.__file__); print(importlib.util.find_spec('viz'))"
    viz = _run([str(py), "-c", code], cwd=work, env=env).stdout.split()
    assert Path(viz[0]) == Path(where[0]).parent / "viz" / "viser_app.py", viz
    assert viz[1] == "None", viz

    for model, mass in (("os4", 0.65), ("x250", 0.80), ("cf2", 0.027)):
        desc = json.loads(_run([str(exe), "info", "--model", model, "--json"], cwd=work, env=env).stdout)
        assert Path(desc["source"]).is_relative_to(installed), desc["source"]
        assert desc["mass_kg"] == pytest.approx(mass, rel=1e-9)  # the MJCF's mass, read from the packaged file
        assert desc["controllable"] is True

    out = first_flight["out"]  # `quadmj fly hover --duration 1 --quiet --out run` from `work`
    for f in ("meta.json", "log/chunk-000000.parquet", "metrics.json", "flight.rrd"):
        assert (out / f).is_file(), f
    metrics = json.loads((out / "metrics.json").read_text())
    meta = json.loads((out / "meta.json").read_text())
    assert metrics["status"] == "ok"
    # A 1 s hover from the trim: the realistic LQG holds the set point to the mocap noise's order (3.5 mm).
    assert metrics["pos_rmse_m"] < 0.01
    assert Path(meta["model"]).is_relative_to(installed), meta["model"]  # flew the packaged airframe
    assert meta["versions"]["quadmj"] == "0.1.0"  # the installed distribution's metadata
    # No run output written into the installed package (site-packages) or the working directory.
    assert not list(installed.rglob("runs"))
    assert not (work / "runs").exists()
    print(f"installed flight wall time {first_flight['wall']:.1f} s (includes the numba compile of a fresh install)")


@pytest.mark.slow
def test_the_compiled_loop_is_cached_on_disk_after_a_flight(first_flight) -> None:
    """After one flight numba's cache holds the loop, so the CLI's one-line 'compiling' notice is not shown again.

    In a scratch ``NUMBA_CACHE_DIR`` (so no earlier flight of the suite can have filled it): a fresh process says
    not cached, a process that flies compiles and writes it, and a third fresh process says cached. The flight is
    the installed wheel's first one (:func:`first_flight`: the fresh install this check is for), which the test
    of the install shares. Shown to fail: a one-off run with a ``sitecustomize`` that makes ``numba.njit`` drop
    ``cache=True`` (no cache to read: ``cache_ready`` answers its fallback, True, before any flight).
    """
    assert first_flight["before"] == "False"  # an empty cache
    assert not first_flight["indexes_before"], first_flight["indexes_before"]
    assert json.loads((first_flight["out"] / "metrics.json").read_text())["status"] == "ok"
    assert any(first_flight["cache"].rglob("loop.fly_chunk-*.nbi"))  # the loop's index, in the scratch folder
    assert first_flight["after"] == "True"
