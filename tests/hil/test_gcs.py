"""hil.gcs.GroundStation against the real MavlinkVehicle over loopback UDP.

The vehicle (with its real mode manager, mission and parameter stores) runs in a thread
that services it every millisecond on a monotonic clock; its link is a real pymavlink UDP
connection, wrapped to record (and, for one test, drop) what it receives, so the tests see
exactly what the client put on the wire.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, replace
from typing import Any, Callable

import pytest
from pymavlink import mavwp

from autopilot.clock import MonotonicClock
from autopilot.config import AutopilotConfig
from autopilot.control.path_controller import PathController, controller_config
from autopilot.geo import LocalFrame
from autopilot.links.mavlink import MavlinkConfig, MavlinkVehicle
from autopilot.links.mavlink.param_protocol import text_field
from autopilot.mavlink_wire import DIALECT_NAME, mavutil
from autopilot.mavlink_wire import dialect as M
from autopilot.mission import MissionStore
from autopilot.modes.auto import Auto
from autopilot.modes.base import ModeContext, ModesConfig
from autopilot.modes.goto import Guided, Rtl
from autopilot.modes.manager import ModeManager
from autopilot.modes.simple import Hold, Manual
from autopilot.params import ParamStore
from autopilot.types import NavState
from hil.gcs import (
    CommandRefused,
    GcsError,
    GroundStation,
    e7,
    home_item,
    item_for_upload,
    mission_item,
    upload_current_flag,
)
from hil.sitl.setup import free_port

pytestmark = pytest.mark.timeout(60)

HOME = (59.9, 10.7)
FRAME = LocalFrame(*HOME)
SYSID = 7                     # not 1: the client must learn it from the heartbeat


class RecordingLink:
    """The vehicle's end of a real UDP link; records what it receives, may drop some."""

    def __init__(self, conn: Any, drop: Callable[[Any], bool] | None) -> None:
        self._conn = conn
        self._drop = drop
        self.received: list[Any] = []
        self.dropped: list[Any] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._conn, name)

    def recv_msg(self) -> Any:
        while True:
            m = self._conn.recv_msg()
            if m is None or m.get_type() == "BAD_DATA":
                return m
            if self._drop is not None and self._drop(m):
                self.dropped.append(m)
                continue
            self.received.append(m)
            return m


@dataclass
class Rudder:
    command_rad: float = 0.0
    feedback_rad: float | None = None
    angle_max_rad: float = math.radians(35.0)
    healthy: bool = True


class FixedNav:
    """A position that is always fresh (None = no position)."""

    frame = FRAME

    def __init__(self) -> None:
        self.state: NavState | None = NavState(0.0, 10.0, -5.0, math.radians(30.0), 4.0,
                                               math.radians(32.0), 0.01)

    def latest(self, now_s: float) -> NavState | None:
        return None if self.state is None else replace(self.state, stamp_s=now_s)


def make_vehicle(url: str, mission: MissionStore, clock: MonotonicClock, nav: FixedNav,
                 connect: Callable[[str, int], Any], **mav_kw: Any) -> Any:
    """The real vehicle on one link (mode manager, stores) with our connection factory."""
    ctx = ModeContext(PathController(controller_config({})), mission, ModesConfig(), FRAME)
    manager = ModeManager(ctx, [Manual(ctx), Hold(ctx), Auto(ctx), Guided(ctx), Rtl(ctx)])
    params = ParamStore(AutopilotConfig())
    cfg = MavlinkConfig(sysid=SYSID, links=(url,), tlog=False, **mav_kw)
    return MavlinkVehicle(cfg, manager, mission, params, nav, Rudder(), clock, clock,
                          boot_s=clock.now(), connect=connect)


