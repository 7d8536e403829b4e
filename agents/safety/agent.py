"""The `safety` agent: the network's waypoints, rule state and object density, then the safety controller."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agents.fuser.agent import Fuser, waypoint_speed
from agents.safety.controller import safe_speed
from agents.safety.steering import TurnController
from agents.safety.walkers import WalkerTracker
from sim.contracts import Control, Observation

WEIGHTS = Path(__file__).with_name("weights.safetensors")
V_MAX = 6.0  # m/s: InterFuser drives slower than the speed limit
RED_THRESHOLD = 0.3
STOP_THRESHOLD = 0.6
STOP_HOLD = 1.0  # s stood still at a stop sign
STOP_IGNORE = 6.0  # s after a completed stop during which the sign is ignored
NEAR_SPEED = 1.0  # m/s: the waypoints slow to below this near the stop line


class Safety(Fuser):
    """The InterFuser-style agent: the network's waypoints, rule state and object density, then InterFuser's safety
    controller on them."""

    name = "safety"
    train_command = "python -m agents.safety.train"
    extra_heads = True
    weights_file = WEIGHTS

    def reset(self, route, rng: np.random.Generator) -> None:
        super().reset(route, rng)
        self.controller = TurnController()
        self.walkers = WalkerTracker()
        self.still_since: float | None = None
        self.ignore_stop_until = -1.0

    def act(self, obs: Observation) -> Control:
        out = self.predict(obs)
        wps = out["waypoints"]
        red, stop = 1.0 / (1.0 + np.exp(-out["rule"]))
        walkers = self.walkers.update(obs.lidar, obs.speed, obs.compass)
        desired, emergency = safe_speed(out["path"], out["density"], obs.speed, v_max=V_MAX, tracked=walkers)
        wp_speed = waypoint_speed(wps)
        desired = min(desired, wp_speed)
        # The rule head fires up to 30 m (light) / 20 m (sign) before the line, where InterFuser's fires
        # at the line: it forces the stop once the waypoints themselves slow down for the line.
        near = wp_speed < NEAR_SPEED
        hold_red = red > RED_THRESHOLD and near
        if hold_red:
            desired = 0.0
        if obs.time >= self.ignore_stop_until and stop > STOP_THRESHOLD and near:
            desired = 0.0  # come to a full stop at the sign ...
            if obs.speed < 0.1:
                self.still_since = obs.time if self.still_since is None else self.still_since
                if obs.time - self.still_since >= STOP_HOLD:  # ... hold it, then go and ignore this sign
                    self.ignore_stop_until = obs.time + STOP_IGNORE
                    self.still_since = None
        else:
            self.still_since = None
        ctrl = self.controller(wps, obs.speed, desired_speed=desired, path=out["path"])
        if emergency:
            ctrl.throttle, ctrl.brake = 0.0, 1.0
        if hold_red:
            self.stuck = 0  # never creep into a red light
            return ctrl
        return self.creep(obs, ctrl)
