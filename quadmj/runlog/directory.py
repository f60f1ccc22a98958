"""Writing run directories: ``meta.json`` first, the log chunk by chunk, ``metrics.json`` last; always finalized.

Every write is atomic (temporary file + rename), so a run killed at any moment leaves files that are
either complete or absent, and ``meta.json``'s ``status`` says how far it got: ``running`` while the
flight is on, then ``ok``, ``diverged``, ``crashed``, ``interrupted`` (Ctrl-C) or ``terminated`` (SIGTERM,
SIGHUP). The log is streamed (:meth:`RunDir.open_log`): a flight killed at step k leaves every chunk committed
before it readable.

A directory is claimed before anything is written in it (:func:`claim`: ``meta.json`` created exclusively), so
two processes given one directory cannot both write it. The write-up's order — the log's last chunk,
``metrics.json``, then ``meta.json``'s status — and :mod:`quadmj.signals` holding a signal from the log's close
until the status is written make any end read back true: a SIGTERM or Ctrl-C is raised after the write-up, and
a SIGKILL between two files leaves ``metrics.json`` (whose status readers prefer) beside ``running``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import functools
import json
import os
import platform
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from importlib import metadata
from pathlib import Path

import numpy as np

from quadmj import signals
from quadmj.errors import QuadmjError, RunLogError, Terminated
from quadmj.runlog import storage
from quadmj.runlog.schema import check_log
from quadmj.textfile import refuse_special

__all__ = ["RunDir", "claim", "claimed_folder", "atomic_write", "versions", "git_commit", "default_runs_dir",
           "check_out_dir", "check_out_file", "dumps"]  # fmt: skip

PACKAGES = ("mujoco", "numpy", "scipy", "cvxpy", "clarabel", "viser", "rerun-sdk", "dask")


def default_runs_dir() -> Path:
    """``$QUADMJ_RUNS``, else ``runs/`` at the repository root, or in the working directory when installed.

    An installed package (a wheel) has no repository root; its parent is ``site-packages``, where run
    output must not go.
    """
    env = os.environ.get("QUADMJ_RUNS")
    if env:
        return Path(env)
    root = Path(__file__).resolve().parents[2]  # quadmj/runlog/directory.py -> the repository (or site-packages)
    if (root / "pyproject.toml").is_file():
        return root / "runs"
    return Path.cwd() / "runs"


@functools.lru_cache(maxsize=1)
def _versions() -> tuple:
    out = {"python": platform.python_version()}
    for p in PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = None
    try:
        out["quadmj"] = metadata.version("quadmj")
    except metadata.PackageNotFoundError:
        out["quadmj"] = None
    return tuple(out.items())


def versions() -> dict:
    """Installed versions of the packages a run depends on, and Python's.

    Read once per process: the metadata scan costs ~25 ms, 5 % of a short sweep flight.
    """
    return dict(_versions())


_GIT_CACHE: dict[str, tuple[float, str]] = {}
_GIT_TTL_S = 60.0


def git_commit() -> str:
    """The repository's HEAD commit (with ``+dirty`` when the tree has changes), or ``unknown``.

    Remembered for a minute per process: a sweep worker flies hundreds of flights, and two ``git``
    subprocesses per flight cost more than a short flight's finalization.
    """
    now = time.monotonic()
    hit = _GIT_CACHE.get("head")
    if hit is not None and now - hit[0] < _GIT_TTL_S:
        return hit[1]
    value = _git_commit()
    _GIT_CACHE["head"] = (now, value)
    return value


def _git_commit() -> str:
    root = Path(__file__).resolve().parents[2]  # quadmj/runlog/directory.py -> the repository (or site-packages)
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True,
            timeout=5, check=True,
        ).stdout.strip()  # fmt: skip
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _nearest_existing(p: Path) -> Path:
    """``p`` itself when it exists, else its closest existing ancestor (a relative path ends at ``.``)."""
    q = p
    while not os.path.lexists(q):
        parent = q.parent
        if parent == q:
            break
        q = parent
    return q


def _unwritable(d: Path) -> str | None:
    """Why nothing can be created in directory ``d`` (None: something can).

    Tried, not guessed: a probe directory is made and removed, because permission bits do not tell a
    read-only file system, ``/proc`` or a superuser's rights apart.
    """
    with signals.deferred():  # made and removed whole: a signal between the two would leave the probe behind
        try:
            probe = tempfile.mkdtemp(prefix=".quadmj-probe-", dir=d)
        except OSError as exc:
            return exc.strerror or str(exc)
        try:
            os.rmdir(probe)
        except OSError:
            pass
    return None


def _check_creatable(p: Path, option: str) -> None:
    """Refuse a path that cannot be created: an ancestor is a file, or the closest existing one is read-only."""
    anc = _nearest_existing(p.parent)
    if not anc.is_dir():
        raise RunLogError(f"{option} {p}: {anc} is not a directory, so nothing can be created under it")
    why = _unwritable(anc)
    if why:
        raise RunLogError(f"{option} {p}: cannot create anything in {anc} ({why})")


def check_out_dir(path: str | os.PathLike | None, option: str = "--out") -> None:
    """Refuse, before any work, a run directory that could not be written (None: the default ``runs/``).

    Raises
    ------
    RunLogError
        ``path`` is empty, an existing file or device (``/dev/null``), under a file, holds a run already, is a
        directory that is not empty, or lies in (or is) a directory this process cannot write.
    """
    if path is None:
        p = default_runs_dir()
        if p.exists() and not p.is_dir():
            raise RunLogError(f"the runs directory {p} is not a directory")
        if p.is_dir():
            why = _unwritable(p)
            if why:
                raise RunLogError(f"the runs directory {p} is not writable ({why}); set QUADMJ_RUNS or give --out")
            return
        _check_creatable(p, "runs directory")
        return
    if not str(path).strip():
        raise RunLogError(f"{option} names no directory (an empty path)")
    p = Path(path)
    if p.exists() or p.is_symlink():
        if not p.is_dir():
            if p.is_symlink() and not p.exists():
                raise RunLogError(f"{option} {p}: a symbolic link to {os.readlink(p)}, which does not exist; "
                                  "create that directory or give another path")  # fmt: skip
            kind = "a file" if p.is_file() else "not a directory"
            raise RunLogError(f"{option} {p}: exists and is {kind}; a run directory must be a new or empty directory")
        if os.path.lexists(p / "meta.json"):
            raise RunLogError(f"{p}: already holds a run{_claimed(p)} (meta.json exists); choose another {option}")
        try:
            entries = sorted(e.name for e in os.scandir(p) if not e.name.startswith(".quadmj-probe-"))
        except OSError as exc:
            raise RunLogError(f"{option} {p}: cannot list the directory ({exc.strerror or exc})") from None
        if "meta.json" in entries or any(e.startswith(".meta.json.") for e in entries):  # claimed since the look
            raise RunLogError(f"{option} {p}: another quadmj process claimed this directory first (its meta.json "
                              f"appeared while this one checked it); choose another {option}")  # fmt: skip
        if entries:
            # A run writes log/, metrics.json, report/ ...: whatever is there already could be overwritten.
            shown = ", ".join(repr(e) for e in entries[:3]) + (", ..." if len(entries) > 3 else "")
            raise RunLogError(f"{option} {p}: exists and is not empty ({len(entries)} entries: {shown}); a run "
                              "directory must be a new or empty directory")  # fmt: skip
        why = _unwritable(p)
        if why:
            raise RunLogError(f"{option} {p}: the directory is not writable ({why})")
        return
    _check_creatable(p, option)


def _claimed(p: Path) -> str:
    """`` being written by process N`` when ``p``'s meta.json is a claim of a live process, else ``""``."""
    try:
        if not (p / "meta.json").is_file() or (p / "meta.json").stat().st_size > 4096:
            return ""
        meta = json.loads((p / "meta.json").read_text(encoding="utf-8"))
        pid = meta.get("claimed_by_pid")
        if meta.get("status") != "running" or not isinstance(pid, int) or pid <= 0:
            return ""
        os.kill(pid, 0)
    except (OSError, ValueError, AttributeError):
        return ""
    return f" being written by another quadmj process (pid {pid})"


