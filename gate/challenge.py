"""The gate's side of the camera challenge (sim.challenge): does each camera's frame honour the exposure pattern,
and the frame with the pattern divided out, for the agent and the detector.

For each camera, the brightness ratio of frame t to frame t-1 (the median of its pixels' ratios, over pixels
neither dark nor saturated in both, on a coarse grid) must equal the ratio of their gains. The residual, the log of
the measured ratio less the log of the commanded one, averaged over the last WINDOW frames, flags the camera at
FLAG_SHARE of the challenge's swing: a live camera stays far below it, a delayed, replayed or frozen one answers an
old pattern or none and stays far above.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from sim.challenge import ExposureChallenge

WINDOW = 10  # frames (0.5 s) the residual is averaged over
FLAG_SHARE = 0.5  # a camera is flagged when its mean |residual| exceeds this share of the swing delta
DARK, BRIGHT = 24, 247  # grey levels outside which a pixel's ratio says little (rounding, saturation)
STEP = 2  # every STEP-th row and column: enough pixels for the ratio, a quarter of the work


def log_ratios(cur: np.ndarray, prev: np.ndarray) -> np.ndarray:
    """Per camera, the median over its pixels of the log brightness ratio of `cur` to `prev` ((3, H, W, 3) uint8
    each), over the pixels usable in both (0 where a camera has none). The median, not the mean: where the view
    turns or something passes, the pixels whose content changed are outliers, while the many that still show the
    same surface all move by the gain ratio."""
    a, b = cur[:, ::STEP, ::STEP].astype(np.float32), prev[:, ::STEP, ::STEP].astype(np.float32)
    ok = (a > DARK) & (a < BRIGHT) & (b > DARK) & (b < BRIGHT)
    out = np.zeros(len(cur))
    for k in range(len(cur)):
        if ok[k].any():
            out[k] = float(np.median(np.log(a[k][ok[k]] / b[k][ok[k]])))
    return out


def undo_gain(cameras: np.ndarray, gain: float) -> np.ndarray:
    """The frame with its challenge gain divided out (rounded back to uint8), close to what the camera saw unchallenged."""
    return np.clip(np.rint(cameras.astype(np.float32) / np.float32(gain)), 0, 255).astype(np.uint8)


class ChallengeCheck:
    """Follows one route's frames: `observe(frame, cameras)` says whether some camera fails the challenge."""

    def __init__(self, challenge: ExposureChallenge, window: int = WINDOW, share: float = FLAG_SHARE) -> None:
        self.challenge, self.window, self.limit = challenge, window, share * challenge.delta
        self.reset()

    def reset(self) -> None:
        """Forget the frames seen (a new route)."""
        self.prev: tuple[int, np.ndarray] | None = None
        self.residuals: deque[np.ndarray] = deque(maxlen=self.window)
        self.margin = 0.0  # the last frame's largest mean |residual| over the cameras, as a share of the limit

    def observe(self, frame: int, cameras: np.ndarray) -> bool:
        """Whether the cameras fail the challenge at `frame` (as received, before the gain is divided out)."""
        if self.prev is not None and self.prev[0] == frame - 1:
            expected = np.log(self.challenge.gain(frame) / self.challenge.gain(frame - 1))
            self.residuals.append(np.abs(log_ratios(cameras, self.prev[1]) - expected))
        self.prev = (frame, cameras)
        if not self.residuals:
            return False
        self.margin = float(np.mean(self.residuals, axis=0).max() / self.limit)
        return self.margin > 1.0
