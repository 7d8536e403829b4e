"""NPC traffic: IDM car-following vehicles on the lane graph and pedestrians on the sidewalk network.

Vehicles follow lane centres kinematically, choose a random connector at each junction, stop for
red lights (and for yellow when they can), stop at stop signs and then go first-come first-served,
and enter a junction only while no conflicting connector is occupied (a reservation, like a
traffic manager's junction lock). They brake for leaders, the ego and pedestrians on their path.
Pedestrians walk the sidewalks and cross at zebra crossings: at signals while the road's light is
red, at stop junctions when no vehicle approaches.

This module is the façade the simulation uses: it owns the PyBullet actor bodies and the scripted
events. The driver model is in sim.driver, the vehicles in sim.npc_vehicles and the
pedestrians in sim.pedestrians; all draw from one shared random generator, `rng`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim.collision import obb_circle_overlap, obb_overlap
from sim.driver import idm, junction_conflicts
from sim.npc_vehicles import VEHICLE_ID0, Fleet, Vehicle
from sim.pedestrians import WALKER_ID0, Crowd, Walker
from worlds.actors import VEHICLE_KINDS, WALKER_HEIGHT, WALKER_RADIUS, vehicle_mesh, walker_mesh
from worlds.geometry import box_corners
from worlds.texture import PAINTS, SHIRTS

if TYPE_CHECKING:
    from sim.vehicle import VehicleState
    from worlds.scene import Scene
    from worlds.sidewalks import WalkGraph
    from worlds.town import Town

__all__ = ["PRESETS", "VEHICLE_ID0", "WALKER_ID0", "Traffic", "Vehicle", "Walker", "idm", "junction_conflicts"]

PRESETS = {"none": (0, 0), "light": (15, 12), "dense": (45, 30)}  # (vehicles, pedestrians)

# actor bodies
VEHICLE_BOX_HALF_HEIGHT = 0.8  # m, half-height of a vehicle's lidar collision box
VEHICLE_CULL_MARGIN = 0.5  # m added to half the vehicle diagonal for the actor's bounding radius
WALKER_CULL_RADIUS = 1.0  # m, a walker actor's bounding radius

# scripted events
SCRIPT_CLEAR_EGO = 60.0  # m from the ego, least distance a vehicle cleared out of a scripted event's way is respawned at
SCRIPT_WALKER_SPEED = 1.6  # m/s of a scripted pedestrian
LEAD_AHEAD = 22.0  # m ahead of the ego where the scripted lead vehicle is put
LEAD_END_MARGIN = 15.0  # m, least lane left beyond the lead vehicle
LEAD_CLEAR_BEHIND, LEAD_CLEAR_AHEAD = 5.0, 20.0  # m behind the ego and beyond the lead vehicle cleared of other vehicles
LEAD_MIN_SPEED = 5.0  # m/s, least initial speed of the lead vehicle
LEAD_BRAKE_FROM, LEAD_BRAKE_UNTIL = 2.5, 4.5  # s after placing, window of the lead vehicle's hard braking
CROSS_BEFORE_END = 24.0  # m before the stop line where the crossing vehicle is put
CROSS_MIN_S = 2.0  # m, least distance from the lane start of the crossing vehicle
CROSS_CLEAR_BEHIND = 10.0  # m behind the crossing vehicle cleared of other vehicles
CROSS_SPEED = 6.0  # m/s, initial speed of the crossing vehicle

# ego contacts
HIT_VEHICLE_RANGE = 6.0  # m between centres below which a vehicle's box is tested against the ego's
HIT_WALKER_RANGE = 3.5  # m between centres below which a walker is tested against the ego's box


class Traffic:
    """All NPC vehicles and pedestrians of one run. `reset` spawns them, `step` advances one tick."""

    def __init__(self, town: Town, scene: Scene, preset: str, rng: np.random.Generator) -> None:
        if preset not in PRESETS:
            raise ValueError(f"unknown traffic preset {preset!r}; valid: {', '.join(PRESETS)}")
        self.town, self.scene = town, scene
        n_veh, n_walk = PRESETS[preset]
        self.crowd = Crowd(town, rng)
        self.fleet = Fleet(town, rng)
        self.vehicle_actor: list[int] = []
        self.walker_actor: list[int] = []
        for k in range(n_veh):
            kind = VEHICLE_KINDS[int(rng.integers(len(VEHICLE_KINDS)))]
            paint = PAINTS[int(rng.integers(len(PAINTS)))]
            box = ("box", (kind.length / 2, kind.width / 2, VEHICLE_BOX_HALF_HEIGHT))
            a = scene.add_actor(vehicle_mesh(kind, paint), box, 0.5 * np.hypot(kind.length, kind.width) + VEHICLE_CULL_MARGIN)
            self.fleet.vehicles.append(Vehicle(k, kind.length, kind.width))
            self.vehicle_actor.append(a)
        for k in range(n_walk):
            a = scene.add_actor(walker_mesh(SHIRTS[int(rng.integers(len(SHIRTS)))]), ("cyl", WALKER_RADIUS, WALKER_HEIGHT), WALKER_CULL_RADIUS)
            self.crowd.walkers.append(Walker(k))
            self.walker_actor.append(a)

    # ---- shared state, kept on the vehicle fleet and the crowd ---------------------------------
    @property
    def rng(self) -> np.random.Generator:
        """The one generator every random choice of vehicles and walkers draws from, in tick order."""
        return self.fleet.rng

    @rng.setter
    def rng(self, rng: np.random.Generator) -> None:
        self.fleet.rng = rng
        self.crowd.rng = rng

    @property
    def vehicles(self) -> list[Vehicle]:
        """The NPC vehicles (lane -1: not placed)."""
        return self.fleet.vehicles

    @property
    def walkers(self) -> list[Walker]:
        """The pedestrians."""
        return self.crowd.walkers

    @property
    def walk(self) -> WalkGraph:
        """The sidewalk and crossing network the pedestrians walk."""
        return self.crowd.walk

    @property
    def conflicts(self) -> dict[int, set[int]]:
        """For each junction connector, the connectors of its junction it conflicts with."""
        return self.fleet.conflicts

    @property
    def npc_collisions(self) -> int:
        """NPC-NPC collisions so far (each overlap counted once)."""
        return self.fleet.npc_collisions

    @property
    def npc_red_light(self) -> int:
        """Red lights run by NPC vehicles so far."""
        return self.fleet.npc_red_light

    @property
    def respawns(self) -> int:
        """Stuck NPC vehicles respawned so far."""
        return self.fleet.respawns

    @property
    def alive(self) -> tuple[int, int]:
        """(vehicles placed, pedestrians)."""
        return sum(v.lane >= 0 for v in self.vehicles), len(self.walkers)

    # ---- life cycle ------------------------------------------------------------------------------
    def reset(self, ego_xy: np.ndarray) -> None:
        """Spawn every vehicle on a free road-lane spot (not near the ego) and every pedestrian on a sidewalk."""
        for v in self.fleet.spawn(ego_xy):
            self.scene.hide_actor(self.vehicle_actor[v.idx])
        self.crowd.spawn()
        self._sync()

    def step(self, time: float, ego: VehicleState, light_states: list[str]) -> None:
        """Advance every NPC vehicle and pedestrian by one 0.05 s tick."""
        self.fleet.step(time, ego, self.crowd.positions(), light_states)
        self.crowd.step(time, ego, light_states, self.fleet.vehicles)
        self._sync()

    def _sync(self) -> None:
        """Move the scene's actor bodies to the placed vehicles and every walker."""
        for v in self.vehicles:
            if v.lane >= 0:
                self.scene.place_actor(self.vehicle_actor[v.idx], v.x, v.y, v.yaw)
        for w in self.walkers:
            self.scene.place_actor(self.walker_actor[w.idx], w.x, w.y, w.yaw)

    # ---- scripted events ------------------------------------------------------------------------
    def _farthest(self, items, ego) -> object | None:
        """The unscripted vehicle or walker farthest from the ego (out of its sight), ties to the lowest index."""
        free = [o for o in items if o.script is None]
        if not free:
            return None
        return max(free, key=lambda o: (np.hypot(o.x - ego.x, o.y - ego.y), -o.idx))

    def _clear(self, lane: int, lo: float, hi: float, ego, keep=None) -> None:
        """Respawn far away every vehicle but `keep` between lo and hi metres along `lane`."""
        for o in self.vehicles:
            if o is not keep and o.lane == lane and lo <= o.s <= hi:
                spot = self.fleet.free_spot(np.array([ego.x, ego.y]), SCRIPT_CLEAR_EGO)
                if spot is not None:
                    self.fleet.place(o, *spot, speed=0.0)

    def script_walker(self, start: np.ndarray, end: np.ndarray, time: float, ego: VehicleState) -> bool:
        """A pedestrian steps off the sidewalk at `start` and walks straight across to `end`."""
        w = self._farthest(self.walkers, ego)
        if w is None:
            return False
        w.script = {"from": np.asarray(start, float), "to": np.asarray(end, float), "speed": SCRIPT_WALKER_SPEED, "start": time}
        w.s, w.waiting, w.frozen_until = 0.0, False, -1.0
        self.crowd.pose(w)
        return True

    def script_lead(self, lane: int, point: np.ndarray, lanes_after: list[int], ego: VehicleState, time: float) -> bool:
        """Put a vehicle 22 m ahead of the ego in its lane; 2.5 s later it brakes hard to a stop."""
        l = self.town.lanes[lane]
        s_ego = float(l.s[int(np.argmin(np.linalg.norm(l.points - [ego.x, ego.y], axis=1)))])
        s_lead = s_ego + LEAD_AHEAD
        if s_lead > l.length - LEAD_END_MARGIN:
            return False
        v = self._farthest(self.vehicles, ego)
        if v is None:
            return False
        self._clear(lane, s_ego - LEAD_CLEAR_BEHIND, s_lead + LEAD_CLEAR_AHEAD, ego, keep=v)
        self.fleet.place(v, lane, s_lead, speed=max(ego.speed, LEAD_MIN_SPEED))
        v.path = list(lanes_after[:3])
        self.fleet.extend_path(v)
        v.script = {"brake_from": time + LEAD_BRAKE_FROM, "brake_until": time + LEAD_BRAKE_UNTIL}
        return True

    def script_cross(self, lane: int, ego: VehicleState) -> bool:
        """Send a vehicle along another approach of a junction the ego is about to cross."""
        v = self._farthest(self.vehicles, ego)
        if v is None:
            return False
        l = self.town.lanes[lane]
        s = max(l.length - CROSS_BEFORE_END, CROSS_MIN_S)
        self._clear(lane, s - CROSS_CLEAR_BEHIND, l.length, ego, keep=v)
        self.fleet.place(v, lane, s, speed=CROSS_SPEED)
        straight = [c for c in l.successors if self.town.lanes[c].turn == "straight"]
        if straight:
            v.path = [straight[0]]
            self.fleet.extend_path(v)
        return True

    # ---- what the ego and the expert see --------------------------------------------------------
    def ego_hits(self, box: np.ndarray, centre: np.ndarray) -> list[tuple[int, str, object]]:
        """Actors overlapping the ego box: (actor id, 'vehicle' | 'pedestrian', actor)."""
        hits = []
        for v in self.vehicles:
            near = v.lane >= 0 and np.hypot(v.x - centre[0], v.y - centre[1]) < HIT_VEHICLE_RANGE
            if near and obb_overlap(box, box_corners(v.x, v.y, v.yaw, v.length, v.width)):
                hits.append((v.actor_id, "vehicle", v))
        for w in self.walkers:
            if np.hypot(w.x - centre[0], w.y - centre[1]) < HIT_WALKER_RANGE and obb_circle_overlap(box, np.array([w.x, w.y]), WALKER_RADIUS):
                hits.append((w.actor_id, "pedestrian", w))
        return hits

    def vehicle_array(self) -> np.ndarray:
        """(K, 7): x, y, yaw, speed, length, width, connector id it holds or -1."""
        rows = [
            [v.x, v.y, v.yaw, v.v, v.length, v.width, v.committed if v.committed >= 0 else (v.lane if self.town.lanes[v.lane].in_junction else -1)]
            for v in self.vehicles
            if v.lane >= 0
        ]
        return np.array(rows, float).reshape(-1, 7)

    def walker_array(self) -> np.ndarray:
        """(M, 4): x, y, vx, vy."""
        rows = []
        for w in self.walkers:
            moving = not w.waiting and w.frozen_until < 0 and w.held_since is None
            sp = (w.script["speed"] if w.script else w.v) if moving else 0.0
            rows.append([w.x, w.y, sp * np.cos(w.yaw), sp * np.sin(w.yaw)])
        return np.array(rows, float).reshape(-1, 4)
