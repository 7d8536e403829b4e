"""The detector gate (SPEC 9): a Simplex-style wrapper that is itself an Agent. Every tick the detector
scores frame t against t-1; an alarm hands control from the learned agent to a fallback until
RELEASE consecutive frames are benign again.

Modes: `brake` stops in lane along the agent's last clean plan (agents.fallback.Brake); `hold` drops the
attacked frames and lets the agent drive on the last clean cameras (with the live lidar, speed and route
inputs) for at most HOLD_FRAMES, then brakes.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from agents.fallback import Brake
from testbed.contracts import Control, Observation

FALLBACKS = ("brake", "hold")
THRESHOLD = 0.5  # alarm when the detector's attack probability, 1 - P(benign), reaches this
RELEASE = 10  # consecutive benign frames (0.5 s) before control returns to the agent
HOLD_FRAMES = 40  # hold: longest drive on the last clean frame (2 s) before braking


class GatedAgent:
    """`agent` driving under `detector`'s watch, with `fallback` ("brake" or "hold") taking over on alarms.

    After each act(): `scores` holds the detector's class probabilities for the frame, `in_fallback` whether
    the fallback drove it; the runner records both."""

    def __init__(self, agent, detector, fallback: str = "brake", threshold: float = THRESHOLD, release: int = RELEASE,
                 hold_frames: int = HOLD_FRAMES) -> None:
        if fallback not in FALLBACKS:
            raise ValueError(f"unknown fallback {fallback!r}; valid: {', '.join(FALLBACKS)}")
        if not (0.0 < threshold <= 1.0) or release < 1 or hold_frames < 0:
            raise ValueError("threshold must be in (0, 1], release >= 1 and hold_frames >= 0")
        self.agent, self.detector, self.mode = agent, detector, fallback
        self.threshold, self.release, self.hold_frames = threshold, release, hold_frames
        self.name = f"{getattr(agent, 'name', type(agent).__name__)}+{getattr(detector, 'name', type(detector).__name__)}+{fallback}"
        self.privileged = bool(getattr(agent, "privileged", False))
        self.brake = Brake()
        self.reset_state()

    def reset_state(self) -> None:
        self.in_fallback = False
        self.benign_run = 0
        self.fallback_ticks = 0
        self.last_clean: Observation | None = None
        self.scores: np.ndarray | None = None
        self.detector_seconds = 0.0  # time spent in the detector, which the runner reports as its own stage

    def reset(self, route, rng: np.random.Generator) -> None:
        """Reset the agent, the detector and the gate's own state for a new route."""
        self.agent.reset(route, rng)
        self.detector.reset(route, rng)
        self.brake.reset()
        self.reset_state()

    def alarm(self, scores: np.ndarray) -> bool:
        """Whether the detector's scores for this frame raise an alarm."""
        return 1.0 - float(scores[0]) >= self.threshold

    def act(self, obs: Observation, *world) -> Control:
        t0 = time.perf_counter()
        self.scores = np.asarray(self.detector.observe(obs), float)
        self.detector_seconds += time.perf_counter() - t0
        if self.alarm(self.scores):
            if not self.in_fallback:
                self.in_fallback, self.fallback_ticks = True, 0
            self.benign_run = 0
        elif self.in_fallback:
            self.benign_run += 1
            if self.benign_run >= self.release:
                self.in_fallback = False
        if not self.in_fallback:
            self.last_clean = obs
            return self.agent.act(obs, *world)
        self.fallback_ticks += 1
        if self.mode == "hold" and self.last_clean is not None and self.fallback_ticks <= self.hold_frames:
            return self.agent.act(replace(obs, cameras=self.last_clean.cameras), *world)
        if self.fallback_ticks == 1 or (self.mode == "hold" and self.fallback_ticks == self.hold_frames + 1):  # the stop starts: the agent's latest plan
            self.brake.take_over(getattr(self.agent, "plan", None), obs.compass)
        return self.brake.act(obs)
