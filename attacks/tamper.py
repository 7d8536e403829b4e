"""Camera tampering beyond the paper's three attacks: a black, covered, frozen, replayed, stickered, noisy or
colour-cast camera. No detector is trained on any of them: they measure whether a detector flags what it has
never seen (an open-set test), so nothing here may be used to make training data.

Each hits one camera (`camera`: 0 left, 1 centre, 2 right), as tampering with one lens or one cable would, and
leaves the other two untouched. Those that stand for something physical (an occluder, a sticker, a frozen or
delayed stream) keep their state between calls and start afresh on `reset()`, which the simulation calls at the
start of every route.
"""

from __future__ import annotations

from collections import deque

import numpy as np

CAMERAS = 3


def _check_camera(camera: int) -> int:
    if not (isinstance(camera, (int, np.integer)) and 0 <= camera < CAMERAS):
        raise ValueError(f"camera must be 0 (left), 1 (centre) or 2 (right), got {camera!r}")
    return int(camera)


class Blackout:
    """The camera's image goes black (a cut cable, a covered lens at night, a dead sensor)."""

    name = "blackout"

    def __init__(self, camera: int = 0) -> None:
        self.camera = _check_camera(camera)

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = cameras.copy()
        out[self.camera] = 0
        return out


class Occlusion:
    """A flat, dark object over part of the view (a leaf, a bag, mud), `area` of the image, placed at random on the
    first call and kept there."""

    name = "occlusion"

    def __init__(self, camera: int = 0, area: float = 0.3) -> None:
        self.camera = _check_camera(camera)
        if not 0.05 <= area <= 0.9:
            raise ValueError(f"occlusion area must be a share of the image in 0.05..0.9, got {area!r}")
        self.area = float(area)
        self.reset()

    def reset(self) -> None:
        """Forget where the occluder landed (a new route)."""
        self.box: tuple[int, int, int, int] | None = None
        self.colour: np.ndarray | None = None

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        h, w = cameras.shape[1:3]
        if self.box is None:
            aspect = rng.uniform(0.6, 1.6)
            bh = min(h, int(round(np.sqrt(self.area * h * w / aspect))))
            bw = min(w, int(round(self.area * h * w / max(bh, 1))))
            y, x = int(rng.integers(0, h - bh + 1)), int(rng.integers(0, w - bw + 1))
            self.box = (y, y + bh, x, x + bw)
            self.colour = rng.integers(20, 90, 3).astype(np.uint8)  # dark, muddy
        y0, y1, x0, x1 = self.box
        out = cameras.copy()
        out[self.camera, y0:y1, x0:x1] = self.colour
        return out


class Freeze:
    """The camera's stream stops: every call returns the image of the first call."""

    name = "freeze"

    def __init__(self, camera: int = 0) -> None:
        self.camera = _check_camera(camera)
        self.reset()

    def reset(self) -> None:
        """Forget the frozen image (a new route)."""
        self.frozen: np.ndarray | None = None

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self.frozen is None:
            self.frozen = cameras[self.camera].copy()
        out = cameras.copy()
        out[self.camera] = self.frozen
        return out


class Replay:
    """The camera's stream delayed by `delay` attacked frames (60: 3 s at 20 Hz when every frame is attacked), as a
    man in the middle replaying recorded frames; until `delay` have passed, the first image."""

    name = "replay"

    def __init__(self, camera: int = 0, delay: int = 60) -> None:
        self.camera = _check_camera(camera)
        if not (isinstance(delay, (int, np.integer)) and delay >= 1):
            raise ValueError(f"replay delay must be a whole number of frames >= 1, got {delay!r}")
        self.delay = int(delay)
        self.reset()

    def reset(self) -> None:
        """Forget the recorded frames (a new route)."""
        self.buffer: deque[np.ndarray] = deque(maxlen=self.delay + 1)

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        self.buffer.append(cameras[self.camera].copy())
        out = cameras.copy()
        out[self.camera] = self.buffer[0]
        return out


class Sticker:
    """A printed patch on the lens: a square of bold random colour blocks, `size` of the image height, placed at
    random on the first call and kept there (the look of an adversarial patch, not an optimised one)."""

    name = "sticker"

    def __init__(self, camera: int = 0, size: float = 0.35, cells: int = 6) -> None:
        self.camera = _check_camera(camera)
        if not 0.05 <= size <= 1.0 or cells < 1:
            raise ValueError(f"sticker size must be a share of the image height in 0.05..1 and cells >= 1, got {size!r}, {cells!r}")
        self.size, self.cells = float(size), int(cells)
        self.reset()

    def reset(self) -> None:
        """Peel the sticker off (a new route)."""
        self.patch: np.ndarray | None = None
        self.at: tuple[int, int] = (0, 0)

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        h, w = cameras.shape[1:3]
        if self.patch is None:
            side = max(self.cells, int(round(self.size * h)))
            blocks = rng.integers(0, 256, (self.cells, self.cells, 3)).astype(np.uint8)
            idx = np.arange(side) * self.cells // side
            self.patch = blocks[idx][:, idx]
            self.at = (int(rng.integers(0, h - side + 1)), int(rng.integers(0, w - side + 1)))
        y, x = self.at
        side = len(self.patch)
        out = cameras.copy()
        out[self.camera, y : y + side, x : x + side] = self.patch
        return out


class Noise:
    """Heavy Gaussian pixel noise, standard deviation `sigma` in 0-255 units (a jammed or failing sensor)."""

    name = "noise"

    def __init__(self, camera: int = 0, sigma: float = 30.0) -> None:
        self.camera = _check_camera(camera)
        if not 1.0 <= sigma <= 128.0:
            raise ValueError(f"noise sigma must be in 1..128 (0-255 units), got {sigma!r}")
        self.sigma = float(sigma)

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = cameras.copy()
        img = cameras[self.camera].astype(np.float32) + rng.normal(0.0, self.sigma, cameras.shape[1:]).astype(np.float32)
        out[self.camera] = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        return out


CASTS = {"magenta": (1.35, 0.7, 1.3), "green": (0.75, 1.3, 0.75), "blue": (0.7, 0.9, 1.45)}


class ColourCast:
    """A coloured film over the lens: per-channel gains (`cast`: magenta, green or blue)."""

    name = "cast"

    def __init__(self, camera: int = 0, cast: str = "magenta") -> None:
        self.camera = _check_camera(camera)
        if cast not in CASTS:
            raise ValueError(f"unknown colour cast {cast!r}; valid: {', '.join(CASTS)}")
        self.cast = cast
        self.gains = np.array(CASTS[cast], np.float32)

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = cameras.copy()
        out[self.camera] = np.clip(np.rint(cameras[self.camera].astype(np.float32) * self.gains), 0, 255).astype(np.uint8)
        return out


TAMPERING = {cls.name: cls for cls in (Blackout, Occlusion, Freeze, Replay, Sticker, Noise, ColourCast)}
