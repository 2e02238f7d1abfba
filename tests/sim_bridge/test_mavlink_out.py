"""The simulator's MAVLink sensor output: what the autopilot's nav input reads back."""
from __future__ import annotations

import math

import pytest

from autopilot.clock import ManualClock
from autopilot.geo import LocalFrame
from autopilot.links.mavlink_nav import combine, parse_attitude, parse_global_position_int
from autopilot.types import NavState
from sim_bridge.mavlink_out import NAV_COMPID, NAV_SYSID, mavlink2, nav_messages, time_boot_ms

FRAME = LocalFrame(38.60, 121.90)


def _wire_round_trip(msgs):
    """Pack with the simulator's ids and parse as the autopilot would."""
    mav = mavlink2.MAVLink(None, srcSystem=NAV_SYSID, srcComponent=NAV_COMPID)
    out = []
    for m in msgs:
        buf = m.pack(mav)
        out.append(mav.decode(bytearray(buf)))
    return out


@pytest.mark.parametrize("north_m, east_m, heading_deg, sog, cog_deg, r_deg_s", [
    (0.0, 100.0, 0.0, 7.2, 5.0, 0.0),
    (19000.0, 5000.0, 90.0, 7.9, 92.5, -0.3),
    (-3000.0, -2000.0, -135.0, 0.05, 170.0, 1.2),
])
def test_autopilot_reads_back_the_sample(north_m, east_m, heading_deg, sog, cog_deg, r_deg_s):
    nav = NavState(123.4, north_m, east_m, math.radians(heading_deg), sog, math.radians(cog_deg),
                   yaw_rate_rad_s=math.radians(r_deg_s))
    gpi, att = _wire_round_trip(nav_messages(nav, FRAME))
    assert gpi.get_srcSystem() == NAV_SYSID
    assert gpi.time_boot_ms == att.time_boot_ms == 123400
    pos, a = parse_global_position_int(gpi), parse_attitude(att)
    got = combine(pos, a, FRAME, ManualClock(5.0).now())
    # lat/lon 1e-7 deg is about 1.1 cm north and 0.9 cm east here
    assert got.north_m == pytest.approx(north_m, abs=0.012)
    assert got.east_m == pytest.approx(east_m, abs=0.012)
    assert got.heading_rad == pytest.approx(math.radians(heading_deg), abs=1e-6)
    assert got.yaw_rate_rad_s == pytest.approx(math.radians(r_deg_s), abs=1e-7)
    assert got.sog_mps == pytest.approx(sog, abs=0.008)          # vx, vy in cm/s
    if sog > 1e-3 + 0.01:
        assert got.cog_rad == pytest.approx(math.radians(cog_deg), abs=0.01 / sog)


@pytest.mark.parametrize("t_s, ms", [(0.0, 0), (0.1, 100), (3041.3, 3041300), (0.0004, 0), (0.0006, 1)])
def test_time_boot_ms_is_simulator_time(t_s, ms):
    assert time_boot_ms(t_s) == ms
