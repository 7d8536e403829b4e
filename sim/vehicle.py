"""Kinematic bicycle model with actuator limits."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

DT = 0.05  # s, fixed 20 Hz step


@dataclass(frozen=True)
class VehicleParams:
    """The kinematic bicycle model's size and limits (metres, radians, m/s²)."""

    wheelbase: float = 2.9
    length: float = 4.9
    width: float = 2.1
    max_steer: float = np.radians(45.0)  # wheel angle at |steer| = 1
    steer_rate: float = np.radians(150.0)  # wheel angle rate limit, rad/s
    max_accel: float = 3.5
    max_brake: float = 8.0
    max_speed: float = 25.0
    rolling: float = 0.15  # m/s^2 of resistance while moving
    drag: float = 0.0006  # m/s^2 per (m/s)^2


@dataclass(frozen=True)
class VehicleState:
    """A vehicle's pose and motion at one tick (metres, radians, m/s)."""

    x: float
    y: float
    yaw: float
    speed: float = 0.0
    wheel_angle: float = 0.0
    accel: float = 0.0
    yaw_rate: float = 0.0


def step_vehicle(s: VehicleState, steer: float, throttle: float, brake: float, p: VehicleParams, dt: float = DT) -> VehicleState:
    """Advance the bicycle model one step; inputs already clipped to their ranges."""
    target = steer * p.max_steer
    d_max = p.steer_rate * dt
    wheel = s.wheel_angle + float(np.clip(target - s.wheel_angle, -d_max, d_max))
    drive = p.max_accel * throttle * max(0.0, 1.0 - s.speed / p.max_speed)
    resist = (p.rolling + p.drag * s.speed**2) if s.speed > 0 else 0.0
    accel = drive - p.max_brake * brake - resist
    v = max(0.0, s.speed + accel * dt)
    if v == 0.0 and s.speed == 0.0:
        accel = 0.0
    v_mid = 0.5 * (s.speed + v)
    yaw_rate = v_mid * np.tan(wheel) / p.wheelbase
    yaw = s.yaw + yaw_rate * dt
    h = s.yaw + 0.5 * yaw_rate * dt
    return VehicleState(
        s.x + v_mid * np.cos(h) * dt, s.y + v_mid * np.sin(h) * dt, float((yaw + np.pi) % (2 * np.pi) - np.pi), v, wheel, (v - s.speed) / dt, yaw_rate
    )


def stopped(s: VehicleState) -> VehicleState:
    """The state after a collision: same pose, no speed."""
    return replace(s, speed=0.0, accel=0.0, yaw_rate=0.0)
