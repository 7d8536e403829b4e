"""SNAL (Steal Now, Attack Later): faint ghost objects pasted inside an l-infinity epsilon ball.

Ghosts (vehicles, pedestrians, lights, signs) were "stolen" beforehand from the testbed's own renders
(see agents.ghost_bank). At attack time ghosts are scaled to the tile grid (tile = H // 5), placed on
tiles in the road region of the image (below the horizon, favouring the middle where the ego's
path lies: a fixed image-space prior, no model of the attacked agent), and colour-projected:
x_adv = x + clip(ghost - x, -eps, eps) on the ghost's mask, the original everywhere else. The
arithmetic is on integers, so max |x_adv - x| <= eps exactly.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

BANK = Path(__file__).with_name("ghost_bank.npz")
GHOSTS_PER_CAMERA = 3
EPSILONS = (4, 8)  # the paper's l-inf bounds


def load_bank(path: Path = BANK) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """Ghosts as (rgb uint8 (h, w, 3), mask bool (h, w), class)."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"ghost bank {path} not found; build it with: python -m agents.ghost_bank")
    with np.load(path) as z:
        out = []
        for k in range(int(z["count"])):
            out.append((z[f"rgb{k}"], z[f"mask{k}"].astype(bool), str(z["classes"][k])))
    return out


class SNAL:
    name = "snal"

    def __init__(self, epsilon: int = 8, bank=None) -> None:
        if not (isinstance(epsilon, (int, np.integer)) and 0 < epsilon <= 255):
            raise ValueError(f"SNAL epsilon must be an integer in 1..255, got {epsilon!r}")
        self.epsilon = int(epsilon)
        self.bank = load_bank() if bank is None else bank
        if not self.bank:
            raise ValueError("SNAL needs a non-empty ghost bank")

    def tiles(self, h: int, w: int, camera: int) -> tuple[list[tuple[int, int]], np.ndarray]:
        """Candidate tiles (row, col) in the road region and their placement weights."""
        t = h // 5
        rows, cols = h // t, w // t
        cand, weight = [], []
        for r in range(rows):
            top = r * t
            if top + t <= h // 2 - t // 2:  # sky: not where a ghost fools the road reading
                continue
            for c in range(cols):
                centre = (c + 0.5) * t / w - 0.5  # -0.5 .. 0.5 across the image
                prior = np.exp(-((centre * (2.0 if camera == 1 else 1.0)) ** 2) / 0.08)
                cand.append((top, c * t))
                weight.append(prior)
        weight = np.asarray(weight)
        return cand, weight / weight.sum()

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = cameras.copy()
        n, h, w = cameras.shape[:3]
        t = h // 5
        eps = self.epsilon
        for k in range(n):
            cand, p = self.tiles(h, w, k)
            picks = rng.choice(len(cand), size=min(GHOSTS_PER_CAMERA, len(cand)), replace=False, p=p)
            for i in picks:
                rgb, mask, _ = self.bank[int(rng.integers(len(self.bank)))]
                scale = t / max(rgb.shape[:2])
                size = (max(1, int(round(rgb.shape[1] * scale))), max(1, int(round(rgb.shape[0] * scale))))
                g = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA).astype(np.int16)
                m = cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
                top, left = cand[i]
                top += t - g.shape[0]  # stand the ghost on the tile's bottom edge
                region = out[k, top : top + g.shape[0], left : left + g.shape[1]].astype(np.int16)
                orig = cameras[k, top : top + g.shape[0], left : left + g.shape[1]].astype(np.int16)
                g, m = g[: region.shape[0], : region.shape[1]], m[: region.shape[0], : region.shape[1]]
                adv = np.where(m[..., None], orig + np.clip(g - orig, -eps, eps), region)
                out[k, top : top + adv.shape[0], left : left + adv.shape[1]] = adv.astype(np.uint8)
        return out
