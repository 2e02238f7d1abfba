"""What every nav source shares (autopilot/links/nav.py): the shared config fields, freshness,
the loss counter, and both sources judging staleness alike; the composed `nav:` section."""
from __future__ import annotations

import dataclasses
import math

import pynmea2
import pytest

from autopilot.mavlink_wire import dialect as M

from autopilot.clock import ManualClock
from autopilot.config import NavSection, config_from_mapping
from autopilot.configio import ConfigError
from autopilot.links.mavlink_nav import MavlinkNavConfig, MavlinkNavSource, MavlinkNavStats
from autopilot.links.nav import NavConfig, NavStats, ValidityEdge, is_fresh
from autopilot.links.nmea import NmeaConfig, NmeaNavSource, NmeaStats


def test_origin_both_or_neither_and_in_range():
    assert NavConfig().origin_frame() is None
    frame = NavConfig(origin_lat_deg=59.9, origin_lon_deg=10.7).origin_frame()
    assert frame is not None and (frame.lat0_deg, frame.lon0_deg) == (59.9, 10.7)
    with pytest.raises(ConfigError, match="both or neither"):
        NavConfig(origin_lat_deg=59.9)
    with pytest.raises(ConfigError, match="out of range"):
        NavConfig(origin_lat_deg=91.0, origin_lon_deg=0.0)
    with pytest.raises(ConfigError, match="stale_after_s"):
        MavlinkNavConfig(stale_after_s=0.0)


@pytest.mark.parametrize("stamp_s, now_s, max_age_s, fresh", [
    (None, 0.0, 1.0, False),            # no sample
    (10.0, 10.0, 1.0, True),
    (10.0, 11.0, 1.0, True),            # exactly the limit is still fresh
    (10.0, 11.001, 1.0, False),
    (10.0, 9.5, 1.0, True),             # stamped after "now" (another clock read): not stale
])
def test_is_fresh(stamp_s, now_s, max_age_s, fresh):
    assert is_fresh(stamp_s, now_s, max_age_s) is fresh


def test_validity_edge_counts_losses_only():
    edge = ValidityEdge()
    answers = [False, True, True, False, False, True, False, True]
    assert [edge.update(v) for v in answers] == [False, False, False, True, False, False, True, False]


def test_stats_share_the_base():
    for stats in (MavlinkNavStats(), NmeaStats()):
        assert isinstance(stats, NavStats)
        assert {f.name for f in dataclasses.fields(NavStats)} <= {f.name for f in dataclasses.fields(stats)}
    assert "unpaired" not in {f.name for f in dataclasses.fields(NmeaStats)}   # MAVLink's own


class FakeConn:
    """Hands parsed MAVLink messages to the source."""

    def __init__(self):
        self.queue = []
        self.tx = M.MAVLink(None, srcSystem=250, srcComponent=1)
        self.rx = M.MAVLink(None)

    def put(self, msg):
        self.queue.append(self.rx.parse_char(msg.pack(self.tx)))

    def recv_msg(self):
        return self.queue.pop(0) if self.queue else None

    def close(self):
        pass


class NoInput:
    """An NMEA transport with nothing to read (bytes are given with feed())."""

    restarts = failures = 0

    def read(self):
        return []

    def close(self):
        pass


def nmea(body: str) -> bytes:
    return f"${body}*{pynmea2.NMEASentence.checksum(body):02X}\r\n".encode()


def test_both_sources_go_stale_alike():
    """One sample at t = 10 s, max age 1 s: a NavState until 11 s, none after, one stale event."""
    clock = ManualClock(10.0)
    conn = FakeConn()
    mav = MavlinkNavSource(MavlinkNavConfig(origin_lat_deg=50.0, origin_lon_deg=-8.0, stale_after_s=1.0),
                           clock, conn=conn)
    conn.put(M.MAVLink_global_position_int_message(1000, 500000000, -80000000, 0, 0, 0, 0, 0, 9000))
    conn.put(M.MAVLink_attitude_message(1000, 0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0))
    mav.service()
    nm = NmeaNavSource(NavConfig(source="nmea", origin_lat_deg=50.0, origin_lon_deg=-8.0),
                       NmeaConfig(position_max_age_s=1.0, heading_max_age_s=1.0), clock, transport=NoInput())
    nm.feed(nmea("GPGGA,120000,5000.0000,N,00800.0000,W,1,08,1.0,0.0,M,0.0,M,,") + nmea("HEHDT,90.0,T"))
    for src in (mav, nm):
        nav = src.latest(11.0)
        assert nav is not None and nav.stamp_s == 10.0
        assert (nav.north_m, nav.east_m) == pytest.approx((0.0, 0.0), abs=1e-6)
        assert math.degrees(nav.heading_rad) == pytest.approx(90.0)
        assert src.frame is not None and src.frame.lat0_deg == 50.0
        assert src.latest(11.01) is None and src.latest(12.0) is None
        assert src.stats.stale_events == 1
        src.close()


def test_nav_section_composes_shared_mavlink_and_nmea_fields():
    cfg = config_from_mapping({"nav": {"source": "mavlink", "url": "udpin:127.0.0.1:14660", "clock": "sim",
                                       "stale_after_s": 2.0, "source_sysid": 250,
                                       "nmea": {"baud": 38400}}})
    nav = cfg.nav
    assert isinstance(nav, NavSection) and isinstance(nav, MavlinkNavConfig) and isinstance(nav, NavConfig)
    assert (nav.clock, nav.stale_after_s, nav.source_sysid, nav.nmea.baud) == ("sim", 2.0, 250, 38400)
    assert NavSection().nmea == NmeaConfig()
    with pytest.raises(ConfigError, match=r"nav\.stale_afterr_s: unknown key"):
        config_from_mapping({"nav": {"stale_afterr_s": 1.0}})
    with pytest.raises(ConfigError, match="not one of"):
        config_from_mapping({"nav": {"source": "gpsd"}})
