"""`--video`: an MP4 of a run, written frame by frame. Each video frame shows the three cameras as the agent
received them (attacked frames as attacked, framed in red), a top-down view of the ego (green, heading up), its
route, nearby vehicles and pedestrians, and a status strip: frame, simulated time, speed, command, attack,
the detector's alarm, the gate's fallback and infractions as they happen.

The drawing takes plain arrays (lane centre lines, building corners, route points), so it knows nothing of the
simulator. MPEG-4 Part 2 (`mp4v`) is the codec: OpenCV's pip wheels encode it without a system FFmpeg.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from core.io import atomic_path

FOURCC = "mp4v"
SIM_HZ = 20
PX_PER_M = 3.0  # top-down scale
CAMERA_ROW_PX = 192  # cameras are scaled up (by a whole factor) to about this height
STRIP_PX = 44  # status strip height
INFRACTION_SHOWN_S = 3.0  # how long an infraction stays on the strip
BGR = {
    "road": (85, 85, 85),
    "ground": (32, 40, 32),
    "building": (95, 80, 80),
    "route": (200, 120, 40),
    "ego": (60, 200, 60),
    "vehicle": (230, 230, 230),
    "walker": (40, 160, 255),
    "attack": (40, 40, 230),
    "alarm": (0, 200, 255),
    "fallback": (255, 120, 200),
    "text": (235, 235, 235),
    "strip": (20, 20, 20),
}


class VideoError(RuntimeError):
    """The video cannot be written (no encoder for the codec, or an unwritable file)."""


@dataclass
class VideoFrame:
    """What one video frame shows: the observation the agent received and the world around it at that moment."""

    frame: int
    time: float
    speed: float  # m/s
    command: str
    cameras: np.ndarray  # (3, H, W, 3) uint8 RGB, as the agent received them
    ego: tuple[float, float, float]  # x, y, yaw (map frame)
    ego_size: tuple[float, float]  # length, width (m)
    vehicles: np.ndarray  # (K, >= 6): x, y, yaw, speed, length, width
    walkers: np.ndarray  # (M, >= 2): x, y, ...
    attacked: bool = False
    alarm: str | None = None  # the detector's label when it alarmed on this frame
    fallback: str | None = None  # "brake" while the fallback drives, "hold" while a suspect frame is dropped
    infractions: list[str] = field(default_factory=list)  # infractions that happened on this frame


def town_map(
    lanes: list[np.ndarray], buildings: list[np.ndarray], route: np.ndarray, lane_width: float, px_per_m: float = PX_PER_M
) -> tuple[np.ndarray, np.ndarray]:
    """The static top-down layer (BGR) and the affine (2, 3) from map metres to its pixels (north up)."""
    pts = np.concatenate([np.concatenate(lanes), np.asarray(route, float).reshape(-1, 2)])
    lo, hi = pts.min(0) - 40.0, pts.max(0) + 40.0
    size = np.ceil((hi - lo) * px_per_m).astype(int)
    to_px = np.array([[px_per_m, 0.0, -lo[0] * px_per_m], [0.0, -px_per_m, hi[1] * px_per_m]])
    img = np.full((size[1], size[0], 3), BGR["ground"], np.uint8)

    def px(p: np.ndarray) -> np.ndarray:
        return np.round(np.asarray(p, float) @ to_px[:, :2].T + to_px[:, 2]).astype(np.int32)

    thick = max(1, int(round(lane_width * px_per_m)))
    for lane in lanes:
        cv2.polylines(img, [px(lane)], False, BGR["road"], thick, cv2.LINE_AA)
    for corners in buildings:
        cv2.fillPoly(img, [px(corners)], BGR["building"], cv2.LINE_AA)
    cv2.polylines(img, [px(route)], False, BGR["route"], 2, cv2.LINE_AA)
    return img, to_px


def check_encoder(folder: str | Path) -> None:
    """Raise VideoError unless a video can be written into `folder` (checked before a run, so no run is lost)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".encoder-check.", suffix=".mp4", dir=folder)
    except OSError as e:
        raise VideoError(f"cannot write a video into {folder}: {e.strerror}") from None
    os.close(fd)
    try:
        writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*FOURCC), SIM_HZ, (64, 64))
        ok = writer.isOpened()
        writer.release()
    finally:
        os.unlink(tmp)
    if not ok:
        raise VideoError(f"cannot write a video into {folder}: OpenCV has no {FOURCC!r} encoder here")


