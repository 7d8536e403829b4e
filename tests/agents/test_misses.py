import numpy as np
import pytest

from agents.safety.misses import GAP, NEAR, count_misses, probe


def test_count_misses_tallies_near_objects_the_map_shows_free():
    # (speed, true free m, seen free m, true free m of pedestrians alone) per frame
    rows = np.array(
        [
            (5.0, 20.0, 20.0, 20.0),  # nothing there, nothing seen
            (5.0, 6.0, 6.0, 20.0),  # seen where it is
            (5.0, 6.0, 6.0 + GAP, 6.0),  # a pedestrian missed, moving
            (0.0, 3.0, 20.0, 20.0),  # a vehicle missed, standing
            (0.0, 3.0, 20.0, 9.0),  # missed: three in a row (a vehicle before a pedestrian)
            (5.0, NEAR + 1, 20.0, 20.0),  # too far to count
            (5.0, 20.0, 5.0, 20.0),  # a phantom
        ]
    )
    m = count_misses("r", 0, rows)
    assert (m.frames, m.near, m.missed, m.missed_moving, m.missed_pedestrian, m.longest_miss, m.phantom) == (7, 4, 3, 1, 1, 3, 1)


@pytest.mark.slow
def test_the_probe_drives_exactly_as_safety_and_records_every_frame():
    """Reading the truth must not change the drive: the probe's result equals testbed.route's for the same run."""
    from agents.safety.agent import Safety
    from sim.runner import run_route, without_wall_clock
    from sim.simulation import SimConfig
    from worlds.routes import load_route

    m, result = probe("town1/smoke", 0, max_frames=120)
    plain = run_route(Safety(), load_route("town1/smoke"), 0, config=SimConfig(traffic="dense"), progress=False, max_frames=120).result
    assert without_wall_clock(result) == without_wall_clock(plain)
    assert m.frames == result["frames"] == 120
    assert m.near >= m.missed >= m.missed_moving >= 0


def test_the_oracle_brakes_for_a_labelled_pedestrian_the_cameras_do_not_show():
    """SafetyOracle's safety rule reads the world: a pedestrian put 4 m ahead (absent from the images) stops it."""
    from dataclasses import replace

    from agents.safety.oracle import SafetyOracle
    from sim.simulation import SimConfig, Simulation
    from worlds.routes import load_route

    sim = Simulation(load_route("town1/smoke"), 0, SimConfig(traffic="none"))
    try:
        obs = sim.reset()
        agent = SafetyOracle()
        agent.reset(sim.route, np.random.default_rng(0))
        for _ in range(60):  # get the car rolling on an empty road
            obs = sim.step(agent.act(obs, sim.world_view()))
        world = sim.world_view()
        assert obs.speed > 1.0
        ahead = np.array([[world.x + 4.0 * np.cos(world.yaw), world.y + 4.0 * np.sin(world.yaw), 0.0, 0.0]])
        free, blocked = (SafetyOracle() for _ in range(2))
        for a in (free, blocked):
            a.reset(sim.route, np.random.default_rng(0))
        assert free.act(obs, world).brake == 0.0
        assert blocked.act(obs, replace(world, pedestrians=ahead)).brake == 1.0
    finally:
        sim.close()
