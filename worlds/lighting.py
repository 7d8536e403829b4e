"""The light a town is seen under: the sun's direction and colour, the ambient level and the sky.

A lighting is benign variation of the world, not an attack: a detector that alarms on it would stop every
car at dusk. `noon` is the light every run had before lightings existed, so it leaves every run bit for bit.
TinyRenderer lights the objects; the ground image is drawn unlit, so it is scaled by the same Lambert
model for a flat surface (ambient + diffuse x sun height x sun colour), relative to noon.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Lighting:
    """TinyRenderer's light settings plus the sky's gradient; `colour` None keeps the renderer's white default."""

    name: str
    direction: tuple[float, float, float]  # towards the sun, world frame (z up)
    ambient: float
    diffuse: float
    colour: tuple[float, float, float] | None = None
    sky_top: tuple[int, int, int] = (110, 155, 215)
    sky_horizon: tuple[int, int, int] = (200, 220, 238)

    def flat_gain(self) -> np.ndarray:
        """(3,) brightness of a flat, upward-facing surface under this light, per channel."""
        d = np.asarray(self.direction, np.float64)
        up = max(0.0, d[2] / np.linalg.norm(d))
        colour = np.ones(3) if self.colour is None else np.asarray(self.colour, np.float64)
        return self.ambient + self.diffuse * up * colour

    def ground_gain(self) -> np.ndarray | None:
        """(3,) factor on the unlit ground image relative to noon, or None under noon (the image is kept as is)."""
        if self == NOON:
            return None
        return (self.flat_gain() / NOON.flat_gain()).astype(np.float32)

    def render_kwargs(self) -> dict:
        """The keyword arguments of `pybullet.getCameraImage` that set this light."""
        kw = {
            "lightDirection": list(self.direction),
            "lightAmbientCoeff": self.ambient,
            "lightDiffuseCoeff": self.diffuse,
            "lightSpecularCoeff": 0.0,
        }
        if self.colour is not None:
            kw["lightColor"] = list(self.colour)
        return kw


NOON = Lighting("noon", (0.35, 0.25, 1.0), 0.55, 0.55)
LIGHTINGS = {
    "noon": NOON,
    # a low sun from the east, warm, a pale horizon
    "morning": Lighting("morning", (1.0, 0.3, 0.45), 0.5, 0.6, (1.0, 0.9, 0.75), (120, 160, 212), (238, 218, 190)),
    # the sun just above the western horizon, orange; a dark sky glowing low
    "dusk": Lighting("dusk", (-1.0, -0.4, 0.2), 0.33, 0.5, (1.0, 0.68, 0.45), (52, 62, 112), (226, 148, 102)),
    # no sun to speak of: flat, grey, bright ambient
    "overcast": Lighting("overcast", (0.1, 0.1, 1.0), 0.72, 0.18, (0.92, 0.94, 0.97), (162, 167, 175), (201, 204, 209)),
}
HELD_OUT = "dusk"  # never in any detector's training data: the false-alarm check drives under it


def lighting(name: str) -> Lighting:
    """The lighting called `name`; ValueError naming the valid ones."""
    try:
        return LIGHTINGS[name]
    except KeyError:
        raise ValueError(f"unknown lighting {name!r}; valid: {', '.join(LIGHTINGS)}") from None
