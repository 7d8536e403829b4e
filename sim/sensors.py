"""Sensors: three RGB cameras (TinyRenderer), a 360-degree lidar (ray casts), GNSS, compass, IMU."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from worlds.bullet import pb
from worlds.lighting import NOON, Lighting


@dataclass(frozen=True)
class CameraConfig:
    """Camera rig: left, centre, right; overlapping 100-degree views."""

    width: int = 160
    height: int = 96
    fov_deg: float = 100.0  # horizontal
    yaws_deg: tuple[float, float, float] = (60.0, 0.0, -60.0)
    forward: float = 1.3
    mount_height: float = 2.3
    near: float = 0.2
    far: float = 140.0
    lighting: Lighting = NOON
    exposure: float = 1.0  # gain on every pixel (1: none), as a camera's auto-exposure that over- or undershoots
    noise: float = 0.0  # standard deviation of the sensor's Gaussian pixel noise, in 0-255 units (0: none)


@dataclass(frozen=True)
class LidarConfig:
    """A 360-degree spinning lidar, one full sweep per tick."""

    azimuths: int = 180
    elevations_deg: tuple[float, ...] = (-24.0, -16.0, -11.0, -7.5, -5.0, -3.0, -1.5, 0.0, 2.0)
    max_range: float = 50.0
    mount_height: float = 2.5


def _sky(height: int, width: int, light: Lighting) -> np.ndarray:
    rows = np.linspace(0.0, 1.0, height)[:, None, None]
    top, horizon = np.array(light.sky_top), np.array(light.sky_horizon)
    return np.broadcast_to(top + (horizon - top) * rows, (height, width, 3)).astype(np.uint8)


class CameraRig:
    """Renders the three views headless: the flat ground by plane homography, the rest by TinyRenderer.

    A pinhole camera at height h looking horizontally sees ground point
    P = eye + h*f/(v - cy) * (forward + (u - cx)/f * right) at pixel (u, v): a homography of the
    ground image, warped with OpenCV (bilinear). Objects stand on the ground, so wherever
    TinyRenderer drew something it is in front of the ground; elsewhere the ground or sky shows.
    """

    def __init__(self, scene, cfg: CameraConfig) -> None:
        self.scene, self.client, self.cfg = scene, scene.client, cfg
        aspect = cfg.width / cfg.height
        fov_v = 2 * np.degrees(np.arctan(np.tan(np.radians(cfg.fov_deg / 2)) / aspect))
        self.proj = pb.computeProjectionMatrixFOV(fov_v, aspect, cfg.near, cfg.far)
        self.focal = (cfg.width / 2) / np.tan(np.radians(cfg.fov_deg / 2))
        self.half_fov = np.radians(cfg.fov_deg / 2) + 0.05
        self.sky = _sky(cfg.height, cfg.width, cfg.lighting)
        gain = cfg.lighting.ground_gain()
        self.ground = scene.ground if gain is None else np.clip(np.rint(scene.ground * gain), 0, 255).astype(np.uint8)
        self.horizon = cfg.height // 2  # rows >= horizon see the ground

    def _ground_view(self, eye: np.ndarray, yaw: float) -> np.ndarray:
        cfg, f, h = self.cfg, self.focal, self.cfg.mount_height
        cx, cy = cfg.width / 2 - 0.5, cfg.height / 2 - 0.5
        fwd = np.array([np.cos(yaw), np.sin(yaw)])
        right = np.array([np.sin(yaw), -np.cos(yaw)])
        o, res = self.scene.ground_origin, self.scene.ground_res
        w_row = np.array([0.0, 1.0, -cy])
        rows = []
        for k in range(2):
            num = np.array([h * right[k], eye[k], h * f * fwd[k] - h * cx * right[k] - eye[k] * cy])
            rows.append((num - o[k] * w_row) / res)
        # output rows start at the horizon: shift v by the horizon row
        M = np.array([rows[0], rows[1], w_row]) @ np.array([[1, 0, 0], [0, 1, self.horizon], [0, 0, 1.0]])
        band = cfg.height - self.horizon
        ground = cv2.warpPerspective(self.ground, M, (cfg.width, band), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
        out = self.sky.copy()
        out[self.horizon :] = ground
        return out

    def render(self, x: float, y: float, yaw: float, segmentation: bool = False):
        """Images (3, H, W, 3) uint8 for the ego pose; with `segmentation`, also the (3, H, W) body-id masks
        and the (3, H, W) distance along the view axis in metres of TinyRenderer's pixels (inf elsewhere)."""
        cfg = self.cfg
        images = np.empty((3, cfg.height, cfg.width, 3), np.uint8)
        masks = np.empty((3, cfg.height, cfg.width), np.int32) if segmentation else None
        dist = np.empty((3, cfg.height, cfg.width), np.float32) if segmentation else None
        eye = np.array([x + cfg.forward * np.cos(yaw), y + cfg.forward * np.sin(yaw), cfg.mount_height])
        flags = 0 if segmentation else pb.ER_NO_SEGMENTATION_MASK
        for k, dyaw in enumerate(cfg.yaws_deg):
            a = yaw + np.radians(dyaw)
            target = eye + np.array([np.cos(a), np.sin(a), 0.0])
            view = pb.computeViewMatrix(eye.tolist(), target.tolist(), [0, 0, 1])
            self.scene.cull(eye, a, self.half_fov, cfg.far)
            _, _, rgba, depth, seg = pb.getCameraImage(
                cfg.width,
                cfg.height,
                view,
                self.proj,
                renderer=pb.ER_TINY_RENDERER,
                flags=flags,
                shadow=0,
                **cfg.lighting.render_kwargs(),
                physicsClientId=self.client,
            )
            rgb = np.asarray(rgba, np.uint8).reshape(cfg.height, cfg.width, 4)[:, :, :3]
            d = np.asarray(depth, np.float32).reshape(cfg.height, cfg.width)
            empty = d >= 0.99999
            images[k] = np.where(empty[:, :, None], self._ground_view(eye, a), rgb)
            if segmentation:
                masks[k] = np.asarray(seg, np.int32).reshape(cfg.height, cfg.width)
                dist[k] = np.where(empty, np.inf, cfg.far * cfg.near / (cfg.far - (cfg.far - cfg.near) * d))
        return (images, masks, dist) if segmentation else images


