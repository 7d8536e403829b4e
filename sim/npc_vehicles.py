"""NPC vehicles: their state and the fleet that decides and moves them along lane centres, one tick at a time.

Each tick every vehicle decides its acceleration in turn (HighwayEnv's IDMVehicle.act as short named
steps): the gap to the nearest leader on its path lanes, then to the ego and to pedestrians on its path,
then the junction entry rule (lights, stop signs, connector reservations), a free speed lowered for curves
ahead, and scripted braking. A vehicle that commits to a connector reserves it for the vehicles after it
in the same tick. Then all vehicles move, advance lanes, stuck ones are respawned and NPC-NPC collisions
are counted. Pure kinematics: the PyBullet bodies are placed by sim.traffic.
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from sim.collision import obb_overlap
from sim.driver import A_LAT, A_MAX, B_COMF, S0, idm, junction_conflicts
from sim.vehicle import DT
from worlds.actors import WALKER_RADIUS
from worlds.geometry import Profile, box_corners

if TYPE_CHECKING:
    from sim.vehicle import VehicleState
    from worlds.town import Junction, Lane, Town

VEHICLE_ID0 = 1000  # scene actor id of vehicle 0

# path search
LOOKAHEAD = 45.0  # m of path ahead searched for leaders, the ego, pedestrians and curves
PATH_BOX_MARGIN = 3.5  # m around the path's bounding box before testing the ego and pedestrians point by point

# the ego (hard-coded size: sim.vehicle.VehicleParams' default 4.9 m x 2.1 m)
EGO_HALF_LENGTH = 2.45  # m
EGO_HALF_WIDTH = 1.05  # m
EGO_CLEARANCE = 0.4  # m of lateral clearance beyond both half-widths for the ego to count as on the path
EGO_JUNCTION_RADIUS = 24.0  # m, junctions farther than this from the ego cannot be covered by it
EGO_PROBE_NEAR_T, EGO_PROBE_NEAR_AHEAD = 0.5, 2.0  # s of travel and m ahead of the ego: first probe point
EGO_PROBE_FAR_T, EGO_PROBE_FAR_AHEAD = 1.0, 2.5  # s of travel and m ahead of the ego: second probe point
EGO_COVER_DISTANCE = 3.2  # m from a probe point to a connector the ego covers
EGO_LANE_MATCH = 2.5  # m, farthest the ego may be from its nearest lane to count as approaching on it
EGO_APPROACH_DISTANCE = 12.0  # m to the stop line within which the ego is about to enter a connector
EGO_APPROACH_SPEED = 1.0  # m/s the ego must exceed to count as about to enter

# pedestrians
WALKER_CLEARANCE = 0.6  # m of lateral clearance beyond the vehicle half-width and the walker radius
WALKER_STOP_GAP = 1.0  # m between the front bumper and a pedestrian on the path
WALKER_PAD = 1e-6  # m added to the clearance when ruling pedestrians out by the path's box (rounding is ~1e-13 m)

# junction entry
YELLOW_MARGIN = 0.5  # m added to the distance to the line when deciding whether a yellow can be stopped for
STOP_LINE_REACH = 3.0  # m to the line within which a vehicle counts as stopped at a stop sign
STOPPED_SPEED = 0.1  # m/s below which a vehicle counts as standing still
STOP_SIGN_WAIT = 0.8  # s standing at a stop sign before going
COMMIT_DECEL = 2.5  # m/s², deceleration of the braking distance within which a vehicle commits to a connector
COMMIT_MARGIN = 3.0  # m added to that braking distance (and the least commit distance)
STOP_LINE_GAP = 0.5  # m before the line where a vehicle not allowed to enter aims to stop
STOP_S0 = 0.5  # m, IDM jam distance used toward a stop line

# speed
CURVE_DECEL = 2.0  # m/s², deceleration allowed to reach a curve's speed ahead
CURVE_WINDOW = 5  # lane samples of the curvature moving average (lanes with fewer keep the speed limit)
DS_FLOOR = 1e-6  # m, smallest sample spacing in the heading derivative
KAPPA_FLOOR = 1e-4  # 1/m, smallest curvature (caps the curve speed)
SCRIPT_BRAKE = -7.0  # m/s², scripted hard braking of a lead vehicle
A_MIN = -8.0  # m/s², strongest deceleration

# spawning and respawning
ROAD_LANE_MIN_LENGTH = 20.0  # m, shortest non-junction lane vehicles spawn on
SPAWN_S_MIN = 4.0  # m from the lane start, earliest spawn position
SPAWN_END_MARGIN = 8.0  # m before the lane end, latest spawn position ...
SPAWN_S_MAX_FLOOR = 4.5  # m ... but at least this far from the lane start
SPAWN_SPACING = 12.0  # m, least distance to any placed vehicle
SPAWN_TRIES = 200  # random spots tried before giving up
V0_FACTOR_MIN, V0_FACTOR_MAX = 0.75, 1.0  # desired speed as a fraction of the speed limit, drawn uniformly
RESET_EGO_CLEAR = 25.0  # m from the ego, least spawn distance at reset
RESET_SPEED_FACTOR = 0.5  # initial speed as a fraction of the desired speed
STUCK_RESPAWN = 40.0  # s standing still before a vehicle is respawned
RESPAWN_EGO_HIDDEN = 30.0  # m from the ego beyond which a stuck vehicle may be respawned
RESPAWN_EGO_CLEAR = 40.0  # m from the ego, least distance of a respawn spot
COLLISION_CHECK_RADIUS = 5.5  # m between centres below which two vehicles' boxes are tested for overlap
FAR_MARGIN = 1e-6  # m beyond a radius past which a cheap distance pre-test may skip the exact one (rounding is ~1e-14 m)


@dataclass
class Vehicle:
    """One NPC vehicle: size, position on the lane graph (lane -1: not placed), planned path and rule state."""

    idx: int
    length: float
    width: float
    lane: int = -1
    s: float = 0.0
    v: float = 0.0
    v0: float = 8.0
    path: list = field(default_factory=list)
    committed: int = -1
    prev_conn: int = -1
    stop_since: float | None = None
    stuck: float = 0.0
    script: dict | None = None
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    _corridor: _Corridor | None = None

    @property
    def actor_id(self) -> int:
        """The vehicle's scene actor id (reported in ego collisions)."""
        return VEHICLE_ID0 + self.idx


