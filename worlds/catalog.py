"""The catalogue of named towns: `town1` (the test town), `town2`, `town3` and `seedN` map to generator
seeds; which of them training may use; `load_town` builds one (cached)."""

from __future__ import annotations

import re
from functools import lru_cache

from worlds.generate import generate_town
from worlds.town import Town

# Named towns map to generator seeds. town1 and seeds >= 1000 are held out for evaluation.
NAMED_TOWNS = {"town1": 100001, "town2": 100002, "town3": 100003}
TRAINING_TOWNS = ("town2", "town3")


def town_seed(name: str) -> int:
    """Generator seed of a named town (`town1`, `town2`, `town3` or `seedN`)."""
    if name in NAMED_TOWNS:
        return NAMED_TOWNS[name]
    m = re.fullmatch(r"seed(\d+)", name)
    if m:
        return int(m.group(1))
    raise ValueError(f"unknown town {name!r}; valid: {', '.join(NAMED_TOWNS)}, seedN (N a non-negative integer)")


def is_training_town(name: str) -> bool:
    """Training data may come from town2, town3 and seedN with N < 1000 only."""
    return name in TRAINING_TOWNS or (name.startswith("seed") and town_seed(name) < 1000)


@lru_cache(maxsize=8)
def load_town(name: str) -> Town:
    """Generate (and cache in memory) the named town."""
    return generate_town(name, town_seed(name))
