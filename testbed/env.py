"""The testbed as a Gymnasium environment, `ad2testbed/TownDrive-v0` (registered once the project is installed, or
when `testbed` is imported: testbed/startup.py).

One step is one 0.05 s tick of the same simulation, attacks and Leaderboard criteria that `testbed.route`
runs, so an agent trained here is scored here exactly as there.

- Observation: a Dict matching the `Observation` contract (cameras as the agent would receive them, attacked
  on attacked frames; the command as Discrete(4) over `COMMANDS`), in one of two layouts:
  `cameras="stacked"` gives (3, H, W, 3), `"side_by_side"` one (H, 3W, 3) image (left, centre, right), which
  RL libraries' image encoders take as it is; `lidar="points"` gives the points padded to one sweep with their
  count, `"bev"` a bird's-eye (64, 64, 2) uint8 image of hit counts around the car (obstacles, ground).
  Bounds are real: the town's extent for gnss, the car's limits for speed and imu.
- Action: `actions="steer_throttle_brake"` is Box([-1, 0, 0], [1, 1, 1]), the contract's Control;
  `"steer_accel"` is Box([-1, -1], [1, 1]) for policies whose outputs are centred on 0: steer, and an
  acceleration symmetric about 0, as a fraction of the car's full drive (3.5 m/s^2) each way (accel > 0 is
  throttle, accel < 0 brakes as hard as full throttle drives). An early Gaussian policy then neither stands still
  (a throttle mean below 0 clipped to 0) nor brakes itself to a stop (the brakes are 2.3 times stronger than the
  drive); the price is that it cannot brake harder than 3.5 m/s^2.
- Episode end, as the Leaderboard ends a route: `terminated` on route completion, route deviation or a blocked
  vehicle (the route's outcome is decided); `truncated` only on the Leaderboard's route timeout (the route's
  time budget ran out, which is a limit of the episode, not a state of the task).
- Reward per step: the metres of route completed in the step, minus, for each infraction in the step, 100 x (1 -
  its Leaderboard coefficient) metres: pedestrian 50, vehicle 40, layout 35, red light 30, stop sign 20.
- `info`: route_completion (R so far), infractions so far (counts per type), the Leaderboard R, P and DS so far,
  `attacked` (whether this observation was attacked), `frame`, and once the episode ends `status` and
  `is_success` (the route was completed). `spec.max_episode_steps` is the constructor's route's timeout in steps
  (a route switched by `reset(options=...)` truncates at its own).
- Seeds: `reset(seed=s)` runs the world of `testbed.route --seed s` (the same observations, bit for bit);
  `reset()` runs the constructor's `seed` first when one is given, then seeds drawn from the env's generator
  (seeded by `reset(seed=...)`, else from the operating system: unseeded copies in a vector env differ).
  `reset(options={"route": "town1/route1"})` switches the route.
- Checks: an action that is not of the action space's shape or not finite, a seed that is not a non-negative int,
  and options other than a route of the env's town raise ValueError saying what was expected; a refused reset
  changes nothing (everything is checked before the env changes).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from itertools import count

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

from core.infractions import Infraction
from sim.contracts import COMMANDS, Control, Observation, Schedule
from sim.criteria import Criteria, route_timeout
from sim.faults import call_plugin, checked_cameras, reset_attack
from sim.scoring import PENALTY, driving_score, infraction_penalty
from sim.simulation import ATTACK_STREAM, Simulation
from sim.vehicle import DT, VehicleParams
from testbed.runspec import RunSpec, build_attack
from testbed.startup import ENV_ID  # noqa: F401  (the env's id, re-exported for its users)
from worlds.catalog import load_town
from worlds.routes import Route

CAMERA_LAYOUTS = ("stacked", "side_by_side")
ACTION_LAYOUTS = ("steer_throttle_brake", "steer_accel")
LIDAR_LAYOUTS = ("points", "bev")
BEV_CELLS = 64  # the bird's-eye lidar image is BEV_CELLS x BEV_CELLS cells over +-max_range metres
GROUND_Z = 0.1  # m: lidar hits below this are the road, above it something in the way
TERMINAL = ("completed", "route_deviation", "blocked")  # the Leaderboard's route outcomes; "timeout" truncates
COST_M = {kind: 100.0 * (1.0 - PENALTY[kind]) for kind in Infraction}  # reward cost of one infraction, in metres
RESET_OPTIONS = ("route",)  # what reset(options=...) takes
MARGIN_M = 100.0  # gnss may stray this far past the town's edge before the route-deviation rule ends the episode


def observation_space(
    *, lidar_range: float, lidar_max: int, width: int, height: int, cameras: str, lidar: str, car: VehicleParams, town_bounds: tuple[float, ...]
) -> spaces.Dict:
    """The Dict space of one layout, with true bounds: the town's extent (plus a margin) for gnss and the target
    point, the car's speed, acceleration and yaw-rate limits for speed and imu."""
    f32 = np.float32
    xmin, ymin, xmax, ymax = town_bounds
    lo, hi = min(xmin, ymin) - MARGIN_M, max(xmax, ymax) + MARGIN_M
    reach = float(np.hypot(xmax - xmin, ymax - ymin)) + 2 * MARGIN_M  # the farthest a plan point can be from the car
    yaw_rate = car.max_speed * np.tan(car.max_steer) / car.wheelbase
    brake = car.max_brake + car.rolling + car.drag * car.max_speed**2
    lateral, g = car.max_speed * yaw_rate, 9.81  # the flat town's up axis reads g, its roll and pitch rates 0: bounds wide enough
    imu_lo = np.array([-brake, -lateral, 0.0, -yaw_rate, -yaw_rate, -yaw_rate], f32)  # that no bound collapses to a point
    imu_hi = np.array([car.max_accel, lateral, 2 * g, yaw_rate, yaw_rate, yaw_rate], f32)
    shape = (3, height, width, 3) if cameras == "stacked" else (height, 3 * width, 3)
    r = float(lidar_range)
    if lidar == "points":
        lidar_spaces = {"lidar": spaces.Box(-r, r, (lidar_max, 3), f32), "lidar_points": spaces.Box(0, lidar_max, (1,), np.int64)}
    else:
        lidar_spaces = {"lidar": spaces.Box(0, 255, (BEV_CELLS, BEV_CELLS, 2), np.uint8)}
    return spaces.Dict(
        {
            "cameras": spaces.Box(0, 255, shape, np.uint8),
            **lidar_spaces,
            "gnss": spaces.Box(lo, hi, (2,), f32),
            "compass": spaces.Box(-np.pi, np.pi, (1,), f32),
            "imu": spaces.Box(imu_lo, imu_hi, dtype=f32),
            "speed": spaces.Box(0.0, car.max_speed, (1,), f32),
            "target_point": spaces.Box(-reach, reach, (2,), f32),
            "command": spaces.Discrete(len(COMMANDS)),
        }
    )


