"""Reading a run directory back: one typed, frozen :class:`Run`, or one line saying what is wrong.

:func:`load_run` is the one reader of a run directory for the viewers, ``quadmj report``, the campaign and
the tests; a run cut short (killed while ``running``: its committed chunks, no ``metrics.json``) reads like
any other, with its status, and :func:`cut_short` says so in one line; :func:`metrics_from_run` recomputes
its metrics from the log chunk by chunk, in bounded memory.

Every failure to read a run — a file missing, truncated, binary, not JSON, a JSON entry of the wrong type,
an array missing or of the wrong shape, a layout in ``meta.json`` that does not fit the logged state — is
a :class:`quadmj.errors.RunLogError` whose message names the file and the problem. The arrays
are checked against :mod:`quadmj.runlog.schema`; how they lie on disk only :mod:`quadmj.runlog.storage`
knows.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from quadmj.errors import RunLogError
from quadmj.runlog import storage
from quadmj.runlog.schema import META_TYPES, METRICS_TYPES, REQUIRED, check_log, check_types, layout_dims
from quadmj.textfile import read_text

if TYPE_CHECKING:
    from quadmj.telemetry import Frame

__all__ = ["Run", "load_run", "read_json", "check_plan", "is_run_dir", "sibling_runs", "probe_run", "probe_runs",
           "JSON_MAX_BYTES", "cut_short", "metrics_from_run"]  # fmt: skip

JSON_MAX_BYTES = 64 << 20  # meta.json holds a down-sampled reference path: well below this


def _frozen_array(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a`` (the array itself, someone else's buffer, stays writable)."""
    v = a.view()
    v.flags.writeable = False
    return v


def _frozen(d: Mapping[str, Any] | None) -> Mapping[str, Any] | None:
    return None if d is None else MappingProxyType(dict(d))


