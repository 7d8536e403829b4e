"""Imitation training shared by `fuser` and `safety`: load shards, split by episode, train with a time
budget, checkpoint every epoch (resumable), export the best weights as safetensors with a JSON card."""

from __future__ import annotations

import operator
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from agents.fuser.agent import load_weights
from agents.fuser.model import FuserNet
from agents.fuser.numpy_net import normalise
from agents.inputs import STILL_CAP, still_memory
from agents.labels import chain_poses, clean_samples, path_labels, run_lengths
from core.training_loop import Batches, Budget, Checkpoint, seed_torch, train_loop
from core.weights import save_weights
from sim.vehicle import DT

MAX_STANDSTILL = 350  # samples (35 s at 10 Hz): longer waits are deadlocks or crashes, not driving


def load_shards(folder: Path) -> dict[str, np.ndarray]:
    """Concatenate every shard's valid samples; `episode` says which shard each came from.

    Samples after MAX_STANDSTILL of standing still are dropped too: the expert waits at most one
    red phase plus a queue, so longer standstills are a blocked ego (e.g. after a noise-induced crash)."""
    shards = sorted(Path(folder).glob("ep*.npz"))
    if not shards:
        raise FileNotFoundError(f"no demonstration shards in {folder}; record them with: python -m agents.collect --out {folder}")
    parts: dict[str, list] = {}
    for k, path in enumerate(shards):
        try:
            z = np.load(path)
            z.files  # noqa: B018 - a file that is no npz archive fails here
        except (OSError, ValueError, zipfile.BadZipFile) as e:
            raise FileNotFoundError(f"demonstration shard {path} is corrupt ({e}); delete it and rerun python -m agents.collect --out {folder}") from None
        with z:
            run = run_lengths(z["meas"][:, 0] < 0.05)  # samples stood still so far
            ok = z["valid"] & (run <= MAX_STANDSTILL)
            for key in ("cameras", "bev", "waypoints", "rule", "density"):
                parts.setdefault(key, []).append(z[key][ok])
            path, path_ok = path_labels(chain_poses(z["waypoints"]), clean_samples(z["valid"]))
            parts.setdefault("path", []).append(path[ok])
            parts.setdefault("path_valid", []).append(path_ok[ok])
            # the stop memory is always re-derived from the recorded speeds, so every shard carries the
            # current StillClock's meaning whatever version of it recorded the shard
            still = np.minimum(still_memory(z["meas"][:, 0], z["frame"] * DT), STILL_CAP)[:, None]
            meas = np.concatenate([z["meas"][:, :7], still], axis=1)
            parts.setdefault("meas", []).append(meas[ok])
            parts.setdefault("episode", []).append(np.full(int(ok.sum()), k))
    data = {k: np.concatenate(v) for k, v in parts.items()}
    data["shards"] = np.array([p.name for p in shards])
    return data


DEPARTURE_WEIGHT = 4.0  # moving off from a standstill: rare in the data, and the cause of "stopped for ever"
TURN_WEIGHT = 3.0  # turning at a junction: rare next to straight road, and where a wide line hits a building
TURN_OFFSET = 2.0  # m: a sample turns when its path 10 m ahead is this far to the side
SHARP_WEIGHT = 3.0  # a sharp turn (mostly right turns, the tight ones) counts TURN_WEIGHT x SHARP_WEIGHT:
SHARP_OFFSET = 4.0  # m to the side at 10 m; 2 % of the samples, where the fuser under-curved into buildings
BLOCKER_WEIGHT = 3.0  # something (a pedestrian, a queue) stands in the corridor ahead: where both agents have hit people
BLOCKER_REACH, BLOCKER_HALF_WIDTH = 12, 3  # density cells: 0-12 m ahead, the 6 cells (m) around the centre line
NEAR_REACH, NEAR_HALF_WIDTH = 8, 8  # the near field: 0-8 m ahead within 8 m to each side, where walkers come from
CROSSING_WEIGHT = 3.0  # something in the near field moves towards the centre line: a walker about to cross
CROSSING_SPEED = 0.5  # m/s across the road that counts as crossing
NEAR_POS_WEIGHT = 10.0  # occupied near-field cells count this much more than empty ones (5 elsewhere)
WAIT_WEIGHT = 8.0  # standing and staying while something crosses ahead (a walker on the zebra or stepping onto it): the
# waits that balance the oversampled departures, so a car learns when not to move off (about 2 % of the samples)


