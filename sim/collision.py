"""2D collision tests between the ego box and the world: buildings (boxes) and props (circles)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worlds.geometry import box_corners
from worlds.town import Town

STATIC_ID = 0  # like CARLA's map geometry: static hits share actor id 0


def obb_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quads given as (4, 2) corners."""
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-e[1], e[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def obb_circle_overlap(corners: np.ndarray, centre: np.ndarray, radius: float) -> bool:
    """True when a circle touches a convex quad."""
    inside = True
    best = np.inf
    for i in range(4):
        p, q = corners[i], corners[(i + 1) % 4]
        e = q - p
        t = np.clip(np.dot(centre - p, e) / np.dot(e, e), 0.0, 1.0)
        best = min(best, float(np.linalg.norm(p + t * e - centre)))
        if e[0] * (centre[1] - p[1]) - e[1] * (centre[0] - p[0]) > 0:
            inside = False
    # corners are clockwise (box_corners): a point inside is right of every edge
    return inside or best <= radius


@dataclass
class StaticWorld:
    """Static obstacles of a town in arrays for fast proximity culling."""

    centres: np.ndarray  # (B, 2) building centres
    corners: list[np.ndarray]
    reach: np.ndarray  # (B,) half-diagonal
    props: np.ndarray  # (P, 3) x, y, radius

    @classmethod
    def from_town(cls, town: Town) -> StaticWorld:
        b = town.buildings
        centres = np.array([[q.x, q.y] for q in b]) if b else np.zeros((0, 2))
        corners = [box_corners(q.x, q.y, q.yaw, q.length, q.width) for q in b]
        reach = np.array([0.5 * np.hypot(q.length, q.width) for q in b])
        props = np.array([[p.x, p.y, p.radius] for p in town.props]) if town.props else np.zeros((0, 3))
        return cls(centres, corners, reach, props)

    def hits(self, box: np.ndarray, centre: np.ndarray, reach: float) -> bool:
        """Whether an ego box (corners, centre, half-diagonal) overlaps any static obstacle."""
        if len(self.centres):
            near = np.nonzero(np.linalg.norm(self.centres - centre, axis=1) < self.reach + reach)[0]
            for k in near:
                if obb_overlap(box, self.corners[k]):
                    return True
        if len(self.props):
            near = np.nonzero(np.linalg.norm(self.props[:, :2] - centre, axis=1) < self.props[:, 2] + reach)[0]
            for k in near:
                if obb_circle_overlap(box, self.props[k, :2], self.props[k, 2]):
                    return True
        return False
