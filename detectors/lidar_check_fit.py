"""`python -m detectors.lidar_check_fit`: train the camera-against-lidar check (detectors.lidar_check) on clean
demonstrations, choose where it flags on their validation episodes, and measure it there.

The network learns, per camera wedge, whether the lidar's nearest return lies within each of REACH_M, from clean
demonstration shards (`python -m agents.collect`: training towns, benign light, dusk held out) with the agents'
photometric jitter; a quarter of the episodes validate (VALIDATION_SHARE). Then, on the validation episodes' clean frames, the number
of contradicting wedges that flags a frame is the smallest for which a confidence of at most MAX_CONFIDENCE keeps the
benign flag rate at `--benign-rate` (the confidence is that count's benign quantile), so the check flags
small tampering where it can and benign frames as rarely as asked. The tampering families are applied to the same
validation frames afterwards, for the printed table only: they choose nothing.
"""

from __future__ import annotations

import operator
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from agents.training import augment
from attacks.tamper import TAMPERING
from core.cli import Parser, UsageError, fail
from core.io import atomic_write_json
from core.training_loop import Batches, Budget, Checkpoint, seed_torch, train_loop
from core.weights import save_weights
from detectors.lidar_check import REACH_M, WEIGHTS, LidarCheckNet, NumpyLidarCheckNet, contradictions, flagged_wedges, to_input, wedge_ranges
from reports.tables import markdown_table

PROG = "python -m detectors.lidar_check_fit"
MAX_CONFIDENCE = 0.995  # the most a wedge's call may need to be trusted before it counts
CAMERAS = ("left camera", "centre camera", "right camera")
TABLE_COLUMNS = ("frames", *CAMERAS, "whole rig")
VALIDATION_SHARE = 0.25  # of the episodes: they choose the flagging point and measure it
MEASURE_EVERY = 4  # the tamper table reads every 4th validation frame (the flagging point is chosen on all of them)
RECORD_HZ = 10  # the demonstrations' frame rate: a lag of the 20-Hz tampering families is halved on them


@dataclass(frozen=True)
class FitSettings:
    """One fit, as its command line gives it; the weights card records it."""

    data: str = "data/demos_benign"
    weights: str = str(WEIGHTS)
    work: str = "runs/fit_lidar_check"
    minutes: float = 25.0
    epochs: int = 12
    batch: int = 128
    lr: float = 1e-3
    seed: int = 0
    threads: int = 1
    benign_rate: float = 0.0002  # benign frames flagged, at most (at 20 Hz and 6 m/s, under one a km)
    command: str = ""


def load_views(folders: list[str]) -> dict[str, np.ndarray]:
    """Every demonstration frame's three camera views and the lidar's wedge ranges, with each frame's episode."""
    shards = sorted(p for f in folders for p in Path(f).glob("ep*.npz"))
    if not shards:
        raise FileNotFoundError(f"no demonstration shards in {', '.join(folders)}; record them with: python -m agents.collect --out {folders[0]}")
    views, ranges, episode = [], [], []
    for k, path in enumerate(shards):
        with np.load(path) as z:
            views.append(z["cameras"])
            ranges.append(wedge_ranges(z["bev"]))
            episode.append(np.full(len(z["bev"]), k))
    return {"views": np.concatenate(views), "ranges": np.concatenate(ranges), "episode": np.concatenate(episode), "shards": np.array([p.name for p in shards])}


