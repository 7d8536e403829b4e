"""The Leaderboard rules on synthetic trajectories; expected R, P and DS are worked out by hand in each test."""

import numpy as np
import pytest

from sim.criteria import AgentBlocked, CollisionTest, Criteria, InRouteTest, Tick, route_timeout
from sim.scoring import PENALTY, driving_score, infraction_penalty


def run(route0, town1, ticks, collide=None):
    c = Criteria(route0, town1)
    for t in ticks:
        if collide:
            t.collisions = collide(t)
        c.update(t)
        if c.done:
            break
    return c


def score(c):
    P = infraction_penalty(c.infractions(), c.outside.percentage)
    return c.completion.percentage, P, driving_score(c.completion.percentage, P)


def test_clean_drive_scores_full(route0, town1, ticks_along):
    c = run(route0, town1, ticks_along(route0, town=town1))
    R, P, DS = score(c)
    assert c.done == "completed"
    assert (R, P, DS) == (100.0, 1.0, 100.0)
    assert c.outside.percentage == 0.0


def test_partial_route_completion_is_passed_length_share(route0, town1, ticks_along):
    k = len(route0.waypoints) // 2
    c = run(route0, town1, ticks_along(route0, town=town1, upto=k + 1))
    assert c.completion.percentage == pytest.approx(100.0 * route0.accum[k] / route0.accum[-1])
    assert c.done is None


def _light_on_route(route0, town1):
    for li in route0.lanes:
        if li in town1.light_of_lane:
            return town1.light_of_lane[li]
    raise AssertionError("route0 has no signal")


def _only_route_light(route0, town1, state):
    """Per tick, the town's light states: every light green but the route's first, which shows `state`."""
    light = _light_on_route(route0, town1)

    def lights(i):
        s = ["green"] * len(town1.lights)
        s[light.id] = state
        return s

    return lights


def test_one_vehicle_collision_and_one_red_light(route0, town1, ticks_along):
    lights = _only_route_light(route0, town1, "red")

    c = run(route0, town1, ticks_along(route0, town=town1, lights=lights), collide=lambda t: [(42, "vehicle")] if t.frame == 100 else [])
    R, P, DS = score(c)
    assert len(c.infractions()["red_light"]) == 1
    assert len(c.infractions()["collisions_vehicle"]) == 1
    assert P == pytest.approx(0.6 * 0.7)
    assert DS == pytest.approx(100 * 0.42)


def test_yellow_light_is_not_an_infraction(route0, town1, ticks_along):
    lights = _only_route_light(route0, town1, "yellow")

    c = run(route0, town1, ticks_along(route0, town=town1, lights=lights))
    assert c.infractions()["red_light"] == []


def test_running_every_stop_sign(route0, town1, ticks_along):
    n_signs = sum(li in town1.sign_of_lane for li in route0.lanes)
    assert n_signs >= 1
    c = run(route0, town1, ticks_along(route0, town=town1, speed=5.0, dt=0.2))
    assert len(c.infractions()["stop_sign"]) == n_signs
    assert score(c)[1] == pytest.approx(0.8**n_signs)


def test_stopping_at_signs_is_clean(route0, town1, ticks_along):
    c = run(route0, town1, ticks_along(route0, town=town1, speed=0.0))
    assert c.infractions()["stop_sign"] == []


def test_ten_percent_off_lane(route0, town1, ticks_along):
    # shift 3.5 m to the right (beyond lane_width/2 + 1.3 m = 3.05 m) on road points away from junctions
    total = route0.accum[-1]
    n = int(round(0.1 * total))
    cand = []
    for i in range(1, len(route0.waypoints) - 1):
        lane = town1.lanes[int(route0.waypoint_lane[i])]
        if not lane.in_junction and np.min(np.linalg.norm(lane.points[[0, -1]] - route0.waypoints[i], axis=1)) > 8.0:
            cand.append(i)
    shifted = set(cand[:n])
    assert len(shifted) == n
    c = run(route0, town1, ticks_along(route0, town=town1, lateral=lambda i: -3.5 if i in shifted else 0.0))
    # the run ends at the first point past 99 % that lies within 10 m of the goal; the share is of
    # the route0 distance passed until then
    k_end = next(k for k in range(len(route0.waypoints)) if route0.accum[k] / total > 0.99 and np.linalg.norm(route0.waypoints[k] - route0.waypoints[-1]) < 10)
    passed = route0.accum[k_end]
    assert c.outside.total == pytest.approx(passed)
    assert c.outside.percentage == pytest.approx(100.0 * n / passed, rel=1e-4)
    R, P, DS = score(c)
    assert R == 100.0
    assert P == pytest.approx(1 - n / passed, rel=1e-4)
    assert P == pytest.approx(0.9, abs=0.002)


