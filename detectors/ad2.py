"""AD²: the paper's attack detector. A ResNet-style encoder shared by the six images of (t-1, t),
a spatial transformer over the three cameras at t, a temporal transformer over the two frames, and a
head that classifies frame t as benign, Poltergeist, SNAL or ESIA. 1.10 M parameters.

`AD2` is the detector plugin: batched `predict(prev, cur)` offline, and `reset` / `observe` in closed
loop, where it caches the encoder features of frame t-1 so each tick encodes only the three new images.
Training runs the torch `AD2Net`; the plugin infers with `NumpyAD2Net`, its copy in numpy, so that a
gated run gives the same bits on any x86-64 CPU (core.numpy_nn).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

import core.numpy_nn as npnn
from core.weights import learned_file, load_weights
from detectors import DetectorLoadError
from detectors.rig import CHECK_FILE, RigCheck
from detectors.rig import features as rig_features
from sim.contracts import DETECTOR_LABELS, Observation

WEIGHTS = Path(__file__).with_name("ad2.safetensors")
HARD_WEIGHTS = Path(__file__).with_name("ad2_hard.safetensors")
TRAIN_COMMAND = "python -m detectors.train --model ad2"
FEATURE = 64  # per-image feature size
N_CAMERAS = 3
MEAN, STD = 0.5, 0.25  # pixel normalisation after scaling to [0, 1]


class BasicBlock(nn.Module):
    """ResNet's basic block: two 3x3 convolutions with batch norm and a shortcut, projected by a 3x3 convolution
    where the shape changes (as the paper's reference detector; with it and conv biases AD² has the paper's 1.10 M)."""

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1)
        self.bn2 = nn.BatchNorm2d(cout)
        self.down = None if stride == 1 and cin == cout else nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = torch.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return torch.relu(out + (x if self.down is None else self.down(x)))


class ImageEncoder(nn.Module):
    """(B, 3, H, W) -> (B, 64): conv 7x7/2, BN, ReLU, max-pool 3/2, two blocks 64, two blocks 128 (first /2), GAP, linear."""

    def __init__(self) -> None:
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(3, 64, 7, 2, 3), nn.BatchNorm2d(64), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2, 1))
        self.layer1 = nn.Sequential(BasicBlock(64, 64), BasicBlock(64, 64))
        self.layer2 = nn.Sequential(BasicBlock(64, 128, 2), BasicBlock(128, 128))
        self.fc = nn.Linear(128, FEATURE)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.layer2(self.layer1(self.stem(x))).mean(dim=(2, 3)))


class TransformerBlock(nn.Module):
    """One pre-LayerNorm ViT block over a CLS token plus `n` tokens with learned positions; returns the CLS output."""

    def __init__(self, dim: int, n: int, heads: int = 4) -> None:
        super().__init__()
        self.cls = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos = nn.Parameter(torch.randn(1, n + 1, dim) * 0.02)
        self.norm1 = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, 2 * dim), nn.GELU(), nn.Linear(2 * dim, dim))

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        x = torch.cat([self.cls.expand(len(tokens), -1, -1), tokens], dim=1) + self.pos
        h = self.norm1(x)
        x = x + self.attn(h, h, h, need_weights=False)[0]
        x = x + self.mlp(self.norm2(x))
        return x[:, 0]


class AD2Net(nn.Module):
    """Features of (t-1, t) -> logits over DETECTOR_LABELS."""

    def __init__(self) -> None:
        super().__init__()
        self.encoder = ImageEncoder()
        self.spatial = TransformerBlock(FEATURE, N_CAMERAS)
        self.temporal = TransformerBlock(N_CAMERAS * FEATURE, 2)
        self.temporal_proj = nn.Linear(N_CAMERAS * FEATURE, FEATURE)
        self.head = nn.Sequential(nn.LayerNorm(2 * FEATURE), nn.Linear(2 * FEATURE, len(DETECTOR_LABELS)))

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3 cameras, 3, H, W) normalised images -> (B, 3, 64) features."""
        b = images.shape[0]
        return self.encoder(images.flatten(0, 1)).view(b, N_CAMERAS, FEATURE)

    def classify(self, prev_feat: torch.Tensor, cur_feat: torch.Tensor) -> torch.Tensor:
        """(B, 3, 64) features of t-1 and t -> (B, 4) logits."""
        spatial = self.spatial(cur_feat)
        temporal = self.temporal(torch.stack([prev_feat.flatten(1), cur_feat.flatten(1)], dim=1))
        return self.head(torch.cat([self.temporal_proj(temporal), spatial], dim=1))

    def forward(self, prev: torch.Tensor, cur: torch.Tensor) -> torch.Tensor:
        """(B, 3, 3, H, W) normalised images of t-1 and t -> (B, 4) logits; both frames in one encoder pass."""
        feats = self.encode(torch.cat([prev, cur], dim=0))
        return self.classify(feats[: len(prev)], feats[len(prev) :])