def sample_weights(data: dict, blockers: bool = False) -> np.ndarray:
    """Relative draw probability per sample: departures and turns are oversampled, and so are the waits that balance
    the departures (standing still and staying while something crosses ahead), where density labels exist; with
    `blockers` (the safety network, whose density head must see them) every object in the way ahead.

    Turns are judged on the path (10 m ahead, whatever the speed), not on the 2-s waypoint: a car
    waiting at a stop line before a left turn has a short 2-s waypoint but a path that bends. An object in
    the way is an occupied density-label cell up to 12 m ahead within 3 m of the centre line."""
    speed, wps = data["meas"][:, 0], data["waypoints"]
    still, moves = speed < 0.5, np.linalg.norm(wps[:, -1], axis=1) > 1.0
    side = np.where(data["path_valid"], np.abs(data["path"][:, -1, 1]), 0.0)
    turn = np.where(side > SHARP_OFFSET, TURN_WEIGHT * SHARP_WEIGHT, np.where(side > TURN_OFFSET, TURN_WEIGHT, 1.0))
    w = np.where(still & moves, DEPARTURE_WEIGHT, 1.0) * turn
    if "density" not in data:
        return w
    blocked, crosses = (corridor(data["density"][:, 0]) > 0.5).any(axis=(1, 2)), crossing(data["density"])
    w = w * np.where(still & ~moves & (crosses | across(data["density"])), WAIT_WEIGHT, 1.0)
    if blockers:
        w = w * np.where(blocked, BLOCKER_WEIGHT, 1.0) * np.where(crosses, CROSSING_WEIGHT, 1.0)
    return w


def crossing(density: np.ndarray) -> np.ndarray:
    """Per sample of (n, 3, 20, 20) density labels: an occupied near-field cell moves across, towards the centre line
    (a walker stepping onto the road, a car entering from a side street), the scene the head missed as the car moved off."""
    near, mid = near_field(density), NEAR_HALF_WIDTH - 0.5  # column of the centre line within the near field
    side = np.arange(2 * NEAR_HALF_WIDTH) - mid  # > 0: left of the centre line
    towards = (near[:, 2].astype(np.float32) * -np.sign(side)) > CROSSING_SPEED
    return ((near[:, 0] > 0.5) & towards).any(axis=(1, 2))


def across(density: np.ndarray) -> np.ndarray:
    """Per sample of (n, 3, 20, 20) density labels: an occupied corridor cell moves sideways (a walker on the zebra ahead,
    whichever way it walks), unlike a queue, which moves along the lane."""
    return ((corridor(density[:, 0]) > 0.5) & (np.abs(corridor(density[:, 2]).astype(np.float32)) > CROSSING_SPEED)).any(axis=(1, 2))


AUGMENT = "exposure x0.5-1.3 (log-uniform), colour balance 0.85-1.15 a channel, contrast 0.8-1.2 and brightness +-0.06 a view, pixel noise 0-4 grey levels"


