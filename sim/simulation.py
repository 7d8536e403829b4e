"""The simulation: fixed 0.05 s steps in lock-step with the agent, sensors, ego dynamics, collisions."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from sim.challenge import ExposureChallenge
from sim.collision import STATIC_ID, StaticWorld
from sim.contracts import Attack, Control, Observation, Schedule, WorldView
from sim.criteria import Tick
from sim.events import EventRunner, plan_events
from sim.faults import call_plugin, checked_cameras, reset_attack
from sim.lights import light_states
from sim.planner import RoutePlanner, to_ego
from sim.sensors import CameraConfig, CameraRig, Lidar, LidarConfig, imu_reading, sensor_effects
from sim.traffic import PRESETS, Traffic
from sim.vehicle import DT, VehicleParams, VehicleState, step_vehicle, stopped
from worlds.catalog import load_town
from worlds.geometry import box_corners
from worlds.routes import Route
from worlds.scene import Scene
from worlds.town import Town

TRAFFIC_PRESETS = tuple(PRESETS)
ATTACK_STREAM = 0xA77  # the attack's generator is default_rng([seed, ATTACK_STREAM])
SENSOR_STREAM = 0x5E7  # the camera noise's generator
WALKER_FREEZE = 5.0  # s a pedestrian the ego hits stands still (once per contact)


@dataclass(frozen=True)
class SimConfig:
    """What a simulation is built with besides its route and seed: sensors, GNSS noise, traffic, vehicle, and the camera
    attack with its schedule."""

    camera: CameraConfig = CameraConfig()
    lidar: LidarConfig = LidarConfig()
    gnss_sigma: float = 0.1
    traffic: str = "dense"
    vehicle: VehicleParams = VehicleParams()
    blank_cameras: bool = False  # replace every camera image by mid-grey (does the agent use its cameras?)
    attack: Attack | None = None  # applied to the cameras only
    schedule: Schedule = Schedule()
    challenge: ExposureChallenge | None = None  # the gate's per-frame exposure pattern (sim.challenge); None: a fixed exposure


@dataclass
class StageTimes:
    """Seconds spent per stage, accumulated over the run (for `testbed.bench`)."""

    totals: dict = field(default_factory=dict)

    def add(self, stage: str, seconds: float) -> None:
        self.totals[stage] = self.totals.get(stage, 0.0) + seconds


class Simulation:
    """One route's world. `reset()` then `step(control)` per tick; each returns the new Observation."""

    def __init__(self, route: Route, seed: int, config: SimConfig = SimConfig(), scene: Scene | None = None) -> None:
        self.route, self.seed, self.cfg = route, seed, config
        self.town: Town = load_town(route.name.split("/")[0])
        self.scene = scene or Scene(self.town)
        self.cameras = CameraRig(self.scene, config.camera)
        self.lidar = Lidar(self.scene.ray_client, config.lidar)
        self.static = StaticWorld.from_town(self.town)
        self.traffic = Traffic(self.town, self.scene, config.traffic, np.random.default_rng([seed, 0x7AF]))
        self.times = StageTimes()
        self.control_clipped = 0
        self.control_nonfinite = 0
        self.frame, self.time = 0, 0.0  # what a run that ends before reset() (Ctrl-C in an agent's reset) reports
        self.attacked: list[bool] = []
        self.min_alive = (0, 0)
        self.events = EventRunner(route, [])

    # ---- lifecycle ---------------------------------------------------------------------
    def reset(self) -> Observation:
        """Place the ego at the route start, at rest, and return the first observation."""
        self.rng = np.random.default_rng([self.seed, 0x5E5])
        wp, fwd = self.route.waypoints[0], self.route.forward[0]
        self.ego = VehicleState(float(wp[0]), float(wp[1]), float(np.arctan2(fwd[1], fwd[0])))
        self.frame, self.time = 0, 0.0
        self.planner = RoutePlanner(self.route.plan)
        self.collisions: list[tuple[int, str]] = []
        self._lidar_prev = np.zeros((0, 3))
        self._update_lights()
        self.attack_rng = np.random.default_rng([self.seed, ATTACK_STREAM])
        self.sensor_rng = np.random.default_rng([self.seed, SENSOR_STREAM])
        reset_attack(self.cfg.attack)
        self.attacked: list[bool] = []
        self.perturbation: list[float] = []  # with an attack: each frame's mean |attacked - clean| in grey levels
        self.traffic.rng = np.random.default_rng([self.seed, 0x7AF])
        self.traffic.reset(np.array([self.ego.x, self.ego.y]))
        events = plan_events(self.route, self.town, np.random.default_rng([self.seed, 0xE7E]), self.traffic.conflicts) if self.cfg.traffic != "none" else []
        self.events = EventRunner(self.route, events)
        self.min_alive = self.traffic.alive
        self.obs = self._observe()
        return self.obs

    def close(self) -> None:
        self.scene.close()

    # ---- one tick ----------------------------------------------------------------------
    def sanitize(self, c: Control) -> tuple[float, float, float]:
        """Clip control to its ranges, counting clips; NaN or inf becomes full brake."""
        vals = np.array([c.steer, c.throttle, c.brake], dtype=float)
        if not np.all(np.isfinite(vals)):
            self.control_nonfinite += 1
            return 0.0, 0.0, 1.0
        lo, hi = np.array([-1.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0])
        clipped = np.clip(vals, lo, hi)
        if np.any(clipped != vals):
            self.control_clipped += 1
        return float(clipped[0]), float(clipped[1]), float(clipped[2])

    def step(self, control: Control) -> Observation:
        """Apply the agent's control for one 0.05 s step and return the next observation."""
        t0 = time.perf_counter()
        steer, throttle, brake = self.sanitize(control)
        p = self.cfg.vehicle
        new = step_vehicle(self.ego, steer, throttle, brake, p)
        touching = {actor_id for actor_id, _ in self.collisions}  # what the ego's proposed pose overlapped on the last tick
        self.collisions = []
        self.frame += 1
        self.time = self.frame * DT
        self._update_lights()
        t1 = time.perf_counter()
        self.events.step(self.frame, self.time, new, self.traffic)
        self.traffic.step(self.time, new, self.light_states)
        alive = self.traffic.alive
        self.min_alive = (min(self.min_alive[0], alive[0]), min(self.min_alive[1], alive[1]))
        t2 = time.perf_counter()
        box = box_corners(new.x, new.y, new.yaw, p.length, p.width)
        centre = np.array([new.x, new.y])
        if self.static.hits(box, centre, 0.5 * np.hypot(p.length, p.width)):
            self.collisions.append((STATIC_ID, "static"))
        for actor_id, kind, actor in self.traffic.ego_hits(box, centre):
            self.collisions.append((actor_id, kind))
            if actor_id in touching:
                continue  # the contact goes on: the actor was stopped when it began (renewing it held both forever)
            if kind == "vehicle":
                actor.v = 0.0
            else:
                actor.frozen_until = self.time + WALKER_FREEZE
        if self.collisions:
            new = stopped(self.ego)
        self.ego = new
        self.times.add("physics", (t1 - t0) + (time.perf_counter() - t2))
        self.times.add("traffic", t2 - t1)
        self.obs = self._observe()
        return self.obs

    def _update_lights(self) -> None:
        self.light_states = light_states(self.town, self.time)
        for k, state in enumerate(self.light_states):
            self.scene.set_light(k, state)

    def _observe(self) -> Observation:
        e = self.ego
        t0 = time.perf_counter()
        if self.cfg.blank_cameras:
            cams = np.full((3, self.cfg.camera.height, self.cfg.camera.width, 3), 128, np.uint8)
        else:
            cam = self.cfg.camera
            exposure = cam.exposure if self.cfg.challenge is None else cam.exposure * self.cfg.challenge.gain(self.frame)
            cams = sensor_effects(self.cameras.render(e.x, e.y, e.yaw), exposure, cam.noise, self.sensor_rng)
        t1 = time.perf_counter()
        hit = self.cfg.attack is not None and self.cfg.schedule.attacked(self.frame)
        if hit:  # a user attack's fault, or output that breaks the contract, is a PluginFault("attack")
            clean = cams.copy()  # an attack may change its input in place
            cams = checked_cameras(call_plugin("attack", self.cfg.attack, cams, self.attack_rng), cams)
            self.perturbation.append(float(np.abs(cams.astype(np.int16) - clean).mean()))
        elif self.cfg.attack is not None:
            self.perturbation.append(0.0)
        self.attacked.append(hit)
        t1b = time.perf_counter()
        lidar = self._scan()
        t2 = time.perf_counter()
        self.times.add("render", t1 - t0)
        if self.cfg.attack is not None:
            self.times.add("attack", t1b - t1)
        self.times.add("lidar", t2 - t1b)
        gnss = np.array([e.x, e.y]) + self.rng.normal(0.0, self.cfg.gnss_sigma, 2)
        target, command = self.planner.run_step(gnss)
        return Observation(
            cameras=cams,
            lidar=lidar,
            gnss=gnss,
            compass=float(e.yaw),
            imu=imu_reading(e.accel, e.speed, e.yaw_rate),
            speed=float(e.speed),
            target_point=to_ego(target, gnss[0], gnss[1], e.yaw),
            command=command,
            frame=self.frame,
            time=self.time,
        )

    def _scan(self) -> np.ndarray:
        """Half a sweep per tick (a 10 Hz lidar at 20 Hz, as TransFuser's), merged with the last half."""
        e = self.ego
        half = self.lidar.scan_world(e.x, e.y, e.yaw, self.frame % 2)
        pts = np.concatenate([self._lidar_prev, half]) if len(self._lidar_prev) else half
        self._lidar_prev = half
        c, s = np.cos(e.yaw), np.sin(e.yaw)
        d = pts[:, :2] - np.array([e.x, e.y])
        local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], pts[:, 2]], axis=1)
        return local.astype(np.float32)

    # ---- views for the criteria and the expert -------------------------------------------
    def tick(self) -> Tick:
        e = self.ego
        return Tick(self.frame, self.time, e.x, e.y, e.yaw, e.speed, list(self.collisions), self.light_states, self.cfg.vehicle.length)

    def world_view(self) -> WorldView:
        e = self.ego
        return WorldView(
            self.town, self.route, e.x, e.y, e.yaw, e.speed, self.time, self.light_states, self.traffic.vehicle_array(), self.traffic.walker_array()
        )
