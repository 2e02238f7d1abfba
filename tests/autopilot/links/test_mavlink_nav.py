"""MAVLink nav input: pairing, geodetic conversion, stamps, stale/invalid detection."""
from __future__ import annotations

import math

import pytest

from autopilot.mavlink_wire import dialect as M

from autopilot.clock import ManualClock, SimFollowerClock
from autopilot.geo import LocalFrame
from autopilot.links.mavlink_nav import MavlinkNavConfig, MavlinkNavSource


class FakeConn:
    """Feeds parsed messages (with real headers) to the nav source."""

    def __init__(self):
        self.queue = []
        self.tx = M.MAVLink(None, srcSystem=250, srcComponent=1)
        self.rx = M.MAVLink(None)
        self.rx.robust_parsing = True       # as mavutil connections do: garbage -> BAD_DATA

    def put(self, msg, src=250):
        self.tx.srcSystem = src
        m = self.rx.parse_char(msg.pack(self.tx))
        assert m is not None
        self.queue.append(m)

    def put_bytes(self, data):
        m = self.rx.parse_char(data)
        if m is not None:
            self.queue.append(m)

    def recv_msg(self):
        return self.queue.pop(0) if self.queue else None

    def close(self):
        pass


def gpi(t_ms, lat, lon, vn=0.0, ve=0.0, hdg=0):
    return M.MAVLink_global_position_int_message(t_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), 0, 0,
                                                 int(vn * 100), int(ve * 100), 0, hdg)


def att(t_ms, yaw, rate=0.0):
    return M.MAVLink_attitude_message(t_ms, 0.0, 0.0, yaw, 0.0, 0.0, rate)


def make(clock=None, observe=None, **kw):
    conn = FakeConn()
    cfg = MavlinkNavConfig(origin_lat_deg=59.9, origin_lon_deg=10.7, **kw)
    return MavlinkNavSource(cfg, clock or ManualClock(5.0), observe, own_sysid=1, conn=conn), conn


def test_pair_converts_and_stamps():
    clock = ManualClock(5.0)
    src, conn = make(clock)
    north, east = 1500.0, -800.0
    lat, lon = LocalFrame(59.9, 10.7).to_geodetic(north, east)
    conn.put(gpi(1000, lat, lon, vn=3.0, ve=4.0))
    src.service()
    assert src.latest(5.0) is None                       # half a sample is no sample
    conn.put(att(1000, 0.5, 0.01))
    src.service()
    nav = src.latest(5.0)
    assert nav is not None and nav.stamp_s == 5.0
    assert nav.north_m == pytest.approx(north, abs=0.02) and nav.east_m == pytest.approx(east, abs=0.02)
    assert nav.sog_mps == pytest.approx(5.0) and nav.cog_rad == pytest.approx(math.atan2(4, 3))
    assert nav.heading_rad == 0.5 and nav.yaw_rate_rad_s == pytest.approx(0.01)
    assert src.stats.accepted == 1


def test_geodetic_accuracy_over_20_km():
    f = LocalFrame(59.9, 10.7)
    for n, e in [(20_000.0, 0.0), (0.0, 20_000.0), (-14_000.0, 14_000.0)]:
        lat, lon = f.to_geodetic(n, e)
        n2, e2 = f.to_local(lat, lon)
        assert n2 == pytest.approx(n, abs=1e-3) and e2 == pytest.approx(e, abs=1e-3)


def test_stale_and_invalid_are_detected_and_counted():
    clock = ManualClock(0.0)
    src, conn = make(clock, stale_after_s=1.0)
    conn.put(gpi(0, 59.9, 10.7))
    conn.put(att(0, 0.0))
    conn.put(gpi(100, 0.0, 0.0))                         # (0, 0): unset fix
    conn.put(att(100, float("nan")))
    conn.put_bytes(b"\xfd\x05\x00\x00garbage-bytes-here")
    conn.put(gpi(100, 59.9, 10.7), src=1)                 # our own sysid: ignored
    src.service()
    assert src.stats.rejected == 2 and src.stats.ignored == 1 and src.stats.bad_data >= 1
    assert src.latest(0.5) is not None
    assert src.latest(1.5) is None and src.stats.stale_events == 1


def test_unaligned_halves_do_not_pair_and_sim_clock_follows():
    sim = SimFollowerClock()
    src, conn = make(sim, sim.observe, max_skew_s=0.05)
    conn.put(gpi(1000, 59.9, 10.7))
    conn.put(att(1500, 0.0))
    src.service()
    assert src.stats.accepted == 0
    conn.put(gpi(1500, 59.9, 10.7))
    src.service()
    nav = src.latest(sim.now())
    assert nav is not None and sim.now() == pytest.approx(1.5) and nav.stamp_s == pytest.approx(1.5)
    conn.put(gpi(1400, 59.9, 10.7))                       # time going back
    conn.put(att(1400, 0.0))
    src.service()
    assert src.stats.out_of_order == 1 and src.stats.accepted == 1