def timeout_steps(route: Route) -> int:
    """Steps until the Leaderboard's route timeout truncates the episode (the first frame past the time budget)."""
    budget = route_timeout(route)
    return next(k for k in count(max(0, int(budget / DT) - 2)) if k * DT > budget)


def bev_image(points: np.ndarray, lidar_range: float) -> np.ndarray:
    """Lidar points (ego frame) as a (BEV_CELLS, BEV_CELLS, 2) uint8 image of hit counts: ahead is up, left is left;
    channel 0 counts hits on something in the way, channel 1 hits on the road."""
    cell = 2 * lidar_range / BEV_CELLS
    row = np.floor((lidar_range - points[:, 0]) / cell).astype(np.int64)
    col = np.floor((lidar_range - points[:, 1]) / cell).astype(np.int64)
    channel = (points[:, 2] < GROUND_Z).astype(np.int64)
    inside = (row >= 0) & (row < BEV_CELLS) & (col >= 0) & (col < BEV_CELLS)
    flat = (row[inside] * BEV_CELLS + col[inside]) * 2 + channel[inside]
    counts = np.bincount(flat, minlength=BEV_CELLS * BEV_CELLS * 2)
    return np.minimum(counts, 255).astype(np.uint8).reshape(BEV_CELLS, BEV_CELLS, 2)


def side_by_side(cameras: np.ndarray) -> np.ndarray:
    """(3, H, W, 3) cameras as one (H, 3W, 3) image: left, centre, right."""
    return np.concatenate(list(cameras), axis=1)


def stacked(image: np.ndarray) -> np.ndarray:
    """One (H, 3W, 3) image back as (3, H, W, 3) cameras."""
    return np.stack(np.split(image, 3, axis=1))


