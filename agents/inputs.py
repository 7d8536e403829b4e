"""Sensor preprocessing shared by demonstration collection and the learned agents' inference."""

from __future__ import annotations

import cv2
import numpy as np

from sim.contracts import COMMANDS, Observation

IMG_H, IMG_W = 48, 80  # per camera, half the default render size
BEV_RES = 0.5  # m per lidar BEV cell
BEV_X = (-8.0, 24.0)  # ego frame, forward
BEV_Y = (-16.0, 16.0)  # ego frame, left
BEV_SIZE = int((BEV_X[1] - BEV_X[0]) / BEV_RES)  # 64


def obstacle_ahead(lidar: np.ndarray, reach: float, half_width: float) -> bool:
    """Whether lidar returns between 0.3 and 2.5 m high lie in the box from 2.5 m to 2.5 + `reach` m ahead,
    `half_width` either side of the ego's centre line (ego frame: x forward, y left)."""
    p = lidar
    return bool(np.any((p[:, 0] > 2.5) & (p[:, 0] < 2.5 + reach) & (np.abs(p[:, 1]) < half_width) & (p[:, 2] > 0.3) & (p[:, 2] < 2.5)))


def camera_input(cameras: np.ndarray) -> np.ndarray:
    """(3, H, W, 3) uint8 renders -> (3, IMG_H, IMG_W, 3) uint8, area-downsampled."""
    if cameras.shape[1:3] == (IMG_H, IMG_W):
        return cameras
    return np.stack([cv2.resize(c, (IMG_W, IMG_H), interpolation=cv2.INTER_AREA) for c in cameras])


def lidar_bev(points: np.ndarray) -> np.ndarray:
    """(N, 3) ego-frame points -> (2, 64, 64) uint8 counts: 0.2-2 m high, and above 2 m (rows: forward)."""
    out = np.zeros((2, BEV_SIZE, BEV_SIZE), np.uint8)
    if not len(points):
        return out
    ix = ((points[:, 0] - BEV_X[0]) / BEV_RES).astype(np.int64)
    iy = ((points[:, 1] - BEV_Y[0]) / BEV_RES).astype(np.int64)
    ok = (ix >= 0) & (ix < BEV_SIZE) & (iy >= 0) & (iy < BEV_SIZE) & (points[:, 2] > 0.2)
    ch = (points[:, 2] > 2.0).astype(np.int64)
    flat = np.bincount((ch[ok] * BEV_SIZE + ix[ok]) * BEV_SIZE + iy[ok], minlength=2 * BEV_SIZE * BEV_SIZE)
    return np.minimum(flat, 255).astype(np.uint8).reshape(2, BEV_SIZE, BEV_SIZE)


STILL_CAP = 5.0  # s


def measurements(obs: Observation, still_seconds: float = 0.0) -> np.ndarray:
    """[speed, target x, target y, one-hot command (4), seconds stood still (capped)] as float32.

    The standstill time is the agent's own memory (from its speedometer): at a stop line it tells
    "just arrived" from "waited long enough", which a single frame cannot."""
    cmd = np.zeros(len(COMMANDS), np.float32)
    cmd[COMMANDS.index(obs.command)] = 1.0
    return np.concatenate([[obs.speed], obs.target_point, cmd, [min(still_seconds, STILL_CAP)]]).astype(np.float32)


HOLD_M = 25.0  # m: how far the last standstill is remembered after moving off (a stop sign's reach)


class StillClock:
    """The agent's memory of its last stop, from its speedometer alone.

    While standing still (speed < 0.05 m/s): the seconds stood still. After moving off, that figure
    is held for HOLD_M metres, then drops to 0. Held, it tells a served stop sign from a fresh one
    even when the car stopped short of the line and must roll up to it (reset on moving, it made the
    car stop-and-go every metre up to the line)."""

    def __init__(self) -> None:
        self.since: float | None = None
        self.held = 0.0
        self.driven = 0.0
        self.last: tuple[float, float] | None = None

    def __call__(self, speed: float, time: float) -> float:
        if self.last is not None:
            if time < self.last[1]:
                raise ValueError("StillClock times must not go backwards")
            self.driven += 0.5 * (speed + self.last[0]) * (time - self.last[1])
        self.last = (speed, time)
        if self.driven > HOLD_M:
            self.held = 0.0
        if speed < 0.05:
            self.since = time if self.since is None else self.since
            self.held = max(self.held, time - self.since)
            self.driven = 0.0
        else:
            self.since = None
        return self.held


def still_memory(speed: np.ndarray, time: np.ndarray) -> np.ndarray:
    """StillClock replayed over a recorded speed sequence (for demonstrations recorded before it changed)."""
    clock = StillClock()
    return np.array([clock(float(v), float(t)) for v, t in zip(speed, time)], np.float32)
