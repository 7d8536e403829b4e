"""The pedestrian network: sidewalk lines along roads, zebra crossings, and corner links at junctions."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from worlds.geometry import arc_lengths, offset, resample
from worlds.markings import ZEBRA_MIDDLE
from worlds.town import LANE_WIDTH, SIDEWALK_WIDTH, Town

SIDEWALK_OFFSET = LANE_WIDTH + SIDEWALK_WIDTH / 2  # road centre to sidewalk centre
CROSSING = ZEBRA_MIDDLE  # m from the junction centre: pedestrians cross along the middle of the zebra band


@dataclass
class WalkEdge:
    """A walkable polyline between two nodes; crossings know the lanes they cross."""

    id: int
    kind: str  # sidewalk, crossing, corner
    points: np.ndarray
    nodes: tuple[int, int]
    junction: int = -1
    lanes: tuple[int, ...] = ()  # crossings: the (incoming, outgoing) lanes of the road crossed
    s: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.s = arc_lengths(self.points)

    @property
    def length(self) -> float:
        return float(self.s[-1])


@dataclass
class WalkGraph:
    """The sidewalks and crossings pedestrians walk, as a graph of points and edges."""

    nodes: np.ndarray  # (N, 2)
    edges: list[WalkEdge]
    node_edges: list[list[int]]


def _trim(line: np.ndarray, start: float, end: float) -> np.ndarray:
    s = arc_lengths(line)
    keep = (s >= start) & (s <= s[-1] - end)
    return line[keep]


def build_walk_graph(town: Town) -> WalkGraph:
    """Sidewalks both sides of every road, a crossing at every road end, corners joining neighbours."""
    nodes: list[np.ndarray] = []
    edges: list[WalkEdge] = []
    # ends[j] -> list of (outward angle, left node, right node, road id, incoming lane, outgoing lane)
    ends: dict[int, list] = {}

    def node(p) -> int:
        nodes.append(np.asarray(p, float))
        return len(nodes) - 1

    for road in town.roads:
        ja, jb = road.junctions
        fwd, bwd = road.lanes  # fwd runs a -> b
        sides = {}
        for side in (1.0, -1.0):
            line = resample(_trim(offset(road.centre, side * SIDEWALK_OFFSET), CROSSING, CROSSING), 0.5)
            a, b = node(line[0]), node(line[-1])
            edges.append(WalkEdge(len(edges), "sidewalk", line, (a, b)))
            sides[side] = (a, b)
        d0 = road.centre[min(4, len(road.centre) - 1)] - road.centre[0]
        d1 = road.centre[-1 - min(4, len(road.centre) - 1)] - road.centre[-1]
        # at end a the outward direction is the road's direction: +offset side is its left
        ends.setdefault(ja, []).append((np.arctan2(d0[1], d0[0]), sides[1.0][0], sides[-1.0][0], road.id, bwd, fwd))
        # at end b the outward direction is reversed: +offset side is its right
        ends.setdefault(jb, []).append((np.arctan2(d1[1], d1[0]), sides[-1.0][1], sides[1.0][1], road.id, fwd, bwd))
    for j, items in ends.items():
        items.sort(key=lambda e: e[0])
        for k, (_ang, left, right, _rid, inc, out) in enumerate(items):
            edges.append(WalkEdge(len(edges), "crossing", np.stack([nodes[left], nodes[right]]), (left, right), j, (inc, out)))
            nxt = items[(k + 1) % len(items)]
            corner = resample(np.stack([nodes[left], nodes[nxt[2]]]), 0.5)
            edges.append(WalkEdge(len(edges), "corner", corner, (left, nxt[2]), j))
    for e in edges:
        if e.kind == "crossing":
            e.points = resample(e.points, 0.5)
            e.s = arc_lengths(e.points)
    node_edges: list[list[int]] = [[] for _ in nodes]
    for e in edges:
        node_edges[e.nodes[0]].append(e.id)
        node_edges[e.nodes[1]].append(e.id)
    return WalkGraph(np.array(nodes), edges, node_edges)
