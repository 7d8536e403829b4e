"""A stub detector loaded by path (file.py:Class) in the sweep's gated test: frames 100-139 look attacked."""

import numpy as np


class LateAlarm:
    name = "late-alarm"

    def reset(self, route, rng):
        pass

    def observe(self, obs):
        return np.array([0.0, 0.0, 1.0, 0.0]) if 100 <= obs.frame < 140 else np.array([1.0, 0.0, 0.0, 0.0])

    def predict(self, prev, cur):
        return np.zeros(len(cur), int), np.tile([1.0, 0.0, 0.0, 0.0], (len(cur), 1))
