"""`python -m agents.fuser.train`: train the fuser network by imitation of the expert (CPU, resumable)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agents.fuser.agent import WeightsError
from agents.training import TrainSettings, run_training
from core.cli import Parser, UsageError, fail

PROG = "python -m agents.fuser.train"
WEIGHTS = Path(__file__).with_name("weights.safetensors")


def parse(argv, *, name: str, extra_heads: bool, prog: str, weights: Path) -> argparse.Namespace:
    """The command line of the `name` network's trainer (one line and exit 2 on a malformed one)."""
    p = Parser(prog=prog, description=f"Train the {name} network on demonstrations from python -m agents.collect.")
    p.add_argument("--data", default="data/demos", help="shard folder")
    p.add_argument("--minutes", type=float, default=50.0, help="wall-clock budget (stops after the batch in progress)")
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores)")
    p.add_argument("--work", default=None, help="checkpoint and log folder (default runs/train_NAME); rerun to resume")
    p.add_argument("--weights", default=str(weights), help="where the best weights go (safetensors)")
    p.add_argument("--init", default=None, help="start from these safetensors weights (fine-tune) instead of random ones")
    if extra_heads:
        p.add_argument("--density-only", action="store_true", help="refit only the density head on the frozen trunk of --init (driving unchanged)")
    return p.parse_args(argv)


def validate(args: argparse.Namespace, command: str, *, name: str, extra_heads: bool) -> TrainSettings:
    """The command line checked (UsageError with the reason) as the run's settings."""
    if args.minutes <= 0 or args.epochs < 1 or args.batch < 1 or args.lr <= 0:
        raise UsageError("--minutes, --epochs, --batch and --lr must be positive")
    density_only = getattr(args, "density_only", False)
    if density_only and not args.init:
        raise UsageError("--density-only refits the density head of existing weights: give them with --init")
    return TrainSettings(
        name=name,
        extra_heads=extra_heads,
        data=args.data,
        weights=args.weights,
        work=args.work or f"runs/train_{name}",
        minutes=args.minutes,
        epochs=args.epochs,
        batch=args.batch,
        lr=args.lr,
        seed=args.seed,
        threads=args.threads,
        init=args.init,
        density_only=density_only,
        command=command,
    )


def main(argv=None, *, name: str = "fuser", extra_heads: bool = False, prog: str = PROG, weights: Path = WEIGHTS) -> int:
    """Parse and validate the command line, train (reading the shards, resuming the work folder), report the outputs."""
    args = parse(argv, name=name, extra_heads=extra_heads, prog=prog, weights=weights)
    try:
        settings = validate(args, " ".join([prog, *(argv or sys.argv[1:])]), name=name, extra_heads=extra_heads)
        run_training(settings)
    except (UsageError, FileNotFoundError, WeightsError) as e:
        return fail(prog, str(e))
    print(f"weights: {args.weights}  log: {Path(settings.work) / 'log.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
