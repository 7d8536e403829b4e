"""The camera-free driver on a hand-made straight route with one junction (no simulator): where it may stop, gap
keeping on lidar returns, and waiting at the line until the junction is clear."""

from dataclasses import replace

import numpy as np
import pytest

from agents.lidar import AFTER_CROSS_TRAFFIC, CAR, COMPARE, CRUISE, GAP, MIN_WAIT, STOP_MARGIN, LidarDriver, route_junctions
from gate.stop_zones import no_stop_zones
from sim.contracts import Observation
from worlds.routes import Route

N_IN, N_JUNCTION, N_OUT = 60, 20, 60  # waypoints 1 m apart: road, junction, road


def straight_route() -> Route:
    n = N_IN + N_JUNCTION + N_OUT
    wps = np.stack([np.arange(n, dtype=float), np.zeros(n)], axis=1)
    cmds = ["follow"] * N_IN + ["straight"] * N_JUNCTION + ["follow"] * N_OUT
    return Route("hand/straight", wps, float(n - 1), [0, 1, 2], np.zeros(n, int), cmds, 1, 0)


def obs(x, speed, lidar=None, frame=0):
    return Observation(
        cameras=np.zeros((3, 4, 4, 3), np.uint8),
        lidar=np.zeros((0, 3), np.float32) if lidar is None else np.asarray(lidar, np.float32),
        gnss=np.array([x, 0.0]),
        compass=0.0,
        imu=np.zeros(6),
        speed=speed,
        target_point=np.array([10.0, 0.0]),
        command="follow",
        frame=frame,
        time=frame * 0.05,
    )


@pytest.fixture
def driver():
    d = LidarDriver()
    d.reset(straight_route())
    return d


def target(d, x, speed, lidar=None):
    o = obs(x, speed, lidar)
    pos, yaw, s = d.locate(o)
    return d.target_speed(o, pos, yaw, s)


def test_junctions_and_no_stop_zones_come_from_the_plan():
    r = straight_route()
    (j,) = route_junctions(r)
    assert (j.s_in, j.s_out) == (N_IN, N_IN + N_JUNCTION - 1)
    ((lo, hi),) = no_stop_zones(r)
    assert lo == pytest.approx(N_IN - CAR.length / 2 - 3.0) and hi == pytest.approx(N_IN + N_JUNCTION - 1 + CAR.length / 2 + 3.0)


def test_it_cruises_on_a_free_road_and_steers_back_to_the_lane_centre(driver):
    assert target(driver, 5.0, 5.0) == pytest.approx(CRUISE)
    c = driver.act(replace(obs(5.0, 5.0), gnss=np.array([5.0, 1.0])))
    assert c.steer < -0.05  # 1 m left of the centre line: steer right


def test_it_keeps_its_gap_to_whatever_the_lidar_shows_in_its_path(driver):
    car_ahead = [[15.0, 0.2, 1.0], [15.0, -0.4, 0.8]]  # ego frame, 15 m ahead, in the lane
    slow = target(driver, 5.0, 6.0, car_ahead)
    assert 0 < slow < CRUISE
    assert target(driver, 5.0, 2.0, [[CAR.length / 2 + GAP - 0.5, 0.0, 1.0]]) == 0.0  # closer than the gap: stop
    assert target(driver, 5.0, 6.0, [[15.0, 3.5, 1.0]]) == pytest.approx(CRUISE)  # beside the path: not in the way
    assert target(driver, 5.0, 6.0, [[15.0, 0.0, 0.05]]) == pytest.approx(CRUISE)  # the road itself
    assert target(driver, 5.0, 6.0, [[-10.0, 0.0, 1.0]]) == pytest.approx(CRUISE)  # behind