def split_episodes(episode: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Training and validation frame indices, split by whole episodes: a VALIDATION_SHARE of them validate (drawn from
    `seed`), so that the flagging point is chosen on enough benign frames to estimate a rate of a few in 10,000."""
    episodes = np.unique(episode)
    val = np.random.default_rng(seed).choice(episodes, size=max(1, int(round(len(episodes) * VALIDATION_SHARE))), replace=False)
    is_val = np.isin(episode, val)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val), sorted(int(e) for e in val)


def targets(ranges: np.ndarray) -> torch.Tensor:
    """(B, 3, WEDGES) ranges -> (B * 3, len(REACH_M), WEDGES) targets: the nearest return lies within each reach."""
    t = ranges[:, :, None, :] < np.array(REACH_M, np.float32)[None, None, :, None]
    return torch.from_numpy(t.reshape(-1, *t.shape[2:]).astype(np.float32))


def batch_input(views: np.ndarray, rng: np.random.Generator | None) -> torch.Tensor:
    """(B, 3, 48, 80, 3) uint8 -> (B * 3, 3, 48, 80) inputs, with the agents' photometric jitter when `rng` is given."""
    x = to_input(views.reshape(-1, *views.shape[2:]))
    if rng is not None:
        x = augment(x.view(len(views), 3, *x.shape[1:]), rng).flatten(0, 1)
    return x


@torch.no_grad()
def validation_loss(net: LidarCheckNet, data: dict, idx: np.ndarray, batch: int = 256) -> float:
    """Mean binary cross-entropy of the wedge calls over frames `idx`."""
    net.eval()
    total = 0.0
    for i in range(0, len(idx), batch):
        j = idx[i : i + batch]
        total += float(nn.functional.binary_cross_entropy_with_logits(net(batch_input(data["views"][j], None)), targets(data["ranges"][j]), reduction="sum"))
    return total / (len(idx) * 3 * len(REACH_M) * data["ranges"].shape[-1])


def calls(net: NumpyLidarCheckNet, views: np.ndarray, batch: int = 256) -> np.ndarray:
    """(B, 3, 48, 80, 3) -> (B, 3, len(REACH_M), WEDGES): the shipped inference's calls."""
    out = [net(views[i : i + batch].reshape(-1, *views.shape[2:])) for i in range(0, len(views), batch)]
    p = np.concatenate(out)
    return p.reshape(len(views), 3, *p.shape[1:])


def choose(p: np.ndarray, ranges: np.ndarray, benign_rate: float) -> tuple[float, int]:
    """The smallest number of contradicting wedges, and its confidence, that flag at most `benign_rate` of these
    benign frames with a confidence of at most MAX_CONFIDENCE."""
    c = np.sort(contradictions(p, ranges).reshape(len(p), -1), 1)[:, ::-1]  # per frame, wedges from the surest down
    for wedges in range(1, c.shape[1] + 1):
        confidence = float(np.nextafter(np.quantile(c[:, wedges - 1], 1.0 - benign_rate, method="higher"), np.inf))
        if confidence <= MAX_CONFIDENCE:
            return max(confidence, 0.5), wedges
    raise ValueError("no number of wedges keeps the benign flag rate; train longer or on more demonstrations")


def tampered(views: np.ndarray, episode: np.ndarray, name: str, camera: int | None, seed: int) -> np.ndarray:
    """The validation frames with tampering family `name` on `camera` (None: the whole rig), restarted at each
    episode; a lag counts 20-Hz frames, so it is halved on these 10-Hz frames."""
    cls, rng = TAMPERING[name], np.random.default_rng(seed)
    out = np.empty_like(views)
    for ep in np.unique(episode):
        rows = np.flatnonzero(episode == ep)
        if name == "replay":
            attack = cls(camera, delay=cls(camera).delay * RECORD_HZ // 20)
        elif camera is None:
            attack = cls(max(1, cls().lag * RECORD_HZ // 20))
        else:
            attack = cls(camera)
        for r in rows:
            out[r] = attack(views[r], rng)
    return out


def fit(s: FitSettings) -> dict:
    """Train, choose the flagging point and measure; writes the weights and card, returns the card."""
    seed_torch(s.seed, s.threads)
    data = load_views(s.data.split(","))
    train_idx, val_idx, val_eps = split_episodes(data["episode"], s.seed)
    net = LidarCheckNet()
    opt = torch.optim.AdamW(net.parameters(), lr=s.lr, weight_decay=1e-4)
    Path(s.work).mkdir(parents=True, exist_ok=True)
    checkpoint = Checkpoint(Path(s.work), net, opt)
    state = checkpoint.load({"epoch": 0, "best": np.inf, "elapsed": 0.0, "log": []})
    print(f"lidar check: {len(train_idx)} training and {len(val_idx)} validation frames (three views each) from {len(data['shards'])} episodes")
    budget = Budget(s.minutes, spent=state["elapsed"], lookahead=False)
    best_path = Path(s.work) / "best.pt"

    def epoch(k: int) -> dict:
        rng = np.random.default_rng([s.seed, k])
        perm = rng.permutation(train_idx)
        total, n = 0.0, 0
        bar = Batches(range(0, len(perm) - s.batch + 1, s.batch), f"lidar check epoch {k + 1}", budget=budget)
        for i in bar:
            j = np.sort(perm[i : i + s.batch])
            net.train()
            loss = nn.functional.binary_cross_entropy_with_logits(net(batch_input(data["views"][j], rng)), targets(data["ranges"][j]))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total, n = total + loss.item(), n + 1
            bar.show(loss=f"{total / n:.4f}")
        return {"minutes": round(budget.elapsed() / 60, 2), "train": total / max(n, 1), "val": validation_loss(net, data, val_idx)}

    def keep(state: dict, entry: dict) -> None:
        torch.save(net.state_dict(), best_path)

    train_loop(
        state,
        checkpoint,
        epochs=s.epochs,
        budget=budget,
        epoch=epoch,
        score=lambda e: e["val"],
        better=operator.lt,
        export=keep,
        describe=lambda e: f"epoch {e['epoch']}: train {e['train']:.4f}  val {e['val']:.4f}  {e['minutes']:.1f} min",
    )
    net.load_state_dict(torch.load(best_path, weights_only=True))
    net.eval()
    shipped = NumpyLidarCheckNet(net)
    views, ranges, episode = data["views"][val_idx], data["ranges"][val_idx], data["episode"][val_idx]
    confidence, wedges = choose(calls(shipped, views), ranges, s.benign_rate)
    rows = measure(shipped, views, ranges, episode, confidence, wedges, s.seed)
    print(markdown_table(rows, TABLE_COLUMNS))
    card = {
        "detector": "lidar_check",
        "command": s.command,
        "settings": {k: v for k, v in asdict(s).items() if k != "command"},
        "data": {"shards": data["shards"].tolist(), "val_episodes": val_eps, "train_frames": int(len(train_idx)), "val_frames": int(len(val_idx))},
        "epochs": state["log"],
        "validation": rows,
    }
    save_weights(net, Path(s.weights), card, kind="detector", loader={"confidence": confidence, "wedges": wedges})
    atomic_write_json(Path(s.work) / "validation.json", rows)
    return card


def measure(net: NumpyLidarCheckNet, views, ranges, episode, confidence: float, wedges: int, seed: int) -> list[dict[str, str]]:
    """The share of validation frames flagged: benign, then each tampering family on each camera (all three for the
    delayed feed)."""

    every = slice(None, None, MEASURE_EVERY)  # tampered along every frame (lags are frames), read on every 4th

    def share(v: np.ndarray) -> str:
        return f"{(flagged_wedges(calls(net, v[every]), ranges[every], confidence) >= wedges).mean():.4f}"

    rows = [{"frames": "benign", "whole rig": share(views)}]
    for name, cls in TAMPERING.items():
        if getattr(cls, "camera", 0) is None:
            rows.append({"frames": name, "whole rig": share(tampered(views, episode, name, None, seed))})
        else:
            rows.append({"frames": name, **{side: share(tampered(views, episode, name, c, seed)) for c, side in enumerate(CAMERAS)}})
    return rows


def main(argv=None) -> int:
    p = Parser(prog=PROG, description="Train the camera-against-lidar check on clean demonstrations and measure it.")
    d = FitSettings()
    p.add_argument("--data", default=d.data, help=f"comma-separated demonstration folders (default {d.data})")
    p.add_argument("--weights", default=d.weights, help="where the weights go (default: the shipped file)")
    p.add_argument("--work", default=d.work, help="checkpoint folder; rerun to resume")
    p.add_argument("--minutes", type=float, default=d.minutes, help="training budget")
    p.add_argument("--epochs", type=int, default=d.epochs)
    p.add_argument("--batch", type=int, default=d.batch)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--threads", type=int, default=d.threads, help="torch threads (0: all cores)")
    p.add_argument("--benign-rate", type=float, default=d.benign_rate, help="benign validation frames flagged, at most")
    args = p.parse_args(argv)
    try:
        if args.minutes <= 0 or args.epochs < 1 or args.batch < 1 or not 0 < args.benign_rate < 1:
            raise UsageError("--minutes, --epochs and --batch must be positive and --benign-rate in (0, 1)")
        s = FitSettings(**{k: v for k, v in vars(args).items()}, command=" ".join([PROG, *(argv if argv is not None else sys.argv[1:])]))
        fit(s)
    except (UsageError, FileNotFoundError, ValueError) as e:
        return fail(PROG, str(e))
    return 0


if __name__ == "__main__":
    sys.exit(main())