def sensor_effects(images: np.ndarray, exposure: float, noise: float, rng: np.random.Generator) -> np.ndarray:
    """The camera's own imperfections on rendered images: a gain (`exposure`) and Gaussian pixel noise of
    standard deviation `noise`; the images unchanged (the same array) when both are off."""
    if exposure == 1.0 and noise == 0.0:
        return images
    x = images.astype(np.float32) * np.float32(exposure)
    if noise > 0.0:
        x += rng.normal(0.0, noise, images.shape).astype(np.float32)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


class Lidar:
    """Ray-cast lidar against the collision-only client; rays split in two halves by azimuth.

    The ground is not a body: a downward ray's length is capped where it meets z = 0, and a ray
    that reaches its end there without hitting anything returns the ground point.
    """

    def __init__(self, client: int, cfg: LidarConfig) -> None:
        self.client, self.cfg = client, cfg
        az = np.linspace(-np.pi, np.pi, cfg.azimuths, endpoint=False)
        el = np.radians(np.array(cfg.elevations_deg))
        A, E = np.meshgrid(az, el)
        dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
        ground = np.where(dirs[:, 2] < 0, cfg.mount_height / np.maximum(-dirs[:, 2], 1e-9), np.inf)
        length = np.minimum(ground, cfg.max_range)
        front = np.abs(A.reshape(-1)) < np.pi / 2
        self.halves = tuple((dirs[m], length[m], ground[m] <= cfg.max_range) for m in (front, ~front))

    def scan_world(self, x: float, y: float, yaw: float, half: int) -> np.ndarray:
        """Hit points (N, 3) in the map frame for one half sweep (0: front half, 1: rear half)."""
        dirs, length, to_ground = self.halves[half]
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        origin = np.array([x, y, self.cfg.mount_height])
        ends = origin + (dirs @ rot.T) * length[:, None]
        hits = pb.rayTestBatch(np.broadcast_to(origin, ends.shape), ends, numThreads=1, physicsClientId=self.client)  # arrays: no list round trip
        frac = np.fromiter((h[2] if h[0] >= 0 else 1.0 for h in hits), np.float64, len(hits))
        hit = frac < 1.0
        keep = hit | to_ground
        pts = origin + (ends[keep] - origin) * frac[keep, None]
        pts[~hit[keep], 2] = 0.0  # unobstructed downward rays end on the ground
        return pts


def imu_reading(accel_long: float, speed: float, yaw_rate: float) -> np.ndarray:
    """Accelerometer (fwd, left, up incl. gravity) and gyroscope (roll, pitch, yaw rates)."""
    return np.array([accel_long, speed * yaw_rate, 9.81, 0.0, 0.0, yaw_rate], np.float64)
