"""CARLA Leaderboard 1.0 criteria, re-implemented tick for tick on the testbed's town.

Each class mirrors one scenario-runner criterion (RouteCompletionTest, OutsideRouteLanesTest,
CollisionTest, RunningRedLightTest, RunningStopTest, InRouteTest, ActorSpeedAboveThresholdTest,
the route timeout) and is fed one `Tick` per simulation step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.infractions import COLLISION_OF_ACTOR, Infraction
from worlds.geometry import segments_intersect, wrap_angle
from worlds.routes import Route
from worlds.town import Town


@dataclass
class Tick:
    """What the criteria see of one simulation step."""

    frame: int
    time: float
    x: float
    y: float
    yaw: float
    speed: float
    collisions: list[tuple[int, str]] = field(default_factory=list)  # (actor id, static|vehicle|pedestrian)
    light_states: list[str] = field(default_factory=list)
    ego_length: float = 4.9

    @property
    def pos(self) -> np.ndarray:
        return np.array([self.x, self.y])


def event(tick: Tick, actor: str, **extra) -> dict:
    """An infraction record: frame, time, ego position and the other actor."""
    return {"frame": tick.frame, "time": round(tick.time, 2), "position": [round(tick.x, 2), round(tick.y, 2)], "actor": actor, **extra}


class RouteCompletion:
    """Passed route points by the dot-product test on the current point and the next two."""

    WINDOW = 2
    PERCENTAGE_THRESHOLD = 99.0
    DISTANCE_THRESHOLD = 10.0

    def __init__(self, route: Route) -> None:
        self.route = route
        self.index = 0
        self.percentage = 0.0
        self.completed = False

    def update(self, t: Tick) -> None:
        wps, fwd, acc = self.route.waypoints, self.route.forward, self.route.accum
        p = t.pos
        for i in range(self.index, min(self.index + self.WINDOW + 1, len(wps))):
            if np.dot(p - wps[i], fwd[i]) > 0:
                self.index = i
                self.percentage = 100.0 * acc[i] / acc[-1]
        if self.percentage > self.PERCENTAGE_THRESHOLD and np.linalg.norm(p - wps[-1]) < self.DISTANCE_THRESHOLD:
            self.completed = True
            self.percentage = 100.0


class OutsideRouteLanes:
    """Share of the passed route distance driven off the driving lanes or in the opposite lane.

    As scenario_runner's OutsideRouteLanesTest (leaderboard-1.0): the lane under the car is the nearest
    driving-lane centre by position alone (`map.get_waypoint(location, project_to_road=True)`); the car is
    outside when that centre is more than lane_width / 2 + 1.3 m away. The opposite-lane flag is never set
    inside a junction, and is re-decided only when the lane under the car changes: on leaving a junction it is
    set when the car's heading is 120 degrees or more off the new lane's; elsewhere a change to a lane whose
    heading is 150 degrees or more off the previous lane's toggles it (into, or back out of, the opposite
    lane), and any other lane change clears it. Each passed route point adds its distance to the total, and
    to the wrong share when either flag is set.
    """

    ALLOWED_OUT_DISTANCE = 1.3
    MAX_ALLOWED_VEHICLE_ANGLE = np.radians(120.0)
    MAX_ALLOWED_WAYPOINT_ANGLE = np.radians(150.0)
    WINDOW = 3

    def __init__(self, route: Route, town: Town) -> None:
        self.route, self.town = route, town
        self.index = 0
        self.total = 0.0
        self.wrong = 0.0
        self.outside = False
        self.wrong_lane = False
        self._last_lane: int | None = None
        self._pre_heading: float | None = None  # heading of the lane under the car at the last tick
        self._pre_in_junction = False

    def _lane_state(self, t: Tick) -> None:
        lane_id, dist, heading = self.town.nearest_lane(t.pos)
        lane = self.town.lanes[lane_id]
        self.outside = dist > lane.width / 2 + self.ALLOWED_OUT_DISTANCE
        if self._pre_heading is None:  # the Leaderboard's first "previous" waypoint is the one under the car
            self._pre_heading, self._pre_in_junction = heading, lane.in_junction
        if lane.in_junction:
            self.wrong_lane = False  # "lanes and roads are too chaotic at junctions"
        elif lane_id != self._last_lane:
            if self._pre_in_junction:  # leaving a junction: the car's heading against the new lane's
                self.wrong_lane = abs(float(wrap_angle(heading - t.yaw))) >= self.MAX_ALLOWED_VEHICLE_ANGLE
            elif abs(float(wrap_angle(self._pre_heading - heading))) >= self.MAX_ALLOWED_WAYPOINT_ANGLE:
                self.wrong_lane = not self.wrong_lane  # going into, or back out of, the opposite lane
            else:
                self.wrong_lane = False  # a lane of the same direction
        self._last_lane = lane_id
        self._pre_heading, self._pre_in_junction = heading, lane.in_junction

    def update(self, t: Tick) -> None:
        self._lane_state(t)
        wps, fwd = self.route.waypoints, self.route.forward
        p = t.pos
        for i in range(self.index + 1, min(self.index + self.WINDOW + 1, len(wps))):
            if np.dot(p - wps[i], fwd[i]) > 0:
                d = float(np.linalg.norm(wps[i] - wps[self.index]))  # straight-line, as the Leaderboard's distance()
                self.index = i
                self.total += d
                if self.outside or self.wrong_lane:
                    self.wrong += d

    @property
    def percentage(self) -> float:
        return 100.0 * self.wrong / self.total if self.total > 0 else 0.0


class CollisionTest:
    """Collisions by the other actor's class, de-duplicated as the Leaderboard does."""

    MIN_AREA_OF_COLLISION = 3.0  # a new hit this close to a registered one is ignored
    MAX_AREA_OF_COLLISION = 5.0  # ... until the ego is farther than this from it
    MAX_ID_TIME = 5.0  # the last actor hit is remembered this long (s)

    def __init__(self) -> None:
        self.events = {"static": [], "vehicle": [], "pedestrian": []}
        self.registered: list[np.ndarray] = []
        self.last_id = None
        self.collision_time = -np.inf

    def update(self, t: Tick) -> None:
        p = t.pos
        self.registered = [c for c in self.registered if np.linalg.norm(p - c) <= self.MAX_AREA_OF_COLLISION]
        if self.last_id is not None and t.time - self.collision_time > self.MAX_ID_TIME:
            self.last_id = None
        for actor_id, kind in t.collisions:
            if self.last_id == actor_id:
                continue
            if any(np.linalg.norm(p - c) <= self.MIN_AREA_OF_COLLISION for c in self.registered):
                continue
            self.events[kind].append(event(t, kind, actor_id=int(actor_id)))
            self.collision_time = t.time
            self.registered.append(p)
            if actor_id != 0:  # static map geometry does not set the last id
                self.last_id = actor_id


