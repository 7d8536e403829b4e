"""NPC pedestrians: walkers on the sidewalk network who cross at zebra crossings by the rules.

At a signal a walker crosses while the road's light is red and long enough remains of it; at a stop
junction when neither the ego nor a vehicle approaches. Nobody starts across a crossing that a standing ego
covers, and a walker whose next step would take it up to a standing ego waits, then turns back: people do
not walk into a parked car (a moving ego is not looked at, so a car that drives into someone still hits
them). Scripted walkers walk a straight line and are snapped back onto the nearest sidewalk at its end. Pure
kinematics: the PyBullet bodies are placed by sim.traffic.
"""

from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sim.lights import red_remaining
from sim.vehicle import DT, VehicleParams
from worlds.actors import WALKER_RADIUS
from worlds.geometry import Profile
from worlds.sidewalks import WalkEdge, build_walk_graph

if TYPE_CHECKING:
    from sim.npc_vehicles import Vehicle
    from sim.vehicle import VehicleState
    from worlds.town import Town

WALKER_ID0 = 2000  # scene actor id of walker 0

WALKER_SPEED_MIN, WALKER_SPEED_MAX = 1.1, 1.6  # m/s, walking speed drawn uniformly per walker
FORWARD_P = 0.5  # probability a placed or snapped walker walks its edge forward
CROSS_TIME_SPEED = 1.1  # m/s, speed a signal crossing is timed at against the red remaining
CROSS_TIME_MARGIN = 1.0  # s of red that must remain beyond the crossing time
EGO_NEAR = 25.0  # m from the crossing's middle within which a moving ego blocks a stop-junction crossing
MOVING_SPEED = 0.3  # m/s above which the ego or a vehicle counts as moving
APPROACH_RANGE = 25.0  # m before the end of the incoming lane within which a moving vehicle blocks a crossing
EXIT_RANGE = 6.0  # m from the start of the outgoing lane within which any vehicle blocks a crossing
SEGMENT_FLOOR = 1e-6  # m, shortest scripted segment (keeps the progress fraction finite)
EGO_LENGTH, EGO_WIDTH = VehicleParams.length, VehicleParams.width  # m, the ego's box
EGO_CLEARANCE = 0.3  # m, least gap a walker keeps from a standing ego's box
EGO_LOOK = 30.0  # m between the ego and a crossing's middle beyond which a standing ego cannot cover it
CROSSING_SAMPLE = 0.5  # m between the points of a crossing tested against a standing ego
TURN_BACK_AFTER = 2.0  # s a walker waits in front of a standing ego before it turns back
EGO_REACH = 4.0  # m between a walker and the ego's centre beyond which the walker cannot be near its box
NEARER = 1e-3  # m a step must take a walker nearer the ego's box to count as walking into it (not past it)


def box_gap(ego: VehicleState, pts: np.ndarray) -> np.ndarray:
    """Distance from each (N, 2) point to the ego's box (0 inside): how near a walker there stands to the car."""
    d = pts - [ego.x, ego.y]
    c, s = np.cos(ego.yaw), np.sin(ego.yaw)
    lon, lat = d[:, 0] * c + d[:, 1] * s, d[:, 1] * c - d[:, 0] * s
    return np.hypot(np.maximum(np.abs(lon) - EGO_LENGTH / 2, 0.0), np.maximum(np.abs(lat) - EGO_WIDTH / 2, 0.0))


@dataclass
class Walker:
    """One pedestrian: its walk-graph edge and direction, distance along it, speed and crossing state."""

    idx: int
    edge: int = 0
    forward: bool = True
    s: float = 0.0
    v: float = 1.3
    waiting: bool = False
    frozen_until: float = -1.0
    held_since: float | None = None  # time it stopped in front of a standing ego, None while it walks
    script: dict | None = None
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    @property
    def actor_id(self) -> int:
        """The walker's scene actor id (reported in ego collisions)."""
        return WALKER_ID0 + self.idx


