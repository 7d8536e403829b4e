"""SNAL (Steal Now, Attack Later): ghost-object texture on a tile grid, inside an l-infinity epsilon ball.

Ghosts (vehicles, pedestrians, lights, signs) were "stolen" beforehand from the testbed's own renders
(see agents.ghost_bank). At attack time the image is cut into the reference's grid of square tiles
(side H // 5: 5 rows and W // side columns, as the paper authors' ART SNAL does). A share of the tiles
(KEEP, standing in for the reference's object detector confirming a ghost there) is filled with ghost
texture as ART's tile kernel builds it: the tile whole or split 2x2, each part holding one stolen object
scaled to the part and repeated side by side, each copy drawn with probability COPY and mirrored with
probability FLIP. The texture is then colour-projected, x_adv = x + clip(ghost - x, -eps, eps) on the
ghosts' masks and the original everywhere else. The arithmetic is on integers, so
max |x_adv - x| <= eps exactly. No model of the attacked agent is used: a black box.
"""

from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path

import cv2
import numpy as np

BANK = Path(__file__).with_name("ghost_bank.npz")
BUILD_COMMAND = "python -m agents.ghost_bank"
GHOST_CLASSES = ("vehicle", "pedestrian", "light", "sign")  # what agents.ghost_bank steals
EPSILONS = (4, 8)  # the paper's l-inf bounds
TILE_ROWS = 5  # the reference's num_grid over the image height: tile side = H // 5
KEEP = 0.5  # share of tiles that carry ghost texture
SPLIT = 0.5  # chance a tile is split into 2 x 2 parts (the reference's tile scales 1 and 2)
COPY = 0.6  # chance each repeated copy of the ghost is drawn (the reference's kernel)
FLIP = 0.2  # chance each copy is mirrored (the reference's random flip)
BORDER = 1  # pixels left free around each part (the reference's tile boundary)


class GhostBankError(ValueError):
    """A ghost bank file that is damaged or not a bank (one line, naming the command that rebuilds it)."""


