"""A user attack loaded from a file by the tests: it blacks out the left camera and leaves the others alone."""

import numpy as np


class BlackoutLeft:
    name = "blackout_left"

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = cameras.copy()
        out[0] = 0
        return out


class NotCallable:
    name = "not_callable"
