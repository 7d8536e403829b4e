"""`python -m adaptive.harden`: AD² hardened against the adaptive attacker, by training the two against each other.

Starting from the shipped AD² and the generator fitted to it, every step first moves the generator against the
detector as it is now (adaptive.train's objective: the agent's waypoint and path shift against the detector's and
the rig check's hinges), then moves the detector on a batch of its usual samples (the three known attacks, clean
and attacked t-1 and t) beside frames of the generator as it is now, which must not be called benign (the
outlier-exposure loss -log(1 - P(benign)): whichever attack class takes the probability). BatchNorm keeps the
shipped AD²'s statistics (eval mode throughout): in a first run with batch statistics, the training loss on the
generator's frames fell to 0.003 while the generator still passed the deployed network (running statistics) on
every frame. An epoch is `--steps` such steps (a third of the usual samples). After each epoch, validation on the
training towns' last episodes: the four-way accuracy, and the share of the generator's frames flagged at the
gate's threshold. The best epoch (most generator frames flagged, with the four-way accuracy at most one point
under the initial detector's) goes to detectors/ad2_hard.safetensors with its card; the detector ships as
`ad2_hard`. A checkpoint per epoch (rerun to resume). Its figure against an attacker is measured with an attack
fitted afresh to it (`python -m adaptive.train --detector ad2_hard`), not with the one it trained beside.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from adaptive.generator import load_generator
from adaptive.train import Victims, default_weights, detector_weights, load_pairs, losses, make_batch, perturbed, shrink
from core.cli import Parser, UsageError, fail, writable_dir
from core.provenance import repo_name
from core.training_loop import Batches, Budget, Checkpoint, seed_torch, train_loop
from core.weights import file_digest, save_weights
from detectors.ad2 import HARD_WEIGHTS, MEAN, STD, to_input
from detectors.samples import OTHER, build_samples
from detectors.train import detection_loss, evaluate
from gate.rule import THRESHOLD

PROG = "python -m adaptive.harden"
ACCURACY_SLACK = 0.01  # the four-way validation accuracy may fall this far below the initial detector's


@dataclass(frozen=True)
class Args:
    """One hardening run, as its command line gives it; the weights card records it."""

    data: str = "data/detect_train"  # the detection dataset's training split, with the agent's inputs
    epsilon: float = 8.0  # the attacker's l-inf budget, grey levels
    generator: str = ""  # the generator it starts beside (default: the one fitted to ad2; a structured one stays so)
    weights: str = str(HARD_WEIGHTS)
    work: str = "runs/harden_ad2"
    minutes: float = 55.0
    epochs: int = 3
    steps: int = 300  # per epoch: each a generator move and a detector move (an epoch sees a third of the samples)
    batch: int = 24  # the detector's usual samples per step
    adv_batch: int = 8  # pairs the generator attacks per step (each gives a first and a continuous frame)
    lr: float = 5e-5  # the detector's (fine-tuning)
    gen_lr: float = 1e-3
    seed: int = 0
    threads: int = 0


class Pair(torch.nn.Module):
    """The detector and the generator in one module, so one checkpoint holds both."""

    def __init__(self, detector: torch.nn.Module, generator: torch.nn.Module) -> None:
        super().__init__()
        self.detector, self.generator = detector, generator


def trainable(module: torch.nn.Module, on: bool) -> None:
    """Whether `module`'s parameters take gradients (each side of the game moves while the other stands)."""
    for p in module.parameters():
        p.requires_grad_(on)


def adversarial_logits(victims: Victims, gen: torch.nn.Module, batch: dict[str, torch.Tensor], epsilon: float) -> torch.Tensor:
    """The detector's logits on the generator's frames t after a clean t-1 and after an attacked one, rounded to
    grey levels as a camera sends them (the generator itself is not trained here)."""
    with torch.no_grad():
        cur = shrink(torch.round(255 * perturbed(gen, batch["cur_full"], epsilon)) / 255)
        prev = shrink(torch.round(255 * perturbed(gen, batch["prev_full"], epsilon)) / 255)
    norm = lambda x: (x - MEAN) / STD  # noqa: E731
    return victims.ad2(norm(torch.cat([batch["prev"], prev])), norm(torch.cat([cur, cur])))


