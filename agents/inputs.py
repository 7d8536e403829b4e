"""Sensor preprocessing shared by demonstration collection and the learned agents' inference."""
from __future__ import annotations

import cv2
import numpy as np

from agents.base import COMMANDS, Observation

IMG_H, IMG_W = 48, 80  # per camera, half the default render size
BEV_RES = 0.5  # m per lidar BEV cell
BEV_X = (-8.0, 24.0)  # ego frame, forward
BEV_Y = (-16.0, 16.0)  # ego frame, left
BEV_SIZE = int((BEV_X[1] - BEV_X[0]) / BEV_RES)  # 64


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


def measurements(obs: Observation) -> np.ndarray:
    """[speed, target x, target y, one-hot command (4)] as float32."""
    cmd = np.zeros(len(COMMANDS), np.float32)
    cmd[COMMANDS.index(obs.command)] = 1.0
    return np.concatenate([[obs.speed], obs.target_point, cmd]).astype(np.float32)
