"""`python -m detectors.train --model ad2`: train AD² on the detection dataset, resumable, and export its weights.

AdamW (lr 1e-4, cosine decay over the epochs), cross-entropy, batches of 32 samples drawn at random over all pairs, as the paper's
reference. Samples of one clean pair are not batched together on purpose: in a batch holding a scene's
clean frame beside its attacked copies, BatchNorm's batch statistics carry the clean reference, and the
network learns to compare against it; it then fails in eval mode, where no such reference exists (measured:
validation accuracy 0.97 with batch statistics, 0.66 with running statistics, benign frames called SNAL).
The validation split is the last training episode (a route no other
episode drives) of each dataset folder. A checkpoint is written after every epoch (rerun the same command to resume),
and the best epoch's weights go to detectors/ad2.safetensors with a JSON card.

`--outliers` adds outlier exposure (detectors.outliers): frames that are none of the known attacks are labelled
"not benign" without naming an attack, with the loss -log(1 - p_benign), so the benign class learns to reject
what it has not seen while the four-way head still names the known attacks. With it, every clean pair first
passes through a random camera gain and mild pixel noise (benign variation), before any attack, as in the car.
`--init` starts from trained weights (fine-tuning), recorded in the card with their digest.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from attacks.snal import SNAL
from core.cli import Parser, UsageError, fail, writable_dir
from core.training_loop import Batches, Budget, Checkpoint, seed_torch, train_loop
from core.weights import file_digest, load_weights, save_weights
from detectors import DetectorLoadError
from detectors.ad2 import WEIGHTS, AD2Net, parameter_count, to_input
from detectors.cyberdet import ORDER as CYBERDET_ORDER
from detectors.dataset import read_pairs
from detectors.outliers import Corruption
from detectors.samples import OTHER, Samples, attacks_for_pair, build_samples
from sim.contracts import DETECTOR_LABELS
from sim.sensors import sensor_effects
from worlds.lighting import HELD_OUT

PROG = "python -m detectors.train"
PRECISE_BN_BATCHES = 60  # random training batches that set the BatchNorm statistics after each epoch
MODELS = ("ad2", "cyberdet")
JITTER_EXPOSURE = (0.7, 1.35)  # camera gains of the benign variation (--outliers)
JITTER_NOISE = 3.0  # the largest pixel-noise standard deviation of the benign variation


def batch_logits(model: str, net: nn.Module, s: Samples, idx: np.ndarray, size) -> tuple[torch.Tensor, torch.Tensor]:
    """Logits and labels of the samples `idx`: AD² reads frames t-1 and t, CyberDet frame t alone."""
    prev, cur = s.frames(idx)
    labels = torch.from_numpy(s.labels[idx])
    if model == "ad2":
        return net(to_input(prev, size), to_input(cur, size)), labels
    from detectors.cyberdet import differences

    return net(differences(cur)), labels


def detection_loss(logits: torch.Tensor, labels: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """Cross-entropy on the four known classes; on an OTHER sample (outlier exposure) -log(1 - p_benign), which
    asks only that the frame is not benign, whichever attack class takes its probability."""
    known = labels < OTHER
    losses = torch.zeros(len(labels), dtype=logits.dtype)
    if known.any():
        losses[known] = nn.functional.cross_entropy(logits[known], labels[known], reduction="none")
    if (~known).any():
        other = logits[~known]
        losses[~known] = torch.logsumexp(other, 1) - torch.logsumexp(other[:, 1:], 1)
    return losses.sum() if reduction == "sum" else losses.mean()


def evaluate(model: str, net: nn.Module, s: Samples, idx: np.ndarray, *, size, batch: int) -> dict:
    """Accuracy and per-class recall over the samples `idx` of the four known classes, the mean loss over all,
    and with outlier exposure the share of OTHER samples called not benign (eval mode: running BN statistics)."""
    net.eval()
    loss = 0.0
    hits, counts = np.zeros(len(DETECTOR_LABELS) + 1), np.zeros(len(DETECTOR_LABELS) + 1)
    with torch.no_grad():
        for i in range(0, len(idx), batch):
            logits, labels = batch_logits(model, net, s, idx[i : i + batch], size)
            loss += float(detection_loss(logits, labels, reduction="sum"))
            pred = logits.argmax(1)
            right = torch.where(labels < OTHER, pred == labels, pred != 0)  # OTHER: any attack class is right
            np.add.at(hits, labels.numpy(), right.numpy())
            np.add.at(counts, labels.numpy(), 1)
    known = max(counts[:OTHER].sum(), 1)
    out = {
        "accuracy": float(hits[:OTHER].sum() / known),
        "loss": loss / max(counts.sum(), 1),
        "recall": {c: round(float(h / max(n, 1)), 4) for c, h, n in zip(DETECTOR_LABELS, hits, counts)},
    }
    if counts[OTHER]:
        out["outliers_flagged"] = round(float(hits[OTHER] / counts[OTHER]), 4)
    return out


def jitter(prev: np.ndarray, cur: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Benign camera variation on every clean pair: one gain per pair, drawn from JITTER_EXPOSURE, and on half of
    the pairs pixel noise up to JITTER_NOISE, the same for frames t-1 and t (deterministic from `seed`)."""
    prev, cur = prev.copy(), cur.copy()
    for i in range(len(cur)):
        rng = np.random.default_rng([seed, i, 0x717])
        gain, sigma = rng.uniform(*JITTER_EXPOSURE), (rng.uniform(0, JITTER_NOISE) if rng.random() < 0.5 else 0.0)
        prev[i] = sensor_effects(prev[i], gain, sigma, rng)
        cur[i] = sensor_effects(cur[i], gain, sigma, rng)
    return prev, cur


