"""Closed-loop smoke in dense traffic: the expert finishes town1/smoke cleanly, deterministically."""

import numpy as np
import pytest

from agents.expert import Expert
from testbed.runner import run_route, without_wall_clock
from worlds.routes import load_route


@pytest.fixture(scope="module")
def runs():
    route = load_route("town1/smoke")
    return run_route(Expert(), route, seed=3, progress=False), run_route(Expert(), route, seed=3, progress=False)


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
    a, b = runs
    assert without_wall_clock(a.result) == without_wall_clock(b.result)
    for key in a.trace:
        assert np.array_equal(a.trace[key], b.trace[key]), key
    assert all(np.array_equal(x[1], y[1]) for x, y in zip(a.snapshots, b.snapshots))


def test_observation_contract():
    from testbed.sim import Simulation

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


@pytest.fixture(scope="module")
def learned_runs():
    """The two learned agents on town1/smoke, seed 0: one drive each, shared by the tests below."""
    from agents.registry import load_agent

    return {name: run_route(load_agent(name), load_route("town1/smoke"), seed=0, progress=False).result for name in ("fuser", "safety")}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fuser", "safety"])
def test_learned_agent_completes_smoke(name, learned_runs):
    """The shipped weights drive town1/smoke, in a town never seen in training, to the end."""
    r = learned_runs[name]
    assert r["route_completion"] == 100.0, (r["status"], r["route_completion"], r["infractions"])
    assert r["status"] == "completed"


@pytest.mark.slow
@pytest.mark.golden
@pytest.mark.parametrize("name", ["fuser", "safety"])
def test_golden_result(name, learned_runs, golden):
    """The run's result.json (minus wall-clock keys) hashes to the committed digest, on any x86-64 machine set up
    with the README's command."""
    r = learned_runs[name]
    golden(name, f"on town1/smoke seed 0: frames {r['frames']}, DS {r['driving_score']}, sim {r['sim_seconds']} s", without_wall_clock(r))
