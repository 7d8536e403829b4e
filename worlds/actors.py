"""Meshes of the actors: cars and vans, and pedestrians with legs, torso, arms and head."""

from __future__ import annotations

from dataclasses import dataclass

from worlds.scene import MeshBuilder
from worlds.texture import CELL_GLASS, CELL_PANTS, CELL_SKIN, CELL_TYRE

WALKER_RADIUS = 0.3
WALKER_HEIGHT = 1.72


@dataclass(frozen=True)
class VehicleKind:
    """An NPC vehicle's body: its name and box size (metres)."""

    name: str
    length: float
    width: float
    cabin_height: float


VEHICLE_KINDS = (VehicleKind("car", 4.5, 1.9, 0.6), VehicleKind("compact", 3.9, 1.75, 0.6), VehicleKind("van", 5.2, 2.1, 1.0))


def vehicle_mesh(kind: VehicleKind, paint: int) -> MeshBuilder:
    """Body, glazed cabin and four wheels, in the vehicle frame (x forward, z up from the ground)."""
    L, W = kind.length, kind.width
    mb = MeshBuilder()
    mb.box((0.0, 0.0, 0.8), 0.0, (L, W, 0.9), paint)
    cab_l = 0.55 * L if kind.name != "van" else 0.78 * L
    mb.box((-0.08 * L, 0.0, 1.25 + kind.cabin_height / 2), 0.0, (cab_l, W - 0.16, kind.cabin_height), CELL_GLASS, paint)
    for fx in (0.32, -0.32):
        for sy in (1, -1):
            mb.box((fx * L, sy * (W / 2 - 0.12), 0.34), 0.0, (0.68, 0.26, 0.68), CELL_TYRE)
    return mb


def walker_mesh(shirt: int) -> MeshBuilder:
    """A 1.72 m person facing +x: two legs, torso, two arms, head."""
    mb = MeshBuilder()
    for sy in (0.1, -0.1):
        mb.box((0.0, sy, 0.43), 0.0, (0.16, 0.15, 0.86), CELL_PANTS)
    mb.box((0.0, 0.0, 1.16), 0.0, (0.26, 0.44, 0.62), shirt)
    for sy in (0.28, -0.28):
        mb.box((0.0, sy, 1.15), 0.0, (0.12, 0.1, 0.56), shirt)
    mb.box((0.0, 0.0, 1.6), 0.0, (0.22, 0.2, 0.24), CELL_SKIN)
    return mb
