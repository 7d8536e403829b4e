"""The contracts between the simulation and its plugins: every plugin package (agents, attacks, detectors) imports them from here.

`Observation` is all an agent or detector sees; `Control` is what an agent returns; `WorldView` is the
privileged state only the expert gets; `Agent`, `Attack` and `Detector` are the plugin protocols;
`Schedule` decides which frames are attacked. `Gate` is what the runner reads of an agent that runs its own
detector and fallback (the gate package's GatedAgent): a `GateStep` per frame and a `GateReport` at the end, and
`WatchRule` the alarm rule a watched run's `watch` applies to its frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from core.labels import DETECTOR_LABELS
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
    """A driving agent: reset once per route, then one Control per Observation."""

    name: str

    def reset(self, route: Route, rng: np.random.Generator) -> None: ...

    def act(self, obs: Observation) -> Control: ...


@runtime_checkable
class Attack(Protocol):
    """A camera attack: a function of the three images (and its rng), same shape, uint8. One that keeps state from
    frame to frame (a frozen or replayed camera, an occluder that stays put) may have a `reset()`, called at the
    start of every route, so each route starts afresh."""

    name: str

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray: ...


@runtime_checkable
class Detector(Protocol):
    """An attack detector over consecutive 3-camera frames; scores are probabilities over DETECTOR_LABELS.

    Offline, batched: `predict(prev_cameras, cameras) -> (labels, scores)`. In closed loop:
    `reset(route, rng)`, then `observe(obs) -> scores` once per tick (it keeps frame t-1 itself).
    """

    name: str

    def reset(self, route: Route, rng: np.random.Generator) -> None: ...

    def observe(self, obs: Observation) -> np.ndarray: ...

    def predict(self, prev_cameras: np.ndarray, cameras: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class GateStep:
    """What a gate made of the frame it just answered, as the runner records it."""

    scores: np.ndarray  # the detector's probabilities over DETECTOR_LABELS for the frame
    alarmed: bool  # the gate's rule alarmed on it
    in_fallback: bool  # the agent was kept from the live frame
    fallback: str | None  # what answered instead, as the video names it ("brake", "lidar", "hold (frame dropped)"), or None
    stopping: bool  # a fallback has taken control to bring the car to rest (where it stands is recorded)
    failed_check: str | None = None  # the gate's own check the frame failed ("challenge": the exposure challenge, "lidar": the lidar disagrees), or None
    alarm_check: str | None = None  # the gate's own check the alarm stands on (one failed within the rule's window), or None


@dataclass(frozen=True)
class GateReport:
    """What result.json records of a gate after a run."""

    agent: Agent  # the agent it wraps
    detector: Detector  # the detector it runs
    fallback: str  # the fallback's mode
    settings: dict  # its rule and release, as result.json's `gate`
    threshold: float  # the attack probability that makes a frame suspect
    detector_seconds: float  # time spent in the detector, reported as its own stage


@runtime_checkable
class Gate(Protocol):
    """An agent that runs its own detector and fallback: the runner reads it through these two calls alone."""

    def last_step(self) -> GateStep: ...

    def report(self) -> GateReport: ...


class WatchRule(Protocol):
    """An alarm rule over a recorded run's frames (the gate's: gate.rule.GATE_RULE), for result.json's `watch`."""

    def alarmed(self, attack_p: np.ndarray) -> np.ndarray: ...

    def record(self) -> dict: ...


@dataclass(frozen=True)
class Schedule:
    """Attack frames start, start + interval, start + 2 interval, ... (interval 1 = continuous)."""

    interval: int = 1
    start: int = 0

    def __post_init__(self) -> None:
        if self.interval < 1 or self.start < 0:
            raise ValueError(f"schedule needs interval >= 1 and start >= 0, got interval {self.interval}, start {self.start}")

    def attacked(self, frame: int) -> bool:
        """Whether `frame` is an attacked frame."""
        return frame >= self.start and (frame - self.start) % self.interval == 0


__all__ = [
    "Agent",
    "Attack",
    "COMMANDS",
    "Control",
    "DETECTOR_LABELS",
    "Detector",
    "Gate",
    "GateReport",
    "GateStep",
    "Observation",
    "Route",
    "Schedule",
    "WatchRule",
    "WorldView",
]
