"""The local frame is exact or refuses (issue 9, defect 7; autopilot/geo.py)."""
from __future__ import annotations

import math

import pytest

from autopilot.configio import ConfigError
from autopilot.geo import EXACT_RANGE_M, LocalFrame, OutOfRange


@pytest.mark.parametrize("lat0, lon0", [(59.9, 10.7), (-22.9, -43.2), (0.5, 179.9), (80.0, -120.0)])
@pytest.mark.parametrize("dist_km", [0.001, 1.0, 50.0, 200.0, 499.0])
def test_round_trip_is_exact_within_the_range(lat0, lon0, dist_km):
    frame = LocalFrame(lat0, lon0, max_range_m=EXACT_RANGE_M)
    worst = 0.0
    for brg_deg in range(0, 360, 30):
        n = dist_km * 1000.0 * math.cos(math.radians(brg_deg))
        e = dist_km * 1000.0 * math.sin(math.radians(brg_deg))
        lat, lon = frame.to_geodetic(n, e)
        n2, e2 = frame.to_local(lat, lon)
        worst = max(worst, math.hypot(n2 - n, e2 - e))
    assert worst < 1e-4, worst


@pytest.mark.parametrize("dist_km", [1_400.0, 2_700.0, 6_600.0])
def test_far_points_are_refused_not_answered_inexactly(dist_km):
    # before: 0.4 m, 143 m and 191 km off on the round trip, without a word
    frame = LocalFrame(59.9, 10.7)
    lat = 59.9 + dist_km / 111.2                           # due north, about dist_km away
    if lat > 90.0:
        lat, lon = 59.9 - dist_km / 111.2, 10.7
    else:
        lon = 10.7
    with pytest.raises(OutOfRange, match="km from the origin"):
        frame.to_local(lat, lon)
    with pytest.raises(OutOfRange):
        frame.to_geodetic(dist_km * 1000.0, 0.0)


def test_the_configured_range_is_the_limit():
    frame = LocalFrame(59.9, 10.7, max_range_m=10_000.0)
    lat, lon = frame.to_geodetic(9_999.0, 0.0)
    assert frame.to_local(lat, lon)[0] == pytest.approx(9_999.0, abs=1e-6)
    with pytest.raises(OutOfRange):
        frame.to_geodetic(10_001.0, 0.0)
    far_lat, far_lon = LocalFrame(59.9, 10.7).to_geodetic(10_001.0, 0.0)
    with pytest.raises(OutOfRange):
        frame.to_local(far_lat, far_lon)
    assert frame.distance_m(far_lat, far_lon) == pytest.approx(10_001.0, abs=1e-3)


@pytest.mark.parametrize("lat, lon", [(math.nan, 10.0), (59.0, math.inf)])
def test_non_finite_points_are_refused(lat, lon):
    with pytest.raises(OutOfRange):
        LocalFrame(59.9, 10.7).to_local(lat, lon)


@pytest.mark.parametrize("max_range_m", [0.0, -1.0, EXACT_RANGE_M + 1.0, math.nan])
def test_a_range_beyond_exactness_is_a_config_error(max_range_m):
    with pytest.raises(ConfigError):
        LocalFrame(59.9, 10.7, max_range_m=max_range_m)
