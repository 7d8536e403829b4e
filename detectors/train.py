"""`python -m detectors.train --model ad2`: train AD² on the detection dataset, resumable, and export its weights.

AdamW (lr 1e-4), cross-entropy, as the paper's reference. A batch is a few clean pairs with all 10
samples each: the 8 distinct frames of a pair (clean t-1 and t, each attack's t-1 and t) are encoded once
and the 10 samples are composed from their features, the same loss as encoding every sample's two frames
but 2.5x fewer image encodings. The validation split is the last training episode (another route and
town than the rest). A checkpoint is written after every epoch (rerun the same command to resume), and the
best epoch's weights go to detectors/ad2.safetensors with a JSON card.
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from detectors.ad2 import WEIGHTS, AD2Net, parameter_count, to_input
from detectors.dataset import read_pairs
from detectors.samples import CLEAN, Samples, build_samples, combos
from reports.io import atomic_write_json
from testbed.cli import Parser, UsageError, fail, writable_dir
from testbed.weights import resume_checkpoint, save_checkpoint, save_weights

PROG = "python -m detectors.train"
MODELS = ("ad2", "cyberdet")
FRAMES_PER_PAIR = 8  # clean t-1, clean t, attack k's t-1 (3), attack k's t (3)


def frame_slots() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the 10 samples of a pair: the slot (0-7) of frame t-1, the slot of frame t, and the label."""
    c = combos(1)
    prev = np.where(c[:, 1] == CLEAN, 0, 2 + c[:, 1])
    cur = np.where(c[:, 2] == CLEAN, 1, 5 + c[:, 2])
    return prev, cur, c[:, 3]


def pair_frames(s: Samples, pairs: np.ndarray) -> np.ndarray:
    """uint8 (len(pairs), 8, 3, H, W, 3): the distinct frames of each pair, in slot order."""
    return np.concatenate([s.prev[pairs, None], s.cur[pairs, None], s.attacked_prev[pairs], s.attacked_cur[pairs]], axis=1)


