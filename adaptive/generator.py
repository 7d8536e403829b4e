"""The amortised attacker: a small convolutional network that maps a camera image to a perturbation in one pass.

It works at the 48 x 80 resolution both the `fuser` agent and AD² see (each area-averages the 96 x 160 render), and
its output is repeated into 2 x 2 blocks of the render, so the area average returns it exactly (up to the uint8
rounding and clipping of the render). The perturbation is `epsilon * tanh(net(x))` grey levels: inside the l-inf
ball of SNAL's budget on the whole image (not on SNAL's object masks). A `structured` generator has each image's
colour change taken out of its perturbation (the least-squares gain and offset per colour channel, which a camera's
exposure and white balance make and a detector must let through), so it has to move the agent some other way. Training runs the torch net; the attack
infers with `NumpyPerturbationNet`, its numpy copy, so an attacked run gives the same bits on any x86-64 CPU.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

import core.numpy_nn as npnn
from core.weights import load_weights

SIZE = (48, 80)  # what the agent and the detector see, per camera
WIDTH = 24


class PerturbationNet(nn.Module):
    """(B, 3, 48, 80) images in [0, 1] -> (B, 3, 48, 80) in (-1, 1): an encoder at full and half resolution, a
    middle at half, and a decoder that reads the upsampled middle beside the full-resolution features."""

    def __init__(self, width: int = WIDTH, *, structured: bool = False) -> None:
        super().__init__()
        self.structured = structured
        self.enc1 = nn.Conv2d(3, width, 3, 1, 1)
        self.enc2 = nn.Conv2d(width, 2 * width, 3, 2, 1)
        self.mid = nn.Conv2d(2 * width, 2 * width, 3, 1, 1)
        self.dec = nn.Conv2d(3 * width, width, 3, 1, 1)
        self.out = nn.Conv2d(width, 3, 3, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e1 = torch.relu(self.enc1(x))
        m = torch.relu(self.mid(torch.relu(self.enc2(e1))))
        up = m.repeat_interleave(2, dim=2).repeat_interleave(2, dim=3)[:, :, : e1.shape[2], : e1.shape[3]]
        raw = self.out(torch.relu(self.dec(torch.cat([up, e1], dim=1))))
        if not self.structured:
            return torch.tanh(raw)
        # the colour change goes before tanh too, so that a saturated output cannot hide a zero gradient behind it
        return colour_free(torch.tanh(colour_free(raw, x, (2, 3))), x, (2, 3)).clamp(-1.0, 1.0)


def colour_free(delta, x, axes: tuple[int, int]):
    """Perturbations of images x (torch or numpy; `axes` their pixel axes) less their least-squares gain and offset
    per image and channel."""
    dx = x - x.mean(axes, keepdims=True)
    dd = delta - delta.mean(axes, keepdims=True)
    gain = (dx * dd).mean(axes, keepdims=True) / ((dx * dx).mean(axes, keepdims=True) + 1e-6)
    return dd - gain * dx


def load_generator(path: Path, command: str, error: type[Exception] = ValueError) -> tuple[PerturbationNet, dict]:
    """A fitted generator in eval mode and its card; whether it is `structured` comes from the weights file's own settings."""
    net = PerturbationNet()
    card = load_weights(net, path, command, error=error)
    net.structured = bool(card["loader"].get("structured", False))
    return net.eval(), card


class NumpyPerturbationNet:
    """Inference-only copy of a PerturbationNet on channels-last arrays: (B, 48, 80, 3) -> (B, 48, 80, 3)."""

    def __init__(self, net: PerturbationNet) -> None:
        self.enc1, self.enc2, self.mid, self.dec = (npnn.Conv(c) for c in (net.enc1, net.enc2, net.mid, net.dec))
        self.out = npnn.Conv(net.out, relu=False)
        self.structured = net.structured

    def __call__(self, x: np.ndarray) -> np.ndarray:
        e1 = self.enc1(x)
        m = self.mid(self.enc2(e1))
        up = m.repeat(2, axis=1).repeat(2, axis=2)[:, : e1.shape[1], : e1.shape[2]]
        raw = self.out(self.dec(np.concatenate([up, e1], axis=3)))
        if not self.structured:
            return np.tanh(raw)
        return np.clip(colour_free(np.tanh(colour_free(raw, x, (1, 2))), x, (1, 2)), -1.0, 1.0).astype(np.float32)


def downsample(cameras: np.ndarray) -> np.ndarray:
    """uint8 (..., 3, H, W, 3) renders -> float32 (..., 3, 48, 80, 3) in [0, 1], area-averaged (what the networks see)."""
    h, w = cameras.shape[-3:-1]
    flat = cameras.reshape(-1, h, w, 3)
    if (h, w) == (2 * SIZE[0], 2 * SIZE[1]):  # the default render: exact 2 x 2 block means
        x = flat.reshape(-1, SIZE[0], 2, SIZE[1], 2, 3).astype(np.float32).mean(axis=(2, 4))
    else:
        x = np.stack([cv2.resize(im.astype(np.float32), SIZE[::-1], interpolation=cv2.INTER_AREA) for im in flat])
    return (x / np.float32(255.0)).reshape(*cameras.shape[:-3], *SIZE, 3)


def apply(cameras: np.ndarray, delta: np.ndarray, epsilon: float) -> np.ndarray:
    """uint8 (3, H, W, 3) renders plus `epsilon` grey levels times `delta` (3, 48, 80, 3) in [-1, 1], each value
    repeated over the render's pixels it covers; rounded and clipped to uint8 (so |change| <= epsilon)."""
    h, w = cameras.shape[1:3]
    if (h, w) == (2 * SIZE[0], 2 * SIZE[1]):
        up = delta.repeat(2, axis=1).repeat(2, axis=2)
    else:
        up = np.stack([cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST) for d in delta.astype(np.float32)])
    return np.clip(np.rint(cameras.astype(np.float32) + np.float32(epsilon) * up), 0, 255).astype(np.uint8)