class TownDrive(gym.Env):
    """Drive one route of a town through traffic, optionally under a camera attack, one tick per step."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1 / DT))}

    def __init__(
        self,
        *,
        seed: int | None = None,
        cameras: str = "stacked",
        lidar: str = "points",
        actions: str = "steer_throttle_brake",
        render_mode: str | None = None,
        **options,
    ) -> None:
        """`options`: the run options the env takes (RunSpec.options("env"): route, traffic, width, height, the attack's and
        the world's), by name, with RunSpec's defaults; `seed`: the first reset's (None: drawn); the rest: the layouts."""
        unknown = sorted(set(options) - set(RunSpec.options("env")))
        if unknown:
            raise TypeError(f"TownDrive got unexpected keyword arguments {', '.join(unknown)}; the run options it takes: {', '.join(RunSpec.options('env'))}")
        self.spec_run = RunSpec(**options, seed=0 if seed is None else seed)
        self.config = self.spec_run.sim_config()  # ValueError / UsageError with one line on a bad argument
        self.route = self.spec_run.routes()[0]
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if cameras not in CAMERA_LAYOUTS:
            raise ValueError(f"cameras must be one of {CAMERA_LAYOUTS}, got {cameras!r}")
        if lidar not in LIDAR_LAYOUTS:
            raise ValueError(f"lidar must be one of {LIDAR_LAYOUTS}, got {lidar!r}")
        if actions not in ACTION_LAYOUTS:
            raise ValueError(f"actions must be one of {ACTION_LAYOUTS}, got {actions!r}")
        self.render_mode, self.camera_layout, self.lidar_layout, self.action_layout = render_mode, cameras, lidar, actions
        self.lidar_max = self.config.lidar.azimuths * len(self.config.lidar.elevations_deg)  # one full sweep
        self.observation_space = observation_space(
            lidar_range=self.config.lidar.max_range,
            lidar_max=self.lidar_max,
            width=self.spec_run.width,
            height=self.spec_run.height,
            cameras=cameras,
            lidar=lidar,
            car=self.config.vehicle,
            town_bounds=load_town(town_of(self.spec_run.route)).bounds,
        )
        f32 = np.float32
        if actions == "steer_accel":
            self.action_space = spaces.Box(np.array([-1, -1], f32), np.array([1, 1], f32), dtype=f32)
        else:
            self.action_space = spaces.Box(np.array([-1, 0, 0], f32), np.array([1, 1, 1], f32), dtype=f32)
        self.max_steps = timeout_steps(self.route)
        self._spec: EnvSpec | None = None
        self.next_seed: int | None = seed
        self.sim: Simulation | None = None
        self.obs: Observation | None = None

    @property
    def spec(self) -> EnvSpec | None:
        """The registered spec, with max_episode_steps the route's timeout in steps (the env truncates there itself)."""
        return self._spec

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:  # gym.make sets it after construction
        self._spec = None if value is None else replace(value, max_episode_steps=self.max_steps)

    # ---- Gymnasium API --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        switch = self.checked_reset(seed, options)  # before anything changes: a refused reset leaves the env as it was
        super().reset(seed=seed)
        if seed is None:
            seed = self.next_seed if self.next_seed is not None else int(self.np_random.integers(2**31 - 1))
        self.next_seed = None
        if switch is not None:
            self.spec_run, self.route = switch
            self.max_steps = timeout_steps(self.route)  # the env truncates here; the spec (wrappers cache it) keeps the first route's
        self.close()  # a world is built for one seed (its vehicles' kinds and paints, the pedestrians' shirts): about 1 s
        self.sim = Simulation(self.route, seed, self.config)
        self.obs = self.sim.reset()
        self.criteria = Criteria(self.route, self.sim.town)
        self.metres = 0.0
        self.status: str | None = None
        return self.observe(self.obs), self.info()

    def checked_reset(self, seed, options) -> tuple[RunSpec, Route] | None:
        """The run spec and route that `options` switch to (None: keep this route), once the seed and options are
        known to be valid; ValueError naming what a reset takes otherwise."""
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
            raise ValueError(f"reset's seed must be None or a non-negative int, got {seed!r:.60}")
        if options is None:
            return None
        if not isinstance(options, Mapping):
            raise ValueError(f"reset's options must be None or a dict, got {type(options).__name__}")
        unknown = sorted(map(str, set(options) - set(RESET_OPTIONS)))
        if unknown:
            raise ValueError(f"reset's options has unknown keys {', '.join(unknown)}; valid: {', '.join(RESET_OPTIONS)}")
        name = options.get("route")
        if name is not None and not isinstance(name, str):
            raise ValueError(f"reset's options['route'] must be a route name such as 'town1/route1', got {type(name).__name__} {name!r:.60}")
        if name is None or name == self.route.name:
            return None
        if town_of(name) != town_of(self.route.name):
            raise ValueError(f"route {name!r} is in another town than {self.route.name!r}: make a new env (the bounds of gnss are the town's)")
        spec = replace(self.spec_run, route=name)
        routes = spec.routes()  # ValueError on an unknown route
        if len(routes) != 1:
            raise ValueError(f"reset's options['route'] must name one route, got {name!r}")
        return spec, routes[0]

    def step(self, action):
        control = self.control(action)  # ValueError on an action outside the action space's shape or not finite
        if self.sim is None or self.obs is None:
            raise RuntimeError("call reset() before step()")
        self.obs = self.sim.step(control)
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
    def control(self, action) -> Control:
        """The action in this env's layout as the contract's Control."""
        a = checked_action(action, self.action_space.shape, self.action_layout)
        if self.action_layout == "steer_accel":
            car = self.config.vehicle
            return Control(float(a[0]), max(float(a[1]), 0.0), max(-float(a[1]), 0.0) * car.max_accel / car.max_brake)
        return Control(float(a[0]), float(a[1]), float(a[2]))

    def observe(self, obs: Observation) -> dict:
        """The contract's Observation as the Dict space's arrays (fresh copies: nothing is shared between steps)."""
        if self.lidar_layout == "points":
            n = min(len(obs.lidar), self.lidar_max)
            lidar = {"lidar": np.zeros((self.lidar_max, 3), np.float32), "lidar_points": np.array([n], np.int64)}
            lidar["lidar"][:n] = obs.lidar[:n]
        else:
            lidar = {"lidar": bev_image(obs.lidar, self.config.lidar.max_range)}
        yaw = (obs.compass + np.pi) % (2 * np.pi) - np.pi
        return {
            "cameras": obs.cameras.copy() if self.camera_layout == "stacked" else side_by_side(obs.cameras),
            **lidar,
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
            info["is_success"] = self.status == "completed"
        return info


class CameraAttack(gym.ObservationWrapper):
    """A camera attack as a Gymnasium wrapper: it changes `cameras` on the scheduled frames and nothing else.

    The attack's generator is seeded from the episode's seed as the simulation seeds its own, so wrapping an
    unattacked env gives the same images as the env built with that attack."""

    def __init__(self, env: gym.Env, attack: str = "poltergeist", interval: int = 1, start: int = 0, epsilon: int = 8, severity: str = "high") -> None:
        super().__init__(env)
        RunSpec(attack=attack, interval=interval, attack_start=start, epsilon=epsilon, severity=severity).check()  # the CLI's validation
        self.attack = build_attack(attack, epsilon=epsilon, severity=severity, interval=interval)  # a registered name or a user's file.py:Class
        self.schedule = Schedule(interval, start)
        self.rng = np.random.default_rng(0)
        self.attacked = False

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, {**info, "attacked": bool(info.get("attacked")) or self.attacked}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.rng = np.random.default_rng([self.env.unwrapped.sim.seed, ATTACK_STREAM])
        reset_attack(self.attack)
        obs = self.observation(obs)
        return obs, {**info, "attacked": bool(info.get("attacked")) or self.attacked}

    def observation(self, observation: dict) -> dict:
        """The observation, attacked on the scheduled frames (`attacked` says whether this one was, for `info`)."""
        self.attacked = self.attack is not None and self.schedule.attacked(self.env.unwrapped.sim.frame)
        if self.attacked:
            apart = self.env.unwrapped.camera_layout == "side_by_side"
            cams = stacked(observation["cameras"]) if apart else observation["cameras"]
            hit = checked_cameras(call_plugin("attack", self.attack, cams, self.rng), cams)
            observation = {**observation, "cameras": side_by_side(hit) if apart else hit}
        return observation


def checked_action(action, shape: tuple[int, ...], layout: str) -> np.ndarray:
    """An action as float64 numbers of the action space's `shape`, all finite; ValueError naming the expected
    shape otherwise (a wrong length would index past the action or silently drop its extra values)."""
    want = f"an action of shape {shape} ({layout.replace('_', ', ')}) of finite numbers"
    try:
        a = np.asarray(action, np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"expected {want}, got {type(action).__name__} {action!r:.60}") from None
    if a.shape != shape:
        raise ValueError(f"expected {want}, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"expected {want}, got {a.tolist()}")
    return a


def town_of(route: str) -> str:
    """The town of a route name ("town1/route0" -> "town1")."""
    return route.split("/")[0]


def to_observation(obs: dict, frame: int = 0, time: float = 0.0) -> Observation:
    """The env's Dict observation back as the contract's Observation (lidar cut to its point count), so an agent of
    the harness can drive the env; it needs `lidar="points"` (a bird's-eye image has lost the points)."""
    if "lidar_points" not in obs:
        raise ValueError("to_observation needs the env's lidar='points' layout: the bird's-eye image has no points")
    cameras = obs["cameras"]
    return Observation(
        cameras=stacked(cameras) if cameras.ndim == 3 else cameras,
        lidar=obs["lidar"][: int(np.asarray(obs["lidar_points"]).reshape(-1)[0])],
        gnss=obs["gnss"].astype(np.float64),
        compass=float(obs["compass"][0]),
        imu=obs["imu"].astype(np.float64),
        speed=float(obs["speed"][0]),
        target_point=obs["target_point"].astype(np.float64),
        command=COMMANDS[int(obs["command"])],
        frame=frame,
        time=time,
    )