class RunVideo:
    """An MP4 written frame by frame, every `every`-th simulation frame (no frames kept in memory).

    Use as a context manager: the file appears under its name only when the run ends without an exception."""

    def __init__(
        self,
        path: str | Path,
        lanes: list[np.ndarray],
        buildings: list[np.ndarray],
        route: np.ndarray,
        camera_shape: tuple[int, int],
        lane_width: float,
        every: int = 2,
    ) -> None:
        if every < 1:
            raise ValueError(f"--video-every must be >= 1, got {every}")
        self.path, self.every = Path(path), every
        h, w = camera_shape
        self.scale = max(1, round(CAMERA_ROW_PX / h))
        self.cam_h, self.cam_w = h * self.scale, w * self.scale
        self.side = self.cam_h  # the top-down view is square, as tall as the cameras
        self.size = (3 * self.cam_w + self.side, self.cam_h + STRIP_PX)  # (width, height)
        self.map, to_px = town_map(lanes, buildings, route, lane_width)
        self.px_to_world = np.linalg.inv(np.vstack([to_px, [0, 0, 1]]))[:2]  # map-layer pixels -> metres
        self.recent: list[tuple[float, str]] = []  # (time, text) of infractions still shown
        self._stack = contextlib.ExitStack()
        self.writer: cv2.VideoWriter | None = None

    def __enter__(self) -> RunVideo:
        tmp = self._stack.enter_context(atomic_path(self.path, suffix=".mp4"))
        self.writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*FOURCC), SIM_HZ / self.every, self.size)
        if not self.writer.isOpened():
            self._stack.close()
            raise VideoError(f"cannot write {self.path}: OpenCV has no {FOURCC!r} encoder here (or the file is not writable)")
        return self

    def __exit__(self, *exc) -> None:
        if self.writer is not None:
            self.writer.release()
        self._stack.__exit__(*exc)

    def wants(self, frame: int) -> bool:
        """Whether simulation frame `frame` goes into the video."""
        return frame % self.every == 0

    def add(self, f: VideoFrame) -> None:
        """Draw one frame and append it to the file."""
        self.recent = [(t, s) for t, s in self.recent if f.time - t < INFRACTION_SHOWN_S] + [(f.time, s) for s in f.infractions]
        self.writer.write(self.compose(f))

    def compose(self, f: VideoFrame) -> np.ndarray:
        """The BGR image of one video frame: cameras | top-down, over the status strip."""
        img = np.zeros((self.size[1], self.size[0], 3), np.uint8)
        cams = np.concatenate(list(f.cameras[..., ::-1]), axis=1)  # RGB -> BGR, left | centre | right
        if self.scale > 1:
            cams = cv2.resize(cams, (3 * self.cam_w, self.cam_h), interpolation=cv2.INTER_NEAREST)
        img[: self.cam_h, : 3 * self.cam_w] = cams
        if f.attacked:
            cv2.rectangle(img, (1, 1), (3 * self.cam_w - 2, self.cam_h - 2), BGR["attack"], 3)
        img[: self.cam_h, 3 * self.cam_w :] = self.top_down(f)
        self.strip(img[self.cam_h :], f)
        return img

    def top_down(self, f: VideoFrame) -> np.ndarray:
        """A heading-up view around the ego: the map layer warped, then vehicles, pedestrians and the ego drawn."""
        x, y, yaw = f.ego
        k, s = PX_PER_M, self.side
        centre = np.array([s / 2, s * 0.62])  # the ego sits below the middle: more road ahead than behind
        c, si = np.cos(yaw), np.sin(yaw)
        # map metres -> view pixels: forward is up, left is left
        world_to_view = np.array([[si * k, -c * k, 0.0], [-c * k, -si * k, 0.0]])
        world_to_view[:, 2] = centre - world_to_view[:, :2] @ [x, y]
        to_world = self.px_to_world
        warp = np.hstack([world_to_view[:, :2] @ to_world[:, :2], (world_to_view[:, :2] @ to_world[:, 2] + world_to_view[:, 2])[:, None]])
        view = cv2.warpAffine(self.map, warp, (s, s), flags=cv2.INTER_NEAREST, borderValue=BGR["ground"])

        def box(cx, cy, heading, length, width, colour):
            d = np.array([np.cos(heading), np.sin(heading)])
            n = np.array([-d[1], d[0]])
            corners = np.array([[cx, cy]]) + np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) @ np.stack([d * length / 2, n * width / 2])
            pts = np.round(corners @ world_to_view[:, :2].T + world_to_view[:, 2]).astype(np.int32)
            cv2.fillPoly(view, [pts], colour, cv2.LINE_AA)

        reach = 0.8 * s / k
        for v in f.vehicles:
            if abs(v[0] - x) < reach and abs(v[1] - y) < reach:
                box(v[0], v[1], v[2], v[4], v[5], BGR["vehicle"])
        for w in f.walkers:
            if abs(w[0] - x) < reach and abs(w[1] - y) < reach:
                p = np.round(world_to_view[:, :2] @ w[:2] + world_to_view[:, 2]).astype(int)
                cv2.circle(view, (int(p[0]), int(p[1])), 3, BGR["walker"], -1, cv2.LINE_AA)
        box(x, y, yaw, *f.ego_size, BGR["ego"])
        return view

    def strip(self, img: np.ndarray, f: VideoFrame) -> None:
        """The status strip, drawn in place: one line of state, one of events."""
        img[:] = BGR["strip"]
        font, small = cv2.FONT_HERSHEY_SIMPLEX, 0.45
        state = f"frame {f.frame}   t {f.time:.1f} s   {f.speed:.1f} m/s   command {f.command}"
        cv2.putText(img, state, (8, 17), font, small, BGR["text"], 1, cv2.LINE_AA)
        x = 8
        for text, colour, on in (
            ("ATTACKED", BGR["attack"], f.attacked),
            (f"ALARM {f.alarm}", BGR["alarm"], f.alarm is not None),
            (f"FALLBACK {f.fallback}", BGR["fallback"], f.fallback is not None),
        ):
            if on:
                cv2.putText(img, text, (x, 37), font, small, colour, 1, cv2.LINE_AA)
                x += cv2.getTextSize(text, font, small, 1)[0][0] + 16
        if self.recent:
            events = "   ".join(text.replace("_", " ") for _, text in self.recent[-3:])
            cv2.putText(img, events, (max(x, self.size[0] // 2), 37), font, small, BGR["attack"], 1, cv2.LINE_AA)


def read_frames(path: str | Path, every: int = 1) -> tuple[int, list[np.ndarray]]:
    """The number of frames in a video file and every `every`-th frame (0, every, ...) as BGR arrays."""
    cap = cv2.VideoCapture(str(path))
    frames, i = [], 0
    try:
        while True:
            ok, img = cap.read()
            if not ok:
                return i, frames
            if i % every == 0:
                frames.append(img)
            i += 1
    finally:
        cap.release()
