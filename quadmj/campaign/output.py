"""The sweep directory: rows as the flights finish, the rest once they are done; read back; the campaign as text.

While the flights run, :class:`RowLog` writes the finished flights' rows to ``rows/`` (one small Parquet file
per batch, each written whole under a temporary name and renamed: a file there is never half-written), so a
sweep killed at any moment keeps them; :func:`read_rows` reads them back as one table. Then
:func:`write_sweep` writes::

    meta.json          first (status running), then ok / interrupted / terminated; the faults and their overrides
    results.parquet    one row per flight: seed, fault, status, error, every scalar metric (rows/ removed then)
    results.csv        the same table
    campaign.csv/json  per fault: survivals, peak position error, time to return within 5 cm
    consistency.npz    per fault: ANEES and ANIS over time with their chi-square bands
    summary.json       band fractions and the campaign table
    rmse.png, consistency.png, survival.png

The figures are drawn by :mod:`quadmj.viz.campaign_figures`, imported only when they are written, so the
core imports without the viewers' package; :func:`read_sweep` is what they are drawn from again
(:func:`replot`).

What an end leaves: a finished, Ctrl-C'd (``interrupted``) or SIGTERM'd (``terminated``) sweep (the flights done by
then) has every file
above and no ``rows/``; a sweep killed outright (SIGKILL, power loss) keeps ``meta.json`` saying ``running``
and ``rows/``, the rows of every flight finished up to :attr:`RowLog.every_s` before the kill (the NEES / NIS
series of those flights were in the client's memory only: no consistency.npz).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from quadmj import signals
from quadmj.campaign.stats import RECOVERY_TOL_M, Consistency, by_fault, campaign_table, consistency
from quadmj.campaign.tasks import FlightSummary, FlightTask, SweepResult, one_line
from quadmj.config import to_dict
from quadmj.errors import RunLogError
from quadmj.runlog import RunDir, default_runs_dir, git_commit, versions

__all__ = [
    "ROWS_DIR",
    "RowLog",
    "read_rows",
    "write_sweep",
    "open_sweep_dir",
    "sweep_meta",
    "read_sweep",
    "replot",
    "format_campaign",
]

ROWS_DIR = "rows"  # the finished flights' rows while a sweep runs (and after a kill): rows/part-NNNNNN.parquet

_SERIES = ("t", "runs", "anees", "anees_lo", "anees_hi", "anis", "anis_lo", "anis_hi")  # consistency.npz, per arm


def _table(rows: list[dict]):
    import pyarrow as pa

    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    data = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        if any(isinstance(v, float) for v in vals) and all(v is None or isinstance(v, int | float) for v in vals):
            vals = [None if v is None else float(v) for v in vals]
        elif any(isinstance(v, str) for v in vals) and not all(v is None or isinstance(v, str) for v in vals):
            vals = [None if v is None else str(v) for v in vals]  # words and numbers in one column: words
        data[c] = pa.array(vals)
    return pa.table(data)


def _write_parquet(table, path: Path) -> None:
    """``table`` to ``path`` whole or not at all: written under ``<name>.tmp``, then renamed (atomic on POSIX)."""
    import pyarrow.parquet as pq

    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


class RowLog:
    """The finished flights' rows, written to ``<sweep>/rows/`` while the sweep runs.

    :meth:`add` (the :func:`~quadmj.campaign.runner.run_sweep` ``sink``) queues a row; a background thread
    writes the queued rows every ``every_s`` seconds as one Parquet file ``rows/part-NNNNNN.parquet``
    (temporary name, then renamed), and :meth:`close` writes the rest. So a sweep killed outright loses at
    most the rows of its last ``every_s`` seconds, and the files grow with the sweep's duration divided by
    ``every_s``, not with its flights (a file per flight would be a million files for a million flights).
    Use it as a context manager.

    Parameters
    ----------
    path : path
        The sweep directory (``rows/`` is made in it).
    every_s : float
        Longest time a finished row waits in memory [s].

    Raises
    ------
    RunLogError
        ``rows/`` cannot be made.
    """

    def __init__(self, path: str | os.PathLike, every_s: float = 2.0) -> None:
        self.dir = Path(path) / ROWS_DIR
        self.every_s = float(every_s)
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunLogError(f"{self.dir}: cannot create it: {exc.strerror or exc}") from None
        self._parts = 0  # files written (the directory is a new sweep's)
        self._queue: list[dict] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="quadmj-rowlog", daemon=True)
        self._thread.start()

    def add(self, summary: FlightSummary) -> None:
        """Queue one finished flight's row (written within ``every_s``)."""
        if self._error is not None:
            raise RunLogError(f"{self.dir}: a batch of rows could not be written: {one_line(self._error)}")
        row = summary.row()
        with self._lock:
            self._queue.append(row)

    def flush(self) -> int:
        """Write the queued rows now, as one file; returns how many."""
        with self._lock:
            rows, self._queue = self._queue, []
            if not rows:
                return 0
            self._parts += 1
            _write_parquet(_table(rows), self.dir / f"part-{self._parts:06d}.parquet")
        return len(rows)

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            try:
                self.flush()
            except Exception as exc:  # noqa: BLE001 - reported by the next add(), in the client's thread
                self._error = exc
                return

    def close(self) -> None:
        """Stop the writer thread and write the rows still queued."""
        self._stop.set()
        self._thread.join()
        self.flush()

    def __enter__(self) -> RowLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_rows(path: str | os.PathLike) -> list[dict]:
    """The results table of a sweep directory, finished or not, one row per flight done, in task order.

    ``results.parquet`` when the sweep wrote it (it finished, or was interrupted by Ctrl-C); otherwise the rows
    ``rows/`` holds (a sweep still running, or killed). Stray ``.tmp`` files (a batch cut short) are ignored.

    Raises
    ------
    RunLogError
        Neither exists, or a file is unreadable.
    """
    import pyarrow.parquet as pq

    p = Path(path)
    try:
        if (p / "results.parquet").is_file():
            return pq.read_table(p / "results.parquet").to_pylist()
        parts = sorted((p / ROWS_DIR).glob("part-*.parquet"))
        if not parts and not (p / ROWS_DIR).is_dir():
            raise RunLogError(f"{p}: no results.parquet and no {ROWS_DIR}/: not a sweep directory, or nothing done")
        rows = [r for f in parts for r in pq.read_table(f).to_pylist()]
    except (OSError, ValueError) as exc:  # pyarrow's ArrowInvalid is a ValueError
        raise RunLogError(f"{p}: unreadable results ({one_line(exc)})") from None
    return sorted(rows, key=lambda r: r["index"])


