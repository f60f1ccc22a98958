"""Running a sweep: the worker that flies one task, and the Dask runner that farms the tasks out.

Worker
    :func:`fly_task` flies a :class:`~quadmj.campaign.tasks.FlightTask` without a run directory and sends back
    a :class:`~quadmj.campaign.tasks.FlightSummary` (the whole log stays in the worker); any exception is a
    row. Each worker process keeps the reference and gain schedule of its last
    :data:`SETUP_CACHE_SIZE` setups, so seeds of one arm pay for them once.
Runner
    :func:`run_sweep` maps the tasks on a Dask cluster: a fresh ``LocalCluster`` (:func:`start_client`:
    processes, one thread each, scheduler on 127.0.0.1, no dashboard, SIGINT ignored in the workers), an
    existing scheduler's address, or ``inline`` (one flight after the other in this process, no Dask). Each
    row goes to ``sink`` as it comes back (the sweep directory's ``rows/``); Ctrl-C returns what is done, marked
    interrupted.
Lost workers
    A worker process that dies (killed, out of memory, a crash in native code) takes the flights assigned to
    it; Dask's scheduler runs them again on the other workers, and the nanny starts a new process. A flight
    whose workers died more than ``distributed.scheduler.allowed-failures`` times (default 3: a flight that
    kills every worker it touches) comes back as a :data:`LOST` row with Dask's ``KilledWorker`` message, so
    the table is complete either way. Each row counts the worker deaths it went through (``worker_deaths``,
    from the scheduler's ``remove-worker`` events) and the result lists them (``cluster["lost_workers"]``).
    A finished flight's future is released as soon as its row is taken, so a death re-runs only the flights
    still on that worker, not every flight it ever finished.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import socket
import time
from collections.abc import Callable, Iterator, Sequence

import numpy as np

from quadmj.campaign.stats import fault_response
from quadmj.campaign.tasks import FlightSummary, FlightTask, SweepResult, one_line, setup_key
from quadmj.config import ScenarioConfig
from quadmj.errors import ConfigError, DivergenceError
from quadmj.flight.setup import FlightSetup, build
from quadmj.flight.sim import FlightResult, Status, fly
from quadmj.runlog import Run

__all__ = [
    "LOST",
    "SETUP_CACHE_SIZE",
    "ProgressFn",
    "SinkFn",
    "fly_config",
    "fly_task",
    "worker_name",
    "start_client",
    "check_workers",
    "WORKERS_PER_CORE",
    "LOCAL_CLUSTER_CONFIG",
    "run_sweep",
]

LOST = "lost"  # status of a flight whose workers kept dying (Dask gave up on it: no result came back)
# The local cluster's own bookkeeping, set for its scheduler and workers (the nanny hands it to a restarted one too):
# without a dashboard nobody reads the workers' statistical profiler (a stack sample every 10 ms), and an event-loop
# tick every 1 s instead of 20 ms still catches the loop blocked for the 3 s distributed warns about. Measured on
# two idle workers: 8 CPU-s per minute with distributed's defaults, 2 with these.
LOCAL_CLUSTER_CONFIG = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s"}
SETUP_CACHE_SIZE = 2  # gain schedules kept per worker process (a 100 s helix's is ~30 MB)
SETUP_MEMO_BYTES = 256e6  # computed segments (reference rows and gains) each kept setup may hold for re-use [B]

# Gain schedules of this worker process by setup key, oldest first.
_SETUPS: dict[str, FlightSetup] = {}


def _setup_for(cfg: ScenarioConfig) -> FlightSetup:
    """The reference and gains for ``cfg``, computed once per worker process and reused across seeds."""
    key = setup_key(cfg)
    setup = _SETUPS.get(key)
    if setup is None:
        setup = build(cfg)
        # Keep the computed segments for the next seeds (the reference and gains do not depend on the seed).
        setup.window.memo_bytes = SETUP_MEMO_BYTES
        while len(_SETUPS) >= SETUP_CACHE_SIZE:
            _SETUPS.pop(next(iter(_SETUPS)))
        _SETUPS[key] = setup
        return setup
    # Everything the cached part does not depend on (seed, sensors, noise, EKF, faults) comes from cfg; a
    # reused setup cost this flight nothing. (Faults act on the truth's own model copy, never on this plant.)
    return dataclasses.replace(setup, cfg=cfg, setup_time_s=0.0)


def fly_config(cfg: ScenarioConfig) -> tuple[FlightSetup, FlightResult]:
    """Fly ``cfg`` without a run directory; a divergence returns status ``diverged`` instead of raising.

    Bit-identical to ``fly(prepare(plant, cfg))``: the cached reference and gains do not depend on the seed.
    """
    setup = _setup_for(cfg)
    return setup, fly(setup, raise_on_divergence=False)


def _scalars(metrics: dict) -> dict:
    """The metrics a results row holds: numbers, and words (the relaxed hover's ``relaxed_gains``), not lists."""
    return {
        k: v for k, v in metrics.items()
        if k not in ("status", "error")
        and (v is None or isinstance(v, bool | int | float | str | np.integer | np.floating))
    }  # fmt: skip


def worker_name() -> str:
    """``host:pid`` of this process (the ``worker`` column of the results)."""
    return f"{socket.gethostname()}:{os.getpid()}"


def fly_task(task: FlightTask) -> FlightSummary:
    """Fly one task and summarize it; never raises for a flight that fails (its row says why)."""
    t0 = time.perf_counter()
    base = {"index": task.index, "seed": task.seed, "fault": task.fault.label, "worker": worker_name()}
    try:
        setup, res = fly_config(task.cfg)
    except Exception as exc:  # noqa: BLE001 - any failure of one flight is a row, not a lost sweep
        status = Status.DIVERGED if isinstance(exc, DivergenceError) else Status.CRASHED
        return FlightSummary(**base, status=status, error=f"{type(exc).__name__}: {one_line(exc)}",
                             wall_s=time.perf_counter() - t0)  # fmt: skip
    run = Run.from_arrays(res.meta, res.log, res.metrics)  # the log as every reader sees it (schema-checked)
    n = run.n
    err = run.pos_err if n else np.zeros(0)
    metrics = _scalars(res.metrics)
    metrics["fault_onset_s"] = task.fault.onset
    metrics.update(fault_response(run.t, err, task.fault.onset) if n else
                   {"fault_peak_err_m": math.nan, "recovery_time_s": math.nan})  # fmt: skip
    metrics["end_time_s"] = float(run.t[-1]) if n else 0.0
    sl = slice(0, n, task.stride)
    return FlightSummary(
        **base, status=res.status, error=res.metrics.get("error"), metrics=metrics,
        t=np.asarray(run.t[sl], float), nees=np.asarray(run.nees[sl], float),
        nis=np.asarray(run.nis[sl], float), nis_dof=np.asarray(run.nis_dof[sl], float),
        pos_err=err[sl], dof=setup.plant.nx, wall_s=time.perf_counter() - t0,
    )  # fmt: skip


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


WORKERS_PER_CORE = 4  # local worker processes beyond this many per usable core only queue for the cores


def check_workers(n: int) -> int:
    """``n`` local worker processes, refused below 1 or beyond :data:`WORKERS_PER_CORE` per usable core.

    Raises
    ------
    ConfigError
        Naming the count and the machine's usable cores (100 000 processes would be spawned, not refused, otherwise).
    """
    cores = _cores()
    if n < 1:
        raise ConfigError(f"--workers must be >= 1, got {n}")
    if n > WORKERS_PER_CORE * cores:
        raise ConfigError(f"--workers {n}: this machine has {cores} usable core(s); a local cluster runs at most "
                          f"{WORKERS_PER_CORE * cores} worker processes ({WORKERS_PER_CORE} per core)")  # fmt: skip
    return n


@contextlib.contextmanager
def start_client(scheduler: str | None = None, workers: int | None = None) -> Iterator:
    """A Dask client: on ``scheduler`` (an address) or on a fresh local cluster, closed on exit.

    The local cluster runs ``workers`` processes (default: the usable cores) with one thread each,
    its scheduler on 127.0.0.1 and no dashboard.

    Raises
    ------
    ConfigError
        ``workers`` < 1, or the scheduler cannot be reached.
    """
    import dask
    from distributed import Client, LocalCluster

    from quadmj.campaign.probe import probe_scheduler

    if scheduler:
        if workers is not None:
            raise ConfigError("--workers applies to the local cluster; with --scheduler the cluster has its own")
        probe_scheduler(scheduler)  # bounded: Client's own timeout does not cover a listener that never answers
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(f"cannot reach the Dask scheduler at {scheduler}: {one_line(exc)}") from None
        except Exception as exc:  # noqa: BLE001 - what answered is not a scheduler (an HTTP server: a 3 EiB frame)
            raise ConfigError(f"{scheduler} answered, but not as a Dask scheduler ({type(exc).__name__}: "
                              f"{one_line(exc)}); give the address the scheduler prints (tcp://HOST:8786)") from None
        try:
            yield client
        finally:
            client.close()
        return
    n = _cores() if workers is None else int(workers)
    check_workers(n)
    from quadmj.campaign.sigint import IgnoreSigint, sigint_ignored

    # No dashboard; the scheduler's plain HTTP endpoint (health, metrics) that distributed always starts goes on a
    # free 127.0.0.1 port instead of the default 8787, which another cluster on the machine may hold. The workers
    # ignore SIGINT from birth (and, restarted, from the plugin): a Ctrl-C is the client's to handle.
    with sigint_ignored(), dask.config.set(LOCAL_CLUSTER_CONFIG):
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}, silence_logs=logging.ERROR,
        )  # fmt: skip
    client = Client(cluster)
    try:
        client.register_plugin(IgnoreSigint())
        yield client
    finally:
        client.close()
        cluster.close()