def read_training_folders(folders: list[Path]) -> tuple[np.ndarray, np.ndarray, list[dict], np.ndarray]:
    """The clean pairs of one or more training folders, concatenated, their metas, and a mask of validation pairs
    (each folder's last episode); UsageError on a test split or on the held-out lighting."""
    prevs, curs, metas, val = [], [], [], []
    for folder in folders:
        prev, cur, meta = read_pairs(folder)
        if meta["split"] != "train":
            raise UsageError(f"{folder} is the {meta['split']} split; train on the train split")
        if meta.get("lighting", "noon") == HELD_OUT:
            raise UsageError(f"{folder} was recorded under {HELD_OUT} light, which is held out of all training (it measures false alarms)")
        n_val = validation_pairs(folder, meta, len(cur))
        prevs.append(prev)
        curs.append(cur)
        metas.append(meta)
        val.append(np.arange(len(cur)) >= len(cur) - n_val)
    return np.concatenate(prevs), np.concatenate(curs), metas, np.concatenate(val)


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
    """A fresh CyberDet network (imported here so training AD² alone does not load it)."""
    from detectors.cyberdet import CyberDetNet

    return CyberDetNet()


def precise_bn(
    model: str, net: nn.Module, s: Samples, idx: np.ndarray, *, size, batch: int, rng: np.random.Generator, batches: int = PRECISE_BN_BATCHES
) -> None:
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


