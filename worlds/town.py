"""Town data model: lanes, junctions, traffic control and static props, plus lane look-ups."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import accumulate

import numpy as np
from scipy.spatial import cKDTree

LANE_WIDTH = 3.5
SIDEWALK_WIDTH = 3.0
JUNCTION_RADIUS = 12.0  # lanes end (stop line) this far from the junction centre
SPEED_LIMIT = 8.33  # m/s, 30 km/h as in CARLA's towns


@dataclass
class Lane:
    """One directed driving lane; road lanes belong to a road, connectors to a junction."""

    id: int
    points: np.ndarray  # (M, 2) centre line, about every 0.5 m
    road: int  # road id, -1 for junction connectors
    junction: int  # junction id for connectors, -1 for road lanes
    turn: str  # "follow" on roads; "left", "right", "straight" through junctions
    successors: list[int] = field(default_factory=list)
    predecessors: list[int] = field(default_factory=list)
    end_junction: int = -1  # the junction a road lane runs into (-1 for connectors)
    width: float = LANE_WIDTH
    speed_limit: float = SPEED_LIMIT

    def __post_init__(self) -> None:
        d = np.diff(self.points, axis=0)
        self.s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(d, axis=1))])
        self.heading = np.arctan2(*np.gradient(self.points, axis=0)[:, ::-1].T)
        self.length = float(self.s[-1])

    @property
    def in_junction(self) -> bool:
        return self.junction >= 0


@dataclass
class TrafficLight:
    """A signal head controlling one incoming lane; its stop line is the lane's end."""

    id: int
    junction: int
    lane: int
    phase: int  # 0 or 1: which half of the junction's cycle is green
    stop_line: np.ndarray  # (2, 2) end points across the lane
    head: np.ndarray  # (3,) position of the head's centre
    yaw: float  # direction the head faces (towards approaching traffic)
    pole: np.ndarray  # (2,) foot of the mast


@dataclass
class StopSign:
    """A stop sign controlling one incoming lane; its area is the last metres before the line."""

    id: int
    junction: int
    lane: int
    stop_line: np.ndarray  # (2, 2)
    pos: np.ndarray  # (2,) sign post
    yaw: float


@dataclass
class Junction:
    """Where roads meet: a signalised or stop-sign junction and its lanes in and out."""

    id: int
    pos: np.ndarray
    kind: str  # "signal" or "stop"
    incoming: list[int] = field(default_factory=list)
    outgoing: list[int] = field(default_factory=list)
    offset: float = 0.0  # signal cycle offset, seconds


@dataclass
class Building:
    """A box building beside the road, with its facade's atlas index."""

    x: float
    y: float
    yaw: float
    length: float  # along yaw
    width: float
    height: float
    colour: int  # facade index in the atlas


@dataclass
class Prop:
    """A round static obstacle: tree, street lamp, traffic-light mast or sign post."""

    kind: str
    x: float
    y: float
    radius: float
    height: float


@dataclass
class Road:
    """A two-way road between two junctions: its centre line and its two lanes."""

    id: int
    centre: np.ndarray  # (M, 2) centre line between the two directions, junction to junction
    junctions: tuple[int, int]
    lanes: tuple[int, int]  # (forward lane id, backward lane id)


