"""`python -m agents.safety.train`: train the safety network (waypoints, rule state, object density)."""

from __future__ import annotations

import sys
from pathlib import Path

from agents.fuser import train as fuser_train

PROG = "python -m agents.safety.train"
WEIGHTS = Path(__file__).with_name("weights.safetensors")


def main(argv=None) -> int:
    return fuser_train.main(argv, name="safety", extra_heads=True, prog=PROG, weights=WEIGHTS)


if __name__ == "__main__":
    sys.exit(main())
