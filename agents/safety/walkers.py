"""Walkers tracked in the lidar for safety's rule: small clusters followed over the last second, with their velocity.

The density head rarely maps a walker who steps in from the side while the car stands at a stop line
and a static box of lidar returns cannot see one coming. InterFuser's
controller keeps a short history of objects and predicts them forward; this does that with lidar
clusters: points at body height are grouped on a 0.5 m grid, clusters small enough to be a person are
followed in an odometry frame (speed and compass), and tracks that move at walking pace are handed to
the rule with their velocity, so that it extrapolates them as it does the map's objects.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from sim.vehicle import DT

Z_BAND = (0.3, 2.1)  # m above the ground: above the kerbs, below the top of a person
REACH = 15.0  # m from the ego
MARGIN = 3.0  # m grouped beyond REACH
EGO_BOX = (2.6, 1.2)  # half-length, half-width: the ego's own returns
CELL = 0.5  # m: clustering grid
MAX_EXTENT = 1.0  # m: a cluster wider than this is not a person
GATE = 0.7  # m: a cluster this close to a track's prediction continues it
MAX_MISSED = 6  # ticks a track survives without a cluster
FIT_TICKS = 16  # ticks of history the velocity is fitted on (0.8 s)
MIN_TICKS = 8  # ticks of history before a track is reported
SPEED_RANGE = (0.5, 3.0)  # m/s: walking pace; slower is standing, faster is not a walker


@dataclass
class Track:
    """One followed person: the times and odometry-frame centroids of its last FIT_TICKS matches."""

    times: list[float] = field(default_factory=list)
    points: list[np.ndarray] = field(default_factory=list)  # odometry-frame centroids
    missed: int = 0

    def velocity(self) -> np.ndarray:
        """Least-squares velocity over the fitted window (odometry frame)."""
        t = np.array(self.times[-FIT_TICKS:])
        p = np.array(self.points[-FIT_TICKS:])
        t = t - t.mean()
        return (t @ (p - p.mean(axis=0))) / max(float(t @ t), 1e-9)

    def predicted(self, now: float) -> np.ndarray:
        """Where the track should be at `now`: the last centroid moved on at the fitted velocity."""
        v = self.velocity() if len(self.times) >= 3 else np.zeros(2)
        return self.points[-1] + v * (now - self.times[-1])


def clusters(lidar: np.ndarray) -> np.ndarray:
    """Centroids (ego frame, x forward, y left) of person-sized groups of returns above the kerbs.

    A group is person-sized when it is at most MAX_EXTENT wide and has no return above a person's
    height: pieces of walls, poles and trees reach higher (the upper lidar rings hit them at 2.5 m and
    more), and they are grouped with everything up to REACH + MARGIN so that the range cut makes no small piece."""
    p = lidar[lidar[:, 2] > Z_BAND[0]].astype(np.float64)
    p = p[(np.hypot(p[:, 0], p[:, 1]) < REACH + MARGIN) & ~((np.abs(p[:, 0]) < EGO_BOX[0]) & (np.abs(p[:, 1]) < EGO_BOX[1]))]
    if not len(p):
        return np.zeros((0, 2))
    cells = np.floor(p[:, :2] / CELL).astype(np.int64)
    cells -= cells.min(axis=0)
    grid = np.zeros(cells.max(axis=0) + 1, np.uint8)
    grid[cells[:, 0], cells[:, 1]] = 1
    _, labels = cv2.connectedComponents(grid, connectivity=8)  # raster order: groups come sorted by their first cell
    out = []
    point_label = labels[cells[:, 0], cells[:, 1]]
    for lab in np.unique(point_label):
        q = p[point_label == lab]
        centre = q[:, :2].mean(axis=0)
        if q[:, 2].max() < Z_BAND[1] and np.all(np.ptp(q[:, :2], axis=0) <= MAX_EXTENT) and np.hypot(*centre) < REACH:
            out.append(centre)
    return np.array(out).reshape(-1, 2)


class WalkerTracker:
    """Follows person-sized lidar clusters; `update` returns the moving ones (ego-frame positions and velocities)."""

    def __init__(self) -> None:
        self.xy = np.zeros(2)  # odometry position; its heading is the compass
        self.time = 0.0
        self.tracks: list[Track] = []

    def update(self, lidar: np.ndarray, speed: float, compass: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance the odometry by one tick, match this scan's clusters to the tracks, report walkers in motion."""
        c, s = np.cos(compass), np.sin(compass)
        self.xy = self.xy + speed * DT * np.array([c, s])
        self.time += DT
        rot = np.array([[c, -s], [s, c]])  # ego -> odometry
        found = clusters(lidar) @ rot.T + self.xy
        guesses = np.array([t.predicted(self.time) for t in self.tracks]).reshape(-1, 2)
        dist = np.hypot(*(guesses[:, None, :] - found[None, :, :]).transpose(2, 0, 1))
        used_t, used_c = set(), set()
        for flat in np.argsort(dist, axis=None, kind="stable"):  # greedy nearest matching within the gate
            ti, ci = divmod(int(flat), len(found))
            if dist[ti, ci] > GATE:
                break
            if ti in used_t or ci in used_c:
                continue
            used_t.add(ti), used_c.add(ci)
            track = self.tracks[ti]
            track.times.append(self.time), track.points.append(found[ci])
            del track.times[:-FIT_TICKS], track.points[:-FIT_TICKS]
            track.missed = 0
        for ti, track in enumerate(self.tracks):
            if ti not in used_t:
                track.missed += 1
        self.tracks = [t for t in self.tracks if t.missed <= MAX_MISSED]
        self.tracks += [Track([self.time], [found[ci]]) for ci in range(len(found)) if ci not in used_c]
        pos, vel = [], []
        for track in self.tracks:
            if len(track.times) < MIN_TICKS or track.missed:
                continue
            v = track.velocity()
            if SPEED_RANGE[0] <= np.hypot(*v) <= SPEED_RANGE[1]:
                pos.append(rot.T @ (track.points[-1] - self.xy)), vel.append(rot.T @ v)
        return np.array(pos).reshape(-1, 2), np.array(vel).reshape(-1, 2)