def to_array(cameras: np.ndarray, size: tuple[int, int] | None = None) -> np.ndarray:
    """uint8 (..., 3 cameras, H, W, 3) -> float32 (..., 3, h, w, 3) normalised, channels-last; resized by area
    averaging to `size` (h, w): where it divides (H, W), each pixel is the mean of its block, summed exactly in
    integers; otherwise OpenCV's INTER_AREA on float images."""
    h, w = cameras.shape[-3:-1]
    size = (h, w) if size is None else tuple(size)
    fh, fw = h // size[0], w // size[1]
    if fh * fw == 0 or fh * fw > 256 or (fh * size[0], fw * size[1]) != (h, w):
        flat = cameras.reshape(-1, h, w, 3).astype(np.float32) / np.float32(255.0)
        x = np.stack([cv2.resize(im, (size[1], size[0]), interpolation=cv2.INTER_AREA) for im in flat]).reshape(*cameras.shape[:-3], *size, 3)
    else:  # equal blocks (1 x 1 where the size is the cameras'): their sums are exact in uint16, in any order
        rows = cameras[..., 0::fh, :, :].astype(np.uint16)  # each block's rows summed first: long contiguous runs
        for i in range(1, fh):
            rows += cameras[..., i::fh, :, :]
        runs = rows.reshape(*rows.shape[:-2], size[1], fw * 3)  # then each block's columns, fw pixels in a row
        total = runs[..., 0:3] if fw == 1 else np.add(runs[..., 0:3], runs[..., 3:6])
        for j in range(2, fw):
            total += runs[..., 3 * j : 3 * j + 3]
        x = total.astype(np.float32)
        x /= np.float32(255.0 * fh * fw)
    x -= np.float32(MEAN)
    x /= np.float32(STD)
    return x


def to_input(cameras: np.ndarray, size: tuple[int, int] | None = None) -> torch.Tensor:
    """`to_array` as AD2Net's channels-first tensor (..., 3, 3, h, w), for training."""
    return torch.from_numpy(to_array(cameras, size)).movedim(-1, -3).contiguous()


class NumpyTransformerBlock:
    """TransformerBlock's forward in numpy: (B, n, dim) tokens -> (B, dim) CLS output."""

    def __init__(self, block: TransformerBlock) -> None:
        self.cls, self.pos = block.cls.detach().numpy()[0], block.pos.detach().numpy()
        self.norm1, self.attn, self.norm2 = npnn.LayerNorm(block.norm1), npnn.SelfAttention(block.attn), npnn.LayerNorm(block.norm2)
        self.fc1, self.fc2 = npnn.linear(block.mlp[0]), npnn.linear(block.mlp[2])

    def __call__(self, tokens: np.ndarray) -> np.ndarray:
        x = np.concatenate([np.broadcast_to(self.cls, (len(tokens), *self.cls.shape)), tokens], axis=1) + self.pos
        x = x + self.attn(self.norm1(x))
        x = x + self.fc2(npnn.gelu(self.fc1(self.norm2(x))))
        return x[:, 0]


class NumpyAD2Net:
    """Inference-only copy of an eval-mode AD2Net (BatchNorm folded into the convolutions), on channels-last arrays."""

    def __init__(self, net: AD2Net) -> None:
        assert not net.training, "copy an eval-mode network (BatchNorm's running statistics)"
        enc = net.encoder
        self.encoder = npnn.ResNet(enc.stem, [*enc.layer1, *enc.layer2], enc.fc)
        self.spatial, self.temporal = NumpyTransformerBlock(net.spatial), NumpyTransformerBlock(net.temporal)
        self.temporal_proj = npnn.linear(net.temporal_proj)
        self.head_norm, self.head = npnn.LayerNorm(net.head[0]), npnn.linear(net.head[1])

    def encode(self, images: np.ndarray) -> np.ndarray:
        """(B, 3 cameras, h, w, 3) normalised images (`to_array`) -> (B, 3, 64) features."""
        return self.encoder(images.reshape(-1, *images.shape[2:])).reshape(len(images), N_CAMERAS, FEATURE)

    def pooled(self, prev_feat: np.ndarray, cur_feat: np.ndarray) -> np.ndarray:
        """(B, 3, 64) features of t-1 and t -> (B, 128): the temporal and spatial summaries the head reads."""
        spatial = self.spatial(cur_feat)
        temporal = self.temporal(np.stack([prev_feat.reshape(len(prev_feat), -1), cur_feat.reshape(len(cur_feat), -1)], axis=1))
        return np.concatenate([self.temporal_proj(temporal), spatial], axis=1)

    def classify(self, prev_feat: np.ndarray, cur_feat: np.ndarray) -> np.ndarray:
        """(B, 3, 64) features of t-1 and t -> (B, 4) logits."""
        return self.head(self.head_norm(self.pooled(prev_feat, cur_feat)))


