"""Synthetic corruptions for outlier exposure: frames that are neither benign nor one of the three known attacks,
so that a detector learns "not benign" beyond the classes it names.

None of them is one of the tampering families the open-set evaluation uses (attacks.tamper: blackout, occlusion,
freeze, replay, sticker, noise, colour cast), so that evaluation measures what a detector does with corruptions it
has never seen. Each hits one camera at random (a lens or a cable), the way those families do. A negative image
is left out as too close to a colour cast; two cameras swapped (crossed cables) is the nearest to a replayed
camera (real images in the wrong place, where a replay is the right camera at the wrong time).
"""

from __future__ import annotations

import cv2
import numpy as np


def pixelate(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Blocks of 4-10 pixels (a broken scaler)."""
    h, w = img.shape[:2]
    k = int(rng.integers(4, 11))
    small = cv2.resize(img, (max(1, w // k), max(1, h // k)), interpolation=cv2.INTER_AREA)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST)


def mirror(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Flipped left to right or upside down (a mis-mounted camera, a wrong driver setting)."""
    return np.ascontiguousarray(img[:, ::-1] if rng.random() < 0.7 else img[::-1])


def shift(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Rolled sideways or vertically by a quarter to a half of the image (a lost line sync)."""
    h, w = img.shape[:2]
    if rng.random() < 0.5:
        return np.roll(img, int(rng.integers(w // 4, w // 2 + 1)) * int(rng.choice([-1, 1])), axis=1)
    return np.roll(img, int(rng.integers(h // 4, h // 2 + 1)) * int(rng.choice([-1, 1])), axis=0)


def posterize(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Two or three bits per channel (a failing converter)."""
    bits = int(rng.integers(2, 4))
    step = 256 >> bits
    return ((img // step) * step + step // 2).astype(np.uint8)


def jpeg(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """JPEG at quality 3-10 (blocky, a starved link)."""
    q = int(rng.integers(3, 11))
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, q])
    return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED).reshape(img.shape)


def wave(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Rows displaced by a sine wave of 4-12 pixels (a wobbling readout)."""
    h, w = img.shape[:2]
    amp, period, phase = rng.uniform(4, 12), rng.uniform(8, 40), rng.uniform(0, 2 * np.pi)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    map_x = (xs + amp * np.sin(2 * np.pi * ys / period + phase)).astype(np.float32)
    return cv2.remap(img, map_x, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def swap_cameras(cameras: np.ndarray, pair: tuple[int, int]) -> np.ndarray:
    """Two cameras' images exchanged (crossed cables): every image is real, but not where it belongs."""
    a, b = pair
    out = cameras.copy()
    out[[a, b]] = cameras[[b, a]]
    return out


PER_IMAGE = (pixelate, mirror, shift, posterize, jpeg, wave)
TRIES = 5
KINDS = tuple(f.__name__ for f in PER_IMAGE) + ("swap_cameras",)


def box(shape: tuple[int, int], rng: np.random.Generator) -> tuple[int, int, int, int]:
    """A random box covering 15-50 % of an image of `shape` (rows, columns): first row, end row, first column, end column."""
    h, w = shape
    bh, bw = (max(8, int(round(side * np.sqrt(rng.uniform(0.15, 0.5))))) for side in (h, w))
    y, x = int(rng.integers(0, h - bh + 1)), int(rng.integers(0, w - bw + 1))
    return y, y + bh, x, x + bw


class Corruption:
    """One outlier-exposure "attack": its kind, camera and, for half of them, a box it stays inside are drawn on the
    first call and kept (a fault persists); its settings (block size, shift, quality, ...) on every call. Called as
    attacks are, `corruption(cameras, rng)`."""

    name = "corruption"

    def __init__(self) -> None:
        self.kind: int | None = None
        self.camera = 0
        self.pair = (0, 1)
        self.local: tuple[int, int, int, int] | None = None

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self.kind is None:
            self.kind, self.camera = int(rng.integers(len(KINDS))), int(rng.integers(3))
            self.pair = tuple(int(k) for k in rng.choice(3, 2, replace=False))
            if rng.random() < 0.5:
                self.local = box(cameras.shape[1:3], rng)
        for _ in range(TRIES):  # a mirrored or rolled patch of flat sky can come out as it went in: draw again
            out = self.corrupt(cameras, rng)
            if not np.array_equal(out, cameras):
                return out
        self.kind, self.local = KINDS.index("pixelate"), None  # nothing this kind can change here: blocks always show
        return self.corrupt(cameras, rng)

    def corrupt(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The frame with this corruption, its settings drawn from `rng`."""
        if self.kind == len(PER_IMAGE):
            return swap_cameras(cameras, self.pair)
        out = cameras.copy()
        img = np.ascontiguousarray(cameras[self.camera])
        if self.local:  # inside a box only: a faulty region of the sensor
            y0, y1, x0, x1 = self.local
            out[self.camera, y0:y1, x0:x1] = PER_IMAGE[self.kind](np.ascontiguousarray(img[y0:y1, x0:x1]), rng)
        else:
            out[self.camera] = PER_IMAGE[self.kind](img, rng)
        return out
