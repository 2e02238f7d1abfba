"""Telemetry (links/mavlink/telemetry.py): the producer table, rates, schedules and content."""
from __future__ import annotations

import dataclasses
import math

import pytest
from mavlink_bench import FRAME, HOME, TICK_S, Bench, of_type, timed

from autopilot.control.path_controller import ControlOutput
from autopilot.failsafe import Health
from autopilot.links.mavlink.telemetry import (CAPABILITIES, DEFAULT_RATE_HZ, PRODUCERS, STREAM_GROUPS,
                                               VehicleView, heartbeat, mission_current, servo_output_raw)
from autopilot.mavlink_wire import dialect as M
from autopilot.modes.base import AUTO, GUIDED, HOLD, MANUAL, RTL
from autopilot.types import NavState

NAV = NavState(0.0, 10.0, -5.0, math.radians(-10.0), 4.0, math.radians(32.0), 0.01, u_mps=3.5)
OUT = ControlOutput(rudder_cmd_rad=0.1, psi_d_rad=math.radians(20.0), cross_track_m=-3.5, leg_angle_rad=0.0,
                    sideslip_rad=0.0, active_index=1, reached=(), finished=False, wp_dist_m=250.0,
                    target_bearing_rad=math.radians(-45.0), r_hat_rad_s=math.radians(1.0),
                    f_hat_rad_s2=math.radians(0.5), saturated=False)
FULL = VehicleView(sysid=1, time_boot_ms=123_456, mode=AUTO, autonomous=True, armed=True, nav=NAV,
                   position_deg=FRAME.to_geodetic(10.0, -5.0), home=(*HOME, 2.0), home_local=(0.0, 0.0),
                   control=OUT, target_speed_mps=5.0, rudder_command_rad=math.radians(17.5),
                   rudder_angle_max_rad=math.radians(35.0), rudder_healthy=True, mission_seq=2,
                   mission_total=3, mission_state=M.MISSION_STATE_ACTIVE, link_bad_data=70_000,
                   link_handler_errors=2, nav_bad_data=3, nav_stale_events=4, health=Health(overruns=3))
EMPTY = dataclasses.replace(FULL, mode=HOLD, autonomous=False, armed=False, nav=None, position_deg=None,
                            home=None, control=None, mission_seq=0, mission_total=0,
                            mission_state=M.MISSION_STATE_NO_MISSION)


def packed_and_parsed(msg):
    """Pack as the vehicle does (MAVLink 2) and parse the bytes back."""
    buf = msg.pack(M.MAVLink(None, srcSystem=1, srcComponent=1))
    parser = M.MAVLink(None)
    (back,) = parser.parse_buffer(buf)
    return buf, back


