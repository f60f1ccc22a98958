"""``quadmj fly --fault SPEC``: one flight with a fault in the sweep's language, recorded, summarized and reported.

The flight must be the sweep's arm of the same spec and seed (one language, one meaning), the fault must act (the
same seed without it flies closer to the reference), and the spec must be in ``meta.json`` from its first write.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from quadmj.campaign import build_tasks, fly_config, parse_fault
from quadmj.cli import main
from quadmj.config import to_dict

# A weak rotor at 0.5 s, then a 1 m/s gust: a compound spec, written with spaces (kept in the label, as a sweep does).
SPEC = "rotor:0@0.5x0.8 & gust@1+0.5:1,0,0"
OVERRIDES = [
    "faults.rotor_index=0", "faults.rotor_start=0.5", "faults.rotor_scale=0.8",
    "faults.gust_start=1.0", "faults.gust_duration=0.5", "faults.gust_speed=[1.0, 0.0, 0.0]",
]  # fmt: skip
ARGS = ["--duration", "2", "--seed", "3", "--quiet", "--no-rrd"]


def _cli(argv: list[str]) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(argv)
    return code, out.getvalue()


@pytest.fixture(scope="module")
def faulted(tmp_path_factory) -> tuple[Path, str]:
    run = tmp_path_factory.mktemp("fault") / "run"
    code, printed = _cli(["fly", "hover", *ARGS, "--fault", SPEC, "--out", str(run)])
    assert code == 0, printed
    return run, printed


def test_the_fault_is_in_meta_json_and_in_the_summary(faulted) -> None:
    run, printed = faulted
    meta = json.loads((run / "meta.json").read_text())
    assert meta["status"] == "ok"
    assert meta["fault"] == {"spec": SPEC, "label": SPEC, "overrides": OVERRIDES, "onset_s": 0.5}
    f = meta["config"]["faults"]
    assert (f["rotor_index"], f["rotor_start"], f["rotor_scale"]) == (0, 0.5, 0.8)
    assert (f["gust_start"], f["gust_duration"], f["gust_speed"]) == (1.0, 0.5, [1.0, 0.0, 0.0])
    assert any(line.split() == ["fault", *SPEC.split()] for line in printed.splitlines()), printed
    # the filter met forces its model lacked: the summary says how long its wrench's level was raised
    m = json.loads((run / "metrics.json").read_text())
    shown = [ln.split() for ln in printed.splitlines() if ln.strip().startswith("EKF wrench level raised")]
    assert m["wrench_adapt_s"] > 0 and shown == [["EKF", "wrench", "level", "raised", f"{m['wrench_adapt_s']:.2f}",
                                                  "s"]], printed  # fmt: skip
    drift = [ln.split() for ln in printed.splitlines() if ln.strip().startswith("EKF drift level raised")]
    assert drift == ([["EKF", "drift", "level", "raised", f"{m['wrench_drift_s']:.2f}", "s"]] if m["wrench_drift_s"]
                     else []), printed  # fmt: skip


def test_the_flight_is_the_sweeps_arm_and_the_fault_acts(faulted) -> None:
    """The same spec and seed through the sweep's task and worker: the same config and bit-identical metrics."""
    run, _ = faulted
    meta = json.loads((run / "meta.json").read_text())
    metrics = json.loads((run / "metrics.json").read_text())
    faulty, clean = build_tasks("hover", [3], [parse_fault(SPEC), parse_fault("none")], overrides=["run.duration=2"])
    assert meta["config"] == json.loads(json.dumps(to_dict(faulty.cfg)))
    _, res = fly_config(faulty.cfg)
    assert res.metrics["pos_rmse_m"] == metrics["pos_rmse_m"]
    assert res.metrics["pos_max_err_m"] == metrics["pos_max_err_m"]
    # 20 % of one rotor's thrust lost and a gust: the vehicle is pushed off far beyond the calm flight's error.
    _, calm = fly_config(clean.cfg)
    assert metrics["pos_max_err_m"] > 2 * calm.metrics["pos_max_err_m"]


def test_the_report_names_the_fault(faulted, tmp_path) -> None:
    run, _ = faulted
    assert main(["report", str(run), "--out", str(tmp_path / "report")]) == 0
    md = (tmp_path / "report" / "report.md").read_text()
    assert f"**Fault:** `{SPEC}` from 0.5 s: `faults.rotor_index=0`, " in md
    assert "`faults.gust_speed=[1.0, 0.0, 0.0]`" in md


def test_fly_convex_takes_a_fault(tmp_path) -> None:
    """The plan flights take the same option: a steady wind on the minimum-snap move, in meta.json and the summary."""
    argv = ["fly", "convex", "--objective", "minsnap", "--goal", "1,0,1", "--tf", "1.5", "--quiet", "--no-rrd"]
    code, printed = _cli([*argv, "--fault", "wind:1,0,0", "--out", str(tmp_path / "r")])
    assert code == 0, printed
    meta = json.loads((tmp_path / "r" / "meta.json").read_text())
    assert meta["fault"]["overrides"] == ["faults.wind=[1.0, 0.0, 0.0]"]
    assert meta["config"]["faults"]["wind"] == [1.0, 0.0, 0.0]
    assert meta["config"]["reference"]["kind"] == "plan"  # the plan's own entries are still there
    assert any(line.split() == ["fault", "wind:1,0,0"] for line in printed.splitlines()), printed
