"""Ground and object textures drawn with OpenCV: roads, sidewalks and markings baked into one ground image."""

from __future__ import annotations

import cv2
import numpy as np

from worlds.geometry import arc_lengths, offset
from worlds.markings import STOP_LINE, ZEBRA, ZEBRA_STRIPE, stop_line_frame
from worlds.town import JUNCTION_RADIUS, LANE_WIDTH, SIDEWALK_WIDTH, Town

RES = 0.125  # metres per ground-texture pixel
ATLAS_CELL = 64  # px: the side of each of the atlas's 8 x 8 cells
ATLAS_SHAPE = (8 * ATLAS_CELL, 8 * ATLAS_CELL, 3)
JUNCTION_DISC = 9.5  # asphalt radius of a junction
SHIFT = 3  # OpenCV fixed-point bits for sub-pixel drawing

ASPHALT = (62, 63, 66)
SIDEWALK = (168, 166, 160)
GRASS = (92, 116, 70)
WHITE = (235, 235, 235)
YELLOW = (225, 190, 40)


def _pix(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    return np.round((points - origin) / RES * (1 << SHIFT)).astype(np.int32)


def _line(img, pts, origin, width_m, colour):
    cv2.polylines(img, [_pix(pts, origin)], False, colour, max(int(round(width_m / RES)), 1), cv2.LINE_AA, SHIFT)


def _dashed(img, pts, origin, width_m, colour, dash=3.0, gap=5.0):
    s = arc_lengths(pts)
    period = dash + gap
    on = (s % period) < dash
    start = None
    for i, flag in enumerate(on):
        if flag and start is None:
            start = i
        if (not flag or i == len(on) - 1) and start is not None:
            if i - start >= 1:
                _line(img, pts[start : i + 1], origin, width_m, colour)
            start = None


def _portion(pts, lo, hi):
    s = arc_lengths(pts)
    keep = (s >= lo) & (s <= s[-1] - hi)
    return pts[keep]


def ground_shape(town: Town) -> tuple[int, int, int]:
    """(rows, columns, 3) of the town's ground image: its extent at RES m/px."""
    xmin, ymin, xmax, ymax = town.bounds
    return int(np.ceil((ymax - ymin) / RES)), int(np.ceil((xmax - xmin) / RES)), 3


def ground_image(town: Town, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """RGB image of the whole town's ground at RES m/px (row index grows with +y), and its origin."""
    xmin, ymin = town.bounds[:2]
    h, w, _ = ground_shape(town)
    origin = np.array([xmin, ymin])
    noise = rng.normal(0.0, 6.0, (h // 8, w // 8, 1)).astype(np.float32)
    noise = cv2.resize(noise, (w, h), interpolation=cv2.INTER_LINEAR)[..., None]
    img = np.empty((h, w, 3), np.uint8)
    img[:] = GRASS
    half = LANE_WIDTH
    for r in town.roads:
        _line(img, r.centre, origin, 2 * (half + SIDEWALK_WIDTH), SIDEWALK)
    for j in town.junctions:
        cv2.circle(img, tuple(_pix(j.pos, origin)), int((JUNCTION_DISC + SIDEWALK_WIDTH) / RES * (1 << SHIFT)), SIDEWALK, -1, cv2.LINE_AA, SHIFT)
    for r in town.roads:
        _line(img, r.centre, origin, 2 * half, ASPHALT)
    for j in town.junctions:
        cv2.circle(img, tuple(_pix(j.pos, origin)), int(JUNCTION_DISC / RES * (1 << SHIFT)), ASPHALT, -1, cv2.LINE_AA, SHIFT)
    img = np.clip(img.astype(np.float32) + noise, 0, 255).astype(np.uint8)
    for r in town.roads:
        for side in (1.0, -1.0):
            edge = _portion(offset(r.centre, side * (half - 0.25)), JUNCTION_DISC + 0.5, JUNCTION_DISC + 0.5)
            if len(edge) > 1:
                _line(img, edge, origin, 0.15, WHITE)
        mid = _portion(r.centre, JUNCTION_RADIUS, JUNCTION_RADIUS)
        if len(mid) > 1:
            s = arc_lengths(mid)
            solid_lo, solid_hi = s <= 10.0, s >= s[-1] - 10.0
            _line(img, mid[solid_lo], origin, 0.15, YELLOW)
            _line(img, mid[solid_hi], origin, 0.15, YELLOW)
            _dashed(img, mid[~(solid_lo | solid_hi)], origin, 0.15, WHITE)
    for j in town.junctions:
        for li in j.incoming:
            centre_pt, d, right = stop_line_frame(town.lanes[li])  # road centre line at the stop line
            # stop line across the incoming lane
            back, width = STOP_LINE
            _line(img, np.stack([centre_pt + d * back, centre_pt + right * LANE_WIDTH + d * back]), origin, width, WHITE)
            # zebra crossing across the whole road, between stop line and junction disc
            for k in np.arange(-LANE_WIDTH + 0.4, LANE_WIDTH - 0.2, 1.0):
                a = centre_pt + right * k + d * ZEBRA[0]
                _line(img, np.stack([a, a + d * (ZEBRA[1] - ZEBRA[0])]), origin, ZEBRA_STRIPE, WHITE)
    return img, origin


def atlas_image(rng: np.random.Generator, n_facades: int) -> np.ndarray:
    """Texture atlas (8x8 cells of 64 px): facades with windows, then flat colours for props."""
    cell = ATLAS_CELL
    img = np.zeros(ATLAS_SHAPE, np.uint8)
    hues = [
        (196, 180, 150),
        (170, 90, 70),
        (200, 200, 195),
        (120, 130, 150),
        (210, 170, 110),
        (150, 150, 140),
        (180, 120, 100),
        (95, 105, 120),
        (225, 215, 190),
        (140, 160, 130),
    ]
    for k in range(n_facades):
        r, c = divmod(k, 8)
        tile = np.empty((cell, cell, 3), np.uint8)
        tile[:] = hues[k % len(hues)]
        for wy in range(6, cell - 6, 12):
            for wx in range(5, cell - 5, 11):
                tile[wy : wy + 7, wx : wx + 6] = (60, 75, 95)
        img[r * cell : (r + 1) * cell, c * cell : (c + 1) * cell] = tile
    for k, colour in FLAT.items():
        r, c = divmod(k, 8)
        img[r * cell : (r + 1) * cell, c * cell : (c + 1) * cell] = colour
    # stop-sign face: red with a white bar; light housing: black with three dark lamps
    r, c = divmod(CELL_STOP, 8)
    img[r * cell : (r + 1) * cell, c * cell : (c + 1) * cell] = (200, 20, 25)
    img[r * cell + 26 : r * cell + 38, c * cell + 10 : c * cell + 54] = (245, 245, 245)
    r, c = divmod(CELL_HOUSING, 8)
    img[r * cell : (r + 1) * cell, c * cell : (c + 1) * cell] = (25, 25, 25)
    for k in range(3):
        cv2.circle(img, (c * cell + 32, r * cell + 11 + 21 * k), 9, (55, 55, 50), -1)
    leaf = (rng.normal(0, 14, (cell, cell, 3)) + np.array((50, 110, 45))).clip(0, 255).astype(np.uint8)
    r, c = divmod(CELL_LEAF, 8)
    img[r * cell : (r + 1) * cell, c * cell : (c + 1) * cell] = leaf
    return img


CELL_ROOF, CELL_TRUNK, CELL_POLE, CELL_STOP, CELL_HOUSING, CELL_LEAF, CELL_GREY = 40, 41, 42, 43, 44, 45, 46
CELL_PANTS, CELL_GLASS, CELL_TYRE, CELL_SKIN = 47, 56, 57, 58
PAINTS = tuple(range(48, 56))  # vehicle body colours
SHIRTS = tuple(range(59, 64))
FLAT = {
    CELL_ROOF: (90, 88, 85),
    CELL_TRUNK: (100, 70, 40),
    CELL_POLE: (120, 122, 125),
    CELL_GREY: (150, 150, 150),
    CELL_PANTS: (40, 45, 70),
    CELL_GLASS: (35, 45, 60),
    CELL_TYRE: (20, 20, 20),
    CELL_SKIN: (205, 160, 125),
    48: (200, 30, 30),
    49: (235, 235, 235),
    50: (25, 25, 30),
    51: (40, 80, 170),
    52: (150, 155, 160),
    53: (230, 190, 40),
    54: (40, 120, 60),
    55: (120, 60, 30),
    59: (220, 80, 40),
    60: (60, 140, 200),
    61: (240, 240, 240),
    62: (100, 170, 80),
    63: (170, 60, 140),
}


def cell_uv(cell: int) -> tuple[float, float, float, float]:
    """(u0, v0, u1, v1) of an atlas cell, shrunk a little to avoid bleeding; v0 is the cell's top.

    TinyRenderer's v runs upwards from the image's last row, so image row r sits at v = 1 - r/H.
    """
    r, c = divmod(cell, 8)
    e = 0.004
    return c / 8 + e, 1 - r / 8 - e, (c + 1) / 8 - e, 1 - (r + 1) / 8 + e