@dataclass(frozen=True)
class Run:
    """A finished (or partial) flight: ``meta.json``, the log arrays and ``metrics.json``, checked and read-only.

    Build one with :func:`load_run` (a run directory) or :meth:`from_arrays` (a flight held in memory).

    Attributes
    ----------
    path : pathlib.Path or None
        The run directory (None for a flight held in memory).
    meta : Mapping[str, Any]
        Content of ``meta.json`` (read-only).
    log : Mapping[str, numpy.ndarray]
        Every logged array by name, N rows each, read-only views (schema in :mod:`quadmj.runlog.schema`).
    metrics : Mapping[str, Any] or None
        Content of ``metrics.json`` (None when absent).
    plan : Mapping[str, Any] or None
        The guidance plan (``plan.json``) when the run flew one.
    dims : Mapping[str, int]
        The schema's dimensions this log has (``N``, ``ns``, ``nx``, ``nu``, …; ``N`` the rows read).
    logged_rows : int or None
        Control steps the run's log holds, when fewer were read (``load_run(max_rows=...)``); see :attr:`n_logged`.
    """

    path: Path | None
    meta: Mapping[str, Any]
    log: Mapping[str, np.ndarray]
    metrics: Mapping[str, Any] | None = None
    plan: Mapping[str, Any] | None = None
    dims: Mapping[str, int] = field(default_factory=dict)
    logged_rows: int | None = None

    @classmethod
    def from_arrays(
        cls,
        meta: Mapping[str, Any],
        log: Mapping[str, np.ndarray],
        metrics: Mapping[str, Any] | None = None,
        plan: Mapping[str, Any] | None = None,
        path: Path | None = None,
    ) -> Run:
        """A :class:`Run` of arrays already in memory (a flight's result), checked against the schema.

        Raises
        ------
        RunLogError
            The arrays do not fit the schema or ``meta``'s layout.
        """
        where = Path(path) if path is not None else Path("(flight in memory)")
        arrays = {k: np.asarray(v) for k, v in log.items()}
        dims = check_log(arrays, meta, where / storage.LOG_DIR, where / "meta.json")
        return cls(
            path=None if path is None else Path(path), meta=_frozen(meta), plan=_frozen(plan), metrics=_frozen(metrics),
            log=MappingProxyType({k: _frozen_array(v) for k, v in arrays.items()}), dims=MappingProxyType(dims),
        )  # fmt: skip

    def rows(self, idx: np.ndarray | slice) -> Run:
        """The same run with only the control steps ``idx`` of every per-step array (plots of long flights)."""
        n = self.n
        log = {k: (v[idx] if v.ndim >= 1 and len(v) == n else v) for k, v in self.log.items()}
        m = len(log["t"])
        return type(self)(path=self.path, meta=self.meta, metrics=self.metrics, plan=self.plan,
                   log=MappingProxyType({k: _frozen_array(v) for k, v in log.items()}),
                   dims=MappingProxyType({**self.dims, "N": m}), logged_rows=self.n_logged)  # fmt: skip

    def with_metrics(self, metrics: Mapping[str, Any]) -> Run:
        """The same run with ``metrics`` in place of ``metrics.json``'s (recomputed ones: :func:`metrics_from_run`)."""
        return type(self)(path=self.path, meta=self.meta, log=self.log, metrics=_frozen(metrics), plan=self.plan,
                   dims=self.dims, logged_rows=self.logged_rows)  # fmt: skip

    def frames(self) -> Iterator[Frame]:
        """The :class:`quadmj.telemetry.Frame` of every logged step, in order (a replay's feed)."""
        from quadmj.telemetry import frames_from_log

        return frames_from_log(self.log, self.qpos_adr, self.nq, self.nv)

    # ------------------------------------------------------------------ layout (meta.json)
    @property
    def n(self) -> int:
        """Number of control steps read, N (all of the log's unless it was read decimated)."""
        return int(len(self.log["t"]))

    @property
    def n_logged(self) -> int:
        """Number of control steps the run's log holds (:attr:`n` unless it was read decimated)."""
        return self.n if self.logged_rows is None else int(self.logged_rows)

    @property
    def qpos_adr(self) -> int:
        """Address of the free joint in qpos (``meta["qpos_adr"]``, else 0)."""
        return int(self.meta.get("qpos_adr", 0))

    @property
    def nq(self) -> int:
        """Length of qpos (7 for one free joint unless meta.json says otherwise)."""
        return int(self.meta.get("nq", 7))

    @property
    def nv(self) -> int:
        """Length of qvel (6 for one free joint unless meta.json says otherwise)."""
        return int(self.meta.get("nv", 6))

    @property
    def model_path(self) -> str:
        """MJCF path or shipped airframe name the run flew (``meta["model"]``, else ``os4``)."""
        return str(self.meta.get("model", "os4"))

    @property
    def scenario(self) -> str:
        """Scenario name (``meta["scenario"]``; the directory name when absent)."""
        s = self.meta.get("scenario")
        if isinstance(s, Mapping):
            s = s.get("name")
        if s:
            return str(s)
        return self.path.name if self.path is not None else "flight"

    @property
    def seed(self) -> int | None:
        """The flight's seed (``meta["seed"]``), None when not recorded."""
        s = self.meta.get("seed")
        return int(s) if isinstance(s, int) else None

    @property
    def status(self) -> str:
        """Final status (metrics.json's, else meta.json's, else ``unknown``): ok, diverged, crashed, …."""
        if self.metrics and "status" in self.metrics:
            return str(self.metrics["status"])
        return str(self.meta.get("status", "unknown"))

    @property
    def error(self) -> str | None:
        """Why the run ended early (metrics.json's, else meta.json's ``error``), None when it did not."""
        for d in (self.metrics or {}, self.meta):
            if d.get("error"):
                return str(d["error"])
        return None

    # ------------------------------------------------------------------ arrays
    @property
    def t(self) -> np.ndarray:
        """(N,) time [s]."""
        return self.log["t"]

    @property
    def state(self) -> np.ndarray:
        """(N, ns) true full state ``[qpos, qvel, act]`` (MuJoCo layout)."""
        return self.log["state"]

    @property
    def est(self) -> np.ndarray:
        """(N, ns) EKF estimate, the layout of :attr:`state`."""
        return self.log["est"]

    @property
    def ref(self) -> np.ndarray:
        """(N, ns) reference full state, the layout of :attr:`state`."""
        return self.log["ref"]

    @property
    def pos(self) -> np.ndarray:
        """(N, 3) true position [m, world]."""
        a = self.qpos_adr
        return self.log["state"][:, a : a + 3]

    @property
    def quat(self) -> np.ndarray:
        """(N, 4) true attitude (w, x, y, z), body to world."""
        a = self.qpos_adr
        return self.log["state"][:, a + 3 : a + 7]

    @property
    def pos_est(self) -> np.ndarray:
        """(N, 3) estimated position [m, world]."""
        a = self.qpos_adr
        return self.log["est"][:, a : a + 3]

    @property
    def quat_est(self) -> np.ndarray:
        """(N, 4) estimated attitude (w, x, y, z), body to world."""
        a = self.qpos_adr
        return self.log["est"][:, a + 3 : a + 7]

    @property
    def pos_ref(self) -> np.ndarray:
        """(N, 3) reference position [m, world]."""
        a = self.qpos_adr
        return self.log["ref"][:, a : a + 3]

    @property
    def pos_err(self) -> np.ndarray:
        """(N,) tracking error ``|pos - pos_ref|`` [m]."""
        return np.linalg.norm(self.pos - self.pos_ref, axis=1)

    @property
    def P_pos(self) -> np.ndarray:
        """(N, 3, 3) EKF position covariance [m^2, world]."""
        return self.log["P_pos"]

    @property
    def ctrl(self) -> np.ndarray:
        """(N, nu) applied actuator controls (MuJoCo units; newtons for the shipped rotors)."""
        return self.log["ctrl"]

    @property
    def thrust(self) -> np.ndarray:
        """(N, nr) rotor thrusts [N] as MuJoCo applied them (older runs: the ``act`` part of the state)."""
        if "thrust" in self.log:
            return self.log["thrust"]
        return self.log["state"][:, self.nq + self.nv :]

    @property
    def energy(self) -> np.ndarray:
        """(N,) rotor energy used so far [J]."""
        return self.log["energy"]

    @property
    def nis(self) -> np.ndarray:
        """(N,) normalized innovation squared (NaN on steps without an update)."""
        return self.log["nis"]

    @property
    def nis_dof(self) -> np.ndarray:
        """(N,) the NIS's degrees of freedom (0 without an update)."""
        return self.log["nis_dof"]

    @property
    def nees(self) -> np.ndarray:
        """(N,) normalized estimation error squared against the truth."""
        return self.log["nees"]


