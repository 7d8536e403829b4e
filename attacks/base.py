"""The Attack protocol and the Schedule that decides which frames are attacked (SPEC 2, 7)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Attack(Protocol):
    name: str

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray: ...


@dataclass(frozen=True)
class Schedule:
    """Attack frames start, start + interval, start + 2 interval, ... (interval 1 = continuous)."""

    interval: int = 1
    start: int = 0

    def __post_init__(self) -> None:
        if self.interval < 1 or self.start < 0:
            raise ValueError(f"schedule needs interval >= 1 and start >= 0, got interval {self.interval}, start {self.start}")

    def attacked(self, frame: int) -> bool:
        return frame >= self.start and (frame - self.start) % self.interval == 0
