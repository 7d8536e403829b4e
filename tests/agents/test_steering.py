"""safety's steering: TransFuser's PID on near-straight paths, pure pursuit where the path turns."""

import numpy as np
import pytest

from agents.fuser.agent import WaypointController, path_aim
from agents.safety.steering import TurnController, pursuit_steer, turn_weight
from sim.vehicle import VehicleParams

WPS = np.array([[1.5, 0.0], [3.0, 0.0], [4.5, 0.0], [6.0, 0.0]])  # 3 m/s straight ahead
X = np.arange(1.0, 11.0)


def _arc(radius: float, sign: float = -1.0) -> np.ndarray:
    """Path points 1 m apart along a circle from the ego (sign -1 turns right)."""
    a = X / radius
    return np.stack([radius * np.sin(a), sign * radius * (1.0 - np.cos(a))], 1)


def test_turn_weight_tells_a_turn_from_a_slight_bend():
    straight = np.stack([X, np.zeros_like(X)], 1)
    bend = np.stack([X, 0.17 * (X / 8.0) ** 2], 1)  # the network's lean towards a side road at a crossing
    assert turn_weight(straight) == 0.0 and turn_weight(bend) == 0.0
    assert turn_weight(_arc(6.5)) == 1.0 and turn_weight(_arc(10.0, 1.0)) == 1.0
    assert 0.0 < turn_weight(_arc(20.0)) < 1.0  # 0.89 m off at 6 m: partly each


def test_pursuit_puts_the_bicycle_on_the_circle_through_the_aim():
    p = VehicleParams()
    aim = _arc(6.5)[2]  # 3 m along a 6.5 m right turn
    wheel = pursuit_steer(aim) * p.max_steer
    assert np.tan(wheel) / p.wheelbase == pytest.approx(-1 / 6.5, rel=1e-6)  # curvature of that circle
    assert pursuit_steer(np.array([2.0, -3.0])) == -1.0  # clipped at full lock


def test_blend_is_the_pid_on_a_slight_bend_and_pursuit_in_a_turn():
    bend = np.stack([X, 0.17 * (X / 8.0) ** 2], 1)
    pid, blend = WaypointController(), TurnController()
    for _ in range(30):  # the same steer, bit for bit, while the path only leans
        assert blend(WPS, 3.0, path=bend).steer == pid(WPS, 3.0, path=bend).steer
    turn = _arc(6.5)
    steer = TurnController()(WPS, 3.0, path=turn).steer
    assert steer == pytest.approx(pursuit_steer(path_aim(turn, 3.0)))
    assert steer < WaypointController()(WPS, 3.0, path=turn).steer  # steers harder right than the PID's first step
    assert TurnController()(WPS, 0.0, path=turn).steer == 0.0  # standing still: no steer, as the PID
