"""A user agent for tests: follows the route at the speed limit, blind to lights, signs and actors."""

import numpy as np

from agents.base import Control


class Reckless:
    name = "reckless"

    def reset(self, route, rng) -> None:
        self.route = route
        self.index = 0

    def act(self, obs) -> Control:
        wps = self.route.waypoints
        lo, hi = max(self.index - 3, 0), min(self.index + 30, len(wps))
        self.index = lo + int(np.argmin(np.linalg.norm(wps[lo:hi] - obs.gnss, axis=1)))
        goal = wps[min(self.index + 5, len(wps) - 1)] - obs.gnss
        alpha = np.arctan2(goal[1], goal[0]) - obs.compass
        alpha = (alpha + np.pi) % (2 * np.pi) - np.pi
        steer = float(np.clip(np.arctan2(2 * 2.9 * np.sin(alpha), np.linalg.norm(goal)) / np.radians(45), -1, 1))
        throttle = 1.0 if obs.speed < 7.0 else 0.0
        return Control(steer=steer, throttle=throttle, brake=0.0)