def write_sweep(
    out: str | os.PathLike | None, result: SweepResult, info: dict | None = None, run_dir: RunDir | None = None
) -> RunDir:
    """Write the sweep directory (see the module docstring); returns it.

    Parameters
    ----------
    out : path or None
        Directory (must not hold a previous run); None: ``runs/<time>_sweep_<scenario>``.
    result : SweepResult
        From :func:`run_sweep`.
    info : dict, optional
        Extra meta.json entries (the command line, say).
    run_dir : RunDir, optional
        A directory whose meta.json was already written (the CLI writes it before the flights).

    Notes
    -----
    A signal (SIGTERM, Ctrl-C) during the write-up waits until every file is written and the status is set
    (:func:`quadmj.signals.deferred`): a sweep directory is never left with half its outputs. The status of a
    sweep ended by a signal is ``interrupted`` (Ctrl-C) or ``terminated`` (SIGTERM, SIGHUP).
    """
    with signals.deferred():
        return _write_sweep(out, result, info, run_dir)


def end_status(interrupted: bool) -> str:
    """A sweep's final status: ``ok``, or how a signal ended it (``interrupted``, ``terminated``)."""
    if not interrupted:
        return "ok"
    return "terminated" if signals.received() in signals.TERMINATING else "interrupted"


def _write_sweep(out, result: SweepResult, info: dict | None, run_dir: RunDir | None) -> RunDir:
    import pyarrow.csv as pcsv

    if run_dir is None:
        run_dir = open_sweep_dir(out, result.tasks)
        run_dir.write_meta(sweep_meta(result.tasks, info))
    p = run_dir.path
    table = _table(result.rows())
    _write_parquet(table, p / "results.parquet")
    pcsv.write_csv(table, p / "results.csv")
    shutil.rmtree(p / ROWS_DIR, ignore_errors=True)  # the batches written while it ran: all in results.parquet
    camp = campaign_table(result)
    pcsv.write_csv(_table([{k: v for k, v in r.items() if k != "statuses"} for r in camp]), p / "campaign.csv")
    run_dir.write_json("campaign.json", {"rows": camp, "tolerance_m": RECOVERY_TOL_M})
    settle = result.tasks[0].cfg.run.settle_time if result.tasks else 0.0
    cons = {label: consistency(g, settle) for label, g in by_fault(result).items()}
    np.savez(p / "consistency.npz", **{
        f"{label}/{name}": getattr(c, name)
        for label, c in cons.items() for name in _SERIES
    })  # fmt: skip
    summary = {
        "flights": len(result.tasks),
        "done": len(result.summaries),
        "wall_s": result.wall_s,
        "cluster": result.cluster,
        "interrupted": result.interrupted,
        "consistency": {label: {"runs": int(c.runs.max()) if len(c.runs) else 0, "t_min_s": c.t_min,
                                "anees_band_frac": c.nees_frac, "anis_band_frac": c.nis_frac}
                        for label, c in cons.items()},
        "campaign": camp,
    }  # fmt: skip
    run_dir.write_json("summary.json", summary)
    durations = {t.fault.label: t.cfg.run.duration for t in result.tasks}
    _figures(p, result.rows(), cons, durations)
    run_dir.set_status(end_status(result.interrupted))
    return run_dir


