"""Town data model: lanes, junctions, traffic control and static props, plus lane look-ups."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from worlds.geometry import project_segments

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
        pts, owner, idx = [], [], []
        for lane in self.lanes:
            pts.append(lane.points)
            owner.append(np.full(len(lane.points), lane.id))
            idx.append(np.arange(len(lane.points)))
        self._pts = np.concatenate(pts)
        self._owner = np.concatenate(owner)
        self._idx = np.concatenate(idx)
        self._tree = cKDTree(self._pts)
        self._lane_size = np.array([len(lane.points) for lane in self.lanes])
        self._lane_start = np.concatenate([[0], np.cumsum(self._lane_size)[:-1]]).astype(int)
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

        All candidates' segments go through worlds.geometry's projection in one batch, row by row the same
        arithmetic as projecting onto each lane's one or two segments separately."""
        owner, j = self._owner[ii], self._idx[ii]
        size = self._lane_size[owner]
        lo = np.maximum(j - 1, 0)
        two = np.minimum(j + 1, size - 1) - lo == 2  # the point has a segment on either side
        g = self._lane_start[owner] + lo
        last = len(self._pts) - 1
        a = self._pts[np.concatenate([g, g + 1])]
        b = self._pts[np.minimum(np.concatenate([g + 1, g + 2]), last)]
        t, d = project_segments(a, b, p)
        n = len(ii)
        t, d = t.tolist(), d.tolist()
        out = []
        for c, (lane_id, seg, second) in enumerate(zip(owner.tolist(), lo.tolist(), two.tolist())):
            d0, d1 = d[c], d[n + c]
            tc, dc = t[c], d0
            if second and (d1 < d0 or (d1 != d1 and d0 == d0)):  # np.argmin: the smaller, a NaN first
                seg, tc, dc = seg + 1, t[n + c], d1
            heading = self.lanes[lane_id].heading
            h = heading[seg] if tc < 0.5 else heading[min(seg + 1, len(heading) - 1)]
            out.append((lane_id, dc, float(h)))
        return out

    def distance_to_lanes(self, p) -> float:
        """Distance from p to the closest driving-lane centre line."""
        return self.nearest_lane(p)[1]
