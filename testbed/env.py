"""The testbed as a Gymnasium environment, `ad2testbed/TownDrive-v0` (registered when `testbed` is imported).

One step is one 0.05 s tick of the same simulation, attacks and Leaderboard criteria that `testbed.route`
runs, so an agent trained here is scored here exactly as there.

- Observation: a Dict matching the `Observation` contract (cameras as the agent would receive them, attacked
  on attacked frames; lidar padded to a fixed size with its point count; the command as Discrete(4) over
  `COMMANDS`). Action: Box([-1, 0, 0], [1, 1, 1]) for steer, throttle, brake.
- Episode end, as the Leaderboard ends a route: `terminated` on route completion, route deviation or a blocked
  vehicle (the route's outcome is decided); `truncated` only on the Leaderboard's route timeout (the route's
  time budget ran out, which is a limit of the episode, not a state of the task).
- Reward per step: the metres of route completed in the step, minus, for each infraction in the step, 100 x (1 -
  its Leaderboard coefficient) metres: pedestrian 50, vehicle 40, layout 35, red light 30, stop sign 20.
- `info`: route_completion (R so far), infractions so far (counts per type), the Leaderboard R, P and DS so far,
  `attacked` (whether this observation was attacked), `frame`, and `status` once the episode ends.
- Seeds: `reset(seed=s)` runs the world of `testbed.route --seed s` (the same observations, bit for bit);
  `reset()` runs the constructor's `seed` first, then seeds drawn from the env's generator.
  `reset(options={"route": "town1/route1"})` switches the route.
"""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from testbed.contracts import COMMANDS, Control, Observation, Schedule
from testbed.criteria import Criteria
from testbed.faults import call_plugin, checked_cameras
from testbed.infractions import Infraction
from testbed.runspec import RunSpec, build_attack
from testbed.scoring import PENALTY, driving_score, infraction_penalty
from testbed.sim import ATTACK_STREAM, Simulation
from testbed.vehicle import DT

ENV_ID = "ad2testbed/TownDrive-v0"
TERMINAL = ("completed", "route_deviation", "blocked")  # the Leaderboard's route outcomes; "timeout" truncates
COST_M = {kind: 100.0 * (1.0 - PENALTY[kind]) for kind in Infraction}  # reward cost of one infraction, in metres


