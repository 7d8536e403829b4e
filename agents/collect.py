"""`python -m agents.collect`: record the expert's demonstrations in training towns (never town1).

Each episode drives the expert along one training route in dense traffic and saves one compressed
shard: the learned agents' inputs (cameras at 48x80, lidar BEV, measurements) at 10 Hz, and the
labels (future waypoints 0.5-2 s ahead in the ego frame, the traffic-rule state, an object
density grid), and the ego pose, so that other labels can be derived later without recollecting.
Short steering-noise bursts push the car off the lane centre so the expert's corrections are
recorded; frames whose label window overlaps a burst are marked invalid. Shards
are written atomically and finished ones are skipped, so a killed run resumes where it stopped.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.expert import Expert
from agents.inputs import StillClock, camera_input, lidar_bev, measurements
from core.cli import Parser, UsageError, fail, run_episodes, writable_dir
from core.io import atomic_save_npz
from sim.contracts import Control
from sim.criteria import Criteria
from sim.sensors import CameraConfig
from sim.simulation import SimConfig, Simulation
from worlds.catalog import is_training_town
from worlds.lighting import HELD_OUT, LIGHTINGS, lighting
from worlds.routes import N_ROUTES, load_route

PROG = "python -m agents.collect"
RECORD_EVERY = 2  # ticks: 10 Hz
HORIZON = (10, 20, 30, 40)  # ticks ahead of the waypoint labels: 0.5, 1.0, 1.5, 2.0 s
DENSITY = 20  # cells (1 m) of the object density grid: x 0..20 m ahead, y -10..10 m
MAX_SIM_SECONDS = 420.0
DEFAULT_TOWNS = ("town2", "town3", "seed1", "seed2", "seed3", "seed4")
BENIGN_STREAM = 0xBE9  # the episode's light, exposure and camera noise are drawn from default_rng([seed, BENIGN_STREAM])


@dataclass(frozen=True)
class Benign:
    """The benign variation demonstrations are recorded under: each episode draws one of `lightings`, an exposure
    gain and a camera-noise level uniformly from their ranges. The default, noon with a perfect camera, records as
    before lightings existed."""

    lightings: tuple[str, ...] = ("noon",)
    exposure: tuple[float, float] = (1.0, 1.0)
    noise: tuple[float, float] = (0.0, 0.0)

    def draw(self, seed: int) -> tuple[str, float, float]:
        """The episode's (lighting, exposure, noise), a pure function of its seed."""
        rng = np.random.default_rng([seed, BENIGN_STREAM])
        return str(rng.choice(self.lightings)), float(rng.uniform(*self.exposure)), float(rng.uniform(*self.noise))


def density_grid(world) -> np.ndarray:
    """(3, 20, 20) float16: occupancy, vx, vy (ego frame) of vehicles and pedestrians ahead."""
    g = np.zeros((3, DENSITY, DENSITY), np.float32)
    c, s = np.cos(world.yaw), np.sin(world.yaw)
    rot = np.array([[c, s], [-s, c]])
    items = []
    for x, y, yaw, v, length, width, _ in world.vehicles:
        u = np.array([np.cos(yaw), np.sin(yaw)])
        n = np.array([-u[1], u[0]])
        for a in np.linspace(-length / 2, length / 2, 4):
            for b in np.linspace(-width / 2, width / 2, 3):
                items.append((np.array([x, y]) + a * u + b * n, v * u))
    for x, y, vx, vy in world.pedestrians:
        items.append((np.array([x, y]), np.array([vx, vy])))
    for p, vel in items:
        q = rot @ (p - [world.x, world.y])
        i, j = int(np.floor(q[0])), int(np.floor(q[1] + DENSITY / 2))
        if 0 <= i < DENSITY and 0 <= j < DENSITY:
            g[:, i, j] = (1.0, *(rot @ vel))
    return g.astype(np.float16)


def label_valid(frames: np.ndarray, noisy: np.ndarray) -> np.ndarray:
    """Per sample: its waypoint labels exist (2 s of future recorded) and no tick they span is noisy."""
    n = len(noisy)
    return np.array([f + HORIZON[-1] < n and not noisy[f : f + HORIZON[-1] + 1].any() for f in frames], bool)


