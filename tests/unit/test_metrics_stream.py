"""quadmj.metrics: the streamed accumulator gives the whole-log metrics for any split of the log into chunks.

The oracle is the whole-log NumPy implementation the accumulator replaced (tests/oracles/metrics_numpy.py). Random
splits include 1-row chunks; logs include a diverged flight's NaN and inf rows, a flight shorter than the settle
time (the whole-flight window) and a reference that passes through zero (the relative error's threshold).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from oracles.metrics_numpy import compute_metrics as oracle

from quadmj.errors import RunLogError
from quadmj.metrics import METRICS_ARRAYS, MetricsAccumulator, _frontier, compute_metrics
from quadmj.runlog import RunDir, load_run, metrics_from_run
from unit.conftest_viz import write_synthetic_run

RTOL = 1e-12


def _log(n: int, rng: np.random.Generator, ns: int = 17, dt: float = 0.002) -> dict[str, np.ndarray]:
    """A flight-like log: a helix reference through x = 0 and y = 0, errors of a few mm, NIS every 5th step."""
    t = np.arange(n) * dt
    ref = np.zeros((n, ns))
    ref[:, :3] = np.column_stack([np.cos(0.6 * t), np.sin(0.6 * t), 1.0 + 0.05 * t])
    state = ref + 0.003 * rng.standard_normal((n, ns))
    est = state + 0.001 * rng.standard_normal((n, ns))
    nis = np.full(n, np.nan)
    nis[::5] = rng.chisquare(3, len(nis[::5]))
    power = 40.0 + rng.random(n)
    return {
        "t": t, "state": state, "est": est, "ref": ref, "nees": rng.chisquare(16, n), "nis": nis,
        "nis_dof": np.where(np.isnan(nis), 0, 3), "rejected": (rng.random(n) < 0.01).astype(float),
        "energy": np.cumsum(power) * dt, "power": power, "ctrl": 1.6 + 0.1 * rng.random((n, 4)),
        "u_ref": np.full((n, 4), 1.594),
    }  # fmt: skip


def _assert_equal_metrics(got: dict, want: dict) -> None:
    assert list(got) == list(want)  # same keys, same order (metrics.json reads the same)
    for k, w in want.items():
        g = got[k]
        if isinstance(w, list):
            assert len(g) == len(w), k
            for a, b in zip(g, w, strict=True):
                assert (a is None) == (b is None), (k, g, w)
                if b is not None:
                    assert a == pytest.approx(b, rel=RTOL, nan_ok=True) or (np.isinf(a) and a == b), (k, g, w)
        elif isinstance(w, float):
            assert g == pytest.approx(w, rel=RTOL, nan_ok=True) or (np.isinf(g) and g == w), (k, g, w)
        else:
            assert g == w and type(g) is type(w), (k, g, w)


def _split(n: int, rng: np.random.Generator, ones: bool = False) -> list[tuple[int, int]]:
    if ones:
        return [(i, i + 1) for i in range(n)]
    cuts = np.sort(rng.choice(np.arange(1, n), size=min(n - 1, int(rng.integers(0, 40))), replace=False))
    edges = np.r_[0, cuts, n]
    return list(zip(edges[:-1], edges[1:], strict=True))


def _streamed(log, splits, settle: float, radius: float | None = 1.0, wall: float = 2.0) -> dict:
    acc = MetricsAccumulator(0, 16, settle, radius)
    for a, b in splits:
        acc.add({k: v[a:b] for k, v in log.items()})
    assert acc.steps == len(log["t"])
    return acc.result(wall, "ok")


def _diverged(log: dict, rng: np.random.Generator) -> dict:
    """The state turns NaN in the last third and an axis of the estimate blows up to inf before it."""
    n = len(log["t"])
    out = {k: v.copy() for k, v in log.items()}
    out["state"][2 * n // 3 :] = np.nan
    out["est"][n // 2 :, 1] = np.inf
    out["nees"][2 * n // 3 :] = np.nan
    out["ctrl"][-3:] = 1e200  # squares overflow to inf
    return out


@pytest.mark.parametrize("seed", range(12))
def test_random_chunk_splits_give_the_whole_log_metrics(seed) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 4000))
    log = _log(n, rng)
    if seed % 3 == 1:
        log = _diverged(log, rng)
    settle = float(rng.choice([0.0, 0.5 * n * 0.002, 5.0]))
    want = oracle(log, 0, 16, settle, 2.0, "ok", 1.0)
    _assert_equal_metrics(_streamed(log, _split(n, rng), settle), want)
    _assert_equal_metrics(compute_metrics(log, 0, 16, settle, 2.0, "ok", 1.0), want)


@pytest.mark.parametrize("case", ["plain", "diverged", "shorter-than-settle"])
def test_one_row_chunks_give_the_whole_log_metrics(case) -> None:
    rng = np.random.default_rng(7)
    log = _log(1500, rng)
    settle = 1.0
    if case == "diverged":
        log = _diverged(log, rng)
    if case == "shorter-than-settle":
        settle = 100.0
    want = oracle(log, 0, 16, settle, 2.0, "ok", None)
    got = _streamed(log, _split(1500, rng, ones=True), settle, radius=None)
    _assert_equal_metrics(got, want)
    if case == "shorter-than-settle":
        assert got["stats_window"].startswith("whole flight: run.settle_time = 100 s") and got["stats_from_s"] == 0.0
    else:
        assert got["stats_window"] == "after settle" and got["stats_from_s"] == pytest.approx(1.0)
    if case == "diverged":
        assert np.isnan(got["pos_rmse_m"]) and got["control_effort_N2s"] == np.inf


def test_the_settle_time_falling_inside_a_chunk_and_short_logs() -> None:
    rng = np.random.default_rng(3)
    log = _log(1000, rng)
    settle = 0.9991  # between steps 499 and 500
    want = oracle(log, 0, 16, settle, 2.0, "ok", None)
    _assert_equal_metrics(_streamed(log, [(0, 300), (300, 700), (700, 1000)], settle, None), want)
    for n in (0, 1, 2):  # a flight that failed at its first steps
        short = {k: v[:n] for k, v in log.items()}
        _assert_equal_metrics(_streamed(short, [(0, n)] if n else [], 0.0, None), oracle(short, 0, 16, 0.0, 2.0,
                                                                                         "ok", None))  # fmt: skip


def test_the_relative_error_threshold_is_the_whole_flights() -> None:
    """The threshold 0.1 x max |p_ref| per axis is known only at the end: a later, larger reference raises it.

    Early rows whose reference is small count while the largest reference seen is small, and must stop counting
    once a chunk with a reference ten times larger arrives; the frontier keeps the pairs that decide it.
    """
    rng = np.random.default_rng(11)
    log = _log(3000, rng)
    log["ref"][:, 0] = np.r_[np.linspace(0.01, 0.2, 1500), np.linspace(0.2, 2.0, 1500)]
    log["state"][:, 0] = log["ref"][:, 0] + 0.003 * rng.standard_normal(3000)
    log["ref"][:, 2] = 0.0  # an axis never commanded: no relative error
    log["state"][:, 2] = 0.001 * rng.standard_normal(3000)
    want = oracle(log, 0, 16, 0.0, 2.0, "ok", None)
    assert want["rel_err_max_axis"][2] is None
    got = _streamed(log, _split(3000, rng), 0.0, None)
    _assert_equal_metrics(got, want)
    # Against the threshold of the first half only, the answer differs: the test can tell the two apart.
    half = {k: v[:1500] for k, v in log.items()}
    assert oracle(half, 0, 16, 0.0, 2.0, "ok", None)["rel_err_max_axis"][0] != want["rel_err_max_axis"][0]


def test_the_frontier_answers_every_threshold_as_all_the_pairs_do() -> None:
    rng = np.random.default_rng(5)
    a = rng.random(5000)
    r = rng.random(5000) / np.maximum(a, 0.01)  # ratios grow as the reference shrinks: a long frontier
    r[::97] = np.inf
    fa, fr = _frontier(a, r)
    assert len(fa) < len(a) and np.all(np.diff(fa) < 0) and np.all(np.diff(fr) > 0)
    for thr in np.r_[np.linspace(0, 1, 101), np.sort(a)[::50]]:
        above = a > thr
        want = np.max(r[above]) if above.any() else None
        got = np.max(fr[fa > thr]) if (fa > thr).any() else None
        assert got == want, thr


def test_a_chunk_lacking_an_array_is_refused() -> None:
    log = _log(10, np.random.default_rng(0))
    del log["u_ref"]
    with pytest.raises(RunLogError, match=r"the metrics need the log arrays \['u_ref'\]"):
        MetricsAccumulator(0, 16, 0.0).add(log)
    assert "u_ref" in METRICS_ARRAYS


def test_metrics_from_run_recomputes_metrics_json_from_the_chunks(tmp_path) -> None:
    rd = write_synthetic_run(tmp_path / "r", n=12_345)  # written in chunks of 5000 rows
    meta = json.loads((rd / "meta.json").read_text())
    meta["config"]["run"] = {"settle_time": 2.0}
    (rd / "meta.json").write_text(json.dumps(meta))
    (rd / "metrics.json").unlink()
    got = metrics_from_run(rd)
    run = load_run(rd)
    want = compute_metrics(dict(run.log), 0, 16, 2.0, 0.0, "running", 1.0)
    assert got.pop("recomputed") == "from the log's chunks, the run's metrics.json being absent"
    assert got.pop("wall_time_s") is None and got.pop("rtf") is None
    want.pop("wall_time_s"), want.pop("rtf")
    _assert_equal_metrics(got, want)
    assert got["stats_from_s"] == pytest.approx(2.0) and got["status"] == "running"
    assert not (rd / "metrics.json").exists()


def test_metrics_from_run_checks_the_log_against_the_schema(tmp_path) -> None:
    src = write_synthetic_run(tmp_path / "src", n=50)
    from quadmj.runlog import storage

    log = storage.read_arrays(src)
    rd = RunDir.at(tmp_path / "bad")
    rd.write_meta({"nq": 7, "nv": 6, "na": 4, "qpos_adr": 0})
    storage.write_arrays(rd.path, {**log, "state": log["state"][:, :12]})  # past the writer's check
    with pytest.raises(RunLogError, match=r"bad/meta\.json: nq \+ nv \+ na = 17 does not match the log's 12"):
        metrics_from_run(rd.path)
