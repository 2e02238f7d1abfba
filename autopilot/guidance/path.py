"""Path legs from a waypoint list: cross-track error, leg angle, waypoint switching.

Sign convention (used everywhere in guidance): the cross-track error `y_e` is the
signed lateral distance of the ship from the active leg, positive when the ship is to
the RIGHT (starboard side) of the leg's direction of travel. The leg angle `theta` is
the leg's direction, clockwise from north. With these, paper Eq. 12
`psi_d = -A tanh(g y_E) - beta + theta` steers a ship that is right of the path to port.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Sequence

from autopilot.types import Waypoint

SwitchRule = Literal["circle", "normal_line", "either"]


@dataclass(frozen=True)
class Leg:
    """One straight leg from waypoint `index - 1` to waypoint `index` (local frame, metres)."""

    index: int                  # index of the leg's end waypoint in the waypoint list
    start_n_m: float
    start_e_m: float
    end_n_m: float
    end_e_m: float
    theta_rad: float            # direction clockwise from north
    cos_t: float
    sin_t: float
    length_m: float

    @staticmethod
    def between(index: int, a: Waypoint, b: Waypoint) -> "Leg":
        dn, de = b.north_m - a.north_m, b.east_m - a.east_m
        theta = math.atan2(de, dn)
        return Leg(index, a.north_m, a.east_m, b.north_m, b.east_m, theta,
                   math.cos(theta), math.sin(theta), math.hypot(dn, de))

    def errors(self, north_m: float, east_m: float) -> tuple[float, float]:
        """Return (along-track distance from the start [m], cross-track error y_e [m])."""
        dn, de = north_m - self.start_n_m, east_m - self.start_e_m
        return dn * self.cos_t + de * self.sin_t, -dn * self.sin_t + de * self.cos_t


def wheel_over_radius(turn_rad: float, turn_radius_m: float) -> float:
    """Distance before a waypoint at which a turn of |turn_rad| on a circle of radius
    turn_radius_m must start so that the arc is tangent to both legs: R tan(|turn|/2)."""
    return turn_radius_m * math.tan(min(abs(turn_rad), math.radians(170.0)) / 2.0)


class Path:
    """A polyline of waypoints; legs[i] ends at waypoint i + 1.

    Args:
        waypoints: at least two points; the first is where the path starts.
        acceptance_radius_m: circle of acceptance of every waypoint without its own radius,
            and the least radius when sized by the turn.
        turn_radius_m: > 0 sizes each inner waypoint's circle as the wheel-over distance of
            its turn, max(acceptance_radius_m, R tan(|turn|/2)); 0 keeps one fixed circle.
    Raises:
        ValueError: fewer than two waypoints or a zero-length leg.
    """

    def __init__(self, waypoints: Sequence[Waypoint], acceptance_radius_m: float = 0.0,
                 turn_radius_m: float = 0.0) -> None:
        if len(waypoints) < 2:
            raise ValueError("a path needs at least two waypoints")
        self.waypoints = tuple(waypoints)
        self.legs = tuple(Leg.between(i, waypoints[i - 1], waypoints[i])
                          for i in range(1, len(waypoints)))
        for leg in self.legs:
            if leg.length_m < 1e-3:
                raise ValueError(f"waypoint {leg.index} repeats waypoint {leg.index - 1}")
        radii = [acceptance_radius_m]
        for i in range(1, len(waypoints)):
            own = waypoints[i].acceptance_m
            if own:
                radii.append(own)
            elif turn_radius_m > 0.0 and i < len(waypoints) - 1:
                turn = self.turn_angle_rad(i)
                radii.append(max(acceptance_radius_m, wheel_over_radius(turn, turn_radius_m)))
            else:
                radii.append(acceptance_radius_m)
        self.radii_m = tuple(radii)

    def turn_angle_rad(self, index: int) -> float:
        """Signed course change at waypoint `index` (positive = starboard turn); 0 at the ends."""
        if not 0 < index < len(self.waypoints) - 1:
            return 0.0
        d = self.legs[index].theta_rad - self.legs[index - 1].theta_rad
        return (d + math.pi) % (2.0 * math.pi) - math.pi

    def radius(self, index: int) -> float:
        """Circle of acceptance of waypoint `index` [m]."""
        return self.radii_m[index]

    def leg_to(self, index: int) -> Leg:
        """The leg that ends at waypoint `index` (1 .. len - 1)."""
        return self.legs[index - 1]

    @property
    def last_index(self) -> int:
        return len(self.waypoints) - 1


def passed_waypoint(leg: Leg, north_m: float, east_m: float, rule: SwitchRule,
                    radius_m: float) -> bool:
    """Has the ship reached the end of `leg` by the switching rule?

    Args:
        leg: the active leg. north_m, east_m: ship position [m].
        rule: "circle" = inside the circle of acceptance (wheel-over distance) around the
            waypoint; "normal_line" = passed the line through the waypoint normal to the leg;
            "either" = whichever comes first.
        radius_m: circle of acceptance radius [m].
    Returns:
        True when the next leg should become active.
    """
    dn, de = north_m - leg.end_n_m, east_m - leg.end_e_m
    if rule in ("circle", "either") and dn * dn + de * de <= radius_m * radius_m:
        return True
    if rule in ("normal_line", "either") and dn * leg.cos_t + de * leg.sin_t >= 0.0:
        return True
    return False