def open_sweep_dir(out: str | os.PathLike | None, tasks: Sequence[FlightTask]) -> RunDir:
    """The sweep directory: ``out`` (must not hold a run) or ``runs/<time>_sweep_<scenario>``."""
    if out:
        return RunDir.at(Path(out))
    name = tasks[0].cfg.name if tasks else "sweep"
    return RunDir.create(default_runs_dir(), f"sweep_{name}")


def sweep_meta(tasks: Sequence[FlightTask], info: dict | None = None) -> dict:
    """meta.json of a sweep: the base config, every arm with its overrides, the seeds, versions."""
    arms = []
    for task in tasks:
        if not any(a["fault"] == task.fault.label for a in arms):
            arms.append({"fault": task.fault.label, "overrides": list(task.fault.overrides),
                         "onset_s": task.fault.onset, "config": to_dict(task.cfg)})  # fmt: skip
    return {
        "kind": "sweep",
        "scenario": tasks[0].cfg.name if tasks else None,
        "seeds": sorted({t.seed for t in tasks}),
        "flights": len(tasks),
        "faults": arms,
        "series_stride": tasks[0].stride if tasks else None,
        "recovery_tol_m": RECOVERY_TOL_M,
        "versions": versions(),
        "git_commit": git_commit(),
        **(info or {}),
    }


def read_sweep(path: str | os.PathLike) -> tuple[list[dict], dict[str, Consistency], dict[str, float]]:
    """What the figures of a finished sweep directory are drawn from.

    Returns
    -------
    rows : list of dict
        The results table (``results.parquet``), one row per flight.
    cons : dict of str to Consistency
        Per fault arm, ANEES / ANIS over time with their bands (``consistency.npz``, ``summary.json``).
    durations : dict of str to float
        Per fault arm, the flight duration [s] (``meta.json``).

    Raises
    ------
    RunLogError
        A file is missing or unreadable.
    """
    import pyarrow.parquet as pq

    p = Path(path)
    try:
        rows = pq.read_table(p / "results.parquet").to_pylist()
        meta = json.loads((p / "meta.json").read_text())
        summ = json.loads((p / "summary.json").read_text())["consistency"]
        z = np.load(p / "consistency.npz")
    except (OSError, ValueError, KeyError) as exc:
        raise RunLogError(f"{p}: not a complete sweep directory ({one_line(exc)})") from None
    cons = {}
    for label, c in summ.items():
        arrs = [z[f"{label}/{n}"] for n in _SERIES]
        frac = [math.nan if c[k] is None else c[k] for k in ("anees_band_frac", "anis_band_frac")]
        cons[label] = Consistency(*arrs, c["t_min_s"], *frac)
    durations = {a["fault"]: a["config"]["run"]["duration"] for a in meta["faults"]}
    return rows, cons, durations


