"""The Leaderboard 1.0 rules no other test pins, each against the official function it mirrors.

Official code: scenario_runner `srunner/scenariomanager/scenarioatomics/atomic_criteria.py` (branch
leaderboard-1.0, identical to tag v0.9.10), scenario_runner `srunner/scenariomanager/timer.py`, and the
leaderboard's `leaderboard/utils/statistics_manager.py` (branch leaderboard-1.0, final form). The expected
answer of each test is worked out by hand in its comment. On town1/route0 the road has one 3.5 m lane each
way, so the opposite lane's centre is 3.5 m left of the route lane's centre.
"""

import numpy as np
import pytest

from sim.criteria import Criteria, OutsideRouteLanes, RunningRedLight, Tick
from sim.scoring import aggregate, infractions_per_km

# route0 waypoints on one road lane, away from both of its junctions (lane 7: waypoints 447-609; lane 0: 742-933)
ROAD_SPAN = range(760, 760 + 108)  # 108 points of 1 m: 10 % of the route's 1087 m
EXIT_LANE = range(447, 610)  # lane 7, from the exit of junction connector 88 to the entry of connector 50


def off_lane_pct(route, town, ticks) -> tuple[float, float]:
    """(percentage, wrong metres) of OutsideRouteLanes over a synthetic drive."""
    c = OutsideRouteLanes(route, town)
    for t in ticks:
        c.update(t)
    return c.percentage, c.wrong


@pytest.mark.parametrize("offset, counted", [(1.5, False), (1.7, False), (1.8, True), (2.0, True), (2.3, True), (2.5, True)])
def test_opposite_lane_by_position(route0, town1, ticks_along, offset, counted):
    # OutsideRouteLanesTest._is_at_wrong_lane: map.get_waypoint(location, project_to_road=True) takes the
    # nearest lane centre by position alone. `offset` m left of the route lane's centre, the opposite lane's
    # centre is 3.5 - offset m away: nearer from 1.75 m on. Entering it is a lane change on a road whose
    # waypoint yaw differs by 180 deg (>= MAX_ALLOWED_WAYPOINT_ANGLE 150): the wrong-lane flag toggles on, and
    # off again on the way back. Every route point passed meanwhile counts as wrong: 108 of the ~1087 m passed,
    # 10 % (+- one point, 0.1 %). At 1.5 and 1.7 m the own lane stays nearest: 0 %. (The old heading-weighted
    # lane choice counted none of the 1.75-2.54 m band.)
    pct, wrong = off_lane_pct(route0, town1, ticks_along(route0, town=town1, lateral=lambda i: offset if i in ROAD_SPAN else 0.0))
    if counted:
        assert wrong == pytest.approx(len(ROAD_SPAN), abs=1.0)
        assert pct == pytest.approx(10.0, abs=0.1)
    else:
        assert pct == 0.0


def test_outside_driving_lanes_by_distance(route0, town1, ticks_along):
    # OutsideRouteLanesTest._is_outside_driving_lanes: outside when the nearest lane centre is more than
    # lane_width / 2 + ALLOWED_OUT_DISTANCE = 1.75 + 1.3 = 3.05 m away. 3.2 m right of the route lane (no lane
    # there: the kerb side) is outside; 2.9 m right is not.
    pct, _ = off_lane_pct(route0, town1, ticks_along(route0, town=town1, lateral=lambda i: -3.2 if i in ROAD_SPAN else 0.0))
    assert pct == pytest.approx(10.0, abs=0.1)
    pct, _ = off_lane_pct(route0, town1, ticks_along(route0, town=town1, lateral=lambda i: -2.9 if i in ROAD_SPAN else 0.0))
    assert pct == 0.0


def _heading(route, i):
    f = route.forward[i]
    return float(np.arctan2(f[1], f[0]))


@pytest.mark.parametrize("turn_deg, counted", [(180.0, True), (125.0, True), (100.0, False)])
def test_junction_exit_rule(route0, town1, ticks_along, turn_deg, counted):
    # OutsideRouteLanesTest._is_at_wrong_lane, on the first tick after a junction (the previous waypoint
    # is_junction): wrong when the car's yaw is >= MAX_ALLOWED_VEHICLE_ANGLE = 120 deg off the new lane's yaw.
    # The car leaves connector 88 into lane 7 turned `turn_deg` off (for the 3 ticks around the exit), then
    # drives on straight. The flag is decided only on a lane change, so once set it stays set along lane 7
    # until connector 50 (a junction clears it): 163 of the ~1087 m passed, 15 %. At 100 deg: 0 %.
    turned = set(range(EXIT_LANE[0] - 1, EXIT_LANE[0] + 2))
    yaw = lambda i: _heading(route0, i) + (np.radians(turn_deg) if i in turned else 0.0)  # noqa: E731
    pct, wrong = off_lane_pct(route0, town1, ticks_along(route0, town=town1, yaw=yaw))
    if counted:
        assert wrong == pytest.approx(len(EXIT_LANE), abs=2.0)
    else:
        assert pct == 0.0


