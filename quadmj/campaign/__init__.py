"""Monte Carlo campaigns on Dask: many seeded flights, one row per flight, estimator consistency across runs.

A sweep is a list of :class:`FlightTask` (one scenario config per seed and fault), run by
:func:`run_sweep` on a Dask ``LocalCluster`` (processes, one thread each, scheduler on 127.0.0.1, no
dashboard) or on an existing scheduler, or inline in this process. Every flight comes back as a
:class:`FlightSummary`: its status and error (a divergence or any exception in a worker is a row, never a
lost sweep), its scalar metrics, and decimated NEES / NIS / position-error series, small enough to ship
back for 100 runs of a 100 s flight. :class:`RowLog` writes each finished flight's row as it comes (a killed
sweep keeps them; :func:`read_rows`), :func:`write_sweep` the sweep directory at the end.

Modules, in the order a sweep uses them (each imports only those above it):

- :mod:`~quadmj.campaign.faultspec`: the ``--fault`` language (``rotor:0@5x0.8``, ``campaign``, ...) to
  config overrides (:mod:`quadmj.faultspec`, which ``quadmj fly --fault`` reads too);
- :mod:`~quadmj.campaign.tasks`: seeds, :class:`FlightTask`, :class:`FlightSummary`, :class:`SweepResult`,
  and :func:`preflight`, the refusals before any cluster starts;
- :mod:`~quadmj.campaign.stats`: a flight's fault response, ANEES / ANIS across runs, the campaign table;
- :mod:`~quadmj.campaign.runner`: the worker (:func:`fly_task`) and the Dask runner (:func:`run_sweep`; lost
  workers' flights re-run; :mod:`~quadmj.campaign.sigint` keeps Ctrl-C from the local cluster's workers);
- :mod:`~quadmj.campaign.output`: the sweep directory, written and read back, and the campaign as text.

The figures are :mod:`quadmj.viz.campaign_figures`; the sweep benchmark is :func:`quadmj.bench.bench_sweep`.

Python API::

    from quadmj.campaign import build_tasks, parse_fault, preflight, run_sweep, write_sweep
    tasks = build_tasks("helix-b", range(20), [parse_fault("none"), parse_fault("rotor:0@2.0x0.8")],
                        overrides=["run.duration=6"])
    preflight(tasks)                       # refuse a bad arm before any worker starts
    result = run_sweep(tasks, workers=2)
    write_sweep("runs/my-sweep", result)
"""

from __future__ import annotations

from quadmj.campaign.faultspec import CAMPAIGN, FAULT_SYNTAX, FaultSpec, parse_fault, parse_faults
from quadmj.campaign.output import (
    ROWS_DIR,
    RowLog,
    format_campaign,
    open_sweep_dir,
    read_rows,
    read_sweep,
    replot,
    sweep_meta,
    write_sweep,
)
from quadmj.campaign.runner import (
    LOST,
    ProgressFn,
    SinkFn,
    check_workers,
    fly_config,
    fly_task,
    run_sweep,
    start_client,
)
from quadmj.campaign.stats import (
    RECOVERY_TOL_M,
    Consistency,
    campaign_table,
    consistency,
    fault_response,
    position_error,
)
from quadmj.campaign.tasks import (
    FlightSummary,
    FlightTask,
    SweepResult,
    build_tasks,
    parse_seeds,
    preflight,
    with_overrides,
)

__all__ = [
    "FaultSpec",
    "FAULT_SYNTAX",
    "parse_fault",
    "parse_faults",
    "CAMPAIGN",
    "parse_seeds",
    "FlightTask",
    "FlightSummary",
    "SweepResult",
    "Consistency",
    "build_tasks",
    "with_overrides",
    "preflight",
    "fly_config",
    "fly_task",
    "position_error",
    "fault_response",
    "start_client",
    "check_workers",
    "run_sweep",
    "ProgressFn",
    "SinkFn",
    "consistency",
    "campaign_table",
    "write_sweep",
    "RowLog",
    "read_rows",
    "ROWS_DIR",
    "read_sweep",
    "replot",
    "format_campaign",
    "sweep_meta",
    "open_sweep_dir",
    "RECOVERY_TOL_M",
    "LOST",
]