def replot(path: str | os.PathLike) -> list[Path]:
    """Redraw a finished sweep directory's figures from its results table and consistency series.

    Returns
    -------
    list of Path
        The figures written.

    Raises
    ------
    RunLogError
        Not a complete sweep directory.
    """
    from quadmj.viz.campaign_figures import sweep_figures

    return sweep_figures(Path(path), *read_sweep(path))


def _figures(p: Path, rows: list[dict], cons: dict[str, Consistency], durations: dict[str, float]) -> list[Path]:
    """The sweep's figures, when the viewers' package is installed (it ships with quadmj; the core runs without)."""
    try:
        from quadmj.viz.campaign_figures import sweep_figures
    except ImportError:
        return []
    return sweep_figures(p, rows, cons, durations)


def format_campaign(rows: list[dict]) -> str:
    """The campaign table as aligned text (mm and s)."""

    def mm(v):
        return "-" if v is None else f"{1000 * v:.1f}"

    def sec(v):
        return "-" if v is None else f"{v:.2f}"

    head = ("fault", "survived", "peak err mm (med/max)", "back <5 cm s (med/max)", "recovered", "RMSE mm")
    # Error and recovery statistics are over the survivors (a diverged run has left by definition).
    body = [
        (r["fault"], f"{r['survived']}/{r['runs']}", f"{mm(r['peak_err_median_m'])} / {mm(r['peak_err_max_m'])}",
         f"{sec(r['recovery_median_s'])} / {sec(r['recovery_max_s'])}", f"{r['recovered']}/{r['survived']}",
         mm(r["pos_rmse_median_m"]))
        for r in rows
    ]  # fmt: skip
    if any(r.get("goal_err_median_m") is not None for r in rows):  # plan flights: goal and energy
        head = (*head, "goal err mm (med/max)", "energy J (med)")
        body = [(*b, f"{mm(r.get('goal_err_median_m'))} / {mm(r.get('goal_err_max_m'))}",
                 "-" if r.get("energy_median_J") is None else f"{r['energy_median_J']:.2f}")
                for b, r in zip(body, rows, strict=True)]  # fmt: skip
    if any(r.get("clearance_min_m") is not None for r in rows):  # keep-out zones
        head = (*head, "clearance mm (min)", "entered")
        body = [(*b, mm(r.get("clearance_min_m")), f"{r.get('keepout_entered', 0)}/{r['survived']}")
                for b, r in zip(body, rows, strict=True)]  # fmt: skip
    if any(r.get("landed") or r.get("crashed") for r in rows):  # rotor losses flown down in a relaxed hover
        # landed: touchdown within the landing bound; crashed: on the ground faster (no landing), its worst speed
        head = (*head, "landed", "crashed (max m/s)", "relaxed dev mm (med/max)", "settle s (med)", "spin rad/s",
                "touchdown m/s (max)")  # fmt: skip
        body = [(*b, f"{r.get('landed', 0)}/{r['runs']}",
                 f"{r.get('crashed', 0)}/{r['runs']}" + (f" ({r['crashed_touchdown_max_m_s']:.2f})"
                                                         if r.get("crashed") else ""),
                 f"{mm(r.get('relaxed_peak_dev_median_m'))} / {mm(r.get('relaxed_peak_dev_max_m'))}",
                 sec(r.get("relaxed_settle_median_s")), sec(r.get("spin_rate_median_rad_s")),
                 sec(r.get("touchdown_speed_max_m_s"))) for b, r in zip(body, rows, strict=True)]  # fmt: skip
    w = [max(len(str(x[i])) for x in [head, *body]) for i in range(len(head))]
    return "\n".join("  ".join(str(c).ljust(w[i]) for i, c in enumerate(line)) for line in [head, *body])
