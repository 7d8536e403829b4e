"""`python -m detectors.train --model ad2`: train AD² on the detection dataset, resumable, and export its weights.

AdamW (lr 1e-4, cosine decay over the epochs), cross-entropy, batches of 32 samples drawn at random over all pairs, as the paper's
reference. Samples of one clean pair are not batched together on purpose: in a batch holding a scene's
clean frame beside its attacked copies, BatchNorm's batch statistics carry the clean reference, and the
network learns to compare against it; it then fails in eval mode, where no such reference exists (measured:
validation accuracy 0.97 with batch statistics, 0.66 with running statistics, benign frames called SNAL).
The validation split is the last training episode (a route no other
episode drives). A checkpoint is written after every epoch (rerun the same command to resume), and the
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
from detectors.cyberdet import ORDER as CYBERDET_ORDER
from detectors.dataset import read_pairs
from detectors.samples import Samples, build_samples
from reports.io import atomic_write_json
from testbed.cli import Parser, UsageError, fail, writable_dir
from testbed.contracts import DETECTOR_LABELS
from testbed.weights import resume_checkpoint, save_checkpoint, save_weights

PROG = "python -m detectors.train"
PRECISE_BN_BATCHES = 60  # random training batches that set the BatchNorm statistics after each epoch
MODELS = ("ad2", "cyberdet")


def batch_logits(model: str, net: nn.Module, s: Samples, idx: np.ndarray, size) -> tuple[torch.Tensor, torch.Tensor]:
    """Logits and labels of the samples `idx`: AD² reads frames t-1 and t, CyberDet frame t alone."""
    prev, cur = s.frames(idx)
    labels = torch.from_numpy(s.labels[idx])
    if model == "ad2":
        return net(to_input(prev, size), to_input(cur, size)), labels
    from detectors.cyberdet import differences

    return net(differences(cur)), labels


def evaluate(model: str, net: nn.Module, s: Samples, idx: np.ndarray, size, batch: int) -> dict:
    """Accuracy, mean cross-entropy and per-class recall over the samples `idx` (eval mode: running BN statistics)."""
    net.eval()
    loss = 0.0
    hits, counts = np.zeros(len(DETECTOR_LABELS)), np.zeros(len(DETECTOR_LABELS))
    with torch.no_grad():
        for i in range(0, len(idx), batch):
            logits, labels = batch_logits(model, net, s, idx[i : i + batch], size)
            loss += float(nn.functional.cross_entropy(logits, labels, reduction="sum"))
            np.add.at(hits, labels.numpy(), (logits.argmax(1) == labels).numpy())
            np.add.at(counts, labels.numpy(), 1)
    total = max(counts.sum(), 1)
    return {
        "accuracy": float(hits.sum() / total),
        "loss": loss / total,
        "recall": {c: round(float(h / max(n, 1)), 4) for c, h, n in zip(DETECTOR_LABELS, hits, counts)},
    }


def validation_pairs(folder: Path, meta: dict, n_pairs: int) -> int:
    """How many pairs at the end form the validation split: those of the last episode (a route no other episode
    drives); with a single episode, its last seventh."""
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


def precise_bn(model: str, net: nn.Module, s: Samples, idx: np.ndarray, size, batch: int, rng: np.random.Generator, batches: int = PRECISE_BN_BATCHES) -> None:
    """Recompute every BatchNorm's running statistics as a plain average over `batches` random training batches
    (PreciseBN). The moving averages lag the changing weights, and the benign / SNAL boundary is fine enough that
    the lag flips it: measured on training pairs, eval-mode accuracy 0.69 with the moving averages, 0.99 after
    this. Running statistics are unused in train mode, so training itself is unchanged."""
    norms = [m for m in net.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    momenta = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
    net.train()
    pick = rng.permutation(idx)[: batches * batch]
    with torch.no_grad():
        for i in range(0, len(pick), batch):
            batch_logits(model, net, s, pick[i : i + batch], size)
    for m, momentum in zip(norms, momenta):
        m.momentum = momentum


def cosine_lr(lr: float, epoch: int, epochs: int) -> float:
    """The learning rate of epoch `epoch` (0-based) of `epochs`: cosine decay from `lr` towards 0, so the
    fine benign / SNAL boundary settles instead of swinging from epoch to epoch (a function of the epoch
    alone, so a resumed run continues the same schedule)."""
    return lr * 0.5 * (1.0 + np.cos(np.pi * epoch / max(epochs, 1)))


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
    p.add_argument("--batch", type=int, default=32, help="samples per batch, drawn at random over the pairs (the paper's 32)")
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--input-size", default="48x80", help="image size AD²'s encoder sees, HEIGHTxWIDTH (area-averaged from 96x160); CyberDet reads 96x160")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores)")
    p.add_argument("--work", default=None, help="checkpoint folder (default runs/train_MODEL)")
    p.add_argument("--weights", default=None, help="where the best weights go (default detectors/MODEL.safetensors)")
    args = p.parse_args(argv)
    try:
        size = parse_size(args.input_size)
        if args.minutes <= 0 or args.epochs < 1 or args.batch < 1 or args.lr <= 0:
            raise UsageError("--minutes and --lr must be > 0, --epochs and --batch >= 1")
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
    n_train = len(s.cur) - n_val  # the last n_val pairs validate
    in_val = s.combos[:, 0] >= n_train
    train_idx, val_idx = np.flatnonzero(~in_val), np.flatnonzero(in_val)
    net = AD2Net() if args.model == "ad2" else cyberdet_net()
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr)
    state = {"epoch": 0, "elapsed": 0.0, "best": -1.0, "log": []}
    ckpt = work / "checkpoint.pt"
    resumed = resume_checkpoint(ckpt, net, opt)
    if resumed is not None:
        state = resumed
        print(f"resumed from {ckpt} after epoch {state['epoch']} ({state['elapsed'] / 60:.1f} min)")
    shown = f"{size[0]}x{size[1]}" if args.model == "ad2" else "96x160 differences"
    print(f"{args.model}: {parameter_count(net)} parameters; {n_train} train pairs ({10 * n_train} samples), {n_val} validation pairs; input {shown}")
    rng = np.random.default_rng([args.seed, state["epoch"]])
    while state["epoch"] < args.epochs:
        last = state["log"][-1]["seconds"] if state["log"] else 0.0
        if state["elapsed"] + last > 60 * args.minutes:
            print(f"time budget reached ({state['elapsed'] / 60:.1f} of {args.minutes} min)")
            break
        t0 = time.perf_counter()
        for group in opt.param_groups:
            group["lr"] = cosine_lr(args.lr, state["epoch"], args.epochs)
        net.train()
        order = rng.permutation(train_idx)
        losses = []
        bar = tqdm(range(0, len(order), args.batch), desc=f"epoch {state['epoch'] + 1}", unit="batch", leave=False)
        for i in bar:
            loss = nn.functional.cross_entropy(*batch_logits(args.model, net, s, order[i : i + args.batch], size))
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3f}")
        precise_bn(args.model, net, s, train_idx, size, args.batch, np.random.default_rng([args.seed, state["epoch"], 1]))
        val = evaluate(args.model, net, s, val_idx, size, args.batch)
        seconds = time.perf_counter() - t0
        state["epoch"] += 1
        state["elapsed"] += seconds
        state["log"].append({"epoch": state["epoch"], "train_loss": float(np.mean(losses)), "val": val, "seconds": round(seconds, 1)})
        recall = ", ".join(f"{c} {r:.3f}" for c, r in val["recall"].items())
        print(
            f"epoch {state['epoch']}: train loss {np.mean(losses):.4f}, val accuracy {val['accuracy']:.4f}, "
            f"val loss {val['loss']:.4f}, val recall {recall} ({seconds / 60:.1f} min)"
        )
        if val["accuracy"] > state["best"]:
            state["best"] = val["accuracy"]
            card = {
                "model": args.model,
                "parameters": parameter_count(net),
                "epoch": state["epoch"],
                "validation": val,
                "data": {"folder": args.data, "meta": meta, "train_pairs": int(n_train), "val_pairs": int(n_val)},
                "settings": {
                    "lr": args.lr,
                    "schedule": f"cosine over {args.epochs} epochs",
                    "batch": args.batch,
                    "seed": args.seed,
                    "optimizer": "AdamW",
                    "loss": "cross-entropy",
                },
                "train_minutes": round(state["elapsed"] / 60, 2),
                "command": " ".join([PROG, *(argv or sys.argv[1:])]),
            }
            loader = {"input_size": list(size)} if args.model == "ad2" else {"order": CYBERDET_ORDER}  # what the plugin reads back, in the file
            save_weights(net, weights, card, kind="model", loader=loader)
        save_checkpoint(ckpt, net, opt, state)
        atomic_write_json(work / "log.json", state["log"])
    print(f"best validation accuracy {state['best']:.4f}; weights in {weights}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
