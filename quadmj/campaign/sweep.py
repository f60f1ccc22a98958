"""A whole sweep, from a resolved base config to a finished sweep directory: ``quadmj sweep`` and :func:`quadmj.sweep`.

:func:`run_campaign` validates every flight (each arm's reference checked against the airframe's limits)
before a cluster starts, starts the cluster (or reaches the scheduler) before a sweep directory exists,
streams each finished flight's row to ``rows/`` and writes the results, the campaign table and the figures.
A Ctrl-C (or SIGTERM) keeps the flights done: every output written from them, the status said, then the
interrupt re-raised.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence

from quadmj import signals
from quadmj.budget import check_sweep
from quadmj.campaign.faultspec import parse_faults
from quadmj.campaign.output import RowLog, open_sweep_dir, sweep_meta, write_sweep
from quadmj.campaign.runner import check_workers, run_sweep, start_client
from quadmj.campaign.tasks import SweepResult, build_tasks, preflight
from quadmj.config import ScenarioConfig
from quadmj.errors import ConfigError, Terminated
from quadmj.flight.progress import sweep_progress
from quadmj.runlog import RunDir, check_out_dir

__all__ = ["run_campaign", "MAX_POINTS"]

MAX_POINTS = 1_000_000  # samples per flight of the NEES/NIS series: beyond a flight's steps they repeat nothing


def run_campaign(
    base: ScenarioConfig, seeds: Sequence[int], faults: Sequence[str] = ("none",), *, points: int = 1000,
    scheduler: str | None = None, workers: int | None = None, out: str | None = None, quiet: bool = True,
    options: dict | None = None,
) -> tuple[SweepResult, RunDir]:  # fmt: skip
    """Fly ``base`` for every seed and fault arm, in parallel on Dask (or ``scheduler="inline"``).

    Parameters
    ----------
    base : ScenarioConfig
        The resolved scenario (:func:`quadmj.flight.setup.resolve`); each arm's overrides and each seed go on top.
    seeds : sequence of int
        Root seeds.
    faults : sequence of str
        Arms in the fault language (``none`` the baseline; ``campaign`` the standard set).
    points : int
        Samples per flight of the NEES/NIS series, in [1, :data:`MAX_POINTS`].
    scheduler : str, optional
        A Dask scheduler's address, ``"inline"`` (no Dask), or None for a local cluster on 127.0.0.1.
    workers : int, optional
        Local cluster processes (default: the usable cores).
    out : str, optional
        The sweep directory (default ``runs/<time>_sweep_<scenario>``).
    quiet : bool
        No progress bar.
    options : dict, optional
        What the caller was given, for ``meta.json``.

    Returns
    -------
    (SweepResult, RunDir)
        Every flight's summary and the sweep directory written.

    Raises
    ------
    ConfigError, ModelError, InfeasibleReference
        Any option or arm refused, before a cluster starts or a directory exists.
    KeyboardInterrupt
        After Ctrl-C (or :class:`~quadmj.errors.Terminated`), once the flights done are written up.
    """
    if not 1 <= points <= MAX_POINTS:
        raise ConfigError(f"--points must be in [1, {MAX_POINTS}], got {points}")
    if scheduler is not None and not scheduler.strip():
        raise ConfigError("--scheduler names no address (an empty string); omit it for a local cluster on 127.0.0.1")
    inline = scheduler == "inline"
    if workers is not None and scheduler is None:
        check_workers(workers)  # before 10^5 processes are spawned
    if inline and workers is not None:
        raise ConfigError("--workers applies to the local cluster, not to --scheduler inline")
    check_out_dir(out)
    arms = parse_faults(list(faults))
    check_sweep(len(seeds), len(arms), points)
    tasks = build_tasks(base, seeds, arms, max_points=points)
    preflight(tasks)
    with contextlib.ExitStack() as stack:
        # The cluster starts (or the scheduler answers) before a sweep directory exists.
        client = None if inline else stack.enter_context(start_client(None if inline else scheduler, workers))
        progress = sweep_progress(quiet)
        rd: RunDir | None = None
        try:  # from the claim on, a Ctrl-C or an error leaves the sweep directory with its status
            # Claimed and its meta.json written whole: a signal that came meanwhile is raised here, inside the try
            # (raised at the claim, before it, the sweep directory was left "running").
            with signals.deferred():
                rd = open_sweep_dir(out, tasks)
                rd.write_meta(sweep_meta(tasks, {"options": dict(options or {})}))
            with RowLog(rd.path) as rows:  # each finished flight's row on disk within 2 s: a kill keeps them
                result = run_sweep(tasks, client=client, progress=progress, inline=inline, sink=rows.add)
            progress.end()  # an interrupted sweep's bar ends before the table and the message
            write_sweep(None, result, run_dir=rd)
        except BaseException as exc:
            progress.end()
            if rd is not None and rd.meta.get("status") in (None, "running"):  # a signal after the write-up leaves it
                status = ("terminated" if isinstance(exc, Terminated) else "interrupted"
                          if isinstance(exc, KeyboardInterrupt) else "crashed")  # fmt: skip
                with signals.deferred():  # a signal after an error waits for its status
                    rd.set_status(status, str(exc) or None)
            raise
    return result, rd
