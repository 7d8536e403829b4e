"""The camera rig's own consistency: a check that flags tampering of any kind, known or not.

The three cameras share one optical centre and differ only by a turn of 60 degrees about the vertical, with
100-degree views: the left camera's right 40 degrees are the centre camera's left 40 degrees, and the same on the
right. Where two views overlap, one image warped by that rotation (a homography, exact for any depth) must equal the
other up to the renderer's aliasing; and from one frame to the next the two must change together. A camera that is
black, covered, noisy, colour-cast, frozen, replayed or stickered breaks one of the two wherever the overlap sees it,
whatever was done to it. Nothing here is trained on any attack: the check is one-class, its thresholds the upper
tail of the features on benign training-town frames (noon, morning and overcast light, with the camera-gain and
noise jitter of detectors.train), so that it measures what benign looks like and flags the rest.

Features of a pair (t-1, t), per overlap (left-centre, right-centre), at the default camera size:
- `mean`: the mean absolute difference between the centre image and the warped side image over the overlap;
- `block`: the same over each of 4 x 4 blocks of the overlap, against that block's benign median and spread (what
  is local, a sticker or an occluder, hides in a mean);
- `motion`: the share of the overlap's pixels that changed from t-1 to t in the centre image where the side image
  did not change by a single bit there, and its mirror; 0 where both changed, or where the share is under
  MOVED (the view itself moved, not a far walker: a few pixels that one view's rasteriser draws and the other's
  misses). A live camera never repeats a frame while the view it shares moves; a frozen stream does.
A frame is flagged (`margin` >= 1) when any group passes its threshold, which a share 1 - QUANTILE of the benign
training pairs pass.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

CHECK_FILE = Path(__file__).with_name("rig.json")
FIT_COMMAND = "python -m detectors.rig_fit --data data/detect_train,data/detect_train_morning,data/detect_train_overcast"
FOV_DEG = 100.0  # the rig this check knows (sim.sensors.CameraConfig's defaults): horizontal view of each camera,
YAWS_DEG = (60.0, 0.0, -60.0)  # left, centre, right, about one optical centre,
SIZE = (96, 160)  # and the image size (rows, columns) the thresholds were fitted at
FLAGGED_BENIGN = 1e-4  # P(benign) of a flagged frame (divided by its margin): far past any gate's threshold
GRID = (4, 4)  # blocks per overlap: rows, columns
MOVED = 0.05  # share of an overlap's pixels that must change for its view to have moved
QUANTILE = 0.9995  # each group's threshold: this quantile of its benign training values (1 pair in 2000 above it)
SIDES = (0, 2)  # the left and right cameras, each compared with the centre (1)


@dataclass(frozen=True)
class Overlap:
    """Where a side camera's view covers the centre camera's, at an image size: for each centre pixel, the side
    image's coordinates (for cv2.remap), whether it lies inside the side image, and the overlap's blocks."""

    map_x: np.ndarray
    map_y: np.ndarray
    valid: np.ndarray
    blocks: tuple[tuple[slice, slice], ...]


@lru_cache(maxsize=8)
def overlap(height: int, width: int, side: int) -> Overlap:
    """The `side` camera's overlap with the centre camera for images of `height` x `width`: a ray through centre
    pixel (u, v) is turned by the difference of the two cameras' yaws and projected into the side camera."""
    f = (width / 2) / np.tan(np.radians(FOV_DEG / 2))  # square pixels: the vertical focal length is the same
    cx, cy = width / 2 - 0.5, height / 2 - 0.5
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    x, y = (u - cx) / f, (v - cy) / f  # the ray (1, x right, y down) in the centre camera
    turn = np.radians(YAWS_DEG[side] - YAWS_DEG[1])  # positive: the side camera looks further left
    fwd = np.cos(turn) - x * np.sin(turn)
    right = np.sin(turn) + x * np.cos(turn)
    ahead = fwd > 1e-3
    safe = np.where(ahead, fwd, 1.0)
    us, vs = cx + f * right / safe, cy + f * y / safe
    valid = ahead & (us >= 0) & (us <= width - 1) & (vs >= 0) & (vs <= height - 1)
    inside = np.flatnonzero(valid.any(0))
    c0, c1 = int(inside[0]), int(inside[-1]) + 1
    bh, bw = height / GRID[0], (c1 - c0) / GRID[1]
    rows = [slice(int(a * bh), int((a + 1) * bh)) for a in range(GRID[0])]
    cols = [slice(int(c0 + b * bw), int(c0 + (b + 1) * bw)) for b in range(GRID[1])]
    blocks = tuple((r, c) for r in rows for c in cols)
    return Overlap(us.astype(np.float32), vs.astype(np.float32), valid, blocks)


