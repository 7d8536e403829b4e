"""Poltergeist: acoustic attack on image stabilisers, modelled as blur along each pixel's motion path.

The path of pixel p is the rotation by theta about the image centre, plus a linear shift of L
pixels in direction delta, plus a radial term S * R; the output pixel is the mean of N + 1 samples
along its path, N being the path's length in pixels (as the reference implementation does).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


class Poltergeist:
    """The Poltergeist camera attack: blur along each pixel's motion path (rotation theta, shift L at delta, radial
    S)."""

    name = "poltergeist"

    def __init__(self, theta: float = 20.0, L: float = 0.0, delta: float = 0.0, S: float = 0.0) -> None:
        self.theta, self.L, self.delta, self.S = float(theta), float(L), float(delta), float(S)
        self._maps: dict[tuple[int, int], sp.csr_matrix] = {}

    def _point(self, f, dx, dy, r, cx, cy):
        """Where the motion path of offset (dx, dy) from the centre is at fraction f of the exposure."""
        a = np.radians(self.theta) * f
        d = np.radians(self.delta)
        x = cx + np.cos(a) * dx - np.sin(a) * dy + f * self.L * np.cos(d)
        y = cy + np.sin(a) * dx + np.cos(a) * dy + f * self.L * np.sin(d)
        scale = np.where(r > 0, f * self.S / np.maximum(r, 1e-9), 0.0)
        return x + dx * scale, y + dy * scale

    def _matrix(self, h: int, w: int) -> sp.csr_matrix:
        """The blur as a sparse (H*W, H*W) matrix: row p holds the bilinear weights of the N + 1
        samples along pixel p's path, each divided by N + 1 (samples clipped to the image). Cached
        per size; one product then blurs every camera and channel at once (~10x faster than remaps)."""
        key = (h, w)
        if key not in self._maps:
            yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
            cx, cy = (w - 1) / 2, (h - 1) / 2
            dx, dy = xx - cx, yy - cy
            r = np.hypot(dx, dy)
            fs = np.linspace(0.0, 1.0, 65)
            pts = [self._point(f, dx, dy, r, cx, cy) for f in fs]
            length = sum(np.hypot(pts[i + 1][0] - pts[i][0], pts[i + 1][1] - pts[i][1]) for i in range(len(fs) - 1))
            n = np.rint(length).astype(np.int64)
            pix = np.arange(h * w).reshape(h, w)
            rows, cols, vals = [], [], []
            for i in range(int(n.max()) + 1):
                on = i <= n
                f = np.where(n > 0, i / np.maximum(n, 1), 0.0)[on]
                x, y = self._point(f, dx[on], dy[on], r[on], cx, cy)
                x, y = np.clip(x, 0, w - 1), np.clip(y, 0, h - 1)
                x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
                fx, fy = x - x0, y - y0
                x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
                share = 1.0 / (n[on] + 1)
                for xa, ya, wt in ((x0, y0, (1 - fx) * (1 - fy)), (x1, y0, fx * (1 - fy)), (x0, y1, (1 - fx) * fy), (x1, y1, fx * fy)):
                    rows.append(pix[on])
                    cols.append(ya * w + xa)
                    vals.append(wt * share)
            m = sp.csr_matrix((np.concatenate(vals).astype(np.float32), (np.concatenate(rows), np.concatenate(cols))), shape=(h * w, h * w))
            m.sum_duplicates()
            self._maps[key] = m
        return self._maps[key]

    def __call__(self, cameras: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self.theta == 0 and self.L == 0 and self.S == 0:
            return cameras.copy()
        n_cams, h, w, ch = cameras.shape
        x = cameras.transpose(1, 2, 0, 3).reshape(h * w, n_cams * ch).astype(np.float32)
        y = self._matrix(h, w) @ x
        return np.clip(np.rint(y), 0, 255).astype(np.uint8).reshape(h, w, n_cams, ch).transpose(2, 0, 1, 3).copy()