@dataclass
class Town:
    """A whole procedurally built town: lanes, roads, junctions, lights, stop signs, buildings, props and its bounds."""

    name: str
    seed: int
    lanes: list[Lane]
    roads: list[Road]
    junctions: list[Junction]
    lights: list[TrafficLight]
    stop_signs: list[StopSign]
    buildings: list[Building]
    props: list[Prop]
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax

    def __post_init__(self) -> None:
        self._pts = np.concatenate([lane.points for lane in self.lanes])
        self._tree = cKDTree(self._pts)
        # per stacked lane point: its lane and index in it; per lane: its size, first stacked point and headings
        self._owner_list = [lane.id for lane in self.lanes for _ in range(len(lane.points))]
        self._idx_list = [i for lane in self.lanes for i in range(len(lane.points))]
        self._lane_size_list = [len(lane.points) for lane in self.lanes]
        self._lane_start_list = list(accumulate(self._lane_size_list, initial=0))[:-1]
        self._heading_lists = [lane.heading.tolist() for lane in self.lanes]
        self._xs, self._ys = self._pts[:, 0].tolist(), self._pts[:, 1].tolist()
        self._last_query: tuple | None = None  # (query, answer) of the last nearest_lane call
        self._last_near: tuple | None = None  # (point, candidates) of the last nearest_lane call
        self.light_of_lane = {l.lane: l for l in self.lights}
        self.sign_of_lane = {s.lane: s for s in self.stop_signs}

    def nearest_lane(self, p, heading: float | None = None, k: int = 8) -> tuple[int, float, float]:
        """Nearest driving lane to point p: (lane id, distance to its centre, lane heading there).

        With `heading`, ties between overlapping junction connectors go to the best-aligned one.
        The last answer, and the last point's candidates, are kept: the traffic and the criteria ask about the same
        point several times per tick (with and without a heading).
        """
        p = np.asarray(p, dtype=float)
        where = (p.tobytes(), k)
        query = (where, heading)
        last = self._last_query
        if last is not None and last[0] == query:
            return last[1]
        near = self._last_near
        if near is None or near[0] != where:
            _, ii = self._tree.query(p, k=k)
            near = (where, self._candidates(np.atleast_1d(ii), p))
            self._last_near = near
        best = None
        for lane_id, d, h in near[1]:
            key = d
            if heading is not None:
                key = d + 0.5 * abs(((heading - h) + np.pi) % (2 * np.pi) - np.pi)
            if best is None or key < best[0]:
                best = (key, lane_id, d, h)
        answer = best[1], best[2], best[3]
        self._last_query = (query, answer)
        return answer

    def _candidates(self, ii: np.ndarray, p: np.ndarray) -> list[tuple[int, float, float]]:
        """For each nearby lane point (index into the stacked lane points): its lane, the distance from p to the
        nearer of the lane's segments either side of the point (the first on a tie), and the lane heading at the
        segment end nearer p's projection, as (lane id, distance, heading).

        Each projection is worlds.geometry.project_segments' arithmetic on one segment, in Python floats."""
        px, py = float(p[0]), float(p[1])
        last = len(self._xs) - 1
        out = []
        for i in ii.tolist():
            lane_id, j = self._owner_list[i], self._idx_list[i]
            size = self._lane_size_list[lane_id]
            seg = max(j - 1, 0)
            g = self._lane_start_list[lane_id] + seg
            tc, dc = self._project(g, min(g + 1, last), px, py)
            if min(j + 1, size - 1) - seg == 2:  # the point has a segment on either side
                t1, d1 = self._project(g + 1, min(g + 2, last), px, py)
                if d1 < dc or (d1 != d1 and dc == dc):  # np.argmin: the smaller, a NaN first
                    seg, tc, dc = seg + 1, t1, d1
            heading = self._heading_lists[lane_id]
            out.append((lane_id, dc, heading[seg] if tc < 0.5 else heading[min(seg + 1, len(heading) - 1)]))
        return out

    def _project(self, ia: int, ib: int, px: float, py: float) -> tuple[float, float]:
        """(t, distance) of p's projection onto the segment between stacked lane points ia and ib: project_segments'
        operations in its order (a sum of two products as one addition, np.clip's bounds, the norm as the square
        root of the sum of squares)."""
        ax, ay, bx, by = self._xs[ia], self._ys[ia], self._xs[ib], self._ys[ib]
        abx, aby = bx - ax, by - ay
        L2 = max(abx * abx + aby * aby, 1e-12)
        t = min(max(((px - ax) * abx + (py - ay) * aby) / L2, 0.0), 1.0)
        dx, dy = ax + t * abx - px, ay + t * aby - py
        return t, math.sqrt(dx * dx + dy * dy)

    def distance_to_lanes(self, p) -> float:
        """Distance from p to the closest driving-lane centre line."""
        return self.nearest_lane(p)[1]
