"""Procedural town generation from a seed: road graph, lanes, junction connectors, traffic control, props."""

from __future__ import annotations

import cv2
import numpy as np

from worlds.geometry import arc_lengths, bezier, box_corners, fillet_polyline, offset, resample, wrap_angle
from worlds.town import (
    JUNCTION_RADIUS,
    LANE_WIDTH,
    SIDEWALK_WIDTH,
    Building,
    Junction,
    Lane,
    Prop,
    Road,
    StopSign,
    Town,
    TrafficLight,
)

ROAD_HALF = LANE_WIDTH  # one lane each way: centre line to kerb
RASTER = 1.0  # m per cell of the placement raster
N_FACADES = 10
STRAIGHT = 0.5  # rad: a connector that turns less than this is straight on
TRIM_GAP = 1e-6  # m: a road vertex this near a junction cut is the cut point itself (_trim)


def _grid_graph(rng: np.random.Generator):
    """Nodes on a jittered-spacing grid and 4-neighbour edges, with a few interior edges removed."""
    nx, ny = int(rng.integers(5, 7)), int(rng.integers(4, 6))
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(85.0, 125.0, nx - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(85.0, 125.0, ny - 1))])
    nodes = {(i, j): np.array([xs[i], ys[j]]) for i in range(nx) for j in range(ny)}
    edges = set()
    for i in range(nx):
        for j in range(ny):
            if i + 1 < nx:
                edges.add(((i, j), (i + 1, j)))
            if j + 1 < ny:
                edges.add(((i, j), (i, j + 1)))

    def degree(n, es):
        return sum(n in e for e in es)

    def connected(es):
        adj = {n: [] for n in nodes}
        for a, b in es:
            adj[a].append(b)
            adj[b].append(a)
        seen, stack = {next(iter(nodes))}, [next(iter(nodes))]
        while stack:
            for m in adj[stack.pop()]:
                if m not in seen:
                    seen.add(m)
                    stack.append(m)
        return len(seen) == len(nodes)

    candidates = sorted(edges)
    rng.shuffle(candidates)
    removed, want = 0, int(rng.integers(3, 6))
    for e in candidates:
        if removed >= want:
            break
        trial = edges - {e}
        if degree(e[0], trial) >= 2 and degree(e[1], trial) >= 2 and connected(trial):
            # keep degree-2 nodes as corners or straights only where both remaining edges exist
            edges = trial
            removed += 1
    return nodes, edges


def _chains(nodes, edges):
    """Walk the graph from junction to junction through degree-2 nodes; one chain per road."""
    adj = {n: [] for n in nodes}
    for a, b in sorted(edges):
        adj[a].append(b)
        adj[b].append(a)
    junctions = sorted(n for n in nodes if len(adj[n]) >= 3)
    chains, seen = [], set()
    for j in junctions:
        for nb in adj[j]:
            path = [j, nb]
            while len(adj[path[-1]]) == 2:
                a, b = adj[path[-1]]
                path.append(a if a != path[-2] else b)
            key = frozenset(frozenset(e) for e in zip(path[:-1], path[1:]))
            if key in seen:
                continue
            seen.add(key)
            chains.append(path)
    return junctions, chains