# ------------------------------------------------------------------ the producer table
def test_streamed_and_grouped_messages_all_have_producers():
    assert set(DEFAULT_RATE_HZ) <= set(PRODUCERS)
    assert {i for group in STREAM_GROUPS.values() for i in group} <= set(DEFAULT_RATE_HZ)
    assert set(PRODUCERS) - set(DEFAULT_RATE_HZ) == {M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
    assert all(rate >= 0.0 for rate in DEFAULT_RATE_HZ.values())


@pytest.mark.parametrize("msg_id", sorted(PRODUCERS))
def test_every_producer_builds_packable_messages_of_its_id(msg_id):
    msgs = PRODUCERS[msg_id](FULL)
    assert msgs, "a full view must give every message"
    for msg in msgs:
        buf, back = packed_and_parsed(msg)
        assert buf[0] == 0xFD                                 # MAVLink 2
        assert back.get_msgId() == msg_id and back.get_type() == msg.get_type()


# without position, home or controller output these have nothing to say yet
NEEDS_STATE = {M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_VFR_HUD,
               M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT, M.MAVLINK_MSG_ID_HOME_POSITION,
               M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT}


@pytest.mark.parametrize("msg_id", sorted(PRODUCERS))
def test_producers_on_an_empty_view(msg_id):
    msgs = PRODUCERS[msg_id](EMPTY)
    assert len(msgs) == (0 if msg_id in NEEDS_STATE else 1)
    for msg in msgs:
        packed_and_parsed(msg)


def test_producer_content_from_a_view():
    (_b, gpi), = [packed_and_parsed(m) for m in PRODUCERS[M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT](FULL)]
    assert gpi.hdg == 35000 and gpi.time_boot_ms == 123_456               # -10 deg heading wraps to 350
    (_b, hud), = [packed_and_parsed(m) for m in PRODUCERS[M.MAVLINK_MSG_ID_VFR_HUD](FULL)]
    assert (hud.airspeed, hud.groundspeed, hud.heading) == (3.5, 4.0, 350)   # u when known
    (_b, nco), = [packed_and_parsed(m) for m in PRODUCERS[M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT](FULL)]
    assert (nco.nav_bearing, nco.target_bearing, nco.wp_dist) == (20, -45, 250)
    assert (nco.aspd_error, nco.xtrack_error) == (pytest.approx(1.0), pytest.approx(-3.5))
    (_b, st), = [packed_and_parsed(m) for m in PRODUCERS[M.MAVLINK_MSG_ID_SYS_STATUS](FULL)]
    assert (st.errors_count1, st.errors_count2, st.errors_count3, st.errors_count4) == (65535, 2, 3, 4)
    names = [packed_and_parsed(m)[1].name for m in PRODUCERS[M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT](FULL)]
    assert names == ["psi_d_deg", "r_hat_dps", "f_hat_dps2"]


@pytest.mark.parametrize("command_deg, pwm", [(17.5, 1750), (-35.0, 1000), (60.0, 2000), (0.0, 1500)])
def test_servo_output_is_1500_plus_minus_500_over_the_rudder_limit(command_deg, pwm):
    (msg,) = servo_output_raw(dataclasses.replace(FULL, rudder_command_rad=math.radians(command_deg)))
    assert msg.servo1_raw == pwm


def test_mission_current_without_a_mission_reports_total_65535():
    (msg,) = mission_current(EMPTY)
    assert (msg.total, msg.mission_state, msg.mission_mode) == (65535, M.MISSION_STATE_NO_MISSION, 2)


# ------------------------------------------------------------------ identity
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
    (pure,) = heartbeat(b.vehicle.view())                      # the producer agrees with the wire
    assert (pure.custom_mode, pure.base_mode, pure.system_status) == (mode, base_mode, status)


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


def test_request_data_stream_all_stops_every_stream(bench):
    bench.gcs.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 0, 0)
    msgs = bench.run(2.0)
    assert {m.get_type() for _t, m in msgs} == {"HEARTBEAT", "MISSION_CURRENT"}
    assert len(timed(msgs, "HEARTBEAT")) == 2 and len(timed(msgs, "MISSION_CURRENT")) == 1   # on change only


def test_telemetry_content(bench):
    bench.rudder.command_rad = math.radians(17.5)                 # half of the 35 deg limit
    msgs = [m for _t, m in bench.run(1.0)]
    gpi = of_type(msgs, "GLOBAL_POSITION_INT")[0]
    lat, lon = FRAME.to_geodetic(10.0, -5.0)
    assert (gpi.lat, gpi.lon, gpi.hdg) == (int(round(lat * 1e7)), int(round(lon * 1e7)), 3000)
    assert (gpi.vx, gpi.vy) == (round(4.0 * math.cos(math.radians(32.0)) * 100),    # cm/s, rounded
                                round(4.0 * math.sin(math.radians(32.0)) * 100))
    att = of_type(msgs, "ATTITUDE")[0]
    assert att.yaw == pytest.approx(math.radians(30.0), abs=1e-6) and att.yawspeed == pytest.approx(0.01)
    assert of_type(msgs, "SERVO_OUTPUT_RAW")[0].servo1_raw == 1750
    home = of_type(msgs, "HOME_POSITION")[0]
    assert (home.latitude, home.longitude) == (int(HOME[0] * 1e7), int(HOME[1] * 1e7))
    mc = of_type(msgs, "MISSION_CURRENT")[0]
    assert (mc.seq, mc.total, mc.mission_state) == (1, 3, M.MISSION_STATE_NOT_STARTED)
    sys_status = of_type(msgs, "SYS_STATUS")[0]
    # GPS, yaw, xy control, motor outputs, RC receiver (the GCS link), attitude stabilisation
    # (control timing): the bench has no failsafes, so the last two are healthy
    assert sys_status.onboard_control_sensors_health == 0x20 | 0x1000 | 0x4000 | 0x8000 | 0x10000 | 0x800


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


