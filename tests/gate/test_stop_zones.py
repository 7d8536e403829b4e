"""The gate's no-stop zones, from the route plan alone, against the map's junctions and zebras (worlds.markings)."""

import numpy as np

from gate.stop_zones import no_stop_zones
from sim.vehicle import VehicleParams
from worlds.catalog import load_town
from worlds.markings import stop_place
from worlds.routes import load_route

CAR = VehicleParams()


def test_a_stop_outside_the_no_stop_zones_stands_clear_of_every_junction_and_zebra():
    """Every 0.5 m along town1/smoke, a car at rest in lane whose centre is outside the zones is neither in a junction
    nor on a zebra as the map judges it (and some places inside the zones are)."""
    route, town = load_route("town1/smoke"), load_town("town1")
    zones = no_stop_zones(route)
    clear, inside = [], []
    for s in np.arange(0.0, float(route.accum[-1]), 0.5):
        k = min(int(np.searchsorted(route.accum, s)), len(route.accum) - 1)
        x, y = (np.interp(s, route.accum, route.waypoints[:, i]) for i in (0, 1))
        place = stop_place(town, x, y, float(np.arctan2(route.forward[k, 1], route.forward[k, 0])), (CAR.length, CAR.width))
        (inside if any(lo <= s <= hi for lo, hi in zones) else clear).append(place["in_junction"] or place["on_crosswalk"])
    assert zones and not any(clear) and any(inside)
