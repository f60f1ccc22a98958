"""``quadmj plan --codegen DIR``: C sources that build with cmake + gcc here and solve the plan's own instance.

The generated example prints QOCO's status, the scaled objective and the losslessness gap it computes in C; it
must agree with Clarabel on the same instance (1e-6 relative) and exit 0.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from quadmj import cli

pytest.importorskip("cvxpygen")

# cmake comes with cvxpygen's dependencies (a PyPI wheel beside this interpreter) when the system has none.
CMAKE = shutil.which("cmake") or str(Path(sys.executable).with_name("cmake"))
FLIGHT = ["--mass", "0.65", "--thrust-max", "12.6", "--thrust-min", "4.46"]
CASE = ["plan", "--start=0,0,1", "--goal=4,2,1.5", "--tf", "2.5", "--nodes", "20", *FLIGHT]


@pytest.fixture
def plan_cli(monkeypatch):
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("quadmj.cli.plan",))
    return cli.main


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (lambda d: (d / "f").write_text("x") and d / "f", "exists and is a file"),
        (lambda d: (d / "full").mkdir() or (d / "full" / "a").write_text("x") and d / "full", "not empty"),
        (lambda d: (d / "f").write_text("x") and d / "f" / "sub", "is not a directory"),
    ],
)
def test_a_bad_codegen_dir_is_one_line_and_exit_2_before_the_solve(plan_cli, tmp_path, capsys, make, words):
    where = make(tmp_path)
    out = tmp_path / "p.json"
    code = plan_cli([*CASE, "--out", str(out), "--codegen", str(where)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("quadmj: error: --codegen") and words in err
    assert not out.exists()


def test_codegen_refuses_keep_out_zones_and_seed_fuel(plan_cli, tmp_path, capsys):
    for extra, words in ((["--obstacle", "sphere:2,1,1,0.3"], "SCvx"), (["--objective", "seed-fuel"], "seed-fuel")):
        code = plan_cli([*CASE, *extra, "--out", str(tmp_path / "p.json"), "--codegen", str(tmp_path / "c")])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and words in err
    assert not (tmp_path / "c").exists()


@pytest.mark.skipif(not Path(CMAKE).exists() or shutil.which("gcc") is None, reason="needs cmake and gcc")
def test_generated_code_builds_and_solves_the_same_instance(plan_cli, tmp_path, capsys):
    gen = tmp_path / "gen"
    code = plan_cli([*CASE, "--out", str(tmp_path / "p.json"), "--codegen", str(gen)])
    assert code == 0
    assert "codegen: C sources of the 20-interval energy" in capsys.readouterr().out
    readme = (gen / "README.md").read_text()
    for name in ("r0", "v0", "u0", "rf", "vf", "dt", "dt2_sixth"):
        assert f"| `{name}` |" in readme
    want = float(readme.split("the scaled objective ")[1].split(")")[0])
    build = tmp_path / "build"
    env = {**os.environ, "CC": shutil.which("gcc")}
    subprocess.run([CMAKE, "-S", str(gen / "c"), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release"], check=True,
                   capture_output=True, env=env)  # fmt: skip
    subprocess.run([CMAKE, "--build", str(build), "--target", "quadmj_example", "-j2"], check=True,
                   capture_output=True, env=env)  # fmt: skip
    run = subprocess.run([str(build / "quadmj_example")], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout
    got = dict(line.split(" ", 1) for line in run.stdout.splitlines())
    assert got["status"].startswith("1 ")
    assert abs(float(got["objective"]) - want) <= 1e-6 * abs(want)
    # The plan JSON is written as without --codegen.
    assert json.loads((tmp_path / "p.json").read_text())["objective"] == "energy"
