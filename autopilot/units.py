"""Unit conversions and angle helpers: the one place for wrap_pi and knots.

Inside the code everything is SI and radians; degrees and knots only at the edges.
"""
from __future__ import annotations

import math

KNOT_MPS = 1852.0 / 3600.0          # 1 kn in m/s
G_MPS2 = 9.80665


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi).

    Args:
        angle_rad: any angle [rad].
    Returns:
        The same direction in [-pi, pi) [rad].
    """
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def wrap_2pi(angle_rad: float) -> float:
    """Wrap an angle to [0, 2 pi) (compass headings for telemetry)."""
    return angle_rad % (2.0 * math.pi)


def clamp(value: float, low: float, high: float) -> float:
    """Limit value to [low, high]; NaN maps to the midpoint so it can never escape a limit."""
    if value != value:  # NaN
        return 0.5 * (low + high)
    return min(max(value, low), high)


def rate_limited_step(angle_rad: float, command_rad: float, angle_max_rad: float,
                      rate_max_rad_s: float, dt: float) -> float:
    """Move an actuator toward its command, rate- then angle-limited.

    Args:
        angle_rad: present angle [rad]. command_rad: demand [rad].
        angle_max_rad: symmetric angle limit [rad]. rate_max_rad_s: slew limit [rad/s].
        dt: time step [s], >= 0.
    Returns:
        The new angle [rad], within +-angle_max_rad.
    """
    step = clamp(command_rad - angle_rad, -rate_max_rad_s * dt, rate_max_rad_s * dt)
    return clamp(angle_rad + step, -angle_max_rad, angle_max_rad)
