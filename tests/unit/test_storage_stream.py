"""quadmj.runlog.storage: the streamed log (Parquet chunks in log/) reads back exactly what was appended.

Round trip against NumPy's own npz round trip, shapes and dtypes kept (zero-width arrays too), appends that do not
match the first chunk refused, a damaged chunk named, a killed writer's temporary file ignored, old log.npz runs
still read, and a child process SIGKILLed while appending leaves every chunk it committed readable.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from quadmj.errors import RunLogError
from quadmj.runlog import RunDir, load_run, probe_run, storage
from unit.conftest_viz import write_synthetic_run

ROOT = Path(__file__).resolve().parents[2]


def _log(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A log of every kind the schema holds: (N,), (N, k), (N, 3, 3), a zero-width (N, 0), integers and booleans."""
    rng = np.random.default_rng(seed)
    nis = np.where(rng.random(n) < 0.2, rng.chisquare(3, n), np.nan)
    return {
        "t": np.arange(n) * 0.002,
        "state": rng.standard_normal((n, 17)),
        "P_pos": rng.standard_normal((n, 3, 3)),
        "meas": np.where(rng.random((n, 13)) < 0.5, np.nan, rng.standard_normal((n, 13))),
        "nis": nis,
        "nis_dof": np.where(np.isnan(nis), 0, 3).astype(np.int64),
        "dist": np.zeros((n, 0)),
        "flag": rng.random(n) < 0.1,
        "tiny": rng.standard_normal((n, 2)).astype(np.float32),
        "inf": np.where(rng.random(n) < 0.1, np.inf, -np.inf),
    }