def check_out_file(path: str | os.PathLike, option: str = "--out") -> None:
    """Refuse, before any work, an output file that could not be written (a directory, under a file, read-only).

    Raises
    ------
    RunLogError
        Naming the option, the path and what is wrong.
    """
    if not str(path).strip():
        raise RunLogError(f"{option} names no file (an empty path)")
    if str(path).endswith(("/", os.sep)):  # Path() drops the slash: the file would be written as the directory's name
        raise RunLogError(f"{option} {path}: ends with '/', so it names a directory; give a file name")
    p = Path(path)
    if p.is_dir():
        raise RunLogError(f"{option} {p}: is a directory; give a file name")
    if p.exists():
        # A FIFO would hang the write (no reader), a device swallow or refuse it: an output is a regular file.
        refuse_special(p, what="output", error=RunLogError, option=option)
        try:
            with open(p, "ab"):
                pass
        except OSError as exc:
            raise RunLogError(f"{option} {p}: the file is not writable ({exc.strerror or exc})") from None
        return
    _check_creatable(p, option)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()  # what open() would give a new file (mkstemp's is 0o600)


def _tmp_file(path: Path) -> tuple[int, Path]:
    """A new hidden temporary file beside ``path`` (``.NAME.<random>.tmp``; one per writer, so two never share one)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.fchmod(fd, _FILE_MODE)
    return fd, Path(tmp)


def _atomic_write(path: Path, data: bytes, exclusive: bool = False) -> bool:
    """Write ``path`` whole or not at all (a temporary file renamed over it); a signal waits until it is done.

    ``exclusive``: put it in place only if ``path`` does not exist (a hard link, which the file system makes
    or refuses atomically); returns False when it existed. A temporary file is never left behind.
    """
    with signals.deferred():
        fd, tmp = _tmp_file(path)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            if exclusive:
                try:
                    os.link(tmp, path)
                except FileExistsError:
                    return False
            else:
                os.replace(tmp, path)
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
    return True


def claim(path: Path, option: str = "--out") -> dict:
    """Claim the directory ``path`` for one writer: its ``meta.json`` created exclusively (``status: running``).

    Two processes given one directory (whatever the spelling of its path: relative, with a trailing ``/``, by a
    symbolic link) cannot both claim it: the file system creates the file for one of them and refuses the
    other, at the same instant or hours later. From the claim on the directory says how its run ended.
    Returns the claim's ``meta.json`` content.

    Raises
    ------
    RunLogError
        ``meta.json`` exists (another process claimed the directory, or a run is there), or cannot be made.
    """
    stamp = {"status": "running", "claimed_by_pid": os.getpid(),
             "claimed_at": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")}  # fmt: skip
    try:
        made = _atomic_write(path / "meta.json", dumps(stamp).encode(), exclusive=True)
    except OSError as exc:
        raise RunLogError(f"{option} {path}: cannot claim the directory ({exc.strerror or exc})") from None
    if not made:
        raise RunLogError(f"{option} {path}: another quadmj process claimed this directory first (its meta.json "
                          f"exists); choose another {option}")  # fmt: skip
    return stamp


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.integer | np.floating | np.bool_):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o)}")


def _clean(obj):
    """Replace non-finite floats by None so the JSON stays standard."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, float | np.floating) and not np.isfinite(obj):
        return None
    return obj


