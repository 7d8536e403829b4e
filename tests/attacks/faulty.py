"""Faulty user attacks for the tests: each breaks the attack contract (same shape, uint8) in its own way."""

import numpy as np


class WrongShape:
    name = "wrong_shape"

    def __call__(self, cameras, rng):
        return cameras[:, :10]


class Floats:
    name = "floats"

    def __call__(self, cameras, rng):
        return cameras.astype(np.float64) * 266.0


class NaNs:
    name = "nans"

    def __call__(self, cameras, rng):
        return np.full(cameras.shape, np.nan)


class ReturnsNone:
    name = "none"

    def __call__(self, cameras, rng):
        return None


class Raises:
    name = "raises"

    def __call__(self, cameras, rng):
        raise RuntimeError("my attack broke")
