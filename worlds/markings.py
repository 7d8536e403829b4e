"""The markings at each stop line, defined once: worlds.texture paints them, worlds.sidewalks walks pedestrians over
the zebra, and `stop_place` judges where a car came to rest against them (the harness records it for each stop a
fallback makes; agents never see the map).

At the end of every lane into a junction (its stop line, JUNCTION_RADIUS from the junction's centre) a stop line is
painted across the lane, and a zebra band across the whole road runs from ZEBRA[0] to ZEBRA[1] m past it.
"""

from __future__ import annotations

import numpy as np

from worlds.town import JUNCTION_RADIUS, LANE_WIDTH, Lane, Town

STOP_LINE = (-0.2, 0.4)  # m: the painted line's centre past the lane's end (before it), and its width
ZEBRA = (0.6, 2.6)  # m past the stop line: the zebra band, across the whole road (|across| <= LANE_WIDTH)
ZEBRA_STRIPE = 0.5  # m: the width of its painted stripes (their round ends overhang the band by half of it)
ZEBRA_MIDDLE = JUNCTION_RADIUS - sum(ZEBRA) / 2  # m from the junction centre: the middle of the band, where pedestrians cross


def stop_line_frame(lane: Lane) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(the road's centre line at the lane's stop line, the lane's direction there, its right): the frame the markings
    are drawn and judged in."""
    end, hd = lane.points[-1], lane.heading[-1]
    d = np.array([np.cos(hd), np.sin(hd)])
    right = np.array([d[1], -d[0]])
    return end - right * LANE_WIDTH / 2, d, right


def footprint(x: float, y: float, yaw: float, length: float, width: float) -> np.ndarray:
    """(15, 2) points over a car's rectangle: corners, edges and centre."""
    u = np.linspace(-length / 2, length / 2, 5)
    v = np.linspace(-width / 2, width / 2, 3)
    local = np.array([[a, b] for a in u for b in v])
    c, s = np.cos(yaw), np.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


def stop_place(town: Town, x: float, y: float, yaw: float, size: tuple[float, float]) -> dict:
    """Where a car of `size` (length, width) at (x, y, yaw) stands: {"in_junction": any part of it past a stop line
    inside a junction, "on_crosswalk": any part on a zebra}."""
    pts = footprint(x, y, yaw, *size)
    in_junction = on_zebra = False
    for j in town.junctions:
        ends = [town.lanes[li] for li in j.incoming]
        if not ends:
            continue
        radius = max(float(np.linalg.norm(l.points[-1] - j.pos)) for l in ends)
        if np.min(np.linalg.norm(pts - j.pos, axis=1)) > radius + 10.0:
            continue
        in_junction |= bool(np.any(np.linalg.norm(pts - j.pos, axis=1) < radius))
        for lane in ends:
            centre, d, right = stop_line_frame(lane)
            along, across = (pts - centre) @ d, (pts - centre) @ right
            on_zebra |= bool(np.any((along >= ZEBRA[0]) & (along <= ZEBRA[1]) & (np.abs(across) <= LANE_WIDTH)))
    return {"in_junction": in_junction, "on_crosswalk": on_zebra}
