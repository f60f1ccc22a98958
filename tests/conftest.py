"""Shared fixtures: the shipped airframes, loaded once per session."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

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