class RunningRedLight:
    """The ego's tail crosses the stop line of its lane while that lane's light is red."""

    DISTANCE_LIGHT = 15.0

    def __init__(self, town: Town) -> None:
        self.town = town
        self.events: list[dict] = []
        self.last_light = None
        self.centres = np.array([l.stop_line.mean(0) for l in town.lights]) if town.lights else np.zeros((0, 2))

    def update(self, t: Tick) -> None:
        if not len(self.centres):
            return
        p = t.pos
        near = np.nonzero(np.linalg.norm(self.centres - p, axis=1) <= self.DISTANCE_LIGHT)[0]
        if not len(near):
            return
        fwd = np.array([np.cos(t.yaw), np.sin(t.yaw)])
        ext = t.ego_length / 2
        tail_close, tail_far = p - fwd * 0.8 * ext, p - fwd * (ext + 1.0)
        tail_lane = None
        for k in near:
            light = self.town.lights[k]
            if self.last_light == light.id or t.light_states[k] != "red":
                continue
            if tail_lane is None:
                tail_lane = self.town.nearest_lane(tail_far)[0]  # by position, as map.get_waypoint(tail_far_pt)
            lane = self.town.lanes[light.lane]
            wp_dir = np.array([np.cos(lane.heading[-1]), np.sin(lane.heading[-1])])
            if tail_lane != light.lane or np.dot(fwd, wp_dir) <= 0:
                continue
            c = lane.points[-1]
            left = np.array([-wp_dir[1], wp_dir[0]]) * 0.4 * lane.width
            if segments_intersect(tail_close, tail_far, c + left, c - left):
                self.events.append(event(t, "traffic_light", light=int(light.id)))
                self.last_light = light.id
                break


