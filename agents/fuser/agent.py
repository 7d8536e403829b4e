"""The `fuser` agent: the network's waypoints turned into control by TransFuser's PID controller."""

from __future__ import annotations

import os
from collections import deque
from pathlib import Path

import numpy as np
import torch

from agents.fuser.model import FuserNet
from agents.fuser.numpy_net import NumpyFuserNet, normalise
from agents.inputs import StillClock, camera_input, lidar_bev, measurements, obstacle_ahead
from agents.registry import AgentLoadError
from core.weights import learned_file
from core.weights import load_weights as _load_weights
from sim.contracts import Control, Observation
from sim.vehicle import VehicleParams
from worlds.geometry import arc_lengths
from worlds.routes import Route

WEIGHTS = Path(__file__).with_name("weights.safetensors")
STUCK_TICKS = 400  # 20 s stood still (longer than a red phase) ...
CREEP_TICKS = 20  # ... then creep forward for 1 s, as TransFuser's agent does, if the lidar sees the way clear
CREEP_THROTTLE = 0.5


class WeightsError(AgentLoadError):
    """A learned agent's weights are missing or unreadable (one line, naming the training command)."""


def load_weights(model: torch.nn.Module, path: Path, train_command: str, *, new_heads: tuple[str, ...] = ()) -> dict:
    """Load a learned agent's safetensors weights into `model` (core.weights); returns the JSON card; WeightsError on any problem."""
    return _load_weights(model, path, train_command, error=WeightsError, new_heads=new_heads)


class PID:
    """PID with the integral as the mean over a window of the last n errors (TransFuser's)."""

    def __init__(self, kp: float, ki: float, kd: float, n: int = 20) -> None:
        self.kp, self.ki, self.kd = kp, ki, kd
        self.window = deque([0.0] * n, maxlen=n)

    def step(self, error: float) -> float:
        self.window.append(error)
        integral = float(np.mean(self.window))
        derivative = self.window[-1] - self.window[-2]
        return self.kp * error + self.ki * integral + self.kd * derivative


def waypoint_speed(wps: np.ndarray) -> float:
    """The speed the waypoints ask for: the distance between the first two (0.5 s apart) per second."""
    return float(np.linalg.norm(wps[0] - wps[1]) * 2.0)


AIM_TIME = 0.75  # s: TransFuser's aim, the midpoint of the 0.5 s and 1 s waypoints ...
AIM_RANGE = (3.0, 8.0)  # ... taken on the path, at least 3 m ahead so a slow car still turns in


def path_aim(path: np.ndarray, speed: float) -> np.ndarray:
    """The point of the predicted path (points 1 m apart) AIM_TIME ahead at the current speed, within AIM_RANGE."""
    d = float(np.clip(AIM_TIME * speed, *AIM_RANGE))
    line = np.vstack([[0.0, 0.0], path])  # from the ego
    acc = arc_lengths(line)
    return np.array([np.interp(d, acc, line[:, 0]), np.interp(d, acc, line[:, 1])])


CARLA_MAX_STEER = 70.0  # deg: CARLA's default wheel angle at steer 1 (WheelPhysicsControl.max_steer_angle)
# TransFuser's turn gains were tuned for that wheel; ours turns at most VehicleParams.max_steer (45 deg),
# so the same steer command would give 45/70 of the wheel angle and the car would run wide in every
# tight turn (a 6.5 m right turn came out at about 12 m). The command is rescaled to CARLA's wheel angle.
STEER_SCALE = CARLA_MAX_STEER / float(np.degrees(VehicleParams().max_steer))


