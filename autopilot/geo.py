"""Geodetic <-> local north/east conversion about the mission origin (WGS-84, pymap3d).

The local frame of `autopilot.types` is the tangent plane (NED) at the origin; we keep
north and east and drop down. pymap3d does the ellipsoidal conversion, so there is
no flat-earth error: a point 20 km away is placed to millimetres on the tangent plane
(it lies ~31 m below it, which a boat ignores).

The frame is exact or refuses: the round trip geodetic -> local -> geodetic is exact to
micrometres within 500 km of the origin (2 cm at 1,000 km, 0.5 m at 1,400 km, 175 m at
2,700 km: the tangent plane folds over the globe), so both directions refuse points
farther than `max_range_m` (default 200 km, at most `EXACT_RANGE_M`) with an
`OutOfRange` error instead of answering inexactly (docs/reliability.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import pymap3d

from autopilot.configio import ConfigError

EXACT_RANGE_M = 500_000.0        # round trip within 1e-4 m up to here (tests/autopilot/test_geo.py)
DEFAULT_RANGE_M = 200_000.0


class OutOfRange(ValueError):
    """A point is farther from the local frame's origin than the frame's max_range_m."""


@dataclass(frozen=True)
class LocalFrame:
    """Tangent-plane frame at an origin given in degrees (altitude ignored, 0 m).

    Args:
        lat0_deg, lon0_deg: the origin [deg].
        max_range_m: points farther from the origin are refused [m], (0, EXACT_RANGE_M].
    Raises:
        ConfigError: origin or range out of bounds.
    """

    lat0_deg: float
    lon0_deg: float
    max_range_m: float = DEFAULT_RANGE_M

    def __post_init__(self) -> None:
        if not (-90.0 <= self.lat0_deg <= 90.0 and -180.0 <= self.lon0_deg <= 180.0):
            raise ConfigError(f"origin ({self.lat0_deg}, {self.lon0_deg}): out of range")
        if not 0.0 < self.max_range_m <= EXACT_RANGE_M:
            raise ConfigError(f"max_range_m={self.max_range_m}: expected (0, {EXACT_RANGE_M:.0f}] m "
                              "(beyond it the local frame is not exact)")

    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Geodetic [deg] -> (north_m, east_m) about the origin.

        Raises:
            OutOfRange: not finite, or farther than max_range_m from the origin.
        """
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
            raise OutOfRange(f"position ({lat_deg}, {lon_deg}) is not finite")
        n, e, _d = pymap3d.geodetic2ned(lat_deg, lon_deg, 0.0, self.lat0_deg, self.lon0_deg, 0.0)
        n, e = float(n), float(e)
        if not math.hypot(n, e) <= self.max_range_m:     # NaN too
            raise OutOfRange(self._beyond(lat_deg, lon_deg, math.hypot(n, e)))
        return n, e

    def to_geodetic(self, north_m: float, east_m: float) -> tuple[float, float]:
        """(north_m, east_m) -> geodetic (lat_deg, lon_deg) of the ellipsoid point with these n/e.

        Exact inverse of to_local: the tangent-plane point is moved along the local
        vertical (which keeps n/e) until it lies on the ellipsoid (h = 0).

        Raises:
            OutOfRange: not finite, or farther than max_range_m from the origin.
        """
        dist = math.hypot(north_m, east_m)
        if not dist <= self.max_range_m:
            raise OutOfRange(f"local point ({north_m}, {east_m}) m is {dist / 1000.0:.0f} km from the "
                             f"origin: beyond max_range_m={self.max_range_m:.0f}")
        down = 0.0
        for _ in range(6):
            lat, lon, h = pymap3d.ned2geodetic(north_m, east_m, down, self.lat0_deg, self.lon0_deg, 0.0)
            if abs(h) < 1e-4:
                break
            down += float(h)
        return float(lat), float(lon)

    def distance_m(self, lat_deg: float, lon_deg: float) -> float:
        """Tangent-plane distance [m] of a geodetic point from the origin (no range check; inf if not finite)."""
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
            return math.inf
        n, e, _d = pymap3d.geodetic2ned(lat_deg, lon_deg, 0.0, self.lat0_deg, self.lon0_deg, 0.0)
        return math.hypot(float(n), float(e))

    def _beyond(self, lat_deg: float, lon_deg: float, dist_m: float) -> str:
        return (f"position ({lat_deg:.5f}, {lon_deg:.5f}) is {dist_m / 1000.0:.0f} km from the origin "
                f"({self.lat0_deg:.5f}, {self.lon0_deg:.5f}): beyond max_range_m={self.max_range_m:.0f}")


def valid_lat_lon(lat_deg: float, lon_deg: float) -> bool:
    """True for finite coordinates in range and not the (0, 0) 'unset' position."""
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
        return False
    if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
        return False
    return not (lat_deg == 0.0 and lon_deg == 0.0)
