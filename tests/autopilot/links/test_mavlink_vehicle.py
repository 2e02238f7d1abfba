"""MavlinkVehicle in-process: real MAVLink 2 bytes both ways, time from ManualClocks.

The links are in-memory byte pipes (the vehicle packs with its own pymavlink encoder,
the test's GCS parses the bytes, and the reverse), so every exchange is deterministic
and a minute of link time costs milliseconds. One test uses a real loopback UDP pair
through the vehicle's own connection factory.
"""
from __future__ import annotations

import math
import socket
from collections import deque
from dataclasses import dataclass

import pytest

from autopilot.mavlink_wire import mavutil
from autopilot.mavlink_wire import dialect as M

from autopilot.clock import ManualClock
from autopilot.config import AutopilotConfig
from autopilot.control.path_controller import PathController, controller_config
from autopilot.geo import LocalFrame
from autopilot.links.mavlink_vehicle import (CAPABILITIES, DEFAULT_RATES_HZ, MavlinkConfig,
                                             MavlinkVehicle)
from autopilot.mission import MissionItem, MissionStore
from autopilot.modes.auto import Auto
from autopilot.modes.base import AUTO, GUIDED, HOLD, MANUAL, RTL, ModeContext, ModesConfig
from autopilot.modes.goto import Guided, Rtl
from autopilot.modes.manager import ModeManager
from autopilot.modes.simple import Hold, Manual
from autopilot.params import ParamStore
from autopilot.types import NavState

HOME = (59.9, 10.7)
FRAME = LocalFrame(*HOME)
T0_S = 1000.0
TICK_S = 2.0 ** -7          # exact in binary: schedules land on exact multiples, counts are exact
GCS = (255, 190)


class _Sink:
    """File-like end of a pipe for pymavlink's encoder."""

    def __init__(self, out: bytearray) -> None:
        self._out = out

    def write(self, buf: bytes) -> None:
        self._out.extend(buf)


class VehicleEnd:
    """What the vehicle sees as a pymavlink connection: `.mav`, `recv_msg()`, `close()`."""

    def __init__(self, sysid: int, inbound: bytearray, outbound: bytearray) -> None:
        self.mav = M.MAVLink(_Sink(outbound), srcSystem=sysid, srcComponent=1)
        self._parser = M.MAVLink(None)
        self._parser.robust_parsing = True
        self._inbound = inbound
        self._queue: deque = deque()
        self.closed = False

    def recv_msg(self):
        if self._inbound:
            data = bytes(self._inbound)
            self._inbound.clear()
            self._queue.extend(self._parser.parse_buffer(data) or [])
        return self._queue.popleft() if self._queue else None

    def close(self) -> None:
        self.closed = True