class WaypointController:
    """TransFuser's controller: speed from the first two waypoints; steer at their midpoint,
    or, given the predicted path, at the path point as far ahead (TransFuser++'s decoupling).
    The turn PID's output is scaled by STEER_SCALE, so it asks for the wheel angle it would in CARLA."""

    def __init__(self) -> None:
        self.turn = PID(1.25, 0.75, 0.3, 20)
        self.speed = PID(5.0, 0.5, 1.0, 20)

    def __call__(self, wps: np.ndarray, speed: float, desired_speed: float | None = None, path: np.ndarray | None = None) -> Control:
        desired = waypoint_speed(wps) if desired_speed is None else desired_speed
        brake = desired < 0.4 or (speed / max(desired, 1e-6)) > 1.1
        delta = float(np.clip(desired - speed, 0.0, 0.25))
        throttle = float(np.clip(self.speed.step(delta), 0.0, 0.75))
        aim = (wps[0] + wps[1]) / 2.0 if path is None else path_aim(path, speed)
        return Control(steer=self.steer(aim, speed), throttle=0.0 if brake else throttle, brake=1.0 if brake else 0.0)

    def steer(self, aim: np.ndarray, speed: float) -> float:
        """TransFuser's turn PID on the angle to the aim point (ego frame), in units of 90 degrees."""
        angle = float(np.degrees(np.arctan2(aim[1], aim[0])) / 90.0)
        if speed < 0.01:
            angle = 0.0  # standing still: keep the integral from winding up
        return float(np.clip(self.turn.step(angle) * STEER_SCALE, -1.0, 1.0))


class Fuser:
    """Learned agent: sees only the Observation."""

    name = "fuser"
    train_command = "python -m agents.fuser.train"
    extra_heads = False
    weights_file = WEIGHTS

    def __init__(self, weights: Path | None = None) -> None:
        torch.set_num_threads(1)
        self.net = FuserNet(extra_heads=self.extra_heads)
        path = Path(weights) if weights else self.default_weights()
        self.card = load_weights(self.net, path, self.train_command)
        self.learned_files = learned_file(path)  # result.json records what the run loaded
        self.net.eval()
        self.infer = NumpyFuserNet(self.net)  # drives in numpy: the same bits on any x86-64 CPU (numpy_net)

    @classmethod
    def default_weights(cls) -> Path:
        """The shipped weights, or `$AD2_WEIGHTS_DIR/NAME.safetensors` when that variable is set."""
        folder = os.environ.get("AD2_WEIGHTS_DIR")
        return Path(folder) / f"{cls.name}.safetensors" if folder else cls.weights_file

    def reset(self, route: Route, rng: np.random.Generator) -> None:
        self.plan = None
        self.controller = WaypointController()
        self.clock = StillClock()
        self.stuck, self.creep_left = 0, 0

    def creep(self, obs: Observation, ctrl: Control) -> Control:
        """TransFuser's unstick rule: after STUCK_TICKS at a standstill, creep while the lidar box ahead is empty."""
        self.stuck = self.stuck + 1 if obs.speed < 0.1 else 0
        if self.stuck > STUCK_TICKS and self.creep_left == 0:
            self.creep_left, self.stuck = CREEP_TICKS, 0
        if self.creep_left > 0:
            self.creep_left -= 1
            if not obstacle_ahead(obs.lidar, reach=6.5, half_width=1.6):  # the box 2.5-9 m ahead
                return Control(steer=ctrl.steer, throttle=CREEP_THROTTLE, brake=0.0)
        return ctrl

    def predict(self, obs: Observation) -> dict[str, np.ndarray]:
        """The network's outputs for one observation (waypoints, path; safety's rule and density too)."""
        cams, bev = camera_input(obs.cameras)[None], lidar_bev(obs.lidar)[None]
        meas = measurements(obs, self.clock(obs.speed, obs.time))[None]
        out = {k: v[0] for k, v in self.infer(*normalise(cams, bev, meas)).items()}
        self.plan = out["path"]  # the latest planned path (ego frame): a detector gate's fallback follows it
        return out

    def act(self, obs: Observation) -> Control:
        out = self.predict(obs)
        return self.creep(obs, self.controller(out["waypoints"], obs.speed, path=out["path"]))
