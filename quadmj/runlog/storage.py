"""How a run's log arrays lie on disk: Parquet chunks in ``log/``, committed one whole file at a time.

The only module that knows the format. The writer and the reader of :mod:`quadmj.runlog` go through
:class:`LogWriter`, :func:`read_arrays`, :func:`iter_chunks`, :func:`array_names`, :func:`committed_rows`
and :func:`exists`.

Layout
------
``<run>/log/chunk-000000.parquet``, ``chunk-000001.parquet``, … : one file per chunk of control steps handed
to :meth:`LogWriter.append`, each file one Parquet row group. A chunk is written to a hidden temporary name
(``.chunk-000001.parquet.tmp``) and renamed over its final name (``os.replace``), so a reader sees every chunk
whole or not at all: a flight killed at any instant (SIGKILL included) leaves every chunk it finished
readable, and at most one stray ``.tmp`` that every reader ignores. No chunk is ``fsync``-ed (a rename is
atomic for other processes without it; a power cut may lose the chunks of the last seconds).

Columns: a per-step array of shape (N,) is a plain column of its dtype; one of shape (N, d1, d2, …) is a
``fixed_size_list<d1·d2·…>`` column of that dtype, row-major. The trailing shape and dtype of every array,
in order, are in the Parquet schema's key-value metadata under ``quadmj`` (JSON: ``{"format":
"quadmj-log", "version": 1, "chunk": i, "first_row": r, "arrays": [{"name", "shape", "dtype"}, …]}``), so
the reader reshapes exactly. An array with no column (a trailing size 0, e.g. ``dist`` (N, 0) of a
filter without disturbance states) is in the metadata only. Dtypes are kept (float64 for nearly
everything; integers and booleans stay so), in native byte order. Compression: snappy, no dictionary
(floats do not repeat), statistics on ``t`` only (so a query engine can skip chunks by time), a CRC of
every page (verified on read: a damaged byte is an error naming the file, not a wrong number).

Why Parquet
-----------
It is already a dependency (pyarrow, for the sweep's ``results.parquet``); the directory reads as one table
in pyarrow.dataset, pandas, polars or duckdb (``pd.read_parquet("run/log")``,
``duckdb.sql("from 'run/log/*.parquet'")``); it is columnar, so a reader takes only the columns it needs; and
one file per chunk makes each chunk atomic. One HDF5 file, or a single Parquet file growing for the whole
flight, would be unreadable after a SIGKILL: Parquet writes its footer (the index of every row group) at
close, and an HDF5 file's own structures are not consistent between flushes.

Old runs
--------
Runs written before the streamed log hold one NumPy ``log.npz``; every reader here still reads it (as one
chunk). New runs never write it. A run directory holding both is read from ``log/``.

Growth
------
Writing keeps one chunk in memory (the caller's) and costs 5.7 ms per 2500-step chunk of an OS4 hover
(20 arrays, 108 numbers per step: 2.3 µs per step), 8 ms for 133 random float64 per step; on disk a step
of that hover takes 0.64 kB (snappy; random numbers, which do not compress, 1 kB). :func:`read_arrays`
holds the whole log (once: the chunks are copied into arrays allocated for the total); :func:`iter_chunks`
holds one chunk at a time (and the Parquet reader's buffers: 40-60 MB of peak RSS whatever the length).
"""

from __future__ import annotations

import json
import os
import re
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from quadmj import signals
from quadmj.errors import RunLogError
from quadmj.textfile import refuse_special

__all__ = [
    "LOG_DIR",
    "LEGACY_FILE",
    "CHUNK_ROWS",
    "LogWriter",
    "write_arrays",
    "read_arrays",
    "iter_chunks",
    "array_names",
    "committed_rows",
    "exists",
    "log_path",
    "chunk_files",
]

LOG_DIR = "log"  # the chunks' directory, in the run directory
LEGACY_FILE = "log.npz"  # the one-file log of runs written before the streamed log (read, never written)
CHUNK_ROWS = 5000  # rows per chunk of write_arrays (a whole log written at once)
_META_KEY = b"quadmj"
_FORMAT, _VERSION = "quadmj-log", 1
_CHUNK_RE = re.compile(r"chunk-(\d{6,})\.parquet")
_KINDS = "fiub"  # real numbers: float, signed and unsigned integers, booleans


def _chunk_name(i: int) -> str:
    return f"chunk-{i:06d}.parquet"


