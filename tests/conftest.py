"""Shared fixtures: the test town and its routes, a tick builder for the criteria, and a CLI runner.

Closed-loop drives are marked `slow`; `pytest -m "not slow"` runs the rest in under a minute.
"""
from __future__ import annotations

import testbed.cpu  # noqa: F401  (first: the CPU code paths are pinned before numpy or torch load)

import subprocess  # isort: skip
import sys
from pathlib import Path

import numpy as np
import pytest

from testbed.criteria import Tick
from worlds.catalog import load_town
from worlds.routes import load_route

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def town1():
    """The test town."""
    return load_town("town1")


@pytest.fixture(scope="session")
def route0():
    """The headline route, town1/route0."""
    return load_route("town1/route0")


@pytest.fixture(scope="session")
def smoke():
    """The short test route, town1/smoke."""
    return load_route("town1/smoke")


def along(route, dt=0.1, speed=0.0, lateral=None, lights=None, town=None, upto=None, yaw=None):
    """Ticks visiting each route waypoint in turn (just past it), optionally shifted sideways (left +, metres)
    by `lateral(i)`, with light states `lights(i)` (default all green) and heading `yaw(i)` (default the route's)."""
    n = len(route.waypoints) if upto is None else upto
    states = ["green"] * len(town.lights) if town is not None else []
    for i in range(n):
        wp, f = route.waypoints[i], route.forward[i]
        left = np.array([-f[1], f[0]])
        off = 0.0 if lateral is None else lateral(i)
        p = wp + 0.01 * f + off * left
        heading = float(np.arctan2(f[1], f[0])) if yaw is None else yaw(i)
        yield Tick(i, i * dt, float(p[0]), float(p[1]), heading, speed, [], lights(i) if lights else states)


@pytest.fixture
def ticks_along():
    """The tick builder `along(route, ...)`: a synthetic drive along a route for the criteria."""
    return along


@pytest.fixture
def cli():
    """Run `python -m MODULE ARGS...` in the repository root; returns the CompletedProcess (text)."""

    def run(module: str, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", module, *args], cwd=REPO, capture_output=True, text=True, env=env)

    return run