def read_json(path: Path) -> dict:
    """One of a run's JSON files as a dict; every way it can be wrong is a :class:`RunLogError` naming it.

    Raises
    ------
    RunLogError
        Unreadable, too large, not UTF-8 text, not JSON, not a JSON object, or a ``status`` that is not a string.
    """
    text = read_text(path, what="run's JSON file", max_bytes=JSON_MAX_BYTES, error=RunLogError)
    try:
        obj = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise RunLogError(f"{path}: unreadable JSON ({' '.join(str(exc).split())[:200]})") from None
    if not isinstance(obj, dict):
        raise RunLogError(f"{path}: expected a JSON object, found {type(obj).__name__}")
    if "status" in obj and not isinstance(obj["status"], str):
        raise RunLogError(f"{path}: 'status' must be a string, got {obj['status']!r}")
    return obj


def load_run(
    path: str | os.PathLike, need_metrics: bool = False, allow_empty: bool = False, max_rows: int | None = None
) -> Run:
    """Read a run directory into a :class:`Run` (a run cut short too: its committed chunks, with its status).

    Parameters
    ----------
    path : str or os.PathLike
        The directory ``quadmj fly`` wrote.
    need_metrics : bool
        Refuse a run without ``metrics.json`` (reports need it; a viewer or the ``.rrd`` writer, which
        may run before the run log is finalized, does not).
    allow_empty : bool
        Accept a log of no control step (a flight that failed at its first step).
    max_rows : int, optional
        Read at most this many control steps: a longer log is read chunk by chunk keeping every k-th step
        (k = ceil(N / max_rows)) and the last, so memory stays within ``max_rows`` steps (viewers and figures of
        long flights; :attr:`Run.n_logged` is the log's own count). Default: every step.

    Raises
    ------
    RunLogError
        One line naming the file and what is wrong: the directory or a file missing; a JSON file binary,
        truncated, not an object or with an entry of the wrong type; the log truncated or corrupt, lacking an
        array, with arrays of other lengths or shapes than the schema's, or with no step; ``meta.json``'s
        layout (nq, nv, na, qpos_adr) not fitting the log's state columns; a malformed plan.
    """
    p = Path(path)
    if not p.is_dir():
        why = "no such directory" if not p.exists() else "a file"
        raise RunLogError(f"{p}: not a run directory ({why})")
    mp = p / "meta.json"
    if not mp.exists():
        raise RunLogError(f"{p}: meta.json is missing (not a run directory written by quadmj fly)")
    meta = read_json(mp)
    check_types(meta, mp, META_TYPES)
    if meta.get("kind") == "sweep":  # its log is not missing: a sweep keeps no flight's log
        raise RunLogError(f"{p}: a sweep directory (status {meta.get('status', 'unknown')}), not one flight's run: "
                          "its results are campaign.csv, results.parquet and the figures in it; to watch a flight, "
                          "fly its seed with quadmj fly")  # fmt: skip
    if meta.get("kind") == "compare":  # the three flights are its sub-directories
        flown = [str(p / str(f)) for f in meta.get("flights", []) if (p / str(f) / "meta.json").exists()]
        raise RunLogError(f"{p}: a quadmj compare directory (status {meta.get('status', 'unknown')}), not one "
                          f"flight's run: its flights are {', '.join(flown) or 'not written yet'}")  # fmt: skip
    lp = storage.log_path(p)
    if not storage.exists(p):
        why = meta.get("error")
        hint = {"running": "; the flight never finished a chunk (killed, or still flying)"}.get(meta.get("status"), "")
        raise RunLogError(f"{lp}: missing (run status: {meta.get('status', 'unknown')}){hint}"
                          + (f"; the run's error: {why}" if isinstance(why, str) and why else ""))  # fmt: skip
    if max_rows is not None and max_rows < 1:
        raise RunLogError(f"max_rows must be >= 1, got {max_rows}")
    logged = None
    if max_rows is not None and (logged := storage.committed_rows(p)) > max_rows:
        arrays = _strided(p, logged, max_rows)
    else:
        arrays = storage.read_arrays(p)
        logged = None
    dims = check_log(arrays, meta, lp, mp)
    metrics = None
    xp = p / "metrics.json"
    if xp.exists():
        metrics = read_json(xp)
        check_types(metrics, xp, METRICS_TYPES)
    elif need_metrics:
        raise RunLogError(f"{xp}: missing (run status: {meta.get('status', 'unknown')})")
    if dims["N"] == 0 and not allow_empty:
        raise RunLogError(f"{lp}: holds no control step (run status: {meta.get('status', 'unknown')})")
    plan = None
    plan_file = meta.get("plan_file")
    if plan_file:
        plan = read_json(p / str(plan_file))
        check_plan(plan, p / str(plan_file))
    return Run(
        path=p, meta=_frozen(meta), metrics=_frozen(metrics), plan=_frozen(plan),
        log=MappingProxyType({k: _frozen_array(v) for k, v in arrays.items()}), dims=MappingProxyType(dims),
        logged_rows=logged,
    )  # fmt: skip