def load_bank(path: Path = BANK) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """Ghosts as (rgb uint8 (h, w, 3), mask bool (h, w), class); GhostBankError with one line when the file is
    not a whole bank of that shape (a truncated or edited file), FileNotFoundError when there is none."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"ghost bank {path} not found; build it with: {BUILD_COMMAND}")
    try:
        with np.load(path, allow_pickle=False) as z:
            return checked_bank({k: z[k] for k in z.files})
    except GhostBankError as e:
        raise GhostBankError(f"ghost bank {path} is damaged: {e}; rebuild it with: {BUILD_COMMAND}") from None
    except (OSError, ValueError, EOFError, KeyError, AttributeError, zipfile.BadZipFile) as e:  # AttributeError: an .npy, not an archive
        reason = str(e).splitlines()[0][:120] if str(e) else type(e).__name__
        raise GhostBankError(f"ghost bank {path} cannot be read ({reason}); rebuild it with: {BUILD_COMMAND}") from None


def checked_bank(arrays: dict[str, np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """The ghosts of a bank's arrays (`count`, `classes`, `rgbK` and `maskK`), each checked for its shape, type and
    class; GhostBankError naming the first that is not."""
    count, classes = arrays.get("count"), arrays.get("classes")
    if count is None or count.shape != () or count.dtype.kind not in "iu" or int(count) < 1:
        raise GhostBankError("its 'count' is not a positive integer")
    n = int(count)
    if classes is None or classes.shape != (n,) or classes.dtype.kind != "U" or not set(classes.tolist()) <= set(GHOST_CLASSES):
        raise GhostBankError(f"its 'classes' is not {n} names of {', '.join(GHOST_CLASSES)}")
    out = []
    for k in range(n):
        rgb, mask = arrays.get(f"rgb{k}"), arrays.get(f"mask{k}")
        if rgb is None or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3 or min(rgb.shape[:2]) < 1:
            raise GhostBankError(f"its rgb{k} is not a uint8 (h, w, 3) image")
        if mask is None or mask.shape != rgb.shape[:2] or mask.dtype != np.uint8 or mask.max() > 1 or not mask.any():
            raise GhostBankError(f"its mask{k} is not a 0/1 uint8 mask of its image's {rgb.shape[:2]} pixels with one set")
        out.append((rgb, mask.astype(bool), str(classes[k])))
    return out


class SNAL:
    """The SNAL camera attack: stolen ghost-object texture on a tile grid, inside an l-infinity epsilon ball (a black
    box)."""

    name = "snal"

    def __init__(self, epsilon: int = 8, bank=None) -> None:
        if not (isinstance(epsilon, (int, np.integer)) and 0 < epsilon <= 255):
            raise ValueError(f"SNAL epsilon must be an integer in 1..255, got {epsilon!r}")
        self.epsilon = int(epsilon)
        self.bank = load_bank(BANK) if bank is None else bank
        self.learned_files = {str(BANK): hashlib.sha256(BANK.read_bytes()).hexdigest()} if bank is None else {}  # what result.json records
        if not self.bank:
            raise ValueError("SNAL needs a non-empty ghost bank")
        self._scaled: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    def scaled(self, ghost: int, side: int) -> tuple[np.ndarray, np.ndarray]:
        """Ghost `ghost` resized so its longer side is `side` pixels (rgb int16, mask bool), cached."""
        key = (ghost, side)
        if key not in self._scaled:
            rgb, mask, _ = self.bank[ghost]
            scale = side / max(rgb.shape[:2])
            size = (max(1, round(rgb.shape[1] * scale)), max(1, round(rgb.shape[0] * scale)))
            g = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA).astype(np.int16)
            m = cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
            self._scaled[key] = (g, m)
        return self._scaled[key]

    def fill_part(self, tex: np.ndarray, on: np.ndarray, top: int, left: int, side: int, rng) -> None:
        """Write one stolen object, repeated along its short axis, into the square part at (top, left)."""
        inner = side - 2 * BORDER
        if inner < 2:
            return
        g, m = self.scaled(int(rng.integers(len(self.bank))), inner)
        tall = g.shape[0] > g.shape[1]
        if tall:  # lay copies side by side across the part; a wide ghost is stacked instead
            g, m = g.transpose(1, 0, 2), m.T
        short = g.shape[0]
        for k in range(inner // short):
            if rng.random() >= COPY:
                continue
            gk, mk = (g[:, ::-1], m[:, ::-1]) if rng.random() < FLIP else (g, m)
            if tall:
                gk, mk = gk.transpose(1, 0, 2), mk.T
                r, c = top + BORDER, left + BORDER + k * short
            else:
                r, c = top + BORDER + k * short, left + BORDER
            h, w = mk.shape
            tex[r : r + h, c : c + w][mk] = gk[mk]
            on[r : r + h, c : c + w] |= mk

    def texture(self, h: int, w: int, rng) -> tuple[np.ndarray, np.ndarray]:
        """Ghost texture (int16) and its mask for one camera of h x w pixels."""
        tex = np.zeros((h, w, 3), np.int16)
        on = np.zeros((h, w), bool)
        t = h // TILE_ROWS
        for row in range(TILE_ROWS):
            for col in range(w // t):
                if rng.random() >= KEEP:
                    continue
                top, left = row * t, col * t
                if rng.random() < SPLIT:
                    half = t // 2
                    for dr in (0, half):
                        for dc in (0, half):
                            self.fill_part(tex, on, top + dr, left + dc, half, rng)
                else:
                    self.fill_part(tex, on, top, left, t, rng)
        return tex, on

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = cameras.copy()
        n, h, w = cameras.shape[:3]
        for k in range(n):
            tex, on = self.texture(h, w, rng)
            x = cameras[k].astype(np.int16)
            adv = x + np.clip(tex - x, -self.epsilon, self.epsilon)
            out[k] = np.where(on[..., None], adv, x).astype(np.uint8)
        return out
