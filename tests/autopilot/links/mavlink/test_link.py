"""The link set and the dispatch table (links/mavlink/link.py, vehicle.py): wire, routing, robustness."""
from __future__ import annotations

import inspect
import socket

import pytest
from mavlink_bench import T0_S, Bench, NavStub, Rudder, Sink, make_modes, of_type

from autopilot.clock import ManualClock
from autopilot.config import AutopilotConfig
from autopilot.links.mavlink import MavlinkConfig, MavlinkVehicle
from autopilot.links.mavlink.vehicle import merge_handlers
from autopilot.mavlink_wire import dialect as M
from autopilot.mavlink_wire import mavutil
from autopilot.mission import MissionStore
from autopilot.modes.base import MANUAL
from autopilot.params import ParamStore
from hil.sitl.setup import free_port

# every message docs/mavlink.md says the vehicle handles
HANDLED = {"HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "MISSION_COUNT", "MISSION_ITEM_INT",
           "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST",
           "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "MISSION_ACK", "PARAM_REQUEST_LIST",
           "PARAM_REQUEST_READ", "PARAM_SET", "REQUEST_DATA_STREAM", "MANUAL_CONTROL",
           "RC_CHANNELS_OVERRIDE", "SET_POSITION_TARGET_GLOBAL_INT", "TIMESYNC", "PING",
           "SETUP_SIGNING"}


def zero_message(msg_id: int):
    """A message of this id with every field zero (empty strings, zero arrays)."""
    cls = M.mavlink_map[msg_id]
    types = dict(zip(cls.fieldnames, cls.fieldtypes))              # declaration order
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # wire order
    args = []
    for name in list(inspect.signature(cls.__init__).parameters)[1:]:
        zero = 0.0 if types[name] in ("float", "double") else 0
        if types[name] == "char":
            args.append(b"")
        elif lengths[name]:
            args.append([zero] * lengths[name])
        else:
            args.append(zero)
    return cls(*args)


# ------------------------------------------------------------------ the dispatch table
def test_every_handled_message_has_exactly_its_handler(bench):
    dispatch = bench.vehicle.dispatch
    assert {M.mavlink_map[i].msgname for i in dispatch} == HANDLED
    assert all(callable(h) for h in dispatch.values())


@pytest.mark.parametrize("name", sorted(HANDLED))
def test_every_handler_takes_an_all_zero_message_without_error(bench, name):
    msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")
    bench.service()
    bench.pipes[0].gcs.send(zero_message(msg_id))
    bench.service()
    stats = bench.vehicle.links[0].stats
    assert (stats.rx, stats.bad_data, stats.handler_errors, stats.not_for_us) == (1, 0, 0, 0)


def test_two_handlers_for_one_message_is_a_wiring_error():
    with pytest.raises(ValueError, match="0 has two handlers"):
        merge_handlers({0: lambda link, msg: None}, {0: lambda link, msg: None})


def test_unhandled_messages_are_counted_as_ignored(bench):
    bench.gcs.vibration_send(0, 0.0, 0.0, 0.0, 0, 0, 0)
    bench.service()
    assert (bench.vehicle.links[0].stats.rx, bench.vehicle.links[0].stats.ignored) == (1, 1)


def test_a_failing_handler_is_counted_and_the_next_message_is_still_handled(bench, monkeypatch):
    def broken(link, msg):
        raise RuntimeError("boom")

    monkeypatch.setitem(bench.vehicle.dispatch, M.MAVLINK_MSG_ID_PING, broken)
    bench.gcs.ping_send(1, 2, 0, 0)
    bench.gcs.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    acks = of_type(bench.service(), "COMMAND_ACK")
    assert bench.vehicle.links[0].stats.handler_errors == 1 and [a.result for a in acks] == [0]


# ------------------------------------------------------------------ wire and links
def test_wire_is_mavlink_2():
    b = Bench()
    b.vehicle.service()
    raw = bytes(b.pipes[0].to_gcs)
    assert raw[0] == 0xFD and len(raw) > 100          # MAVLink 2 start byte, several messages
    assert {m.get_header().mlen for m in of_type(b.pipes[0].received(), "HEARTBEAT")} == {9}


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
    echo = M.MAVLink(Sink(bench.pipes[0].to_vehicle), srcSystem=1, srcComponent=1)
    echo.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert of_type(bench.service(), "COMMAND_ACK") == [] and not bench.manager.armed
    assert bench.vehicle.links[0].stats.ignored == 1


def test_timesync_and_ping_are_answered(bench):
    bench.control_clock.advance(2.5)
    bench.gcs.timesync_send(0, 777)
    bench.gcs.ping_send(123, 9, 0, 0)
    msgs = bench.service()
    (ts,) = of_type(msgs, "TIMESYNC")
    assert (ts.tc1, ts.ts1) == (2_500_000_000, 777)          # our time [ns] since boot, control clock
    (ping,) = of_type(msgs, "PING")
    assert (ping.time_usec, ping.seq, ping.target_system, ping.target_component) == (123, 9, 255, 190)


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
@pytest.mark.timeout(10)
def test_real_udp_link_through_the_default_connection_factory():
    port = free_port()
    clock, control = ManualClock(T0_S), ManualClock(T0_S)
    mission = MissionStore(None)
    _ctx, manager = make_modes(mission)
    vehicle = MavlinkVehicle(MavlinkConfig(links=(f"udpin:127.0.0.1:{port}",)), manager, mission,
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



def test_a_failing_send_is_counted_not_raised(bench):
    class DeadSocket:
        def send(self, msg):
            raise OSError("network is unreachable")

    bench.vehicle.links[0].conn.mav = DeadSocket()
    bench.vehicle.service()                              # heartbeat and the first streams
    stats = bench.vehicle.links[0].stats
    assert stats.tx == 0 and stats.send_errors >= 5


def test_batched_output_goes_out_as_one_datagram_per_udp_link():
    """Inside LinkSet.batched() a UDP link's packets leave as one datagram (at most
    MAX_BATCH_BYTES each), in order; outside it each packet is a datagram of its own."""
    import socket
    from autopilot.clock import ManualClock
    from autopilot.links.mavlink.link import MAX_BATCH_BYTES, LinkSet, MavlinkConfig
    from autopilot.mavlink_wire import dialect as M
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    links = LinkSet(MavlinkConfig(links=(f"udpout:127.0.0.1:{rx.getsockname()[1]}",), tlog=False),
                    ManualClock(), None)
    try:
        link = links[0]
        texts = [M.MAVLink_statustext_message(6, f"msg {i}".encode()) for i in range(3)]
        with links.batched():
            for msg in texts:
                links.send(link, msg)
        got = M.MAVLink(None).parse_buffer(rx.recv(4096))
        assert [m.text for m in got] == ["msg 0", "msg 1", "msg 2"]
        assert [m.get_seq() for m in got] == [0, 1, 2]
        for msg in texts[:2]:
            links.send(link, msg)
        assert [len(M.MAVLink(None).parse_buffer(rx.recv(4096))) for _ in range(2)] == [1, 1]
        many = [M.MAVLink_statustext_message(6, b"x" * 50) for _ in range(40)]   # ~2.4 kB
        with links.batched():
            for msg in many:
                links.send(link, msg)
        sizes, n = [], 0
        while n < len(many):
            data = rx.recv(65536)
            sizes.append(len(data))
            n += len(M.MAVLink(None).parse_buffer(data))
        assert n == 40 and len(sizes) >= 2 and max(sizes) <= MAX_BATCH_BYTES
    finally:
        links.close()
        rx.close()
