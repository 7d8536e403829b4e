"""The privileged expert: tracks the route lane centre, holds the speed limit, stops for lights and signs."""

from __future__ import annotations

import numpy as np

from sim.contracts import Control, Observation, WorldView
from sim.driver import idm, junction_conflicts
from sim.vehicle import VehicleParams
from worlds.geometry import wrap_angle
from worlds.routes import Route, route_stops

A_LAT = 2.0  # m/s^2 allowed in curves
A_DEC = 2.5  # m/s^2 planned deceleration
STOP_GAP = 1.0  # m between the front bumper and a stop line when stopped
SIGN_WAIT = 2.5  # s stood still at a stop sign (long enough that departures are in the demonstrations)


class Expert:
    """Autopilot with privileged state; `act` takes the WorldView as an explicit second argument."""

    name = "expert"
    privileged = True

    def __init__(self, params: VehicleParams = VehicleParams()) -> None:
        self.p = params

    def reset(self, route: Route, rng: np.random.Generator) -> None:
        self.route = route
        self.index = 0
        self.stops: list[dict] | None = None
        self.sign_done: set[int] = set()
        self.still_since: float | None = None
        self.conflicts: dict[int, set[int]] | None = None
        self.last_s = 0.0
        d = np.gradient(route.forward, axis=0)
        cross = route.forward[:, 0] * d[:, 1] - route.forward[:, 1] * d[:, 0]
        self.curvature = np.convolve(cross, np.ones(5) / 5, mode="same")  # per 1 m spacing

    def _stops(self, world: WorldView) -> list[dict]:
        """Stop lines along the route (lights and signs), except one the route ends at."""
        return [st for st in route_stops(self.route, world.town) if st["k"] < len(self.route.waypoints) - 1]

    def _progress(self, pos: np.ndarray) -> tuple[int, float]:
        wps = self.route.waypoints
        lo, hi = max(self.index - 3, 0), min(self.index + 30, len(wps))
        k = lo + int(np.argmin(np.linalg.norm(wps[lo:hi] - pos, axis=1)))
        self.index = k
        s = self.route.accum[k] + float(np.dot(pos - wps[k], self.route.forward[k]))
        return k, s

    def _steer(self, world: WorldView, s: float) -> float:
        """Pure pursuit from the reference point: exact on arcs, small cut at curve entries."""
        p = self.p
        ld = 2.5 + 0.35 * world.speed
        acc, wps = self.route.accum, self.route.waypoints
        st = min(s + ld, acc[-1])
        goal = np.array([np.interp(st, acc, wps[:, 0]), np.interp(st, acc, wps[:, 1])])
        d = goal - np.array([world.x, world.y])
        alpha = float(wrap_angle(np.arctan2(d[1], d[0]) - world.yaw))
        dist = max(float(np.linalg.norm(d)), 0.5)
        delta = np.arctan2(2.0 * p.wheelbase * np.sin(alpha), dist)
        return float(np.clip(delta / p.max_steer, -1.0, 1.0))

    def _free_speed(self, world: WorldView, k: int) -> float:
        """Speed limit, lowered ahead of curves so that lateral acceleration stays under A_LAT."""
        v = self.route_speed_limit(world)
        for d, kap in enumerate(np.abs(self.curvature[k : k + 40])):
            v_c = np.sqrt(A_LAT / max(kap, 1e-4))
            v = min(v, np.sqrt(v_c**2 + 2 * A_DEC * max(d - 2.0, 0.0)))
        return float(v)

    def _stop_lines(self, world: WorldView, s: float) -> list[tuple[float, float, float]]:
        """Stop lines to respect: red or yellow lights, unserved stop signs, and junctions whose
        conflicting connectors another vehicle holds. Items are (gap, leader speed, s0)."""
        out = []
        front = s + self.p.length / 2
        held = set(int(c) for c in world.vehicles[:, 6] if c >= 0) if len(world.vehicles) else set()
        for stop in self.stops:
            gap = stop["s"] - front - STOP_GAP
            if gap < -1.0 or gap > 60.0:
                continue
            wait = False
            if stop["light"] is not None:
                state = world.light_states[stop["light"]]
                if state == "red" or (state == "yellow" and world.speed**2 / (2 * 3.0) <= gap + 0.5):
                    wait = True
            elif stop["sign"] not in self.sign_done:
                wait = True
                if gap < 1.0 and world.speed < 0.05:
                    self.still_since = world.time if self.still_since is None else self.still_since
                    if world.time - self.still_since >= SIGN_WAIT:
                        self.sign_done.add(stop["sign"])
                        self.still_since = None
                        wait = False
            if not wait and gap > -0.5 and self.conflicts is not None and self.conflicts.get(stop["conn"], set()) & held:
                wait = True  # yield: a conflicting movement holds the junction
            if wait:
                out.append((gap, 0.0, 0.3))
        return out

    def _corridor(self, world: WorldView, k: int, s: float) -> list[tuple[float, float, float]]:
        """Vehicles and pedestrians on (or about to step onto) the route ahead."""
        out = []
        wps = self.route.waypoints[k : k + 50]
        if not len(wps):
            return out
        acc = self.route.accum[k : k + 50]
        fwd = self.route.forward[k : k + 50]
        ego = np.array([world.x, world.y])
        half = self.p.width / 2
        for row in world.vehicles:
            x, y, yaw, v, length, width = row[:6]
            p = np.array([x, y])
            if np.linalg.norm(p - ego) > 55.0:
                continue
            h = np.array([np.cos(yaw), np.sin(yaw)])
            for t_ahead in (0.0, 1.0):
                q = p + h * v * t_ahead
                d = np.linalg.norm(wps - q, axis=1)
                j = int(np.argmin(d))
                if d[j] < half + width / 2 + 0.4:
                    gap = acc[j] - s - self.p.length / 2 - length / 2
                    if gap > -self.p.length / 2:
                        out.append((max(gap, 0.0), max(0.0, v * float(np.dot(h, fwd[j]))) if t_ahead == 0.0 else 0.0, 2.0))
                    break
        for row in world.pedestrians:
            p, vel = row[:2], row[2:4]
            if np.linalg.norm(p - ego) > 45.0:
                continue
            for t_ahead in (0.0, 1.0, 2.0):
                q = p + vel * t_ahead
                d = np.linalg.norm(wps - q, axis=1)
                j = int(np.argmin(d))
                if d[j] < half + 0.3 + 0.7:
                    gap = acc[j] - s - self.p.length / 2 - 0.3
                    if gap > -1.0:
                        out.append((max(gap, 0.0), 0.0, 2.0))
                    break
        return out

    def rule_state(self, world: WorldView) -> tuple[int, int]:
        """(red or yellow light ahead within 30 m, unserved stop sign ahead within 20 m): labels for `safety`."""
        red = stop = 0
        if self.stops is None:
            return red, stop
        front = self.last_s + self.p.length / 2
        for st in self.stops:
            gap = st["s"] - front
            if st["light"] is not None and -0.5 < gap < 30.0 and world.light_states[st["light"]] != "green":
                red = 1
            if st["sign"] is not None and st["sign"] not in self.sign_done and -0.5 < gap < 20.0:
                stop = 1
        return red, stop

    def route_speed_limit(self, world: WorldView) -> float:
        return float(world.town.lanes[int(self.route.waypoint_lane[self.index])].speed_limit)

    def act(self, obs: Observation, world: WorldView) -> Control:
        if self.stops is None:
            self.stops = self._stops(world)
            self.conflicts = junction_conflicts(world.town)
        k, s = self._progress(np.array([world.x, world.y]))
        self.last_s = s
        steer = self._steer(world, s)
        v0 = self._free_speed(world, k)
        a = 3.0 * (v0 - world.speed) if world.speed > v0 else idm(world.speed, v0, np.inf, 0.0)
        for gap, v_lead, s0 in self._stop_lines(world, s) + self._corridor(world, k, s):
            a = min(a, idm(world.speed, v0, gap, v_lead, s0))
        if a < 0 and world.speed < 0.3 and a < -0.5:
            return Control(steer=steer, throttle=0.0, brake=1.0)
        if a >= 0:
            resist = self.p.rolling + self.p.drag * world.speed**2
            denom = self.p.max_accel * max(1.0 - world.speed / self.p.max_speed, 0.1)
            return Control(steer=steer, throttle=float(np.clip((a + resist) / denom, 0.0, 0.75)), brake=0.0)
        return Control(steer=steer, throttle=0.0, brake=float(np.clip(-a / self.p.max_brake, 0.0, 1.0)))
