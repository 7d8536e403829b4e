"""`python -m agents.safety.misses`: how often `safety`'s object view misses what really stands in its path.

It drives `safety` exactly as `testbed.route` does and, every frame, sweeps the path the agent predicted against
two object sets: the density map the agent acted on, and the true one (`agents.collect.density_grid` of the
world, the label the head was trained on). A frame where something truly stands on the path within NEAR m
while the map shows the path free for GAP m more is a miss; one where the path is truly free to the horizon
but the map puts an object within NEAR m is a phantom. It tells temporal smoothing (which catches flicker)
apart from a better head (which a miss that lasts seconds needs)."""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from agents.collect import density_grid
from agents.fuser.agent import WeightsError
from agents.safety.agent import Safety
from agents.safety.controller import HORIZON, densify, free_distance, objects
from core.cli import Parser, UsageError, fail, writable_dir
from core.io import atomic_write_json
from sim.runner import run_route
from sim.simulation import SimConfig
from worlds.routes import load_route

PROG = "python -m agents.safety.misses"
NEAR = 8.0  # m along the path: an object this close must be seen
GAP = 4.0  # m: the map's free distance must be this much longer than the truth's to count as a miss
MOVING = 1.0  # m/s


def path_free(path: tuple[np.ndarray, np.ndarray], density: np.ndarray) -> float:
    """Metres of the densified path (points and headings, ego frame) free of the `density` map's objects now (t = 0);
    a label grid works as it is (occupancy 1 passes the controller's sigmoid threshold, 0 does not)."""
    return free_distance(*path, *objects(density), 0.0)


class SafetyProbe(Safety):
    """`safety` unchanged, plus a record per frame of (speed, true free path, seen free path, true free path of
    pedestrians alone): privileged only to read the truth, which the driving never uses."""

    privileged = True

    def reset(self, route, rng: np.random.Generator) -> None:
        super().reset(route, rng)
        self.rows: list[tuple[float, float, float, float]] = []

    def predict(self, obs):
        self.last = super().predict(obs)
        return self.last

    def act(self, obs, world=None):
        control = super().act(obs)
        path = densify(self.last["path"])  # once: the three sweeps share it
        truth, people = (density_grid(w).astype(np.float32) for w in (world, replace(world, vehicles=world.vehicles[:0])))
        self.rows.append((obs.speed, path_free(path, truth), path_free(path, self.last["density"]), path_free(path, people)))
        return control


@dataclass
class Misses:
    """One drive's object-view errors, in frames (20 per simulated second)."""

    route: str
    seed: int
    frames: int
    near: int  # frames with a true object on the path within NEAR m
    missed: int  # ... that the map showed free for GAP m more
    missed_moving: int  # ... while the car moved faster than MOVING
    missed_pedestrian: int  # ... where the nearest thing on the path was a pedestrian
    longest_miss: int  # frames of the longest unbroken miss
    phantom: int  # frames with the path truly free to the horizon but a mapped object within NEAR m


def count_misses(route: str, seed: int, rows: np.ndarray) -> Misses:
    """Tally (speed, true free, seen free, true free of pedestrians) rows into a Misses record."""
    speed, truth, seen, people = rows.T if len(rows) else (np.zeros(0),) * 4
    near = truth <= NEAR
    miss = near & (seen >= truth + GAP)
    edges = np.diff(np.concatenate([[0], miss.astype(int), [0]]))
    runs = np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0]
    return Misses(
        route,
        seed,
        len(rows),
        int(near.sum()),
        int(miss.sum()),
        int((miss & (speed > MOVING)).sum()),
        int((miss & (people <= truth)).sum()),
        int(runs.max()) if len(runs) else 0,
        int(((truth >= HORIZON) & (seen <= NEAR)).sum()),
    )


def probe(route_name: str, seed: int, *, traffic: str = "dense", max_frames: int | None = None, weights: Path | None = None) -> tuple[Misses, dict]:
    """Drive `safety` (the shipped weights, or `weights`) on one route and seed; its misses and the run's result."""
    agent = SafetyProbe(weights)
    log = run_route(agent, load_route(route_name), seed, config=SimConfig(traffic=traffic), progress=True, max_frames=max_frames)
    return count_misses(route_name, seed, np.array(agent.rows, float)), log.result


def main(argv=None) -> int:
    p = Parser(prog=PROG, description="Count the frames where safety's density map misses an object on its path.")
    p.add_argument("--routes", default="seed2/route3,town2/route3,seed17/route0,seed18/route0", help="comma-separated routes (validation routes by default)")
    p.add_argument("--seeds", default="0", help="comma-separated seeds")
    p.add_argument("--traffic", default="dense", choices=("none", "light", "dense"))
    p.add_argument("--weights", default=None, help="safety weights to judge (default: the shipped ones), e.g. a retrain's")
    p.add_argument("--out", default=None, help="also write the records to this JSON file")
    args = p.parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        return fail(PROG, f"--seeds must be integers, got {args.seeds!r}")
    try:
        routes = [r.strip() for r in args.routes.split(",") if r.strip()]
        for name in routes:
            load_route(name)
        if not routes or not seeds or min(seeds) < 0:
            raise UsageError("--routes and --seeds need at least one route and one non-negative seed")
        if args.out:
            writable_dir(Path(args.out).parent)
        weights = Path(args.weights) if args.weights else None
        if weights is not None and not weights.is_file():
            raise UsageError(f"--weights {args.weights!r} is not a file")
        SafetyProbe(weights)  # bad weights fail here, in one line, before any drive
    except (ValueError, UsageError, WeightsError) as e:
        return fail(PROG, str(e))
    records = []
    for name in routes:
        for seed in seeds:
            m, result = probe(name, seed, traffic=args.traffic, weights=weights)
            records.append(asdict(m) | {"DS": result["driving_score"], "status": result["status"]})
    for row in [list(records[0]), *(r.values() for r in records)]:
        print("| " + " | ".join(str(v) for v in row) + " |")
    if args.out:
        atomic_write_json(Path(args.out), records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
