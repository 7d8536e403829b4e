"""The camera challenge: the vehicle owns its cameras, so it can vary their exposure a little, frame by frame, in a
pattern no one outside can foresee, and check that every frame it receives honours the pattern. A delayed, replayed
or frozen feed carries an old pattern (or none), however real and consistent its images are.

Each frame's gain is 1 + delta * level, the level one of LEVELS drawn from the run's seed and never the previous
frame's, so every frame's brightness must move against the one before by a known ratio. The simulation applies
the gain to the rendered images (before any attack: the attacker sits between the cameras and the computer);
the gate (gate.challenge) checks it and divides it out before the agent and the detector see the frame.
"""

from __future__ import annotations

import numpy as np

LEVELS = (-1.0, -1.0 / 3.0, 1.0 / 3.0, 1.0)
CHALLENGE_STREAM = 0xC4A  # the challenge's generator is default_rng([seed, CHALLENGE_STREAM])
MAX_DELTA = 0.1  # a larger swing than 10 % would be a visible flicker
MIN_DELTA = 0.02  # below it the step from frame to frame rounds to no grey level at all for most pixels


class ExposureChallenge:
    """The per-frame exposure gains of one run: `gain(frame)`, the same for the camera and for the gate."""

    def __init__(self, seed: int, delta: float) -> None:
        if not MIN_DELTA <= delta <= MAX_DELTA:
            raise ValueError(f"the challenge's exposure swing must be in [{MIN_DELTA:g}, {MAX_DELTA:g}], got {delta!r}")
        self.seed, self.delta = int(seed), float(delta)
        self._rng = np.random.default_rng([self.seed, CHALLENGE_STREAM])
        self._levels: list[int] = []

    def gain(self, frame: int) -> float:
        """The exposure gain of `frame` (frames are drawn in order, so any frame's gain is the same whenever asked)."""
        while len(self._levels) <= frame:
            prev = self._levels[-1] if self._levels else None
            others = [k for k in range(len(LEVELS)) if k != prev]
            self._levels.append(others[int(self._rng.integers(len(others)))])
        return 1.0 + self.delta * LEVELS[self._levels[frame]]