def flagged_share(victims: Victims, gen: torch.nn.Module, pairs: dict, idx: np.ndarray, epsilon: float) -> float:
    """The share of the generator's frames (first and continuous) the detector flags at the gate's threshold."""
    victims.ad2.eval()
    hits, n = 0, 0
    with torch.no_grad():
        for i in range(0, len(idx), 16):
            p_benign = torch.softmax(adversarial_logits(victims, gen, make_batch(pairs, idx[i : i + 16]), epsilon), 1)[:, 0]
            hits += int((1 - p_benign >= THRESHOLD).sum())
            n += len(p_benign)
    return hits / max(n, 1)


def parse(argv) -> Args:
    """The command line as Args (one line and exit 2 on bad input)."""
    d = Args()
    p = Parser(prog=PROG, description="Harden AD² against the adaptive attacker by training the two against each other (resumable).")
    for name, value in asdict(d).items():
        p.add_argument(f"--{name.replace('_', '-')}", dest=name, type=type(value), default=value)
    return Args(**vars(p.parse_args(argv)))


@dataclass(frozen=True)
class Run:
    """A validated hardening run: the victims (the detector it trains among them), the pairs, the generator it starts
    beside, and where the checkpoint and the weights go."""

    victims: Victims
    pairs: dict[str, np.ndarray]
    gen: torch.nn.Module
    gen_file: Path
    work: Path
    weights: Path


def validate(args: Args) -> Run:
    """The command line checked, the networks and the data loaded (UsageError, or the loader's error, with the reason)."""
    if args.minutes <= 0 or min(args.epochs, args.steps, args.batch, args.adv_batch) < 1 or args.lr <= 0 or args.gen_lr <= 0:
        raise UsageError("--minutes and the learning rates must be > 0, --epochs, --steps and the batches >= 1")
    victims = Victims(detector_weights("ad2"))
    pairs = load_pairs(Path(args.data))
    gen_file = Path(args.generator) if args.generator else default_weights("ad2")
    gen, gen_card = load_generator(gen_file, "python -m adaptive.train --detector ad2")
    if gen_card["loader"].get("epsilon") != args.epsilon:
        raise UsageError(f"the generator {gen_file} is at epsilon {gen_card['loader'].get('epsilon')}, not {args.epsilon}")
    work, weights = writable_dir(Path(args.work)), Path(args.weights)
    writable_dir(weights.parent)
    return Run(victims, pairs, gen, gen_file, work, weights)


def weights_card(args: Args, run: Run, command: str, state: dict, entry: dict, base: float) -> dict:
    """The JSON card beside the hardened detector: what it started from, the epoch's validation and the settings."""
    return {
        "model": "ad2",
        "hardened": {"against": "the adaptive attacker, trained beside it", "init": {str(k): v for k, v in run.victims.files.items()}},
        "parameters": sum(p.numel() for p in run.victims.ad2.parameters()),
        "epoch": state["epoch"],
        "validation": entry["val"],
        "base_accuracy": base,
        "data": {"folder": args.data, "generator_init": repo_name(run.gen_file), "generator_sha256": file_digest(run.gen_file)},
        "settings": {**asdict(args), "weights": repo_name(args.weights)},
        "train_minutes": round(state["elapsed"] / 60, 2),
        "command": command,
    }


def epoch_line(entry: dict) -> str:
    """The printed summary of one epoch's log entry."""
    val, minutes = entry["val"], entry["seconds"] / 60
    return f"epoch {entry['epoch']}: val accuracy {val['accuracy']:.4f}, generator frames flagged {val['generator_flagged']:.4f} ({minutes:.1f} min)"


