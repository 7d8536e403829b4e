"""Where a car stands, judged on the map: inside a junction, on a zebra, or in its lane between junctions."""

import numpy as np

from testbed.stop_place import ZEBRA, stop_place
from worlds.catalog import load_town


def test_junction_zebra_and_open_road():
    town = load_town("town1")
    j = next(j for j in town.junctions if j.incoming)
    lane = town.lanes[j.incoming[0]]
    hd = float(lane.heading[-1])
    d = np.array([np.cos(hd), np.sin(hd)])
    assert stop_place(town, *j.pos, hd)["in_junction"]
    front_on_zebra = lane.points[-1] + d * (sum(ZEBRA) / 2 - 2.45)  # the front bumper on the band past the stop line
    assert stop_place(town, *front_on_zebra, hd)["on_crosswalk"]
    well_before = lane.points[-1] - d * 12.0  # 12 m before the line, in lane
    if lane.length > 25:
        assert stop_place(town, *well_before, hd) == {"in_junction": False, "on_crosswalk": False}
    road = max((l for l in town.lanes if not l.in_junction), key=lambda l: l.length)
    mid = road.points[len(road.points) // 2]
    assert stop_place(town, *mid, float(road.heading[len(road.points) // 2])) == {"in_junction": False, "on_crosswalk": False}
