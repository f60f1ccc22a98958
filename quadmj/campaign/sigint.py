"""Ctrl-C belongs to the client: the worker processes of a local cluster ignore SIGINT.

A terminal's Ctrl-C goes to the whole foreground process group, and a ``LocalCluster``'s worker processes are in
the sweep's group: each died with a ``KeyboardInterrupt`` traceback on stderr while the client was still asking
for their results. With SIGINT ignored in the workers, the client alone is interrupted; it keeps the flights
that came back, cancels the others and closes the cluster (which ends the workers by SIGTERM).

A worker is covered from birth by :func:`sigint_ignored` around the cluster's start (an ignored signal stays
ignored across ``exec``, and Python then installs no handler of its own), and a worker the nanny restarts after
a crash by :class:`IgnoreSigint`, which the scheduler hands to every worker that joins. This module imports
``distributed``; only :func:`quadmj.campaign.runner.start_client` imports it, when it starts a local cluster.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

from distributed.diagnostics.plugin import WorkerPlugin

__all__ = ["IgnoreSigint", "sigint_ignored"]


class IgnoreSigint(WorkerPlugin):
    """A worker plugin: the worker process ignores SIGINT from its set-up on (run in its main thread)."""

    name = "quadmj-ignore-sigint"

    def setup(self, worker) -> None:
        """Ignore SIGINT in this worker process (a restarted worker is born with Python's handler)."""
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def sigint_ignored() -> Iterator[None]:
    """SIGINT ignored in this process for the block (the worker processes spawned in it inherit that).

    A Ctrl-C during the block is lost, not deferred: the block is the cluster's start, before any flight.
    Outside the main thread (where no signal disposition can be changed) it does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