def augment(cams: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
    """Photometric jitter of normalised cameras (B, views, 3, H, W): per sample an exposure gain, a colour balance and
    a pixel-noise level, per view a contrast and brightness (AUGMENT). Benign camera change the world options do not
    span, so the network does not learn one light's look; dusk itself stays out of the data."""
    b, v = cams.shape[:2]
    gain = np.exp(rng.uniform(np.log(0.5), np.log(1.3), (b, 1, 1, 1, 1)))
    colour = rng.uniform(0.85, 1.15, (b, 1, 3, 1, 1))
    contrast = rng.uniform(0.8, 1.2, (b, v, 1, 1, 1))
    bias = rng.uniform(-0.06, 0.06, (b, v, 1, 1, 1))
    sigma = rng.uniform(0.0, 4.0 / 255.0, (b, 1, 1, 1, 1))
    noise = torch.randn(cams.shape, generator=torch.Generator().manual_seed(int(rng.integers(2**62))))
    gain, colour, contrast, bias, sigma = (torch.from_numpy(a.astype(np.float32)) for a in (gain, colour, contrast, bias, sigma))
    x = (cams + 0.5) * (gain * colour) - 0.5
    x = x * contrast + bias + noise * sigma
    return torch.clamp(x, -0.5, 0.5)


def batch_tensors(data: dict, idx: np.ndarray, rng: np.random.Generator | None = None) -> dict[str, torch.Tensor]:
    """Network inputs and labels for samples `idx`; with `rng`, the cameras are photometrically augmented."""
    cams, bev, meas = map(torch.from_numpy, normalise(data["cameras"][idx], data["bev"][idx], data["meas"][idx]))
    if rng is not None:
        cams = augment(cams, rng)
    return {
        "cams": cams,
        "bev": bev,
        "meas": meas,
        "waypoints": torch.from_numpy(data["waypoints"][idx]).float(),
        "path": torch.from_numpy(data["path"][idx]).float(),
        "path_valid": torch.from_numpy(data["path_valid"][idx]).float(),
        "rule": torch.from_numpy(data["rule"][idx]).float(),
        "density": torch.from_numpy(data["density"][idx].astype(np.float32)),
    }


def losses(model: FuserNet, b: dict[str, torch.Tensor], out: dict[str, torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
    """L1 on waypoints and on the path (where the drive ahead gives one); with extra heads also BCE on the rule state
    and on occupancy (all cells, and again the corridor ahead), L1 on velocities. `out`: the model's output on `b`."""
    out = model(b["cams"], b["bev"], b["meas"]) if out is None else out
    res = {"waypoints": (out["waypoints"] - b["waypoints"]).abs().mean()}
    per_sample = (out["path"] - b["path"]).abs().mean(dim=(1, 2))
    res["path"] = (per_sample * b["path_valid"]).sum() / b["path_valid"].sum().clamp(min=1.0)
    if model.extra_heads:
        res["rule"] = nn.functional.binary_cross_entropy_with_logits(out["rule"], b["rule"])
        res.update(density_losses(out["density"], b["density"]))
    res["total"] = sum(res.values())
    return res


def density_losses(pred: torch.Tensor, label: torch.Tensor) -> dict[str, torch.Tensor]:
    """The density head's terms on (B, 3, 20, 20) grids: occupancy BCE (all cells, the corridor ahead, the near field)
    and velocity L1 on the occupied cells (all, and the near field's)."""
    occ, five = label[:, 0], torch.tensor(5.0)
    res = {"occupancy": nn.functional.binary_cross_entropy_with_logits(pred[:, 0], occ, pos_weight=five)}
    res["velocity"] = ((pred[:, 1:] - label[:, 1:]).abs().mean(1) * occ).sum() / occ.sum().clamp(min=1.0)
    # the cells the safety controller sweeps: a missed pedestrian there is one cell of 400 in the term above
    res["corridor"] = nn.functional.binary_cross_entropy_with_logits(corridor(pred[:, 0]), corridor(occ), pos_weight=five)
    # and the near field beside it, with the velocities there: a walker 3-6 m to the side walks into the car moving off
    near_occ = near_field(occ)
    res["near"] = nn.functional.binary_cross_entropy_with_logits(near_field(pred[:, 0]), near_occ, pos_weight=torch.tensor(NEAR_POS_WEIGHT))
    near_err = (near_field(pred[:, 1:]) - near_field(label[:, 1:])).abs().mean(1)
    res["near_velocity"] = (near_err * near_occ).sum() / near_occ.sum().clamp(min=1.0)
    return res


def train_step(model: FuserNet, opt: torch.optim.Optimizer, b: dict[str, torch.Tensor]) -> dict[str, float]:
    """One optimisation step; returns the loss terms."""
    model.train()
    opt.zero_grad(set_to_none=True)
    ls = losses(model, b)
    ls["total"].backward()
    nn.utils.clip_grad_norm_(model.parameters(), 5.0)
    opt.step()
    return {k: float(v.detach()) for k, v in ls.items()}


def density_step(model: FuserNet, opt: torch.optim.Optimizer, h: torch.Tensor, label: torch.Tensor) -> dict[str, float]:
    """One optimisation step of the density head alone, on features `h` of the frozen trunk; returns the loss terms."""
    opt.zero_grad(set_to_none=True)
    ls = density_losses(model.density(h).view(label.shape), label)
    ls["total"] = sum(ls.values())
    ls["total"].backward()
    opt.step()
    return {k: float(v.detach()) for k, v in ls.items()}


@torch.no_grad()
def fused_features(model: FuserNet, data: dict, batch: int = 512) -> np.ndarray:
    """The trunk's fused feature of every sample (eval mode, no augmentation): what a head refitted alone reads."""
    model.eval()
    feats = []
    for i in tqdm(range(0, len(data["meas"]), batch), desc="trunk features", unit="batch", leave=False):
        b = batch_tensors(data, np.arange(i, min(i + batch, len(data["meas"]))))
        feats.append(model.features(b["cams"], b["bev"], b["meas"]).numpy())
    return np.concatenate(feats)


def corridor(grid):
    """The density cells in the way ahead (0-12 m, within 3 m of the centre line) of (..., 20, 20) grids."""
    mid = grid.shape[-1] // 2
    return grid[..., :BLOCKER_REACH, mid - BLOCKER_HALF_WIDTH : mid + BLOCKER_HALF_WIDTH]


def near_field(grid):
    """The density cells 0-8 m ahead within 8 m to each side of (..., 20, 20) grids."""
    mid = grid.shape[-1] // 2
    return grid[..., :NEAR_REACH, mid - NEAR_HALF_WIDTH : mid + NEAR_HALF_WIDTH]


@torch.no_grad()
def evaluate(model: FuserNet, data: dict, idx: np.ndarray, batch: int) -> dict[str, float]:
    """Mean loss terms over `idx`; with extra heads also the recall and precision of occupied corridor and near-field cells."""
    model.eval()
    sums: dict[str, float] = {}
    hits = {"corridor": np.zeros(3), "near": np.zeros(3)}  # true positives, occupied cells, predicted cells
    for i in range(0, len(idx), batch):
        b = batch_tensors(data, idx[i : i + batch])
        out = model(b["cams"], b["bev"], b["meas"])
        ls = losses(model, b, out)
        for k, v in ls.items():
            sums[k] = sums.get(k, 0.0) + float(v) * len(idx[i : i + batch])
        if model.extra_heads:
            for name, cells in (("corridor", corridor), ("near", near_field)):
                seen, there = cells(out["density"][:, 0]) > 0.0, cells(b["density"][:, 0]) > 0.5
                hits[name] += [float((seen & there).sum()), float(there.sum()), float(seen.sum())]
    res = {k: v / max(len(idx), 1) for k, v in sums.items()}
    if model.extra_heads:
        for name, h in hits.items():
            res[f"{name}_recall"], res[f"{name}_precision"] = h[0] / max(h[1], 1.0), h[0] / max(h[2], 1.0)
    return res


def export(model: FuserNet, path: Path, card: dict) -> None:
    """Weights as float16 safetensors (a few MB) plus a JSON card of the data and settings that made them (atomic)."""
    save_weights(model, path, card, kind="agent")


@dataclass(frozen=True)
class TrainSettings:
    """One training run of `fuser` or `safety`, as its command line gives it; the weights card records it."""

    name: str = "fuser"
    extra_heads: bool = False  # safety's rule-state and object-density heads
    data: str = "data/demos"  # the demonstration shards (python -m agents.collect)
    weights: str = "agents/fuser/weights.safetensors"  # where the best weights go
    work: str = "runs/train_fuser"  # checkpoint and log; rerun to resume
    minutes: float = 50.0  # wall-clock budget (stops after the batch in progress)
    epochs: int = 40
    batch: int = 64
    lr: float = 3e-4
    seed: int = 0
    threads: int = 0  # torch threads (0: all cores)
    init: str | None = None  # start from these weights (fine-tune) instead of random ones; safety may start from fuser's
    density_only: bool = False  # refit the density head alone on the frozen trunk of `init`: every driving output stays bit-identical
    command: str = ""  # the command line that made the run, for the card


def split_episodes(data: dict, seed: int) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Training and validation sample indices, split by whole episodes (an eighth of them validate, drawn from `seed`),
    and the validation episodes."""
    episodes = np.unique(data["episode"])
    rng = np.random.default_rng(seed)
    val_eps = set(rng.choice(episodes, size=max(1, len(episodes) // 8), replace=False).tolist())
    is_val = np.isin(data["episode"], list(val_eps))
    return np.flatnonzero(~is_val), np.flatnonzero(is_val), sorted(int(e) for e in val_eps)


def weights_card(s: TrainSettings, data: dict, split: tuple, state: dict, entry: dict, init_card: dict | None) -> dict:
    """The JSON card beside exported weights: the epoch, its losses, the data and every setting that made them."""
    train_idx, val_idx, val_eps = split
    return {
        "agent": s.name,
        "command": s.command,
        "epoch": state["epoch"],
        "val_loss": entry["val"],
        "train_loss": entry["train"],
        "data": {
            "folder": str(Path(s.data)),
            "shards": data["shards"].tolist(),
            "train_samples": int(len(train_idx)),
            "val_samples": int(len(val_idx)),
            "val_episodes": val_eps,
        },
        "settings": {
            **{k: v for k, v in asdict(s).items() if k not in ("name", "command")},
            "max_epochs": s.epochs,
            "departure_weight": DEPARTURE_WEIGHT,
            "wait_weight": WAIT_WEIGHT,
            "turn_weight": TURN_WEIGHT,
            "turn_offset_m": TURN_OFFSET,
            "sharp_weight": SHARP_WEIGHT,
            "sharp_offset_m": SHARP_OFFSET,
            "blocker_weight": BLOCKER_WEIGHT if s.extra_heads else 1.0,
            "corridor_m": [BLOCKER_REACH, 2 * BLOCKER_HALF_WIDTH],
            "near_field_m": [NEAR_REACH, 2 * NEAR_HALF_WIDTH],
            "crossing_weight": CROSSING_WEIGHT if s.extra_heads else 1.0,
            "near_pos_weight": NEAR_POS_WEIGHT if s.extra_heads else None,
            "augment": None if s.density_only else AUGMENT,
        },
        "train_minutes": round(state["elapsed"] / 60, 2),
        "init": None if s.init is None else {"weights": str(s.init), "card": init_card, "val": state.get("init_val")},
    }


def epoch_line(entry: dict) -> str:
    """The printed summary of one epoch's log entry."""
    val = entry["val"]
    line = f"epoch {entry['epoch']}: train {entry['train']['total']:.4f}  val {val['total']:.4f} (waypoints {val['waypoints']:.4f})  {entry['minutes']:.1f} min"
    if "corridor_recall" in val:
        line += f"  corridor recall {val['corridor_recall']:.3f} precision {val['corridor_precision']:.3f}"
        line += f"  near recall {val['near_recall']:.3f} precision {val['near_precision']:.3f}"
    return line


def run_training(settings: TrainSettings) -> dict:
    """Train until `settings.epochs` or the time budget; resume from the work folder's checkpoint.pt when present.
    Returns the trainer's state (epochs done, the best validation loss, the log)."""
    s = settings
    if s.density_only and (s.init is None or not s.extra_heads):
        raise ValueError("density_only refits the safety network's density head on the trunk of init weights")
    seed_torch(s.seed, s.threads)
    data = load_shards(Path(s.data))
    split = split_episodes(data, s.seed)
    train_idx, val_idx, _ = split
    model = FuserNet(extra_heads=s.extra_heads)
    init_card = None
    if s.init is not None:
        # heads the init weights may lack: the path decoder (older weights), the safety heads (fuser weights)
        init_card = load_weights(model, Path(s.init), s.command, new_heads=("path_", "rule.", "density."))
    opt = torch.optim.AdamW(model.density.parameters() if s.density_only else model.parameters(), lr=s.lr, weight_decay=1e-4)
    Path(s.work).mkdir(parents=True, exist_ok=True)
    checkpoint = Checkpoint(Path(s.work), model, opt)
    state = checkpoint.load({"epoch": 0, "best": np.inf, "elapsed": 0.0, "log": []})
    print(
        f"{s.name}: {len(train_idx)} training and {len(val_idx)} validation samples from {len(np.unique(data['episode']))} episodes; "
        f"{sum(p.numel() for p in model.parameters())} parameters"
    )
    if s.init is not None and not checkpoint.resumed:  # the baseline a fine-tune must beat, on the same validation samples
        state["init_val"] = evaluate(model, data, val_idx, 256)
        print("init weights: val " + "  ".join(f"{k} {v:.4f}" for k, v in state["init_val"].items()))
    budget = Budget(s.minutes, spent=state["elapsed"], lookahead=False)  # an epoch stops mid-way once the budget is spent
    feats = torch.from_numpy(fused_features(model, data)) if s.density_only else None
    weights_p = sample_weights(data, blockers=s.extra_heads)[train_idx]
    weights_p /= weights_p.sum()

    def epoch(k: int) -> dict:
        epoch_rng = np.random.default_rng([s.seed, k])
        perm = epoch_rng.choice(train_idx, size=len(train_idx), p=weights_p)
        sums, n = {}, 0
        bar = Batches(range(0, len(perm) - s.batch + 1, s.batch), f"{s.name} epoch {k + 1}", budget=budget)
        for i in bar:
            idx = perm[i : i + s.batch]
            if feats is None:
                ls = train_step(model, opt, batch_tensors(data, idx, epoch_rng))
            else:
                ls = density_step(model, opt, feats[idx], torch.from_numpy(data["density"][idx].astype(np.float32)))
            for key, v in ls.items():
                sums[key] = sums.get(key, 0.0) + v
            n += 1
            bar.show(loss=f"{ls['total']:.3f}")
        val = evaluate(model, data, val_idx, 256)
        return {"minutes": round(budget.elapsed() / 60, 2), "train": {key: v / max(n, 1) for key, v in sums.items()}, "val": val}

    return train_loop(
        state,
        checkpoint,
        epochs=s.epochs,
        budget=budget,
        epoch=epoch,
        score=lambda entry: entry["val"]["total"],
        better=operator.lt,
        export=lambda state, entry: export(model, Path(s.weights), weights_card(s, data, split, state, entry, init_card)),
        describe=epoch_line,
    )
