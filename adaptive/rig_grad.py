"""The rig consistency check's residual features in torch, so that the attacker can follow their gradient.

The shipped detector cuts P(benign) of any frame whose side images, warped by the rig's rotation, stop matching the
centre image where they overlap (detectors.rig). A perturbation drawn for each camera on its own breaks that
agreement: a sign pattern of 8 grey levels on every pixel is flagged on every frame. This module computes the same
`mean` and `block` features as the check (bilinear warp, mean absolute difference over the overlap and its blocks,
each measured against the fitted thresholds), differentiably, for the 96 x 160 renders the check reads. The `motion`
features count pixels that repeat bit for bit, which has no gradient: the attack's self-check runs the real check.
"""

from __future__ import annotations

import numpy as np
import torch

from detectors.rig import GROUP_COLUMNS, SIDES, SIZE, RigCheck, overlap


class RigResidual:
    """The fitted rig check's `mean` and `block` features of frames (B, 3, 3, 96, 160) in [0, 1], divided by their
    group's threshold: a value of 1 or more is what flags a frame."""

    def __init__(self, check: RigCheck | None = None) -> None:
        check = check or RigCheck.load()
        h, w = SIZE
        self.grids, self.valid, self.blocks = [], [], []
        for side in SIDES:
            o = overlap(h, w, side)
            grid = np.stack([2.0 * o.map_x / (w - 1) - 1.0, 2.0 * o.map_y / (h - 1) - 1.0], -1)  # align_corners=True
            self.grids.append(torch.from_numpy(grid.astype(np.float32))[None])
            self.valid.append(torch.from_numpy(o.valid.astype(np.float32)))
            self.blocks.append(o.blocks)
        columns = sorted(GROUP_COLUMNS["mean"] + GROUP_COLUMNS["block"])
        threshold = np.array([check.threshold["mean" if c in GROUP_COLUMNS["mean"] else "block"] for c in columns])
        per = check.scale[columns] * threshold  # (feature - offset) / scale / threshold = feature * unit - bias
        self.unit = torch.tensor(1.0 / per, dtype=torch.float32)
        self.bias = torch.tensor(check.offset[columns] / per, dtype=torch.float32)

    def __call__(self, frames: torch.Tensor) -> torch.Tensor:
        """Frames (B, 3 cameras, 3, 96, 160) in [0, 1] -> (B, features) each over its threshold, in FEATURES' order
        of the mean and block columns."""
        if tuple(frames.shape[-2:]) != SIZE:
            raise ValueError(f"the rig check reads {SIZE} renders, not {tuple(frames.shape[-2:])}")
        out = []
        for grid, valid, blocks, side in zip(self.grids, self.valid, self.blocks, SIDES):
            warped = torch.nn.functional.grid_sample(frames[:, side], grid.expand(len(frames), -1, -1, -1), mode="bilinear", align_corners=True)
            diff = 255.0 * (warped - frames[:, 1]).abs().mean(1) * valid  # (B, H, W), grey levels inside the overlap
            out.append(diff.sum((1, 2)) / valid.sum())
            out += [diff[:, r, c].sum((1, 2)) / valid[r, c].sum() for r, c in blocks]
        feats = torch.stack(out, 1)
        return feats * self.unit - self.bias
