"""Routes through a town: deterministic generation, named routes, and `python -m worlds.routes TOWN`."""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from worlds.catalog import load_town, town_seed
from worlds.geometry import arc_lengths, resample
from worlds.town import Town

PROG = "python -m worlds.routes"
N_ROUTES = 10
PLAN_SPACING = 50.0  # m between sparse global-plan points (as CARLA's downsampled plan)


@dataclass
class Route:
    """A route: dense 1 m waypoints on the lane centre, lanes it uses, and the sparse global plan."""

    name: str
    waypoints: np.ndarray  # (N, 2) every 1.0 m along the prescribed lane centre
    length_m: float
    lanes: list[int]
    waypoint_lane: np.ndarray  # (N,) lane id under each waypoint
    commands: list[str]  # per waypoint: follow, left, right, straight
    junctions: int
    turns: int
    plan: list[tuple[np.ndarray, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        d = np.gradient(self.waypoints, axis=0)
        self.forward = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        self.accum = arc_lengths(self.waypoints)
        if not self.plan:
            self.plan = sparse_plan(self.waypoints, self.commands)


def sparse_plan(waypoints: np.ndarray, commands: list[str], spacing: float = PLAN_SPACING):
    """Global plan points: where the command changes, every `spacing` metres, and the end."""
    plan, last = [], -1e9
    s = arc_lengths(waypoints)
    for i, cmd in enumerate(commands):
        if i == 0 or cmd != commands[i - 1] or s[i] - last >= spacing:
            plan.append((waypoints[i].copy(), cmd))
            last = s[i]
    if s[-1] - last > 1.0:
        plan.append((waypoints[-1].copy(), commands[-1]))
    return plan


def _build(town: Town, name: str, lanes: list[int], s0: float, s1: float) -> Route:
    pts, owner = [], []
    for k, li in enumerate(lanes):
        lane = town.lanes[li]
        lo = s0 if k == 0 else 0.0
        hi = s1 if k == len(lanes) - 1 else lane.length
        keep = (lane.s >= lo) & (lane.s <= hi)
        p = lane.points[keep]
        if k > 0:
            p = p[1:] if len(p) and np.allclose(p[0], pts[-1][-1]) else p
        pts.append(p)
        owner.append(np.full(len(p), li))
    dense = np.concatenate(pts)
    own = np.concatenate(owner)
    wps = resample(dense, 1.0)
    s_dense, s_wp = arc_lengths(dense), arc_lengths(wps)
    idx = np.clip(np.searchsorted(s_dense, s_wp), 0, len(own) - 1)
    wl = own[idx]
    cmds = [town.lanes[li].turn for li in wl]
    conns = [li for li in lanes if town.lanes[li].in_junction]
    turns = sum(town.lanes[li].turn in ("left", "right") for li in conns)
    return Route(name, wps, float(s_wp[-1]), list(lanes), wl, cmds, len(conns), turns)


def generate_route(
    town: Town, name: str, rng: np.random.Generator, *, length: tuple[float, float], min_junctions: int, min_turns: int, min_signals: int = 0, tries: int = 5000
) -> Route:
    """Random walk over the lane graph until a route meets the length, junction and turn targets."""
    road_lanes = [l.id for l in town.lanes if not l.in_junction and l.length > 30]
    for _ in range(tries):
        target = float(rng.uniform(*length))
        start = town.lanes[int(rng.choice(road_lanes))]
        s0 = float(rng.uniform(3.0, max(start.length * 0.5, 3.5)))
        lanes, total, seen = [start.id], start.length - s0, set()
        ok = False
        while True:
            cur = town.lanes[lanes[-1]]
            if not cur.in_junction and total >= target:
                s1 = cur.length - (total - target)
                if s1 > 5.0 and s1 < cur.length - 3.0 and (len(lanes) > 1 or s1 > s0 + 5):
                    ok = True
                    break
                if s1 <= 5.0:
                    break
            succ = [c for c in cur.successors if town.lanes[c].junction not in seen]
            if not succ:
                break
            nxt = int(rng.choice(succ))
            if town.lanes[nxt].in_junction:
                seen.add(town.lanes[nxt].junction)
            lanes.append(nxt)
            total += town.lanes[nxt].length
        if not ok:
            continue
        route = _build(town, name, lanes, s0, s1)
        signals = sum(town.junctions[town.lanes[li].junction].kind == "signal" for li in lanes if town.lanes[li].in_junction)
        if route.junctions >= min_junctions and route.turns >= min_turns and signals >= min_signals and length[0] <= route.length_m <= length[1]:
            return route
    raise RuntimeError(f"no route meeting the targets in {town.name}")


def route_stops(route: Route, town: Town) -> list[dict]:
    """Stop lines along a route: each road lane of it that ends at a light or a stop sign, with the
    route index and distance of the line, the light or sign id, and the connector taken next."""
    out = []
    for n, li in enumerate(route.lanes):
        light, sign = town.light_of_lane.get(li), town.sign_of_lane.get(li)
        if light is None and sign is None:
            continue
        k = int(np.argmin(np.linalg.norm(route.waypoints - town.lanes[li].points[-1], axis=1)))
        out.append(
            {
                "k": k,
                "s": float(route.accum[k]),
                "light": None if light is None else light.id,
                "sign": None if sign is None else sign.id,
                "conn": route.lanes[n + 1] if n + 1 < len(route.lanes) else -1,
            }
        )
    return out


@lru_cache(maxsize=64)
def load_route(name: str) -> Route:
    """Load a named route, `TOWN/routeK` (K < 10) or `TOWN/smoke`."""
    if "/" not in name:
        raise ValueError(f"unknown route {name!r}; valid: TOWN/route0..route{N_ROUTES - 1} or TOWN/smoke, e.g. town1/route0")
    town_name, rname = name.split("/", 1)
    town = load_town(town_name)
    seed = town_seed(town_name)
    if rname == "smoke":
        rng = np.random.default_rng([seed, 99, 0x5E])
        return generate_route(town, name, rng, length=(150.0, 250.0), min_junctions=1, min_turns=1)
    if rname.startswith("route") and rname[5:].isdigit() and int(rname[5:]) < N_ROUTES:
        k = int(rname[5:])
        rng = np.random.default_rng([seed, k, 0x5E])
        return generate_route(town, name, rng, length=(1000.0, 1300.0), min_junctions=6, min_turns=2, min_signals=1)
    raise ValueError(f"unknown route {name!r}; valid: {town_name}/route0..route{N_ROUTES - 1}, {town_name}/smoke")


def route_names(town_name: str) -> list[str]:
    """All named routes of a town."""
    return [f"{town_name}/route{k}" for k in range(N_ROUTES)] + [f"{town_name}/smoke"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description="List a town's routes.")
    ap.add_argument("town", help="town1, town2, town3 or seedN")
    args = ap.parse_args(argv)
    try:
        town_seed(args.town)
    except ValueError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)  # the line every CLI prints (core.cli.fail; worlds imports no testbed)
        return 2
    print(f"{'route':<16}{'length m':>10}{'junctions':>11}{'turns':>7}  signals/stops")
    for name in route_names(args.town):
        r = load_route(name)
        town = load_town(args.town)
        kinds = [town.junctions[town.lanes[li].junction].kind for li in r.lanes if town.lanes[li].in_junction]
        print(f"{name:<16}{r.length_m:>10.0f}{r.junctions:>11}{r.turns:>7}  {kinds.count('signal')}/{kinds.count('stop')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