def test_opposite_lane_counts_as_outside(route0, town1, ticks_along):
    total = route0.accum[-1]
    cand = [i for i in range(1, len(route0.waypoints) - 1) if not town1.lanes[int(route0.waypoint_lane[i])].in_junction]
    span = set(cand[50:80])  # 3.5 m left: in the middle of the opposite lane
    c = run(route0, town1, ticks_along(route0, town=town1, lateral=lambda i: 3.5 if i in span else 0.0))
    assert c.outside.percentage == pytest.approx(100.0 * len(span) / total, rel=0.05)


def test_collision_dedup():
    c = CollisionTest()
    hits = [
        (0.0, (0, 0), 7, "vehicle"),  # counted
        (2.0, (10, 0), 7, "vehicle"),  # same actor within 5 s: ignored
        (7.0, (20, 0), 7, "vehicle"),  # 5 s later: counted again
        (8.0, (21, 0), 0, "static"),  # within 3 m of a registered collision: ignored
        (9.0, (40, 0), 0, "static"),  # far from all registered places: counted
        (9.5, (41, 0), 0, "static"),  # within 3 m of the last: ignored
        (10.0, (47, 0), 0, "static"),  # moved > 5 m away from (40, 0): counted
    ]
    for k, (t, (x, y), actor, kind) in enumerate(hits):
        c.update(Tick(k, t, x, y, 0.0, 1.0, [(actor, kind)]))
    assert len(c.events["vehicle"]) == 2
    assert len(c.events["static"]) == 2
    P = infraction_penalty({"collisions_vehicle": c.events["vehicle"], "collisions_layout": c.events["static"]}, 0.0)
    assert P == pytest.approx(0.6**2 * 0.65**2)


def test_blocked_after_180_seconds():
    b = AgentBlocked()
    for k in range(0, 181 * 20 + 1):
        b.update(Tick(k, k * 0.05, 0, 0, 0, 0.0))
        if k * 0.05 <= 180.0:
            assert b.failed is None
    assert b.failed is not None


def test_moving_resets_blocked_clock():
    b = AgentBlocked()
    for k in range(0, 200 * 20):
        speed = 1.0 if k == 150 * 20 else 0.0
        b.update(Tick(k, k * 0.05, 0, 0, 0, speed))
    assert b.failed is None


def test_route_deviation_far(route0):
    t = InRouteTest(route0)
    p = route0.waypoints[0] + np.array([-route0.forward[0, 1], route0.forward[0, 0]]) * 31.0
    t.update(Tick(0, 0.0, *p, 0.0, 1.0))
    assert t.failed is not None


def test_route_deviation_by_share(route0):
    # 20 m beside the route0 (>= 15 m, < 30 m): fails once that stretch exceeds 30 % of the route0
    t = InRouteTest(route0)
    failed_at = None
    for i in range(len(route0.waypoints)):
        f = route0.forward[i]
        p = route0.waypoints[i] + np.array([-f[1], f[0]]) * 20.0
        t.update(Tick(i, i * 0.1, *p, 0.0, 5.0))
        if t.failed:
            failed_at = i
            break
    assert failed_at is not None
    share = t.out_distance / route0.accum[-1]
    assert 0.30 < share <= 0.30 + 6.0 / route0.accum[-1]  # one update advances at most 5 points
    assert t.out_distance == pytest.approx(route0.accum[t.index] - route0.accum[0])


def test_timeout_budget(route0):
    assert route_timeout(route0) == int(0.8 * route0.length_m + 5)


def test_lane_deviation_sign(route0, town1, ticks_along):
    c = run(route0, town1, ticks_along(route0, town=town1, lateral=lambda i: 0.4, upto=200))
    assert np.allclose(c.lane_dev.values[5:150], 0.4, atol=0.05)
    c = run(route0, town1, ticks_along(route0, town=town1, lateral=lambda i: -0.4, upto=200))
    assert np.allclose(c.lane_dev.values[5:150], -0.4, atol=0.05)


def test_penalty_factors():
    one_each = {k: [{}] for k in PENALTY}
    assert infraction_penalty(one_each, 0.0) == pytest.approx(0.5 * 0.6 * 0.65 * 0.7 * 0.8)
    assert infraction_penalty({}, 10.0) == pytest.approx(0.9)
    assert driving_score(80.0, 0.5) == 40.0
