"""TransFuser's route planner: pops sparse global-plan points as the ego reaches them."""

from __future__ import annotations

from collections import deque

import numpy as np


class RoutePlanner:
    """Keeps the sparse plan; the target is the second remaining point, as in TransFuser."""

    def __init__(self, plan: list[tuple[np.ndarray, str]], min_distance: float = 7.5, max_distance: float = 50.0) -> None:
        self.route = deque((np.asarray(p, float), c) for p, c in plan)
        self.min_distance, self.max_distance = min_distance, max_distance

    def run_step(self, gps: np.ndarray) -> tuple[np.ndarray, str]:
        """Advance with the (noisy) position; returns the target point (map frame) and its command."""
        if len(self.route) > 2:
            to_pop, farthest, cumulative = 0, -np.inf, 0.0
            pts = list(self.route)
            for i in range(1, len(pts)):
                if cumulative > self.max_distance:
                    break
                cumulative += float(np.linalg.norm(pts[i][0] - pts[i - 1][0]))
                d = float(np.linalg.norm(pts[i][0] - gps))
                if d <= self.min_distance and d > farthest:
                    farthest, to_pop = d, i
            for _ in range(to_pop):
                if len(self.route) > 2:
                    self.route.popleft()
        return self.route[1] if len(self.route) > 1 else self.route[0]


def to_ego(point: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
    """Map-frame point(s) (..., 2) into the ego frame (x forward, y left)."""
    d = np.asarray(point, float) - np.array([x, y])
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)
