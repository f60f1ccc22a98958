"""Shared fixtures: the shipped airframes, loaded once per session."""

from __future__ import annotations

import os
import signal

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

# A suite started as a background job of a script (`make test &`, nohup) inherits SIGINT (and under nohup SIGHUP)
# ignored, and so would every process it starts: the Ctrl-C and hang-up tests would then test nohup, not quadmj.
# The tests ask what quadmj does with the signals a terminal sends, so they start from the default dispositions.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
if signal.getsignal(signal.SIGHUP) is signal.SIG_IGN:
    signal.signal(signal.SIGHUP, signal.SIG_DFL)

from quadmj.plant import Plant  # noqa: E402


@pytest.fixture(scope="session")
def os4() -> Plant:
    return Plant.from_path("os4")


@pytest.fixture(scope="session")
def x250() -> Plant:
    return Plant.from_path("x250")


@pytest.fixture(scope="session")
def os4_paper() -> Plant:
    """The seed's airframe with the seed's physics: no fluid drag, no rotor drag."""
    return Plant.from_path("os4", aero=False)


def pytest_collection_modifyitems(config, items) -> None:
    """The modules that hold a long campaign (a test marked ``slow``) run first, each whole, in their own order.

    On both cores (``make test``: pytest-xdist's worksteal) the first worker starts with them and the other worker
    takes tests from the end of its queue when its own run out: a campaign started last would end the suite alone
    on one core (the installed wheel's first flight compiles the loop for 1-2 min). Among them the modules whose
    tests share the Dask cluster (tests/reliability/conftest.py) come last and together, so that one cluster
    serves them all and is closed after them, not kept idling to the end of the session. Nothing else changes: a
    module's tests keep their order and stay together (their module fixtures are set up once).
    """
    heavy = {item.nodeid.split("::")[0] for item in items if item.get_closest_marker("slow")}
    cluster = {item.nodeid.split("::")[0] for item in items if "dask_client" in getattr(item, "fixturenames", ())}

    def rank(item) -> tuple[bool, bool]:
        module = item.nodeid.split("::")[0]
        return module not in heavy, module in cluster

    items.sort(key=rank)  # stable: the order is kept otherwise