def _npz_round_trip(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    buf.seek(0)
    with np.load(buf) as z:
        return {k: z[k] for k in z.files}


def _assert_same(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    assert list(got) == list(want)
    for k, w in want.items():
        g = got[k]
        assert g.dtype == w.dtype and g.shape == w.shape, (k, g.dtype, g.shape, w.dtype, w.shape)
        # Bit for bit: NaN payloads, signed zeros and infinities included.
        assert g.tobytes() == np.ascontiguousarray(w).tobytes(), k


def test_a_chunk_is_the_file_pa_array_writes_and_no_pandas_is_imported(tmp_path, monkeypatch) -> None:
    """The columns built from the arrays' buffers give the file ``pa.array`` gives, byte for byte, and read back as
    ``to_numpy`` reads them; in a fresh process, writing and reading a log import no pandas (``pa.array`` and
    ``to_numpy`` do: 0.2-0.4 s of the start-up of every flight that writes no recording)."""
    log = _log(777, seed=5)
    storage.write_arrays(tmp_path / "ours", log)
    monkeypatch.setattr(storage, "_column", pa.array)
    storage.write_arrays(tmp_path / "arrow", log)
    ours, arrow = storage.chunk_files(tmp_path / "ours"), storage.chunk_files(tmp_path / "arrow")
    assert len(ours) == len(arrow) == 1 and ours[0].read_bytes() == arrow[0].read_bytes()
    table = pq.read_table(ours[0])
    for name in ("t", "state", "nis_dof", "flag", "tiny"):
        col = table.column(name).chunk(0)
        col = col.flatten() if pa.types.is_fixed_size_list(col.type) else col
        want = col.to_numpy(zero_copy_only=False)
        got = storage._values(col, want.dtype)
        assert got.dtype == want.dtype and got.tobytes() == want.tobytes(), name
        assert got.flags.writeable == want.flags.writeable, name  # a view of Arrow's memory is read-only
    code = textwrap.dedent(f"""
        import sys
        import numpy as np
        from quadmj.runlog import storage
        from unit.test_storage_stream import _log
        storage.write_arrays({str(tmp_path / "fresh")!r}, _log(50))
        got = storage.read_arrays({str(tmp_path / "fresh")!r})
        print(sorted(m for m in sys.modules if m.split(".")[0] == "pandas"), len(got["t"]))
    """)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, capture_output=True, text=True, env=env,
                         timeout=300).stdout.split("]")  # fmt: skip
    assert out[0] == "[" and out[1].strip() == "50", out


@pytest.mark.parametrize("sizes", [[1000], [1, 1, 998], [333, 333, 334], [1] * 40 + [960]], ids=["one", "ones-first",
                                                                                                 "thirds", "many"])
def test_the_chunks_read_back_as_the_npz_round_trip_does(tmp_path, sizes) -> None:
    log = _log(sum(sizes))
    with storage.LogWriter(tmp_path) as w:
        r = 0
        for n in sizes:
            w.append({k: v[r : r + n] for k, v in log.items()})
            r += n
            assert w.rows == r
    assert w.chunks == len(sizes)
    got = storage.read_arrays(tmp_path)
    _assert_same(got, _npz_round_trip(log))
    assert storage.committed_rows(tmp_path) == len(log["t"])
    assert storage.array_names(tmp_path) == list(log)
    chunks = list(storage.iter_chunks(tmp_path))
    assert [len(c["t"]) for c in chunks] == sizes
    _assert_same({k: np.concatenate([c[k] for c in chunks]) for k in log}, log)


def test_the_directory_is_one_table_for_pyarrow_dataset(tmp_path) -> None:
    """Other tools read log/ as one table: the fixed-size lists hold the rows of the (N, ...) arrays, row-major."""
    import pyarrow.dataset as ds

    log = _log(700)
    storage.write_arrays(tmp_path, log, chunk_rows=250)
    table = ds.dataset(tmp_path / storage.LOG_DIR, format="parquet").to_table()
    assert table.num_rows == 700 and "dist" not in table.column_names  # zero-width: in the metadata only
    p_pos = table.column("P_pos").combine_chunks().flatten().to_numpy().reshape(700, 3, 3)
    np.testing.assert_array_equal(p_pos, log["P_pos"])
    shapes = json.loads(pq.read_schema(tmp_path / "log" / "chunk-000001.parquet").metadata[b"quadmj"])
    assert shapes["first_row"] == 250 and {"name": "P_pos", "shape": [3, 3], "dtype": "<f8"} in shapes["arrays"]


def test_iter_chunks_reads_only_the_columns_asked_for(tmp_path) -> None:
    log = _log(500)
    storage.write_arrays(tmp_path, log, chunk_rows=200)
    chunks = list(storage.iter_chunks(tmp_path, ["t", "P_pos", "dist", "absent"]))
    assert [sorted(c) for c in chunks] == [["P_pos", "dist", "t"]] * 3
    np.testing.assert_array_equal(np.concatenate([c["P_pos"] for c in chunks]), log["P_pos"])
    assert chunks[2]["dist"].shape == (100, 0)


def test_appends_that_do_not_match_the_first_chunk_are_refused(tmp_path) -> None:
    log = _log(20)
    w = storage.LogWriter(tmp_path)
    first = {k: v[:10] for k, v in log.items()}
    w.append(first)
    rest = {k: v[10:] for k, v in log.items()}
    cases = [
        ({k: v for k, v in rest.items() if k != "meas"}, r"chunk 1 lacks \['meas'\]"),
        ({**rest, "extra": rest["t"]}, r"chunk 1 adds \['extra'\]"),
        (dict(reversed(list(rest.items()))), r"chunk 1 orders its arrays differently"),
        ({**rest, "state": rest["state"][:, :16]}, r"'state' has rows of shape \(16,\), the first chunk's \(17,\)"),
        ({**rest, "nis_dof": rest["nis"]}, r"array 'nis_dof' holds float64, the first chunk's int64"),
        ({**rest, "nis": rest["nis"][:5]}, r"array 'nis' has 5 rows and array 't' 10"),
        ({k: v[:0] for k, v in rest.items()}, r"a chunk of 0 rows"),
        ({**rest, "t": np.float64(1.0)}, r"array 't' is a scalar"),
        ({**rest, "t": rest["t"].astype(complex)}, r"array 't' holds complex128, not real numbers"),
    ]
    for rows, message in cases:
        with pytest.raises(RunLogError, match=message):
            w.append(rows)
    assert w.rows == 10 and storage.committed_rows(tmp_path) == 10  # nothing refused was written
    w.append({**rest, "nis_dof": rest["nis_dof"].astype(np.int8)})  # a safe cast is taken
    w.close()
    w.close()  # idempotent
    with pytest.raises(RunLogError, match="the log writer is closed"):
        w.append(rest)
    got = storage.read_arrays(tmp_path)
    assert got["nis_dof"].dtype == np.int64 and len(got["t"]) == 20
    with pytest.raises(RunLogError, match="holds a log already"):
        storage.LogWriter(tmp_path)


def test_the_run_directory_checks_the_first_chunk_against_the_schema(tmp_path) -> None:
    src = write_synthetic_run(tmp_path / "src", n=30)
    log = storage.read_arrays(src)
    rd = RunDir.at(tmp_path / "w")
    rd.write_meta({"nq": 7, "nv": 6, "na": 4, "qpos_adr": 0})
    w = rd.open_log()
    with pytest.raises(RunLogError, match=r"w/log: array 'ctrl' has shape \(10, 3\), expected \(N, nu=4\)"):
        w.append({**{k: v[:10] for k, v in log.items()}, "ctrl": log["ctrl"][:10, :3]})
    assert not rd.has_log
    w.append({k: v[:10] for k, v in log.items()})
    assert rd.has_log
    with pytest.raises(RunLogError, match=r"array 'est' has rows of shape \(16,\)"):  # the writer's own check
        w.append({**{k: v[10:] for k, v in log.items()}, "est": log["est"][10:, :16]})
    w.append({k: v[10:] for k, v in log.items()})
    w.close()
    assert load_run(rd.path).n == 30


def test_write_log_writes_chunks_of_at_most_5000_rows(tmp_path) -> None:
    log = _log(12_001)
    rd = RunDir(tmp_path)
    storage.write_arrays(rd.path, log)
    files = storage.chunk_files(rd.path)
    assert [pq.read_metadata(f).num_rows for f in files] == [5000, 5000, 2001]
    assert [f.name for f in files] == ["chunk-000000.parquet", "chunk-000001.parquet", "chunk-000002.parquet"]


def test_a_damaged_chunk_is_named(tmp_path) -> None:
    log = _log(900)
    storage.write_arrays(tmp_path, log, chunk_rows=300)
    path = tmp_path / "log" / "chunk-000001.parquet"
    good = path.read_bytes()
    # One byte flipped inside the data: the page checksum catches it (no silently wrong number).
    flipped = bytearray(good)
    flipped[len(good) // 3] ^= 0xFF
    path.write_bytes(bytes(flipped))
    with pytest.raises(RunLogError, match=r"log/chunk-000001\.parquet: truncated or corrupt \(OSError: .*CRC"):
        storage.read_arrays(tmp_path)
    # The footers are intact: the cheap count reads them only.
    assert storage.committed_rows(tmp_path) == 900
    # Cut short, as a copy interrupted or a full disk leaves it.
    path.write_bytes(good[: len(good) // 2])
    for read in (storage.read_arrays, lambda d: list(storage.iter_chunks(d)), storage.committed_rows):
        with pytest.raises(RunLogError, match=r"log/chunk-000001\.parquet: truncated or corrupt"):
            read(tmp_path)
    # A chunk deleted between two others.
    path.unlink()
    with pytest.raises(RunLogError, match=r"chunk-000001\.parquet is missing \(the chunks after it, from chunk-000002"):
        storage.read_arrays(tmp_path)
    # Another chunk's content under its name: other arrays than the first chunk's.
    pq.write_table(pq.read_table(tmp_path / "log" / "chunk-000002.parquet").drop_columns(["meas"]), path)
    with pytest.raises(RunLogError, match=r"chunk-000001\.parquet: the metadata declares array 'meas', which has no"):
        storage.read_arrays(tmp_path)
    # A Parquet file that quadmj did not write.
    pq.write_table(pa.table({"t": np.arange(3.0)}), path)
    with pytest.raises(RunLogError, match=r"chunk-000001\.parquet: not a chunk of a quadmj log"):
        storage.read_arrays(tmp_path)


def test_a_killed_writers_temporary_files_are_ignored(tmp_path) -> None:
    log = _log(400)
    storage.write_arrays(tmp_path, log, chunk_rows=200)
    import pyarrow.dataset as ds

    d = tmp_path / "log"
    (d / ".chunk-000002.parquet.tmp").write_bytes(b"PAR1 half a chunk")  # what a SIGKILL mid-write leaves
    assert ds.dataset(d, format="parquet").count_rows() == 400  # hidden: other tools skip it too
    (d / "chunk-000002.parquet.tmp").write_bytes(b"PAR1")  # any other name but chunk-NNNNNN.parquet is not a chunk
    assert storage.committed_rows(tmp_path) == 400
    _assert_same(storage.read_arrays(tmp_path), log)
    assert len(storage.chunk_files(tmp_path)) == 2 and len(list(storage.iter_chunks(tmp_path))) == 2


def test_an_old_npz_run_is_still_read(tmp_path) -> None:
    """Runs written before the streamed log hold one log.npz: every reader reads it, nothing writes it."""
    src = write_synthetic_run(tmp_path / "new", n=250)
    old = tmp_path / "old"
    old.mkdir()
    for f in ("meta.json", "metrics.json"):
        shutil.copy(src / f, old / f)
    log = storage.read_arrays(src)
    with open(old / "log.npz", "wb") as f:
        np.savez(f, **log)
    assert storage.exists(old) and storage.log_path(old) == old / "log.npz"
    _assert_same(storage.read_arrays(old), log)
    assert storage.committed_rows(old) == 250 and storage.array_names(old) == list(log)
    chunks = list(storage.iter_chunks(old, ["t", "state"]))
    assert len(chunks) == 1 and sorted(chunks[0]) == ["state", "t"]
    run = load_run(old)
    assert run.n == 250 and probe_run(old) is None
    np.testing.assert_array_equal(run.state, load_run(src).state)
    assert load_run(old, max_rows=100).n == 84  # every 3rd step, the last (249) among them
    (old / "log.npz").write_bytes((old / "log.npz").read_bytes()[:1000])
    with pytest.raises(RunLogError, match=r"old/log\.npz: truncated or corrupt"):
        load_run(old)


def test_load_run_strided_keeps_every_kth_step_and_the_last(tmp_path) -> None:
    rd = write_synthetic_run(tmp_path / "r", n=1234)
    full = load_run(rd)
    run = load_run(rd, max_rows=100)
    idx = np.r_[np.arange(0, 1234, 13), 1233]  # k = ceil(1234 / 100) = 13
    assert run.n == len(idx) and run.n_logged == 1234 and run.dims["N"] == run.n
    for k in full.log:
        np.testing.assert_array_equal(run.log[k], full.log[k][idx])
    assert load_run(rd, max_rows=5000).n == 1234 and load_run(rd, max_rows=5000).n_logged == 1234


def test_appending_a_chunk_costs_milliseconds(tmp_path) -> None:
    """2500 steps of ~130 float64 in 21 arrays: about 8 ms on the 2-core CI machine (3 us per step); bound 10x."""
    rng = np.random.default_rng(0)
    widths = {"t": 0, "state": 17, "est": 17, "P_diag": 16, "P_pos": (3, 3), "ref": 17, "u_ref": 4, "ctrl": 4,
              "thrust": 4, "meas": 13, "nis": 0, "nis_dof": 0, "nees": 0, "rejected": 0, "dist": 6, "P_dist": 6,
              "imu_bias": 6, "P_imu_bias": 6, "power": 0, "energy": 0, "step_us": 0}  # fmt: skip
    chunk = {k: rng.standard_normal((2500, *np.atleast_1d(w))) if w else rng.standard_normal(2500)
             for k, w in widths.items()}  # fmt: skip
    w = storage.LogWriter(tmp_path)
    times = []
    for _ in range(12):
        t0 = time.perf_counter()
        w.append(chunk)
        times.append(time.perf_counter() - t0)
    assert np.median(times[2:]) < 0.08, times


def test_iter_chunks_holds_one_chunk_in_memory(tmp_path) -> None:
    """A 240 MB log iterated holds a few 3 MB chunks at its peak; read whole, the log: the reader's own allocations.

    Measured in a fresh process, as what the reader allocates: Arrow's memory pool (its peak: the Parquet pages and
    the columns, which the arrays share) plus what tracemalloc sees (Python objects and NumPy arrays). Not the
    process's RSS: that also holds pandas, which pyarrow imports on the first ``to_numpy`` (~27 MB), the libraries'
    code pages (~21 MB) and what the allocators keep for their threads, which under a loaded machine (the suite on
    both cores) varied from 77 to 115 MB for the same iteration, against the 80 MB bound this test had.
    """
    n, per = 200_000, 150
    code = textwrap.dedent(f"""
        import numpy as np
        from quadmj.runlog import storage
        w = storage.LogWriter({str(tmp_path)!r})
        rng = np.random.default_rng(0)
        block = rng.standard_normal((2500, {per - 1}))
        for i in range({n} // 2500):
            w.append({{"t": np.arange(i * 2500, (i + 1) * 2500) * 0.002, "x": block}})
    """)
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, timeout=300)
    probe = textwrap.dedent(f"""
        import sys
        import tracemalloc
        import pyarrow as pa
        from quadmj.runlog import storage

        next(storage.iter_chunks({str(tmp_path)!r}))  # the imports of a first read, before the count
        tracemalloc.start()
        base = tracemalloc.get_traced_memory()[0]
        if sys.argv[1] == "iter":
            rows = sum(len(c["t"]) for c in storage.iter_chunks({str(tmp_path)!r}))
        else:
            rows = len(storage.read_arrays({str(tmp_path)!r})["t"])
        print(rows, tracemalloc.get_traced_memory()[1] - base, pa.default_memory_pool().max_memory())
    """)
    held = {}
    for mode in ("iter", "whole"):
        out = subprocess.run([sys.executable, "-c", probe, mode], check=True, cwd=ROOT, capture_output=True,
                             text=True, timeout=300).stdout.split()  # fmt: skip
        assert int(out[0]) == n
        traced, arrow = int(out[1]), int(out[2])
        assert arrow > 0, out  # the pool counts (a pool that did not would hide a log held in Arrow buffers)
        held[mode] = traced + arrow  # each peak on its own: an upper bound of the two at one instant
    log_bytes, chunk_bytes = n * per * 8, 2500 * per * 8
    assert held["whole"] > 0.9 * log_bytes, held  # the test can see a whole log being held
    # Measured 13.4 MB (Arrow's, 4.5 chunks: the chunk read, the one the caller holds) + 0.04 MB traced, on any load
    # and with any of Arrow's pools (mimalloc, jemalloc, system); a log's worth would be 80 chunks.
    assert held["iter"] < 10 * chunk_bytes, held


_KILLED_WRITER = """
import sys
import numpy as np
from quadmj.runlog import storage

w = storage.LogWriter(sys.argv[1])
i = 0
while True:  # until killed
    n = 1 + (i * 7919) % 3000
    r0 = w.rows
    w.append({"t": np.arange(r0, r0 + n) * 0.002, "state": np.full((n, 17), float(i)),
              "P_pos": np.broadcast_to(np.arange(9.0).reshape(3, 3) + i, (n, 3, 3)), "k": np.full(n, i, np.int64)})
    i += 1
"""


def test_a_writer_killed_with_sigkill_leaves_every_committed_chunk_readable(tmp_path) -> None:
    """SIGKILL at an arbitrary instant: every chunk file present is whole and holds exactly what was appended."""
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(tmp_path)], cwd=ROOT)
    try:
        t_end = time.monotonic() + 120
        while len(storage.chunk_files(tmp_path)) < 40 and time.monotonic() < t_end:
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(30)
    assert proc.returncode == -signal.SIGKILL
    files = storage.chunk_files(tmp_path)
    assert len(files) >= 40
    r0 = 0
    for i, chunk in enumerate(storage.iter_chunks(tmp_path)):
        n = 1 + (i * 7919) % 3000
        assert len(chunk["t"]) == n
        np.testing.assert_array_equal(chunk["t"], np.arange(r0, r0 + n) * 0.002)
        np.testing.assert_array_equal(chunk["state"], np.full((n, 17), float(i)))
        np.testing.assert_array_equal(chunk["P_pos"], np.broadcast_to(np.arange(9.0).reshape(3, 3) + i, (n, 3, 3)))
        assert chunk["k"].dtype == np.int64 and (chunk["k"] == i).all()
        r0 += n
    assert storage.committed_rows(tmp_path) == r0 == len(storage.read_arrays(tmp_path)["t"])
