"""The camera-against-lidar check: what each camera shows must agree with what the lidar, which no attack touches,
measures.

A small network looks at each camera alone (the agents' 48 x 80 view) and says, for each of WEDGES column wedges of
the image, whether something stands within 6, 10 and 15 m there (REACH_M). The lidar's nearest return in the same
wedge, from the agents' bird's-eye histogram, says whether that holds. A wedge contradicts the lidar where the camera
is sure of something near that the lidar shows free well past it (FREE_PAST_M: a phantom, an occluder, a sticker, a
black or noisy camera), or sure of nothing within 15 m where the lidar has a return within CLOSE_M (a delayed,
frozen or replayed view that misses what stands there now). The network learns from clean demonstrations with the
lidar's ranges as targets, nothing else: no attack is in its data. A frame is flagged when at least `wedges` wedges
contradict at `confidence` or more, both chosen on the demonstrations' validation episodes for a benign flag rate
(`python -m detectors.lidar_check_fit`).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
from torch import nn

from agents.inputs import BEV_RES, BEV_SIZE, BEV_X, BEV_Y, IMG_H, IMG_W, camera_input, lidar_bev
from core.numpy_nn import Conv, sigmoid
from core.weights import learned_file, load_weights
from sim.sensors import CameraConfig

WEIGHTS = Path(__file__).with_name("lidar_check.safetensors")
FIT_COMMAND = "python -m detectors.lidar_check_fit --data data/demos_benign"
WEDGES = 10  # column wedges per camera, IMG_W // WEDGES pixels wide (10 degrees at the image centre)
REACH_M = (6.0, 10.0, 15.0)  # the network says, per wedge, whether the nearest thing is closer than each
FREE_PAST_M = (10.0, 15.0, 21.0)  # a near call contradicts the lidar when its nearest return is at least this far
CLOSE_M = 6.0  # a "nothing within 15 m" call contradicts a lidar return this close
RIG = CameraConfig()  # the rig the geometry is for: its yaws, field of view and where the cameras sit


@lru_cache(maxsize=1)
def wedge_cells() -> tuple[tuple[tuple[np.ndarray, np.ndarray], ...], ...]:
    """Per camera and wedge: the flat indices of the bird's-eye cells it sees there and their ranges from the camera."""
    ix, iy = np.meshgrid(np.arange(BEV_SIZE), np.arange(BEV_SIZE), indexing="ij")
    x = BEV_X[0] + (ix.ravel() + 0.5) * BEV_RES - RIG.forward  # from the cameras' optical centre
    y = BEV_Y[0] + (iy.ravel() + 0.5) * BEV_RES
    half = np.radians(RIG.fov_deg / 2)
    focal = (IMG_W / 2) / np.tan(half)
    out = []
    for yaw in np.radians(RIG.yaws_deg):
        a = (np.arctan2(y, x) - yaw + np.pi) % (2 * np.pi) - np.pi  # bearing from the camera's axis, left positive
        seen = np.abs(a) < half
        column = IMG_W / 2 - focal * np.tan(a[seen])  # image column: left of the view is column 0
        wedge = np.clip(column // (IMG_W // WEDGES), 0, WEDGES - 1).astype(np.int64)
        cells, r = np.flatnonzero(seen), np.hypot(x, y)[seen].astype(np.float32)
        out.append(tuple((cells[wedge == k], r[wedge == k]) for k in range(WEDGES)))
    return tuple(out)


def wedge_ranges(bev: np.ndarray) -> np.ndarray:
    """(B, 2, 64, 64) lidar histograms -> (B, 3, WEDGES): the range of each camera wedge's nearest return (inf: none)."""
    occupied = (bev.reshape(len(bev), 2, -1) > 0).any(1)
    out = np.full((len(bev), 3, WEDGES), np.inf, np.float32)
    for c, wedges in enumerate(wedge_cells()):
        for k, (cells, r) in enumerate(wedges):
            out[:, c, k] = np.where(occupied[:, cells], r, np.inf).min(1)
    return out


def _conv(cin: int, cout: int, k: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class LidarCheckNet(nn.Module):
    """(B, 3, 48, 80) camera views -> (B, len(REACH_M), WEDGES) logits: something within each reach, per wedge."""

    def __init__(self) -> None:
        super().__init__()
        self.body = nn.Sequential(_conv(3, 24, 5, 2), _conv(24, 32, 3, 2), _conv(32, 48, 3, 2), _conv(48, 64, 3, 1))  # -> 6 x 10
        self.head = nn.Conv2d(64, len(REACH_M), (IMG_H // 8, 1))  # one column of the map per wedge

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(x))[:, :, 0, :]


def to_input(views: np.ndarray) -> torch.Tensor:
    """(B, 48, 80, 3) uint8 views -> the network's (B, 3, 48, 80) float input in [-0.5, 0.5]."""
    return torch.from_numpy(np.ascontiguousarray(views)).permute(0, 3, 1, 2).float() / 255.0 - 0.5


class NumpyLidarCheckNet:
    """LidarCheckNet's forward pass in numpy (the same bits on any x86-64 CPU: core.numpy_nn), channels-last."""

    def __init__(self, net: LidarCheckNet) -> None:
        assert not net.training, "copy an eval-mode network (BatchNorm's running statistics)"
        self.body = [Conv(m[0], m[1]) for m in net.body]
        w = net.head.weight.detach().numpy().astype(np.float32)  # (R, 64, rows, 1)
        self.head_w = np.ascontiguousarray(w[..., 0].transpose(2, 1, 0).reshape(-1, w.shape[0]))  # (rows * 64, R)
        self.head_b = net.head.bias.detach().numpy().astype(np.float32)

    def __call__(self, views: np.ndarray) -> np.ndarray:
        """(B, 48, 80, 3) uint8 -> (B, len(REACH_M), WEDGES) probabilities."""
        x = views.astype(np.float32) * np.float32(1 / 255.0) - np.float32(0.5)
        for conv in self.body:
            x = conv(x)
        b, h, w, c = x.shape
        cols = np.ascontiguousarray(x.transpose(0, 2, 1, 3)).reshape(b * w, h * c)  # each wedge's column, rows then channels
        logits = (cols @ self.head_w + self.head_b).reshape(b, w, -1).transpose(0, 2, 1)
        return sigmoid(logits)


def contradictions(p: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    """Per wedge, how sure the camera is of a call the lidar contradicts (0 where it contradicts nothing):
    p (B, 3 cameras, len(REACH_M), WEDGES) probabilities, ranges (B, 3, WEDGES) -> (B, 3, WEDGES)."""
    near = [np.where(ranges >= free, p[:, :, k], 0.0) for k, free in enumerate(FREE_PAST_M)]
    nothing = np.where(ranges < CLOSE_M, 1.0 - p[:, :, -1], 0.0)
    return np.max(np.stack([*near, nothing]), 0)


def flagged_wedges(p: np.ndarray, ranges: np.ndarray, confidence: float) -> np.ndarray:
    """(B,) how many wedges of the rig contradict the lidar at `confidence` or more."""
    return (contradictions(p, ranges) >= confidence).reshape(len(p), -1).sum(1)


class LidarCheck:
    """The shipped check: `margin(cameras, lidar)` of a frame, >= 1 when flagged (its contradicting wedges over the
    number that flags a frame)."""

    def __init__(self, weights: Path | str = WEIGHTS) -> None:
        self.weights = Path(weights)
        net = LidarCheckNet()
        card = load_weights(net, self.weights, FIT_COMMAND)
        self.net = NumpyLidarCheckNet(net.eval())
        self.confidence, self.wedges = float(card["confidence"]), int(card["wedges"])
        self.learned_files = learned_file(self.weights)

    def probabilities(self, cameras: np.ndarray) -> np.ndarray:
        """(3, H, W, 3) rendered cameras -> (1, 3, len(REACH_M), WEDGES) the network's calls."""
        return self.net(camera_input(cameras))[None]

    def margin(self, cameras: np.ndarray, lidar: np.ndarray) -> float:
        """The frame's contradicting wedges over `wedges`: cameras (3, H, W, 3), lidar (N, 3) ego-frame points."""
        ranges = wedge_ranges(lidar_bev(lidar)[None])
        return float(flagged_wedges(self.probabilities(cameras), ranges, self.confidence)[0]) / self.wedges