def log_path(run_dir: Path) -> Path:
    """Where a run's log is, for messages: ``log/``, or ``log.npz`` for an old run that has only that."""
    d = Path(run_dir)
    if not (d / LOG_DIR).is_dir() and (d / LEGACY_FILE).is_file():
        return d / LEGACY_FILE
    return d / LOG_DIR


def chunk_files(run_dir: Path) -> list[Path]:
    """The committed chunk files of a run's log, in order (temporary files and anything else left out).

    Raises
    ------
    RunLogError
        The directory cannot be listed, or a chunk is missing between two others (a file deleted).
    """
    d = Path(run_dir) / LOG_DIR
    if not d.is_dir():
        return []
    try:
        found = [(int(m.group(1)), e.name) for e in os.scandir(d) if (m := _CHUNK_RE.fullmatch(e.name))]
    except OSError as exc:
        raise RunLogError(f"{d}: cannot list the log's chunks ({exc.strerror or exc})") from None
    found.sort()
    for want, (i, name) in enumerate(found):
        if i != want:
            raise RunLogError(f"{d}: {_chunk_name(want)} is missing (the chunks after it, from {name}, are there)")
        # A FIFO or socket under a chunk's name would be waited on by every Parquet reader below: refused here.
        refuse_special(d / name, what="log chunk", error=RunLogError)
    return [d / name for _, name in found]


def _has_chunks(run_dir: Path) -> bool:
    try:
        with os.scandir(Path(run_dir) / LOG_DIR) as it:
            return any(_CHUNK_RE.fullmatch(e.name) for e in it)
    except OSError:
        return False


def exists(run_dir: Path) -> bool:
    """True when the run directory holds a log: a committed chunk, or an old run's ``log.npz``."""
    return _has_chunks(run_dir) or (Path(run_dir) / LEGACY_FILE).is_file()


def _legacy(run_dir: Path) -> bool:
    """The run has only an old ``log.npz`` (no committed chunk)."""
    return not _has_chunks(run_dir) and (Path(run_dir) / LEGACY_FILE).is_file()


def _missing(run_dir: Path) -> RunLogError:
    return RunLogError(f"{Path(run_dir) / LOG_DIR}: missing (no committed chunk)")


# ---------------------------------------------------------------------------------------------- writing
class _Spec:
    """The arrays of a log as the first chunk fixed them: name -> (trailing shape, dtype), in order."""

    def __init__(self, arrays: Mapping[str, np.ndarray]) -> None:
        self.items: dict[str, tuple[tuple[int, ...], np.dtype]] = {
            k: (tuple(int(s) for s in v.shape[1:]), v.dtype.newbyteorder("=")) for k, v in arrays.items()
        }
        fields = []
        for k, (shape, dt) in self.items.items():
            width = int(np.prod(shape)) if shape else 1
            if width == 0:
                continue  # no column: the metadata alone says it exists
            typ = pa.from_numpy_dtype(dt)
            if shape:
                typ = pa.list_(pa.field("item", typ, nullable=False), width)
            fields.append(pa.field(k, typ, nullable=False))
        if not fields:
            raise RunLogError("a log chunk must hold at least one array with entries (every array has a size 0)")
        self.fields = fields

    def metadata(self, chunk: int, first_row: int) -> dict[bytes, bytes]:
        arrays = [{"name": k, "shape": list(s), "dtype": dt.str} for k, (s, dt) in self.items.items()]
        doc = {"format": _FORMAT, "version": _VERSION, "chunk": chunk, "first_row": first_row, "arrays": arrays}
        return {_META_KEY: json.dumps(doc).encode()}


def _column(a: np.ndarray) -> pa.Array:
    """The Arrow array of a contiguous 1-D NumPy array of real numbers (no copy but a boolean's bit packing).

    What ``pa.array(a)`` gives, built from ``a``'s buffer: ``pa.array`` asks pandas whether ``a`` is one of its
    objects, and that imports pandas (0.4 s of every flight's start-up, for a log that holds no pandas object).
    """
    if a.dtype.kind == "b":
        return pa.Array.from_buffers(pa.bool_(), len(a), [None, pa.py_buffer(np.packbits(a, bitorder="little"))])
    return pa.Array.from_buffers(pa.from_numpy_dtype(a.dtype), len(a), [None, pa.py_buffer(a)])


