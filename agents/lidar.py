"""The camera-free driver: lidar, GNSS, compass, speed and the route plan only, never the cameras.

It is the fallback that drives on while the detector's alarm lasts (`--fallback lidar`), and an agent on its own
(`--agent lidar`), so its clean driving is known. Each tick, in short named steps:

1. `locate`: where it is along the route (GNSS and compass; neither is ever attacked).
2. `steer`: pure pursuit along the route's lane centre.
3. `obstacle_gap`: the distance along its path to the nearest lidar return in a corridor around it
   (vehicles, pedestrians, static objects alike).
4. `junction_rule`: slow towards each junction, stop before its stop line, and read the junction on the lidar
   while it stands: returns that come and go there (compared over half a second, the car standing still) are
   traffic moving through it. It cannot see traffic lights, so it reads them from that traffic: cross traffic
   moving means the cross road has green, so it waits until nothing has moved for longer than a light's
   yellow and all-red (then its own green has most likely begun); where nothing moves it goes after a second,
   and so runs a red light when nobody is about (those count). A car standing at the line ahead stops it by
   the gap rule.
5. `speed_control`: the lowest of the free, curve, gap and junction speeds, by throttle or brake.

Where a junction is comes from the plan alone: the route's commands are `left`, `right` or `straight` through
a junction and `follow` elsewhere, as the Leaderboard's global plan says where the route turns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.contracts import Control, Observation
from sim.vehicle import VehicleParams
from worlds.routes import Route

CAR = VehicleParams()
CRUISE = 7.0  # m/s on roads
JUNCTION_SPEED = 4.0  # m/s through a junction
A_LAT = 2.0  # m/s^2 allowed in curves
A_DEC = 2.5  # m/s^2 planned deceleration
STOP_MARGIN = 1.5  # m between the front bumper and the stop line when stopped
CORRIDOR = 1.5  # m either side of the path where a lidar return is in the way
GAP = 5.0  # m kept to the obstacle ahead when stopped behind it (front bumper to it)
LOOK = 40.0  # m of path ahead checked for obstacles
COMPARE = 10  # frames (0.5 s) between the two lidar sweeps compared for motion while standing
CELL = 1.0  # m: the grid the two sweeps are compared on
MOVED_CELLS = 3  # cells of the junction that changed between them: something moves there
QUIET = 10  # 0.5 s without motion in the junction before it goes, where it saw none
AFTER_CROSS_TRAFFIC = 110  # 5.5 s without motion after cross traffic moved: longer than a light's yellow and all-red
MIN_WAIT = 20  # 1 s stood still at the line before it may go
PATIENCE = 600  # 30 s, one light cycle: after this long it goes once nothing moves
LEADER_REACH = 25.0  # m before a junction within which a queue's leader driving off means green
LOW, HIGH = 0.3, 2.5  # m: lidar returns between these heights are things in the way (below: road; above: overhead)


@dataclass(frozen=True)
class Junction:
    """A junction on the route: arc lengths where the route enters and leaves it, and its centre."""

    s_in: float
    s_out: float
    centre: np.ndarray
    radius: float


def route_junctions(route: Route) -> list[Junction]:
    """The junctions the route crosses, from its plan: the runs of waypoints whose command is not `follow`."""
    out, k, cmds = [], 0, route.commands
    while k < len(cmds):
        if cmds[k] == "follow":
            k += 1
            continue
        j = k
        while j < len(cmds) and cmds[j] != "follow":
            j += 1
        pts = route.waypoints[k:j]
        centre = 0.5 * (pts[0] + pts[-1])
        out.append(Junction(float(route.accum[k]), float(route.accum[j - 1]), centre, float(np.linalg.norm(pts - centre, axis=1).max()) + 2.0))
        k = j
    return out


def to_ego(points: np.ndarray, pos: np.ndarray, yaw: float) -> np.ndarray:
    """Map-frame (N, 2) points in the ego frame (x forward, y left)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return (np.asarray(points, float) - pos) @ np.array([[c, -s], [s, c]])