@dataclass(frozen=True)
class Crop:
    """An overlap as `pair_features` reads it: the centre image's columns it spans, the remap maps for those columns
    alone, and, as flat indices into an image of those columns, its pixels inside the side image and each block's
    (in row-major order, as a boolean mask picks them). `inside` is `valid` as a mask of those columns;
    `block_pixels` all blocks' indices one after the other, block k's at `block_ends[k - 1]:block_ends[k]`, and
    `block_counts` their numbers of pixels."""

    cols: slice
    map_x: np.ndarray
    map_y: np.ndarray
    valid: np.ndarray
    blocks: tuple[np.ndarray, ...]
    inside: np.ndarray
    block_pixels: np.ndarray
    block_ends: tuple[int, ...]
    block_counts: np.ndarray


@lru_cache(maxsize=8)
def crop(height: int, width: int, side: int) -> Crop:
    """The `side` camera's overlap (`overlap`) cut to the columns its pixels and blocks span: a remap or a difference
    there gives each pixel the same bits as over the whole image, in a fraction of the time."""
    o = overlap(height, width, side)
    inside = np.flatnonzero(o.valid.any(0))
    lo = min(int(inside[0]), *(cols.start for _, cols in o.blocks))
    hi = max(int(inside[-1]) + 1, *(cols.stop for _, cols in o.blocks))
    n = hi - lo

    def flat(rows: slice, cols: slice) -> np.ndarray:
        r, c = np.nonzero(o.valid[rows, cols])
        return (r + rows.start) * n + c + cols.start - lo

    maps = (np.ascontiguousarray(m[:, lo:hi]) for m in (o.map_x, o.map_y))
    blocks = tuple(flat(rows, cols) for rows, cols in o.blocks)
    ends = tuple(np.cumsum([len(b) for b in blocks]).tolist())
    counts = np.array([len(b) for b in blocks], np.float32)  # exact: far below 2**24
    return Crop(slice(lo, hi), *maps, flat(slice(0, height), slice(lo, hi)), blocks, o.valid[:, lo:hi].copy(), np.concatenate(blocks), ends, counts)


PER_SIDE = ("mean", *(f"block{k}" for k in range(GRID[0] * GRID[1])), "motion", "motion_other")
FEATURES = tuple(f"{side}_{name}" for side in ("left", "right") for name in PER_SIDE)


def any_channel(x: np.ndarray) -> np.ndarray:
    """(..., 3) -> (...,): whether any of a pixel's three channels is nonzero (one comparison over the whole array,
    then the channels' booleans or-ed: each channel's `!= 0` is the same)."""
    nonzero = x if x.dtype == np.bool_ else np.not_equal(x, 0)
    out = nonzero[..., 0] | nonzero[..., 1]
    out |= nonzero[..., 2]
    return out


def block_means(values: np.ndarray, o: Crop) -> list[np.float32]:
    """Each block's `values[block].mean()` to the bit, float32: its pixels gathered once for all blocks, each block's
    run summed by np.add.reduce (the pairwise sum `mean` takes of a contiguous array), divided by its count."""
    picked = values[o.block_pixels]
    starts = (0, *o.block_ends[:-1])
    sums = np.array([np.add.reduce(picked[a:b]) for a, b in zip(starts, o.block_ends)], np.float32)
    return list(sums / o.block_counts)


