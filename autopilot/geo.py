"""Geodetic <-> local north/east conversion about the mission origin (WGS-84, pymap3d).

The local frame of `autopilot.types` is the tangent plane (NED) at the origin; we keep
north and east and drop down. pymap3d does the ellipsoidal conversion, so there is
no flat-earth error: a point 20 km away is placed to millimetres on the tangent plane
(it lies ~31 m below it, which a boat ignores).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import pymap3d

from autopilot.configio import ConfigError


@dataclass(frozen=True)
class LocalFrame:
    """Tangent-plane frame at an origin given in degrees (altitude ignored, 0 m)."""

    lat0_deg: float
    lon0_deg: float

    def __post_init__(self) -> None:
        if not (-90.0 <= self.lat0_deg <= 90.0 and -180.0 <= self.lon0_deg <= 180.0):
            raise ConfigError(f"origin ({self.lat0_deg}, {self.lon0_deg}): out of range")

    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Geodetic [deg] -> (north_m, east_m) about the origin."""
        n, e, _d = pymap3d.geodetic2ned(lat_deg, lon_deg, 0.0, self.lat0_deg, self.lon0_deg, 0.0)
        return float(n), float(e)

    def to_geodetic(self, north_m: float, east_m: float) -> tuple[float, float]:
        """(north_m, east_m) -> geodetic (lat_deg, lon_deg) of the ellipsoid point with these n/e.

        Exact inverse of to_local: the tangent-plane point is moved along the local
        vertical (which keeps n/e) until it lies on the ellipsoid (h = 0).
        """
        down = 0.0
        for _ in range(4):
            lat, lon, h = pymap3d.ned2geodetic(north_m, east_m, down, self.lat0_deg, self.lon0_deg, 0.0)
            if abs(h) < 1e-4:
                break
            down += float(h)
        return float(lat), float(lon)


def valid_lat_lon(lat_deg: float, lon_deg: float) -> bool:
    """True for finite coordinates in range and not the (0, 0) 'unset' position."""
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
        return False
    if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
        return False
    return not (lat_deg == 0.0 and lon_deg == 0.0)
