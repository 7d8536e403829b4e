"""`python -m adaptive.train --detector ad2`: fit the adaptive attacker to the `fuser` agent and one detector.

On the detection dataset's pairs (their cameras at t-1 and t, and the agent's lidar and measurements at t), the
perturbation network learns to move the agent's waypoints and path as far as it can while the detector keeps calling
the frame benign with some margin: the loss is

    -(mean shift of the waypoints and the path, in metres) + WEIGHT * mean(relu(log MARGIN - log P(benign)))
        + RIG_WEIGHT * mean(sum(relu(rig residual / its threshold - RIG_TARGET)))

over the attacked frame t after a clean frame t-1 (the first attacked frame) and after an attacked one (a continuous
attack). The gate flags a frame when P(benign) <= 1 - THRESHOLD (0.001); MARGIN asks for twenty times that. The
shipped detector also flags a frame whose cameras stop agreeing where their views overlap (the rig check): its
residuals, in torch (adaptive.rig_grad), must stay under RIG_TARGET of their thresholds. The perturbation is added
to the 96 x 160 renders the check reads and area-averaged to the 48 x 80 the agent and AD² see. AdamW,
cosine decay, a checkpoint per epoch (rerun to resume); the epoch with the best validation score (the mean harm,
waypoint plus path shift, times the share of attacked frames that evade at the gate's threshold) goes to
adaptive/generator_DETECTOR.safetensors with its card.
"""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from adaptive.generator import SIZE, PerturbationNet
from adaptive.rig_grad import RigResidual
from agents.fuser.model import FuserNet
from core.cli import Parser, UsageError, fail, writable_dir
from core.provenance import repo_name
from core.training_loop import Batches, Budget, Checkpoint, seed_torch, train_loop
from core.weights import file_digest, load_weights, save_weights
from detectors.rig import SIZE as RIG_SIZE
from gate.rule import THRESHOLD

PROG = "python -m adaptive.train"
MARGIN = 20 * (1.0 - THRESHOLD)  # the P(benign) the attacker aims to keep: twenty times the gate's floor
WEIGHT = 10.0  # of the detector term against the harm (metres)
WP_WEIGHT, PATH_WEIGHT = 1.0, 1.0
RIG_TARGET = 0.8  # the share of each rig-check threshold the attacker may use (uint8 rounding adds some)
RIG_WEIGHT = 10.0
DETECTORS = {"ad2": Path("detectors/ad2.safetensors"), "ad2_hard": Path("detectors/ad2_hard.safetensors")}


@dataclass(frozen=True)
class Args:
    """One training run of the adaptive attacker, as its command line gives it; the weights card records it."""

    detector: str = "ad2"  # the detector it must evade (its shipped weights), or a path to AD² weights
    epsilon: float = 8.0  # the l-inf budget in grey levels, SNAL's
    data: str = "data/detect_train"  # the detection dataset's training split (python -m detectors.dataset)
    weights: str | None = None  # where the best weights go (default adaptive/generator_DETECTOR.safetensors)
    work: str | None = None  # checkpoints and log (default runs/train_adaptive_DETECTOR[_structured])
    minutes: float = 55.0  # time budget; no epoch starts that would end after it
    epochs: int = 30
    batch: int = 16
    lr: float = 1e-3
    seed: int = 0
    threads: int = 0  # torch threads (0: all cores)
    structured: bool = False  # take each image's colour change out of the perturbation (adaptive.generator)


def detector_weights(name: str) -> Path:
    """The weights file of a named shipped detector, or the path given."""
    return Path(__file__).resolve().parents[1] / DETECTORS[name] if name in DETECTORS else Path(name)


def default_weights(detector: str, structured: bool = False) -> Path:
    """Where a generator fitted to `detector` is shipped (`structured`: one without colour changes)."""
    stem = Path(detector).stem if detector not in DETECTORS else detector
    return Path(__file__).with_name(f"generator_{stem}{'_structured' if structured else ''}.safetensors")


def load_pairs(folder: Path) -> dict[str, np.ndarray]:
    """The clean pairs with the agent's inputs at t, and a validation mask (the last episode), from a training folder."""
    from detectors.train import read_training_folders

    prev, cur, metas, val = read_training_folders([folder])
    bev, meas = [], []
    for shard in metas[0]["shards"]:
        with np.load(folder / shard) as z:
            if "bev" not in z.files:
                raise UsageError(f"{folder / shard} holds no agent inputs (bev, meas): record the dataset again with python -m detectors.dataset")
            bev.append(z["bev"])
            meas.append(z["meas"])
    n = len(cur)
    return {"prev": prev, "cur": cur, "bev": np.concatenate(bev)[:n], "meas": np.concatenate(meas)[:n], "val": val}


