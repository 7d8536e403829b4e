"""Small, pure 2D geometry helpers for polylines (lane centres, routes)."""

from __future__ import annotations

from bisect import bisect_right

import numpy as np


def arc_lengths(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each vertex of a polyline, starting at 0."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample(points: np.ndarray, step: float) -> np.ndarray:
    """Resample a polyline at a constant arc-length spacing, keeping both end points."""
    s = arc_lengths(points)
    n = max(int(np.floor(s[-1] / step)), 1)
    targets = np.arange(n + 1) * step
    if s[-1] - targets[-1] > 1e-6:
        targets = np.append(targets, s[-1])
    x = np.interp(targets, s, points[:, 0])
    y = np.interp(targets, s, points[:, 1])
    return np.stack([x, y], axis=1)


def headings(points: np.ndarray) -> np.ndarray:
    """Heading (rad, CCW from +x) of a polyline at each vertex (central differences)."""
    d = np.gradient(points, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def left_normals(points: np.ndarray) -> np.ndarray:
    """Unit left normal of a polyline at each vertex."""
    h = headings(points)
    return np.stack([-np.sin(h), np.cos(h)], axis=1)


def offset(points: np.ndarray, distance: float) -> np.ndarray:
    """Offset a polyline sideways; positive distance is to the left of travel."""
    return points + distance * left_normals(points)


def wrap_angle(a):
    """Wrap angles to (-pi, pi]."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def bezier(p0, d0, p3, d3, n: int = 40) -> np.ndarray:
    """Cubic Bezier from p0 leaving along unit d0 to p3 arriving along unit d3."""
    p0, d0, p3, d3 = (np.asarray(v, dtype=float) for v in (p0, d0, p3, d3))
    k = 0.45 * np.linalg.norm(p3 - p0)
    p1, p2 = p0 + k * d0, p3 - k * d3
    t = np.linspace(0.0, 1.0, n)[:, None]
    return ((1 - t) ** 3) * p0 + 3 * ((1 - t) ** 2) * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3


def fillet_polyline(corners: np.ndarray, radius: float, step: float = 1.0) -> np.ndarray:
    """Polyline through `corners` with interior corners rounded by circular arcs."""
    out = [corners[0]]
    for i in range(1, len(corners) - 1):
        a, b, c = corners[i - 1], corners[i], corners[i + 1]
        u = (a - b) / np.linalg.norm(a - b)
        v = (c - b) / np.linalg.norm(c - b)
        cos_t = np.clip(np.dot(u, v), -1.0, 1.0)
        theta = np.arccos(cos_t)
        if np.pi - theta < 1e-3:  # collinear, nothing to round
            out.append(b)
            continue
        r = min(radius, 0.45 * np.linalg.norm(a - b) * np.tan(theta / 2), 0.45 * np.linalg.norm(c - b) * np.tan(theta / 2))
        t = r / np.tan(theta / 2)
        p_in, p_out = b + u * t, b + v * t
        bis = (u + v) / np.linalg.norm(u + v)
        centre = b + bis * (r / np.sin(theta / 2))
        a0 = np.arctan2(*(p_in - centre)[::-1])
        a1 = np.arctan2(*(p_out - centre)[::-1])
        da = wrap_angle(a1 - a0)
        m = max(int(abs(da) * r / step), 4)
        ang = a0 + da * np.linspace(0, 1, m)
        out.extend(centre + r * np.stack([np.cos(ang), np.sin(ang)], axis=1))
    out.append(corners[-1])
    return np.asarray(out, dtype=float)


def project_segments(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project point p onto each segment a[i]-b[i] (both (N, 2)); returns (t, distance) per segment.

    Row by row the same arithmetic as `project`, so a batch of segments gives the same values as one at a time."""
    ab = b - a
    L2 = np.maximum((ab**2).sum(1), 1e-12)
    t = np.clip(((p - a) * ab).sum(1) / L2, 0.0, 1.0)
    q = a + t[:, None] * ab
    return t, np.linalg.norm(q - p, axis=1)


def project(points: np.ndarray, p: np.ndarray, i_lo: int = 0, i_hi: int | None = None):
    """Project point p onto polyline segments [i_lo, i_hi); returns (segment index, t, distance)."""
    i_hi = len(points) - 1 if i_hi is None else min(i_hi, len(points) - 1)
    t, d = project_segments(points[i_lo:i_hi], points[i_lo + 1 : i_hi + 1], p)
    k = int(np.argmin(d))
    return i_lo + k, float(t[k]), float(d[k])


def interp_at(x: float, xp: list[float], *fps: list[float]) -> tuple[float, ...]:
    """np.interp(x, xp, fp) for one x and each fp, on Python lists: the same IEEE values without numpy's per-call
    overhead (the sample interval is found once for all fps).

    Follows numpy's rules step by step: x below xp gives the first value, at or above the last sample the last
    value (a NaN x gives NaN, except with a single sample), on a sample point that sample, else
    slope * (x - xp[j]) + fp[j], retried from the right end of the interval when that is NaN. `xp` must be
    non-decreasing and non-empty."""
    n = len(xp)
    j = bisect_right(xp, x) - 1  # the j with xp[j] <= x < xp[j + 1], as numpy's binary search finds it (NaN: n - 1)
    if j < 0:
        return tuple(fp[0] for fp in fps)
    if j >= n - 1:
        return tuple(x for _ in fps) if x != x and n > 1 else tuple(fp[n - 1] for fp in fps)
    x0, x1 = xp[j], xp[j + 1]
    if x0 == x:
        return tuple(fp[j] for fp in fps)
    out = []
    for fp in fps:
        y0, y1 = fp[j], fp[j + 1]
        slope = (y1 - y0) / (x1 - x0)
        y = slope * (x - x0) + y0
        if y != y:
            y = slope * (x - x1) + y1
            if y != y and y0 == y1:
                y = y0
        out.append(y)
    return tuple(out)


class Profile:
    """Two or three functions sampled at the same non-decreasing abscissa (a lane's x, y and heading over its arc
    length), interpolated at one point with the values of `interp_at`, each segment's slope computed once.

    Inside a segment the value is slope * (x - xp[j]) + fp[j], the slope being interp_at's (fp[j + 1] - fp[j]) /
    (xp[j + 1] - xp[j]); every other case (before the first sample, at or past the last, on a sample, a NaN) is
    handed to interp_at itself."""

    def __init__(self, xp: list[float], *fps: list[float]) -> None:
        if len(fps) not in (2, 3):
            raise ValueError(f"a profile interpolates 2 or 3 functions, got {len(fps)}")
        self.xp, self.fps, self._last = xp, fps, len(xp) - 1
        self._slopes = tuple(_slopes(xp, fp) for fp in fps)
        self.at = self._at2 if len(fps) == 2 else self._at3

    def _segment(self, x: float) -> int:
        """The j with xp[j] < x < xp[j + 1], or -1 where interp_at's other rules apply."""
        j = bisect_right(self.xp, x) - 1
        return j if 0 <= j < self._last and self.xp[j] != x else -1

    def _at2(self, x: float) -> tuple[float, float]:
        """The two functions' values at x."""
        j = self._segment(x)
        if j >= 0:
            d = x - self.xp[j]
            (s0, s1), (f0, f1) = self._slopes, self.fps
            y0, y1 = s0[j] * d + f0[j], s1[j] * d + f1[j]
            if y0 == y0 and y1 == y1:
                return y0, y1
        return interp_at(x, self.xp, *self.fps)

    def _at3(self, x: float) -> tuple[float, float, float]:
        """The three functions' values at x."""
        j = self._segment(x)
        if j >= 0:
            d = x - self.xp[j]
            (s0, s1, s2), (f0, f1, f2) = self._slopes, self.fps
            y0, y1, y2 = s0[j] * d + f0[j], s1[j] * d + f1[j], s2[j] * d + f2[j]
            if y0 == y0 and y1 == y1 and y2 == y2:
                return y0, y1, y2
        return interp_at(x, self.xp, *self.fps)


def _slopes(xp: list[float], fp: list[float]) -> list[float]:
    """interp_at's slope of each segment of fp over xp (0 for an empty segment, which interpolation never uses)."""
    return [(fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]) if xp[j + 1] != xp[j] else 0.0 for j in range(len(xp) - 1)]


def segments_intersect(p1, p2, q1, q2) -> bool:
    """True when segment p1-p2 and segment q1-q2 cross (2D)."""

    def orient(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    o1, o2 = orient(p1, p2, q1), orient(p1, p2, q2)
    o3, o4 = orient(q1, q2, p1), orient(q1, q2, p2)
    return (o1 * o2 < 0) and (o3 * o4 < 0)


def box_corners(x: float, y: float, yaw: float, length: float, width: float) -> np.ndarray:
    """Corners (4, 2) of an oriented rectangle centred at (x, y)."""
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = length / 2, width / 2
    local = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
    return local @ np.array([[c, s], [-s, c]]) + np.array([x, y])