class Pipe:
    """One link: the vehicle's end and a GCS (sysid/compid) on the other end."""

    def __init__(self, sysid: int = GCS[0], compid: int = GCS[1]) -> None:
        self.to_vehicle = bytearray()
        self.to_gcs = bytearray()
        self.gcs = M.MAVLink(_Sink(self.to_vehicle), srcSystem=sysid, srcComponent=compid)
        self._parser = M.MAVLink(None)
        self._parser.robust_parsing = True
        self.end: VehicleEnd | None = None

    def connect(self, vehicle_sysid: int) -> VehicleEnd:
        self.end = VehicleEnd(vehicle_sysid, self.to_vehicle, self.to_gcs)
        return self.end

    def received(self) -> list:
        """Everything the vehicle sent since the last call, decoded."""
        data = bytes(self.to_gcs)
        self.to_gcs.clear()
        return [m for m in (self._parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


@dataclass
class Rudder:
    command_rad: float = 0.0
    feedback_rad: float | None = None
    angle_max_rad: float = math.radians(35.0)
    healthy: bool = True


class NavStub:
    """A fixed position in FRAME (None = no position)."""

    def __init__(self) -> None:
        self.frame: LocalFrame | None = FRAME
        self.state: NavState | None = NavState(T0_S, 10.0, -5.0, math.radians(30.0), 4.0,
                                               math.radians(32.0), 0.01)

    def latest(self, now_s: float) -> NavState | None:
        return self.state


def waypoint(north_m: float, east_m: float, radius_m: float = 20.0) -> MissionItem:
    lat, lon = FRAME.to_geodetic(north_m, east_m)
    return MissionItem(16, 3, 0.0, radius_m, 0.0, math.nan, int(round(lat * 1e7)), int(round(lon * 1e7)),
                       5.0, 1)


class Bench:
    """A vehicle with its real mode manager, mission and parameter stores on n pipes."""

    def __init__(self, n_links: int = 1, home: bool = True, mission: bool = True, **mav_kw) -> None:
        self.clock = ManualClock(T0_S)              # link clock: heartbeats, retries, schedules
        self.control_clock = ManualClock(T0_S)
        self.pipes = [Pipe() for _ in range(n_links)]
        cfg = AutopilotConfig()
        self.params = ParamStore(cfg)
        self.mission = MissionStore(None)
        if mission:
            self.mission.replace((waypoint(0, 0), waypoint(500, 0), waypoint(500, 500), waypoint(0, 500)))
        if home:
            self.mission.set_home(*HOME, 0.0)
        ctx = ModeContext(PathController(controller_config({})), self.mission, ModesConfig(), FRAME)
        self.ctx = ctx
        self.manager = ModeManager(ctx, [Manual(ctx), Hold(ctx), Auto(ctx), Guided(ctx), Rtl(ctx)])
        self.nav = NavStub()
        self.rudder = Rudder()
        links = tuple(f"pipe:{i}" for i in range(n_links))
        self.vehicle = MavlinkVehicle(MavlinkConfig(links=links, **mav_kw), self.manager, ctx, self.mission,
                                      self.params, self.nav, self.rudder, self.clock, self.control_clock,
                                      boot_s=T0_S, connect=self._connect)

    def _connect(self, url: str, sysid: int) -> VehicleEnd:
        return self.pipes[int(url.split(":")[1])].connect(sysid)

    @property
    def gcs(self):
        return self.pipes[0].gcs

    def service(self, link: int = 0) -> list:
        """One vehicle service(); returns what it sent on that link."""
        self.vehicle.service()
        return self.pipes[link].received()

    def run(self, seconds: float, link: int = 0) -> list[tuple[float, object]]:
        """Service every TICK_S for `seconds` of link time; (time, message) received."""
        out = []
        for _ in range(int(round(seconds / TICK_S))):
            now = self.clock.now()
            out += [(now, m) for m in self.service(link)]
            self.clock.advance(TICK_S)
            self.control_clock.advance(TICK_S)
        return out


def of_type(msgs, mtype: str) -> list:
    return [m for m in msgs if m.get_type() == mtype]


def timed(msgs, mtype: str) -> list[float]:
    return [t for t, m in msgs if m.get_type() == mtype]


@pytest.fixture
def bench() -> Bench:
    return Bench()


# ------------------------------------------------------------------ commands
DOCUMENTED_COMMANDS = {400, 176, 300, 224, 512, 511, 510, 520, 410, 20, 192, 193, 179, 178}

# (command, params, expected MAV_RESULT, message that must follow the ACK or None)
COMMAND_CASES = [
    (400, (1,), 0, None),                               # arm (position known)
    (400, (0,), 0, None),                               # disarm
    (400, (7,), 2, None),                               # neither
    (176, (1, MANUAL), 0, None),
    (176, (0, MANUAL), 2, None),                        # no custom-mode flag
    (176, (1, 99), 3, None),                            # no such mode
    (300, (), 0, None),                                 # MISSION_START -> AUTO
    (300, (9,), 2, None),                               # first item does not exist
    (224, (2,), 0, "MISSION_CURRENT"),
    (224, (50,), 2, None),
    (512, (148,), 0, "AUTOPILOT_VERSION"),
    (512, (242,), 0, "HOME_POSITION"),
    (512, (0,), 0, "HEARTBEAT"),
    (512, (99999,), 3, None),
    (512, (math.nan,), 3, None),                        # NaN is never int()ed
    (511, (30, 50_000), 0, None),
    (511, (99999, 50_000), 3, None),
    (510, (30,), 0, "MESSAGE_INTERVAL"),
    (510, (99999,), 3, None),
    (520, (1,), 0, "AUTOPILOT_VERSION"),
    (410, (), 0, "HOME_POSITION"),
    (20, (), 0, None),                                  # RTL (home and position known)
    (192, (-1, 1, 0, 0, 59.91, 10.71), 0, None),        # DO_REPOSITION with change-mode bit
    (192, (-1, 0, 0, 0, 59.91, 10.71), 2, None),        # outside GUIDED, no change-mode bit
    (192, (-1, 1, 0, 0, 0.0, 0.0), 2, None),            # (0, 0) is not a position
    (193, (0,), 0, None),                               # pause -> HOLD
    (179, (1,), 0, "HOME_POSITION"),                    # home = here
    (179, (0, 0, 0, 0, 95.0, 10.0), 2, None),           # latitude out of range
    (178, (1, 3.0), 0, None),
    (178, (1, -5.0), 2, None),
    (31999, (), 3, None),                               # unknown
]


def test_dispatch_table_is_the_documented_set(bench):
    assert set(bench.vehicle._commands) == DOCUMENTED_COMMANDS


@pytest.mark.parametrize("command, params, result, follow", COMMAND_CASES)
def test_every_command_gets_exactly_one_ack_addressed_to_sender(bench, command, params, result, follow):
    p = list(params) + [0.0] * (7 - len(params))
    bench.gcs.command_long_send(1, 1, command, 0, *p)
    msgs = bench.service()
    acks = of_type(msgs, "COMMAND_ACK")
    assert [(a.command, a.result, a.target_system, a.target_component) for a in acks] == \
        [(command, result, *GCS)]
    if follow is not None:
        types = [m.get_type() for m in msgs]
        assert follow in types[types.index("COMMAND_ACK") + 1:], types     # after the ACK
    assert bench.vehicle.links[0].stats.commands == 1
    assert bench.vehicle.links[0].stats.commands_unsupported == (1 if command == 31999 else 0)


@pytest.mark.parametrize("command, params, result, follow", COMMAND_CASES)
def test_command_int_is_answered_like_command_long(bench, command, params, result, follow):
    p = list(params) + [0.0] * (7 - len(params))
    x, y = int(round(p[4] * 1e7)), int(round(p[5] * 1e7))
    if command not in (192, 179):                # only these carry a position in x/y
        x, y = int(p[4]) if math.isfinite(p[4]) else 0, int(p[5])
    bench.gcs.command_int_send(1, 1, 6, command, 0, 0, *p[:4], x, y, p[6])
    acks = of_type(bench.service(), "COMMAND_ACK")
    assert [(a.command, a.result, a.target_system, a.target_component) for a in acks] == \
        [(command, result, *GCS)]


def test_command_int_reposition_in_a_local_frame_is_unsupported_frame(bench):
    bench.gcs.command_int_send(1, 1, M.MAV_FRAME_LOCAL_NED, 192, 0, 0, -1, 1, 0, 0, 100, 200, 0)
    (ack,) = of_type(bench.service(), "COMMAND_ACK")
    assert (ack.command, ack.result) == (192, 9)
    assert bench.manager.mode.number == HOLD


def test_retransmission_is_answered_from_cache_not_executed_again(bench):
    bench.gcs.command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
    assert [a.result for a in of_type(bench.service(), "COMMAND_ACK")] == [0]
    changes = bench.manager.mode_changes
    bench.manager.set_mode(HOLD, bench.nav.state)            # someone else switched meanwhile
    bench.gcs.command_long_send(1, 1, 176, 1, 1, MANUAL, 0, 0, 0, 0, 0)   # confirmation 1: a resend
    assert [a.result for a in of_type(bench.service(), "COMMAND_ACK")] == [0]
    assert bench.manager.mode.number == HOLD and bench.manager.mode_changes == changes + 1


def test_commands_for_other_systems_or_components_are_not_answered(bench):
    bench.gcs.command_long_send(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    bench.gcs.command_long_send(1, 154, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert of_type(bench.service(), "COMMAND_ACK") == []
    assert bench.vehicle.links[0].stats.not_for_us == 2 and not bench.manager.armed
    bench.gcs.command_long_send(0, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0)      # broadcast: for us
    assert [a.result for a in of_type(bench.service(), "COMMAND_ACK")] == [0] and bench.manager.armed


def test_arm_disarm_with_nan_param1_does_nothing(bench):
    """NaN marks an unused param: it must neither arm nor disarm (it used to disarm)."""
    bench.gcs.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    bench.gcs.command_long_send(1, 1, 400, 0, math.nan, 0, 0, 0, 0, 0, 0)
    bench.gcs.command_int_send(1, 1, 6, 400, 0, 0, math.nan, 0, 0, 0, 0, 0, 0)
    assert [a.result for a in of_type(bench.service(), "COMMAND_ACK")] == [0, 2, 2]
    assert bench.manager.armed


def test_arm_without_position_needs_force_magic():
    b = Bench()
    b.nav.state = None
    b.gcs.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    b.gcs.command_long_send(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0)
    assert [a.result for a in of_type(b.service(), "COMMAND_ACK")] == [2, 0]
    assert b.manager.armed


def test_set_mode_message_is_acked_as_command_11(bench):
    bench.gcs.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL)
    bench.gcs.set_mode_send(1, 0, HOLD)                          # no custom-mode flag
    acks = of_type(bench.service(), "COMMAND_ACK")
    assert [(a.command, a.result, a.target_system) for a in acks] == [(11, 0, 255), (11, 2, 255)]
    assert bench.manager.mode.number == MANUAL


# ------------------------------------------------------------------ identity and modes
@pytest.mark.parametrize("mode, armed, base_mode, status", [
    (MANUAL, False, 1 | 64, 3),
    (MANUAL, True, 1 | 64 | 128, 4),
    (HOLD, False, 1, 3),
    (HOLD, True, 1 | 128, 4),
    (AUTO, True, 1 | 128 | 8 | 4, 4),
    (GUIDED, True, 1 | 128 | 8, 4),
    (RTL, False, 1 | 8, 3),
])
def test_heartbeat_encodes_mode_and_arming(mode, armed, base_mode, status):
    b = Bench()
    ok, why = b.manager.set_mode(mode, b.nav.state)
    assert ok, why
    b.manager.armed = armed
    (hb,) = of_type(b.service(), "HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.get_srcSystem(), hb.get_srcComponent()) == (11, 3, 1, 1)
    assert (hb.custom_mode, hb.base_mode, hb.system_status) == (mode, base_mode, status)


def test_wire_is_mavlink_2():
    b = Bench()
    b.vehicle.service()
    raw = bytes(b.pipes[0].to_gcs)
    assert raw[0] == 0xFD and len(raw) > 100          # MAVLink 2 start byte, several messages
    assert {m.get_header().mlen for m in of_type(b.pipes[0].received(), "HEARTBEAT")} == {9}


@pytest.mark.parametrize("mode", [MANUAL, HOLD, AUTO, GUIDED, RTL])
def test_do_set_mode_reaches_every_rover_mode_number(bench, mode):
    bench.gcs.command_long_send(1, 1, 176, 0, 1, mode, 0, 0, 0, 0, 0)
    bench.service()
    bench.clock.advance(1.0)
    (hb,) = of_type(bench.service(), "HEARTBEAT")
    assert hb.custom_mode == mode == bench.manager.mode.number


def test_modes_needing_position_are_refused_without_it_and_say_why():
    b = Bench()
    b.nav.state = None
    for mode in (AUTO, GUIDED, RTL):
        b.gcs.command_long_send(1, 1, 176, 0, 1, mode, 0, 0, 0, 0, 0)
    msgs = b.service()
    assert [a.result for a in of_type(msgs, "COMMAND_ACK")] == [2, 2, 2]
    assert b.manager.mode.number == HOLD
    assert len([t for t in of_type(msgs, "STATUSTEXT") if "position" in t.text]) == 3


def test_autopilot_version_capabilities():
    b = Bench()
    b.gcs.command_long_send(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
    (ver,) = of_type(b.service(), "AUTOPILOT_VERSION")
    assert ver.capabilities == CAPABILITIES
    for bit in (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT, M.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
                M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST):
        assert ver.capabilities & bit
    assert not ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE


# ------------------------------------------------------------------ telemetry timing
def test_heartbeat_is_1_hz_of_link_time(bench):
    msgs = bench.run(10.0)
    times = timed(msgs, "HEARTBEAT")
    assert len(times) == 10
    assert [round(b - a, 9) for a, b in zip(times, times[1:])] == [1.0] * 9


def test_default_rates(bench):
    msgs = bench.run(4.0)
    counts = {name: len(timed(msgs, name)) for name in
              ("SYS_STATUS", "GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD", "SERVO_OUTPUT_RAW",
               "HOME_POSITION", "MISSION_CURRENT")}
    assert counts == {"SYS_STATUS": 4, "GLOBAL_POSITION_INT": 16, "ATTITUDE": 16, "VFR_HUD": 8,
                      "SERVO_OUTPUT_RAW": 8, "HOME_POSITION": 2, "MISSION_CURRENT": 5}   # 4 + 1 on change
    # not armed in an autonomous mode, no controller output yet: nothing to report
    assert timed(msgs, "NAV_CONTROLLER_OUTPUT") == [] and timed(msgs, "NAMED_VALUE_FLOAT") == []


@pytest.mark.parametrize("interval_us, expected_in_2s", [
    (100_000, 20),        # 10 Hz
    (500_000, 4),         # 2 Hz
    (1_000, 100),         # asks 1 kHz: capped at 50 Hz
    (0, 8),               # 0 = back to the default 4 Hz
    (-1, 0),              # -1 = off
])
def test_set_message_interval_sets_the_rate(bench, interval_us, expected_in_2s):
    bench.gcs.command_long_send(1, 1, 511, 0, M.MAVLINK_MSG_ID_ATTITUDE, interval_us, 0, 0, 0, 0, 0)
    msgs = bench.run(2.0)                         # the command is read at T0, before telemetry
    assert [m.result for _t, m in msgs if m.get_type() == "COMMAND_ACK"] == [0]
    assert len(timed(msgs, "ATTITUDE")) == expected_in_2s
    assert len(timed(msgs, "GLOBAL_POSITION_INT")) == 8          # others keep their rate
    bench.gcs.command_long_send(1, 1, 510, 0, M.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0)
    (iv,) = of_type(bench.service(), "MESSAGE_INTERVAL")
    rate_hz = {100_000: 10.0, 500_000: 2.0, 1_000: 50.0, 0: 4.0, -1: 0.0}[interval_us]
    assert (iv.message_id, iv.interval_us) == (30, int(1e6 / rate_hz) if rate_hz else -1)


def test_message_interval_is_per_link():
    b = Bench(n_links=2)
    b.pipes[0].gcs.command_long_send(1, 1, 511, 0, M.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0)
    seen = [[], []]
    for _ in range(int(2.0 / TICK_S)):
        b.vehicle.service()
        for i in (0, 1):
            seen[i] += b.pipes[i].received()
        b.clock.advance(TICK_S)
    assert (len(of_type(seen[0], "ATTITUDE")), len(of_type(seen[1], "ATTITUDE"))) == (0, 8)
    assert len(of_type(seen[0], "HEARTBEAT")) == len(of_type(seen[1], "HEARTBEAT")) == 2


def test_request_data_stream_sets_group_rates(bench):
    bench.gcs.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_POSITION, 10, 1)
    bench.gcs.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTRA1, 0, 0)      # stop
    msgs = bench.run(2.0)
    assert len(timed(msgs, "GLOBAL_POSITION_INT")) == 20 and len(timed(msgs, "ATTITUDE")) == 0
    assert len(timed(msgs, "VFR_HUD")) == 4


def test_telemetry_content(bench):
    bench.rudder.command_rad = math.radians(17.5)                 # half of the 35 deg limit
    msgs = [m for _t, m in bench.run(1.0)]
    gpi = of_type(msgs, "GLOBAL_POSITION_INT")[0]
    lat, lon = FRAME.to_geodetic(10.0, -5.0)
    assert (gpi.lat, gpi.lon, gpi.hdg) == (int(round(lat * 1e7)), int(round(lon * 1e7)), 3000)
    assert (gpi.vx, gpi.vy) == (int(4.0 * math.cos(math.radians(32.0)) * 100),
                                int(4.0 * math.sin(math.radians(32.0)) * 100))
    att = of_type(msgs, "ATTITUDE")[0]
    assert att.yaw == pytest.approx(math.radians(30.0), abs=1e-6) and att.yawspeed == pytest.approx(0.01)
    assert of_type(msgs, "SERVO_OUTPUT_RAW")[0].servo1_raw == 1750
    home = of_type(msgs, "HOME_POSITION")[0]
    assert (home.latitude, home.longitude) == (int(HOME[0] * 1e7), int(HOME[1] * 1e7))
    mc = of_type(msgs, "MISSION_CURRENT")[0]
    assert (mc.seq, mc.total, mc.mission_state) == (1, 3, M.MISSION_STATE_NOT_STARTED)
    sys_status = of_type(msgs, "SYS_STATUS")[0]
    assert sys_status.onboard_control_sensors_health == 0x20 | 0x1000 | 0x4000 | 0x8000


def test_sys_status_carries_the_nav_input_counters(bench):
    """errors_count3 = nav rejected + bad_data, errors_count4 = nav stale events."""
    from autopilot.links.mavlink_nav import NavStats

    bench.service()
    bench.nav.stats = NavStats(rejected=7, bad_data=2, stale_events=3)
    bench.gcs.command_long_send(1, 1, 512, 0, M.MAVLINK_MSG_ID_SYS_STATUS, 0, 0, 0, 0, 0, 0)
    (st,) = of_type(bench.service(), "SYS_STATUS")
    assert (st.errors_count3, st.errors_count4) == (9, 3)


def test_time_boot_ms_follows_the_control_clock(bench):
    bench.service()
    bench.control_clock.advance(123.5)
    bench.gcs.command_long_send(1, 1, 512, 0, M.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0)
    (att,) = of_type(bench.service(), "ATTITUDE")
    assert att.time_boot_ms == 123_500


# ------------------------------------------------------------------ missions
def send_item(gcs, seq: int, item: MissionItem, target=(1, 1)) -> None:
    gcs.mission_item_int_send(*target, seq, item.frame, item.command, 0, item.autocontinue, item.param1,
                              item.param2, item.param3, item.param4, item.x, item.y, item.z, 0)


def test_upload_requests_go_to_the_uploader_and_replace_on_last_item():
    b = Bench(mission=False)
    new = (waypoint(0, 0), waypoint(100, 0), waypoint(200, 50))
    mavproxy = M.MAVLink(_Sink(b.pipes[0].to_vehicle), srcSystem=255, srcComponent=230)
    mavproxy.mission_count_send(1, 1, len(new), 0)
    requested, acks = [], []
    for _ in range(5):
        msgs = b.service()
        acks += of_type(msgs, "MISSION_ACK")
        for r in of_type(msgs, "MISSION_REQUEST_INT"):
            requested.append((r.seq, r.target_system, r.target_component, r.mission_type))
            assert b.mission.count == 0                    # nothing replaced before the last item
            send_item(mavproxy, r.seq, new[r.seq])
    # MAVProxy ignores requests not addressed to exactly 255/230 (reference 3.3)
    assert requested == [(0, 255, 230, 0), (1, 255, 230, 0), (2, 255, 230, 0)]
    assert [(a.type, a.target_system, a.target_component) for a in acks] == [(0, 255, 230)]
    assert b.mission.count == 3 and all(a.same_as(c) for a, c in zip(b.mission.items, new))
    assert (b.mission.current_seq, b.mission.stats.uploads_completed) == (1, 1)


def test_interrupted_upload_retries_on_link_time_then_cancels_keeping_old_mission():
    b = Bench(mission_item_timeout_s=0.5, mission_max_retries=5)
    old = b.mission.items
    b.gcs.mission_count_send(1, 1, 3, 0)
    (req,) = of_type(b.service(), "MISSION_REQUEST_INT")
    send_item(b.gcs, 0, waypoint(0, 0))
    msgs = b.run(4.0)
    requests = [(t - T0_S, m.seq) for t, m in msgs if m.get_type() == "MISSION_REQUEST_INT"]
    assert requests == [(0.0, 1), (0.5, 1), (1.0, 1), (1.5, 1), (2.0, 1), (2.5, 1)]
    acks = [(t - T0_S, m.type) for t, m in msgs if m.get_type() == "MISSION_ACK"]
    assert acks == [(3.0, M.MAV_MISSION_OPERATION_CANCELLED)]
    assert b.mission.items == old and b.mission.stats.uploads_failed == 1


def test_second_uploader_is_denied_while_an_upload_runs():
    b = Bench()
    other = M.MAVLink(_Sink(b.pipes[0].to_vehicle), srcSystem=254, srcComponent=190)
    b.gcs.mission_count_send(1, 1, 2, 0)
    other.mission_count_send(1, 1, 5, 0)
    msgs = b.service()
    assert [(r.seq, r.target_system) for r in of_type(msgs, "MISSION_REQUEST_INT")] == [(0, 255)]
    assert [(a.type, a.target_system) for a in of_type(msgs, "MISSION_ACK")] == [(M.MAV_MISSION_DENIED, 254)]


@pytest.mark.parametrize("item, code", [
    (MissionItem(16, 1, 0, 0, 0, 0, 10, 10, 0, 1), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (waypoint(10, 10, radius_m=-3.0), M.MAV_MISSION_INVALID_PARAM2),
    (MissionItem(16, 3, 0, 0, 0, 0, 0, 0, 0, 1), M.MAV_MISSION_INVALID_PARAM5_X),
    (MissionItem(16, 3, 0, 0, 0, 0, 950_000_000, 100_000_000, 0, 1), M.MAV_MISSION_INVALID_PARAM5_X),
])
def test_invalid_item_ends_upload_with_its_code(item, code):
    b = Bench()
    old = b.mission.items
    b.gcs.mission_count_send(1, 1, 2, 0)
    b.service()
    send_item(b.gcs, 0, waypoint(0, 0))
    b.service()
    send_item(b.gcs, 1, item)
    (ack,) = of_type(b.service(), "MISSION_ACK")
    assert ack.type == code and b.mission.items == old


def test_download_returns_items_as_stored_with_home_in_slot_0(bench):
    bench.mission.set_home(59.95, 10.75, 3.0)
    bench.gcs.mission_request_list_send(1, 1, 0)
    (cnt,) = of_type(bench.service(), "MISSION_COUNT")
    assert (cnt.count, cnt.target_system, cnt.target_component, cnt.mission_type) == (4, 255, 190, 0)
    got = []
    for seq in range(cnt.count):
        bench.gcs.mission_request_int_send(1, 1, seq, 0)
        got += of_type(bench.service(), "MISSION_ITEM_INT")
    assert [m.seq for m in got] == [0, 1, 2, 3] and [m.current for m in got] == [0, 1, 0, 0]
    assert (got[0].x, got[0].y) == (599_500_000, 107_500_000)
    for m, it in zip(got[1:], bench.mission.items[1:]):
        assert (m.x, m.y, m.frame, m.command, m.param2, m.z) == (it.x, it.y, 3, 16, 20.0, 5.0)
        assert math.isnan(m.param4)
    bench.gcs.mission_request_int_send(1, 1, 4, 0)
    (ack,) = of_type(bench.service(), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_INVALID_SEQUENCE


def test_fence_and_rally_are_empty_and_refused(bench):
    bench.gcs.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_FENCE)
    bench.gcs.mission_count_send(1, 1, 3, M.MAV_MISSION_TYPE_RALLY)
    msgs = bench.service()
    assert [(c.count, c.mission_type) for c in of_type(msgs, "MISSION_COUNT")] == [(0, 1)]
    acks = of_type(msgs, "MISSION_ACK")
    assert [(a.type, a.mission_type) for a in acks] == [(M.MAV_MISSION_UNSUPPORTED, 2)]


# ------------------------------------------------------------------ parameters
def test_param_list_streams_every_index_once_in_bounded_bursts(bench):
    bench.gcs.param_request_list_send(1, 1)
    bursts = []
    for _ in range(5):
        bursts.append(of_type(bench.service(), "PARAM_VALUE"))
    n = bench.params.count
    assert [len(x) for x in bursts] == [20, n - 20, 0, 0, 0] and n > 20
    values = [m for burst in bursts for m in burst]
    assert [m.param_index for m in values] == list(range(n))
    assert {m.param_count for m in values} == {n}


def test_param_set_echo_is_broadcast_with_the_value_in_effect():
    b = Bench(n_links=2)
    b.service()
    b.pipes[1].received()
    b.pipes[0].gcs.param_set_send(1, 1, b"WP_RADIUS", 321.0, 9)
    b.pipes[0].gcs.param_set_send(1, 1, b"WP_RADIUS", -4.0, 9)       # refused by the config
    b.pipes[0].gcs.param_set_send(1, 1, b"GUID_PRED_N", 7.0, 9)      # INT32, C-cast
    b.vehicle.service()
    for pipe in b.pipes:
        pv = of_type(pipe.received(), "PARAM_VALUE")
        assert [(m.param_id, m.param_value, m.param_type) for m in pv] == \
            [("WP_RADIUS", 321.0, 9), ("WP_RADIUS", 321.0, 9), ("GUID_PRED_N", 7.0, 6)]
    assert b.params.config.controller.guidance.acceptance_radius_m == 321.0
    assert b.params.config.controller.guidance.prediction_steps == 7


def test_param_read_by_name_and_index(bench):
    i = bench.params.index_of("WP_RADIUS")
    bench.gcs.param_request_read_send(1, 1, b"WP_RADIUS", -1)
    bench.gcs.param_request_read_send(1, 1, b"", i)
    bench.gcs.param_request_read_send(1, 1, b"NO_SUCH", -1)
    msgs = bench.service()
    assert [(m.param_id, m.param_index) for m in of_type(msgs, "PARAM_VALUE")] == [("WP_RADIUS", i)] * 2
    assert ["Unknown parameter NO_SUCH"] == [t.text for t in of_type(msgs, "STATUSTEXT")]


# ------------------------------------------------------------------ robustness and manual input
def test_garbage_is_counted_and_reported_in_sys_status(bench):
    bench.service()
    bench.pipes[0].to_vehicle.extend(bytes([0xFD, 9, 0, 0, 0, 1, 1, 0, 0, 0]) + b"\x00" * 30)
    bench.pipes[0].to_vehicle.extend(bytes(range(250)))   # no start byte: nothing left pending
    bench.service()
    bad = bench.vehicle.links[0].stats.bad_data
    assert bad >= 1
    bench.gcs.command_long_send(1, 1, 512, 0, M.MAVLINK_MSG_ID_SYS_STATUS, 0, 0, 0, 0, 0, 0)
    (st,) = of_type(bench.service(), "SYS_STATUS")
    assert st.errors_count1 == bad and st.errors_count2 == 0


def test_own_echo_is_ignored(bench):
    echo = M.MAVLink(_Sink(bench.pipes[0].to_vehicle), srcSystem=1, srcComponent=1)
    echo.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert of_type(bench.service(), "COMMAND_ACK") == [] and not bench.manager.armed
    assert bench.vehicle.links[0].stats.ignored == 1


@pytest.mark.parametrize("y, pwm, expected", [(500, None, 0.5), (-1000, None, -1.0), (None, 1250, -0.5),
                                              (None, 2000, 1.0)])
def test_manual_control_and_rc_override_set_the_manual_input(bench, y, pwm, expected):
    bench.control_clock.advance(7.0)
    if y is not None:
        bench.gcs.manual_control_send(1, 0, y, 0, 0, 0)
    else:
        bench.gcs.rc_channels_override_send(1, 1, pwm, 0, 0, 0, 0, 0, 0, 0)
    bench.service()
    assert bench.ctx.manual is not None
    assert (bench.ctx.manual.steer, bench.ctx.manual.stamp_s) == (pytest.approx(expected), T0_S + 7.0)


def test_gcs_heartbeat_time_is_link_time(bench):
    assert bench.vehicle.last_gcs_heartbeat_s() is None
    bench.clock.advance(2.5)
    bench.gcs.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    bench.service()
    assert bench.vehicle.last_gcs_heartbeat_s() == T0_S + 2.5


def test_close_is_idempotent_and_closes_every_link():
    b = Bench(n_links=2)
    b.vehicle.close()
    b.vehicle.close()
    assert [p.end.closed for p in b.pipes] == [True, True]


# ------------------------------------------------------------------ a real loopback UDP pair
def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(10)
def test_real_udp_link_through_the_default_connection_factory():
    port = _free_port()
    clock, control = ManualClock(T0_S), ManualClock(T0_S)
    mission = MissionStore(None)
    ctx = ModeContext(PathController(controller_config({})), mission, ModesConfig(), FRAME)
    manager = ModeManager(ctx, [Manual(ctx), Hold(ctx), Auto(ctx), Guided(ctx), Rtl(ctx)])
    vehicle = MavlinkVehicle(MavlinkConfig(links=(f"udpin:127.0.0.1:{port}",)), manager, ctx, mission,
                             ParamStore(AutopilotConfig()), NavStub(), Rudder(), clock, control, boot_s=T0_S)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190,
                                     dialect="ardupilotmega")
    try:
        gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        gcs.mav.command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
        got: list = []
        for _ in range(400):                      # bounded: the kernel delivers loopback at once
            vehicle.service()
            m = gcs.recv_match(blocking=True, timeout=0.01)
            if m is not None:
                got.append(m)
            if any(x.get_type() == "COMMAND_ACK" for x in got) and manager.mode.number == MANUAL:
                break
        acks = of_type(got, "COMMAND_ACK")
        assert [(a.command, a.result, a.target_system, a.target_component) for a in acks] == \
            [(176, 0, 255, 190)]
        assert vehicle.links[0].stats.gcs_heartbeats == 1 and vehicle.last_gcs_heartbeat_s() == T0_S
        assert manager.mode.number == MANUAL
    finally:
        vehicle.close()
        gcs.close()


def test_default_rates_table_only_names_messages_we_produce():
    b = Bench()
    for msg_id, rate in DEFAULT_RATES_HZ.items():
        assert b.vehicle.producible(msg_id) and rate >= 0.0