def _rows_of(rows: Mapping[str, np.ndarray], where: str) -> tuple[dict[str, np.ndarray], int]:
    """The arrays of ``rows`` as numpy arrays and their common row count, or the one line saying what is wrong."""
    if not rows:
        raise RunLogError(f"{where}: a log chunk needs at least one array")
    out = {}
    n, first = None, next(iter(rows))
    for k, v in rows.items():
        a = np.asarray(v)
        if a.ndim == 0:
            raise RunLogError(f"{where}: array {k!r} is a scalar; every log array has one row per control step")
        if a.dtype.kind not in _KINDS:
            raise RunLogError(f"{where}: array {k!r} holds {a.dtype}, not real numbers")
        if n is None:
            n = len(a)
        elif len(a) != n:
            raise RunLogError(f"{where}: array {k!r} has {len(a)} rows and array {first!r} {n}; every array of a "
                              "chunk has the same rows")  # fmt: skip
        out[k] = a
    return out, int(n)


class LogWriter:
    """Appends chunks of control steps to a run's log, each committed atomically as one Parquet file.

    Parameters
    ----------
    run_dir : pathlib.Path
        The run directory; the chunks go to ``run_dir/log/`` (made at the first append).
    check : callable, optional
        Called with the first chunk's arrays before anything is written; it raises to refuse them (the
        run directory passes the schema check, :func:`quadmj.runlog.schema.check_log`). Later chunks must
        have the first chunk's names, trailing shapes and dtypes (an integer chunk of a float array is cast).
    on_close : callable, optional
        Called once, by the first :meth:`close` (the flight's log is complete: its write-up begins).

    Raises
    ------
    RunLogError
        ``run_dir/log`` holds committed chunks already (a log is never appended to by a second writer).

    Notes
    -----
    Memory: only the chunk being written (the caller's arrays, converted without copy when they are
    C-contiguous, and the Parquet encoder's buffers). Time: 5.7 ms for 2500 steps of an OS4 hover's 20
    arrays, 8 ms for 133 random float64 per step (see the module docstring). Writing is synchronous: the
    caller may reuse its buffers once :meth:`append` returns. Not thread-safe: one flight, one writer.
    """

    def __init__(
        self, run_dir: Path, check: Callable[[Mapping[str, np.ndarray]], None] | None = None,
        on_close: Callable[[], None] | None = None,
    ) -> None:  # fmt: skip
        self.run_dir = Path(run_dir)
        self.dir = self.run_dir / LOG_DIR
        self._check = check
        self._on_close = on_close
        self._spec: _Spec | None = None
        self._schema: pa.Schema | None = None
        self._chunks = 0
        self._rows = 0
        self._closed = False
        if chunk_files(self.run_dir):
            raise RunLogError(f"{self.dir}: holds a log already; a run's log is written once, by one writer")

    @property
    def rows(self) -> int:
        """Control steps committed so far (in whole chunks, each readable by any reader)."""
        return self._rows

    @property
    def chunks(self) -> int:
        """Chunk files committed so far."""
        return self._chunks

    def append(self, rows: Mapping[str, np.ndarray]) -> None:
        """Commit one chunk: every array with the same number of rows (> 0), one file, atomically.

        Parameters
        ----------
        rows : Mapping[str, numpy.ndarray]
            The chunk's arrays by name, each of shape (n, ...) with the same n > 0. The first append fixes the
            names (and their order), trailing shapes and dtypes; later ones must match.

        Raises
        ------
        RunLogError
            The writer is closed; the chunk is empty, its arrays have different row counts, one is not real
            numbers, or its names, shapes or dtypes differ from the first chunk's; ``check`` refused the first
            chunk; the file could not be written (the chunk is then not committed, and the writer still usable).
        """
        arrays, n = _rows_of(rows, str(self.dir))
        if n == 0:
            raise RunLogError(f"{self.dir}: a chunk of 0 rows; append chunks of at least one control step")
        self._commit(arrays, n)

    def _commit(self, arrays: dict[str, np.ndarray], n: int) -> None:
        if self._closed:
            raise RunLogError(f"{self.dir}: the log writer is closed")
        if self._spec is None:
            if self._check is not None:
                self._check(arrays)
            spec = _Spec(arrays)
        else:
            spec = self._spec
            arrays = self._conform(arrays, spec)
        cols = []
        for f in spec.fields:
            a = np.ascontiguousarray(arrays[f.name], dtype=spec.items[f.name][1])
            if pa.types.is_fixed_size_list(f.type):
                cols.append(pa.FixedSizeListArray.from_arrays(_column(a.reshape(-1)), type=f.type))
            else:
                cols.append(_column(a))
        schema = pa.schema(spec.fields, metadata=spec.metadata(self._chunks, self._rows))
        table = pa.Table.from_arrays(cols, schema=schema)
        name = _chunk_name(self._chunks)
        path, tmp = self.dir / name, self.dir / f".{name}.tmp"
        # A signal (SIGTERM, Ctrl-C) is held until the chunk is committed and counted: no stray .tmp is left,
        # and the rows the flight reports are the rows on disk.
        with signals.deferred():
            try:
                self.dir.mkdir(parents=True, exist_ok=True)
                stats = ["t"] if "t" in spec.items else False
                pq.write_table(table, tmp, row_group_size=max(n, 1), compression="snappy", use_dictionary=False,
                               write_statistics=stats, write_page_checksum=True)  # fmt: skip
                os.replace(tmp, path)
            except (OSError, pa.ArrowException) as exc:
                try:
                    os.unlink(tmp)
                except OSError:
                    pass
                why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
                raise RunLogError(f"{path}: cannot write the log chunk ({why})") from None
            self._spec = spec
            self._chunks += 1
            self._rows += n

    def _conform(self, arrays: dict[str, np.ndarray], spec: _Spec) -> dict[str, np.ndarray]:
        """``arrays`` checked against the first chunk's names, trailing shapes and dtypes (safe casts allowed)."""
        if list(arrays) != list(spec.items):
            extra = [k for k in arrays if k not in spec.items]
            lack = [k for k in spec.items if k not in arrays]
            what = "; ".join(s for s in (f"lacks {lack}" if lack else "", f"adds {extra}" if extra else "") if s)
            raise RunLogError(f"{self.dir}: chunk {self._chunks} {what or 'orders its arrays differently'}: every "
                              "chunk has the first chunk's arrays")  # fmt: skip
        for k, a in arrays.items():
            shape, dt = spec.items[k]
            if a.shape[1:] != shape:
                raise RunLogError(f"{self.dir}: chunk {self._chunks}: array {k!r} has rows of shape {a.shape[1:]}, "
                                  f"the first chunk's {shape}")  # fmt: skip
            if a.dtype != dt and not np.can_cast(a.dtype, dt, "safe"):
                raise RunLogError(f"{self.dir}: chunk {self._chunks}: array {k!r} holds {a.dtype}, the first "
                                  f"chunk's {dt} (it cannot be cast without loss)")  # fmt: skip
        return arrays

    def close(self) -> None:
        """End the log (idempotent). Every chunk is on disk already: nothing is written but the closed state.

        The first close calls ``on_close`` (the run directory starts its write-up there).
        """
        if not self._closed and self._on_close is not None:
            self._on_close()
        self._closed = True

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_arrays(run_dir: Path, arrays: Mapping[str, np.ndarray], chunk_rows: int = CHUNK_ROWS) -> Path:
    """Write a whole log held in memory, in chunks of at most ``chunk_rows`` rows; return the log's directory.

    No schema check (the run directory's :meth:`~quadmj.runlog.RunDir.write_log` does one). A log of no row
    is one empty chunk, so that its arrays' names and shapes are kept.

    Raises
    ------
    RunLogError
        As :meth:`LogWriter.append`; or the run directory holds a log already.
    """
    if chunk_rows < 1:
        raise RunLogError(f"chunk_rows must be >= 1, got {chunk_rows}")
    w = LogWriter(run_dir)
    arr, n = _rows_of(arrays, str(w.dir))
    if n == 0:
        w._commit(arr, 0)
    for a in range(0, n, chunk_rows):
        w.append({k: v[a : a + chunk_rows] for k, v in arr.items()})
    w.close()
    return w.dir