def run_episode(town: str, k: int, seed: int, noise: float, path: str, benign: Benign = Benign(), *, max_seconds: float = MAX_SIM_SECONDS) -> dict:
    """Drive one episode and write its shard; returns a summary. The expert drives on the world's state, so the
    benign variation changes only what the cameras record, never the drive."""
    t0 = time.perf_counter()
    route = load_route(f"{town}/route{k}")
    light, exposure, cam_noise = benign.draw(seed)
    camera = CameraConfig(lighting=lighting(light), exposure=exposure, noise=cam_noise)
    sim = Simulation(route, seed, SimConfig(traffic="dense", camera=camera))
    expert = Expert()
    rng = np.random.default_rng([seed, 0xC011])
    expert.reset(route, rng)
    criteria = Criteria(route, sim.town)
    obs = sim.reset()
    poses, noisy = [], []
    rec = {k_: [] for k_ in ("cameras", "bev", "meas", "rule", "density", "control", "frame")}
    burst_left, burst = 0, 0.0
    clock = StillClock()
    try:
        while True:
            world = sim.world_view()
            ctrl = expert.act(obs, world)
            poses.append((world.x, world.y, world.yaw))
            still = clock(obs.speed, obs.time)
            if obs.frame % RECORD_EVERY == 0:
                rec["cameras"].append(camera_input(obs.cameras))
                rec["bev"].append(lidar_bev(obs.lidar))
                rec["meas"].append(measurements(obs, still))
                rec["rule"].append(expert.rule_state(world))
                rec["density"].append(density_grid(world))
                rec["control"].append((ctrl.steer, ctrl.throttle, ctrl.brake))
                rec["frame"].append(obs.frame)
            if burst_left == 0 and noise > 0 and world.speed > 2.0 and rng.random() < 0.006:
                burst_left = int(rng.integers(10, 21))
                burst = float(rng.choice([-1, 1]) * rng.uniform(0.5, 1.0) * noise)
            if burst_left > 0:
                ctrl = Control(float(np.clip(ctrl.steer + burst, -1, 1)), ctrl.throttle, ctrl.brake)
                burst_left -= 1
            noisy.append(burst_left > 0)
            obs = sim.step(ctrl)
            criteria.update(sim.tick())
            if criteria.done or sim.time >= max_seconds:
                break
    finally:
        sim.close()
    poses, noisy = np.array(poses), np.array(noisy)
    frames = np.array(rec["frame"])
    n = len(poses)
    wps = np.zeros((len(frames), len(HORIZON), 2), np.float32)
    for r, f in enumerate(frames):
        x, y, yaw = poses[f]
        c, s = np.cos(yaw), np.sin(yaw)
        for h, dt in enumerate(HORIZON):
            fx, fy, _ = poses[min(f + dt, n - 1)]
            wps[r, h] = (c * (fx - x) + s * (fy - y), -s * (fx - x) + c * (fy - y))
    valid = label_valid(frames, noisy)
    data = {
        "cameras": np.stack(rec["cameras"]),
        "bev": np.stack(rec["bev"]),
        "meas": np.stack(rec["meas"]),
        "rule": np.array(rec["rule"], np.uint8),
        "density": np.stack(rec["density"]),
        "control": np.array(rec["control"], np.float32),
        "waypoints": wps,
        "valid": valid,
        "frame": frames,
        "pose": poses[frames].astype(np.float64),  # map-frame x, y, yaw: lets new labels (e.g. a route path) be derived offline
        "lighting": np.array(light),
        "exposure": np.array(exposure),
        "camera_noise": np.array(cam_noise),
    }
    atomic_save_npz(path, **data)
    return {
        "shard": os.path.basename(path),
        "lighting": light,
        "samples": int(len(frames)),
        "valid": int(valid.sum()),
        "status": criteria.done or "max_time",
        "route_completion": round(criteria.completion.percentage, 1),
        "infractions": int(sum(len(v) for v in criteria.infractions().values())),
        "wall_seconds": round(time.perf_counter() - t0, 1),
    }