# --- plausibility gates and liveness (issue 9, defects 1, 5 and 7) -----------------------------
def test_impossible_values_are_rejected_by_reason():
    clock = ManualClock(0.0)
    src, conn = make(clock, max_speed_mps=20.0, max_yaw_rate_deg_s=30.0)
    f = LocalFrame(59.9, 10.7)
    conn.put(gpi(0, 59.9, 10.7, vn=300.0))                      # 300 m/s over ground
    conn.put(att(0, 0.0))
    conn.put(gpi(100, 59.9, 10.7))
    conn.put(att(100, 0.0, rate=1e30))                           # finite, absurd rate of turn
    conn.put(gpi(200, 59.9, 10.7, hdg=40000))                    # hdg beyond 359.99 deg
    far = LocalFrame(59.9, 10.7, max_range_m=500_000.0).to_geodetic(300_000.0, 0.0)
    conn.put(gpi(300, *far))                                     # beyond nav.max_range_m
    conn.put(att(300, 0.0))
    src.service()
    assert src.stats.rejected_by == {"speed": 1, "yaw rate": 1, "GLOBAL_POSITION_INT invalid": 1,
                                     "range": 1}
    assert src.stats.rejected == 4 and src.stats.accepted == 0 and src.latest(0.0) is None
    near = f.to_geodetic(10.0, 0.0)
    conn.put(gpi(400, *near))
    conn.put(att(400, 0.0))
    src.service()
    assert src.latest(0.0) is not None and src.frame.lat0_deg == 59.9


def test_a_position_jump_is_rejected_and_reached_later():
    clock = ManualClock(0.0)
    src, conn = make(clock, max_speed_mps=10.0, jump_margin_m=20.0)
    f = LocalFrame(59.9, 10.7)
    conn.put(gpi(0, 59.9, 10.7))
    conn.put(att(0, 0.0))
    src.service()
    clock.advance(0.1)
    conn.put(gpi(100, *f.to_geodetic(5_000.0, 0.0)))             # 5 km in 0.1 s
    conn.put(att(100, 0.0))
    src.service()
    assert src.stats.rejected_by == {"jump": 1}
    assert src.latest(clock.now()).north_m == pytest.approx(0.0, abs=1e-6)


def test_a_time_jump_is_rejected_so_the_sim_clock_is_not_carried_away():
    sim = SimFollowerClock()
    src, conn = make(sim, sim.observe)
    conn.put(gpi(1000, 59.9, 10.7))
    conn.put(att(1000, 0.0))
    conn.put(gpi(4_000_000_000, 59.9, 10.7))                     # 46 days ahead
    conn.put(att(4_000_000_000, 0.0))
    conn.put(gpi(1100, 59.9, 10.7))
    conn.put(att(1100, 0.0))
    src.service()
    assert src.stats.rejected_by == {"time jump": 1}
    assert sim.now() == pytest.approx(1.1) and src.stats.accepted == 2


def test_a_dead_simulator_shows_on_the_wall_clock():
    # with nav.clock: sim, simulator time stops when the simulator dies: position stayed "current"
    sim, wall = SimFollowerClock(), ManualClock(100.0)
    conn = FakeConn()
    cfg = MavlinkNavConfig(origin_lat_deg=59.9, origin_lon_deg=10.7, stale_after_s=1.0)
    src = MavlinkNavSource(cfg, sim, sim.observe, own_sysid=1, conn=conn, wall_clock=wall)
    conn.put(gpi(5000, 59.9, 10.7))
    conn.put(att(5000, 0.0))
    src.service()
    assert src.latest(sim.now()) is not None
    wall.advance(0.9)
    assert src.latest(sim.now()) is not None
    wall.advance(0.2)                                 # 1.1 s of silence in real time
    assert sim.now() == pytest.approx(5.0)            # simulator time has not moved
    assert src.latest(sim.now()) is None and src.stats.stale_events == 1
    conn.put(gpi(5100, 59.9, 10.7))
    conn.put(att(5100, 0.0))
    src.service()
    assert src.latest(sim.now()) is not None


def test_fix_of_is_the_received_fix_of_the_newest_sample_only():
    """Telemetry's lat/lon of a NavState: the fix it was made from (the frame's inverse would
    find the same point), and None for any other NavState."""
    src, conn = make()
    f = LocalFrame(59.9, 10.7)
    lat, lon = f.to_geodetic(1234.5, -678.9)
    conn.put(gpi(1000, lat, lon))
    conn.put(att(1000, 0.2))
    src.service()
    first = src.latest(5.0)
    assert first is not None and src.fix_of(first) == (round(lat * 1e7) * 1e-7, round(lon * 1e7) * 1e-7)
    back = f.to_geodetic(first.north_m, first.east_m)
    assert src.fix_of(first) == pytest.approx(back, abs=1e-9)
    lat2, lon2 = f.to_geodetic(1240.0, -670.0)
    conn.put(gpi(1100, lat2, lon2))
    conn.put(att(1100, 0.2))
    src.service()
    assert src.fix_of(first) is None and src.fix_of(src.latest(5.0)) is not None
