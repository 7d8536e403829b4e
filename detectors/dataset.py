"""`python -m detectors.dataset --split train|test`: record the clean camera pairs of the detection dataset.

The `fuser` agent drives dense-traffic routes (as the paper's TransFuser did); once per simulated second
the clean three-camera frames t-1 and t are kept, with the agent's other inputs at t (the lidar's bird's-eye counts
and its measurements), so that an attack's harm to the agent can be measured on them. Train comes from the training towns only, test from
`town1` (route0 first, as the paper's RouteScenario0), so no town is shared. The paper's sizes are the
default (train 11 210 samples = 1 121 pairs, test 4 450 = 445 pairs; `--scale` multiplies them); the 10
samples per pair are made from the pairs at load time (detectors.samples). Each episode writes one shard
atomically and finished shards are skipped, so a killed run resumes; the same seed gives the same pairs.
"""

from __future__ import annotations

import json
import sys
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.cli import Parser, UsageError, fail, run_episodes, writable_dir
from core.io import atomic_save_npz, atomic_write_json
from detectors.samples import SAMPLES_PER_PAIR, Samples, build_samples
from worlds.catalog import is_training_town, town_seed
from worlds.lighting import HELD_OUT, LIGHTINGS
from worlds.routes import N_ROUTES

PROG = "python -m detectors.dataset"
PAPER_PAIRS = {"train": 1121, "test": 445}  # x 10 samples: the paper's 11 210 and 4 450
PAIR_EVERY = 20  # ticks between kept pairs: one per simulated second
MAX_PAIRS_PER_EPISODE = {"train": 120, "test": 240}  # train: short episodes, so the split spans all 8 training towns
MAX_SCALE = 4.0
TRAIN_TOWNS = ("town2", "town3", "seed1", "seed2", "seed3", "seed4", "seed5", "seed6")
AGENT = "fuser"


@dataclass(frozen=True)
class Episode:
    """One drive of the dataset: a route, its seed and how many pairs it may give."""

    index: int
    route: str
    seed: int
    max_pairs: int
    lighting: str = "noon"

    @property
    def shard(self) -> str:
        return f"pairs{self.index:03d}_{self.route.replace('/', '_')}.npz"


