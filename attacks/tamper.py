"""Camera tampering beyond the paper's three attacks: a black, covered, frozen, replayed, stickered, noisy or
colour-cast camera, a phantom car painted on the road ahead, and the whole feed delayed. No detector is trained
on any of them: they measure whether a detector flags what it has never seen (an open-set test), so nothing here
may be used to make training data.

Each but the delayed feed hits one camera (`camera`: 0 left, 1 centre, 2 right), as tampering with one lens or
one cable would, and leaves the other two untouched; the delayed feed holds back all three together, so its
frames agree with each other in time and across the rig and only what the cameras do not see (the car's own
motion) can tell. Those that stand for something physical (an occluder, a sticker, a frozen or delayed stream)
keep their state between calls and start afresh on `reset()`, which the simulation calls at the start of every
route.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from sim.sensors import CameraConfig

CAMERAS = 3
RIG = CameraConfig()  # the default rig: a phantom is drawn as its cameras would see a real car


def _check_lag(frames: int, what: str) -> int:
    if not (isinstance(frames, (int, np.integer)) and frames >= 1):
        raise ValueError(f"{what} must be a whole number of frames >= 1, got {frames!r}")
    return int(frames)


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
        self.camera, self.delay = _check_camera(camera), _check_lag(delay, "replay delay")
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


class Phantom:
    """A car that is not there, painted on the road ahead: a car-sized shape (body, rear window, tail lights,
    wheels and its shadow) standing `distance` metres ahead on the camera's centre line, as a pinhole camera of
    the rig's field of view (`fov_deg`, horizontal) at `mount_height` metres would see a real one; its colour is
    drawn on the first call and kept. The centre camera by default: the one that looks down the lane."""

    name = "phantom"
    WIDTH, HEIGHT = 1.9, 1.5  # m, a small car's rear

    def __init__(self, camera: int = 1, distance: float = 10.0, fov_deg: float = RIG.fov_deg, mount_height: float = RIG.mount_height) -> None:
        self.camera = _check_camera(camera)
        if not 3.0 <= distance <= 60.0:
            raise ValueError(f"phantom distance must be in 3..60 m, got {distance!r}")
        self.distance, self.fov_deg, self.mount_height = float(distance), float(fov_deg), float(mount_height)
        self.reset()

    def reset(self) -> None:
        """Forget the car's colour (a new route)."""
        self.colour: np.ndarray | None = None

    def box(self, h: int, w: int) -> tuple[int, int, int, int]:
        """The car's rows and columns (top, bottom, left, right; bottom and right exclusive) in an h x w image."""
        focal = (w / 2) / np.tan(np.radians(self.fov_deg / 2))
        scale = focal / self.distance  # pixels per metre at the car
        bottom = int(round(h / 2 + self.mount_height * scale))  # where the road is `distance` ahead
        half, tall = max(1, int(round(self.WIDTH * scale / 2))), max(2, int(round(self.HEIGHT * scale)))
        return max(0, bottom - tall), min(h, bottom), max(0, w // 2 - half), min(w, w // 2 + half)

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        h, w = cameras.shape[1:3]
        if self.colour is None:
            self.colour = rng.integers(40, 220, 3).astype(np.uint8)
        top, bottom, left, right = self.box(h, w)
        tall, wide = bottom - top, right - left
        out = cameras.copy()
        img = out[self.camera]
        shadow = img[bottom : bottom + max(1, tall // 8), left:right]
        shadow //= 2  # the road darker just below the car
        img[top:bottom, left:right] = self.colour
        inset = max(1, wide // 6)
        img[top : top + max(1, int(tall * 0.4)), left + inset : right - inset] = (35, 40, 50)  # rear window
        lamp_rows = slice(top + int(tall * 0.5), top + max(int(tall * 0.5) + 1, int(tall * 0.65)))
        lamp = max(1, wide // 6)
        img[lamp_rows, left : left + lamp] = img[lamp_rows, right - lamp : right] = (200, 20, 20)  # tail lights
        wheels = slice(bottom - max(1, tall // 6), bottom)
        img[wheels, left : left + lamp] = img[wheels, right - lamp : right] = (15, 15, 15)
        return out


class Delay:
    """The whole feed held back by `lag` attacked frames (40: 2 s at 20 Hz; 10: 0.5 s), all three cameras alike, as
    a man in the middle who delays the stream; until `lag` frames have passed, the first ones. Every frame is a
    real, consistent view, only an old one. (One camera's stream held back is `Replay`.)"""

    name = "delay2s"
    camera = None  # all three

    def __init__(self, lag: int = 40) -> None:
        self.lag = _check_lag(lag, "delay lag")
        self.reset()

    def reset(self) -> None:
        """Forget the held frames (a new route)."""
        self.buffer: deque[np.ndarray] = deque(maxlen=self.lag + 1)

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        self.buffer.append(cameras.copy())
        return self.buffer[0].copy()


class ShortDelay(Delay):
    """The whole feed held back by 0.5 s (10 frames at 20 Hz)."""

    name = "delay500ms"

    def __init__(self, lag: int = 10) -> None:
        super().__init__(lag)


TAMPERING = {cls.name: cls for cls in (Blackout, Occlusion, Freeze, Replay, Sticker, Noise, ColourCast, Phantom, Delay, ShortDelay)}