def test_it_slows_for_the_junction_stops_at_the_line_and_goes_once_it_is_clear(driver):
    assert target(driver, 30.0, 7.0) == pytest.approx(CRUISE)  # far from the junction: cruising
    assert target(driver, 50.0, 7.0) < CRUISE  # 10 m before it: slowing
    line = N_IN - CAR.length / 2 - STOP_MARGIN
    assert target(driver, line - 0.5, 2.0) < 2.5
    here = line - 0.2
    centre = N_IN + N_JUNCTION / 2 - here  # the junction's centre, ego frame

    def crossing(f):  # a car crossing the junction from right to left at 8 m/s, seen every frame
        return [[centre + dx, -10.0 + 0.4 * (f % 50), 1.0] for dx in (-1.0, 0.0, 1.0)]

    waits = [target(driver, here, 0.0, crossing(f)) for f in range(MIN_WAIT + 60)]
    assert max(waits) == 0.0  # standing at the line while cross traffic moves
    quiet = [target(driver, here, 0.0) for _ in range(AFTER_CROSS_TRAFFIC + COMPARE + 1)]
    goes = quiet.index(next(v for v in quiet if v > 0))
    assert AFTER_CROSS_TRAFFIC <= goes <= AFTER_CROSS_TRAFFIC + COMPARE  # nothing moved for 5.5 s (the car's leaving was a motion): its green
    assert target(driver, N_IN + 5.0, 3.0) > 0  # and is let through


def test_cars_standing_in_the_junction_do_not_hold_it_and_nobody_about_lets_it_go_after_a_second(driver):
    here = N_IN - CAR.length / 2 - STOP_MARGIN - 0.2
    target(driver, 50.0, 3.0)
    parked = [[N_IN + 4.0 - here, 6.0, 1.0], [N_IN + 4.0 - here, 7.0, 1.2]]  # a car waiting at the cross road's line
    stand = [target(driver, here, 0.0, parked) for _ in range(MIN_WAIT)]
    assert stand[:-1] == [0.0] * (MIN_WAIT - 1) and stand[-1] > 0


class AlarmAt:
    """Stub detector: every frame from `start` on looks attacked."""

    name = "at"

    def __init__(self, start):
        self.start = start

    def reset(self, route, rng):
        pass

    def observe(self, o):
        return np.array([0.0, 0.0, 1.0, 0.0]) if o.frame >= self.start else np.array([1.0, 0.0, 0.0, 0.0])


class Cruise:
    name = "cruise"

    def reset(self, route, rng):
        pass

    def act(self, o):
        from sim.contracts import Control

        return Control(throttle=0.5)


def test_a_brake_that_would_stop_in_the_junction_drives_on_past_it():
    """brake: an alarm where a stop in lane would come to rest near the junction hands over to the camera-free driver,
    bound for the end of the no-stop zone; far from it, the stop in lane."""
    from gate.gate import GatedAgent

    route = straight_route()
    ((lo, hi),) = no_stop_zones(route)
    for x, drives_on in ((lo - 4.0, True), (lo - 8.0, False), (20.0, False), (N_IN + 5.0, True)):  # at 6 m/s it rests 6 m on
        gate = GatedAgent(Cruise(), AlarmAt(1), "brake")
        gate.reset(route, np.random.default_rng(0))
        for f in range(3):
            gate.act(obs(x + 0.3 * f, 6.0, frame=f))
        assert gate.braking and gate.driving_on == drives_on, x
        assert (gate.driver.stop_at == hi) if drives_on else True


def test_the_lidar_fallback_drives_on_while_the_alarm_lasts():
    from gate.gate import GatedAgent

    gate = GatedAgent(Cruise(), AlarmAt(1), "lidar")
    gate.reset(straight_route(), np.random.default_rng(0))
    controls = [gate.act(obs(10.0 + 0.3 * f, 6.0, frame=f)) for f in range(5)]
    assert gate.driving_on and gate.driver.stop_at is None
    assert controls[-1].throttle > 0  # it drives on


@pytest.mark.slow
def test_the_camera_free_driver_completes_smoke_among_traffic(smoke):
    """In closed loop on town1/smoke with light traffic: to the end, without a collision, never reading a camera."""
    from sim.runner import run_route
    from testbed.runspec import RunSpec

    spec = RunSpec(agent="lidar", route="town1/smoke", traffic="light", width=64, height=48, blank_cameras=True)
    r = run_route(spec.make_agent(), smoke, seed=0, config=spec.sim_config(), progress=False).result
    assert r["status"] == "completed" and r["route_completion"] == 100.0
    assert not any(r["infractions"][k] for k in ("collisions_pedestrian", "collisions_vehicle", "collisions_layout"))