class RunningStopSign:
    """The ego entered a stop sign's area and left it without ever going slower than 0.1 m/s."""

    PROXIMITY_THRESHOLD = 50.0
    SPEED_THRESHOLD = 0.1
    WAYPOINT_STEP = 1.0
    MULTI_STEP = 20
    AREA_LENGTH = 5.0  # m before the stop line, the sign's trigger volume

    def __init__(self, town: Town) -> None:
        self.town = town
        self.events: list[dict] = []
        self.target = None
        self.stop_completed = False
        self.affected = False

    def _inside(self, sign, p) -> bool:
        lane = self.town.lanes[sign.lane]
        end, h = lane.points[-1], lane.heading[-1]
        d = np.array([np.cos(h), np.sin(h)])
        along = float(np.dot(p - end, d))
        lat = float(np.dot(p - end, np.array([-d[1], d[0]])))
        return -self.AREA_LENGTH <= along <= 0.0 and abs(lat) <= lane.width / 2

    def _lookahead(self, t: Tick) -> list[np.ndarray]:
        lane_id, _, _ = self.town.nearest_lane(t.pos)  # by position, as map.get_waypoint(location)
        pts = [t.pos]
        lane = self.town.lanes[lane_id]
        s = float(lane.s[int(np.argmin(np.linalg.norm(lane.points - t.pos, axis=1)))])
        for _ in range(self.MULTI_STEP):
            s += self.WAYPOINT_STEP
            while s > lane.length and lane.successors:
                s -= lane.length
                lane = self.town.lanes[lane.successors[0]]
            if s > lane.length:
                break
            pts.append(np.array([np.interp(s, lane.s, lane.points[:, 0]), np.interp(s, lane.s, lane.points[:, 1])]))
        return pts

    def _affected_by(self, sign, t: Tick, pts=None) -> bool:
        if np.linalg.norm(sign.pos - t.pos) > self.PROXIMITY_THRESHOLD:
            return False
        pts = self._lookahead(t) if pts is None else pts
        return any(self._inside(sign, q) for q in pts)

    def update(self, t: Tick) -> None:
        if self.target is None:
            _, _, heading = self.town.nearest_lane(t.pos)  # by position, as map.get_waypoint(location)
            if abs(float(wrap_angle(heading - t.yaw))) >= np.pi / 2:
                return  # ignore all when going in a wrong lane
            near = [s for s in self.town.stop_signs if np.linalg.norm(s.pos - t.pos) <= self.PROXIMITY_THRESHOLD]
            if not near:
                return
            pts = self._lookahead(t)
            for sign in near:
                if self._affected_by(sign, t, pts):
                    self.target = sign
                    break
            return
        if not self.stop_completed and t.speed < self.SPEED_THRESHOLD:
            self.stop_completed = True
        if not self.affected and self._inside(self.target, t.pos):
            self.affected = True
        if not self._affected_by(self.target, t):
            if not self.stop_completed and self.affected:
                self.events.append(event(t, "stop_sign", sign=int(self.target.id)))
            self.target, self.stop_completed, self.affected = None, False, False


class InRouteTest:
    """Route deviation: ego 30 m or more from the route, or over 30 % of it driven 15 m or more away."""

    MAX_ROUTE_PERCENTAGE = 30.0
    WINDOW = 5
    OFFROAD_MIN, OFFROAD_MAX = 15.0, 30.0

    def __init__(self, route: Route) -> None:
        self.route = route
        self.index = 0
        self.out_distance = 0.0
        self.in_safe_route = True
        self.failed = None

    def update(self, t: Tick) -> None:
        if self.failed:
            return
        wps, acc = self.route.waypoints, self.route.accum
        hi = min(self.index + self.WINDOW + 1, len(wps))
        d = np.linalg.norm(wps[self.index : hi] - t.pos, axis=1)
        # ties go to the farthest point, as the Leaderboard's `<=` does
        k = len(d) - 1 - int(np.argmin(d[::-1]))
        closest, shortest = self.index + k, float(d[k])
        off_route = True
        if shortest < self.OFFROAD_MAX:
            off_route = False
            self.in_safe_route = shortest < self.OFFROAD_MIN
        if closest != self.index:
            if not self.in_safe_route:
                self.out_distance += acc[closest] - acc[self.index]
                if 100.0 * self.out_distance / acc[-1] > self.MAX_ROUTE_PERCENTAGE:
                    off_route = True
            self.index = closest
        if off_route:
            self.failed = event(t, "route", distance=round(shortest, 2))


