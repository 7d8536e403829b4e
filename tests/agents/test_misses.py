import numpy as np

from agents.safety.misses import GAP, NEAR, count_misses, probe


def test_count_misses_tallies_near_objects_the_map_shows_free():
    # (speed, true free m, seen free m, true free m of pedestrians alone) per frame
    rows = np.array([
        (5.0, 20.0, 20.0, 20.0),  # nothing there, nothing seen
        (5.0, 6.0, 6.0, 20.0),  # seen where it is
        (5.0, 6.0, 6.0 + GAP, 6.0),  # a pedestrian missed, moving
        (0.0, 3.0, 20.0, 20.0),  # a vehicle missed, standing
        (0.0, 3.0, 20.0, 9.0),  # missed: three in a row (a vehicle before a pedestrian)
        (5.0, NEAR + 1, 20.0, 20.0),  # too far to count
        (5.0, 20.0, 5.0, 20.0),  # a phantom
    ])
    m = count_misses("r", 0, rows)
    assert (m.frames, m.near, m.missed, m.missed_moving, m.missed_pedestrian, m.longest_miss, m.phantom) == (7, 4, 3, 1, 1, 3, 1)


def test_the_probe_drives_exactly_as_safety_and_records_every_frame():
    """Reading the truth must not change the drive: the probe's result equals testbed.route's for the same run."""
    from agents.safety.agent import Safety
    from testbed.runner import run_route
    from testbed.sim import SimConfig
    from worlds.routes import load_route

    wall = {"wall_seconds", "ticks_per_second", "ms_per_stage"}
    m, result = probe("town1/smoke", 0, max_frames=120)
    plain = run_route(Safety(), load_route("town1/smoke"), 0, SimConfig(traffic="dense"), progress=False, max_frames=120).result
    assert {k: v for k, v in result.items() if k not in wall} == {k: v for k, v in plain.items() if k not in wall}
    assert m.frames == result["frames"] == 120
    assert m.near >= m.missed >= m.missed_moving >= 0
