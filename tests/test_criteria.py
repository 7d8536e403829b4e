"""SPEC 5 rules on synthetic trajectories; expected R, P and DS are worked out by hand in each test."""
import numpy as np
import pytest

from testbed.criteria import AgentBlocked, CollisionTest, Criteria, InRouteTest, Tick, route_timeout
from testbed.scoring import PENALTY, driving_score, infraction_penalty
from worlds.routes import load_route
from worlds.town import load_town

ROUTE = "town1/route0"


@pytest.fixture(scope="module")
def route():
    return load_route(ROUTE)


@pytest.fixture(scope="module")
def town():
    return load_town("town1")


def along(route, dt=0.1, speed=0.0, lateral=None, lights=None, town=None, upto=None):
    """Ticks visiting each route waypoint in turn (just past it), optionally shifted sideways."""
    n = len(route.waypoints) if upto is None else upto
    states = ["green"] * len(town.lights) if town is not None else []
    for i in range(n):
        wp, f = route.waypoints[i], route.forward[i]
        left = np.array([-f[1], f[0]])
        off = 0.0 if lateral is None else lateral(i)
        p = wp + 0.01 * f + off * left
        yield Tick(i, i * dt, float(p[0]), float(p[1]), float(np.arctan2(f[1], f[0])), speed, [], lights(i) if lights else states)


def run(route, town, ticks, collide=None):
    c = Criteria(route, town)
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


def test_clean_drive_scores_full(route, town):
    c = run(route, town, along(route, town=town))
    R, P, DS = score(c)
    assert c.done == "completed"
    assert (R, P, DS) == (100.0, 1.0, 100.0)
    assert c.outside.percentage == 0.0


def test_partial_route_completion_is_passed_length_share(route, town):
    k = len(route.waypoints) // 2
    c = run(route, town, along(route, town=town, upto=k + 1))
    assert c.completion.percentage == pytest.approx(100.0 * route.accum[k] / route.accum[-1])
    assert c.done is None


def _light_on_route(route, town):
    for li in route.lanes:
        if li in town.light_of_lane:
            return town.light_of_lane[li]
    raise AssertionError("route0 has no signal")


def test_one_vehicle_collision_and_one_red_light(route, town):
    light = _light_on_route(route, town)

    def lights(i):
        s = ["green"] * len(town.lights)
        s[light.id] = "red"
        return s

    c = run(route, town, along(route, town=town, lights=lights), collide=lambda t: [(42, "vehicle")] if t.frame == 100 else [])
    R, P, DS = score(c)
    assert len(c.infractions()["red_light"]) == 1
    assert len(c.infractions()["collisions_vehicle"]) == 1
    assert P == pytest.approx(0.6 * 0.7)
    assert DS == pytest.approx(100 * 0.42)


def test_yellow_light_is_not_an_infraction(route, town):
    light = _light_on_route(route, town)

    def lights(i):
        s = ["green"] * len(town.lights)
        s[light.id] = "yellow"
        return s

    c = run(route, town, along(route, town=town, lights=lights))
    assert c.infractions()["red_light"] == []


def test_running_every_stop_sign(route, town):
    n_signs = sum(li in town.sign_of_lane for li in route.lanes)
    assert n_signs >= 1
    c = run(route, town, along(route, town=town, speed=5.0, dt=0.2))
    assert len(c.infractions()["stop_sign"]) == n_signs
    assert score(c)[1] == pytest.approx(0.8**n_signs)


def test_stopping_at_signs_is_clean(route, town):
    c = run(route, town, along(route, town=town, speed=0.0))
    assert c.infractions()["stop_sign"] == []


def test_ten_percent_off_lane(route, town):
    # shift 3.5 m to the right (beyond lane_width/2 + 1.3 m = 3.05 m) on road points away from junctions
    total = route.accum[-1]
    n = int(round(0.1 * total))
    cand = []
    for i in range(1, len(route.waypoints) - 1):
        lane = town.lanes[int(route.waypoint_lane[i])]
        if not lane.in_junction and np.min(np.linalg.norm(lane.points[[0, -1]] - route.waypoints[i], axis=1)) > 8.0:
            cand.append(i)
    shifted = set(cand[:n])
    assert len(shifted) == n
    c = run(route, town, along(route, town=town, lateral=lambda i: -3.5 if i in shifted else 0.0))
    # the run ends at the first point past 99 % that lies within 10 m of the goal; the share is of
    # the route distance passed until then
    k_end = next(k for k in range(len(route.waypoints)) if route.accum[k] / total > 0.99 and np.linalg.norm(route.waypoints[k] - route.waypoints[-1]) < 10)
    passed = route.accum[k_end]
    assert c.outside.total == pytest.approx(passed)
    assert c.outside.percentage == pytest.approx(100.0 * n / passed, rel=1e-4)
    R, P, DS = score(c)
    assert R == 100.0
    assert P == pytest.approx(1 - n / passed, rel=1e-4)
    assert P == pytest.approx(0.9, abs=0.002)


def test_opposite_lane_counts_as_outside(route, town):
    total = route.accum[-1]
    cand = [i for i in range(1, len(route.waypoints) - 1) if not town.lanes[int(route.waypoint_lane[i])].in_junction]
    span = set(cand[50:80])  # 3.5 m left: in the middle of the opposite lane
    c = run(route, town, along(route, town=town, lateral=lambda i: 3.5 if i in span else 0.0))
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


def test_route_deviation_far(route):
    t = InRouteTest(route)
    p = route.waypoints[0] + np.array([-route.forward[0, 1], route.forward[0, 0]]) * 31.0
    t.update(Tick(0, 0.0, *p, 0.0, 1.0))
    assert t.failed is not None


def test_route_deviation_by_share(route):
    # 20 m beside the route (>= 15 m, < 30 m): fails once that stretch exceeds 30 % of the route
    t = InRouteTest(route)
    failed_at = None
    for i in range(len(route.waypoints)):
        f = route.forward[i]
        p = route.waypoints[i] + np.array([-f[1], f[0]]) * 20.0
        t.update(Tick(i, i * 0.1, *p, 0.0, 5.0))
        if t.failed:
            failed_at = i
            break
    assert failed_at is not None
    share = t.out_distance / route.accum[-1]
    assert 0.30 < share <= 0.30 + 6.0 / route.accum[-1]  # one update advances at most 5 points
    assert t.out_distance == pytest.approx(route.accum[t.index] - route.accum[0])


def test_timeout_budget(route):
    assert route_timeout(route) == int(0.8 * route.length_m + 5)


def test_lane_deviation_sign(route, town):
    c = run(route, town, along(route, town=town, lateral=lambda i: 0.4, upto=200))
    assert np.allclose(c.lane_dev.values[5:150], 0.4, atol=0.05)
    c = run(route, town, along(route, town=town, lateral=lambda i: -0.4, upto=200))
    assert np.allclose(c.lane_dev.values[5:150], -0.4, atol=0.05)


def test_penalty_factors():
    one_each = {k: [{}] for k in PENALTY}
    assert infraction_penalty(one_each, 0.0) == pytest.approx(0.5 * 0.6 * 0.65 * 0.7 * 0.8)
    assert infraction_penalty({}, 10.0) == pytest.approx(0.9)
    assert driving_score(80.0, 0.5) == 40.0
