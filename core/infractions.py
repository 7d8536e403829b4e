"""The penalised infraction types of the Leaderboard 1.0, as scenario_runner's `TrafficEventType` types them.

Criteria record events under these types, scoring keys its penalty table on them, and the reports
label them; the value is the key used in `result.json`.
"""

from __future__ import annotations

from enum import Enum


class Infraction(str, Enum):  # noqa: UP042  (StrEnum formats differently; the results were made with this class)
    """One penalised event type; compares and hashes equal to its `result.json` key."""

    COLLISION_PEDESTRIAN = "collisions_pedestrian"
    COLLISION_VEHICLE = "collisions_vehicle"
    COLLISION_LAYOUT = "collisions_layout"
    RED_LIGHT = "red_light"
    STOP_SIGN = "stop_sign"

    @property
    def label(self) -> str:
        """Short human label, for plot legends."""
        return LABELS[self]


COLLISIONS = (Infraction.COLLISION_PEDESTRIAN, Infraction.COLLISION_VEHICLE, Infraction.COLLISION_LAYOUT)
LABELS = {
    Infraction.COLLISION_PEDESTRIAN: "pedestrian",
    Infraction.COLLISION_VEHICLE: "vehicle",
    Infraction.COLLISION_LAYOUT: "layout",
    Infraction.RED_LIGHT: "red light",
    Infraction.STOP_SIGN: "stop sign",
}
# The other actor decides the collision class: the actor kinds the simulator reports.
COLLISION_OF_ACTOR = {"pedestrian": Infraction.COLLISION_PEDESTRIAN, "vehicle": Infraction.COLLISION_VEHICLE, "static": Infraction.COLLISION_LAYOUT}


def infraction_name(key: str) -> str:
    """What a person calls the event of result.json key `key`: 'pedestrian collision', 'red light', ..."""
    kind = Infraction(key)
    return f"{kind.label} collision" if kind in COLLISIONS else kind.label
