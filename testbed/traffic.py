"""NPC traffic: IDM car-following vehicles on the lane graph and pedestrians on the sidewalk network.

Vehicles follow lane centres kinematically, choose a random connector at each junction, stop for
red lights (and for yellow when they can), stop at stop signs and then go first-come first-served,
and enter a junction only while no conflicting connector is occupied (a reservation, like a
traffic manager's junction lock). They brake for leaders, the ego and pedestrians on their path.
Pedestrians walk the sidewalks and cross at zebra crossings: at signals while the road's light is
red, at stop junctions when no vehicle approaches.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from testbed.collision import obb_circle_overlap, obb_overlap
from testbed.lights import red_remaining
from testbed.vehicle import DT
from worlds.actors import VEHICLE_KINDS, WALKER_HEIGHT, WALKER_RADIUS, vehicle_mesh, walker_mesh
from worlds.geometry import box_corners
from worlds.sidewalks import build_walk_graph
from worlds.texture import PAINTS, SHIRTS
from worlds.town import Town

PRESETS = {"none": (0, 0), "light": (15, 12), "dense": (45, 30)}  # (vehicles, pedestrians)
VEHICLE_ID0, WALKER_ID0 = 1000, 2000

# IDM (HighwayEnv / MetaDrive style)
A_MAX, B_COMF, T_GAP, S0 = 1.5, 3.0, 1.5, 2.0
A_LAT = 2.0
LOOKAHEAD = 45.0
STUCK_RESPAWN = 40.0  # s standing still (not at a red light) before a vehicle is respawned
CONFLICT_DISTANCE = 2.6  # connectors closer than this somewhere conflict


def idm(v: float, v0: float, gap: float, v_lead: float, s0: float = S0) -> float:
    """IDM acceleration toward v0 behind a leader `gap` metres ahead moving at v_lead."""
    free = 1.0 - (v / max(v0, 0.1)) ** 4
    if gap == np.inf:
        return A_MAX * free
    s_star = s0 + max(0.0, v * T_GAP + v * (v - v_lead) / (2 * np.sqrt(A_MAX * B_COMF)))
    return A_MAX * (free - (s_star / max(gap, 0.05)) ** 2)


_CONFLICTS: dict[tuple[str, int], dict[int, set[int]]] = {}


def junction_conflicts(town: Town) -> dict[int, set[int]]:
    """For each junction connector, the other connectors of its junction that pass within
    CONFLICT_DISTANCE of it (crossing, merging, or diverging from the same lane). Cached per town."""
    key = (town.name, town.seed)
    if key not in _CONFLICTS:
        out: dict[int, set[int]] = {}
        for j in town.junctions:
            conns = [c.id for c in town.lanes if c.junction == j.id]
            for a in conns:
                out[a] = set()
            for i, a in enumerate(conns):
                pa = town.lanes[a].points[::2]
                for b in conns[i + 1 :]:
                    pb_ = town.lanes[b].points[::2]
                    if np.min(np.linalg.norm(pa[:, None, :] - pb_[None, :, :], axis=2)) < CONFLICT_DISTANCE:
                        out[a].add(b)
                        out[b].add(a)
        _CONFLICTS[key] = out
    return _CONFLICTS[key]


@dataclass
class Vehicle:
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
    _path_key: tuple | None = None
    _path_pts: np.ndarray | None = None
    _path_dist: np.ndarray | None = None

    @property
    def actor_id(self) -> int:
        return VEHICLE_ID0 + self.idx


@dataclass
class Walker:
    idx: int
    edge: int = 0
    forward: bool = True
    s: float = 0.0
    v: float = 1.3
    waiting: bool = False
    frozen_until: float = -1.0
    script: dict | None = None
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    @property
    def actor_id(self) -> int:
        return WALKER_ID0 + self.idx


class Traffic:
    """All NPC vehicles and pedestrians of one run. `reset` spawns them, `step` advances one tick."""

    def __init__(self, town: Town, scene, preset: str, rng: np.random.Generator) -> None:
        if preset not in PRESETS:
            raise ValueError(f"unknown traffic preset {preset!r}; valid: {', '.join(PRESETS)}")
        self.town, self.scene, self.rng = town, scene, rng
        n_veh, n_walk = PRESETS[preset]
        self.walk = build_walk_graph(town)
        self._lane_tables()
        self.vehicles: list[Vehicle] = []
        self.walkers: list[Walker] = []
        self.vehicle_actor: list[int] = []
        self.walker_actor: list[int] = []
        for k in range(n_veh):
            kind = VEHICLE_KINDS[int(rng.integers(len(VEHICLE_KINDS)))]
            paint = PAINTS[int(rng.integers(len(PAINTS)))]
            a = scene.add_actor(vehicle_mesh(kind, paint), ("box", (kind.length / 2, kind.width / 2, 0.8)), 0.5 * np.hypot(kind.length, kind.width) + 0.5)
            self.vehicles.append(Vehicle(k, kind.length, kind.width))
            self.vehicle_actor.append(a)
        for k in range(n_walk):
            a = scene.add_actor(walker_mesh(SHIRTS[int(rng.integers(len(SHIRTS)))]), ("cyl", WALKER_RADIUS, WALKER_HEIGHT), 1.0)
            self.walkers.append(Walker(k))
            self.walker_actor.append(a)
        self.npc_collisions = 0
        self.npc_red_light = 0
        self.respawns = 0
        self._overlaps: set[tuple[int, int]] = set()

    # ---- static tables ----------------------------------------------------------------------
    def _lane_tables(self) -> None:
        t = self.town
        self.heading = [np.unwrap(l.heading) for l in t.lanes]
        self.v_curve = []
        for l in t.lanes:
            if len(l.points) < 5:
                self.v_curve.append(l.speed_limit)
                continue
            dh = np.abs(np.diff(self.heading[l.id])) / np.maximum(np.diff(l.s), 1e-6)
            kappa = np.convolve(dh, np.ones(5) / 5, mode="same").max()
            self.v_curve.append(float(min(l.speed_limit, np.sqrt(A_LAT / max(kappa, 1e-4)))))
        self.conflicts = junction_conflicts(t)
        self.junction_connectors = {j.id: [c.id for c in t.lanes if c.junction == j.id] for j in t.junctions}
        self.road_lanes = [l.id for l in t.lanes if not l.in_junction and l.length > 20]
        self._pts = [l.points[::2] for l in t.lanes]  # ~1 m apart, for path corridors
        self._ss = [l.s[::2] for l in t.lanes]
        self.incoming_of = {li: j.id for j in t.junctions for li in j.incoming}

    def pose(self, lane: int, s: float) -> tuple[float, float, float]:
        l = self.town.lanes[lane]
        return float(np.interp(s, l.s, l.points[:, 0])), float(np.interp(s, l.s, l.points[:, 1])), float(np.interp(s, l.s, self.heading[lane]))

    # ---- spawning -----------------------------------------------------------------------------
    def _extend(self, v: Vehicle) -> None:
        last = v.path[-1] if v.path else v.lane
        while len(v.path) < 3:
            succ = self.town.lanes[last].successors
            if not succ:
                break
            last = int(succ[int(self.rng.integers(len(succ)))]) if len(succ) > 1 else int(succ[0])
            v.path.append(last)

    def _free_spot(self, ego_xy: np.ndarray, min_ego: float, max_ego: float = np.inf, tries: int = 200):
        for _ in range(tries):
            lane = int(self.rng.choice(self.road_lanes))
            L = self.town.lanes[lane].length
            s = float(self.rng.uniform(4.0, max(L - 8.0, 4.5)))
            x, y, _ = self.pose(lane, s)
            d = np.hypot(x - ego_xy[0], y - ego_xy[1])
            if d < min_ego or d > max_ego:
                continue
            if all(np.hypot(x - o.x, y - o.y) > 12.0 for o in self.vehicles if o.lane >= 0):
                return lane, s
        return None

    def _place(self, v: Vehicle, lane: int, s: float, speed: float) -> None:
        v.lane, v.s, v.v = lane, s, speed
        v.v0 = float(self.town.lanes[lane].speed_limit * self.rng.uniform(0.75, 1.0))
        v.path, v.committed, v.prev_conn, v.stop_since, v.stuck, v.script = [], -1, -1, None, 0.0, None
        self._extend(v)
        v.x, v.y, v.yaw = self.pose(lane, s)

    def _place_walker(self, w: Walker) -> None:
        sidewalks = [e for e in self.walk.edges if e.kind == "sidewalk"]
        e = sidewalks[int(self.rng.integers(len(sidewalks)))]
        w.edge, w.forward = e.id, bool(self.rng.random() < 0.5)
        w.s = float(self.rng.uniform(0.0, e.length))
        w.v = float(self.rng.uniform(1.1, 1.6))
        w.waiting, w.frozen_until, w.script = False, -1.0, None
        self._walker_pose(w)

    def reset(self, ego_xy: np.ndarray, keep_clear: list[tuple[int, float, float]] = ()) -> None:
        """Spawn every vehicle on a free road-lane spot (not near the ego) and every pedestrian on a sidewalk."""
        for v in self.vehicles:
            v.lane = -1
        for v in self.vehicles:
            spot = self._free_spot(ego_xy, 25.0)
            if spot is None:
                self.scene.hide_actor(self.vehicle_actor[v.idx])
                continue
            self._place(v, *spot, speed=0.0)
            v.v = 0.5 * v.v0
        for w in self.walkers:
            self._place_walker(w)
        self._sync()

    # ---- per-tick -------------------------------------------------------------------------------
    def _occupancy(self, ego) -> tuple[set[int], dict[int, list[Vehicle]]]:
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

    def _ego_connectors(self, ego) -> tuple[set[int], set[int]]:
        """Connectors the ego covers now or within 1 s; and those it is about to enter (approaching)."""
        t = self.town
        covered, approaching = set(), set()
        p = np.array([ego.x, ego.y])
        h = np.array([np.cos(ego.yaw), np.sin(ego.yaw)])
        probes = np.stack([p, p + h * ego.speed * 0.5 + h * 2.0, p + h * ego.speed * 1.0 + h * 2.5])
        for j in t.junctions:
            if np.linalg.norm(j.pos - p) > 24.0:
                continue
            for c in self.junction_connectors[j.id]:
                pts = t.lanes[c].points[::2]
                if np.min(np.linalg.norm(pts[:, None, :] - probes[None, :, :], axis=2)) < 3.2:
                    covered.add(c)
        lane_id, dist, _ = t.nearest_lane(p, ego.yaw)
        lane = t.lanes[lane_id]
        if not lane.in_junction and lane.end_junction >= 0 and dist < 2.5:
            k = int(np.argmin(np.linalg.norm(lane.points - p, axis=1)))
            to_line = lane.length - lane.s[k] - 2.45
            if to_line < 12.0 and ego.speed > 1.0:
                for c in lane.successors:
                    approaching.add(c)
        return covered, approaching

    def _path_samples(self, v: Vehicle):
        """Points (1 m apart) along the vehicle's path ahead and their path distances.

        The concatenated lanes are cached per vehicle until its lane or path changes."""
        key = (v.lane, tuple(v.path))
        if v._path_key != key:
            pts, dist, base = [], [], 0.0
            for lane_id in [v.lane] + v.path:
                pts.append(self._pts[lane_id])
                dist.append(self._ss[lane_id] + base)
                base += self.town.lanes[lane_id].length
                if base > LOOKAHEAD + self.town.lanes[v.lane].length:
                    break
            v._path_key, v._path_pts, v._path_dist = key, np.concatenate(pts), np.concatenate(dist)
        d = v._path_dist - v.s
        keep = (d > 0) & (d < LOOKAHEAD)
        return v._path_pts[keep], d[keep]

    def step(self, time: float, ego, light_states: list[str]) -> None:
        """Advance every NPC vehicle and pedestrian by one 0.05 s tick."""
        t = self.town
        occupied, on_lane = self._occupancy(ego)
        ego_cov, ego_app = self._ego_connectors(ego)
        occupied |= ego_cov
        ego_xy = np.array([ego.x, ego.y])
        walker_xy = np.array([[w.x, w.y] for w in self.walkers]) if self.walkers else np.zeros((0, 2))
        accels = []
        for v in self.vehicles:
            if v.lane < 0:
                accels.append(0.0)
                continue
            lane = t.lanes[v.lane]
            gap, v_lead = np.inf, 0.0
            # leaders on the path lanes
            base = -v.s
            for lane_id in [v.lane] + v.path:
                for o in on_lane.get(lane_id, ()):
                    if o is v:
                        continue
                    d = base + o.s - (v.length + o.length) / 2
                    if (lane_id != v.lane or o.s > v.s) and d < gap:
                        gap, v_lead = d, o.v
                base += t.lanes[lane_id].length
                if base > LOOKAHEAD:
                    break
            pts, pdist = self._path_samples(v)
            if len(pts):
                lo, hi = pts.min(0) - 3.5, pts.max(0) + 3.5
                if np.all(ego_xy >= lo) and np.all(ego_xy <= hi):
                    de = ((pts - ego_xy) ** 2).sum(1)
                    k = int(np.argmin(de))
                    if de[k] < (v.width / 2 + 1.05 + 0.4) ** 2:
                        d = pdist[k] - v.length / 2 - 2.45
                        if d < gap:
                            gap, v_lead = d, max(0.0, ego.speed * float(np.cos(ego.yaw - v.yaw)))
                if len(walker_xy):
                    near = walker_xy[np.all((walker_xy >= lo) & (walker_xy <= hi), axis=1)]
                    if len(near):
                        dw = ((pts[:, None, :] - near[None, :, :]) ** 2).sum(2)
                        hit = np.flatnonzero(dw.min(1) < (v.width / 2 + WALKER_RADIUS + 0.6) ** 2)
                        if len(hit):
                            d = pdist[hit[0]] - v.length / 2 - 1.0
                            if d < gap:
                                gap, v_lead = d, 0.0
            # junction entry: lights, stop signs, reservations
            s0 = S0
            if not lane.in_junction and lane.end_junction >= 0 and v.path and v.committed < 0:
                c = v.path[0]
                to_line = lane.length - v.s - v.length / 2
                j = t.junctions[lane.end_junction]
                allowed = not (self.conflicts[c] & occupied) and not (self.conflicts[c] & ego_app) and c not in ego_cov
                if j.kind == "signal":
                    light = t.light_of_lane[lane.id]
                    state = light_states[light.id]
                    if state == "red" or (state == "yellow" and v.v**2 / (2 * B_COMF) < to_line + 0.5):
                        allowed = False
                else:
                    if to_line < 3.0 and v.v < 0.1:
                        v.stop_since = time if v.stop_since is None else v.stop_since
                    stopped = v.stop_since is not None and time - v.stop_since >= 0.8
                    if not stopped:
                        allowed = False
                    else:
                        for o in self.vehicles:
                            if o is not v and o.stop_since is not None and o.committed < 0 and o.lane >= 0 and o.path and o.lane in j.incoming:
                                if (o.stop_since, o.idx) < (v.stop_since, v.idx) and (o.path[0] in self.conflicts[c] or o.path[0] == c):
                                    allowed = False
                                    break
                if allowed and to_line < max(3.0, v.v**2 / (2 * 2.5) + 3.0):
                    v.committed = c
                    occupied.add(c)
                elif not allowed and to_line - 0.5 < gap + S0 - 0.5:
                    gap, v_lead, s0 = to_line - 0.5, 0.0, 0.5
            # free speed: curves ahead
            v0 = v.v0
            base = lane.length - v.s
            for lane_id in v.path:
                if base > LOOKAHEAD:
                    break
                v0 = min(v0, float(np.sqrt(self.v_curve[lane_id] ** 2 + 2 * 2.0 * max(base, 0.0))))
                base += t.lanes[lane_id].length
            v0 = min(v0, self.v_curve[v.lane]) if lane.in_junction else v0
            a = idm(v.v, v0, gap, v_lead, s0)
            if v.script:
                if v.script["brake_until"] > time >= v.script["brake_from"]:
                    a = -7.0
                elif time >= v.script["brake_until"]:
                    v.script = None
            accels.append(float(np.clip(a, -8.0, A_MAX)))
        for v, a in zip(self.vehicles, accels):
            if v.lane < 0:
                continue
            v.v = max(0.0, v.v + a * DT)
            v.s += v.v * DT
            self._advance_lanes(v, light_states)
            v.x, v.y, v.yaw = self.pose(v.lane, v.s)
            v.stuck = v.stuck + DT if v.v < 0.1 else 0.0
            if v.prev_conn >= 0 and v.s > v.length:
                v.prev_conn = -1
        self._respawn_stuck(ego_xy, light_states)
        self._count_npc_collisions()
        self._step_walkers(time, ego, light_states)
        self._sync()

    def _advance_lanes(self, v: Vehicle, light_states) -> None:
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
            self._extend(v)
        if v.s > t.lanes[v.lane].length:
            v.s = t.lanes[v.lane].length

    def _respawn_stuck(self, ego_xy, light_states) -> None:
        for v in self.vehicles:
            if v.lane < 0 or v.stuck < STUCK_RESPAWN:
                continue
            far = np.hypot(v.x - ego_xy[0], v.y - ego_xy[1]) > 30.0
            if not far:
                continue
            spot = self._free_spot(ego_xy, 40.0)
            if spot is not None:
                self._place(v, *spot, speed=0.0)
                self.respawns += 1

    def _count_npc_collisions(self) -> None:
        act = [v for v in self.vehicles if v.lane >= 0]
        if len(act) < 2:
            return
        xy = np.array([[v.x, v.y] for v in act])
        d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
        now = set()
        for i, j in zip(*np.nonzero(np.triu(d < 5.5, 1))):
            a, b = act[i], act[j]
            if obb_overlap(box_corners(a.x, a.y, a.yaw, a.length, a.width), box_corners(b.x, b.y, b.yaw, b.length, b.width)):
                key = (min(a.idx, b.idx), max(a.idx, b.idx))
                now.add(key)
                if key not in self._overlaps:
                    self.npc_collisions += 1
        self._overlaps = now

    # ---- pedestrians ---------------------------------------------------------------------------
    def _walker_pose(self, w: Walker) -> None:
        if w.script is not None:
            a, b = w.script["from"], w.script["to"]
            f = min(w.s / max(np.linalg.norm(b - a), 1e-6), 1.0)
            p = a + (b - a) * f
            w.x, w.y = float(p[0]), float(p[1])
            w.yaw = float(np.arctan2(*(b - a)[::-1]))
            return
        e = self.walk.edges[w.edge]
        s = w.s if w.forward else e.length - w.s
        w.x = float(np.interp(s, e.s, e.points[:, 0]))
        w.y = float(np.interp(s, e.s, e.points[:, 1]))
        k = min(int(np.searchsorted(e.s, s)), len(e.points) - 1)
        d = e.points[min(k + 1, len(e.points) - 1)] - e.points[max(k - 1, 0)]
        w.yaw = float(np.arctan2(d[1], d[0]) + (0.0 if w.forward else np.pi))

    def _may_cross(self, edge, time: float, ego, light_states) -> bool:
        t = self.town
        inc, out = edge.lanes
        j = t.junctions[edge.junction]
        if j.kind == "signal":
            light = t.light_of_lane[inc]
            if light_states[light.id] != "red":
                return False
            return red_remaining(light.phase, time, j.offset) > edge.length / 1.1 + 1.0
        mid = edge.points[len(edge.points) // 2]
        if np.hypot(ego.x - mid[0], ego.y - mid[1]) < 25.0 and ego.speed > 0.3:
            return False
        for v in self.vehicles:
            if v.lane < 0:
                continue
            if v.lane == inc and v.s > t.lanes[inc].length - 25.0 and v.v > 0.3:
                return False
            if v.lane == out and v.s < 6.0:
                return False
            if t.lanes[v.lane].in_junction and t.lanes[v.lane].successors and t.lanes[v.lane].successors[0] == out:
                return False
        return True

    def _step_walkers(self, time: float, ego, light_states) -> None:
        for w in self.walkers:
            if time < w.frozen_until:
                continue
            if w.script is not None:
                if w.script.get("start", np.inf) > time:
                    continue
                w.s += w.script["speed"] * DT
                if w.s >= np.linalg.norm(w.script["to"] - w.script["from"]):
                    end = w.script["to"]
                    w.script = None
                    self._snap_walker(w, end)
                self._walker_pose(w)
                continue
            e = self.walk.edges[w.edge]
            if w.waiting:
                if self._may_cross(e, time, ego, light_states):
                    w.waiting = False
                else:
                    continue
            w.s += w.v * DT
            if w.s >= e.length:
                node = e.nodes[1] if w.forward else e.nodes[0]
                options = [k for k in self.walk.node_edges[node] if k != e.id] or [e.id]
                nxt = self.walk.edges[int(options[int(self.rng.integers(len(options)))])]
                w.edge, w.forward, w.s = nxt.id, nxt.nodes[0] == node, 0.0
                w.waiting = nxt.kind == "crossing"
            self._walker_pose(w)

    def _snap_walker(self, w: Walker, p: np.ndarray) -> None:
        best = None
        for e in self.walk.edges:
            if e.kind != "sidewalk":
                continue
            d = np.linalg.norm(e.points - p, axis=1)
            k = int(np.argmin(d))
            if best is None or d[k] < best[0]:
                best = (d[k], e.id, float(e.s[k]))
        _, w.edge, s = best
        w.forward = bool(self.rng.random() < 0.5)
        w.s = s if w.forward else self.walk.edges[w.edge].length - s

    def _sync(self) -> None:
        for v in self.vehicles:
            if v.lane >= 0:
                self.scene.place_actor(self.vehicle_actor[v.idx], v.x, v.y, v.yaw)
        for w in self.walkers:
            self.scene.place_actor(self.walker_actor[w.idx], w.x, w.y, w.yaw)

    # ---- scripted events ------------------------------------------------------------------------
    def _farthest(self, items, ego) -> object | None:
        free = [o for o in items if o.script is None]
        if not free:
            return None
        return max(free, key=lambda o: (np.hypot(o.x - ego.x, o.y - ego.y), -o.idx))

    def _clear(self, lane: int, lo: float, hi: float, ego, keep=None) -> None:
        for o in self.vehicles:
            if o is not keep and o.lane == lane and lo <= o.s <= hi:
                spot = self._free_spot(np.array([ego.x, ego.y]), 60.0)
                if spot is not None:
                    self._place(o, *spot, speed=0.0)

    def script_walker(self, start: np.ndarray, end: np.ndarray, time: float, ego) -> bool:
        """A pedestrian steps off the sidewalk at `start` and walks straight across to `end`."""
        w = self._farthest(self.walkers, ego)
        if w is None:
            return False
        w.script = {"from": np.asarray(start, float), "to": np.asarray(end, float), "speed": 1.6, "start": time}
        w.s, w.waiting, w.frozen_until = 0.0, False, -1.0
        self._walker_pose(w)
        return True

    def script_lead(self, lane: int, point: np.ndarray, lanes_after: list[int], ego, time: float) -> bool:
        """Put a vehicle 22 m ahead of the ego in its lane; 2.5 s later it brakes hard to a stop."""
        l = self.town.lanes[lane]
        s_ego = float(l.s[int(np.argmin(np.linalg.norm(l.points - [ego.x, ego.y], axis=1)))])
        s_lead = s_ego + 22.0
        if s_lead > l.length - 15.0:
            return False
        v = self._farthest(self.vehicles, ego)
        if v is None:
            return False
        self._clear(lane, s_ego - 5.0, s_lead + 20.0, ego, keep=v)
        self._place(v, lane, s_lead, speed=max(ego.speed, 5.0))
        v.path = list(lanes_after[:3])
        self._extend(v)
        v.script = {"brake_from": time + 2.5, "brake_until": time + 4.5}
        return True

    def script_cross(self, lane: int, ego) -> bool:
        """Send a vehicle along another approach of a junction the ego is about to cross."""
        v = self._farthest(self.vehicles, ego)
        if v is None:
            return False
        l = self.town.lanes[lane]
        s = max(l.length - 24.0, 2.0)
        self._clear(lane, s - 10.0, l.length, ego, keep=v)
        self._place(v, lane, s, speed=6.0)
        straight = [c for c in l.successors if self.town.lanes[c].turn == "straight"]
        if straight:
            v.path = [straight[0]]
            self._extend(v)
        return True

    # ---- what the ego and the expert see --------------------------------------------------------
    def ego_hits(self, box: np.ndarray, centre: np.ndarray) -> list[tuple[int, str, object]]:
        """Actors overlapping the ego box: (actor id, 'vehicle' | 'pedestrian', actor)."""
        hits = []
        for v in self.vehicles:
            if v.lane >= 0 and np.hypot(v.x - centre[0], v.y - centre[1]) < 6.0:
                if obb_overlap(box, box_corners(v.x, v.y, v.yaw, v.length, v.width)):
                    hits.append((v.actor_id, "vehicle", v))
        for w in self.walkers:
            if np.hypot(w.x - centre[0], w.y - centre[1]) < 3.5 and obb_circle_overlap(box, np.array([w.x, w.y]), WALKER_RADIUS):
                hits.append((w.actor_id, "pedestrian", w))
        return hits

    def vehicle_array(self) -> np.ndarray:
        """(K, 7): x, y, yaw, speed, length, width, connector id it holds or -1."""
        rows = [[v.x, v.y, v.yaw, v.v, v.length, v.width, v.committed if v.committed >= 0 else (v.lane if self.town.lanes[v.lane].in_junction else -1)] for v in self.vehicles if v.lane >= 0]
        return np.array(rows, float).reshape(-1, 7)

    def walker_array(self) -> np.ndarray:
        """(M, 4): x, y, vx, vy."""
        rows = []
        for w in self.walkers:
            moving = not w.waiting and w.frozen_until < 0
            sp = (w.script["speed"] if w.script else w.v) if moving else 0.0
            rows.append([w.x, w.y, sp * np.cos(w.yaw), sp * np.sin(w.yaw)])
        return np.array(rows, float).reshape(-1, 4)

    @property
    def alive(self) -> tuple[int, int]:
        return sum(v.lane >= 0 for v in self.vehicles), len(self.walkers)

