"""Where the gate's stop must not come to rest, from the route plan alone (the gate never sees the map).

The route's junctions are the runs of its plan whose command is not `follow` (agents.lidar.route_junctions): each
begins at the stop line of the lane into the junction and ends where the exit lane begins. The markings at stop lines
(worlds.markings: the zebra band ZEBRA m past each stop line, across the whole road) all lie within that run, the
exit arm's zebra included, so a zone from CLEAR_OF_LINE m before the run to CLEAR_OF_LINE m past it, widened by half
the car, keeps every part of a stopped car out of the junction and off its zebras.
"""

from __future__ import annotations

from agents.lidar import CAR, route_junctions
from worlds.routes import Route

CLEAR_OF_LINE = 3.0  # m kept between the car and a junction's run on the plan, either side


def no_stop_zones(route: Route) -> list[tuple[float, float]]:
    """Arc lengths of the car's reference point (its centre) where it must not come to rest: with any part of it
    inside a junction, on the zebra just past each stop line or the exit arm's zebra, or within CLEAR_OF_LINE m of
    the junction's run on the plan."""
    half = CAR.length / 2
    return [(j.s_in - half - CLEAR_OF_LINE, j.s_out + half + CLEAR_OF_LINE) for j in route_junctions(route)]
