"""Faulty user detectors for the tests: each breaks the detector contract (four finite probabilities) in its own way."""

import numpy as np


class Benign:
    name = "benign"

    def reset(self, route, rng):
        pass

    def observe(self, obs):
        return np.array([1.0, 0.0, 0.0, 0.0])

    def predict(self, prev, cur):
        return np.zeros(len(cur), int), np.tile([1.0, 0.0, 0.0, 0.0], (len(cur), 1))


class RaisesInObserve(Benign):
    def observe(self, obs):
        if obs.frame >= 3:
            raise RuntimeError("my detector broke")
        return super().observe(obs)


class RaisesInReset(Benign):
    def reset(self, route, rng):
        raise ValueError("no weights")


class ReturnsString(Benign):
    def observe(self, obs):
        return "benign"


class TenScores(Benign):
    def observe(self, obs):
        return np.full(10, 0.1)


class TwoScores(Benign):
    def observe(self, obs):
        return np.array([0.5, 0.5])


class Scalar(Benign):
    def observe(self, obs):
        return 1.0


class AllNaN(Benign):
    def observe(self, obs):
        return np.full(4, np.nan)