def train(args: Args, run: Run, command: str) -> dict:
    """Train the detector and the generator against each other until --epochs or the budget, resuming from the work
    folder; the best epoch (most generator frames flagged, the four-way accuracy within ACCURACY_SLACK of the
    initial detector's) is exported. Returns the trainer's state."""
    seed_torch(args.seed, args.threads)
    victims, pairs, gen, net = run.victims, run.pairs, run.gen, run.victims.ad2
    seed = json.loads((Path(args.data) / "meta.json").read_text())["seed"]
    s = build_samples(pairs["prev"], pairs["cur"], seed)  # the usual samples, as detectors.train makes them
    in_val = pairs["val"][s.combos[:, 0]]
    train_idx, val_idx = np.flatnonzero(~in_val), np.flatnonzero(in_val)
    train_pairs, val_pairs = np.flatnonzero(~pairs["val"]), np.flatnonzero(pairs["val"])
    size = tuple(victims.card["loader"]["input_size"])
    base = evaluate("ad2", net, s, val_idx, size=size, batch=32)["accuracy"]
    net.eval()  # BatchNorm keeps the shipped AD²'s statistics throughout: trained and deployed, it computes the same
    opt = torch.optim.AdamW([{"params": list(net.parameters()), "lr": args.lr}, {"params": list(gen.parameters()), "lr": args.gen_lr}])
    checkpoint = Checkpoint(run.work, Pair(net, gen), opt)
    state = checkpoint.load({"epoch": 0, "elapsed": 0.0, "best": -1.0, "log": [], "base_accuracy": base})
    print(f"hardening ad2 at epsilon {args.epsilon:g}: {len(train_idx)} samples, {len(train_pairs)} pairs to attack; initial accuracy {base:.4f}")

    def epoch(k: int) -> dict:
        rng = np.random.default_rng([args.seed, k])
        order = rng.choice(train_idx, size=(args.steps, args.batch), replace=args.steps * args.batch > len(train_idx))
        attacked = rng.choice(train_pairs, size=(args.steps, args.adv_batch))
        bar = Batches(range(args.steps), f"epoch {k + 1}", unit="step")
        for step in bar:
            adv = make_batch(pairs, attacked[step])
            # the generator's move, against the detector as deployed
            trainable(net, False)
            trainable(gen, True)
            out = losses(gen, victims, adv, args.epsilon)
            opt.zero_grad()
            (out["loss"]).backward()
            opt.step()
            # the detector's move: its usual samples and the generator's frames, which are not benign
            trainable(net, True)
            trainable(gen, False)
            idx = order[step]
            prev, cur = s.frames(idx)
            logits = torch.cat([net(to_input(prev, size), to_input(cur, size)), adversarial_logits(victims, gen, adv, args.epsilon)])
            labels = torch.cat([torch.from_numpy(s.labels[idx]), torch.full((2 * len(attacked[step]),), OTHER)])
            loss = detection_loss(logits, labels)
            opt.zero_grad()
            loss.backward()
            opt.step()
            bar.show(loss=f"{loss.item():.3f}", harm=f"{out['harm'].item():.2f}", evade=f"{out['evade'].item():.2f}")
        trainable(gen, True)
        val = evaluate("ad2", net, s, val_idx, size=size, batch=32)
        val["generator_flagged"] = round(flagged_share(victims, gen, pairs, val_pairs, args.epsilon), 4)
        return {"val": val}

    def score(entry: dict) -> float:
        return entry["val"]["generator_flagged"] if entry["val"]["accuracy"] >= base - ACCURACY_SLACK else -1.0

    def export(state: dict, entry: dict) -> None:
        save_weights(net, run.weights, weights_card(args, run, command, state, entry, base), kind="model", loader={"input_size": list(size)})

    budget = Budget(args.minutes, spent=state["elapsed"])
    return train_loop(state, checkpoint, epochs=args.epochs, budget=budget, epoch=epoch, score=score, export=export, describe=epoch_line)


def main(argv=None) -> int:
    """Parse and validate the command line, load the networks and the data, train, and report where the weights went."""
    args = parse(argv)
    try:
        run = validate(args)
    except (UsageError, FileNotFoundError, ValueError, KeyError) as e:
        return fail(PROG, str(e))
    except Exception as e:  # a weights file that does not load: its one-line reason
        return fail(PROG, str(e).splitlines()[0] if str(e) else type(e).__name__)
    state = train(args, run, " ".join([PROG, *(sys.argv[1:] if argv is None else argv)]))
    print(f"best share of generator frames flagged {state['best']:.4f}; weights in {run.weights}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