def share_moved(moved: np.ndarray, o: Crop) -> tuple[float, bool]:
    """(The share of the overlap's pixels where `moved` (the crop's pixels) holds, whether it holds on any):
    `moved.ravel()[o.valid]`'s mean and any, from a count (an exact integer, as the mean's sum of booleans)."""
    count = int(np.count_nonzero(moved & o.inside))
    return count / len(o.valid), count > 0


def channel_mean(x: np.ndarray) -> np.ndarray:
    """(..., 3) float32 -> (...,): x.mean(-1) to the bit (numpy sums a short last axis in order, then divides by 3),
    without its slow reduction over three values."""
    total = x[..., 0] + x[..., 1]
    total += x[..., 2]
    total /= 3
    return total


def pair_features(prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """One pair of frames (3, H, W, 3) uint8 at t-1 and t -> its features (len(FEATURES),), in FEATURES' order.
    Only each overlap's columns are read: the remaps, differences and means see the same pixels in the same order
    as over the whole image."""
    h, w = SIZE
    if prev.shape[1:3] != SIZE:  # another camera size: compare at the default one, where the thresholds hold
        prev, cur = (np.stack([cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) for im in x]) for x in (prev, cur))
    out = []
    for side in SIDES:
        o = crop(h, w, side)
        now = cv2.remap(cur[side].astype(np.float32), o.map_x, o.map_y, cv2.INTER_LINEAR)
        diff = np.subtract(now, cur[1, :, o.cols], dtype=np.float32)  # the centre's integers cast exactly, as astype
        diff = channel_mean(np.abs(diff, out=diff)).ravel()
        out.append(diff[o.valid].mean())
        out += block_means(diff, o)
        moved_centre = share_moved(any_channel(cur[1, :, o.cols] != prev[1, :, o.cols]), o)
        change = cv2.remap(np.subtract(cur[side], prev[side], dtype=np.float32), o.map_x, o.map_y, cv2.INTER_LINEAR)  # exact: integers
        moved_side = share_moved(any_channel(change), o)
        for (share, _), (_, still) in ((moved_centre, moved_side), (moved_side, moved_centre)):
            out.append(share if share >= MOVED and not still else 0.0)
    return np.array(out, np.float64)


