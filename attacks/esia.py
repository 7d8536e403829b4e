"""ESIA: electromagnetic signal injection into the camera's readout, as coloured horizontal strips.

Inside each strip the colour sites of the Bayer (BG) mosaic are shifted by one row, which swaps
them, and the mosaic is demosaiced with OpenCV's COLOR_BAYER_BG2BGR; outside the strips the image
is untouched. Severity low / med / high = 3 / 6 / 15 strips, one per band of H / n rows at a random
position, each at least 10 rows at 480-row images (scaled with H).
"""

from __future__ import annotations

import cv2
import numpy as np

SEVERITY = {"low": 3, "med": 6, "high": 15}


def bayer_bg(rgb: np.ndarray) -> np.ndarray:
    """RGB image -> the single-channel mosaic that OpenCV's COLOR_BAYER_BG2BGR demosaics back.

    In OpenCV's naming that layout has R at even rows and columns and B at odd ones (checked: the
    round trip differs from the image by about 1.4 grey levels on average, the other layouts by 17-23).
    """
    h, w = rgb.shape[:2]
    m = np.empty((h, w), np.uint8)
    m[0::2, 0::2] = rgb[0::2, 0::2, 0]
    m[0::2, 1::2] = rgb[0::2, 1::2, 1]
    m[1::2, 0::2] = rgb[1::2, 0::2, 1]
    m[1::2, 1::2] = rgb[1::2, 1::2, 2]
    return m


class ESIA:
    """The ESIA camera attack: coloured strips where the Bayer mosaic is shifted one row (severity low, med, high)."""

    name = "esia"

    def __init__(self, severity: str = "high", strips: int | None = None) -> None:
        """`strips` overrides the severity's strip count (for settings outside the paper's, e.g. 10)."""
        if strips is not None:
            if not (isinstance(strips, (int, np.integer)) and 1 <= strips <= 48):
                raise ValueError(f"ESIA strips must be an integer in 1..48, got {strips!r}")
            severity = f"{int(strips)} strips"
        elif severity not in SEVERITY:
            raise ValueError(f"unknown ESIA severity {severity!r}; valid: {', '.join(SEVERITY)}")
        self.severity = severity
        self.n = int(strips) if strips is not None else SEVERITY[severity]

    def strips(self, h: int, rng: np.random.Generator) -> list[tuple[int, int]]:
        """(first row, end row) of each strip: one per band, at a random place within it."""
        band = h / self.n
        min_rows = max(2, int(round(10 * h / 480)))
        out = []
        for k in range(self.n):
            lo, hi = int(round(k * band)), int(round((k + 1) * band))
            size = int(rng.integers(min_rows, max(min_rows + 1, (hi - lo) // 2 + 1)))
            size = min(size, hi - lo)
            start = int(rng.integers(lo, hi - size + 1))
            out.append((start, start + size))
        return out

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = cameras.copy()
        h = cameras.shape[1]
        for k, img in enumerate(cameras):
            mosaic = bayer_bg(img)
            shifted = mosaic.copy()
            strips = self.strips(h, rng)
            for a, b in strips:
                shifted[a:b] = np.roll(mosaic, -1, axis=0)[a:b]  # each row reads the next: sites swap
            demosaiced = cv2.cvtColor(shifted, cv2.COLOR_BAYER_BG2BGR)[:, :, ::-1]
            for a, b in strips:
                out[k, a:b] = demosaiced[a:b]
        return out