class _EdgeTrack:
    """A walk edge as walkers follow it: its points' x, y over the arc length (for interpolation), its length, and per
    point and direction the walker's yaw there (the heading of the chord around the point, turned half a turn when
    walking the edge backward), each yaw computed on first use."""

    def __init__(self, e: WalkEdge) -> None:
        self.points = e.points
        self.profile = Profile(e.s.tolist(), e.points[:, 0].tolist(), e.points[:, 1].tolist())
        self.s = self.profile.xp
        self.n = len(self.s)
        self.length = self.s[-1]  # WalkEdge.length's value
        self._yaws: dict[bool, list[float | None]] = {True: [None] * self.n, False: [None] * self.n}

    def yaw(self, k: int, forward: bool) -> float:
        """The yaw of a walker at point k walking forward or backward."""
        yaws = self._yaws[forward]
        yaw = yaws[k]
        if yaw is None:
            d = self.points[min(k + 1, self.n - 1)] - self.points[max(k - 1, 0)]
            yaw = yaws[k] = float(np.arctan2(d[1], d[0]) + (0.0 if forward else np.pi))
        return yaw


class Crowd:
    """All pedestrians of one run on the town's walk graph: placement, stepping, crossing rules, snapping."""

    def __init__(self, town: Town, rng: np.random.Generator) -> None:
        self.town, self.rng = town, rng
        self.walk = build_walk_graph(town)
        self.walkers: list[Walker] = []
        self._crossing_points: dict[int, np.ndarray] = {}
        self._tracks: dict[int, _EdgeTrack] = {}

    def positions(self) -> np.ndarray:
        """(M, 2) walker positions, the obstacles vehicles brake for."""
        return np.array([[w.x, w.y] for w in self.walkers]) if self.walkers else np.zeros((0, 2))

    def spawn(self) -> None:
        """Place every walker on a random sidewalk."""
        for w in self.walkers:
            self.place(w)

    def place(self, w: Walker) -> None:
        """Put the walker at a random spot and direction on a random sidewalk, with a random speed."""
        sidewalks = [e for e in self.walk.edges if e.kind == "sidewalk"]
        e = sidewalks[int(self.rng.integers(len(sidewalks)))]
        w.edge, w.forward = e.id, bool(self.rng.random() < FORWARD_P)
        w.s = float(self.rng.uniform(0.0, e.length))
        w.v = float(self.rng.uniform(WALKER_SPEED_MIN, WALKER_SPEED_MAX))
        w.waiting, w.frozen_until, w.script, w.held_since = False, -1.0, None, None
        self.pose(w)

    def pose(self, w: Walker) -> None:
        """Set x, y, yaw from the scripted segment or from the edge, distance and direction."""
        if w.script is not None:
            a, b = w.script["from"], w.script["to"]
            f = min(w.s / max(np.linalg.norm(b - a), SEGMENT_FLOOR), 1.0)
            p = a + (b - a) * f
            w.x, w.y = float(p[0]), float(p[1])
            w.yaw = float(np.arctan2(*(b - a)[::-1]))
            return
        track = self._track(w.edge)
        s = w.s if w.forward else track.length - w.s
        w.x, w.y = track.profile.at(s)
        k = track.n if s != s else bisect_left(track.s, s)  # np.searchsorted (a NaN sorts last)
        w.yaw = track.yaw(min(k, track.n - 1), w.forward)

    def _track(self, edge: int) -> _EdgeTrack:
        """The walk edge's interpolation profile and yaws, built on first use."""
        track = self._tracks.get(edge)
        if track is None:
            track = self._tracks[edge] = _EdgeTrack(self.walk.edges[edge])
        return track

    def may_cross(self, edge: WalkEdge, time: float, ego: VehicleState, light_states: list[str], vehicles: list[Vehicle]) -> bool:
        """Whether a walker waiting at this crossing may start: red long enough at a signal, no traffic at a stop junction."""
        t = self.town
        inc, out = edge.lanes
        j = t.junctions[edge.junction]
        if self._covers(edge, ego):
            return False
        if j.kind == "signal":
            light = t.light_of_lane[inc]
            if light_states[light.id] != "red":
                return False
            return red_remaining(light.phase, time, j.offset) > edge.length / CROSS_TIME_SPEED + CROSS_TIME_MARGIN
        mid = edge.points[len(edge.points) // 2]
        if np.hypot(ego.x - mid[0], ego.y - mid[1]) < EGO_NEAR and ego.speed > MOVING_SPEED:
            return False
        for v in vehicles:
            if v.lane < 0:
                continue
            if v.lane == inc and v.s > t.lanes[inc].length - APPROACH_RANGE and v.v > MOVING_SPEED:
                return False
            if v.lane == out and v.s < EXIT_RANGE:
                return False
            if t.lanes[v.lane].in_junction and t.lanes[v.lane].successors and t.lanes[v.lane].successors[0] == out:
                return False
        return True

    def _covers(self, edge: WalkEdge, ego: VehicleState) -> bool:
        """Whether a standing ego's box comes within a walker's clearance of this crossing."""
        mid = edge.points[len(edge.points) // 2]
        if ego.speed > MOVING_SPEED or np.hypot(ego.x - mid[0], ego.y - mid[1]) > EGO_LOOK:
            return False
        if edge.id not in self._crossing_points:
            s = np.arange(0.0, edge.length + CROSSING_SAMPLE, CROSSING_SAMPLE)
            self._crossing_points[edge.id] = np.stack([np.interp(s, edge.s, edge.points[:, 0]), np.interp(s, edge.s, edge.points[:, 1])], axis=1)
        return bool(box_gap(ego, self._crossing_points[edge.id]).min() < WALKER_RADIUS + EGO_CLEARANCE)

    def _held(self, w: Walker, before: tuple[float, float, float], ego: VehicleState, time: float) -> bool:
        """Undo a step (before: s, x, y) that takes the walker up to a standing ego's box; after a while it turns back."""
        now, then = box_gap(ego, np.array([[w.x, w.y], before[1:]]))
        if now >= WALKER_RADIUS + EGO_CLEARANCE or now > then - NEARER:
            w.held_since = None
            return False
        w.s = before[0]
        if w.held_since is None:
            w.held_since = time
        elif time - w.held_since >= TURN_BACK_AFTER:
            w.held_since = None
            if w.script is not None:
                length = float(np.linalg.norm(w.script["to"] - w.script["from"]))
                w.script["from"], w.script["to"] = w.script["to"], w.script["from"]
                w.s = length - w.s
            else:
                w.forward, w.s = not w.forward, self.walk.edges[w.edge].length - w.s
        self.pose(w)
        return True

    def step(self, time: float, ego: VehicleState, light_states: list[str], vehicles: list[Vehicle]) -> None:
        """Advance every walker by one tick: scripted ones along their segment, the rest along the walk graph."""
        standing = ego.speed <= MOVING_SPEED
        for w in self.walkers:
            if time < w.frozen_until:
                continue
            w.frozen_until = -1.0  # the freeze is over (walker_array reports it walking again)
            before = (w.s, w.x, w.y)
            near = standing and np.hypot(w.x - ego.x, w.y - ego.y) < EGO_REACH
            if not near:
                w.held_since = None
            if w.script is not None:
                if w.script.get("start", np.inf) > time:
                    continue
                w.s += w.script["speed"] * DT
                if near:
                    self.pose(w)
                    if self._held(w, before, ego, time):
                        continue
                if w.s >= np.linalg.norm(w.script["to"] - w.script["from"]):
                    end = w.script["to"]
                    w.script = None
                    self.snap(w, end)
                self.pose(w)
                continue
            e = self.walk.edges[w.edge]
            if w.waiting:
                if self.may_cross(e, time, ego, light_states, vehicles):
                    w.waiting = False
                else:
                    continue
            w.s += w.v * DT
            length = self._track(e.id).length
            if near and w.s < length:
                self.pose(w)
                if self._held(w, before, ego, time):
                    continue
            if w.s >= length:
                node = e.nodes[1] if w.forward else e.nodes[0]
                options = [k for k in self.walk.node_edges[node] if k != e.id] or [e.id]
                nxt = self.walk.edges[int(options[int(self.rng.integers(len(options)))])]
                w.edge, w.forward, w.s = nxt.id, nxt.nodes[0] == node, 0.0
                w.waiting = nxt.kind == "crossing"
            self.pose(w)

    def snap(self, w: Walker, p: np.ndarray) -> None:
        """Put the walker on the sidewalk point nearest p, in a random direction (pose not updated)."""
        best = None
        for e in self.walk.edges:
            if e.kind != "sidewalk":
                continue
            d = np.linalg.norm(e.points - p, axis=1)
            k = int(np.argmin(d))
            if best is None or d[k] < best[0]:
                best = (d[k], e.id, float(e.s[k]))
        _, w.edge, s = best
        w.forward = bool(self.rng.random() < FORWARD_P)
        w.s = s if w.forward else self.walk.edges[w.edge].length - s