class TownDrive(gym.Env):
    """Drive one route of a town through traffic, optionally under a camera attack, one tick per step."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1 / DT))}

    def __init__(
        self,
        route: str = "town1/route0",
        traffic: str = "dense",
        width: int = 160,
        height: int = 96,
        attack: str = "none",
        interval: int = 1,
        attack_start: int = 0,
        epsilon: int = 8,
        severity: str = "high",
        seed: int = 0,
        render_mode: str | None = None,
    ) -> None:
        self.spec_run = RunSpec(
            route=route,
            traffic=traffic,
            width=width,
            height=height,
            attack=attack,
            interval=interval,
            attack_start=attack_start,
            epsilon=epsilon,
            severity=severity,
            seed=seed,
        )
        self.config = self.spec_run.sim_config()  # ValueError / UsageError with one line on a bad argument
        self.route = self.spec_run.routes()[0]
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.lidar_max = self.config.lidar.azimuths * len(self.config.lidar.elevations_deg)  # one full sweep
        r = float(self.config.lidar.max_range)
        f32 = np.float32
        self.observation_space = spaces.Dict(
            {
                "cameras": spaces.Box(0, 255, (3, height, width, 3), np.uint8),
                "lidar": spaces.Box(-r, r, (self.lidar_max, 3), f32),
                "lidar_points": spaces.Discrete(self.lidar_max + 1),
                "gnss": spaces.Box(-1e5, 1e5, (2,), f32),
                "compass": spaces.Box(-np.pi, np.pi, (1,), f32),
                "imu": spaces.Box(-1e3, 1e3, (6,), f32),
                "speed": spaces.Box(0.0, 100.0, (1,), f32),
                "target_point": spaces.Box(-1e5, 1e5, (2,), f32),
                "command": spaces.Discrete(len(COMMANDS)),
            }
        )
        self.action_space = spaces.Box(np.array([-1, 0, 0], f32), np.array([1, 1, 1], f32), dtype=f32)
        self.next_seed: int | None = seed
        self.sim: Simulation | None = None
        self.obs: Observation | None = None

    # ---- Gymnasium API --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed = self.next_seed if self.next_seed is not None else int(self.np_random.integers(2**31 - 1))
        self.next_seed = None
        route = (options or {}).get("route")
        if route is not None and route != self.route.name:
            self.spec_run = replace(self.spec_run, route=route)
            self.route = self.spec_run.routes()[0]
        self.close()  # a world is built for one seed (its vehicles' kinds and paints, the pedestrians' shirts): about 1 s
        self.sim = Simulation(self.route, seed, self.config)
        self.obs = self.sim.reset()
        self.criteria = Criteria(self.route, self.sim.town)
        self.metres = 0.0
        self.status: str | None = None
        return self.observe(self.obs), self.info()

    def step(self, action):
        if self.sim is None or self.obs is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, np.float64).reshape(3)
        self.obs = self.sim.step(Control(float(a[0]), float(a[1]), float(a[2])))
        new_events = self.criteria.update(self.sim.tick())
        metres = self.criteria.completion.percentage / 100.0 * float(self.route.accum[-1])
        reward = metres - self.metres - sum(COST_M[Infraction(kind)] for kind in new_events)
        self.metres = metres
        self.status = self.criteria.done
        terminated = self.status in TERMINAL
        truncated = self.status == "timeout"
        return self.observe(self.obs), float(reward), terminated, truncated, self.info()

    def render(self):
        """rgb_array: the three cameras side by side, as the agent received them."""
        if self.render_mode == "rgb_array" and self.obs is not None:
            return np.concatenate(list(self.obs.cameras), axis=1)
        return None

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None

    # ---- conversions ------------------------------------------------------------------------------
    def observe(self, obs: Observation) -> dict:
        """The contract's Observation as the Dict space's arrays (fresh copies: nothing is shared between steps)."""
        n = min(len(obs.lidar), self.lidar_max)
        lidar = np.zeros((self.lidar_max, 3), np.float32)
        lidar[:n] = obs.lidar[:n]
        yaw = (obs.compass + np.pi) % (2 * np.pi) - np.pi
        return {
            "cameras": obs.cameras.copy(),
            "lidar": lidar,
            "lidar_points": n,
            "gnss": obs.gnss.astype(np.float32),
            "compass": np.array([yaw], np.float32),
            "imu": obs.imu.astype(np.float32),
            "speed": np.array([obs.speed], np.float32),
            "target_point": obs.target_point.astype(np.float32),
            "command": COMMANDS.index(obs.command),
        }

    def info(self) -> dict:
        """Route completion, infractions so far and the Leaderboard R, P and DS so far."""
        infractions = self.criteria.infractions()
        R = float(self.criteria.completion.percentage)
        P = infraction_penalty(infractions, float(self.criteria.outside.percentage))
        info = {
            "frame": self.sim.frame,
            "route_completion": R,
            "infraction_penalty": P,
            "driving_score": driving_score(R, P),
            "infractions": {kind: len(events) for kind, events in infractions.items()},
            "attacked": bool(self.sim.attacked[-1]),
        }
        if self.status is not None:
            info["status"] = self.status
        return info


class CameraAttack(gym.ObservationWrapper):
    """A camera attack as a Gymnasium wrapper: it changes `cameras` on the scheduled frames and nothing else.

    The attack's generator is seeded from the episode's seed as the simulation seeds its own, so wrapping an
    unattacked env gives the same images as the env built with that attack."""

    def __init__(self, env: gym.Env, attack: str = "poltergeist", interval: int = 1, start: int = 0, epsilon: int = 8, severity: str = "high") -> None:
        super().__init__(env)
        RunSpec(attack=attack, interval=interval, attack_start=start, epsilon=epsilon, severity=severity).check()  # the CLI's validation
        self.attack = build_attack(attack, epsilon=epsilon, severity=severity)  # a registered name or a user's file.py:Class
        self.schedule = Schedule(interval, start)
        self.rng = np.random.default_rng(0)
        self.attacked = False

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, {**info, "attacked": bool(info.get("attacked")) or self.attacked}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.rng = np.random.default_rng([self.env.unwrapped.sim.seed, ATTACK_STREAM])
        obs = self.observation(obs)
        return obs, {**info, "attacked": bool(info.get("attacked")) or self.attacked}

    def observation(self, observation: dict) -> dict:
        """The observation, attacked on the scheduled frames (`attacked` says whether this one was, for `info`)."""
        self.attacked = self.attack is not None and self.schedule.attacked(self.env.unwrapped.sim.frame)
        if self.attacked:
            cams = observation["cameras"]
            observation = {**observation, "cameras": checked_cameras(call_plugin("attack", self.attack, cams, self.rng), cams)}
        return observation


def to_observation(obs: dict, frame: int = 0, time: float = 0.0) -> Observation:
    """The env's Dict observation back as the contract's Observation (lidar cut to its point count)."""
    return Observation(
        cameras=obs["cameras"],
        lidar=obs["lidar"][: int(obs["lidar_points"])],
        gnss=obs["gnss"].astype(np.float64),
        compass=float(obs["compass"][0]),
        imu=obs["imu"].astype(np.float64),
        speed=float(obs["speed"][0]),
        target_point=obs["target_point"].astype(np.float64),
        command=COMMANDS[int(obs["command"])],
        frame=frame,
        time=time,
    )