def dumps(obj) -> str:
    """Standard JSON (NaN/inf as null), numpy-aware."""
    return json.dumps(_clean(json.loads(json.dumps(obj, default=_json_default))), indent=2)


def atomic_write(path: str | os.PathLike, data: bytes) -> None:
    """Write a file whole or not at all (a temporary file beside it, renamed over it; a signal waits).

    A special file in its place (a FIFO) is replaced, never opened.
    """
    _atomic_write(Path(path), data)


@contextlib.contextmanager
def claimed_folder(
    path: str | os.PathLike, option: str, marker: str, ours: Callable[[Path], bool] | None = None,
    rewrite: bool = True,
) -> Iterator[Path]:
    """Hold the output folder ``path`` for this process for the block: created if missing, locked, checked.

    The lock is an exclusive ``flock`` on the hidden file ``marker`` in the folder (kept after the block: it
    says that quadmj wrote the folder), so two processes writing one folder at once are refused whatever
    the spelling of its path, and the lock ends with the process however it ends. Under the lock the folder
    must be empty (its marker and probes aside) or, with ``rewrite``, a folder quadmj wrote (its marker, or
    ``ours(path)``: an earlier report, which is written again). ``rewrite=False`` (code generation): new or empty
    only, even if another quadmj process filled it meanwhile.

    Raises
    ------
    RunLogError
        Another process holds the folder; the folder is not empty and not ``ours``; it cannot be created.
    """
    import fcntl

    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunLogError(f"{option} {p}: cannot create the folder: {exc.strerror or exc}") from None
    lock = p / marker
    refuse_special(lock, what="marker file", error=RunLogError, option=option)
    had_marker = lock.is_file()
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as exc:
        raise RunLogError(f"{option} {p}: cannot write in the folder ({exc.strerror or exc})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunLogError(f"{option} {p}: another quadmj process is writing this folder; wait for it or choose "
                              f"another {option}") from None  # fmt: skip
        entries = sorted(e.name for e in os.scandir(p) if e.name != marker and not e.name.startswith(".quadmj-probe-"))
        if entries and not (rewrite and (had_marker or (ours is not None and ours(p)))):
            shown = ", ".join(repr(e) for e in entries[:3]) + (", ..." if len(entries) > 3 else "")
            if not had_marker and os.path.getsize(lock) == 0:
                with contextlib.suppress(OSError):
                    os.unlink(lock)  # the folder is the user's: leave no trace in it
            whose = "was not written by quadmj" if rewrite else "must be new or empty"
            raise RunLogError(f"{option} {p}: is not empty ({len(entries)} entries: {shown}) and {whose}; its files "
                              "would be overwritten: give a new or empty folder")  # fmt: skip
        os.ftruncate(fd, 0)
        os.write(fd, f"written by quadmj, process {os.getpid()}\n".encode())
        yield p
    finally:
        os.close(fd)


