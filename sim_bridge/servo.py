"""Rudder servo (steering gear) model: rate- and angle-limited tracking of the command.

The plant sees only the servo's actual angle, never the raw command.
"""
from __future__ import annotations

import math

from autopilot.types import ServoLimits
from autopilot.units import rate_limited_step


class RudderServo:
    """Steering gear with an angle and a rate limit (vessel file `servo:` section).

    Args:
        limits: angle and rate limits. angle_rad: initial angle [rad], positive to starboard.
    """

    def __init__(self, limits: ServoLimits, angle_rad: float = 0.0) -> None:
        self.limits = limits
        self.angle_rad = max(-limits.angle_max_rad, min(limits.angle_max_rad, angle_rad))
        self.command_rad = self.angle_rad

    def command(self, command_rad: float) -> None:
        """Set a new demand [rad]; non-finite demands are ignored (the servo keeps its last)."""
        if math.isfinite(command_rad):
            self.command_rad = command_rad

    def step(self, dt: float) -> float:
        """Advance by dt [s] and return the new actual angle [rad]."""
        self.angle_rad = rate_limited_step(self.angle_rad, self.command_rad,
                                           self.limits.angle_max_rad, self.limits.rate_max_rad_s, dt)
        return self.angle_rad

    def ramp(self, dt: float) -> tuple[float, float]:
        """Advance by dt and return (start angle, angle rate over the step) for RK4 stages."""
        start = self.angle_rad
        end = self.step(dt)
        return start, (end - start) / dt if dt > 0 else 0.0