# ---------------------------------------------------------------------------------------------- reading
def _damaged(path: Path, exc: BaseException) -> RunLogError:
    msg = " ".join(str(exc).split())[:200]
    return RunLogError(f"{path}: truncated or corrupt ({type(exc).__name__}: {msg})")


def _spec_of(path: Path, schema: pa.Schema) -> list[tuple[str, tuple[int, ...], np.dtype]]:
    """The arrays a chunk declares (name, trailing shape, dtype), checked against its columns."""
    raw = (schema.metadata or {}).get(_META_KEY)
    if raw is None:
        raise RunLogError(f"{path}: not a chunk of a quadmj log (no 'quadmj' entry in its Parquet metadata)")
    try:
        doc = json.loads(raw)
        if doc.get("format") != _FORMAT:
            raise ValueError(f"format {doc.get('format')!r}")
        if doc.get("version") != _VERSION:
            raise ValueError(f"version {doc.get('version')!r}, this quadmj reads {_VERSION}")
        spec = [(str(a["name"]), tuple(int(s) for s in a["shape"]), np.dtype(a["dtype"])) for a in doc["arrays"]]
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        raise RunLogError(f"{path}: unreadable log metadata ({type(exc).__name__}: {exc})") from None
    for name, shape, dt in spec:
        width = int(np.prod(shape)) if shape else 1
        if dt.kind not in _KINDS:
            raise RunLogError(f"{path}: array {name!r} holds {dt}, not real numbers")
        if width == 0:
            continue
        idx = schema.get_field_index(name)
        if idx < 0:
            raise RunLogError(f"{path}: the metadata declares array {name!r}, which has no column")
        want = pa.from_numpy_dtype(dt)
        typ = schema.field(idx).type
        ok = (pa.types.is_fixed_size_list(typ) and typ.list_size == width and typ.value_type == want) if shape else (
            typ == want)  # fmt: skip
        if not ok:
            raise RunLogError(f"{path}: column {name!r} is {typ}, its metadata says {dt} of rows {shape}")
    return spec


