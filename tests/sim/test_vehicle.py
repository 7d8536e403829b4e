"""Bicycle model limits."""

import numpy as np

from sim.vehicle import DT, VehicleParams, VehicleState, step_vehicle

P = VehicleParams()


def test_acceleration_limit():
    s = VehicleState(0, 0, 0)
    s = step_vehicle(s, 0.0, 1.0, 0.0, P)
    assert 0 < s.speed <= P.max_accel * DT + 1e-12


def test_braking_limit_and_no_reverse():
    s = VehicleState(0, 0, 0, speed=10.0)
    s2 = step_vehicle(s, 0.0, 0.0, 1.0, P)
    assert 10.0 - s2.speed <= (P.max_brake + P.rolling + P.drag * 100) * DT + 1e-9
    for _ in range(100):
        s2 = step_vehicle(s2, 0.0, 0.0, 1.0, P)
    assert s2.speed == 0.0


def test_steering_rate_limit_and_left_is_positive():
    s = VehicleState(0, 0, 0, speed=5.0)
    s = step_vehicle(s, 1.0, 0.3, 0.0, P)
    assert np.isclose(s.wheel_angle, P.steer_rate * DT)
    for _ in range(12):
        s = step_vehicle(s, 1.0, 0.3, 0.0, P)
    assert np.isclose(s.wheel_angle, P.max_steer)
    assert s.y > 0 and s.yaw > 0 and s.yaw_rate > 0
