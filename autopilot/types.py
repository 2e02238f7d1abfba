"""Small frozen dataclasses passed between parts (a leaf module).

Frames, stated once: local horizontal frame with origin at the mission origin,
`north_m` (x) and `east_m` (y) in metres; heading clockwise from north [rad];
yaw rate positive when the bow swings to starboard [rad/s]; rudder angle positive
to starboard, i.e. the deflection that turns the ship to starboard [rad].
Body velocities: u forward, v to starboard [m/s].
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

from autopilot.configio import ConfigError


@dataclass(frozen=True)
class ServoLimits:
    """Rudder servo limits (from the vessel file; the autopilot has its own copy)."""

    angle_max_deg: float = 35.0      # per side, mechanical stop
    rate_max_deg_s: float = 5.0

    def __post_init__(self) -> None:
        if not 0.0 < self.angle_max_deg <= 45.0:
            raise ConfigError(f"angle_max_deg={self.angle_max_deg}: expected (0, 45]")
        if not 0.0 < self.rate_max_deg_s <= 100.0:
            raise ConfigError(f"rate_max_deg_s={self.rate_max_deg_s}: expected (0, 100]")

    # cached: the controller's rudder shaper and the simulated servo read these at every
    # step. functools.cached_property stores into the instance's __dict__ (a frozen
    # dataclass allows that), so later reads are plain attribute reads; not fields, so
    # eq, hash, repr and asdict see only the degrees.
    @cached_property
    def angle_max_rad(self) -> float:
        return math.radians(self.angle_max_deg)

    @cached_property
    def rate_max_rad_s(self) -> float:
        return math.radians(self.rate_max_deg_s)


@dataclass(frozen=True)
class NavState:
    """What the autopilot knows of the ship at one instant (local frame, see module doc)."""

    stamp_s: float                  # clock time of the measurement's receipt
    north_m: float
    east_m: float
    heading_rad: float
    sog_mps: float                  # speed over ground
    cog_rad: float                  # course over ground
    yaw_rate_rad_s: float | None = None
    u_mps: float | None = None      # body surge, when a source gives it
    v_mps: float | None = None      # body sway (starboard positive), when given
    # where heading_rad comes from: "true" a heading sensor (compass, attitude), "cog" course
    # over ground standing in for it (degraded: configured, above a speed), "none" no heading
    # (position only: heading_rad is not to be steered by; modes that steer refuse)
    heading_kind: str = "true"

    @property
    def has_heading(self) -> bool:
        """True when heading_rad may be steered by (a sensor's, or COG as configured)."""
        return self.heading_kind != "none"

    @property
    def sideslip_rad(self) -> float:
        """Paper's beta = course - heading (course = psi + beta), from measured SOG/COG.

        Opposite sign to the MMG drift angle atan2(-v, u). Zero at very low speed.
        """
        if self.u_mps is not None and self.v_mps is not None:
            return math.atan2(self.v_mps, self.u_mps)
        if self.sog_mps < 0.2:
            return 0.0
        d = self.cog_rad - self.heading_rad
        return (d + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class RudderCommand:
    angle_rad: float                # demanded rudder angle, positive to starboard
    stamp_s: float


@dataclass(frozen=True)
class RudderFeedback:
    angle_rad: float                # servo's reported actual angle, positive to starboard
    stamp_s: float                  # clock time of receipt
    healthy: bool = True


@dataclass(frozen=True)
class Waypoint:
    """A point of a path in the local frame."""

    north_m: float
    east_m: float
    acceptance_m: float | None = None   # per-waypoint acceptance radius, None = config default