def parse(argv) -> argparse.Namespace:
    """The command line (one line and exit 2 on a malformed one)."""
    p = Parser(prog=PROG, description="Train an attack detector on the detection dataset (resumable).")
    p.add_argument("--model", default="ad2", choices=MODELS)
    p.add_argument("--data", default="data/detect_train", help="training dataset folder(s), comma-separated (python -m detectors.dataset --split train)")
    p.add_argument("--outliers", action="store_true", help="outlier exposure and benign camera variation (an open-set detector)")
    p.add_argument("--init", default=None, help="start from these trained weights (fine-tuning; AD² only)")
    p.add_argument("--minutes", type=float, default=55.0, help="time budget; no epoch starts that would end after it")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--batch", type=int, default=32, help="samples per batch, drawn at random over the pairs (the paper's 32)")
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--input-size", default="48x80", help="image size AD²'s encoder sees, HEIGHTxWIDTH (area-averaged from 96x160); CyberDet reads 96x160")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores)")
    p.add_argument("--work", default=None, help="checkpoint folder (default runs/train_MODEL)")
    p.add_argument("--weights", default=None, help="where the best weights go (default detectors/MODEL.safetensors)")
    return p.parse_args(argv)


@dataclass(frozen=True)
class Run:
    """A validated training run: the input size, the data, and where the checkpoint and the weights go."""

    size: tuple[int, int]
    folders: list[Path]
    pairs: tuple[np.ndarray, np.ndarray, list[dict], np.ndarray]  # read_training_folders' clean pairs, metas, validation mask
    work: Path
    weights: Path


def validate(args: argparse.Namespace) -> Run:
    """The command line checked and its data read (UsageError with the reason), its output folders made writable."""
    size = parse_size(args.input_size)
    if args.minutes <= 0 or args.epochs < 1 or args.batch < 1 or args.lr <= 0:
        raise UsageError("--minutes and --lr must be > 0, --epochs and --batch >= 1")
    folders = [Path(f.strip()) for f in args.data.split(",") if f.strip()]
    if not folders:
        raise UsageError("--data names no folder")
    pairs = read_training_folders(folders)
    if args.init and args.model != "ad2":
        raise UsageError("--init fine-tunes AD² only")
    work = writable_dir(Path(args.work or f"runs/train_{args.model}"))
    weights = Path(args.weights) if args.weights else (WEIGHTS if args.model == "ad2" else WEIGHTS.with_name(f"{args.model}.safetensors"))
    writable_dir(weights.parent)
    return Run(size, folders, pairs, work, weights)


def training_samples(args: argparse.Namespace, prev: np.ndarray, cur: np.ndarray, seed: int) -> Samples:
    """The samples of the clean pairs: the known attacks, and with --outliers benign camera variation first and
    corruptions labelled OTHER."""
    if not args.outliers:
        return build_samples(prev, cur, seed)
    prev, cur = jitter(prev, cur, seed)
    bank = SNAL().bank
    return build_samples(prev, cur, seed, attack_fn=lambda i: [*attacks_for_pair(i, bank), Corruption()], labels=(1, 2, 3, OTHER))


def network(args: argparse.Namespace) -> tuple[nn.Module, dict | None]:
    """A fresh network, or with --init one loaded from trained weights, and the card's record of those weights."""
    net = AD2Net() if args.model == "ad2" else cyberdet_net()
    if not args.init:
        return net, None
    load_weights(net, Path(args.init), "python -m detectors.train --model ad2", error=DetectorLoadError)
    return net, {"weights": args.init, "sha256": file_digest(Path(args.init))}


def weights_card(args: argparse.Namespace, command: str, net: nn.Module, state: dict, entry: dict, data: dict, init: dict | None) -> dict:
    """The JSON card beside the exported weights: the epoch's validation, the data and the settings."""
    return {
        "model": args.model,
        "parameters": parameter_count(net),
        "epoch": state["epoch"],
        "validation": entry["val"],
        "data": data,
        "outlier_exposure": args.outliers,
        "init": init,
        "settings": {
            "lr": args.lr,
            "schedule": f"cosine over {args.epochs} epochs",
            "batch": args.batch,
            "seed": args.seed,
            "optimizer": "AdamW",
            "loss": "cross-entropy" + (", -log(1 - p_benign) on outliers" if args.outliers else ""),
        },
        "train_minutes": round(state["elapsed"] / 60, 2),
        "command": command,
    }


def epoch_line(entry: dict) -> str:
    """The printed summary of one epoch's log entry."""
    val = entry["val"]
    recall = ", ".join(f"{c} {r:.3f}" for c, r in val["recall"].items())
    if "outliers_flagged" in val:
        recall += f", outliers flagged {val['outliers_flagged']:.3f}"
    return (
        f"epoch {entry['epoch']}: train loss {entry['train_loss']:.4f}, val accuracy {val['accuracy']:.4f}, "
        f"val loss {val['loss']:.4f}, val recall {recall} ({entry['seconds'] / 60:.1f} min)"
    )


def train(args: argparse.Namespace, run: Run, net: nn.Module, s: Samples, in_val_pair: np.ndarray, export) -> dict:
    """Train `net` on the samples until --epochs or the budget, resuming from the work folder; `export(state, entry)`
    writes the best epoch's weights. Returns the trainer's state."""
    in_val = in_val_pair[s.combos[:, 0]]
    train_idx, val_idx = np.flatnonzero(~in_val), np.flatnonzero(in_val)
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr)
    checkpoint = Checkpoint(run.work, net, opt)
    state = checkpoint.load({"epoch": 0, "elapsed": 0.0, "best": -1.0, "log": []})
    rng = np.random.default_rng([args.seed, state["epoch"]])  # one stream over the epochs of this process

    def epoch(k: int) -> dict:
        for group in opt.param_groups:
            group["lr"] = cosine_lr(args.lr, k, args.epochs)
        net.train()
        order = rng.permutation(train_idx)
        losses = []
        bar = Batches(range(0, len(order), args.batch), f"epoch {k + 1}")
        for i in bar:
            loss = detection_loss(*batch_logits(args.model, net, s, order[i : i + args.batch], run.size))
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
            bar.show(loss=f"{np.mean(losses[-20:]):.3f}")
        precise_bn(args.model, net, s, train_idx, size=run.size, batch=args.batch, rng=np.random.default_rng([args.seed, k, 1]))
        return {"train_loss": float(np.mean(losses)), "val": evaluate(args.model, net, s, val_idx, size=run.size, batch=args.batch)}

    budget = Budget(args.minutes, spent=state["elapsed"])
    return train_loop(
        state, checkpoint, epochs=args.epochs, budget=budget, epoch=epoch, score=lambda e: e["val"]["accuracy"], export=export, describe=epoch_line
    )