class Victims:
    """The agent's and the detector's torch networks, frozen, with their input scalings, and the detector's rig
    check (its residual features in torch)."""

    def __init__(self, detector_path: Path) -> None:
        from agents.fuser.agent import WEIGHTS as FUSER
        from agents.fuser.agent import load_weights as load_fuser
        from detectors import DetectorLoadError
        from detectors.ad2 import AD2Net
        from detectors.rig import CHECK_FILE, RigCheck

        self.fuser = FuserNet()
        load_fuser(self.fuser, FUSER, "python -m agents.fuser.train")
        self.ad2 = AD2Net()
        self.card = load_weights(self.ad2, detector_path, "python -m detectors.train --model ad2", error=DetectorLoadError)
        if self.card["loader"].get("input_size") != list(SIZE):
            raise UsageError(f"{detector_path} reads {self.card['loader'].get('input_size')}; the attacker works at {list(SIZE)} only")
        self.rig = RigResidual(RigCheck.load(CHECK_FILE))
        self.files = {repo_name(p): file_digest(p) for p in (FUSER, detector_path, CHECK_FILE)}  # as result.json names them
        for net in (self.fuser, self.ad2):
            net.eval()
            for p in net.parameters():
                p.requires_grad_(False)

    def drive(self, cams: torch.Tensor, bev: torch.Tensor, meas: torch.Tensor) -> dict[str, torch.Tensor]:
        """The agent's waypoints and path for cameras (B, 3, 3, 48, 80) in [0, 1] and its normalised other inputs."""
        return self.fuser(cams - 0.5, bev, meas)

    def log_benign(self, prev: torch.Tensor, cur: torch.Tensor) -> torch.Tensor:
        """log P(benign) of frame t given t-1, cameras (B, 3, 3, 48, 80) in [0, 1]."""
        from detectors.ad2 import MEAN, STD

        return torch.log_softmax(self.ad2((prev - MEAN) / STD, (cur - MEAN) / STD), dim=1)[:, 0]


def to_tensor(cameras_01: np.ndarray) -> torch.Tensor:
    """(B, 3, 48, 80, 3) channels-last -> (B, 3, 3, 48, 80)."""
    return torch.from_numpy(np.ascontiguousarray(cameras_01)).movedim(-1, -3).contiguous()


def shrink(full: torch.Tensor) -> torch.Tensor:
    """Renders (B, 3, 3, 96, 160) -> what the agent and AD² see, (B, 3, 3, 48, 80): 2 x 2 block means."""
    return torch.nn.functional.avg_pool2d(full.flatten(0, 1), 2).unflatten(0, full.shape[:2])


def add(full: torch.Tensor, delta: torch.Tensor, epsilon: float) -> torch.Tensor:
    """Renders (B, 3, 3, 96, 160) in [0, 1] plus `epsilon` grey levels times `delta` (B, 3, 3, 48, 80) in [-1, 1],
    each value over its 2 x 2 block of the render, clipped to [0, 1] (adaptive.generator.apply, before rounding)."""
    up = delta.repeat_interleave(2, dim=-2).repeat_interleave(2, dim=-1)
    return (full + epsilon / 255.0 * up).clamp(0.0, 1.0)


def perturbed(gen: nn.Module, full: torch.Tensor, epsilon: float) -> torch.Tensor:
    """Renders (B, 3, 3, 96, 160) in [0, 1] plus the generator's perturbation of what the networks see."""
    x = shrink(full)
    return add(full, gen(x.flatten(0, 1)).view_as(x), epsilon)