def test_default_rates_table_only_names_messages_we_produce():
    b = Bench()
    for msg_id, rate in DEFAULT_RATE_HZ.items():
        assert b.vehicle.telemetry.producible(msg_id) and rate >= 0.0


# ------------------------------------------------------------------ saturation (issue 9, defect 1)
HOSTILE = [1e308, -1e308, math.inf, -math.inf, math.nan, 1e39, -1e39, 2.0 ** 40, -(2.0 ** 40)]


def _hostile_views(value: float):
    """FULL with one kind of hostile number in every float of the nav state, the controller
    output and the view (one group at a time, then all together)."""
    def floats(obj, skip=()):
        return {f.name: value for f in dataclasses.fields(obj)
                if isinstance(getattr(obj, f.name), float) and f.name not in skip}

    nav = dataclasses.replace(NAV, **floats(NAV))
    out = dataclasses.replace(OUT, **floats(OUT))
    view_floats = floats(FULL)
    yield dataclasses.replace(FULL, nav=nav)
    yield dataclasses.replace(FULL, control=out)
    yield dataclasses.replace(FULL, position_deg=(value, value), home=(value, value, value),
                              home_local=(value, value), **view_floats)
    yield dataclasses.replace(FULL, nav=nav, control=out, position_deg=(value, value),
                              home=(value, value, value), home_local=(value, value), **view_floats)


@pytest.mark.parametrize("value", HOSTILE)
@pytest.mark.parametrize("msg_id", sorted(PRODUCERS))
def test_no_value_raises_in_an_encoder(msg_id, value):
    # SOG 1e308 kn raised OverflowError in GLOBAL_POSITION_INT's int(vn * 100) and ended the process
    for view in _hostile_views(value):
        for msg in PRODUCERS[msg_id](view):
            _buf, back = packed_and_parsed(msg)
            assert back.get_msgId() == msg_id


def test_saturated_fields_take_the_nearest_value_of_their_range():
    nav = dataclasses.replace(NAV, sog_mps=1e308, cog_rad=0.0, heading_rad=math.nan)
    (gpi,) = PRODUCERS[M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT](dataclasses.replace(FULL, nav=nav))
    _buf, back = packed_and_parsed(gpi)
    assert (back.vx, back.vy, back.hdg) == (32767, 0, 65535)          # int16 max; heading unknown
    (att,) = PRODUCERS[M.MAVLINK_MSG_ID_ATTITUDE](dataclasses.replace(FULL, nav=dataclasses.replace(
        NAV, yaw_rate_rad_s=-1e39)))
    assert packed_and_parsed(att)[1].yawspeed == pytest.approx(-3.4028234663852886e38, rel=1e-6)
    out = dataclasses.replace(OUT, wp_dist_m=1e12, psi_d_rad=math.nan)
    (nco,) = PRODUCERS[M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT](dataclasses.replace(FULL, control=out))
    back = packed_and_parsed(nco)[1]
    assert (back.wp_dist, back.nav_bearing) == (65535, 0)


def test_next_due_is_the_soonest_stream_or_heartbeat():
    """The loop's timer for telemetry (autopilot/tasks.py waits until then)."""
    from autopilot.links.mavlink.telemetry import DEFAULT_RATE_HZ, Telemetry

    class Links:
        def __init__(self):
            self.sent = []
        def __iter__(self):
            return iter([self.link])
        def broadcast(self, msg):
            self.sent.append(msg)
        def send(self, link, msg):
            self.sent.append(msg)

    class L:
        index = 0

    links = Links()
    links.link = L()
    tel = Telemetry(links, lambda: None)
    tel._run = lambda producer, view: []           # no view needed: only the schedule is under test
    assert tel.next_due_s() == 0.0                 # nothing sent yet: due now
    tel.send_due(10.0)
    fastest = max(r for r in DEFAULT_RATE_HZ.values() if r > 0)
    assert tel.next_due_s() == pytest.approx(10.0 + 1.0 / fastest)
    tel._set_rate(links.link, next(iter(DEFAULT_RATE_HZ)), 50.0)
    assert tel.next_due_s() == 0.0                 # a rate change: due now, then the new schedule
    tel.send_due(10.01)
    assert tel.next_due_s() == pytest.approx(10.03)