def _centreline(corners: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Road centre line through grid corners: rounded corners, sometimes a gentle S-free bulge."""
    line = resample(fillet_polyline(corners, radius=float(rng.uniform(16.0, 26.0))), 0.5)
    s = arc_lengths(line)
    L = s[-1]
    if len(corners) == 2 and L > 95 and rng.random() < 0.4:
        amp = float(rng.choice([-1, 1]) * rng.uniform(3.0, 6.0))
        u = np.clip((s - 22.0) / (L - 44.0), 0.0, 1.0)
        n = corners[1] - corners[0]
        n = np.array([-n[1], n[0]]) / np.linalg.norm(n)
        line = line + (amp * np.sin(np.pi * u) ** 2)[:, None] * n
        line = resample(line, 0.5)
    return line


def _trim(line: np.ndarray, start: float, end: float) -> np.ndarray:
    """The polyline between arc lengths `start` and (length - `end`), with a vertex at each cut. A vertex that lies
    on a cut (within TRIM_GAP) is not kept twice: doubled, its zero-length heading read as east and the lane offset
    moved the end point the wrong way, so both lanes of a road met at its centre (seed1, seed5, seed7, seed17)."""
    s = arc_lengths(line)
    keep = (s > start + TRIM_GAP) & (s < s[-1] - end - TRIM_GAP)
    a = np.array([np.interp(start, s, line[:, 0]), np.interp(start, s, line[:, 1])])
    b = np.array([np.interp(s[-1] - end, s, line[:, 0]), np.interp(s[-1] - end, s, line[:, 1])])
    return np.vstack([a, line[keep], b])


def turn_labels(angles: list[float]) -> list[str]:
    """Commands for one approach's connectors from their turn angles (rad, left positive): |a| < STRAIGHT is straight."""
    return ["straight" if abs(a) < STRAIGHT else ("left" if a > 0 else "right") for a in angles]


def _network(rng: np.random.Generator):
    nodes, edges = _grid_graph(rng)
    jnodes, chains = _chains(nodes, edges)
    jid = {n: k for k, n in enumerate(jnodes)}
    junctions = [
        Junction(id=k, pos=nodes[n].copy(), kind="signal" if rng.random() < 0.55 else "stop", offset=float(rng.uniform(0, 32))) for k, n in enumerate(jnodes)
    ]
    lanes: list[Lane] = []
    roads: list[Road] = []
    for rid, path in enumerate(chains):
        centre = _centreline(np.array([nodes[n] for n in path]), rng)
        inner = _trim(centre, JUNCTION_RADIUS, JUNCTION_RADIUS)
        ja, jb = jid[path[0]], jid[path[-1]]
        fwd = Lane(id=len(lanes), points=offset(inner, -LANE_WIDTH / 2), road=rid, junction=-1, turn="follow", end_junction=jb)
        lanes.append(fwd)
        bwd = Lane(id=len(lanes), points=offset(inner[::-1], -LANE_WIDTH / 2), road=rid, junction=-1, turn="follow", end_junction=ja)
        lanes.append(bwd)
        roads.append(Road(id=rid, centre=centre, junctions=(ja, jb), lanes=(fwd.id, bwd.id)))
        junctions[jb].incoming.append(fwd.id)
        junctions[ja].outgoing.append(fwd.id)
        junctions[ja].incoming.append(bwd.id)
        junctions[jb].outgoing.append(bwd.id)
    for j in junctions:
        for li in j.incoming:
            a = lanes[li]
            h0 = a.heading[-1]
            d0 = np.array([np.cos(h0), np.sin(h0)])
            exits, angles = [], []
            for lo in j.outgoing:
                b = lanes[lo]
                turn_angle = float(wrap_angle(b.heading[0] - h0))
                if b.road == a.road and len(j.incoming) > 1:
                    continue  # no U-turns
                exits.append(b)
                angles.append(turn_angle)
            for b, turn in zip(exits, turn_labels(angles)):
                h3 = b.heading[0]
                d3 = np.array([np.cos(h3), np.sin(h3)])
                pts = resample(bezier(a.points[-1], d0, b.points[0], d3, n=60), 0.5)
                c = Lane(id=len(lanes), points=pts, road=-1, junction=j.id, turn=turn)
                c.predecessors.append(a.id)
                c.successors.append(b.id)
                a.successors.append(c.id)
                b.predecessors.append(c.id)
                lanes.append(c)
    return nodes, lanes, roads, junctions


def _traffic_control(lanes, junctions):
    lights, signs, props = [], [], []
    for j in junctions:
        for li in j.incoming:
            lane = lanes[li]
            end, h = lane.points[-1], float(lane.heading[-1])
            d = np.array([np.cos(h), np.sin(h)])
            right = np.array([d[1], -d[0]])
            line = np.stack([end - right * LANE_WIDTH / 2, end + right * LANE_WIDTH / 2])
            post = end + right * (LANE_WIDTH / 2 + 1.0)
            if j.kind == "signal":
                phase = 0 if abs(d[0]) >= abs(d[1]) else 1
                head = np.array([*(end + d * 3.0 + right * 0.6), 5.0])
                lights.append(TrafficLight(len(lights), j.id, li, phase, line, head, h + np.pi, post.copy()))
                props.append(Prop("mast", float(post[0]), float(post[1]), 0.15, 5.6))
            else:
                signs.append(StopSign(len(signs), j.id, li, line, post.copy(), h + np.pi))
                props.append(Prop("sign", float(post[0]), float(post[1]), 0.06, 2.6))
    return lights, signs, props


def _raster_polyline(mask, line, half_width, origin, value=255):
    pts = np.round((line - origin) / RASTER).astype(np.int32)
    cv2.polylines(mask, [pts], False, value, thickness=max(int(2 * half_width / RASTER), 1))


def _props(rng, roads, junctions, bounds, props):
    """Buildings along the roads behind the sidewalks, street trees and lamps on the sidewalks."""
    xmin, ymin, xmax, ymax = bounds
    origin = np.array([xmin, ymin])
    shape = (int((ymax - ymin) / RASTER) + 1, int((xmax - xmin) / RASTER) + 1)
    occ = np.zeros(shape, np.uint8)
    drive = np.zeros(shape, np.uint8)
    for r in roads:
        _raster_polyline(occ, r.centre, ROAD_HALF + SIDEWALK_WIDTH + 0.5, origin)
        _raster_polyline(drive, r.centre, ROAD_HALF + 0.8, origin)
    for j in junctions:
        c = tuple(int(v) for v in np.round((j.pos - origin) / RASTER))
        cv2.circle(occ, c, int(JUNCTION_RADIUS + 3), 255, -1)
        cv2.circle(drive, c, 11, 255, -1)

    def free(mask, poly):
        pts = np.round((poly - origin) / RASTER).astype(np.int32)
        x0, y0 = np.maximum(pts.min(0) - 1, 0)
        x1, y1 = pts.max(0) + 2
        if x0 >= shape[1] or y0 >= shape[0] or x1 > shape[1] or y1 > shape[0]:
            return False
        sub = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillPoly(sub, [pts - [x0, y0]], 255)
        return not np.any(sub & mask[y0:y1, x0:x1])

    buildings = []
    for r in roads:
        s = arc_lengths(r.centre)
        hd = np.arctan2(*np.gradient(r.centre, axis=0)[:, ::-1].T)
        for side in (1.0, -1.0):
            pos = float(rng.uniform(4.0, 12.0))
            while pos < s[-1] - 10.0:
                front = float(rng.uniform(10.0, 24.0))
                depth = float(rng.uniform(10.0, 22.0))
                setback = float(rng.uniform(ROAD_HALF + SIDEWALK_WIDTH + 1.5, ROAD_HALF + SIDEWALK_WIDTH + 4.0))
                height = float(rng.uniform(6.0, 20.0) if rng.random() > 0.12 else rng.uniform(24.0, 36.0))
                k = int(np.searchsorted(s, pos + front / 2))
                k = min(k, len(s) - 1)
                yaw = float(hd[k])
                n = np.array([-np.sin(yaw), np.cos(yaw)]) * side
                c = r.centre[k] + n * (setback + depth / 2)
                b = Building(float(c[0]), float(c[1]), yaw, front, depth, height, int(rng.integers(N_FACADES)))
                poly = box_corners(b.x, b.y, b.yaw, b.length, b.width)
                if free(occ, poly):
                    buildings.append(b)
                    pts = np.round((poly - origin) / RASTER).astype(np.int32)
                    cv2.fillPoly(occ, [pts], 255)
                pos += front + float(rng.uniform(1.5, 8.0))
    # street trees and lamps on the sidewalks, away from junctions
    jpos = np.array([j.pos for j in junctions])
    for r in roads:
        s = arc_lengths(r.centre)
        hd = np.arctan2(*np.gradient(r.centre, axis=0)[:, ::-1].T)
        for side in (1.0, -1.0):
            pos = float(rng.uniform(18.0, 30.0))
            while pos < s[-1] - 18.0:
                k = int(np.searchsorted(s, pos))
                n = np.array([-np.sin(hd[k]), np.cos(hd[k])]) * side
                p = r.centre[k] + n * (ROAD_HALF + 1.6)
                if np.min(np.linalg.norm(jpos - p, axis=1)) > JUNCTION_RADIUS + 5.0:
                    cell = tuple(np.clip(np.round((p - origin) / RASTER).astype(int), 0, np.array(shape[::-1]) - 1))
                    if not drive[cell[1], cell[0]]:
                        u = rng.random()
                        if u < 0.45:
                            props.append(Prop("tree", float(p[0]), float(p[1]), 0.25, float(rng.uniform(5.0, 8.0))))
                        elif u < 0.75:
                            props.append(Prop("lamp", float(p[0]), float(p[1]), 0.12, 6.0))
                pos += float(rng.uniform(14.0, 26.0))
    # a few trees in the open ground behind the buildings
    for _ in range(60):
        p = np.array([rng.uniform(xmin + 5, xmax - 5), rng.uniform(ymin + 5, ymax - 5)])
        cell = np.round((p - origin) / RASTER).astype(int)
        y0, x0 = max(cell[1] - 3, 0), max(cell[0] - 3, 0)
        if not occ[y0 : cell[1] + 4, x0 : cell[0] + 4].any():
            props.append(Prop("tree", float(p[0]), float(p[1]), 0.3, float(rng.uniform(6.0, 10.0))))
            cv2.circle(occ, (int(cell[0]), int(cell[1])), 3, 255, -1)
    return buildings


def generate_town(name: str, seed: int) -> Town:
    """Build the town for `seed` deterministically: same seed, same town."""
    rng = np.random.default_rng([seed, 0x70E1])
    nodes, lanes, roads, junctions = _network(rng)
    xy = np.array(list(nodes.values()))
    bounds = (float(xy[:, 0].min() - 45), float(xy[:, 1].min() - 45), float(xy[:, 0].max() + 45), float(xy[:, 1].max() + 45))
    lights, signs, props = _traffic_control(lanes, junctions)
    buildings = _props(rng, roads, junctions, bounds, props)
    return Town(name, seed, lanes, roads, junctions, lights, signs, buildings, props, bounds)