Box = tuple[float, float, float, float]  # x min, y min, x max, y max


class _Corridor:
    """A vehicle's planned lanes as points about 1 m apart with their distances along the path (its lane's start is 0).

    Built once per (lane, path). The distances never decrease, so the samples ahead within LOOKAHEAD are found by
    bisection, as one run [i0, i1) of samples; their bounding box comes from a table of minima and maxima over
    power-of-two runs, exactly (min and max do not round), and is kept while the window stays the same."""

    def __init__(self, key: tuple, pts: np.ndarray, dist: np.ndarray) -> None:
        self.key, self.pts, self.dist = key, pts, dist
        self.sorted = bool(np.all(dist[1:] >= dist[:-1]))
        self._dist = dist.tolist()
        self._runs = _run_extrema(pts) if self.sorted else []
        self._last: tuple[int, int, Box] | None = None  # the last window and its box
        self._ahead: tuple[float, slice | np.ndarray, Box | None] | None = None  # the last s, its window and box

    def ahead(self, s: float) -> tuple[slice | np.ndarray, Box | None]:
        """The window and box of the samples ahead of s (kept for a vehicle that stands still)."""
        last = self._ahead
        if last is None or last[0] != s:
            win = self.window(s)
            last = self._ahead = (s, win, self.box(win))
        return last[1], last[2]

    def window(self, s: float) -> slice | np.ndarray:
        """The samples with 0 < distance - s < LOOKAHEAD, as the boolean test on every sample selects them.

        For sorted distances a - s > 0 exactly when a > s, and a - s grows with a, so both ends are bisections."""
        if not self.sorted:
            d = self.dist - s
            return np.flatnonzero((d > 0) & (d < LOOKAHEAD))
        dist = self._dist
        i0 = bisect_right(dist, s)
        i1 = bisect_left(dist, s + LOOKAHEAD)  # a guess at the first sample with a - s >= LOOKAHEAD, then exactly:
        while i1 > i0 and dist[i1 - 1] - s >= LOOKAHEAD:
            i1 -= 1
        while i1 < len(dist) and dist[i1] - s < LOOKAHEAD:
            i1 += 1
        return slice(i0, max(i0, i1))

    def box(self, win: slice | np.ndarray) -> Box | None:
        """The x min, y min, x max, y max of the window's samples, the values of their min(0) and max(0); None when
        the window is empty."""
        if isinstance(win, np.ndarray):
            if not len(win):
                return None
            sel = self.pts[win]
            lo, hi = sel.min(0), sel.max(0)
            return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
        i0, i1 = win.start, win.stop
        if i1 <= i0:
            return None
        last = self._last
        if last is not None and last[0] == i0 and last[1] == i1:
            return last[2]
        k = (i1 - i0).bit_length() - 1
        j = i1 - (1 << k)
        xmin, ymin, xmax, ymax = self._runs[k]
        box = min(xmin[i0], xmin[j]), min(ymin[i0], ymin[j]), max(xmax[i0], xmax[j]), max(ymax[i0], ymax[j])
        self._last = (i0, i1, box)
        return box

    def samples(self, win: slice | np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
        """The window's points and their distances ahead of s."""
        return self.pts[win], self.dist[win] - s


def _run_extrema(pts: np.ndarray) -> list[tuple[list[float], list[float], list[float], list[float]]]:
    """For k = 0, 1, ...: x min, y min, x max, y max of pts[i : i + 2**k] for every i (a sparse table)."""
    lo, hi = pts, pts
    xs, ys = pts[:, 0].tolist(), pts[:, 1].tolist()
    runs = [(xs, ys, xs, ys)]
    step = 1
    while 2 * step <= len(pts):
        lo, hi = np.minimum(lo[:-step], lo[step:]), np.maximum(hi[:-step], hi[step:])
        runs.append((lo[:, 0].tolist(), lo[:, 1].tolist(), hi[:, 0].tolist(), hi[:, 1].tolist()))
        step *= 2
    return runs


@dataclass
class _Tick:
    """What every vehicle's decision sees in one tick; `occupied` grows as vehicles commit to connectors.

    `ahead` holds, per vehicle index with path samples ahead, its corridor, the window of those samples and whether
    the ego is inside their box (widened by PATH_BOX_MARGIN); `walkers_near` the pedestrians inside each of those
    boxes (only for vehicles with any)."""

    time: float
    ego: VehicleState
    ego_xy: np.ndarray
    walker_xy: np.ndarray
    light_states: list[str]
    occupied: set[int]
    on_lane: dict[int, list[Vehicle]]
    ego_cov: set[int]
    ego_app: set[int]
    ahead: dict[int, tuple[_Corridor, slice | np.ndarray, bool]] = field(default_factory=dict)
    walkers_near: dict[int, np.ndarray] = field(default_factory=dict)


def _stacked(parts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The parts' points stacked, and each part's first row (for per-part reductions)."""
    return np.concatenate(parts), np.cumsum([0] + [len(q) for q in parts[:-1]])


def _squared_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) squared distances between the rows of a (N, 2) and b (M, 2): dx * dx + dy * dy, the same values as
    ((a[:, None] - b[None]) ** 2).sum(2) without the slow reduction over a length-2 axis."""
    dx = a[:, None, 0] - b[None, :, 0]
    dy = a[:, None, 1] - b[None, :, 1]
    return dx * dx + dy * dy


def _distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) distances between the rows of a and b: the same values as np.linalg.norm(a[:, None] - b[None], axis=2),
    which is the square root of the same sum of squares."""
    return np.sqrt(_squared_distances(a, b))


def _walkers_in_boxes(walker_xy: np.ndarray, boxes: list[tuple[Vehicle, Box]]) -> dict[int, np.ndarray]:
    """Per vehicle index, the pedestrians (rows of walker_xy, in order) that may stand on its path: inside the box of
    its path samples ahead widened by PATH_BOX_MARGIN (the corridor test), and within the clearance of that box.

    A pedestrian farther than the clearance (plus WALKER_PAD) from the box is farther than it from every sample, so
    it never meets the point-by-point test; leaving it out changes no result. Both tests in one: a box widened by
    the smaller of the two widths (subtraction rounds monotonically, so the narrower box is inside the wider)."""
    vehicles = [v for v, _ in boxes]
    box = np.array([b for _, b in boxes])  # x min, y min, x max, y max
    clearance = [v.width / 2 + WALKER_RADIUS + WALKER_CLEARANCE + WALKER_PAD for v in vehicles]
    pad = np.minimum(clearance, PATH_BOX_MARGIN)[:, None]
    lo_x, lo_y, hi_x, hi_y = (box[:, i : i + 1] for i in range(4))
    wx, wy = walker_xy[None, :, 0], walker_xy[None, :, 1]
    inside = (wx >= lo_x - pad) & (wy >= lo_y - pad) & (wx <= hi_x + pad) & (wy <= hi_y + pad)
    return {vehicles[r].idx: walker_xy[inside[r]] for r in np.flatnonzero(inside.any(1)).tolist()}


def _nearer(current: tuple[float, float], candidate: tuple[float, float] | None) -> tuple[float, float]:
    """The candidate (gap, leader speed) where it is strictly closer than the current one."""
    if candidate is not None and candidate[0] < current[0]:
        return candidate
    return current


class Fleet:
    """All NPC vehicles of one run on the lane graph: spawning, per-tick decisions and motion, and their counters."""

    def __init__(self, town: Town, rng: np.random.Generator) -> None:
        self.town, self.rng = town, rng
        self.vehicles: list[Vehicle] = []
        self.npc_collisions = 0
        self.npc_red_light = 0
        self.respawns = 0
        self._overlaps: set[tuple[int, int]] = set()
        self._lane_tables()

    # ---- static tables ----------------------------------------------------------------------
    def _lane_tables(self) -> None:
        t = self.town
        self.heading = [np.unwrap(l.heading) for l in t.lanes]
        self.v_curve = []
        for l in t.lanes:
            if len(l.points) < CURVE_WINDOW:
                self.v_curve.append(l.speed_limit)
                continue
            dh = np.abs(np.diff(self.heading[l.id])) / np.maximum(np.diff(l.s), DS_FLOOR)
            kappa = np.convolve(dh, np.ones(CURVE_WINDOW) / CURVE_WINDOW, mode="same").max()
            self.v_curve.append(float(min(l.speed_limit, np.sqrt(A_LAT / max(kappa, KAPPA_FLOOR)))))
        self.conflicts = junction_conflicts(t)
        self.junction_connectors = {j.id: [c.id for c in t.lanes if c.junction == j.id] for j in t.junctions}
        self.road_lanes = [l.id for l in t.lanes if not l.in_junction and l.length > ROAD_LANE_MIN_LENGTH]
        self._pts = [l.points[::2] for l in t.lanes]  # ~1 m apart, for path corridors
        self._ss = [l.s[::2] for l in t.lanes]
        self._length = [l.length for l in t.lanes]
        self._profile = [Profile(l.s.tolist(), l.points[:, 0].tolist(), l.points[:, 1].tolist(), self.heading[l.id].tolist()) for l in t.lanes]
        self._junction_xy = [(float(j.pos[0]), float(j.pos[1])) for j in t.junctions]
        self._connector_pts = {j: _stacked([self._pts[c] for c in cs]) for j, cs in self.junction_connectors.items() if cs}

    def pose(self, lane: int, s: float) -> tuple[float, float, float]:
        """x, y, yaw of the lane centre `s` metres along `lane` (np.interp's values)."""
        return self._profile[lane].at(s)

    # ---- spawning -----------------------------------------------------------------------------
    def extend_path(self, v: Vehicle) -> None:
        """Append random successors until the vehicle has three lanes planned beyond its current one."""
        last = v.path[-1] if v.path else v.lane
        while len(v.path) < 3:
            succ = self.town.lanes[last].successors
            if not succ:
                break
            last = int(succ[int(self.rng.integers(len(succ)))]) if len(succ) > 1 else int(succ[0])
            v.path.append(last)

    def free_spot(self, ego_xy: np.ndarray, min_ego: float, max_ego: float = np.inf, tries: int = SPAWN_TRIES) -> tuple[int, float] | None:
        """A random (lane, s) on a road lane between min_ego and max_ego from the ego and clear of placed vehicles."""
        for _ in range(tries):
            lane = int(self.rng.choice(self.road_lanes))
            L = self.town.lanes[lane].length
            s = float(self.rng.uniform(SPAWN_S_MIN, max(L - SPAWN_END_MARGIN, SPAWN_S_MAX_FLOOR)))
            x, y, _ = self.pose(lane, s)
            d = np.hypot(x - ego_xy[0], y - ego_xy[1])
            if d < min_ego or d > max_ego:
                continue
            if all(np.hypot(x - o.x, y - o.y) > SPAWN_SPACING for o in self.vehicles if o.lane >= 0):
                return lane, s
        return None

    def place(self, v: Vehicle, lane: int, s: float, speed: float) -> None:
        """Put the vehicle at (lane, s) with a fresh desired speed, path and rule state."""
        v.lane, v.s, v.v = lane, s, speed
        v.v0 = float(self.town.lanes[lane].speed_limit * self.rng.uniform(V0_FACTOR_MIN, V0_FACTOR_MAX))
        v.path, v.committed, v.prev_conn, v.stop_since, v.stuck, v.script = [], -1, -1, None, 0.0, None
        self.extend_path(v)
        v.x, v.y, v.yaw = self.pose(lane, s)

    def spawn(self, ego_xy: np.ndarray) -> list[Vehicle]:
        """Place every vehicle on a free road-lane spot away from the ego; returns those no spot was found for."""
        for v in self.vehicles:
            v.lane = -1
        unplaced = []
        for v in self.vehicles:
            spot = self.free_spot(ego_xy, RESET_EGO_CLEAR)
            if spot is None:
                unplaced.append(v)
                continue
            self.place(v, *spot, speed=0.0)
            v.v = RESET_SPEED_FACTOR * v.v0
        return unplaced

    # ---- per tick -------------------------------------------------------------------------------
    def step(self, time: float, ego: VehicleState, walker_xy: np.ndarray, light_states: list[str]) -> None:
        """Decide every vehicle's acceleration in turn, then move them all, respawn stuck ones, count collisions."""
        tick = self._tick(time, ego, walker_xy, light_states)
        accels = [self._accel(v, tick) if v.lane >= 0 else 0.0 for v in self.vehicles]
        for v, a in zip(self.vehicles, accels):
            if v.lane >= 0:
                self._move(v, a, light_states)
        self._respawn_stuck(tick.ego_xy)
        self._count_npc_collisions()

    def _tick(self, time: float, ego: VehicleState, walker_xy: np.ndarray, light_states: list[str]) -> _Tick:
        """The shared view of this tick: reserved connectors (the ego's included), vehicles per lane, the ego, and
        each vehicle's path ahead with the pedestrians near it (no decision moves a vehicle or changes its path)."""
        occupied, on_lane = self._occupancy()
        ego_cov, ego_app = self._ego_connectors(ego)
        occupied |= ego_cov
        tick = _Tick(time, ego, np.array([ego.x, ego.y]), walker_xy, light_states, occupied, on_lane, ego_cov, ego_app)
        x, y, m, boxes = ego.x, ego.y, PATH_BOX_MARGIN, []
        for v in self.vehicles:
            if v.lane < 0:
                continue
            corridor = self._corridor(v)
            win, box = corridor.ahead(v.s)
            if box is not None:
                boxes.append((v, box))
                ego_in = box[0] - m <= x <= box[2] + m and box[1] - m <= y <= box[3] + m  # np.all(ego_xy >= lo) and ...
                tick.ahead[v.idx] = (corridor, win, ego_in)
        if len(walker_xy) and boxes:
            tick.walkers_near = _walkers_in_boxes(walker_xy, boxes)
        return tick

    def _occupancy(self) -> tuple[set[int], dict[int, list[Vehicle]]]:
        """Connectors held by vehicles (on, committed to, or just leaving one) and the vehicles on each lane."""
        occupied, on_lane = set(), {}
        for v in self.vehicles:
            if v.lane < 0:
                continue
            on_lane.setdefault(v.lane, []).append(v)
            if self.town.lanes[v.lane].in_junction:
                occupied.add(v.lane)
            if v.committed >= 0:
                occupied.add(v.committed)
            if v.prev_conn >= 0:
                occupied.add(v.prev_conn)
        return occupied, on_lane

    def _ego_connectors(self, ego: VehicleState) -> tuple[set[int], set[int]]:
        """Connectors the ego covers now or within 1 s; and those it is about to enter (approaching)."""
        t = self.town
        covered, approaching = set(), set()
        p = np.array([ego.x, ego.y])
        h = np.array([np.cos(ego.yaw), np.sin(ego.yaw)])
        probes = np.stack([p, p + h * ego.speed * EGO_PROBE_NEAR_T + h * EGO_PROBE_NEAR_AHEAD, p + h * ego.speed * EGO_PROBE_FAR_T + h * EGO_PROBE_FAR_AHEAD])
        for j in t.junctions:
            if self._surely_far(j.id, ego.x, ego.y) or np.linalg.norm(j.pos - p) > EGO_JUNCTION_RADIUS:
                continue
            if j.id not in self._connector_pts:
                continue
            pts, starts = self._connector_pts[j.id]
            near = (_distances(pts, probes) < EGO_COVER_DISTANCE).any(1)
            for c, hit in zip(self.junction_connectors[j.id], np.logical_or.reduceat(near, starts).tolist()):
                if hit:  # the connector's least probe distance is under EGO_COVER_DISTANCE
                    covered.add(c)
        lane_id, dist, _ = t.nearest_lane(p, ego.yaw)
        lane = t.lanes[lane_id]
        if not lane.in_junction and lane.end_junction >= 0 and dist < EGO_LANE_MATCH:
            k = int(np.argmin(np.linalg.norm(lane.points - p, axis=1)))
            to_line = lane.length - lane.s[k] - EGO_HALF_LENGTH
            if to_line < EGO_APPROACH_DISTANCE and ego.speed > EGO_APPROACH_SPEED:
                for c in lane.successors:
                    approaching.add(c)
        return covered, approaching

    def _surely_far(self, junction: int, x: float, y: float) -> bool:
        """Whether the junction is certainly beyond EGO_JUNCTION_RADIUS of (x, y): a cheap pre-test with a margin far
        wider than any rounding, so that only junctions near the radius need the exact distance."""
        jx, jy = self._junction_xy[junction]
        dx, dy = jx - x, jy - y
        return dx * dx + dy * dy > (EGO_JUNCTION_RADIUS + FAR_MARGIN) ** 2

    def _corridor(self, v: Vehicle) -> _Corridor:
        """The vehicle's path samples, rebuilt only when its lane or path changes."""
        key = (v.lane, tuple(v.path))
        if v._corridor is None or v._corridor.key != key:
            pts, dist, base = [], [], 0.0
            for lane_id in [v.lane] + v.path:
                pts.append(self._pts[lane_id])
                dist.append(self._ss[lane_id] + base)
                base += self.town.lanes[lane_id].length
                if base > LOOKAHEAD + self.town.lanes[v.lane].length:
                    break
            v._corridor = _Corridor(key, np.concatenate(pts), np.concatenate(dist))
        return v._corridor

    # ---- one vehicle's decision -------------------------------------------------------------------
    def _accel(self, v: Vehicle, tick: _Tick) -> float:
        """IDM acceleration toward the free speed behind the nearest obstacle, with the junction rules and scripts."""
        lane = self.town.lanes[v.lane]
        gap, v_lead = self._leader_gap(v, tick.on_lane)
        gap, v_lead = self._path_obstacle_gap(v, tick, gap, v_lead)
        gap, v_lead, s0 = self._junction_entry(v, lane, tick, gap, v_lead)
        a = idm(v.v, self._free_speed(v, lane), gap, v_lead, s0)
        a = self._scripted_accel(v, tick.time, a)
        return float(min(max(a, A_MIN), A_MAX))  # np.clip's value, NaN kept

    def _leader_gap(self, v: Vehicle, on_lane: dict[int, list[Vehicle]]) -> tuple[float, float]:
        """Bumper gap to, and speed of, the nearest vehicle ahead on the vehicle's lane and path lanes."""
        gap, v_lead = np.inf, 0.0
        base = -v.s
        for lane_id in [v.lane] + v.path:
            for o in on_lane.get(lane_id, ()):
                if o is v:
                    continue
                d = base + o.s - (v.length + o.length) / 2
                if (lane_id != v.lane or o.s > v.s) and d < gap:
                    gap, v_lead = d, o.v
            base += self._length[lane_id]
            if base > LOOKAHEAD:
                break
        return gap, v_lead

    def _path_obstacle_gap(self, v: Vehicle, tick: _Tick, gap: float, v_lead: float) -> tuple[float, float]:
        """Tighten (gap, v_lead) with the ego, then with pedestrians, where they stand on the path ahead.

        Only the ego or pedestrians inside the box of the path samples ahead (widened by PATH_BOX_MARGIN) are
        tested point by point."""
        ahead = tick.ahead.get(v.idx)
        if ahead is None:
            return gap, v_lead
        corridor, win, ego_in = ahead
        near = tick.walkers_near.get(v.idx)
        if not ego_in and near is None:
            return gap, v_lead
        pts, pdist = corridor.samples(win, v.s)
        if ego_in:
            gap, v_lead = _nearer((gap, v_lead), self._ego_on_path(v, pts, pdist, tick))
        if near is not None:
            gap, v_lead = _nearer((gap, v_lead), self._walker_on_path(v, pts, pdist, near))
        return gap, v_lead

    def _ego_on_path(self, v: Vehicle, pts: np.ndarray, pdist: np.ndarray, tick: _Tick) -> tuple[float, float] | None:
        """Bumper gap to the ego and its speed along the vehicle's heading, if the ego (inside the path's box) is on the
        path corridor."""
        ego, ego_xy = tick.ego, tick.ego_xy
        de = _squared_distances(pts, ego_xy[None, :])[:, 0]
        k = int(np.argmin(de))
        if de[k] < (v.width / 2 + EGO_HALF_WIDTH + EGO_CLEARANCE) ** 2:
            return pdist[k] - v.length / 2 - EGO_HALF_LENGTH, max(0.0, ego.speed * float(np.cos(ego.yaw - v.yaw)))
        return None

    def _walker_on_path(self, v: Vehicle, pts: np.ndarray, pdist: np.ndarray, near: np.ndarray) -> tuple[float, float] | None:
        """Stopping gap before the first pedestrian (of those that may reach it) on the path corridor (standing, speed 0),
        if any."""
        dw = _squared_distances(pts, near)
        hit = np.flatnonzero(dw.min(1) < (v.width / 2 + WALKER_RADIUS + WALKER_CLEARANCE) ** 2)
        if len(hit):
            return pdist[hit[0]] - v.length / 2 - WALKER_STOP_GAP, 0.0
        return None

    def _junction_entry(self, v: Vehicle, lane: Lane, tick: _Tick, gap: float, v_lead: float) -> tuple[float, float, float]:
        """Before a junction: commit to the next connector when allowed and near, else stop at the line if it comes first.

        Returns (gap, v_lead, s0): the stop line replaces the leader when it is nearer, with the stop-line jam distance."""
        s0 = S0
        if not self._approaching_junction(v, lane):
            return gap, v_lead, s0
        c = v.path[0]
        to_line = lane.length - v.s - v.length / 2
        allowed = self._may_enter(v, lane, c, to_line, tick)
        if allowed and to_line < max(COMMIT_MARGIN, v.v**2 / (2 * COMMIT_DECEL) + COMMIT_MARGIN):
            v.committed = c
            tick.occupied.add(c)
        elif not allowed and to_line - STOP_LINE_GAP < gap + S0 - STOP_S0:
            gap, v_lead, s0 = to_line - STOP_LINE_GAP, 0.0, STOP_S0
        return gap, v_lead, s0

    @staticmethod
    def _approaching_junction(v: Vehicle, lane: Lane) -> bool:
        """On a road lane that ends at a junction, with a connector planned and not yet committed to."""
        return bool(not lane.in_junction and lane.end_junction >= 0 and v.path and v.committed < 0)

    def _may_enter(self, v: Vehicle, lane: Lane, c: int, to_line: float, tick: _Tick) -> bool:
        """No conflicting connector is reserved or about to be taken by the ego, and the light or the stop sign allows."""
        j = self.town.junctions[lane.end_junction]
        allowed = not (self.conflicts[c] & tick.occupied) and not (self.conflicts[c] & tick.ego_app) and c not in tick.ego_cov
        if j.kind == "signal":
            if not self._light_allows(v, lane, to_line, tick.light_states):
                allowed = False
        elif not self._stop_sign_allows(v, j, c, to_line, tick.time):
            allowed = False
        return allowed

    def _light_allows(self, v: Vehicle, lane: Lane, to_line: float, light_states: list[str]) -> bool:
        """Green, or yellow when the vehicle cannot stop comfortably before the line."""
        state = light_states[self.town.light_of_lane[lane.id].id]
        return not (state == "red" or (state == "yellow" and v.v**2 / (2 * B_COMF) < to_line + YELLOW_MARGIN))

    def _stop_sign_allows(self, v: Vehicle, j: Junction, c: int, to_line: float, time: float) -> bool:
        """Stopped at the line long enough, and no earlier arrival at the junction waits for a conflicting connector.

        Records when the vehicle came to a stop at the line (first come, first served)."""
        if to_line < STOP_LINE_REACH and v.v < STOPPED_SPEED:
            v.stop_since = time if v.stop_since is None else v.stop_since
        stopped = v.stop_since is not None and time - v.stop_since >= STOP_SIGN_WAIT
        if not stopped:
            return False
        for o in self.vehicles:
            waiting = o is not v and o.stop_since is not None and o.committed < 0 and o.lane >= 0 and o.path and o.lane in j.incoming
            if waiting and (o.stop_since, o.idx) < (v.stop_since, v.idx) and (o.path[0] in self.conflicts[c] or o.path[0] == c):
                return False
        return True

    def _free_speed(self, v: Vehicle, lane: Lane) -> float:
        """Desired speed, lowered so the curve speed of each path lane ahead can be reached at CURVE_DECEL."""
        v0 = v.v0
        base = lane.length - v.s
        for lane_id in v.path:
            if base > LOOKAHEAD:
                break
            v0 = min(v0, math.sqrt(self.v_curve[lane_id] ** 2 + 2 * CURVE_DECEL * max(base, 0.0)))  # IEEE sqrt, as np.sqrt
            base += self._length[lane_id]
        return min(v0, self.v_curve[v.lane]) if lane.in_junction else v0

    @staticmethod
    def _scripted_accel(v: Vehicle, time: float, a: float) -> float:
        """A scripted lead vehicle brakes hard inside its window; the script ends after it."""
        if v.script:
            if v.script["brake_until"] > time >= v.script["brake_from"]:
                return SCRIPT_BRAKE
            elif time >= v.script["brake_until"]:
                v.script = None
        return a

    # ---- motion -----------------------------------------------------------------------------------
    def _move(self, v: Vehicle, a: float, light_states: list[str]) -> None:
        """Integrate speed and lane position over one tick, follow the path onto the next lanes, update the pose."""
        v.v = max(0.0, v.v + a * DT)
        v.s += v.v * DT
        self._advance_lanes(v, light_states)
        v.x, v.y, v.yaw = self.pose(v.lane, v.s)
        v.stuck = v.stuck + DT if v.v < STOPPED_SPEED else 0.0
        if v.prev_conn >= 0 and v.s > v.length:
            v.prev_conn = -1

    def _advance_lanes(self, v: Vehicle, light_states: list[str]) -> None:
        """Carry the overshoot onto the next path lanes (counting red-light runs), or clamp at a dead end."""
        t = self.town
        while v.s > t.lanes[v.lane].length and v.path:
            old = t.lanes[v.lane]
            v.s -= old.length
            if not old.in_junction and old.id in t.light_of_lane and light_states[t.light_of_lane[old.id].id] == "red":
                self.npc_red_light += 1
            nxt = v.path.pop(0)
            if t.lanes[nxt].in_junction:
                v.committed = -1
                v.stop_since = None
            else:
                v.prev_conn = old.id if old.in_junction else -1
            v.lane = nxt
            self.extend_path(v)
        v.s = min(v.s, t.lanes[v.lane].length)

    def _respawn_stuck(self, ego_xy: np.ndarray) -> None:
        """Respawn vehicles standing still for STUCK_RESPAWN, where the ego is not near them."""
        for v in self.vehicles:
            if v.lane < 0 or v.stuck < STUCK_RESPAWN:
                continue
            far = np.hypot(v.x - ego_xy[0], v.y - ego_xy[1]) > RESPAWN_EGO_HIDDEN
            if not far:
                continue
            spot = self.free_spot(ego_xy, RESPAWN_EGO_CLEAR)
            if spot is not None:
                self.place(v, *spot, speed=0.0)
                self.respawns += 1

    def _count_npc_collisions(self) -> None:
        """Count each new overlap of two vehicles' boxes once, however long it lasts."""
        act = [v for v in self.vehicles if v.lane >= 0]
        if len(act) < 2:
            return
        xy = np.array([[v.x, v.y] for v in act])
        ii, jj = np.nonzero(_distances(xy, xy) < COLLISION_CHECK_RADIUS)
        upper = ii < jj  # each pair once, in row order
        now, corners = set(), {}
        for i, j in zip(ii[upper].tolist(), jj[upper].tolist()):
            a, b = act[i], act[j]
            for k, o in ((i, a), (j, b)):
                if k not in corners:
                    corners[k] = box_corners(o.x, o.y, o.yaw, o.length, o.width)
            if obb_overlap(corners[i], corners[j]):
                key = (min(a.idx, b.idx), max(a.idx, b.idx))
                now.add(key)
                if key not in self._overlaps:
                    self.npc_collisions += 1
        self._overlaps = now
