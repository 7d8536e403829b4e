"""InterFuser's safety controller: limit speed by the free distance along the predicted path."""

from __future__ import annotations

import numpy as np

from agents.fuser.model import DENSITY

TIMES = (0.0, 0.5, 0.75, 1.0, 1.5, 2.0)
BUFFER = (2.5, 1.2)  # half-length, half-width swept along the path (ego box plus margin)
HORIZON = 20.0  # m of path checked (the density grid's reach)
THRESHOLD = 0.5  # occupancy probability that counts as an object
WALK_AHEAD = np.arange(0.0, 3.01, 0.5)  # s: a tracked walker is in the way of every point it reaches this soon


def densify(waypoints: np.ndarray, step: float = 1.0, reach: float = HORIZON) -> tuple[np.ndarray, np.ndarray]:
    """Path points (and headings) every `step` m from the ego through the waypoints, extended straight to `reach`."""
    pts = np.vstack([[0.0, 0.0], waypoints])
    seg = np.diff(pts, axis=0)
    last = seg[-1] if np.linalg.norm(seg[-1]) > 1e-3 else np.array([1.0, 0.0])
    extra = pts[-1] + last / np.linalg.norm(last) * reach
    pts = np.vstack([pts, extra])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    t = np.arange(0.0, min(reach, s[-1]), step)
    x, y = np.interp(t, s, pts[:, 0]), np.interp(t, s, pts[:, 1])
    h = np.arctan2(np.gradient(y), np.gradient(x)) if len(t) > 1 else np.zeros(len(t))
    return np.stack([x, y], axis=1), h


def objects(density: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Object points (cell centres, ego frame) and their velocities from the predicted density grid."""
    with np.errstate(over="ignore"):  # a logit below -88 overflows exp in float32: occupancy 0, as it should be
        occ = 1.0 / (1.0 + np.exp(-density[0]))
    i, j = np.nonzero(occ > THRESHOLD)
    pos = np.stack([i + 0.5, j + 0.5 - DENSITY / 2], axis=1).astype(float)
    vel = np.stack([density[1, i, j], density[2, i, j]], axis=1).astype(float)
    return pos, vel


def free_distance(path: np.ndarray, heading: np.ndarray, pos: np.ndarray, vel: np.ndarray, t: float) -> float:
    """Path distance to the first point whose swept box meets an object extrapolated to time t."""
    if not len(pos) or not len(path):
        return HORIZON
    obj = pos + vel * t
    for k in range(len(path)):
        d = obj - path[k]
        c, s = np.cos(heading[k]), np.sin(heading[k])
        lon, lat = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        if np.any((np.abs(lon) < BUFFER[0]) & (np.abs(lat) < BUFFER[1])):
            return float(k)
    return HORIZON


def safe_speed(
    route: np.ndarray, density: np.ndarray, speed: float, *, v_max: float, tracked: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[float, bool]:
    """InterFuser's rule: (desired speed, emergency brake), sweeping the ego box along `route`
    (ego-frame points ahead: the predicted path, which reaches 10 m however slow the car is).
    `tracked` (ego-frame positions and velocities, e.g. lidar-tracked walkers) adds each such object as
    standing at every point of its next 3 s: the rule's 2 s extrapolation lets a car move off towards a
    walker who is 2 m beside its path and steps into it a second later."""
    path, heading = densify(route)
    pos, vel = objects(density)
    if tracked is not None and len(tracked[0]):
        ahead = (tracked[0][:, None, :] + tracked[1][:, None, :] * WALK_AHEAD[None, :, None]).reshape(-1, 2)
        pos, vel = np.vstack([pos, ahead]), np.vstack([vel, np.zeros_like(ahead)])
    d = {t: free_distance(path, heading, pos, vel, t) for t in TIMES}
    d0 = d[0.0]
    d05 = min(d[0.0], d[0.5], d[0.75])
    d1 = min(d05, d[0.75], d[1.5], d[2.0])
    d0, d05, d1 = max(0.0, d0 - 2.0), max(0.0, d05 - 2.0), max(0.0, d1 - 2.0)
    if d0 < max(3.0, speed):
        return 0.0, True
    over = max(0.0, speed - 2.5)
    return max(0.0, min(4 * d05 - speed - over, v_max, 2 * d1 - 0.5 * speed - over)), False