def _open(path: Path) -> pq.ParquetFile:
    refuse_special(path, what="log chunk", error=RunLogError)  # a FIFO would be waited on forever
    try:
        return pq.ParquetFile(path, page_checksum_verification=True)
    except (OSError, pa.ArrowException, ValueError) as exc:
        raise _damaged(path, exc) from None


def _read_chunk(path: Path, names: set[str] | None, spec0=None) -> tuple[dict[str, np.ndarray], list]:
    """One chunk's arrays (only ``names`` when given) and its declared spec, checked against ``spec0``."""
    pf = _open(path)
    spec = _spec_of(path, pf.schema_arrow)
    if spec0 is not None and [(n, s, d) for n, s, d in spec] != spec0:
        raise RunLogError(f"{path}: its arrays (names, shapes, dtypes) differ from the first chunk's")
    want = [(n, s, d) for n, s, d in spec if names is None or n in names]
    cols = [n for n, s, _ in want if (int(np.prod(s)) if s else 1) > 0]
    try:
        table = pf.read(columns=cols, use_threads=False)
        nrows = pf.metadata.num_rows
    except (OSError, pa.ArrowException, ValueError) as exc:
        raise _damaged(path, exc) from None
    out = {}
    for name, shape, dt in want:
        width = int(np.prod(shape)) if shape else 1
        if not width:
            out[name] = np.empty((nrows, *shape), dtype=dt)
            continue
        col = table.column(name)
        col = col.chunk(0) if col.num_chunks == 1 else col.combine_chunks()
        if shape:
            col = col.flatten()
        a = _values(col, dt)
        if a.size != nrows * width:
            raise RunLogError(f"{path}: column {name!r} holds {a.size} values, the footer's {nrows} rows of {width}")
        out[name] = a.astype(dt, copy=False).reshape((nrows, *shape))
    return out, spec


def _values(col: pa.Array, dt: np.dtype) -> np.ndarray:
    """A column's values as NumPy: ``col.to_numpy(zero_copy_only=False)``, read from its buffer when it has no null.

    ``to_numpy`` imports pandas (0.4 s of every start-up that reads a log); a column without nulls of the
    type ``dt`` maps to (checked by :func:`_spec_of`) is its data buffer as it is, or bit-packed for booleans.
    """
    if col.null_count or not len(col):
        return col.to_numpy(zero_copy_only=False)  # a foreign file's nulls (a chunk is never empty): Arrow's own
    data = col.buffers()[1]
    if pa.types.is_boolean(col.type):
        bits = np.unpackbits(np.frombuffer(data, dtype=np.uint8), count=col.offset + len(col), bitorder="little")
        return bits[col.offset :].view(bool)
    native = np.dtype(dt).newbyteorder("=")  # Arrow's buffers are little-endian, as the hosts quadmj runs on
    a = np.frombuffer(data, dtype=native, count=len(col), offset=col.offset * native.itemsize)
    a.flags.writeable = False  # a view of Arrow's memory, read-only as to_numpy's
    return a