def _strided(p: Path, n: int, max_rows: int) -> dict[str, np.ndarray]:
    """Every k-th row of the log and its last (k = ceil(n / max_rows)), read chunk by chunk: at most max_rows + 1."""
    k = -(-n // max_rows)
    parts: dict[str, list[np.ndarray]] = {}
    r0 = 0
    for chunk in storage.iter_chunks(p):
        m = len(chunk["t"]) if "t" in chunk else 0
        m = min(m, n - r0)  # chunks committed after the count was taken are left out
        if m <= 0:
            break
        idx = np.arange((-r0) % k, m, k)
        if r0 + m == n and (n - 1) % k:
            idx = np.r_[idx, m - 1]
        for name, v in chunk.items():
            if v.ndim >= 1 and len(v) == len(chunk["t"]):
                parts.setdefault(name, []).append(v[idx])
            elif name not in parts:
                parts[name] = [v]  # an array of an old run with its own length (reference_path)
        r0 += m
    return {name: np.concatenate(v) if len(v) > 1 else np.array(v[0]) for name, v in parts.items()}


def cut_short(run: Run) -> str | None:
    """One line saying that ``run`` did not end as a flight ends (None when it did).

    A flight writes ``metrics.json`` when it ends, whatever the end, so a run without it was cut short:
    with ``meta.json`` still ``running``, the process was killed or crashed before the flight ended (or
    it is still flying); otherwise the file was lost. (``running`` beside a ``metrics.json`` is a
    flight that ended, killed in the instant between its last two writes: not cut short.) The line
    gives how far the log goes and says that the metrics are recomputed from it
    (:func:`metrics_from_run`).
    """
    if run.metrics is not None:
        return None
    status = run.meta.get("status", "unknown")
    n = run.n_logged
    t = f"t = {float(run.t[-1]):.3f} s" if run.n else "t = 0"
    if status == "running":
        return (f"the run was cut short at {t}, {n} steps: meta.json still says 'running' and there is no "
                "metrics.json, so the process ended without finishing: killed or crashed (or it is still flying); "
                "its metrics are recomputed from the log")  # fmt: skip
    return f"metrics.json is missing (run status: {status}); the metrics are recomputed from the log ({n} steps, {t})"


def _settle_time(meta: Mapping[str, Any]) -> float:
    """``run.settle_time`` of the run's config in meta.json, else the config's default [s]."""
    run = (meta.get("config") or {}).get("run") if isinstance(meta.get("config"), Mapping) else None
    v = run.get("settle_time") if isinstance(run, Mapping) else None
    if isinstance(v, int | float) and not isinstance(v, bool):
        return float(v)
    from quadmj.config import RunConfig

    return float(RunConfig().settle_time)


def _helix_radius(meta: Mapping[str, Any]) -> float | None:
    cfg = meta.get("config")
    ref = cfg.get("reference") if isinstance(cfg, Mapping) else None
    if isinstance(ref, Mapping) and ref.get("kind") == "helix" and isinstance(ref.get("radius"), int | float):
        return float(ref["radius"])
    return None


def metrics_from_run(run_dir: str | os.PathLike) -> dict:
    """The metrics of a run recomputed from its log, chunk by chunk (memory bounded by one chunk).

    For a run whose ``metrics.json`` is missing, or was never written because the process was killed:
    the same keys as the flight's own (:func:`quadmj.metrics.compute_metrics`, with the settle time and the
    helix radius of the config in ``meta.json``), the run's status (``meta.json``'s, ``running`` for a
    killed run) and ``recomputed`` saying so; the wall time is unknown (``wall_time_s`` and ``rtf`` None).
    Nothing is written.

    Raises
    ------
    RunLogError
        The run cannot be read (as :func:`load_run` says); the first chunk is checked against the schema.
    """
    from quadmj.metrics import METRICS_ARRAYS, MetricsAccumulator  # its scipy import only when recomputing

    p = Path(run_dir)
    mp = p / "meta.json"
    if not mp.is_file():
        raise RunLogError(f"{p}: meta.json is missing (not a run directory written by quadmj fly)")
    meta = read_json(mp)
    check_types(meta, mp, META_TYPES)
    lp = storage.log_path(p)
    if not storage.exists(p):
        raise RunLogError(f"{lp}: missing (run status: {meta.get('status', 'unknown')})")
    first = next(storage.iter_chunks(p))
    dims = check_log(first, meta, lp, mp)  # every chunk has the first one's arrays and shapes (storage's rule)
    nx = layout_dims(meta).get("nx", dims.get("nx"))
    if nx is None:
        raise RunLogError(f"{mp}: gives no layout (nq, nv, na) and the log no P_diag: the NEES dof is unknown")
    acc = MetricsAccumulator(int(meta.get("qpos_adr", 0)), int(nx), _settle_time(meta), _helix_radius(meta))
    for chunk in storage.iter_chunks(p, METRICS_ARRAYS):
        acc.add(chunk)
    status = str(meta.get("status", "unknown"))
    out = acc.result(0.0, status)
    out["nees_dof"] = int(nx)
    out["wall_time_s"] = None
    out["rtf"] = None
    if isinstance(meta.get("error"), str):
        out["error"] = meta["error"]
    out["recomputed"] = "from the log's chunks, the run's metrics.json being " + (
        "absent" if not (p / "metrics.json").exists() else "superseded")  # fmt: skip
    return out


def check_plan(plan: Mapping[str, Any], where: str | os.PathLike = "plan") -> dict[str, np.ndarray]:
    """The knot arrays of a plan (``t`` (K,) [s], ``r``, ``thrust`` (K, 3) [m], [N], world), checked.

    Raises
    ------
    RunLogError
        The plan lacks one of them or their shapes disagree.
    """
    try:
        t = np.asarray(plan["t"], dtype=float)
        r = np.asarray(plan["r"], dtype=float)
        thrust = np.asarray(plan["thrust"], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise RunLogError(f"{where}: not a plan (needs t, r, thrust): {exc}") from None
    if r.ndim != 2 or r.shape[1] != 3 or thrust.shape != r.shape or t.shape != (len(r),):
        raise RunLogError(f"{where}: plan arrays disagree: t {t.shape}, r {r.shape}, thrust {thrust.shape}")
    return {"t": t, "r": r, "thrust": thrust}


def is_run_dir(path: str | os.PathLike) -> bool:
    """True when ``path`` looks like a run directory (has ``meta.json`` and a log)."""
    p = Path(path)
    return (p / "meta.json").is_file() and storage.exists(p)


def sibling_runs(run_dir: str | os.PathLike) -> list[Path]:
    """Run directories beside ``run_dir`` (in the same ``runs/`` folder), sorted by name, itself included.

    Only the two files' presence is checked (:func:`is_run_dir`); an entry of the folder that cannot
    be examined is left out, and a folder that cannot be listed gives ``run_dir`` alone.
    """
    p = Path(run_dir).resolve()
    found: list[Path] = []
    try:
        entries = list(p.parent.iterdir())
    except OSError:
        entries = []
    for d in entries:
        try:
            if d.is_dir() and is_run_dir(d):
                found.append(d)
        except OSError:
            continue
    if p not in found:
        found.append(p)
    return sorted(found, key=lambda d: d.name)


def probe_run(run_dir: str | os.PathLike) -> str | None:
    """Why a run directory cannot be replayed, from a cheap look (None when it looks readable).

    Reads ``meta.json`` (small) and the log's table of contents (not its arrays): a file that is not JSON,
    a log that is damaged or lacks a required array of the schema is reported. A run that passes may still
    fail to load (a damaged array); :func:`load_run` then says so.
    """
    p = Path(run_dir)
    try:
        read_json(p / "meta.json")
        names = storage.array_names(p)
    except RunLogError as exc:
        return str(exc)
    missing = [k for k in REQUIRED if k not in names]
    if missing:
        return f"{storage.log_path(p)}: lacks the arrays {missing}"
    return None


def probe_runs(runs: list[Path]) -> dict[str, str]:
    """``{name: reason}`` of the runs among ``runs`` that :func:`probe_run` finds unreadable."""
    out = {}
    for r in runs:
        why = probe_run(r)
        if why is not None:
            out[r.name] = why
    return out
