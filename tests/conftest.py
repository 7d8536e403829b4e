"""Shared fixtures: the test town and its routes, a tick builder for the criteria, and a CLI runner.

Closed-loop drives are marked `slow`; `pytest -m "not slow"` runs the rest in under a minute.
"""

from __future__ import annotations

import core.cpu  # noqa: F401  (first: the CPU code paths are pinned before numpy or torch load)

import hashlib  # isort: skip
import importlib.metadata
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

# what requirements.txt installs, by distribution: asking the import system instead (find_spec) would run the set-up's
# start-up hook's finder for gymnasium without the import that registers the env
SETUP = ("numpy", "opencv-python-headless", "pybullet", "torch", "gymnasium", "matplotlib", "scipy")


def _installed(dist: str) -> bool:
    try:
        importlib.metadata.distribution(dist)
    except importlib.metadata.PackageNotFoundError:
        return False
    return True


if missing := [d for d in SETUP if not _installed(d)]:  # a Python without the set-up: one line, exit 2
    sys.stderr.write(f"{sys.executable} lacks {', '.join(missing)}: run `pip install -r requirements.txt` first (README, Quick start)\n")
    raise SystemExit(2)

import numpy as np  # noqa: E402

from sim.criteria import Tick  # noqa: E402
from worlds.catalog import load_town  # noqa: E402
from worlds.routes import load_route  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
GOLDEN = REPO / "tests" / "testbed" / "golden.json"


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


@pytest.fixture
def golden():
    """`check(key, about, *parts)`: the SHA-256 of `parts` (dicts as canonical JSON, arrays as their bytes) must equal
    tests/testbed/golden.json's for `key` (the same bits on any x86-64 machine set up with the README's
    command). Refresh on purpose, in one process: `AD2_REFRESH_GOLDEN=1 pytest -n 0 -m golden`; say why in the commit."""

    def check(key: str, about: str, *parts) -> None:
        h = hashlib.sha256()
        for part in parts:
            h.update(json.dumps(part, sort_keys=True).encode() if isinstance(part, dict) else np.ascontiguousarray(part).tobytes())
        table = json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}
        if os.environ.get("AD2_REFRESH_GOLDEN") == "1":
            from core.io import atomic_write_json

            atomic_write_json(GOLDEN, {**table, key: h.hexdigest()})
            return
        assert table.get(key) == h.hexdigest(), f"{key} changed ({about}); if intended, refresh tests/testbed/golden.json (tests/conftest.py: golden)"

    return check


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Files with a golden drive first, then files with any slow test, then the rest (each group in its usual
    order): the workers pick files in this order, so the long ones start at once and the short ones fill the end."""

    def weight(item: pytest.Item) -> int:
        return 2 if item.get_closest_marker("golden") else 1 if item.get_closest_marker("slow") else 0

    def file(item: pytest.Item) -> str:
        return item.nodeid.split("::")[0]

    heaviest: dict[str, int] = {}
    for item in items:
        heaviest[file(item)] = max(heaviest.get(file(item), 0), weight(item))
    items.sort(key=lambda item: -heaviest[file(item)])  # a stable sort: each group keeps its order
