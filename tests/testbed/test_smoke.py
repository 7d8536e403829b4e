"""Closed-loop smoke in dense traffic: the expert finishes town1/smoke cleanly, deterministically."""

import numpy as np
import pytest

from agents.expert import Expert
from sim.runner import run_route
from sim.sensors import CameraConfig
from sim.simulation import SimConfig
from worlds.routes import load_route

PREFIX = 400  # frames of the second drive, compared with the first's


@pytest.fixture(scope="module")
def runs():
    """The expert on town1/smoke, seed 3, dense traffic, and the first PREFIX frames of the same run again."""
    route, small = load_route("town1/smoke"), SimConfig(camera=CameraConfig(width=64, height=48))  # the expert ignores its cameras
    return run_route(Expert(), route, seed=3, config=small, progress=False), run_route(Expert(), route, seed=3, config=small, progress=False, max_frames=PREFIX)


@pytest.mark.slow
def test_expert_completes_smoke(runs):
    r = runs[0].result
    assert r["traffic"] == "dense" and r["npc_vehicles"] >= 30 and r["pedestrians"] >= 20
    assert r["status"] == "completed"
    assert r["route_completion"] == 100.0
    assert r["infraction_penalty"] == 1.0
    assert r["driving_score"] == 100.0
    assert r["lane_deviation"]["mean_abs"] <= 0.3


@pytest.mark.slow
def test_same_seed_same_run(runs):
    """The same seed gives the same frames, bit for bit: every trace column and every camera snapshot of the prefix."""
    a, b = runs
    assert b.result["frames"] == PREFIX and a.result["frames"] > PREFIX
    for key in a.trace:
        assert np.array_equal(a.trace[key][:PREFIX], b.trace[key]), key
    assert len(b.snapshots) >= 4 and all(np.array_equal(x[1], y[1]) and x[0] == y[0] for x, y in zip(a.snapshots, b.snapshots))


def test_observation_contract():
    from sim.simulation import Simulation

    sim = Simulation(load_route("town1/smoke"), seed=0)
    try:
        obs = sim.reset()
        assert obs.cameras.shape == (3, 96, 160, 3) and obs.cameras.dtype == np.uint8
        assert obs.lidar.dtype == np.float32 and obs.lidar.shape[1] == 3 and len(obs.lidar) > 100
        obs = sim.step(type("C", (), {"steer": 0.0, "throttle": 0.0, "brake": 0.0})())
        r = np.linalg.norm(obs.lidar[:, :2], axis=1)
        assert r.max() <= 50.5
        assert obs.command in ("follow", "left", "right", "straight")
        assert obs.target_point.shape == (2,)
        assert obs.imu.shape == (6,)
        assert abs(obs.gnss[0] - sim.ego.x) < 1.0
    finally:
        sim.close()