class LidarDriver:
    """Follows the route on lidar, GNSS, compass and speed alone; never reads the cameras."""

    name = "lidar"

    def reset(self, route: Route, rng: np.random.Generator | None = None) -> None:
        """Take the route plan; forget any junction wait."""
        self.route = route
        self.junctions = route_junctions(route)
        d = np.gradient(route.forward, axis=0)
        cross = route.forward[:, 0] * d[:, 1] - route.forward[:, 1] * d[:, 0]
        self.curvature = np.abs(np.convolve(cross, np.ones(5) / 5, mode="same"))
        self.index = 0
        self.cleared: set[int] = set()  # junctions it has been let into
        self.forget_wait()
        self.queued = False  # standing behind a car near the next line
        self.stop_at: float | None = None  # an arc length to come to rest at (the minimal-risk stop), or None: drive on

    def forget_wait(self) -> None:
        """Start afresh at the next line: no sweeps kept, no motion seen."""
        self.waited = self.still_for = 0
        self.saw_motion = False
        self.sweeps: list[set[tuple[int, int]]] = []

    def motion(self, lidar: np.ndarray, centre: np.ndarray, radius: float) -> bool:
        """Whether returns in the junction's disc (ego frame: the car stands still) changed over COMPARE frames."""
        pts = lidar[(lidar[:, 2] > LOW) & (lidar[:, 2] < HIGH)][:, :2]
        pts = pts[np.linalg.norm(pts - centre, axis=1) < radius]
        self.sweeps = (self.sweeps + [set(map(tuple, np.floor(pts / CELL).astype(int).tolist()))])[-(COMPARE + 1) :]
        if len(self.sweeps) <= COMPARE:
            return False
        return len(self.sweeps[0] ^ self.sweeps[-1]) >= MOVED_CELLS

    # ---- the steps ---------------------------------------------------------------------------------
    def locate(self, obs: Observation) -> tuple[np.ndarray, float, float]:
        """(position, heading, arc length along the route) from GNSS and compass, searched near the last index."""
        wps, pos = self.route.waypoints, np.asarray(obs.gnss, float)
        lo, hi = max(self.index - 5, 0), min(self.index + 40, len(wps))
        k = lo + int(np.argmin(np.linalg.norm(wps[lo:hi] - pos, axis=1)))
        self.index = k
        return pos, float(obs.compass), float(self.route.accum[k] + np.dot(pos - wps[k], self.route.forward[k]))

    def steer(self, pos: np.ndarray, yaw: float, s: float, speed: float) -> float:
        """Pure pursuit to the lane centre 2.5 m + 0.35 s ahead."""
        acc, wps = self.route.accum, self.route.waypoints
        st = min(s + 2.5 + 0.35 * speed, float(acc[-1]))
        aim = to_ego(np.array([[np.interp(st, acc, wps[:, 0]), np.interp(st, acc, wps[:, 1])]]), pos, yaw)[0]
        delta = np.arctan2(2.0 * CAR.wheelbase * aim[1], max(float(aim @ aim), 0.25))
        return float(np.clip(delta / CAR.max_steer, -1.0, 1.0))

    def obstacle_gap(self, lidar: np.ndarray, pos: np.ndarray, yaw: float) -> float:
        """Metres along the path from the front bumper to the nearest return in the corridor (inf: none)."""
        k = self.index
        path = to_ego(self.route.waypoints[k : k + int(LOOK) + 1], pos, yaw)
        pts = lidar[(lidar[:, 2] > LOW) & (lidar[:, 2] < HIGH)][:, :2]
        if not len(pts) or len(path) < 2:
            return float("inf")
        d = np.linalg.norm(pts[:, None, :] - path[None, :, :], axis=2)
        near = d.argmin(axis=1)
        inside = (d[np.arange(len(pts)), near] < CORRIDOR) & (pts[:, 0] > CAR.length / 2 - 0.5)
        if not inside.any():
            return float("inf")
        return float(np.min(self.route.accum[k + near[inside]] - self.route.accum[k]) - CAR.length / 2)

    def follow_leader(self, gap: float, s: float, speed: float) -> None:
        """A car it stood behind near the next junction's line drove off: traffic that obeys the lights has green
        there, so it follows through without its own stop (the gap rule still keeps it behind)."""
        n, j = next(((n, j) for n, j in enumerate(self.junctions) if s <= j.s_out), (None, None))
        if j is None or n in self.cleared or j.s_in - s > LEADER_REACH:
            self.queued = False
            return
        if speed < 0.3 and gap < GAP + 3.0:
            self.queued = True  # standing behind a car near the line
        elif self.queued and gap > GAP + 6.0:
            self.cleared.add(n)
            self.queued = False
            self.forget_wait()

    def junction_rule(self, lidar: np.ndarray, pos: np.ndarray, yaw: float, s: float, speed: float) -> float:
        """The speed the next junction allows: slow towards it, stop at its line until the lidar shows it clear."""
        for n, j in enumerate(self.junctions):
            if s > j.s_out:
                continue
            if s >= j.s_in - CAR.length / 2 or n in self.cleared:
                return JUNCTION_SPEED  # in it (or let in): go through slowly
            line = j.s_in - CAR.length / 2 - STOP_MARGIN  # where the reference point stops
            gap = line - s
            if gap < 1.5 and speed < 0.3:  # standing at the line: read the junction's traffic
                self.waited += 1
                moving = self.motion(lidar, to_ego(j.centre[None], pos, yaw)[0], j.radius)
                self.saw_motion |= moving
                self.still_for = 0 if moving else self.still_for + 1
                quiet = AFTER_CROSS_TRAFFIC if self.saw_motion else QUIET
                if (self.waited >= MIN_WAIT and self.still_for >= quiet) or (self.waited >= PATIENCE and self.still_for >= QUIET):
                    self.cleared.add(n)
                    self.forget_wait()
                    return JUNCTION_SPEED
                return 0.0
            self.forget_wait()
            return float(np.sqrt(2 * A_DEC * max(gap, 0.0)))  # to rest at the line
        return CRUISE

    def target_speed(self, obs: Observation, pos: np.ndarray, yaw: float, s: float) -> float:
        """The lowest of the cruise, curve, obstacle-gap, junction and stop-place speeds."""
        k = self.index
        v = CRUISE
        for dist, kap in enumerate(self.curvature[k : k + 40]):
            v = min(v, float(np.sqrt(A_LAT / max(kap, 1e-4) + 2 * A_DEC * max(dist - 2.0, 0.0))))
        gap = self.obstacle_gap(obs.lidar, pos, yaw)
        v = min(v, float(np.sqrt(2 * A_DEC * max(gap - GAP, 0.0))))
        self.follow_leader(gap, s, obs.speed)
        v = min(v, self.junction_rule(obs.lidar, pos, yaw, s, obs.speed))
        if self.stop_at is not None:
            v = min(v, float(np.sqrt(2 * A_DEC * max(self.stop_at - s, 0.0))))
        remaining = float(self.route.accum[-1]) - s
        return min(v, float(np.sqrt(2 * A_DEC * max(remaining, 0.0))) + 0.5)

    @staticmethod
    def speed_control(speed: float, target: float) -> tuple[float, float]:
        """(throttle, brake) towards the target speed: proportional, full brake to hold a standstill."""
        if target < 0.05:
            return 0.0, 1.0 if speed < 0.5 else float(np.clip(0.4 + 0.3 * speed, 0.0, 1.0))
        err = target - speed
        if err >= 0:
            return float(np.clip(0.3 + 0.5 * err, 0.0, 1.0)), 0.0
        return 0.0, float(np.clip(-0.25 * err, 0.0, 1.0))

    def act(self, obs: Observation) -> Control:
        pos, yaw, s = self.locate(obs)
        throttle, brake = self.speed_control(obs.speed, self.target_speed(obs, pos, yaw, s))
        return Control(steer=self.steer(pos, yaw, s, obs.speed), throttle=throttle, brake=brake)