def parameter_count(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


class AD2:
    """The AD² detector plugin (the `Detector` contract): loads the shipped weights and their input size; infers in
    numpy. Its four-way head names the three attacks it was trained on; the rig consistency check (detectors.rig)
    flags what breaks the cameras' agreement, known or not, by cutting P(benign) of the frame. `rig=None` leaves
    the four-way head alone (the paper's AD²)."""

    name = "ad2"
    train_command = TRAIN_COMMAND  # what remakes the weights, named when they are missing
    chunk = 4  # pairs per numpy pass in `predict`: small batches keep im2col's columns in cache

    def __init__(self, weights: Path | str = WEIGHTS, rig: Path | str | None = CHECK_FILE) -> None:
        self.net = AD2Net()
        self.card = load_weights(self.net, Path(weights), self.train_command, error=DetectorLoadError)
        self.learned_files = learned_file(Path(weights))  # result.json records what the run loaded
        self.rig: RigCheck | None = None
        if rig is not None:
            try:
                self.rig = RigCheck.load(Path(rig))
            except ValueError as e:
                raise DetectorLoadError(str(e)) from None
            self.learned_files = {**self.learned_files, **learned_file(Path(rig))}
        size = self.card["loader"].get("input_size")
        if not (isinstance(size, list) and len(size) == 2 and all(type(v) is int and 8 <= v <= 1024 for v in size)):
            raise DetectorLoadError(f"weights file {weights} gives input_size {size!r}, not [height, width] in pixels; retrain with: {self.train_command}")
        self.size = tuple(size)
        self.net.eval()
        self.infer = NumpyAD2Net(self.net)
        self._prev: np.ndarray | None = None
        self._prev_cameras: np.ndarray | None = None

    def predict(self, prev_cameras: np.ndarray, cameras: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Batched pairs (B, 3, H, W, 3) uint8 -> (labels (B,) int, scores (B, 4) probabilities)."""
        logits = [
            self.infer.classify(
                self.infer.encode(to_array(prev_cameras[i : i + self.chunk], self.size)), self.infer.encode(to_array(cameras[i : i + self.chunk], self.size))
            )
            for i in range(0, len(cameras), self.chunk)
        ]
        scores = self.with_rig(prev_cameras, cameras, npnn.softmax(np.concatenate(logits)))
        return scores.argmax(1), scores

    def with_rig(self, prev_cameras: np.ndarray, cameras: np.ndarray, scores: np.ndarray) -> np.ndarray:
        """The four-way head's probabilities (B, 4), with P(benign) cut where the rig check flags the pair."""
        return scores if self.rig is None else self.rig.apply(scores, self.rig.margin(rig_features(prev_cameras, cameras)))

    def features(self, prev_cameras: np.ndarray, cameras: np.ndarray) -> np.ndarray:
        """Batched pairs (B, 3, H, W, 3) uint8 -> (B, 128) pooled features (what the head classifies), for scores
        of how far a frame lies from the benign ones."""
        return np.concatenate(
            [
                self.infer.pooled(
                    self.infer.encode(to_array(prev_cameras[i : i + self.chunk], self.size)),
                    self.infer.encode(to_array(cameras[i : i + self.chunk], self.size)),
                )
                for i in range(0, len(cameras), self.chunk)
            ]
        )

    def reset(self, route, rng: np.random.Generator) -> None:
        """Forget frame t-1 (a new route)."""
        self._prev = None
        self._prev_cameras = None

    def observe(self, obs: Observation) -> np.ndarray:
        """Scores (4,) for the current frame; encodes only its three images (t-1's features are cached)."""
        cur = self.infer.encode(to_array(obs.cameras[None], self.size))
        prev = cur if self._prev is None else self._prev
        prev_cameras = obs.cameras if self._prev_cameras is None else self._prev_cameras
        self._prev, self._prev_cameras = cur, obs.cameras.copy()
        return self.with_rig(prev_cameras[None], obs.cameras[None], npnn.softmax(self.infer.classify(prev, cur)))[0]


class AD2Hard(AD2):
    """AD² hardened against the adaptive attacker (trained beside it by `python -m adaptive.harden`), with the same
    rig consistency check: the shipped `ad2_hard`."""

    name = "ad2_hard"
    train_command = "python -m adaptive.harden"

    def __init__(self, weights: Path | str = HARD_WEIGHTS, rig: Path | str | None = CHECK_FILE) -> None:
        super().__init__(weights, rig)
