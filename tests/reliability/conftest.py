"""Shared fixtures of the reliability campaigns: one two-worker Dask cluster for the tests that use it, in a row."""

from __future__ import annotations

import contextlib

import pytest

_CLUSTER: dict = {}  # "client" and the "stack" that closes it, while a cluster is up


def uses_cluster(item: pytest.Item) -> bool:
    """Whether a test takes the shared cluster (:func:`dask_client`)."""
    return "dask_client" in getattr(item, "fixturenames", ())


def _close() -> None:
    stack = _CLUSTER.pop("stack", None)
    _CLUSTER.clear()
    if stack is not None:
        stack.close()


@pytest.fixture
def dask_client():
    """A LocalCluster of 2 processes (the CI's 2 cores) on 127.0.0.1, started once for the tests that use it.

    Starting it costs ~5 CPU-s and its workers' first flights load the compiled loop; idle, the three processes
    still take ~2.6 CPU-s a minute. So it is not kept to the end of the session: it is closed after a test when
    the next test's module has no test that uses it (tests/conftest.py runs those modules one after the other).
    """
    if "client" not in _CLUSTER:
        from quadmj.campaign import start_client

        stack = contextlib.ExitStack()
        _CLUSTER["client"] = stack.enter_context(start_client(workers=2))
        _CLUSTER["stack"] = stack
    return _CLUSTER["client"]


@pytest.hookimpl(trylast=True)
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None) -> None:
    """Close the cluster once no test of the next one's module uses it (and after the last test)."""
    if not _CLUSTER:
        return
    if nextitem is None:
        _close()
        return
    session = item.session
    modules = getattr(session, "_quadmj_cluster_modules", None)
    if modules is None:
        modules = {i.nodeid.split("::")[0] for i in session.items if uses_cluster(i)}
        session._quadmj_cluster_modules = modules
    if nextitem.nodeid.split("::")[0] not in modules:
        _close()


def pytest_sessionfinish(session: pytest.Session) -> None:
    """A cluster still up (the session stopped early: -x, Ctrl-C) is closed with it."""
    _close()
