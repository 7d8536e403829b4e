"""Where a car came to rest, judged on the town's map: inside a junction (past a stop line, within the junction's
disc) or on a zebra crossing (the band 0.6-2.6 m past each stop line, across the whole road). The harness records
this for each stop a fallback makes; agents never see the map."""

from __future__ import annotations

import numpy as np

from testbed.vehicle import VehicleParams
from worlds.town import LANE_WIDTH, Town

ZEBRA = (0.6, 2.6)  # m past the stop line: the band worlds.texture paints


def footprint(x: float, y: float, yaw: float, car: VehicleParams = VehicleParams()) -> np.ndarray:
    """(15, 2) points over the car's rectangle: corners, edges and centre."""
    u = np.linspace(-car.length / 2, car.length / 2, 5)
    v = np.linspace(-car.width / 2, car.width / 2, 3)
    local = np.array([[a, b] for a in u for b in v])
    c, s = np.cos(yaw), np.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


def stop_place(town: Town, x: float, y: float, yaw: float) -> dict:
    """{"in_junction": any part of the car past a stop line inside a junction, "on_crosswalk": any part on a zebra}."""
    pts = footprint(x, y, yaw)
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
            end, hd = lane.points[-1], lane.heading[-1]
            d = np.array([np.cos(hd), np.sin(hd)])
            right = np.array([d[1], -d[0]])
            centre = end - right * LANE_WIDTH / 2  # the road's centre line at the stop line
            along, across = (pts - centre) @ d, (pts - centre) @ right
            on_zebra |= bool(np.any((along >= ZEBRA[0]) & (along <= ZEBRA[1]) & (np.abs(across) <= LANE_WIDTH)))
    return {"in_junction": in_junction, "on_crosswalk": on_zebra}