class RunDir:
    """One run's directory."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.meta: dict = {}
        self.extra: dict = {}  # the caller's own meta.json entries (add_meta), carried by every write
        self._hold: signals.deferred | None = None  # signals held from the log's close to the final status
        self.claim: dict | None = None  # the claim's meta.json (at, create) until the flight writes its own

    @classmethod
    def create(cls, base: Path | None, label: str) -> RunDir:
        """Make a fresh directory ``base/<UTC time>_<label>`` (suffixed when it exists), claimed for this process.

        A signal that comes while it is made and claimed is raised once the claim is in place, as this returns:
        call it inside the ``try`` that writes the run up (:func:`quadmj.flight.rundir.fly_to_dir`), or a signal
        then leaves the claim ``running``.
        """
        base = Path(base) if base is not None else default_runs_dir()
        try:
            base.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunLogError(f"cannot create the runs directory {base}: {exc.strerror or exc}") from None
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in label)
        path = base / f"{stamp}_{safe}"
        i = 1
        with signals.deferred():  # made and claimed whole: a signal is raised once meta.json is in place
            while True:  # mkdir is exclusive: two processes in the same second get two directories
                try:
                    path.mkdir()
                    break
                except FileExistsError:
                    i += 1
                    path = base / f"{stamp}_{safe}_{i}"
                except OSError as exc:
                    raise RunLogError(f"cannot create the run directory {path}: {exc.strerror or exc}") from None
            rd = cls(path)
            rd.claim = claim(path, "run directory")
        return rd

    @classmethod
    def at(cls, path: Path) -> RunDir:
        """Use ``path`` as the run directory (created if missing; new or empty), claimed for this process.

        The claim (:func:`claim`) is atomic: of two processes given the same ``path`` at the same instant,
        one flies and the other is refused before it writes anything. A signal is held as for :meth:`create`.

        Raises
        ------
        RunLogError
            As :func:`check_out_dir`, or the directory was claimed by another process.
        """
        p = Path(path)
        check_out_dir(p)
        with signals.deferred():  # made and claimed whole: a signal is raised once meta.json is in place
            try:
                p.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise RunLogError(f"--out {p}: cannot create the run directory: {exc.strerror or exc}") from None
            rd = cls(p)
            rd.claim = claim(p, "--out")
        return rd

    def write_meta(self, meta: dict) -> None:
        """Write ``meta.json`` (first, with ``status: running`` unless given), with the :meth:`add_meta` entries."""
        self.meta = {"status": "running", **meta, **self.extra}
        _atomic_write(self.path / "meta.json", dumps(self.meta).encode())

    def add_meta(self, entries: dict) -> None:
        """Entries of the caller's own that ``meta.json`` carries beside the writer's, from its first write on.

        ``quadmj fly --fault`` records its fault spec so: the flight writes ``meta.json`` itself, and a run killed
        mid-air must still say which fault it flew. Written at once when ``meta.json`` exists already.
        """
        self.extra.update(entries)
        if self.meta:
            self.write_meta(self.meta)
        elif self.claim is not None:  # only the claim so far: it carries them too (a run killed before its meta)
            _atomic_write(self.path / "meta.json", dumps({**self.claim, **self.extra}).encode())

    def set_status(self, status: str, error: str | None = None) -> None:
        """Record how the run ended in ``meta.json`` (the last file of a flight's write-up).

        A signal that arrived during the write-up (from the log's close on) is raised here, once ``meta.json``
        says how the flight ended.
        """
        self.meta["status"] = status
        if error is not None:
            self.meta["error"] = error
        _atomic_write(self.path / "meta.json", dumps(self.meta).encode())
        self._end_write_up(None)

    def _begin_write_up(self) -> None:
        """The flight's log is complete: signals wait until ``meta.json`` has its status (:meth:`set_status`)."""
        if self._hold is None:
            self._hold = signals.deferred()
            self._hold.__enter__()

    def _end_write_up(self, exc: BaseException | None) -> None:
        hold, self._hold = self._hold, None
        if hold is not None:
            hold.__exit__(None if exc is None else type(exc), exc, None)

    def finish_error(self, exc: BaseException, meta: dict) -> bool:
        """Record that the run ended outside the flight loop, if nothing else recorded how it ended.

        A run whose ``meta.json`` is missing or still says ``running`` gets ``status: error`` (``interrupted``
        for Ctrl-C) with the exception's message, in ``meta.json`` (``meta`` when none was written) and in
        ``metrics.json`` (unless the flight wrote its own). Returns True when it recorded something.
        """
        self._end_write_up(exc)
        if self.meta.get("status") not in (None, "running"):
            return False
        if isinstance(exc, Terminated):
            status, error = "terminated", str(exc)
        elif isinstance(exc, KeyboardInterrupt):
            status, error = "interrupted", "interrupted by the user"
        else:
            text = " ".join(str(exc).split())
            error = text if isinstance(exc, QuadmjError) and text else f"{type(exc).__name__}: {text}"
            status = "error"
        xp = self.path / "metrics.json"
        try:
            if xp.exists():  # the flight wrote its metrics, then was ended before its status: theirs is the truth
                from quadmj.runlog.reader import read_json

                with contextlib.suppress(RunLogError):
                    got = read_json(xp).get("status")
                    if isinstance(got, str) and got != "running":
                        status, error = got, read_json(xp).get("error")
            if not self.meta:
                self.write_meta({**meta, "versions": versions(), "git_commit": git_commit(), "status": status,
                                 **({"error": error} if error else {})})  # fmt: skip
            else:
                self.set_status(status, error)
            if not xp.exists():
                self.write_metrics(self._metrics_of_log(status, error))
        except OSError:
            return False  # the disk refused: the original error is what the user must see
        return True

    def _metrics_of_log(self, status: str, error: str | None) -> dict:
        """``metrics.json`` of a run ended outside its flight loop: the log's metrics when it has one, and why."""
        out: dict = {}
        if self.has_log:
            from quadmj.runlog.reader import metrics_from_run

            with contextlib.suppress(QuadmjError, StopIteration):
                out = metrics_from_run(self.path)
        return {**out, "status": status, **({"error": error} if error else {})}

    def open_log(self) -> storage.LogWriter:
        """A writer of the streamed log (after ``meta.json``): chunks of control steps, each committed atomically.

        The first chunk is checked against :mod:`quadmj.runlog.schema` and the meta's layout before anything
        is written (:func:`~quadmj.runlog.schema.check_log`); every later chunk must have the first one's
        arrays, trailing shapes and dtypes (:class:`~quadmj.runlog.storage.LogWriter`'s own cheap check).

        Raises
        ------
        RunLogError
            The run directory holds a log already. (An append raises it for a chunk that does not fit.)
        """
        log, meta = self.path / storage.LOG_DIR, self.path / "meta.json"
        return storage.LogWriter(self.path, check=lambda rows: check_log(rows, self.meta, log, meta),
                                 on_close=self._begin_write_up)  # fmt: skip

    def write_log(self, arrays: Mapping[str, np.ndarray]) -> None:
        """Write a whole log held in memory (after ``meta.json``) through :meth:`open_log`'s writer.

        The whole log is checked against the schema first, then written in chunks of at most
        :data:`~quadmj.runlog.storage.CHUNK_ROWS` (5000) rows; a log of no step is one empty chunk.

        Raises
        ------
        RunLogError
            The arrays do not fit :mod:`quadmj.runlog.schema` (a bug of the writer, refused before any file).
        """
        check_log(arrays, self.meta, self.path / storage.LOG_DIR, self.path / "meta.json")
        storage.write_arrays(self.path, arrays, storage.CHUNK_ROWS)

    @property
    def has_log(self) -> bool:
        """True once a chunk of the log has been committed."""
        return storage.exists(self.path)

    def write_metrics(self, metrics: dict) -> None:
        """Write ``metrics.json`` (last)."""
        _atomic_write(self.path / "metrics.json", dumps(metrics).encode())

    def write_json(self, name: str, obj: dict) -> None:
        """Write another JSON file into the run directory."""
        _atomic_write(self.path / name, dumps(obj).encode())