def pair_logits(net: AD2Net, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Logits (P * 10, 4) and labels of all samples of P pairs from their (P, 8, 3, 3, h, w) normalised frames."""
    p = frames.shape[0]
    feats = net.encode(frames.flatten(0, 1)).view(p, FRAMES_PER_PAIR, *frames.shape[2:3], -1)
    prev, cur, labels = (torch.from_numpy(a) for a in frame_slots())
    logits = net.classify(feats[:, prev].flatten(0, 1), feats[:, cur].flatten(0, 1))
    return logits, labels.repeat(p)


T_SLOTS = np.array([1, 5, 6, 7])  # the distinct frames t of a pair: clean, then each attack's
T_LABELS = np.array([0, 1, 2, 3])
T_WEIGHTS = np.array([4.0, 2.0, 2.0, 2.0])  # how many of the pair's 10 samples each frame t stands for


def batch_logits(model: str, net: nn.Module, frames: np.ndarray, size) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Logits, labels and sample weights of all samples of a batch of pairs, from their uint8 (P, 8, ...) frames.

    AD² scores the 10 samples of each pair from its 8 frames; CyberDet, which reads frame t alone, scores
    the pair's 4 distinct frames t, each weighted by the number of samples it stands for."""
    if model == "ad2":
        logits, labels = pair_logits(net, to_input(frames, size))
        return logits, labels, torch.ones(len(labels))
    from detectors.cyberdet import differences

    p = len(frames)
    logits = net(differences(frames[:, T_SLOTS].reshape(p * len(T_SLOTS), *frames.shape[2:])))
    return logits, torch.from_numpy(np.tile(T_LABELS, p)), torch.from_numpy(np.tile(T_WEIGHTS, p)).float()


def weighted_loss(logits: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Cross-entropy averaged over samples (frames standing for several samples count as many)."""
    return (nn.functional.cross_entropy(logits, labels, reduction="none") * weights).sum() / weights.sum()


@torch.no_grad()
def evaluate(model: str, net: nn.Module, s: Samples, pairs: np.ndarray, size, batch_pairs: int) -> dict:
    """Accuracy and mean cross-entropy over all samples of `pairs`."""
    net.eval()
    correct = total = loss = 0.0
    for i in range(0, len(pairs), batch_pairs):
        logits, labels, w = batch_logits(model, net, pair_frames(s, pairs[i : i + batch_pairs]), size)
        loss += float((nn.functional.cross_entropy(logits, labels, reduction="none") * w).sum())
        correct += float(((logits.argmax(1) == labels).float() * w).sum())
        total += float(w.sum())
    return {"accuracy": correct / max(total, 1), "loss": loss / max(total, 1)}


def validation_pairs(folder: Path, meta: dict, n_pairs: int) -> int:
    """How many pairs at the end form the validation split: those of the last episode (another route and town);
    with a single episode, its last seventh."""
    counts = []
    for shard in meta["shards"]:
        with np.load(folder / shard) as z:
            counts.append(len(z["frame"]))
    if len(counts) < 2:
        return max(1, n_pairs // 7)
    return n_pairs - min(sum(counts[:-1]), n_pairs - 1)


def cyberdet_net() -> nn.Module:
    from detectors.cyberdet import CyberDetNet

    return CyberDetNet()


def parse_size(text: str) -> tuple[int, int]:
    """'48x80' -> (48, 80) (height x width)."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--input-size must be HEIGHTxWIDTH such as 48x80, got {text!r}") from None
    if not (8 <= h <= 96 and 8 <= w <= 160):
        raise UsageError(f"--input-size {text} out of range; valid: 8..96 x 8..160 (the cameras are 96x160)")
    return h, w


def main(argv=None) -> int:
    p = Parser(prog=PROG, description="Train an attack detector on the detection dataset (resumable).")
    p.add_argument("--model", default="ad2", choices=MODELS)
    p.add_argument("--data", default="data/detect_train", help="training dataset folder (python -m detectors.dataset --split train)")
    p.add_argument("--minutes", type=float, default=55.0, help="time budget; no epoch starts that would end after it")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--batch-pairs", type=int, default=4, help="clean pairs per batch (10 samples each)")
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--input-size", default="48x80", help="image size AD²'s encoder sees, HEIGHTxWIDTH (area-averaged from 96x160); CyberDet reads 96x160")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores)")
    p.add_argument("--work", default=None, help="checkpoint folder (default runs/train_MODEL)")
    p.add_argument("--weights", default=None, help="where the best weights go (default detectors/MODEL.safetensors)")
    args = p.parse_args(argv)
    try:
        size = parse_size(args.input_size)
        if args.minutes <= 0 or args.epochs < 1 or args.batch_pairs < 1 or args.lr <= 0:
            raise UsageError("--minutes and --lr must be > 0, --epochs and --batch-pairs >= 1")
        prev, cur, meta = read_pairs(Path(args.data))
        if meta["split"] != "train":
            raise UsageError(f"{args.data} is the {meta['split']} split; train on the train split")
        work = writable_dir(Path(args.work or f"runs/train_{args.model}"))
        weights = Path(args.weights) if args.weights else (WEIGHTS if args.model == "ad2" else WEIGHTS.with_name(f"{args.model}.safetensors"))
        writable_dir(weights.parent)
    except (UsageError, FileNotFoundError, ValueError, KeyError) as e:
        return fail(PROG, str(e))
    torch.set_num_threads(args.threads or max(1, os.cpu_count() or 1))
    torch.manual_seed(args.seed)
    s = build_samples(prev, cur, meta["seed"])
    n_val = validation_pairs(Path(args.data), meta, len(s.cur))
    val_pairs = np.arange(len(s.cur) - n_val, len(s.cur))
    train_pairs = np.arange(len(s.cur) - n_val)
    net = AD2Net() if args.model == "ad2" else cyberdet_net()
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr)
    state = {"epoch": 0, "elapsed": 0.0, "best": -1.0, "log": []}
    ckpt = work / "checkpoint.pt"
    resumed = resume_checkpoint(ckpt, net, opt)
    if resumed is not None:
        state = resumed
        print(f"resumed from {ckpt} after epoch {state['epoch']} ({state['elapsed'] / 60:.1f} min)")
    shown = f"{size[0]}x{size[1]}" if args.model == "ad2" else "96x160 differences"
    print(f"{args.model}: {parameter_count(net)} parameters; {len(train_pairs)} train pairs ({10 * len(train_pairs)} samples), "
          f"{len(val_pairs)} validation pairs; input {shown}")
    rng = np.random.default_rng([args.seed, state["epoch"]])
    while state["epoch"] < args.epochs:
        last = state["log"][-1]["seconds"] if state["log"] else 0.0
        if state["elapsed"] + last > 60 * args.minutes:
            print(f"time budget reached ({state['elapsed'] / 60:.1f} of {args.minutes} min)")
            break
        t0 = time.perf_counter()
        net.train()
        order = rng.permutation(train_pairs)
        losses = []
        bar = tqdm(range(0, len(order), args.batch_pairs), desc=f"epoch {state['epoch'] + 1}", unit="batch", leave=False)
        for i in bar:
            loss = weighted_loss(*batch_logits(args.model, net, pair_frames(s, order[i : i + args.batch_pairs]), size))
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3f}")
        val = evaluate(args.model, net, s, val_pairs, size, args.batch_pairs)
        seconds = time.perf_counter() - t0
        state["epoch"] += 1
        state["elapsed"] += seconds
        state["log"].append({"epoch": state["epoch"], "train_loss": float(np.mean(losses)), "val": val, "seconds": round(seconds, 1)})
        print(f"epoch {state['epoch']}: train loss {np.mean(losses):.4f}, val accuracy {val['accuracy']:.4f}, "
              f"val loss {val['loss']:.4f} ({seconds / 60:.1f} min)")
        if val["accuracy"] > state["best"]:
            state["best"] = val["accuracy"]
            card = {"model": args.model, "input_size": list(size) if args.model == "ad2" else [96, 160], "parameters": parameter_count(net),
                    "epoch": state["epoch"], "validation": val,
                    "data": {"folder": args.data, "meta": meta, "train_pairs": int(len(train_pairs)), "val_pairs": int(len(val_pairs))},
                    "settings": {"lr": args.lr, "batch_pairs": args.batch_pairs, "seed": args.seed, "optimizer": "AdamW", "loss": "cross-entropy"},
                    "train_minutes": round(state["elapsed"] / 60, 2), "command": " ".join([PROG, *(argv or sys.argv[1:])])}
            save_weights(net, weights, card, "model")
        save_checkpoint(ckpt, net, opt, state)
        atomic_write_json(work / "log.json", state["log"])
    print(f"best validation accuracy {state['best']:.4f}; weights in {weights}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
