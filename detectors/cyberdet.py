"""CyberDet (the paper's strongest baseline): k-th order image differences fed to a ResNet classifier.

The three cameras of frame t, each turned into its horizontal and vertical k-th order differences per
colour channel (k = 1: 18 channels), at the cameras' own 96x160 (the differences are the high-frequency
content the method reads; averaging down would remove it), into a ResNet-18 layout (four stages of two
basic blocks, 64-128-256-512 channels, AD²'s block: 12.6 M parameters). The paper's is a 23.5 M-parameter ResNet-50,
too slow to train on two CPU cores; the tables say which one ran.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

import core.numpy_nn as npnn
from core.weights import learned_file, load_weights
from detectors import DetectorLoadError
from detectors.ad2 import BasicBlock
from sim.contracts import DETECTOR_LABELS, Observation

WEIGHTS = Path(__file__).with_name("cyberdet.safetensors")
TRAIN_COMMAND = "python -m detectors.train --model cyberdet"
ORDER = 1  # k


def differences_array(cameras: np.ndarray, k: int = ORDER) -> np.ndarray:
    """uint8 (B, 3 cameras, H, W, 3) -> float32 (B, H, W, 3 cameras x 3 colours x 2 directions), channels-last: k-th
    order differences along x and y, zero-padded at the far edge, scaled to about [-1, 1]."""
    b, c, h, w, _ = cameras.shape
    x = (cameras.astype(np.float32) / np.float32(255.0)).transpose(0, 2, 3, 1, 4).reshape(b, h, w, c * 3)
    dx, dy = x, x
    for _ in range(k):
        dx = np.pad(dx[:, :, 1:] - dx[:, :, :-1], ((0, 0), (0, 0), (0, 1), (0, 0)))
        dy = np.pad(dy[:, 1:] - dy[:, :-1], ((0, 0), (0, 1), (0, 0), (0, 0)))
    return np.concatenate([dx, dy], axis=3) * np.float32(4.0)


def differences(cameras: np.ndarray, k: int = ORDER) -> torch.Tensor:
    """`differences_array` as CyberDetNet's channels-first tensor (B, 18, H, W), for training."""
    return torch.from_numpy(differences_array(cameras, k)).permute(0, 3, 1, 2).contiguous()


class CyberDetNet(nn.Module):
    """ResNet-18 layout over the 18 difference channels of frame t -> logits over DETECTOR_LABELS."""

    def __init__(self, channels: int = 18) -> None:
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(channels, 64, 7, 2, 3, bias=False), nn.BatchNorm2d(64), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2, 1))
        widths, layers, cin = (64, 128, 256, 512), [], 64
        for i, w in enumerate(widths):
            layers += [BasicBlock(cin, w, 1 if i == 0 else 2), BasicBlock(w, w)]
            cin = w
        self.layers = nn.Sequential(*layers)
        self.fc = nn.Linear(512, len(DETECTOR_LABELS))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.layers(self.stem(x)).mean(dim=(2, 3)))


class CyberDet:
    """The CyberDet detector plugin (the `Detector` contract); it reads frame t only and infers in numpy."""

    name = "cyberdet"
    chunk = 4  # frames per numpy pass in `predict`

    def __init__(self, weights: Path | str = WEIGHTS) -> None:
        self.net = CyberDetNet()
        self.card = load_weights(self.net, Path(weights), TRAIN_COMMAND, error=DetectorLoadError)
        self.learned_files = learned_file(Path(weights))  # result.json records what the run loaded
        self.order = self.card["loader"].get("order")
        if self.order not in (1, 2):
            raise DetectorLoadError(f"weights file {weights} gives difference order {self.order!r}, not 1 or 2; retrain with: {TRAIN_COMMAND}")
        self.net.eval()
        self.infer = npnn.ResNet(self.net.stem, self.net.layers, self.net.fc)  # its numpy copy

    def predict(self, prev_cameras: np.ndarray, cameras: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Batched (B, 3, H, W, 3) uint8 frames (t-1 is unused) -> (labels (B,), scores (B, 4)); infers in numpy."""
        logits = [self.infer(differences_array(cameras[i : i + self.chunk], self.order)) for i in range(0, len(cameras), self.chunk)]
        scores = npnn.softmax(np.concatenate(logits))
        return scores.argmax(1), scores

    def reset(self, route, rng: np.random.Generator) -> None:
        """Nothing to forget: CyberDet looks at one frame."""

    def observe(self, obs: Observation) -> np.ndarray:
        """Scores (4,) for the current frame."""
        return self.predict(obs.cameras[None], obs.cameras[None])[1][0]