def _read_legacy(run_dir: Path) -> dict[str, np.ndarray]:
    path = Path(run_dir) / LEGACY_FILE
    try:
        # Our own file handle: np.load leaves its handle open when the zip directory is unreadable.
        with open(path, "rb") as f, np.load(f, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise RunLogError(f"{path}: truncated or corrupt ({type(exc).__name__}: {exc})") from None


def iter_chunks(run_dir: Path, names: Iterable[str] | None = None) -> Iterator[dict[str, np.ndarray]]:
    """The log chunk by chunk, in order, each as ``{name: array}`` (bounded memory: one chunk at a time).

    Parameters
    ----------
    run_dir : pathlib.Path
        The run directory.
    names : iterable of str, optional
        Only these arrays (Parquet reads only their columns); a name the log lacks is left out.

    Yields
    ------
    dict[str, numpy.ndarray]
        One committed chunk's arrays (read-only where they share Parquet's buffers); an old run's ``log.npz``
        is one chunk. The chunks present when
        iteration starts are read (a flight still writing adds chunks that this iteration does not see).

    Raises
    ------
    RunLogError
        No log; a chunk truncated, corrupt, missing between two others or declaring other arrays than the first.
    """
    want = None if names is None else set(names)
    if _legacy(run_dir):
        arrays = _read_legacy(run_dir)
        yield {k: v for k, v in arrays.items() if want is None or k in want}
        return
    files = chunk_files(run_dir)
    if not files:
        raise _missing(run_dir)
    spec0 = None
    for path in files:
        chunk, spec = _read_chunk(path, want, spec0)
        spec0 = spec0 or spec
        yield chunk


def committed_rows(run_dir: Path) -> int:
    """Control steps the log holds, from the Parquet footers only (no array is read); 0 without a log.

    Raises
    ------
    RunLogError
        A chunk's footer is unreadable (truncated or corrupt).
    """
    if _legacy(run_dir):
        path = Path(run_dir) / LEGACY_FILE
        try:
            with open(path, "rb") as f, np.load(f, allow_pickle=False, mmap_mode=None) as z:
                return int(len(z["t"])) if "t" in z.files else 0
        except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
            raise RunLogError(f"{path}: truncated or corrupt ({type(exc).__name__}: {exc})") from None
    total = 0
    for path in chunk_files(run_dir):
        try:
            total += pq.read_metadata(path).num_rows
        except (OSError, pa.ArrowException, ValueError) as exc:
            raise _damaged(path, exc) from None
    return total


def read_arrays(run_dir: Path) -> dict[str, np.ndarray]:
    """Every array of the log, concatenated over the chunks (the arrays an old run's ``log.npz`` gave).

    The arrays are allocated once for the total row count (from the footers) and filled chunk by chunk,
    so the peak is the log plus one chunk.

    Raises
    ------
    RunLogError
        No log; a file unreadable, truncated or corrupt (naming it and the cause); chunks that disagree.
    """
    if _legacy(run_dir):
        return _read_legacy(run_dir)
    files = chunk_files(run_dir)
    if not files:
        raise _missing(run_dir)
    sizes = []
    for path in files:
        try:
            sizes.append(pq.read_metadata(path).num_rows)
        except (OSError, pa.ArrowException, ValueError) as exc:
            raise _damaged(path, exc) from None
    total = int(sum(sizes))
    out: dict[str, np.ndarray] = {}
    spec0 = None
    r = 0
    for path, n in zip(files, sizes, strict=True):
        chunk, spec = _read_chunk(path, None, spec0)
        if spec0 is None:
            spec0 = spec
            out = {k: np.empty((total, *s), dtype=d) for k, s, d in spec}
        got = len(next(iter(chunk.values()))) if chunk else n
        if got != n:
            raise RunLogError(f"{path}: holds {got} rows, its footer said {n} a moment ago (the file was replaced)")
        for k, v in chunk.items():
            out[k][r : r + n] = v
        r += n
    return out


def array_names(run_dir: Path) -> list[str]:
    """Names of the log's arrays, in order, from the first chunk's metadata (cheap: no array is read).

    Raises
    ------
    RunLogError
        No log, or the file holding the names is missing, truncated or corrupt.
    """
    if _legacy(run_dir):
        path = Path(run_dir) / LEGACY_FILE
        try:
            with zipfile.ZipFile(path) as z:
                return [n.removesuffix(".npy") for n in z.namelist()]
        except (OSError, zipfile.BadZipFile, ValueError) as exc:
            raise RunLogError(f"{path}: truncated or corrupt ({exc})") from None
    files = chunk_files(run_dir)
    if not files:
        raise _missing(run_dir)
    try:
        schema = pq.read_schema(files[0])
    except (OSError, pa.ArrowException, ValueError) as exc:
        raise _damaged(files[0], exc) from None
    return [n for n, _, _ in _spec_of(files[0], schema)]