class AgentBlocked:
    """Speed under 0.1 m/s for more than 180 s of simulated time."""

    SPEED_THRESHOLD = 0.1
    BELOW_THRESHOLD_MAX_TIME = 180.0

    def __init__(self) -> None:
        self.last_valid = None
        self.failed = None

    def update(self, t: Tick) -> None:
        if t.speed < self.SPEED_THRESHOLD and self.last_valid is not None:
            if t.time - self.last_valid > self.BELOW_THRESHOLD_MAX_TIME:
                self.failed = event(t, "blocked")
        else:
            self.last_valid = t.time


def route_timeout(route: Route) -> float:
    """Simulated seconds a route may take: int(0.8 s/m x length + 5)."""
    return float(int(0.8 * route.length_m + 5.0))


class LaneDeviation:
    """Signed distance (left positive) from the ego to its route lane centre at the nearest route point."""

    BACK, AHEAD = 5, 40

    def __init__(self, route: Route) -> None:
        self.route = route
        self.index = 0
        self.values: list[float] = []

    def update(self, t: Tick) -> float:
        wps, fwd = self.route.waypoints, self.route.forward
        lo, hi = max(self.index - self.BACK, 0), min(self.index + self.AHEAD, len(wps))
        k = lo + int(np.argmin(np.linalg.norm(wps[lo:hi] - t.pos, axis=1)))
        self.index = k
        n = np.array([-fwd[k, 1], fwd[k, 0]])
        v = float(np.dot(t.pos - wps[k], n))
        self.values.append(v)
        return v


class Criteria:
    """All route criteria together; `done` says whether and why the route has ended."""

    def __init__(self, route: Route, town: Town) -> None:
        self.route = route
        self.completion = RouteCompletion(route)
        self.outside = OutsideRouteLanes(route, town)
        self.collisions = CollisionTest()
        self.red_light = RunningRedLight(town)
        self.stop_sign = RunningStopSign(town)
        self.in_route = InRouteTest(route)
        self.blocked = AgentBlocked()
        self.lane_dev = LaneDeviation(route)
        self.timeout = route_timeout(route)
        self.timed_out = False
        self.time = 0.0

    def update(self, t: Tick) -> list[str]:
        """Advance every criterion by one tick; returns the infraction types (result.json keys) of the events this
        tick added, one entry per event (usually none)."""
        before = {kind: len(events) for kind, events in self.infractions().items()}
        self.time = t.time
        for c in (self.completion, self.outside, self.collisions, self.red_light, self.stop_sign, self.in_route, self.blocked, self.lane_dev):
            c.update(t)
        if t.time > self.timeout and not self.completion.completed:  # the Leaderboard's TimeOut fires at elapsed > budget
            self.timed_out = True
        return [kind for kind, events in self.infractions().items() for _ in events[before[kind] :]]

    @property
    def done(self) -> str | None:
        if self.completion.completed:
            return "completed"
        if self.in_route.failed:
            return "route_deviation"
        if self.blocked.failed:
            return "blocked"
        if self.timed_out:
            return "timeout"
        return None

    def infractions(self) -> dict[str, list[dict]]:
        """Events so far per infraction type, keyed by the type's result.json key (Leaderboard order)."""
        by_type = {COLLISION_OF_ACTOR[kind]: events for kind, events in self.collisions.events.items()}
        by_type[Infraction.RED_LIGHT] = self.red_light.events
        by_type[Infraction.STOP_SIGN] = self.stop_sign.events
        return {t.value: by_type[t] for t in Infraction}