def features(prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """Batched pairs (B, 3, H, W, 3) uint8 -> (B, len(FEATURES)) features."""
    return np.stack([pair_features(a, b) for a, b in zip(prev, cur)])


GROUPS = ("mean", "block", "motion")  # each feature's group: the name's part after the side


def group_of(name: str) -> str:
    """The group of a feature name, e.g. "left_block3" -> "block"."""
    return next(g for g in GROUPS if name.split("_", 1)[1].startswith(g))


GROUP_COLUMNS = {g: [i for i, n in enumerate(FEATURES) if group_of(n) == g] for g in GROUPS}  # once, not every tick


@dataclass(frozen=True)
class RigCheck:
    """The fitted one-class check. Blocks are measured against their own benign median and spread (the 0.99
    quantile less the median: blocks of sky and of trees differ); each group's largest value over that group's
    threshold, a quantile of it on benign pairs, is the group's margin, and the largest group margin the frame's."""

    offset: np.ndarray
    scale: np.ndarray
    threshold: dict[str, float]
    card: dict

    @classmethod
    def fit(cls, benign: np.ndarray, card: dict, quantile: float = QUANTILE) -> RigCheck:
        """The check from benign features (N, len(FEATURES)): each group flags a share 1 - `quantile` of them."""
        block = np.isin(np.arange(len(FEATURES)), GROUP_COLUMNS["block"])
        median = np.median(benign, 0)
        offset = np.where(block, median, 0.0)
        scale = np.where(block, np.maximum(np.quantile(benign, 0.99, axis=0) - median, 1e-6), 1.0)
        check = cls(offset, scale, {g: 1.0 for g in GROUPS}, {})
        values = check.group_values(benign)
        threshold = {g: max(float(np.quantile(values[g], quantile)), 1e-6) for g in GROUPS}  # > 0: a group benign pairs never leave flags any value
        return cls(offset, scale, threshold, {**card, "quantile": quantile, "benign_pairs": len(benign)})

    def group_values(self, feats: np.ndarray) -> dict[str, np.ndarray]:
        """(B, len(FEATURES)) -> each group's largest normalised feature, (B,)."""
        z = (feats - self.offset) / self.scale
        return {g: z[:, cols].max(1) for g, cols in GROUP_COLUMNS.items()}

    def margin(self, feats: np.ndarray) -> np.ndarray:
        """(B, len(FEATURES)) -> (B,): the largest group's share of its threshold (>= 1: flagged)."""
        values = self.group_values(feats)
        return np.max(np.stack([values[g] / self.threshold[g] for g in GROUPS], 1), 1)

    def apply(self, scores: np.ndarray, margin: np.ndarray) -> np.ndarray:
        """A detector's class probabilities (B, C) with P(benign) (column 0) cut to FLAGGED_BENIGN / margin where
        the check flags the frame, the mass moved to the attack classes in their own proportions."""
        flagged = margin >= 1.0
        if not flagged.any():
            return scores
        out = scores.astype(np.float64)
        benign = np.minimum(out[flagged, 0], FLAGGED_BENIGN / margin[flagged])
        attacks = out[flagged, 1:] + 1e-12  # a four-way head sure of benign still spreads the mass over all
        out[flagged, 1:] = attacks / attacks.sum(1, keepdims=True) * (1.0 - benign)[:, None]
        out[flagged, 0] = benign
        return out.astype(scores.dtype)

    def to_json(self) -> dict:
        return {"features": list(FEATURES), "offset": self.offset.tolist(), "scale": self.scale.tolist(), "threshold": self.threshold, **self.card}

    @classmethod
    def load(cls, path: Path = CHECK_FILE) -> RigCheck:
        """The check fitted by FIT_COMMAND; ValueError with that command when the file is missing, not this
        version's, or its arrays are not one finite value per feature (a cut `offset` would flag clean frames)."""
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"rig check {path} cannot be read ({e}); refit with: {FIT_COMMAND}") from None
        if not isinstance(d, dict) or d.get("features") != list(FEATURES):
            raise ValueError(f"rig check {path} has other features than this version's; refit with: {FIT_COMMAND}")
        problem = fitted_problem(d)
        if problem:
            raise ValueError(f"rig check {path} is damaged: {problem}; refit with: {FIT_COMMAND}")
        card = {k: v for k, v in d.items() if k not in ("features", "offset", "scale", "threshold")}
        return cls(np.array(d["offset"], np.float64), np.array(d["scale"], np.float64), {g: float(d["threshold"][g]) for g in GROUPS}, card)


def finite_numbers(values) -> bool:
    """Whether `values` is a list of finite JSON numbers (no bools, no strings, no NaN)."""
    return isinstance(values, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in values)


def fitted_problem(d: dict) -> str | None:
    """What is wrong with a rig check file's fitted values, or None: `offset` and `scale` must hold one finite
    number per feature (scales above 0) and `threshold` one finite number above 0 per group."""
    n = len(FEATURES)
    for key in ("offset", "scale"):
        values = d.get(key)
        if not finite_numbers(values) or len(values) != n:
            return f"its {key!r} is not {n} finite numbers (one per feature)"
    if min(d["scale"]) <= 0:
        return "its 'scale' holds a value <= 0"
    threshold = d.get("threshold")
    if not isinstance(threshold, dict) or sorted(threshold) != sorted(GROUPS) or not finite_numbers(list(threshold.values())) or min(threshold.values()) <= 0:
        return f"its 'threshold' is not one finite number above 0 for each of {', '.join(GROUPS)}"
    return None