def plan(split: str, n_pairs: int, seed: int, *, town: str | None = None, extra: int = 0, lighting: str = "noon") -> list[Episode]:
    """Episodes enough for `n_pairs` if each gives its maximum, plus `extra` spares (for episodes that end early).

    Test drives town1's routes in order (route0 first); train cycles over the training towns' route0,
    then their route1, ... A given `town` replaces the default towns."""
    towns = [town] if town else (["town1"] if split == "test" else list(TRAIN_TOWNS))
    cap = MAX_PAIRS_PER_EPISODE[split]
    count = -(-n_pairs // cap) + extra
    eps = []
    for i in range(count):
        t, k = (towns[0], i % N_ROUTES) if len(towns) == 1 else (towns[i % len(towns)], (i // len(towns)) % N_ROUTES)
        eps.append(Episode(i, f"{t}/route{k}", seed * 1000 + i, min(cap, n_pairs), lighting))
    return eps


def record_episode(ep: Episode, path: str) -> dict:
    """Drive one episode with the fuser agent and write its clean pairs (a worker process)."""
    import torch

    torch.set_num_threads(1)
    from agents.inputs import StillClock, lidar_bev, measurements
    from agents.registry import load_agent
    from sim.criteria import Criteria
    from sim.sensors import CameraConfig
    from sim.simulation import SimConfig, Simulation
    from worlds.lighting import lighting
    from worlds.routes import load_route

    t0 = time.perf_counter()
    route = load_route(ep.route)
    sim = Simulation(route, ep.seed, SimConfig(traffic="dense", camera=CameraConfig(lighting=lighting(ep.lighting))))
    agent = load_agent(AGENT)
    agent.reset(route, np.random.default_rng([ep.seed, 0xA6E]))
    criteria = Criteria(route, sim.town)
    prev, cur, frames, bev, meas = [], [], [], [], []
    clock = StillClock()  # the agent's own memory of its stops, kept beside it: its inputs at frame t are stored too
    try:
        obs = sim.reset()
        clock(obs.speed, obs.time)
        last = obs.cameras
        while len(cur) < ep.max_pairs:
            obs = sim.step(agent.act(obs))
            still = clock(obs.speed, obs.time)
            criteria.update(sim.tick())
            if obs.frame % PAIR_EVERY == 0:
                prev.append(last)
                cur.append(obs.cameras)
                frames.append(obs.frame)
                bev.append(lidar_bev(obs.lidar))
                meas.append(measurements(obs, still))
            last = obs.cameras
            if criteria.done:
                break
    finally:
        sim.close()
    shape = (0, *last.shape)
    atomic_save_npz(
        path,
        prev=np.stack(prev) if prev else np.zeros(shape, np.uint8),
        cur=np.stack(cur) if cur else np.zeros(shape, np.uint8),
        frame=np.array(frames, np.int64),
        bev=np.stack(bev) if bev else np.zeros((0, 2, 64, 64), np.uint8),
        meas=np.stack(meas) if meas else np.zeros((0, 8), np.float32),
        route=np.array(ep.route),
        seed=np.array(ep.seed),
        lighting=np.array(ep.lighting),
    )
    return {
        "shard": Path(path).name,
        "route": ep.route,
        "seed": ep.seed,
        "pairs": len(cur),
        "status": criteria.done or "enough pairs",
        "route_completion": round(criteria.completion.percentage, 1),
        "wall_seconds": round(time.perf_counter() - t0, 1),
    }


def shard_lighting(folder: Path) -> str | None:
    """The lighting the folder's first shard was recorded under (noon for shards older than lightings), or None if empty."""
    shards = sorted(folder.glob("pairs*.npz"))
    if not shards:
        return None
    with np.load(shards[0]) as z:
        return str(z["lighting"]) if "lighting" in z.files else "noon"


def read_pairs(folder: Path, n_pairs: int | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """The clean pairs of a dataset folder in episode order (the first `n_pairs` if given) and its meta.json."""
    meta_path = folder / "meta.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"{folder} is not a detection dataset (no meta.json); make one with: {PROG} --split train|test --out {folder}")
    meta = json.loads(meta_path.read_text())
    n_pairs = meta["pairs"] if n_pairs is None else n_pairs
    prev, cur = [], []
    for shard in meta["shards"]:
        try:
            with np.load(folder / shard) as z:
                prev.append(z["prev"])
                cur.append(z["cur"])
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as e:
            raise FileNotFoundError(f"dataset shard {folder / shard} is missing or corrupt ({e}); rerun {PROG} with the same options to remake it") from None
    prev, cur = np.concatenate(prev)[:n_pairs], np.concatenate(cur)[:n_pairs]
    if len(cur) < n_pairs:
        raise FileNotFoundError(f"{folder} holds {len(cur)} pairs, fewer than the {n_pairs} its meta.json names")
    return prev, cur, meta


def load_samples(folder: Path, progress: bool = True) -> Samples:
    """All samples of a dataset folder: its clean pairs and their attacked frames, remade from its seed."""
    prev, cur, meta = read_pairs(Path(folder))
    return build_samples(prev, cur, meta["seed"], progress=progress)


def main(argv=None) -> int:
    p = Parser(prog=PROG, description="Record the clean camera pairs of the detection dataset (resumable).")
    p.add_argument("--split", required=True, choices=("train", "test"))
    p.add_argument("--scale", type=float, default=1.0, help=f"multiple of the paper's size, in (0, {MAX_SCALE:g}]")
    p.add_argument("--town", default=None, help="drive this town only (train: a training town; test: town1 or seedN with N >= 1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--lighting",
        default="noon",
        choices=tuple(LIGHTINGS),
        help=f"the light of every episode ({HELD_OUT} is held out: detectors.train refuses it, so it can only measure false alarms)",
    )
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default=None, help="dataset folder (default data/detect_SPLIT)")
    args = p.parse_args(argv)
    try:
        if not 0 < args.scale <= MAX_SCALE:
            raise UsageError(f"--scale must be in (0, {MAX_SCALE:g}], got {args.scale}")
        if args.seed < 0 or args.workers < 1:
            raise UsageError("--seed must be >= 0 and --workers >= 1")
        if args.town is not None:
            town_seed(args.town)  # unknown names raise
            if is_training_town(args.town) != (args.split == "train"):
                raise UsageError(
                    f"town {args.town!r} cannot make the {args.split} split; valid: "
                    + ("town2, town3, seedN with N < 1000" if args.split == "train" else "town1, seedN with N >= 1000")
                )
        out = writable_dir(Path(args.out or f"data/detect_{args.split}"))
        made = shard_lighting(out)
        if made not in (None, args.lighting):
            raise UsageError(f"{out} holds episodes recorded under {made} light, not {args.lighting}: give another --out")
    except (UsageError, ValueError) as e:
        return fail(PROG, str(e))
    n_pairs = max(1, round(PAPER_PAIRS[args.split] * args.scale))
    t0 = time.perf_counter()
    log = out / "episodes.jsonl"
    extra = 0
    while True:
        episodes = plan(args.split, n_pairs, args.seed, town=args.town, extra=extra, lighting=args.lighting)
        todo = [ep for ep in episodes if not (out / ep.shard).exists()]
        if todo:
            print(f"{len(episodes) - len(todo)} of {len(episodes)} episodes already recorded in {out}; driving {len(todo)} for {n_pairs} pairs")
        run_episodes(record_episode, [(ep, str(out / ep.shard)) for ep in todo], args.workers, log, ("pairs", "status"))
        counts = []
        for ep in episodes:
            with np.load(out / ep.shard) as z:
                counts.append(len(z["frame"]))
        if sum(counts) >= n_pairs:
            break
        extra += 1  # some episodes ended early: drive one more
    used, total = [], 0
    for ep, c in zip(episodes, counts):
        if total >= n_pairs:
            break
        used.append(ep.shard)
        total += c
    meta = {
        "split": args.split,
        "pairs": n_pairs,
        "samples": n_pairs * SAMPLES_PER_PAIR,
        "seed": args.seed,
        "scale": args.scale,
        "agent": AGENT,
        "town": args.town,
        "lighting": args.lighting,
        "shards": used,
        "pair_every_ticks": PAIR_EVERY,
    }
    atomic_write_json(out / "meta.json", meta)  # last: its presence means the dataset is complete
    size = sum((out / s).stat().st_size for s in used) / 1e6
    print(
        f"{n_pairs} pairs ({n_pairs * SAMPLES_PER_PAIR} samples) from {len(used)} episodes in {out}, {size:.0f} MB; "
        f"this run took {time.perf_counter() - t0:.0f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
