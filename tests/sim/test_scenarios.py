"""Small scenarios, each well under a second: NPC vehicles on town1's lane graph without a simulation around them
(a car stops behind a stopped car, at a red light, and yields to a car already in the junction), the collision
tests, and the lidar against one box."""

import numpy as np
import pybullet as pb
import pytest

from sim.collision import StaticWorld, obb_circle_overlap, obb_overlap
from sim.driver import S0
from sim.npc_vehicles import Fleet, Vehicle
from sim.sensors import Lidar, LidarConfig, imu_reading
from sim.vehicle import DT, VehicleState
from worlds.geometry import box_corners

FAR_EGO = VehicleState(x=-1e4, y=-1e4, yaw=0.0)  # an ego no NPC can see
NO_WALKERS = np.zeros((0, 2))


@pytest.fixture(scope="module")
def fleet_town(town1):
    """town1 and a long road lane of it that ends at a signalised junction."""
    lane = next(l for l in town1.lanes if not l.in_junction and l.end_junction >= 0 and l.length > 80 and town1.junctions[l.end_junction].kind == "signal")
    return town1, lane


def fleet_of(town, n: int) -> Fleet:
    fleet = Fleet(town, np.random.default_rng(0))
    fleet.vehicles = [Vehicle(idx=k, length=4.5, width=1.9) for k in range(n)]
    return fleet


def drive(fleet: Fleet, seconds: float, lights: str = "green", town=None) -> None:
    states = [lights] * len(fleet.town.lights)
    for k in range(int(seconds / DT)):
        fleet.step(k * DT, FAR_EGO, NO_WALKERS, states)


def test_a_car_stops_behind_a_stopped_car(fleet_town):
    town, lane = fleet_town
    fleet = fleet_of(town, 2)
    leader, follower = fleet.vehicles
    fleet.place(leader, lane.id, 60.0, speed=0.0)
    leader.v0 = 0.0  # it wants to stand
    fleet.place(follower, lane.id, 10.0, speed=8.0)
    drive(fleet, 25.0)
    gap = leader.s - follower.s - (leader.length + follower.length) / 2
    assert follower.lane == lane.id and follower.v < 0.1 and 0.5 * S0 < gap < 2 * S0, (gap, follower.v)


def test_a_car_stops_at_a_red_light_and_goes_on_green(fleet_town):
    town, lane = fleet_town
    fleet = fleet_of(town, 1)
    (car,) = fleet.vehicles
    fleet.place(car, lane.id, lane.length - 45.0, speed=car.v0 if car.v0 else 6.0)
    drive(fleet, 15.0, lights="red")
    to_line = lane.length - car.s - car.length / 2
    assert car.lane == lane.id and car.v < 0.1 and 0.0 < to_line < 2.0, (to_line, car.v)
    drive(fleet, 8.0, lights="green")
    assert car.lane != lane.id  # through the junction


def test_a_car_yields_to_a_car_already_on_a_conflicting_connector(fleet_town):
    town, lane = fleet_town
    fleet = fleet_of(town, 2)
    waiting, crossing = fleet.vehicles
    fleet.place(waiting, lane.id, lane.length - 30.0, speed=6.0)
    mine = waiting.path[0]
    other = next(c for c in sorted(fleet.conflicts[mine]) if town.lanes[c].length > 15)
    fleet.place(crossing, other, 1.0, speed=0.0)
    crossing.v0 = 0.0  # it stands on the other connector
    drive(fleet, 10.0)
    to_line = lane.length - waiting.s - waiting.length / 2
    assert waiting.lane == lane.id and waiting.v < 0.1 and 0.0 < to_line < 2.0 and waiting.committed < 0
    crossing.v0, crossing.v = 0.0, 0.0
    fleet.place(crossing, town.lanes[other].id, town.lanes[other].length - 0.5, speed=8.0)  # it leaves the junction
    crossing.v0 = 8.0
    drive(fleet, 8.0)
    assert waiting.lane != lane.id


def test_boxes_and_circles_touch_where_they_overlap():
    a = box_corners(0.0, 0.0, 0.0, 4.0, 2.0)
    assert obb_overlap(a, box_corners(3.9, 0.0, 0.0, 4.0, 2.0))
    assert not obb_overlap(a, box_corners(4.1, 0.0, 0.0, 4.0, 2.0))
    assert obb_overlap(a, box_corners(3.2, 0.0, np.pi / 4, 2.0, 2.0)) and not obb_overlap(a, box_corners(3.2, 0.0, 0.0, 2.0, 2.0))  # a corner reaching in
    assert obb_circle_overlap(a, np.array([2.4, 0.0]), 0.5) and not obb_circle_overlap(a, np.array([2.6, 0.0]), 0.5)
    assert obb_circle_overlap(a, np.array([0.5, 0.2]), 0.01)  # inside


def test_the_static_world_stops_a_box_at_a_building_and_a_pole(town1):
    world = StaticWorld.from_town(town1)
    b, p = town1.buildings[0], town1.props[0]
    at = box_corners(b.x, b.y, b.yaw, 4.9, 2.1)
    assert world.hits(at, np.array([b.x, b.y]), 2.7)
    pole = box_corners(p.x + 2.45 + p.radius - 0.05, p.y, 0.0, 4.9, 2.1)  # its front bumper just touches the pole
    assert world.hits(pole, np.array([p.x + 2.4 + p.radius, p.y]), 2.7)
    far = box_corners(-1e4, -1e4, 0.0, 4.9, 2.1)
    assert not world.hits(far, np.array([-1e4, -1e4]), 2.7)


def test_the_lidar_sees_a_box_ahead_and_the_ground_elsewhere():
    client = pb.connect(pb.DIRECT)
    try:
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.5, 2.0, 1.5], physicsClientId=client)
        pb.createMultiBody(0, shape, basePosition=[10.5, 0.0, 1.5], physicsClientId=client)
        lidar = Lidar(client, LidarConfig())
        front = lidar.scan_world(0.0, 0.0, 0.0, 0)
        ahead = front[(np.abs(front[:, 1]) < 1.5) & (front[:, 2] > 0.2)]
        assert len(ahead) > 10 and np.allclose(ahead[:, 0], 10.0, atol=0.05)  # the box's near face
        rear = lidar.scan_world(0.0, 0.0, 0.0, 1)
        assert (rear[:, 0] <= 1e-6).all() and np.allclose(rear[:, 2], 0.0)  # nothing behind but the ground
        turned = lidar.scan_world(0.0, 0.0, np.pi, 1)  # facing back, the rear half looks at the box
        assert np.allclose(turned[turned[:, 2] > 0.2, 0], 10.0, atol=0.05)
    finally:
        pb.disconnect(client)


def test_the_imu_feels_the_turn():
    assert np.allclose(imu_reading(1.5, 10.0, 0.2), [1.5, 2.0, 9.81, 0.0, 0.0, 0.2])