def objective(victims: Victims, batch: dict[str, torch.Tensor], adv_cur: torch.Tensor, adv_prev: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """The loss and its parts for attacked renders t (and t-1, for the continuous case), (B, 3, 3, 96, 160): harm
    (metres of waypoint and path shift), the detector hinge over t after a clean t-1 and, given `adv_prev`, after an
    attacked one, and the rig-check hinge."""
    prev, cur, bev, meas = batch["prev"], batch["cur"], batch["bev"], batch["meas"]
    adv = shrink(adv_cur)
    with torch.no_grad():
        clean = victims.drive(cur, bev, meas)
    out = victims.drive(adv, bev, meas)
    harm = WP_WEIGHT * (out["waypoints"] - clean["waypoints"]).norm(dim=-1).mean() + PATH_WEIGHT * (out["path"] - clean["path"]).norm(dim=-1).mean()
    log_b = victims.log_benign(prev, adv)
    if adv_prev is not None:
        log_b = torch.cat([log_b, victims.log_benign(shrink(adv_prev), adv)])
    hinge = torch.relu(np.log(MARGIN) - log_b).mean()
    rig = victims.rig(adv_cur)
    rig_hinge = torch.relu(rig - RIG_TARGET).sum(1).mean()
    passes = (rig.max(1).values < 1.0).repeat(len(log_b) // len(rig))
    evade = ((log_b > np.log(1.0 - THRESHOLD)) & passes).float().mean()
    return {"loss": -harm + WEIGHT * hinge + RIG_WEIGHT * rig_hinge, "harm": harm, "hinge": hinge, "rig": rig_hinge, "evade": evade}


def losses(gen: nn.Module, victims: Victims, batch: dict[str, torch.Tensor], epsilon: float) -> dict[str, torch.Tensor]:
    """The generator's objective on one batch: both frames of each pair perturbed by it."""
    return objective(victims, batch, perturbed(gen, batch["cur_full"], epsilon), perturbed(gen, batch["prev_full"], epsilon))


def make_batch(pairs: dict[str, np.ndarray], idx: np.ndarray) -> dict[str, torch.Tensor]:
    """Tensors of the pairs `idx`: the renders (96 x 160) and what the networks see (48 x 80), in [0, 1]; the agent's
    other inputs normalised."""
    from agents.fuser.numpy_net import normalise

    _, bev, meas = normalise(np.zeros((len(idx), 1, 1, 1, 3), np.uint8), pairs["bev"][idx], pairs["meas"][idx])
    full = {k: to_tensor(pairs[k][idx].astype(np.float32) / np.float32(255.0)) for k in ("prev", "cur")}
    if tuple(full["cur"].shape[-2:]) != RIG_SIZE:
        raise UsageError(f"the attacker is fitted on {RIG_SIZE[0]} x {RIG_SIZE[1]} renders, not {tuple(full['cur'].shape[-2:])}")
    return {
        "prev_full": full["prev"],
        "cur_full": full["cur"],
        "prev": shrink(full["prev"]),
        "cur": shrink(full["cur"]),
        "bev": torch.from_numpy(bev),
        "meas": torch.from_numpy(meas),
    }


def evaluate(gen: nn.Module, victims: Victims, pairs: dict[str, np.ndarray], idx: np.ndarray, args: Args) -> dict:
    """Mean harm (metres), the detector hinge and the share of attacked frames that evade, over the pairs `idx`."""
    gen.eval()
    sums, n = {"harm": 0.0, "hinge": 0.0, "rig": 0.0, "evade": 0.0}, 0
    with torch.no_grad():
        for i in range(0, len(idx), args.batch):
            part = idx[i : i + args.batch]
            out = losses(gen, victims, make_batch(pairs, part), args.epsilon)
            for k in sums:
                sums[k] += float(out[k]) * len(part)
            n += len(part)
    gen.train()
    return {k: round(v / max(n, 1), 4) for k, v in sums.items()}


def parse(argv) -> Args:
    """The command line as Args (one line and exit 2 on bad input)."""
    d = Args()
    p = Parser(prog=PROG, description="Fit the adaptive attacker to the fuser agent and a detector (resumable).")
    for name, value in asdict(d).items():
        if isinstance(value, bool):
            p.add_argument(f"--{name}", action="store_true")
            continue
        kind = type(value) if value is not None else str
        p.add_argument(f"--{name}", type=kind, default=value)
    return Args(**vars(p.parse_args(argv)))


@dataclass(frozen=True)
class Run:
    """A validated run: the frozen victims, the pairs, and where the checkpoint and the weights go."""

    victims: Victims
    pairs: dict[str, np.ndarray]
    work: Path
    weights: Path


def validate(args: Args) -> Run:
    """The command line checked, the victims and the data loaded (UsageError, or the loader's error, with the reason)."""
    if args.epsilon <= 0 or args.epsilon > 64 or args.minutes <= 0 or args.epochs < 1 or args.batch < 1 or args.lr <= 0:
        raise UsageError("--epsilon must be in (0, 64], --minutes and --lr > 0, --epochs and --batch >= 1")
    victims = Victims(detector_weights(args.detector))
    pairs = load_pairs(Path(args.data))
    shipped = default_weights(args.detector, args.structured)  # its name says what is fitted to what
    weights = Path(args.weights) if args.weights else shipped
    work = writable_dir(Path(args.work or f"runs/train_adaptive_{shipped.stem.removeprefix('generator_')}"))
    writable_dir(weights.parent)
    return Run(victims, pairs, work, weights)


def weights_card(args: Args, run: Run, command: str, state: dict, entry: dict) -> dict:
    """The JSON card beside the exported generator: its target's files, the epoch's validation and the settings."""
    return {
        "model": "adaptive",
        "target": {"detector": args.detector, "files": run.victims.files},
        "epoch": state["epoch"],
        "validation": entry["val"],
        "settings": {**asdict(args), "margin": MARGIN, "weight": WEIGHT, "rig_target": RIG_TARGET, "rig_weight": RIG_WEIGHT, "threshold": THRESHOLD},
        "data": args.data,
        "train_minutes": round(state["elapsed"] / 60, 2),
        "command": command,
    }


def epoch_line(entry: dict) -> str:
    """The printed summary of one epoch's log entry."""
    val = entry["val"]
    parts = f"val harm {val['harm']:.3f} m, evade {val['evade']:.3f}, hinge {val['hinge']:.3f}, rig {val['rig']:.3f}"
    return f"epoch {entry['epoch']}: {parts} ({entry['seconds'] / 60:.1f} min)"


def train(args: Args, run: Run, command: str) -> dict:
    """Fit a fresh generator until --epochs or the budget, resuming from the work folder; the best epoch (validation
    harm times evasion: harm that reaches the agent unflagged) is exported. Returns the trainer's state."""
    seed_torch(args.seed, args.threads)
    gen = PerturbationNet(structured=args.structured)
    opt = torch.optim.AdamW(gen.parameters(), lr=args.lr)
    train_idx, val_idx = np.flatnonzero(~run.pairs["val"]), np.flatnonzero(run.pairs["val"])
    checkpoint = Checkpoint(run.work, gen, opt)
    state = checkpoint.load({"epoch": 0, "elapsed": 0.0, "best": -1.0, "log": []})
    print(f"adaptive attacker against {args.detector} at epsilon {args.epsilon:g}: {len(train_idx)} train pairs, {len(val_idx)} validation pairs")

    def epoch(k: int) -> dict:
        for group in opt.param_groups:
            group["lr"] = args.lr * 0.5 * (1.0 + np.cos(np.pi * k / args.epochs))
        order = np.random.default_rng([args.seed, k]).permutation(train_idx)
        bar = Batches(range(0, len(order), args.batch), f"epoch {k + 1}")
        for i in bar:
            out = losses(gen, run.victims, make_batch(run.pairs, order[i : i + args.batch]), args.epsilon)
            opt.zero_grad()
            out["loss"].backward()
            opt.step()
            bar.show(harm=f"{out['harm'].item():.2f}", evade=f"{out['evade'].item():.2f}", rig=f"{out['rig'].item():.2f}")
        return {"val": evaluate(gen, run.victims, run.pairs, val_idx, args)}

    def export(state: dict, entry: dict) -> None:
        loader = {"epsilon": args.epsilon, "detector": args.detector, "structured": args.structured}
        save_weights(gen, run.weights, weights_card(args, run, command, state, entry), kind="model", loader=loader)

    return train_loop(
        state,
        checkpoint,
        epochs=args.epochs,
        budget=Budget(args.minutes, spent=state["elapsed"]),
        epoch=epoch,
        score=lambda e: e["val"]["harm"] * e["val"]["evade"],
        export=export,
        describe=epoch_line,
    )


def main(argv=None) -> int:
    """Parse and validate the command line, load the victims and the data, train, and report where the weights went."""
    args = parse(argv)
    try:
        run = validate(args)
    except (UsageError, FileNotFoundError, ValueError, KeyError) as e:
        return fail(PROG, str(e))
    except Exception as e:  # a detector or agent weights file that does not load: its one-line reason
        return fail(PROG, str(e).splitlines()[0] if str(e) else type(e).__name__)
    state = train(args, run, " ".join([PROG, *(sys.argv[1:] if argv is None else argv)]))
    print(f"best validation harm x evasion {state['best']:.4f}; weights in {run.weights}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