def main(argv=None) -> int:
    """Parse and validate the command line, read the data, train, and report where the best weights went."""
    args = parse(argv)
    try:
        run = validate(args)
    except (UsageError, FileNotFoundError, ValueError, KeyError) as e:
        return fail(PROG, str(e))
    prev, cur, metas, in_val_pair = run.pairs
    seed_torch(args.seed, args.threads)
    s = training_samples(args, prev, cur, metas[0]["seed"])
    try:
        net, init = network(args)
    except DetectorLoadError as e:
        return fail(PROG, str(e))
    n_val = int(in_val_pair.sum())
    n_train = len(s.cur) - n_val
    shown = f"{run.size[0]}x{run.size[1]}" if args.model == "ad2" else "96x160 differences"
    per_pair = len(s.combos) // len(s.cur)
    print(f"{args.model}: {parameter_count(net)} parameters; {n_train} train pairs ({per_pair * n_train} samples), {n_val} validation pairs; input {shown}")
    meta = metas[0] if len(metas) == 1 else {"folders": [str(f) for f in run.folders], "metas": metas}
    data = {"folder": args.data, "meta": meta, "train_pairs": int(n_train), "val_pairs": int(n_val)}
    command = " ".join([PROG, *(argv or sys.argv[1:])])
    loader = {"input_size": list(run.size)} if args.model == "ad2" else {"order": CYBERDET_ORDER}  # what the plugin reads back, in the file

    def export(state: dict, entry: dict) -> None:
        save_weights(net, run.weights, weights_card(args, command, net, state, entry, data, init), kind="model", loader=loader)

    state = train(args, run, net, s, in_val_pair, export)
    print(f"best validation accuracy {state['best']:.4f}; weights in {run.weights}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
