"""safety's lidar walker tracks: person-sized clusters, followed with their velocity, seen by the rule."""

import numpy as np
import pytest

from agents.safety.controller import safe_speed
from agents.safety.walkers import DT, MIN_TICKS, WalkerTracker, clusters

FREE = np.full((3, 20, 20), -10.0)  # a density map with nothing on it
PATH = np.stack([np.arange(1.0, 11.0), np.zeros(10)], 1)  # straight ahead


def person(x: float, y: float) -> np.ndarray:
    """Lidar returns on a person standing at (x, y) (ego frame): a 0.4 m column from 0.4 to 1.7 m."""
    dx, dy, z = np.meshgrid([-0.2, 0.0, 0.2], [-0.2, 0.2], [0.4, 1.0, 1.7])
    return np.stack([(x + dx).ravel(), (y + dy).ravel(), z.ravel()], 1).astype(np.float32)


def wall(x: float, y0: float, y1: float, top: float) -> np.ndarray:
    """Returns on a wall (or, short, a pole) across the view at x from y0 to y1, up to `top` m."""
    y, z = np.meshgrid(np.arange(y0, y1 + 1e-9, 0.3), np.arange(0.4, top, 0.5))
    return np.stack([np.full(y.size, x), y.ravel(), z.ravel()], 1).astype(np.float32)


def test_clusters_keep_people_and_drop_walls_poles_and_the_ground():
    ground = np.array([[6.0, 1.0, 0.0], [7.0, -1.0, 0.05]], np.float32)
    scan = np.vstack([person(6.0, 3.0), wall(10.0, -8.0, 8.0, 4.0), wall(4.0, -6.0, -6.0, 5.0), ground])
    found = clusters(scan)
    assert found.shape == (1, 2) and found[0] == pytest.approx([6.0, 3.0], abs=1e-6)
    # a low wall running away from the car, cut by the 15 m reach to a 0.9 m piece, is still a wall
    x, z = np.meshgrid(np.arange(14.0, 17.0, 0.3), [0.5, 1.0, 1.5])
    radial = np.stack([x.ravel(), np.ones(x.size), z.ravel()], 1).astype(np.float32)
    assert len(clusters(radial)) == 0


def test_a_walker_crossing_is_reported_with_its_velocity_and_a_standing_one_is_not():
    tracker = WalkerTracker()
    for k in range(30):  # the car stands; one walker crosses from the left at 1.3 m/s, one stands by the road
        walking = person(5.6, 4.5 - 1.3 * DT * k)
        pos, vel = tracker.update(np.vstack([walking, person(8.0, -4.0)]), 0.0, 0.3)
        if k < MIN_TICKS - 1:
            assert len(pos) == 0  # not before the track has a history
    assert pos.shape == (1, 2) and pos[0] == pytest.approx([5.6, 4.5 - 1.3 * DT * 29], abs=1e-6)
    assert vel[0] == pytest.approx([0.0, -1.3], abs=1e-6)


def test_odometry_keeps_still_objects_still_while_the_car_drives_and_turns():
    tracker, pose = WalkerTracker(), np.array([0.0, 0.0, 0.0])
    thing = np.array([12.0, 3.0])  # map frame, e.g. a bin or a standing person
    for k in range(40):
        speed, yaw = 1.5, 0.02 * k  # turning left at 0.4 rad/s: without odometry the thing would seem to move at walking pace
        pose = pose + [speed * DT * np.cos(yaw), speed * DT * np.sin(yaw), 0.0]
        c, s = np.cos(yaw), np.sin(yaw)
        local = np.array([[c, s], [-s, c]]) @ (thing - pose[:2])
        pos, _ = tracker.update(person(*local), speed, yaw)
        assert len(pos) == 0
    assert len(tracker.tracks) == 1 and len(tracker.tracks[0].times) > MIN_TICKS  # followed, but not moving
    assert tracker.tracks[0].velocity() == pytest.approx([0.0, 0.0], abs=1e-6)


def test_the_rule_holds_the_car_for_a_walker_coming_into_its_path():
    walker = (np.array([[5.6, 4.5]]), np.array([[0.0, -1.3]]))  # 4.5 m to the left, crossing towards the path
    assert safe_speed(PATH, FREE, 0.0, v_max=6.0)[0] == pytest.approx(6.0)
    assert safe_speed(PATH, FREE, 0.0, v_max=6.0, tracked=walker)[0] == 0.0
    away = (walker[0], -walker[1])  # walking away from the path
    assert safe_speed(PATH, FREE, 0.0, v_max=6.0, tracked=away)[0] == pytest.approx(6.0)
