"""The epoch loop every trainer shares (agents, detectors, the adaptive attacker): a wall-clock budget, a checkpoint
in a work folder that a rerun resumes from, one log entry per epoch, and the best epoch's weights exported.

Each trainer brings what is its own, as plain functions: one epoch of training and validation (returning the epoch's
log entry), the entry's score, the export of the weights with their card, and the entry's printed line."""

from __future__ import annotations

import operator
import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tqdm import tqdm

from core.io import atomic_write_json
from core.weights import resume_checkpoint, save_checkpoint


def seed_torch(seed: int, threads: int) -> None:
    """Seed torch and set its threads (0: all cores), as every trainer does before it builds its network."""
    torch.set_num_threads(threads if threads > 0 else max(1, os.cpu_count() or 1))
    torch.manual_seed(seed)


@dataclass
class Budget:
    """A wall-clock budget in minutes that counts what a resumed run had already spent.

    With `lookahead`, no epoch starts that would end after the budget, judged by the last epoch's length; without
    it, an epoch starts while time is left and `Batches` given the budget stop it mid-way once it is spent."""

    minutes: float
    spent: float = 0.0  # seconds spent before this process (from the checkpoint)
    lookahead: bool = True
    start: float = field(default_factory=time.perf_counter)

    def elapsed(self) -> float:
        """Seconds spent on the run so far, this process's and those before it."""
        return self.spent + time.perf_counter() - self.start

    def over(self) -> bool:
        """Whether the budget is spent."""
        return self.elapsed() > 60 * self.minutes

    def room_for(self, state: dict) -> bool:
        """Whether another epoch may start after the epochs of `state` (its log, and the seconds spent when the last
        ended: a fresh run's first epoch always starts under lookahead)."""
        if not self.lookahead:
            return not self.over()
        last = state["log"][-1].get("seconds", 0.0) if state["log"] else 0.0
        return state["elapsed"] + last <= 60 * self.minutes


class Batches:
    """A progress bar over an epoch's batches; given a budget, it ends the epoch once the budget is spent (the batch
    in progress finishes first)."""

    def __init__(self, items: Iterable, desc: str, *, budget: Budget | None = None, unit: str = "batch") -> None:
        self.bar, self.budget = tqdm(items, desc=desc, unit=unit, leave=False), budget

    def __iter__(self) -> Iterator:
        for item in self.bar:
            yield item
            if self.budget is not None and self.budget.over():
                break

    def show(self, **values: str) -> None:
        """Values shown beside the bar (the running loss)."""
        self.bar.set_postfix(**values)


@dataclass
class Checkpoint:
    """The work folder's checkpoint.pt (model, optimiser, the trainer's state) and log.json, rewritten every epoch."""

    work: Path
    model: torch.nn.Module
    opt: torch.optim.Optimizer
    resumed: bool = False

    @property
    def path(self) -> Path:
        """The checkpoint file."""
        return self.work / "checkpoint.pt"

    def load(self, fresh: dict) -> dict:
        """The state to continue from: the checkpoint's (loading the model and the optimiser) or else `fresh`."""
        saved = resume_checkpoint(self.path, self.model, self.opt)
        self.resumed = saved is not None
        if saved is None:
            return fresh
        print(f"resumed from {self.path} after epoch {saved['epoch']} ({saved['elapsed'] / 60:.1f} min)")
        return saved

    def save(self, state: dict) -> None:
        """Write the checkpoint and the epoch log (atomically)."""
        save_checkpoint(self.path, self.model, self.opt, state)
        atomic_write_json(self.work / "log.json", state["log"])


def train_loop(
    state: dict,
    checkpoint: Checkpoint,
    *,
    epochs: int,
    budget: Budget,
    epoch: Callable[[int], dict],
    score: Callable[[dict], float],
    export: Callable[[dict, dict], None],
    describe: Callable[[dict], str],
    better: Callable[[float, float], bool] = operator.gt,
) -> dict:
    """Run epochs until `epochs` are done or the budget stops them; returns the state (epochs done, best score, log).

    `epoch(k)` trains epoch k (0-based) and validates, returning its log entry; the loop adds the epoch number and
    its seconds, prints `describe(entry)`, calls `export(state, entry)` when `score(entry)` is `better` than the best
    so far, and saves the checkpoint and the log."""
    while state["epoch"] < epochs:
        if not budget.room_for(state):
            print(f"time budget reached ({budget.elapsed() / 60:.1f} of {budget.minutes} min)")
            break
        t0 = time.perf_counter()
        entry = epoch(state["epoch"])
        state["epoch"] += 1
        state["elapsed"] = budget.elapsed()
        entry = {"epoch": state["epoch"], **entry, "seconds": round(time.perf_counter() - t0, 1)}
        state["log"].append(entry)
        print(describe(entry))
        if better(score(entry), state["best"]):
            state["best"] = score(entry)
            export(state, entry)
        checkpoint.save(state)
    return state