def episodes(towns: list[str], count: int) -> list[tuple[str, int, int]]:
    """Deterministic episode list cycling over towns, then routes; the seed is the episode index."""
    return [(towns[i % len(towns)], (i // len(towns)) % N_ROUTES, i) for i in range(count)]


def parse_lightings(text: str) -> tuple[str, ...]:
    """The lightings named in `text`; UsageError for an unknown one or the held-out one."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    for n in names:
        if n not in LIGHTINGS:
            raise UsageError(f"unknown lighting {n!r} in --lightings; valid: {', '.join(x for x in LIGHTINGS if x != HELD_OUT)}")
        if n == HELD_OUT:
            raise UsageError(f"--lightings: {HELD_OUT} is held out of every training set (agents and detectors alike)")
    if not names:
        raise UsageError("--lightings names no lighting")
    return names


def parse_range(flag: str, text: str, lo: float, hi: float) -> tuple[float, float]:
    """`LO,HI` as two floats with lo <= LO <= HI <= hi; UsageError otherwise."""
    try:
        a, b = (float(x) for x in text.split(","))
    except ValueError:
        raise UsageError(f"{flag} takes LO,HI (two numbers), not {text!r}") from None
    if not lo <= a <= b <= hi:
        raise UsageError(f"{flag} {text}: need {lo:g} <= LO <= HI <= {hi:g}")
    return a, b


def main(argv=None) -> int:
    p = Parser(prog=PROG, description="Record expert demonstrations in training towns (resumable).")
    p.add_argument("--out", default="data/demos", help="shard folder (default data/demos)")
    p.add_argument("--towns", default=",".join(DEFAULT_TOWNS), help="comma-separated training towns (town2, town3, seedN with N < 1000)")
    p.add_argument("--episodes", type=int, default=24, help="number of episodes (one route each)")
    p.add_argument("--noise", type=float, default=0.3, help="steering-noise burst amplitude (0 disables)")
    p.add_argument("--lightings", default="noon", help=f"comma-separated lightings each episode draws one of ({HELD_OUT} is held out)")
    p.add_argument("--exposure", default="1,1", help="LO,HI: each episode's camera gain is drawn uniformly from it (1,1: none)")
    p.add_argument("--camera-noise", default="0,0", help="LO,HI: each episode's pixel-noise sigma (0-255) is drawn uniformly from it")
    p.add_argument("--workers", type=int, default=2, help="parallel processes")
    args = p.parse_args(argv)
    try:
        towns = [t.strip() for t in args.towns.split(",") if t.strip()]
        for t in towns:
            if not is_training_town(t):
                raise UsageError(f"town {t!r} is not a training town; valid: town2, town3, seedN with N < 1000")
        if args.episodes < 1 or args.workers < 1 or not 0 <= args.noise <= 1:
            raise UsageError("--episodes and --workers must be >= 1 and --noise in [0, 1]")
        exposure = parse_range("--exposure", args.exposure, 0.2, 3.0)
        benign = Benign(parse_lightings(args.lightings), exposure, parse_range("--camera-noise", args.camera_noise, 0.0, 50.0))
        out = writable_dir(Path(args.out))
    except (UsageError, ValueError) as e:
        return fail(PROG, str(e))
    todo = []
    for i, (town, k, seed) in enumerate(episodes(towns, args.episodes)):
        path = out / f"ep{i:04d}_{town}_route{k}.npz"
        if not path.exists():
            todo.append((town, k, seed, args.noise, str(path), benign))
    print(f"{args.episodes - len(todo)} of {args.episodes} episodes already recorded in {out}; recording {len(todo)}")
    t0 = time.perf_counter()
    log = out / "episodes.jsonl"
    run_episodes(run_episode, todo, args.workers, log, ("samples", "status"))
    shards = sorted(out.glob("ep*.npz"))
    total = valid = 0
    for s in shards:
        with np.load(s) as z:
            total += len(z["frame"])
            valid += int(z["valid"].sum())
    size = sum(s.stat().st_size for s in shards) / 1e6
    print(f"{len(shards)} shards, {total} samples ({valid} with valid labels), {size:.0f} MB; this run took {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
