"""The detector gate: a Simplex-style wrapper that is itself an Agent. Every tick the detector
scores frame t against t-1, and the alarm rule (gate.rule: a frame is suspect at THRESHOLD, CONFIRM suspect
frames among the last WINDOW raise an alarm) judges it, frame by frame.

Modes: `brake` hands control to a minimal-risk stop on an alarm: in lane along the agent's last clean plan
(gate.fallback.Brake), unless the car is in or near a junction or a zebra (gate.stop_zones, from the route
plan), where the camera-free driver (agents.lidar.LidarDriver) drives on to the first place past it and
stops there. `lidar` hands control to the camera-free driver, which drives on along the route while the alarm
lasts. `hold` drops every suspect frame from the first one on: the agent drives on the last unsuspected
cameras (with the live lidar, speed and route inputs); once those are more than HOLD_FRAMES old, it brakes.
Every mode returns control to the agent after RELEASE frames in a row without an alarm (so an attack on
every 4th frame, whose single suspect frames hold drops, does not keep the car braking).

The runner reads a gate through sim.contracts.Gate: `last_step()` after each act(), `report()` at the end.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from agents.lidar import LidarDriver
from gate.challenge import ChallengeCheck, undo_gain
from gate.fallback import COMFORT_DECEL, Brake
from gate.rule import CONFIRM, THRESHOLD, WINDOW, AlarmRule
from gate.stop_zones import no_stop_zones
from sim.challenge import ExposureChallenge
from sim.contracts import Control, GateReport, GateStep, Observation
from sim.faults import call_plugin, checked_scores

FALLBACKS = ("brake", "hold", "lidar")
RELEASE = 10  # frames in a row without an alarm (0.5 s) before control returns to the agent
HOLD_FRAMES = 40  # hold: longest drive on the last clean frame (2 s) before braking


class GatedAgent:
    """`agent` driving under `detector`'s watch, with `fallback` ("brake" or "hold") taking over on alarms.

    After each act(): `scores` holds the detector's class probabilities for the frame, `suspect` and `alarmed`
    the gate's verdicts, `in_fallback` whether the agent was kept from the live frame; the runner records them
    from `last_step()`."""

    def __init__(
        self,
        agent,
        detector,
        fallback: str = "brake",
        threshold: float = THRESHOLD,
        confirm: int = CONFIRM,
        window: int = WINDOW,
        release: int = RELEASE,
        hold_frames: int = HOLD_FRAMES,
        challenge: ExposureChallenge | None = None,
        lidar_check=None,
    ) -> None:
        if fallback not in FALLBACKS:
            raise ValueError(f"unknown fallback {fallback!r}; valid: {', '.join(FALLBACKS)}")
        if release < 1 or hold_frames < 0:
            raise ValueError(f"the gate needs release >= 1 and hold_frames >= 0, got {release} and {hold_frames}")
        self.rule = AlarmRule(threshold, confirm, window)
        self.agent, self.detector, self.mode = agent, detector, fallback
        self.release, self.hold_frames = release, hold_frames
        self.name = f"{getattr(agent, 'name', type(agent).__name__)}+{getattr(detector, 'name', type(detector).__name__)}+{fallback}"
        self.privileged = bool(getattr(agent, "privileged", False))
        self.brake, self.driver = Brake(), LidarDriver()
        self.check = None if challenge is None else ChallengeCheck(challenge)  # the camera challenge, when the run has one
        self.lidar_check = lidar_check  # the cameras against the lidar (detectors.lidar_check.LidarCheck: margin(cameras, lidar)), or None
        self.zones: list[tuple[float, float]] = []
        self.has_route = False  # reset() hands the route plan; without one (unit tests) the fallback is the stop in lane
        self.reset_state()

    @property
    def learned_files(self) -> dict[str, str]:
        """The agent's and the detector's learned files (result.json records them)."""
        own = {} if self.lidar_check is None else self.lidar_check.learned_files
        return {**getattr(self.agent, "learned_files", {}), **getattr(self.detector, "learned_files", {}), **own}

    def settings(self) -> dict:
        """The gate's rule, as result.json records it."""
        out = {**self.rule.record(), "release": self.release, "hold_frames": self.hold_frames}
        if self.check is not None:
            out["challenge"] = self.check.challenge.delta
        if self.lidar_check is not None:
            out["lidar_check"] = {"confidence": self.lidar_check.confidence, "wedges": self.lidar_check.wedges}
        return out

    def last_step(self) -> GateStep:
        """What the gate made of the frame it just answered (sim.contracts.Gate)."""
        fallback = None
        if self.in_fallback:
            fallback = ("lidar" if self.driving_on else "brake") if self.braking else "hold (frame dropped)"
        return GateStep(
            scores=self.scores,
            alarmed=self.alarmed,
            in_fallback=self.in_fallback,
            fallback=fallback,
            stopping=self.braking,
            failed_check=self.failed_check,
            alarm_check=self.alarm_check,
        )

    def report(self) -> GateReport:
        """What result.json records of the gate after a run (sim.contracts.Gate)."""
        return GateReport(
            agent=self.agent,
            detector=self.detector,
            fallback=self.mode,
            settings=self.settings(),
            threshold=self.rule.threshold,
            detector_seconds=self.detector_seconds,
        )

    def reset_state(self) -> None:
        self.suspect = self.alarmed = self.braking = self.in_fallback = self.driving_on = False
        self.failed_check: str | None = None  # the gate's own check this frame failed, if any
        self.since_fault = self.rule.window  # frames since one of the gate's own checks last failed
        self.fault: str | None = None  # which check that was
        self.alarm_check: str | None = None  # the check the frame's alarm stands on (one failed within the window), or None
        if self.check is not None:
            self.check.reset()
        self.suspect_run = self.quiet = 0  # suspect frames in a row (how old the last clean frame is); frames in a row without an alarm
        self.stream = self.rule.stream()  # the rule over the frames of this route
        self.last_clean: Observation | None = None
        self.scores: np.ndarray | None = None
        self.detector_seconds = 0.0  # time spent in the detector, which the runner reports as its own stage

    def reset(self, route, rng: np.random.Generator) -> None:
        """Reset the agent, the detector and the gate's own state for a new route."""
        call_plugin("agent", self.agent.reset, route, rng)
        call_plugin("detector", self.detector.reset, route, rng)
        self.brake.reset()
        self.has_route = route is not None
        if self.has_route:  # the camera-free driver keeps its place on the route every tick, ready to take over
            self.driver.reset(route)
            self.zones = no_stop_zones(route)
        self.reset_state()

    def judge(self, obs: Observation) -> None:
        """Score the frame and update the verdicts: suspect, alarmed, and whether the brake drives."""
        t0 = time.perf_counter()
        self.scores = checked_scores(call_plugin("detector", self.detector.observe, obs))  # a fault is the detector's, not the agent's
        if self.failed_check is None and self.lidar_check is not None and self.lidar_check.margin(obs.cameras, obs.lidar) >= 1.0:
            self.failed_check = "lidar"
        self.detector_seconds += time.perf_counter() - t0
        self.since_fault = 0 if self.failed_check else self.since_fault + 1
        self.fault = self.failed_check or self.fault
        attack_p = 1.0 if self.failed_check else 1.0 - float(self.scores[0])  # the attack probability, 1 - P(benign)
        self.suspect, self.alarmed = self.stream.push(attack_p)
        self.suspect_run = self.suspect_run + 1 if self.suspect else 0
        self.quiet = 0 if self.alarmed else self.quiet + 1
        if not self.suspect:
            self.last_clean = obs
        s = self.driver.locate(obs)[2] if self.has_route else None
        if self.braking and self.quiet >= self.release:
            self.braking = self.driving_on = False
        self.alarm_check = self.fault if self.alarmed and self.since_fault < self.rule.window else None
        not_live = self.alarm_check is not None  # the alarm's window holds a frame a check of the cameras' own failed
        held_too_long = self.suspect_run > self.hold_frames or (self.suspect and self.last_clean is None)
        start = self.alarmed if self.mode in ("brake", "lidar") else not_live or held_too_long
        if start and not self.braking:
            self.braking = True
            self.take_over(obs, s, not_live)

    def take_over(self, obs: Observation, s: float | None, not_live: bool = False) -> None:
        """Hand control to the fallback: the camera-free driver (`lidar`; a camera that is not live or not the world,
        whatever the mode, since the cameras no longer say where the car is; or a stop that must not fall in a junction
        or on a zebra: it drives on to the end of that zone), else the stop in lane along the agent's latest plan."""
        rest = None if s is None else s + obs.speed**2 / (2 * COMFORT_DECEL)  # where a stop in lane would come to rest
        zone = next((hi for lo, hi in self.zones if rest is not None and lo <= rest and s <= hi), None)
        drive_on = self.mode == "lidar" or not_live
        self.driving_on = self.has_route and (drive_on or zone is not None)
        if self.driving_on:
            self.driver.stop_at = None if drive_on else zone
        else:
            self.brake.take_over(getattr(self.agent, "plan", None), obs.compass)

    def answer_challenge(self, obs: Observation) -> Observation:
        """With a camera challenge: check the frame honours it (else `failed_check` is "challenge") and divide its gain
        out, so the detector and the agent see the frame as the camera would unchallenged; without one, the frame as it is."""
        self.failed_check = None
        if self.check is None:
            return obs
        if self.check.observe(obs.frame, obs.cameras):
            self.failed_check = "challenge"
        return replace(obs, cameras=undo_gain(obs.cameras, self.check.challenge.gain(obs.frame)))

    def act(self, obs: Observation, *world) -> Control:
        obs = self.answer_challenge(obs)
        self.judge(obs)
        self.in_fallback = self.braking or (self.mode == "hold" and self.suspect)
        if self.braking:
            return self.driver.act(obs) if self.driving_on else self.brake.act(obs)
        if self.in_fallback:  # hold: the suspect frame is dropped
            return self.agent.act(replace(obs, cameras=self.last_clean.cameras), *world)
        return self.agent.act(obs, *world)