def _red_light_drive(route, town, light, lateral: float, hold_at: float | None = None):
    """Ticks along the route `lateral` m left of it, with `light` red throughout; with `hold_at`, the car
    first stands 40 ticks with its centre `hold_at` m before the light's stop line."""
    lane = town.lanes[light.lane]
    c, d = lane.points[-1], np.array([np.cos(lane.heading[-1]), np.sin(lane.heading[-1])])
    states = ["green"] * len(town.lights)
    states[light.id] = "red"
    k = 0
    for i in range(len(route.waypoints)):
        f = route.forward[i]
        p = route.waypoints[i] + 0.01 * f + lateral * np.array([-f[1], f[0]])
        yaw = float(np.arctan2(f[1], f[0]))
        if hold_at is not None and float(np.dot(p - c, d)) > -hold_at:
            q = c - hold_at * d
            for _ in range(40):
                yield Tick(k, k * 0.1, float(q[0]), float(q[1]), yaw, 0.0, [], states)
                k += 1
            hold_at = None
        yield Tick(k, k * 0.1, float(p[0]), float(p[1]), yaw, 5.0, [], states)
        k += 1


def _first_light(route, town):
    return next(town.light_of_lane[li] for li in route.lanes if li in town.light_of_lane)


def test_red_light_nose_over_the_line_is_not_a_crossing(route0, town1):
    # RunningRedLightTest.update: the infraction is the tail segment, from 0.8 x extent (1.96 m) to extent + 1
    # (3.45 m) behind the centre, crossing the stop line. Standing with the centre 1.45 m before the line (the
    # nose 1.0 m over it), that segment lies 3.41-4.90 m before the line: no infraction while the car stands,
    # however long the light stays red. Driving on through the red, the tail crosses: one infraction, counted
    # once (_last_red_light_id).
    light = _first_light(route0, town1)
    c = RunningRedLight(town1)
    standing = 0
    for t in _red_light_drive(route0, town1, light, 0.0, hold_at=1.45):
        c.update(t)
        if t.speed == 0.0:
            standing += 1
            assert c.events == []
    assert standing == 40
    assert len(c.events) == 1 and c.events[0]["light"] == light.id


@pytest.mark.parametrize("lateral, expected", [(1.2, 1), (3.5, 0)])
def test_red_light_only_in_its_own_lane(route0, town1, lateral, expected):
    # RunningRedLightTest.update: the light counts only if map.get_waypoint(tail_far_pt) is the stop-line
    # waypoint's lane (same road_id and lane_id), and the stop line spans 0.4 x lane_width = 1.4 m either side
    # of the lane centre. 1.2 m left the tail is still in the light's lane and crosses the line: 1. In the
    # neighbouring (opposite) lane, 3.5 m left, the tail's lane is another lane: 0.
    light = _first_light(route0, town1)
    c = RunningRedLight(town1)
    for t in _red_light_drive(route0, town1, light, lateral):
        c.update(t)
    assert len(c.events) == expected


def test_timeout_fires_after_the_budget(route0, town1):
    # leaderboard route_scenario._estimate_route_timeout: int(0.8 x 1087.19 + 5) = 874 s; srunner timer.TimeOut
    # (rule "greaterThan") fires when the elapsed time is > 874 s: not at 874.00, at the next tick 874.05.
    c = Criteria(route0, town1)
    assert c.timeout == 874.0
    p = route0.waypoints[0]
    c.update(Tick(17480, 874.0, float(p[0]), float(p[1]), _heading(route0, 0), 1.0, [], ["green"] * len(town1.lights)))
    assert c.done is None
    c.update(Tick(17481, 874.05, float(p[0]), float(p[1]), _heading(route0, 0), 1.0, [], ["green"] * len(town1.lights)))
    assert c.done == "timeout"


def _result(R, P, length_m, **counts):
    inf = {k: [{}] * counts.get(k, 0) for k in ("collisions_pedestrian", "collisions_vehicle", "collisions_layout", "red_light", "stop_sign")}
    return {"route_completion": R, "infraction_penalty": P, "driving_score": R * P, "route_length_m": length_m, "infractions": inf}


def test_aggregate_over_routes():
    # statistics_manager.compute_global_statistics: DS, R and P are means over routes (of the per-route
    # R x P); infractions per km are each route's count / (R / 100 x length in km), summed over routes, and a
    # route with R = 0 is skipped. Route A: R 100, 1 km, 1 vehicle collision (P 0.6, DS 60); B: R 50, 2 km,
    # 2 red lights (P 0.49, DS 24.5); C: R 0, 1 km, 1 layout collision (P 0.65, DS 0).
    # DS (60 + 24.5 + 0) / 3 = 28.1667; R 50; P (0.6 + 0.49 + 0.65) / 3 = 0.58;
    # vehicle 1 / (1.0 x 1.0) = 1.0 per km; red light 2 / (0.5 x 2.0) = 2.0 per km; layout 0 (C skipped).
    results = [
        _result(100.0, 0.6, 1000.0, collisions_vehicle=1),
        _result(50.0, 0.49, 2000.0, red_light=2),
        _result(0.0, 0.65, 1000.0, collisions_layout=1),
    ]
    agg = aggregate(results)
    assert agg["routes"] == 3
    assert agg["driving_score"] == pytest.approx(28.1667, abs=1e-4)
    assert agg["route_completion"] == pytest.approx(50.0)
    assert agg["infraction_penalty"] == pytest.approx(0.58)
    per_km = agg["infractions_per_km"]
    assert per_km["collisions_vehicle"] == pytest.approx(1.0)
    assert per_km["red_light"] == pytest.approx(2.0)
    assert per_km["collisions_layout"] == 0.0
    # summed, not averaged: the same route twice doubles the rate
    assert infractions_per_km([results[0], results[0]])["collisions_vehicle"] == pytest.approx(2.0)
