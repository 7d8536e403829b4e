"""The contracts of SPEC 2: Observation, Control, Agent, and the expert's privileged WorldView."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from worlds.routes import Route

COMMANDS = ("follow", "left", "right", "straight")


@dataclass
class Observation:
    """What every agent and detector sees, and nothing else."""

    cameras: np.ndarray  # (3, H, W, 3) uint8 RGB: left, centre, right
    lidar: np.ndarray  # (N, 3) float32, ego frame (x forward, y left, z up)
    gnss: np.ndarray  # (2,) map-frame metres, noisy
    compass: float  # yaw in the map frame, rad
    imu: np.ndarray  # (6,) accelerometer xyz, gyroscope xyz
    speed: float  # m/s
    target_point: np.ndarray  # (2,) next sparse route point, ego frame
    command: str  # follow, left, right, straight
    frame: int
    time: float


@dataclass
class Control:
    """steer in [-1, 1] (positive = left), throttle and brake in [0, 1]."""

    steer: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0


@dataclass
class WorldView:
    """Privileged state, handed only to agents that declare `privileged = True` (the expert)."""

    town: object  # worlds.town.Town
    route: Route
    x: float
    y: float
    yaw: float
    speed: float
    time: float
    light_states: list[str]  # per town.lights index: red, yellow, green
    vehicles: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))  # x, y, yaw, speed, length, width
    pedestrians: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # x, y, vx, vy


@runtime_checkable
class Agent(Protocol):
    name: str

    def reset(self, route: Route, rng: np.random.Generator) -> None: ...

    def act(self, obs: Observation) -> Control: ...


__all__ = ["Agent", "COMMANDS", "Control", "Observation", "Route", "WorldView"]
