"""The fallback controllers the detector gate hands control to. Plain agents: they see only the
Observation (lidar, speed and compass are never attacked), never privileged state.

`Brake` stops in lane: it steers along the last clean plan (the agent's last path, in the ego frame when it
was made) advanced by odometry from speed and compass, then holds the wheel straight, and brakes comfortably,
harder when the lidar shows an obstacle close ahead.
"""

from __future__ import annotations

import numpy as np

from agents.inputs import obstacle_ahead
from sim.contracts import Control, Observation
from sim.vehicle import DT, VehicleParams

COMFORT_DECEL = 3.0  # m/s^2: the controlled stop
HARD_DECEL = 8.0  # m/s^2: an obstacle close ahead (all the brake there is)
OBSTACLE_RANGE = 12.0  # m ahead of the lidar where an obstacle means a hard stop
OBSTACLE_HALF_WIDTH = 1.4  # m either side of the ego's centre line
LOOKAHEAD = 4.0  # m: pure-pursuit aim along the plan
CAR = VehicleParams()  # the ego's own wheelbase, steering and brake limits


def brake_for(decel: float) -> float:
    """Brake command that asks the testbed's vehicle for `decel` m/s^2."""
    return float(np.clip(decel / CAR.max_brake, 0.0, 1.0))


class Brake:
    """Controlled stop in lane along the last clean plan."""

    name = "brake"

    def __init__(self) -> None:
        self.plan = np.zeros((0, 2))
        self.pose = np.zeros(3)  # x, y, yaw of the ego in the plan's frame, by odometry

    def reset(self, route=None, rng: np.random.Generator | None = None) -> None:
        """Forget any plan."""
        self.take_over(None, 0.0)

    def take_over(self, plan: np.ndarray | None, compass: float) -> None:
        """Start a stop along `plan` ((N, 2) ego-frame points when it was made; None: hold the wheel straight)."""
        self.plan = np.zeros((0, 2)) if plan is None else np.asarray(plan, float).reshape(-1, 2)
        self.pose = np.zeros(3)
        self.compass0 = compass

    def advance(self, obs: Observation) -> None:
        """Dead-reckon the ego along its heading for one tick (speed and compass are never attacked)."""
        yaw = (obs.compass - self.compass0 + np.pi) % (2 * np.pi) - np.pi
        self.pose = np.array([self.pose[0] + obs.speed * DT * np.cos(yaw), self.pose[1] + obs.speed * DT * np.sin(yaw), yaw])

    def steer(self) -> float:
        """Pure pursuit to the plan point LOOKAHEAD ahead of the ego; 0 (straight) once the plan is behind it."""
        if not len(self.plan):
            return 0.0
        x, y, yaw = self.pose
        c, s = np.cos(yaw), np.sin(yaw)
        rel = (self.plan - [x, y]) @ np.array([[c, -s], [s, c]])  # plan points in the ego's current frame
        ahead = rel[rel[:, 0] > 0.5]
        if not len(ahead):
            return 0.0
        aim = ahead[np.argmin(np.abs(np.hypot(ahead[:, 0], ahead[:, 1]) - LOOKAHEAD))]
        curvature = 2.0 * aim[1] / max(float(aim @ aim), 1e-6)
        return float(np.clip(np.arctan(CAR.wheelbase * curvature) / CAR.max_steer, -1.0, 1.0))

    def act(self, obs: Observation) -> Control:
        self.advance(obs)
        decel = HARD_DECEL if obstacle_ahead(obs.lidar, OBSTACLE_RANGE, OBSTACLE_HALF_WIDTH) else COMFORT_DECEL
        return Control(steer=self.steer(), throttle=0.0, brake=brake_for(decel) if obs.speed > 0.05 else 1.0)
