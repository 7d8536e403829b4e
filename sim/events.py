"""Scripted route events, placed along the route from the run's seed: a pedestrian stepping out in
front of the ego, a lead vehicle braking hard, cross traffic at a junction."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from worlds.routes import Route
from worlds.sidewalks import SIDEWALK_OFFSET
from worlds.town import LANE_WIDTH, Town


@dataclass
class ScriptedEvent:
    """A scripted hazard of a route (a pedestrian crossing, a lead car braking, cross traffic), fired when the ego
    reaches its route distance."""

    kind: str  # pedestrian_crossing, lead_brake, cross_traffic
    trigger_s: float  # route distance of the ego that triggers it
    params: dict = field(default_factory=dict)
    frame: int | None = None
    position: list | None = None

    def record(self) -> dict:
        return {"type": self.kind, "trigger_m": round(self.trigger_s, 1), "frame": self.frame, "position": self.position}


def _road_runs(route: Route, town: Town):
    """(lane id, first route index, last route index) for each road lane of the route."""
    runs, start = [], 0
    wl = route.waypoint_lane
    for i in range(1, len(wl) + 1):
        if i == len(wl) or wl[i] != wl[start]:
            if not town.lanes[int(wl[start])].in_junction:
                runs.append((int(wl[start]), start, i - 1))
            start = i
    return runs


def plan_events(route: Route, town: Town, rng: np.random.Generator, conflicts: dict[int, set[int]]) -> list[ScriptedEvent]:
    """Choose event places along the route (as many of the three kinds as the route has room for)."""
    acc = route.accum
    L = acc[-1]
    runs = _road_runs(route, town)
    events: list[ScriptedEvent] = []
    # pedestrian stepping out: mid-block, in the first half
    cands = [(lane, a, b) for lane, a, b in runs if acc[b] - acc[a] > 45 and 40 < acc[a] and acc[b] < 0.55 * L + 60]
    if cands:
        lane, a, b = cands[int(rng.integers(len(cands)))]
        i = int(rng.integers(a + 20, b - 15))
        f = route.forward[i]
        right = np.array([f[1], -f[0]])
        wp = route.waypoints[i]
        start = wp + right * (SIDEWALK_OFFSET - LANE_WIDTH / 2)  # route lane centre is LANE_WIDTH/2 right of the road centre
        end = wp - right * (SIDEWALK_OFFSET + LANE_WIDTH / 2)
        events.append(ScriptedEvent("pedestrian_crossing", float(acc[i] - 26.0), {"from": start, "to": end, "at": i}))
    # lead vehicle braking hard: on a long road lane, later in the route
    cands = [(lane, a, b) for lane, a, b in runs if acc[b] - acc[a] > 70 and acc[a] > 0.35 * L]
    if not cands:
        cands = [(lane, a, b) for lane, a, b in runs if acc[b] - acc[a] > 70 and acc[a] > 30]
    if cands:
        lane, a, b = cands[int(rng.integers(len(cands)))]
        events.append(ScriptedEvent("lead_brake", float(acc[a] + 3.0), {"lane": lane, "route_index": a + 3}))
    # cross traffic at a junction of the route, preferably a stop junction, late in the route
    conns = []
    for k, li in enumerate(route.lanes):
        lane = town.lanes[li]
        if lane.in_junction and k > 0:
            j = town.junctions[lane.junction]
            end_prev = int(np.argmin(np.linalg.norm(route.waypoints - town.lanes[route.lanes[k - 1]].points[-1], axis=1)))
            others = [inc for inc in j.incoming if inc != route.lanes[k - 1] and any(c in conflicts[li] for c in town.lanes[inc].successors)]
            if others and acc[end_prev] > 0.55 * L and acc[end_prev] > 45:
                conns.append((j.kind == "stop", end_prev, others))
    if conns:
        stops = [c for c in conns if c[0]] or conns
        _, end_prev, others = stops[int(rng.integers(len(stops)))]
        other = int(others[int(rng.integers(len(others)))])
        events.append(ScriptedEvent("cross_traffic", float(acc[end_prev] - 38.0), {"lane": other}))
    return sorted(events, key=lambda e: e.trigger_s)


class EventRunner:
    """Triggers planned events as the ego's route progress passes them."""

    def __init__(self, route: Route, events: list[ScriptedEvent]) -> None:
        self.route, self.events = route, events
        self.index = 0

    def step(self, frame: int, time: float, ego, traffic) -> None:
        wps = self.route.waypoints
        lo, hi = max(self.index - 3, 0), min(self.index + 30, len(wps))
        self.index = lo + int(np.argmin(np.linalg.norm(wps[lo:hi] - [ego.x, ego.y], axis=1)))
        s = self.route.accum[self.index]
        for e in self.events:
            if e.frame is None and s >= e.trigger_s:
                if self._fire(e, time, ego, traffic):
                    e.frame = frame
                    e.position = [round(ego.x, 2), round(ego.y, 2)]

    def _fire(self, e: ScriptedEvent, time: float, ego, traffic) -> bool:
        if e.kind == "pedestrian_crossing":
            return traffic.script_walker(e.params["from"], e.params["to"], time, ego)
        if e.kind == "lead_brake":
            k = e.params["route_index"]
            lane = e.params["lane"]
            lanes_after = self.route.lanes[self.route.lanes.index(lane) + 1 :]
            return traffic.script_lead(lane, self.route.waypoints[k], lanes_after, ego, time)
        if e.kind == "cross_traffic":
            return traffic.script_cross(e.params["lane"], ego)
        raise ValueError(e.kind)
