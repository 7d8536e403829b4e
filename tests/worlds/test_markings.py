"""The markings at stop lines, defined once (worlds.markings): where a car stands, judged on the map (inside a
junction, on a zebra, or in its lane between junctions), and the zebra the ground texture paints where it is judged."""

import numpy as np

from sim.vehicle import VehicleParams
from worlds.catalog import load_town
from worlds.markings import ZEBRA, ZEBRA_STRIPE, stop_line_frame, stop_place
from worlds.texture import RES, WHITE, ground_image
from worlds.town import LANE_WIDTH

CAR = VehicleParams()
SIZE = (CAR.length, CAR.width)


def test_junction_zebra_and_open_road():
    town = load_town("town1")
    j = next(j for j in town.junctions if j.incoming)
    lane = town.lanes[j.incoming[0]]
    hd = float(lane.heading[-1])
    d = np.array([np.cos(hd), np.sin(hd)])
    assert stop_place(town, *j.pos, hd, SIZE)["in_junction"]
    front_on_zebra = lane.points[-1] + d * (sum(ZEBRA) / 2 - 2.45)  # the front bumper on the band past the stop line
    assert stop_place(town, *front_on_zebra, hd, SIZE)["on_crosswalk"]
    well_before = lane.points[-1] - d * 12.0  # 12 m before the line, in lane
    if lane.length > 25:
        assert stop_place(town, *well_before, hd, SIZE) == {"in_junction": False, "on_crosswalk": False}
    road = max((l for l in town.lanes if not l.in_junction), key=lambda l: l.length)
    mid = road.points[len(road.points) // 2]
    assert stop_place(town, *mid, float(road.heading[len(road.points) // 2]), SIZE) == {"in_junction": False, "on_crosswalk": False}


def test_the_painted_zebra_is_the_band_a_stop_is_judged_on():
    """Along a stripe's centre, the ground is painted white over the whole judged band and no further than the stripe's
    round end past it, at every stop line of the town."""
    town = load_town("town1")
    img, origin = ground_image(town, np.random.default_rng([town.seed, 0x6E0]))

    def white(p: np.ndarray) -> bool:
        col, row = np.round((p - origin) / RES).astype(int)
        return bool((img[row, col] == WHITE).all())

    reach = ZEBRA_STRIPE / 2 + RES  # the stripe's round end, and a pixel
    for j in town.junctions:
        for li in j.incoming:
            centre, d, right = stop_line_frame(town.lanes[li])
            stripe = centre + right * (-LANE_WIDTH + 0.4)  # the first stripe's centre line
            assert all(white(stripe + d * a) for a in np.linspace(*ZEBRA, 9)), li
            assert not white(stripe + d * (ZEBRA[1] + reach)) and not white(stripe + d * (ZEBRA[0] - reach)), li