ProgressFn = Callable[[int, int, dict], None]
SinkFn = Callable[[FlightSummary], None]


def _lost(task: FlightTask, exc: BaseException) -> FlightSummary:
    return FlightSummary(task.index, task.seed, task.fault.label, LOST, f"{type(exc).__name__}: {one_line(exc)}")


class _Deaths:
    """Worker deaths seen by the scheduler during a sweep (its ``remove-worker`` events on topic ``all``).

    The handler runs on the client's event-loop thread; a death's event reaches the client before the results
    of the flights it sent elsewhere, so a row's count is complete when the row comes back.
    """

    def __init__(self, owner: dict) -> None:
        self.owner = owner  # future key -> FlightTask
        self.per_flight: dict[int, int] = {}
        self.workers: list[dict] = []

    def __call__(self, event) -> None:
        _, msg = event
        if not isinstance(msg, dict) or msg.get("action") != "remove-worker" or msg.get("expected"):
            return  # a worker retired on purpose (the cluster closing) costs no flight
        keys = set(msg.get("processing-tasks", ())) | set(msg.get("lost-computed-tasks", ()))
        flights = sorted(self.owner[k].index for k in keys if k in self.owner)
        for i in flights:
            self.per_flight[i] = self.per_flight.get(i, 0) + 1
        self.workers.append({"worker": msg.get("worker"), "flights": flights})


