"""Poltergeist: acoustic attack on image stabilisers, modelled as blur along each pixel's motion path.

The path of pixel p is the rotation by theta about the image centre, plus a linear shift of L
pixels in direction delta, plus a radial term S * R; the output pixel is the mean of N + 1 samples
along its path, N being the path's length in pixels (as the reference implementation does).
"""
from __future__ import annotations

import cv2
import numpy as np


class Poltergeist:
    name = "poltergeist"

    def __init__(self, theta: float = 20.0, L: float = 0.0, delta: float = 0.0, S: float = 0.0) -> None:
        self.theta, self.L, self.delta, self.S = float(theta), float(L), float(delta), float(S)
        self._maps: dict[tuple[int, int, int], tuple] = {}

    def _point(self, f, dx, dy, r, cx, cy):
        """Where the motion path of offset (dx, dy) from the centre is at fraction f of the exposure."""
        a = np.radians(self.theta) * f
        d = np.radians(self.delta)
        x = cx + np.cos(a) * dx - np.sin(a) * dy + f * self.L * np.cos(d)
        y = cy + np.sin(a) * dx + np.cos(a) * dy + f * self.L * np.sin(d)
        scale = np.where(r > 0, f * self.S / np.maximum(r, 1e-9), 0.0)
        return x + dx * scale, y + dy * scale

    def _paths(self, h: int, w: int, n_cams: int):
        """Per step i: sample maps over the cameras side by side (pixels whose path has fewer than i
        steps point outside and read 0), and each pixel's sample count N + 1. Cached per size."""
        key = (h, w, n_cams)
        if key not in self._maps:
            yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
            cx, cy = (w - 1) / 2, (h - 1) / 2
            dx, dy = xx - cx, yy - cy
            r = np.hypot(dx, dy)
            fs = np.linspace(0.0, 1.0, 65)
            pts = [self._point(f, dx, dy, r, cx, cy) for f in fs]
            length = sum(np.hypot(pts[i + 1][0] - pts[i][0], pts[i + 1][1] - pts[i][1]) for i in range(len(fs) - 1))
            n = np.rint(length).astype(np.int64)
            steps = []
            for i in range(int(n.max()) + 1):
                f = np.where(n > 0, i / np.maximum(n, 1), 0.0)
                x, y = self._point(f, dx, dy, r, cx, cy)
                x, y = np.clip(x, 0, w - 1), np.clip(y, 0, h - 1)
                off = i > n
                x, y = np.where(off, -10.0, x), np.where(off, -10.0, y)
                mx = np.concatenate([np.where(off, -10.0, x + k * w) for k in range(n_cams)], axis=1).astype(np.float32)
                my = np.concatenate([y] * n_cams, axis=1).astype(np.float32)
                steps.append(cv2.convertMaps(mx, my, cv2.CV_16SC2))  # fixed point: ~3x faster remaps
            count = np.concatenate([(n + 1).astype(np.float32)] * n_cams, axis=1)[..., None]
            self._maps[key] = (steps, count)
        return self._maps[key]

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self.theta == 0 and self.L == 0 and self.S == 0:
            return cameras.copy()
        n_cams, h, w = cameras.shape[:3]
        steps, count = self._paths(h, w, n_cams)
        strip = np.ascontiguousarray(np.concatenate(list(cameras), axis=1))
        acc = np.zeros(strip.shape, np.uint16)
        for m1, m2 in steps:
            acc += cv2.remap(strip, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        out = np.clip(np.rint(acc / count), 0, 255).astype(np.uint8)
        return np.stack(np.split(out, n_cams, axis=1))
