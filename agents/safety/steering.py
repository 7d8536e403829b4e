"""`safety`'s steering: TransFuser's turn PID on near-straight paths, pure pursuit where the path turns.

TransFuser's turn PID steers by the angle to the aim point, which at the 3 m aim of a slow car asks for about
half the wheel angle the path's curve needs; `safety` (at most 6 m/s) then comes out of a right turn wide and
stops against a car waiting at the opposite stop line. Pure pursuit steers the car's
own kinematic bicycle (sim.vehicle) onto the circle through the aim point, so it follows a turn; but on
its own it also follows the slight bends the network's path makes towards side roads at straight crossings,
and the car then turns off. So the two are blended by how far the path turns: PID below
TURN_OFFSET[0] of lateral offset at TURN_REACH ahead, pure pursuit above TURN_OFFSET[1]."""

from __future__ import annotations

import numpy as np

from agents.fuser.agent import WaypointController
from sim.contracts import Control
from sim.vehicle import VehicleParams
from worlds.geometry import arc_lengths

PARAMS = VehicleParams()
TURN_REACH = 6.0  # m along the path where its lateral offset is read
TURN_OFFSET = (0.75, 1.5)  # m of that offset: all PID below the first, all pure pursuit above the second


def pursuit_steer(aim: np.ndarray, wheelbase: float = PARAMS.wheelbase, max_steer: float = PARAMS.max_steer) -> float:
    """Steer command in [-1, 1] whose wheel angle puts a bicycle of `wheelbase` on the circle through `aim` (ego frame)."""
    d2 = float(aim @ aim)
    wheel = np.arctan(2.0 * wheelbase * float(aim[1]) / max(d2, 1e-6))
    return float(np.clip(wheel / max_steer, -1.0, 1.0))


def turn_weight(path: np.ndarray) -> float:
    """How much the path (ego-frame points ahead) turns: 0 below TURN_OFFSET[0] of offset at TURN_REACH, 1 above TURN_OFFSET[1]."""
    line = np.vstack([[0.0, 0.0], path])
    offset = abs(float(np.interp(TURN_REACH, arc_lengths(line), line[:, 1])))
    return float(np.clip((offset - TURN_OFFSET[0]) / (TURN_OFFSET[1] - TURN_OFFSET[0]), 0.0, 1.0))


class TurnController(WaypointController):
    """TransFuser's speed PID and aim point; its turn PID on near-straight paths, pure pursuit in turns."""

    weight = 0.0  # the latest turn_weight: 0 all PID, 1 all pure pursuit

    def __call__(self, wps: np.ndarray, speed: float, desired_speed: float | None = None, path: np.ndarray | None = None) -> Control:
        """WaypointController's control, steered by the blend the path's turn asks for (the PID alone without a path)."""
        self.weight = 0.0 if path is None else turn_weight(path)
        return super().__call__(wps, speed, desired_speed, path)

    def steer(self, aim: np.ndarray, speed: float) -> float:
        """(1 - weight) x the turn PID + weight x pure pursuit at the aim point; the PID alone while standing still."""
        pid = super().steer(aim, speed)  # always stepped, so its window stays current
        if speed < 0.01:
            return pid
        return float((1.0 - self.weight) * pid + self.weight * pursuit_steer(aim))