def run_sweep(
    tasks: Sequence[FlightTask],
    client=None,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: ProgressFn | None = None,
    inline: bool = False,
    on: Sequence[str] | None = None,
    sink: SinkFn | None = None,
) -> SweepResult:
    """Fly every task, in parallel on Dask (or ``inline``, one after the other in this process).

    Parameters
    ----------
    tasks : sequence of FlightTask
        From :func:`build_tasks`.
    client : distributed.Client, optional
        An existing client (its cluster is reused, not closed).
    scheduler : str, optional
        Scheduler address when no client is given; default a fresh :func:`start_client` local cluster.
    workers : int, optional
        Local-cluster size (default: the usable cores).
    progress : callable, optional
        ``progress(done, total, counts)`` after each flight; ``counts`` maps status to flights.
    sink : callable, optional
        ``sink(summary)`` with each flight's summary as it comes back, before ``progress`` (the sweep
        directory's incremental rows, :class:`quadmj.campaign.output.RowLog`).
    inline : bool
        No Dask at all (debugging, one-flight sweeps).
    on : sequence of str, optional
        Worker addresses the flights are restricted to (default: any worker).

    Returns
    -------
    SweepResult
        Every flight's summary (flights of a worker that died are re-run, or, when Dask gives up on one, a
        ``lost`` row); ``interrupted`` after Ctrl-C, with the flights done by then. ``cluster["lost_workers"]``
        lists each worker that died: its address and the flights it had (``[]`` when none did).

    Notes
    -----
    On Dask, ``client`` is subscribed to the scheduler's ``all`` event topic for the sweep (its ``remove-worker``
    events count the deaths), which replaces a handler the caller may have set on that topic.
    """
    tasks = list(tasks)
    counts: dict[str, int] = {}
    done: dict[int, FlightSummary] = {}
    deaths = _Deaths({})

    def record(s: FlightSummary) -> None:
        s.worker_deaths = deaths.per_flight.get(s.index, 0)
        done[s.index] = s
        counts[s.status] = counts.get(s.status, 0) + 1
        if sink is not None:
            sink(s)
        if progress is not None:
            progress(len(done), len(tasks), dict(counts))

    interrupted = False
    t0 = time.perf_counter()
    if inline:
        info = {"scheduler": "inline", "workers": 1, "lost_workers": []}
        try:
            for task in tasks:
                record(fly_task(task))
        except KeyboardInterrupt:
            interrupted = True
        return _result(tasks, done, time.perf_counter() - t0, info, interrupted)
    with contextlib.ExitStack() as stack:
        if client is None:
            client = stack.enter_context(start_client(scheduler, workers))
        from distributed import as_completed

        info = {"scheduler": client.scheduler.address, "workers": len(client.scheduler_info()["workers"])}
        client.subscribe_topic("all", deaths)  # before the flights: no death goes unseen
        t0 = time.perf_counter()
        futures = client.map(fly_task, tasks, pure=False, workers=list(on) if on else None)
        deaths.owner = {f.key: task for f, task in zip(futures, tasks, strict=True)}
        # Only the flights not yet back are held: a finished flight's result is released from its worker once its
        # row is taken (held, every result would stay in the workers' memory, and a death would re-run them all).
        pending = {f.key: f for f in futures}
        queue = as_completed(futures)
        del futures
        try:
            for fut in queue:
                pending.pop(fut.key, None)
                try:
                    s = fut.result()
                except Exception as exc:  # noqa: BLE001 - Dask gave up on the flight (KilledWorker): a row
                    s = _lost(deaths.owner[fut.key], exc)
                del fut
                record(s)
        except KeyboardInterrupt:
            interrupted = True
            client.cancel(list(pending.values()))
        finally:
            with contextlib.suppress(Exception):  # the scheduler may be gone already
                client.unsubscribe_topic("all")
        info["lost_workers"] = deaths.workers
        return _result(tasks, done, time.perf_counter() - t0, info, interrupted)


def _result(tasks, done, wall, info, interrupted) -> SweepResult:
    return SweepResult(tasks, [done[i] for i in sorted(done)], wall, info, interrupted)