class Vehicle(threading.Thread):
    """The vehicle serviced every millisecond in a thread, sending to the client's port."""

    def __init__(self, gcs_port: int, drop: Callable[[Any], bool] | None = None, **mav_kw: Any) -> None:
        super().__init__(daemon=True)
        self.mission = MissionStore(None)
        self.mission.set_home(*HOME, 0.0)
        self.nav = FixedNav()
        self.link: RecordingLink | None = None
        self._drop = drop
        self.vehicle = make_vehicle(f"udpout:127.0.0.1:{gcs_port}", self.mission, MonotonicClock(), self.nav,
                                    self._connect, **mav_kw)
        self._halt = threading.Event()

    def _connect(self, url: str, sysid: int) -> RecordingLink:
        self.link = RecordingLink(mavutil.mavlink_connection(url, source_system=sysid, source_component=1,
                                                             dialect=DIALECT_NAME), self._drop)
        return self.link

    def run(self) -> None:
        while not self._halt.is_set():
            self.vehicle.service()
            time.sleep(0.001)

    def received(self, mtype: str) -> list[Any]:
        assert self.link is not None
        return [m for m in list(self.link.received) if m.get_type() == mtype]

    def stop(self) -> None:
        self._halt.set()
        self.join(2.0)
        self.vehicle.close()


@pytest.fixture
def pair():
    """(client, vehicle): the client listens, the vehicle's udpout link sends to it."""
    port = free_port()
    client = GroundStation(f"udpin:127.0.0.1:{port}")
    vehicles: list[Vehicle] = []

    def start(**kw: Any) -> tuple[GroundStation, Vehicle]:
        v = Vehicle(port, **kw)
        v.start()
        vehicles.append(v)
        client.wait_heartbeat(5.0)
        return client, v

    yield start
    client.close()
    for v in vehicles:
        v.stop()


def eventually(cond: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    """cond() within timeout_s of wall time (the vehicle thread works concurrently)."""
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            return False
        time.sleep(0.005)
    return True


def waypoints(n: int = 4) -> list[Any]:
    """Home + n NAV_WAYPOINTs 300 m apart going north, radius 25 m, NaN yaw, frame 3."""
    items = [home_item(*HOME)]
    for i in range(1, n + 1):
        lat, lon = FRAME.to_geodetic(300.0 * i, 50.0 * (i % 2))
        items.append(mission_item(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                  (0.0, 25.0, 0.0, math.nan), e7(lat), e7(lon), 5.0))
    return items


# -- pure parts ------------------------------------------------------------------------------

def test_current_flag_is_set_on_the_home_slot_only():
    assert [upload_current_flag(s) for s in range(4)] == [1, 0, 0, 0]
    wp = mission_item(16, 3, (0.0, 25.0, 0.0, math.nan), 599000000, 107000000, 5.0)
    wp.current = 1                                           # what the caller's object says is ignored
    out = [item_for_upload(it, seq, (7, 1)) for seq, it in enumerate([home_item(*HOME), wp, wp])]
    assert [(m.seq, m.current, m.target_system, m.target_component, m.mission_type) for m in out] == \
        [(0, 1, 7, 1, 0), (1, 0, 7, 1, 0), (2, 0, 7, 1, 0)]
    assert (out[0].command, out[0].frame, out[0].x, out[0].y) == (16, 0, 599000000, 107000000)
    assert out[1].param2 == 25.0 and math.isnan(out[1].param4)


def test_legacy_float_items_become_degE7_in_global_frames_only():
    legacy = M.MAVLink_mission_item_message(0, 0, 0, 3, 16, 0, 1, 0, 0, 0, 0, 59.12345678, 10.87654321, 2.0)
    local = M.MAVLink_mission_item_message(0, 0, 0, 2, 178, 0, 1, 1, 3.0, -1, 0, 0, 0, 0)
    a, b = item_for_upload(legacy, 1, (1, 1)), item_for_upload(local, 2, (1, 1))
    assert (a.get_type(), a.x, a.y) == ("MISSION_ITEM_INT", 591234568, 108765432)
    assert (b.x, b.y, b.param2) == (0, 0, 3.0)


# -- against the vehicle ---------------------------------------------------------------------

def test_heartbeat_teaches_the_vehicle_sysid(pair):
    client, _v = pair()
    assert client.target_sysid == SYSID
    hb = client.wait_heartbeat(3.0)
    assert (hb.type, hb.autopilot, hb.get_srcSystem()) == (M.MAV_TYPE_SURFACE_BOAT, 3, SYSID)


def test_upload_follows_the_rule_and_downloads_back_identical(pair):
    client, v = pair()
    items = waypoints(4)
    assert client.upload_mission(items) == M.MAV_MISSION_ACCEPTED
    sent = v.received("MISSION_ITEM_INT")                  # what arrived at the vehicle
    assert [(m.seq, m.current) for m in sent] == [(0, 1), (1, 0), (2, 0), (3, 0), (4, 0)]
    assert {(m.target_system, m.target_component, m.mission_type) for m in sent} == {(SYSID, 1, 0)}
    assert v.mission.count == 5 and v.mission.total == 4
    got = client.download_mission()
    assert [m.seq for m in got] == [0, 1, 2, 3, 4]
    for it, m in zip(items, got):
        assert (m.command, m.frame, m.x, m.y, m.z, m.autocontinue) == \
            (it.command, it.frame, it.x, it.y, it.z, it.autocontinue)
        assert m.param2 == it.param2 and (math.isnan(m.param4) == math.isnan(it.param4))
    assert [m.current for m in got] == [0, 1, 0, 0, 0]    # download marks the vehicle's current item
    assert eventually(lambda: [a.type for a in v.received("MISSION_ACK")] == [M.MAV_MISSION_ACCEPTED])
    assert client.stats.misaddressed == 0 and client.stats.count_resends == 0


def test_a_lost_mission_count_is_sent_again(pair):
    lost: list[int] = []

    def drop_first_count(m: Any) -> bool:
        if m.get_type() == "MISSION_COUNT" and not lost:
            lost.append(m.count)
            return True
        return False

    client, v = pair(drop=drop_first_count)
    t0 = time.monotonic()
    assert client.upload_mission(waypoints(2), count_timeout_s=0.3) == 0
    assert lost == [3] and client.stats.count_resends == 1
    assert time.monotonic() - t0 >= 0.3
    assert v.mission.count == 3


def test_upload_of_items_read_by_mavwp(pair, tmp_path):
    # a Mission Planner / MAVProxy file: float lat/lon, home on line 0 (current = 1)
    path = tmp_path / "m.waypoints"
    path.write_text("QGC WPL 110\n"
                    "0\t1\t0\t16\t0\t0\t0\t0\t59.9\t10.7\t0\t1\n"
                    "1\t0\t3\t16\t0\t30\t0\t0\t59.9031\t10.7012\t0\t1\n"
                    "2\t0\t3\t16\t0\t0\t0\t0\t59.9060\t10.7001\t0\t1\n")
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    client, _v = pair()
    assert client.upload_mission(loader.wpoints) == 0
    got = client.download_mission()
    assert [(m.x, m.y) for m in got[1:]] == [(599031000, 107012000), (599060000, 107001000)]
    assert got[1].param2 == 30.0


def test_interrupted_upload_keeps_the_old_mission(pair):
    client, v = pair(mission_item_timeout_s=0.05, mission_max_retries=3)
    first = waypoints(2)
    assert client.upload_mission(first) == 0
    assert client.upload_mission(waypoints(5), stop_at_seq=2) is None
    retries = 0
    end = time.monotonic() + 3.0
    ack = None
    while ack is None and time.monotonic() < end:
        m = client.recv(("MISSION_REQUEST_INT", "MISSION_ACK"), 0.5)
        if m is not None and m.get_type() == "MISSION_ACK":
            ack = m
        elif m is not None and m.seq == 2:
            retries += 1
    assert ack is not None and ack.type == M.MAV_MISSION_OPERATION_CANCELLED and retries == 3
    assert [(m.x, m.y) for m in client.download_mission()] == [(it.x, it.y) for it in first]


def test_mode_arm_disarm(pair):
    client, v = pair()
    client.set_mode("MANUAL")
    assert v.vehicle.manager.mode.number == 0
    client.set_mode(4)                                          # HOLD by number
    client.arm()
    hb = client.recv("HEARTBEAT", 3.0, lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None and hb.custom_mode == 4
    client.disarm()
    assert eventually(lambda: not v.vehicle.manager.armed)
    with pytest.raises(GcsError, match="not a Rover mode"):
        client.set_mode("WARP")
    with pytest.raises(CommandRefused) as err:
        client.set_mode(99)
    assert err.value.result == M.MAV_RESULT_UNSUPPORTED


def test_arm_without_position_is_refused_with_the_vehicles_reason(pair):
    client, v = pair()
    v.nav.state = None
    with pytest.raises(CommandRefused) as err:
        client.arm()
    assert err.value.result == M.MAV_RESULT_DENIED and "position" in str(err.value).lower()
    assert not v.vehicle.manager.armed
    client.arm(force=True)
    assert v.vehicle.manager.armed


def test_param_get_and_set_return_the_value_in_effect(pair):
    client, v = pair()
    default = controller_config({}).guidance.acceptance_radius_m
    assert client.param_get("WP_RADIUS") == pytest.approx(default)
    assert client.param_set("WP_RADIUS", 123.0) == pytest.approx(123.0)
    assert client.param_set("WP_RADIUS", -5.0) == pytest.approx(123.0)      # refused: old value stays
    assert client.param_set("GUID_PRED_N", 7, M.MAV_PARAM_TYPE_INT32) == 7.0
    assert v.vehicle.params.config.controller.guidance.prediction_steps == 7
    with pytest.raises(GcsError, match="NO_SUCH"):
        client.param_get("NO_SUCH", attempts=2, timeout_s=0.2)


def test_a_modes_own_param_change_is_applied_and_broadcast(pair):
    """AUTO_HEAVY's change (ModeContext.set_params) goes through the parameter store as a
    PARAM_SET would: the client sees PARAM_VALUE with the new values; a refused one is said."""
    client, v = pair()
    assert client.param_get("AUTO_HEAVY") == 0.0                   # warn: the default
    v.vehicle.manager.ctx.set_params((("GUID_PRED_N", 0.0), ("GUID_TRN_RSVF", 1.6),
                                      ("WP_RADIUS", -5.0)))
    names = {"GUID_PRED_N", "GUID_TRN_RSVF", "WP_RADIUS"}
    seen: dict[str, float] = {}
    end = time.monotonic() + 5.0
    while not names <= set(seen) and time.monotonic() < end:
        m = client.recv("PARAM_VALUE", 0.5)
        if m is not None:
            seen[text_field(m.param_id)] = m.param_value
    assert names <= set(seen), seen
    g = v.vehicle.params.config.controller.guidance
    assert seen["GUID_PRED_N"] == 0.0 and g.prediction_steps == 0
    assert seen["GUID_TRN_RSVF"] == pytest.approx(1.6) and g.turn_reserve_turn_factor == pytest.approx(1.6)
    assert g.acceptance_radius_m > 0.0 and seen["WP_RADIUS"] == pytest.approx(g.acceptance_radius_m)
    assert client.wait_until(lambda: "WP_RADIUS: value refused" in client.texts, 5.0)


def test_message_interval_sets_the_rate(pair):
    client, _v = pair()
    client.set_message_interval([M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_ATTITUDE], 20.0)
    client.drain()
    n, end = 0, time.monotonic() + 1.0
    while time.monotonic() < end:
        if client.recv("GLOBAL_POSITION_INT", end - time.monotonic()) is not None:
            n += 1
    assert 15 <= n <= 25, n                                     # default is 4 Hz
    with pytest.raises(CommandRefused):
        client.set_message_interval([99999], 10.0)


def test_misaddressed_mission_replies_are_ignored_and_counted():
    # a stand-in vehicle queues a request addressed to another GCS, then the final ACK
    port = free_port()
    client = GroundStation(f"udpin:127.0.0.1:{port}", heartbeats=False)
    fake = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1,
                                      dialect=DIALECT_NAME)
    try:
        fake.mav.heartbeat_send(M.MAV_TYPE_SURFACE_BOAT, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
        client.wait_heartbeat(3.0)
        fake.mav.mission_request_int_send(254, 190, 0, 0)
        fake.mav.mission_ack_send(255, 190, 0, 0)
        assert client.upload_mission([home_item(*HOME)]) == 0
        assert client.stats.misaddressed == 1
        assert fake.recv_match(type="MISSION_COUNT", blocking=True, timeout=1.0) is not None
        assert fake.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=0.3) is None
    finally:
        client.close()
        fake.close()


def test_no_heartbeat_and_no_vehicle_are_clear_errors():
    port = free_port()
    with GroundStation(f"udpin:127.0.0.1:{port}") as client:
        with pytest.raises(GcsError, match="vehicle unknown"):
            client.upload_mission([home_item(*HOME)])
        with pytest.raises(GcsError, match="no vehicle heartbeat"):
            client.wait_heartbeat(0.2)
