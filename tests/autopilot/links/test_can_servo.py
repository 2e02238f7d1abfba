"""Unit tests of the DroneCAN rudder link: in-process `virtual` bus, ManualClock, no sleeps."""
from __future__ import annotations

import itertools
import math
import random

import can
import pytest

from autopilot import dronecan_wire as wire
from autopilot.clock import ManualClock
from autopilot.configio import ConfigError, from_mapping
from autopilot.dronecan_wire import WireBus
from autopilot.links.can_bus import CanBusConfig, open_bus
from autopilot.links.can_servo import (CanServoAdapter, CanServoConfig, CanServoFault,
                                       angle_to_wire)
from autopilot.types import ServoLimits
from sim_bridge.can_servo_node import CanServoNode, CanServoNodeConfig

LIM = ServoLimits(angle_max_deg=35.0, rate_max_deg_s=5.0)
DT = 0.01
_channels = itertools.count()


@pytest.fixture
def channel() -> str:
    return f"unit-{next(_channels)}"


def vbus(channel: str) -> WireBus:
    return open_bus(CanBusConfig(interface="virtual", channel=channel))


class Rig:
    """Adapter + simulated node on one virtual bus, stepped in lockstep."""

    def __init__(self, channel: str, cfg: CanServoConfig | None = None,
                 node_cfg: CanServoNodeConfig | None = None) -> None:
        self.clock = ManualClock()
        self.adapter = CanServoAdapter(vbus(channel), cfg or CanServoConfig(), LIM, self.clock)
        self.node = CanServoNode(vbus(channel), node_cfg or CanServoNodeConfig(), LIM)
        self.sniffer = vbus(channel)

    def run(self, seconds: float, until=None) -> float | None:
        """Step for seconds; return the first time until() held (None if never)."""
        for _ in range(int(round(seconds / DT))):
            t = self.clock.now()
            self.adapter.service(t)
            self.node.service(t, DT)
            if until is not None and until():
                return t
            self.clock.advance(DT)
        return None

    def sniff(self) -> list[wire.Received]:
        """Decode every complete transfer seen on the bus since the last call."""
        rx = wire.Receiver(0, lambda cid: True, wire.RxCounters())
        out = []
        while (m := self.sniffer.recv(0.0)) is not None:
            got = rx.feed(m, 0.0)
            if got is not None:
                out.append(got)
        return out

    def close(self) -> None:
        self.adapter.close()
        self.node.close()
        self.sniffer.close()


@pytest.fixture
def rig(channel):
    r = Rig(channel)
    yield r
    r.close()


# -- wire: golden frames (DroneCAN spec: CAN ID, tail byte, multi-frame CRC) -------------

def test_array_command_golden_id_and_tail():
    msg = wire.make_array_command([(1, wire.COMMAND_TYPE_POSITION, math.radians(-12.5))])
    frames = wire.encode_transfer(msg, source_node_id=10, transfer_id=3, priority=8)
    assert len(frames) == 1
    assert frames[0].arbitration_id == 0x0803F20A
    assert frames[0].data[-1] == 0xC3
    assert bytes(frames[0].data[2:4]) == bytes.fromhex("fbb2")     # float16 of -12.5 deg


def test_status_golden_frames_and_crc():
    msg = wire.make_status(1, math.radians(-12.4), speed_rad_s=0.05, power_rating_pct=42)
    frames = wire.encode_transfer(msg, source_node_id=20, transfer_id=31, priority=24)
    assert [f.arbitration_id for f in frames] == [0x1803F314, 0x1803F314]
    assert bytes(frames[0].data) == bytes.fromhex("fd7601edb2ff7f9f")
    assert bytes(frames[1].data) == bytes.fromhex("662a2a7f")


def test_node_status_golden_id():
    frames = wire.encode_transfer(wire.make_node_status(5, 1, 2), 20, 0, 31)
    assert frames[0].arbitration_id == 0x1F015514
    assert frames[0].data[4] == 0x50


@pytest.mark.parametrize("arb_id, expected", [
    (0x0803F20A, wire.CanId(8, False, 10, 1010)),
    (0x1F015514, wire.CanId(31, False, 20, 341)),
    (0x1E01948A, wire.CanId(30, True, 10, 1, True, 20)),
])
def test_parse_can_id(arb_id, expected):
    assert wire.parse_can_id(arb_id) == expected


def test_corrupted_multiframe_is_rejected_and_counted():
    frames = wire.encode_transfer(wire.make_status(0, 0.1), 20, 4, 24)
    bad = bytearray(frames[1].data)
    bad[0] ^= 0x01
    counters = wire.RxCounters()
    rx = wire.Receiver(10, lambda cid: True, counters)
    assert rx.feed(frames[0], 0.0) is None
    assert rx.feed(can.Message(arbitration_id=frames[1].arbitration_id, data=bytes(bad)), 0.0) is None
    assert (counters.partial, counters.malformed, counters.accepted) == (1, 1, 0)


# -- bus config ------------------------------------------------------------------------

@pytest.mark.parametrize("channel_", ["239.74.163.2", "224.0.0.1", "ff15::1", "ff02::1",
                                      "fe80::1", "can0"])
def test_udp_multicast_refuses_unsafe_groups(channel_):
    with pytest.raises(ConfigError):
        CanBusConfig(interface="udp_multicast", channel=channel_, hop_limit=0)


def test_bus_is_one_line_of_config():
    cfg = from_mapping(CanBusConfig, {"interface": "udp_multicast",
                                      "channel": "ff01::6472:6f6e:6563:616e",
                                      "port": 43999, "hop_limit": 0}, "can")
    assert (cfg.interface, cfg.port, cfg.hop_limit) == ("udp_multicast", 43999, 0)
    with pytest.raises(ConfigError):
        from_mapping(CanBusConfig, {"interface": "udp_multicast", "chanel": "ff01::1"}, "can")
    with pytest.raises(ConfigError):
        from_mapping(CanBusConfig, {"interface": "slcan"}, "can")


def test_can_log_file_records_frames(tmp_path, channel):
    path = tmp_path / "run.asc"
    with open_bus(CanBusConfig(interface="virtual", channel=channel, log_file=str(path))) as bus, \
            vbus(channel) as peer:
        peer.send(can.Message(arbitration_id=0x1F015514, data=bytes(8)))
        assert bus.recv(0.1) is not None
        bus.send(can.Message(arbitration_id=0x0803F20A, data=bytes(5)))
    text = path.read_text()
    assert "1F015514x       Rx" in text and "803F20Ax        Tx" in text


# -- clamping right before encoding ---------------------------------------------------

@pytest.mark.parametrize("angle, ctype, positive, expected", [
    (math.radians(10.0), "unitless", True, 10.0 / 35.0),
    (math.radians(10.0), "unitless", False, -10.0 / 35.0),
    (1e9, "unitless", True, 1.0),
    (-math.inf, "unitless", True, -1.0),
    (math.nan, "unitless", True, 0.0),
    (1e9, "position", True, math.radians(35.0)),
    (math.inf, "position", False, -math.radians(35.0)),
    (math.radians(-20.0), "position", True, math.radians(-20.0)),
])
def test_angle_to_wire_is_clamped(angle, ctype, positive, expected):
    assert angle_to_wire(angle, LIM, ctype, positive) == pytest.approx(expected)


@pytest.mark.parametrize("ctype", ["unitless", "position"])
def test_wild_upstream_values_never_reach_the_wire(channel, ctype):
    r = Rig(channel, CanServoConfig(command_type=ctype))
    try:
        limit = 1.0 if ctype == "unitless" else LIM.angle_max_rad
        values = []
        for wild in (1e9, -1e9, math.nan, math.inf, -math.inf, 1e300):
            r.adapter.command(wild)
            r.run(0.1)
            for got in r.sniff():
                if got.can_id.data_type_id == wire.DTID_ARRAY_COMMAND:
                    values += [v for _, _, v in wire.array_command_entries(got.payload)]
        assert len(values) >= 25
        assert all(math.isfinite(v) and abs(v) <= limit * 1.0005 for v in values)
        assert max(abs(v) for v in values) == pytest.approx(limit, rel=1e-3)
        assert r.adapter.stats.commands_nonfinite == 3
        assert abs(r.node.angle_rad) <= LIM.angle_max_rad
    finally:
        r.close()


# -- closed loop through the simulated node -------------------------------------------

@pytest.mark.parametrize("ctype", ["unitless", "position"])
def test_step_slews_at_rate_and_stops_at_command(channel, ctype):
    r = Rig(channel, CanServoConfig(command_type=ctype))
    try:
        r.run(0.2)
        r.adapter.command(math.radians(20.0))
        t0 = r.clock.now()
        t_reach = r.run(6.0, lambda: r.node.angle_rad >= math.radians(19.9))
        assert t_reach - t0 == pytest.approx(19.9 / 5.0, abs=0.05)
        r.run(1.0)
        assert math.degrees(r.adapter.feedback.angle_rad) == pytest.approx(20.0, abs=0.02)
        assert r.adapter.faults == frozenset()
    finally:
        r.close()


def test_80_degree_command_stops_at_35(rig):
    rig.adapter.command(math.radians(-80.0))
    rig.run(8.0)
    assert math.degrees(rig.node.angle_rad) == pytest.approx(-35.0, abs=0.02)
    assert math.degrees(rig.adapter.feedback.angle_rad) == pytest.approx(-35.0, abs=0.02)
    assert rig.adapter.faults == frozenset()
    assert rig.adapter.stats.commands_clamped > 0


def test_sign_convention_switch_flips_only_the_wire(channel):
    r = Rig(channel, CanServoConfig(starboard_positive=False, command_type="position"),
            CanServoNodeConfig(starboard_positive=False))
    try:
        r.adapter.command(math.radians(10.0))
        r.run(3.0)
        assert math.degrees(r.node.angle_rad) == pytest.approx(10.0, abs=0.02)
        assert math.degrees(r.adapter.feedback.angle_rad) == pytest.approx(10.0, abs=0.02)
        status = [g for g in r.sniff() if g.can_id.data_type_id == wire.DTID_ACTUATOR_STATUS]
        assert math.degrees(float(status[-1].payload.position)) == pytest.approx(-10.0, abs=0.02)
    finally:
        r.close()


def test_node_publishes_status_20hz_and_node_status_1hz(rig):
    rig.run(2.0)          # no commands: periodic only
    got = rig.sniff()
    n_status = sum(g.can_id.data_type_id == wire.DTID_ACTUATOR_STATUS
                   and g.can_id.source_node_id == 20 for g in got)
    n_ns = sum(g.can_id.data_type_id == wire.DTID_NODE_STATUS for g in got)
    n_safety = sum(g.can_id.data_type_id in (wire.DTID_SAFETY_STATE, wire.DTID_ARMING_STATUS)
                   for g in got)
    assert n_status == pytest.approx(40, abs=1)
    assert n_ns == 4                  # 2 s, both nodes, first at start
    assert n_safety == 8              # 2 Hz x 2 messages x 2 s
    cmds = [g for g in got if g.can_id.data_type_id == wire.DTID_ARRAY_COMMAND]
    assert cmds == []                 # nothing commanded yet: nothing sent


def test_command_rate_and_priority_follow_ardupilot(rig):
    rig.adapter.command(0.0)
    rig.run(1.0)
    cmds = [g for g in rig.sniff() if g.can_id.data_type_id == wire.DTID_ARRAY_COMMAND]
    assert len(cmds) == 50
    assert {g.can_id.priority for g in cmds} == {8}
    assert [g.transfer_id for g in cmds[:33]] == [i & 31 for i in range(33)]


def test_servo_holds_its_angle_on_command_timeout(rig):
    rig.adapter.command(math.radians(20.0))
    rig.run(2.0)
    rig.adapter.release()
    t_off = rig.clock.now()
    rig.run(0.49)
    assert not rig.node.timed_out
    rig.run(0.05)
    assert rig.node.timed_out
    held = rig.node.angle_rad
    assert math.degrees(held) == pytest.approx(5.0 * (t_off + 0.5 - 0.0), abs=0.3)
    rig.run(3.0)
    assert rig.node.angle_rad == held
    assert rig.adapter.servo_health == wire.HEALTH_WARNING
    assert CanServoFault.SERVO_UNHEALTHY in rig.adapter.faults
    rig.adapter.command(math.radians(20.0))     # commands back: health recovers, moves on
    rig.run(1.5)
    assert not rig.node.timed_out and rig.node.angle_rad > held
    assert CanServoFault.SERVO_UNHEALTHY not in rig.adapter.faults


def test_servo_set_to_centre_returns_amidships_at_its_rate_on_command_timeout(channel):
    r = Rig(channel, node_cfg=CanServoNodeConfig(on_command_loss="centre"))
    try:
        r.adapter.command(math.radians(35.0))
        r.run(8.0)
        assert math.degrees(r.node.angle_rad) == pytest.approx(35.0, abs=0.1)
        r.adapter.release()                       # the autopilot goes silent (e.g. SIGKILL)
        r.run(0.5 + 3.0)
        assert r.node.timed_out
        assert math.degrees(r.node.angle_rad) == pytest.approx(35.0 - 5.0 * 3.0, abs=0.3)   # at 5 deg/s
        r.run(5.0)
        assert r.node.angle_rad == 0.0
    finally:
        r.close()


def test_command_loss_setting_is_checked():
    with pytest.raises(ConfigError, match="on_command_loss"):
        CanServoNodeConfig(on_command_loss="release")


# -- faults ----------------------------------------------------------------------------

def first_fault_time(r: Rig, fault: CanServoFault, seconds: float) -> float | None:
    return r.run(seconds, lambda: fault in r.adapter.faults)


def test_feedback_timeout_detected_at_configured_time(channel):
    r = Rig(channel, node_cfg=CanServoNodeConfig(fault="silent", fault_after_s=1.0))
    try:
        r.adapter.command(math.radians(5.0))
        t = first_fault_time(r, CanServoFault.FEEDBACK_TIMEOUT, 3.0)
        last_status = 1.0 - DT          # last Status published just before the fault
        assert t - last_status == pytest.approx(0.5, abs=DT + 1e-9)
        assert r.adapter.faults == {CanServoFault.FEEDBACK_TIMEOUT}
    finally:
        r.close()


@pytest.mark.parametrize("fault", ["stuck", "slow"])
def test_stuck_or_slow_servo_raises_tracking_error(channel, fault):
    cfg = CanServoConfig(tracking_tolerance_deg=2.0, tracking_slack_s=1.0)
    r = Rig(channel, cfg, CanServoNodeConfig(fault=fault, fault_after_s=1.0))
    try:
        r.adapter.command(math.radians(30.0))
        t = first_fault_time(r, CanServoFault.TRACKING_ERROR, 6.0)
        assert t is not None
        rate = 5.0 if fault == "stuck" else 5.0 * (1 - 0.3)
        bound = 1.0 + 2.0 / rate + 1.0 + 2 * DT      # onset + lag/rate + slack
        assert 1.0 + 1.0 < t <= bound
        assert CanServoFault.FEEDBACK_TIMEOUT not in r.adapter.faults
    finally:
        r.close()


def test_healthy_servo_tracks_without_faults_for_long_manoeuvres(rig):
    for deg in (30, -30, 10, -35, 0):
        rig.adapter.command(math.radians(deg))
        rig.run(3.0)
        assert rig.adapter.faults == frozenset()


def test_servo_offline_after_three_seconds_without_node_status(channel):
    clock = ManualClock()
    with CanServoAdapter(vbus(channel), CanServoConfig(), LIM, clock) as a:
        for _ in range(310):
            a.service(clock.now())
            clock.advance(DT)
        assert {CanServoFault.SERVO_OFFLINE, CanServoFault.FEEDBACK_TIMEOUT} <= a.faults


class _FailingBus(can.BusABC):
    def __init__(self) -> None:
        super().__init__(channel="fail")

    def send(self, msg, timeout=None):
        raise can.CanOperationError("bus off")

    def _recv_internal(self, timeout):
        return None, False


def test_bus_error_becomes_a_fault_not_an_exception():
    clock = ManualClock()
    with CanServoAdapter(WireBus(_FailingBus()), CanServoConfig(), LIM, clock) as a:
        a.command(0.1)
        a.service(0.0)
        assert CanServoFault.BUS_ERROR in a.faults
        assert a.stats.tx_errors >= 1
        clock.advance(0.5)
        a.service(0.5)
        assert a.stats.bus_errors >= 2


# -- robustness: not ours, malformed --------------------------------------------------

def bad_frames(seed: int) -> tuple[list[can.Message], int, int]:
    """Random frames from foreign nodes plus malformed frames from the two peers.

    Returns (frames, expected not_ours at the adapter, expected malformed at the adapter).
    """
    rng = random.Random(seed)
    frames: list[can.Message] = []
    not_ours = 0
    for _ in range(200):                      # foreign sources, any type
        src = rng.choice([n for n in range(1, 128) if n not in (10, 20)])
        arb = (rng.getrandbits(22) << 7) | src
        frames.append(can.Message(arbitration_id=arb, data=rng.randbytes(rng.randint(1, 8))))
        not_ours += 1
    for _ in range(20):                       # 11-bit and remote frames
        frames.append(can.Message(arbitration_id=rng.getrandbits(11), is_extended_id=False,
                                  data=rng.randbytes(8)))
        frames.append(can.Message(arbitration_id=0x1803F314, is_remote_frame=True, dlc=8))
        not_ours += 2
    malformed = 0
    good = wire.encode_transfer(wire.make_status(0, 0.3), 20, 7, 24)
    for i in range(20):                       # Status from the servo: bad CRC
        d = bytearray(good[0].data)
        d[2] ^= 1 << (i % 8)
        frames += [can.Message(arbitration_id=good[0].arbitration_id, data=bytes(d)), good[1]]
        malformed += 1
    for n in range(1, 7):                     # single-frame "Status"/"NodeStatus" of wrong length
        frames.append(can.Message(arbitration_id=0x1803F314, data=rng.randbytes(n) + b"\xc0"))
        malformed += 1
    frames.append(can.Message(arbitration_id=0x1F015514, data=bytes(3) + b"\xc1"))
    frames.append(can.Message(arbitration_id=0x1F015514, data=b""))
    frames.append(good[1])                    # continuation without a start
    malformed += 3
    for n in (1, 2, 3, 5):                    # ArrayCommand from the autopilot: bad length
        frames.append(can.Message(arbitration_id=0x0803F20A, data=rng.randbytes(n) + b"\xc2"))
    return frames, not_ours, malformed


def test_random_and_malformed_frames_change_nothing_and_are_counted(rig, channel):
    rig.adapter.command(math.radians(10.0))
    rig.run(3.0)
    before = rig.adapter.stats
    angle_before = rig.node.angle_rad
    frames, not_ours, malformed = bad_frames(seed=4)
    with vbus(channel) as injector:
        for i, f in enumerate(frames):
            injector.send(f)
            if i % 10 == 0:
                rig.run(DT)
    rig.run(1.0)
    after = rig.adapter.stats
    assert after.rx.not_ours - before.rx.not_ours == not_ours
    assert after.rx.malformed - before.rx.malformed == malformed
    assert rig.node.stats.rx.malformed >= 4
    assert rig.node.angle_rad == angle_before
    assert math.degrees(rig.adapter.feedback.angle_rad) == pytest.approx(10.0, abs=0.02)
    assert rig.adapter.faults == frozenset()


def test_non_finite_and_foreign_commands_are_ignored_by_the_node(rig, channel):
    rig.adapter.command(math.radians(4.0))
    rig.run(1.5)
    with vbus(channel) as inj:
        for v in (math.nan, math.inf):        # same source, non-finite value: rejected
            for f in wire.encode_transfer(wire.make_array_command(
                    [(0, wire.COMMAND_TYPE_POSITION, v)]), 10, 0, 8):
                inj.send(f)
        for f in wire.encode_transfer(wire.make_array_command(
                [(0, wire.COMMAND_TYPE_POSITION, -0.5)]), 33, 0, 8):   # foreign node
            inj.send(f)
        rig.run(0.5)
    assert rig.node.stats.commands_rejected == 2
    assert math.degrees(rig.node.angle_rad) == pytest.approx(4.0, abs=0.02)


def test_both_nodes_answer_get_node_info(rig, channel):
    rig.run(0.1)
    assert rig.adapter.servo_name == "org.shipautopilot.sim_rudder_servo"
    counters = wire.RxCounters()
    rx = wire.Receiver(127, lambda cid: cid.service and cid.dest_node_id == 127, counters)
    names = {}
    with vbus(channel) as tool:
        for dest in (10, 20):
            for f in wire.encode_transfer(wire.make_node_info_request(), 127, 5, 30,
                                          dest_node_id=dest, request=True):
                tool.send(f)
        rig.run(0.05)
        while (m := tool.recv(0.0)) is not None:
            got = rx.feed(m, 0.0)
            if got is not None:
                names[got.can_id.source_node_id] = (str(got.payload.name), got.transfer_id)
    assert names == {10: ("org.shipautopilot.autopilot", 5),
                     20: ("org.shipautopilot.sim_rudder_servo", 5)}


# -- plausibility of the servo's feedback (issue 9, defect 4) ---------------------------------

class Forger:
    """Sends actuator Status frames with the servo's node id from another bus handle (CAN
    has no authentication: anyone can)."""

    def __init__(self, channel: str) -> None:
        self.bus = vbus(channel)
        self.tids = wire.TransferIdCounter()

    def status(self, angle_rad: float) -> None:
        for f in wire.encode_transfer(wire.make_status(0, angle_rad), 20, self.tids.next("st"),
                                      wire.PRIORITY_MEDIUM):
            self.bus.send(f)

    def close(self) -> None:
        self.bus.close()


@pytest.mark.parametrize("forged_rad", [100.0, -100.0, 65504.0, math.radians(36.0 + 3.0)])
def test_status_beyond_the_angle_limit_is_a_fault_not_feedback(rig, channel, forged_rad):
    # any finite angle was taken as feedback: r_hat went to 7,000 deg/s, no fault, no log
    rig.adapter.command(math.radians(10.0))
    rig.run(3.0)
    good = rig.adapter.feedback.angle_rad
    forger = Forger(channel)
    try:
        for _ in range(20):
            forger.status(forged_rad)
            rig.run(0.05)
        st = rig.adapter.stats
        assert st.rx_status_implausible == 20
        assert CanServoFault.FEEDBACK_IMPLAUSIBLE in rig.adapter.faults
        fb = rig.adapter.feedback
        assert abs(fb.angle_rad) <= LIM.angle_max_rad and abs(fb.angle_rad - good) < math.radians(5.0)
        ctl = rig.adapter.control_feedback
        assert ctl is not None and not ctl.healthy
        assert abs(ctl.angle_rad) <= LIM.angle_max_rad            # the command model
    finally:
        forger.close()
    rig.run(3.0)                                                   # the forgery stopped
    assert CanServoFault.FEEDBACK_IMPLAUSIBLE not in rig.adapter.faults
    assert rig.adapter.control_feedback.healthy


def test_status_moving_faster_than_the_servo_can_is_rejected(rig, channel):
    rig.adapter.command(0.0)
    rig.run(2.0)
    forger = Forger(channel)
    try:
        forger.status(math.radians(20.0))           # 20 deg away 10 ms after a real Status at 0
        rig.run(0.05)
    finally:
        forger.close()
    assert rig.adapter.stats.rx_status_implausible == 1
    assert abs(rig.adapter.feedback.angle_rad) < math.radians(0.5)
    assert CanServoFault.FEEDBACK_IMPLAUSIBLE in rig.adapter.faults


def test_a_real_servo_is_never_implausible(rig):
    for cmd_deg in (35.0, -35.0, 12.0, -80.0, 0.0):
        rig.adapter.command(math.radians(cmd_deg))
        rig.run(16.0)
    st = rig.adapter.stats
    assert st.rx_status_implausible == 0 and st.rx_status > 1000
    assert not rig.adapter.faults


def test_a_servo_clock_standing_still_does_not_make_a_real_servo_implausible(channel):
    """SITL: the servo clock is the control clock, which follows the simulator's frames; while
    the simulator holds its time (before the start) the servo node still answers and turns,
    so Status after Status arrives with no servo time between them. A real servo turning at
    its rate must pass (it was 'moved 1.5 deg in 0.000 s, faster than the servo': seen at the
    start of SITL runs, and with the servo failsafe that meant HOLD)."""
    servo_clock = ManualClock()                  # held: never moves here
    r = Rig(channel)
    r.adapter.close()
    r.adapter = CanServoAdapter(vbus(channel), CanServoConfig(), LIM, r.clock, servo_clock=servo_clock)
    try:
        r.adapter.command(math.radians(30.0))
        for _ in range(40):                      # the held simulator's 5 Hz servo service
            r.adapter.service(r.clock.now())
            r.node.service(r.clock.now(), 0.2)
            r.clock.advance(0.2)
        r.adapter.service(r.clock.now())
        st = r.adapter.stats
        assert st.rx_status_implausible == 0 and st.rx_status >= 30
        assert math.degrees(r.adapter.feedback.angle_rad) == pytest.approx(30.0, abs=0.5)
        assert CanServoFault.FEEDBACK_IMPLAUSIBLE not in r.adapter.faults
    finally:
        r.close()


def test_on_step_timing_sends_one_command_per_step_and_none_between(channel):
    # lockstep SITL: the simulator takes the first ArrayCommand after a sample as the answer
    # to it, so nothing periodic may come between two control steps
    r = Rig(channel, CanServoConfig(command_timing="on_step"))
    try:
        r.run(0.5)
        assert [g for g in r.sniff() if g.can_id.data_type_id == wire.DTID_ARRAY_COMMAND] == []
        for deg in (5.0, -10.0, 40.0):
            r.adapter.command(math.radians(deg))
        r.run(1.0)                                   # 100 services: no repeat
        cmds = [g for g in r.sniff() if g.can_id.data_type_id == wire.DTID_ARRAY_COMMAND]
        values = [v for g in cmds for _a, _c, v in wire.array_command_entries(g.payload)]
        assert values == pytest.approx([5.0 / 35.0, -10.0 / 35.0, 1.0], abs=1e-3)   # float16, clamped
        assert r.adapter.stats.tx_commands == 3
    finally:
        r.close()


def test_command_timing_is_checked():
    with pytest.raises(ConfigError, match="command_timing"):
        CanServoConfig(command_timing="sometimes")


def test_a_servo_clock_lagging_the_simulator_does_not_make_a_turning_servo_implausible(channel):
    """SITL free-running at 15x: the servo clock (the newest position frame read) lags the
    simulator's time by up to half a second of ship time under load, while the servo's Status
    is of the simulator's newest instant. A servo turning at its rate must pass (a loaded host
    had 'moved 2.0 deg in 0.100 s' and the servo failsafe put AUTO to HOLD); a jump no servo
    can make must still be refused."""
    import random as _random
    rnd = _random.Random(4)
    servo_clock = ManualClock()
    r = Rig(channel)
    r.adapter.close()
    r.adapter = CanServoAdapter(vbus(channel), CanServoConfig(), LIM, r.clock, servo_clock=servo_clock)
    speed, wall_dt = 15.0, 0.01
    try:
        sim_t = 0.0
        for i in range(300):                           # 3 s wall, 45 s of ship time
            if i >= 30 and i % 50 == 0:                # after the speed-up's first 0.25 s window
                r.adapter.command(math.radians(30.0 if (i // 50) % 2 == 0 else -30.0))
            elif i == 0:
                r.adapter.command(0.0)
            r.adapter.service(r.clock.now())
            r.node.service(r.clock.now(), wall_dt * speed)   # the servo turns in ship time
            sim_t += wall_dt * speed
            servo_clock.sleep_until(sim_t - rnd.uniform(0.0, 0.5))   # frames read late, by a varying lag
            r.clock.advance(wall_dt)
        st = r.adapter.stats
        assert st.rx_status > 50 and st.rx_status_implausible == 0, st
        assert CanServoFault.FEEDBACK_IMPLAUSIBLE not in r.adapter.faults
        # a forged Status 20 deg away, 10 ms after the last: beyond any speed-up's allowance
        forged = wire.make_status(0, r.adapter.feedback.angle_rad + math.radians(20.0))
        for tid in (5, 6):                             # one of them differs from the node's last
            for f in wire.encode_transfer(forged, 20, tid, 24):
                r.sniffer.send(f)
        r.clock.advance(wall_dt)
        servo_clock.sleep_until(sim_t + wall_dt * speed)
        r.adapter.service(r.clock.now())
        assert r.adapter.stats.rx_status_implausible >= 1
    finally:
        r.close()


def test_reused_array_command_sends_the_frames_a_fresh_one_would(channel):
    """The adapter sets its one ArrayCommand in place (built once): each command's frames are
    byte for byte those of a message built afresh with the same value and transfer id."""
    r = Rig(channel, CanServoConfig(command_timing="on_step"))
    try:
        r.adapter.service(0.0)
        r.sniff()
        for tid, deg in enumerate((3.0, -17.5, 35.0, 0.0, 90.0)):
            r.adapter.command(math.radians(deg))
            sent = [m for m in iter(lambda: r.sniffer.recv(0.0), None)
                    if wire.parse_can_id(m.arbitration_id).data_type_id == wire.DTID_ARRAY_COMMAND]
            value = max(-1.0, min(1.0, deg / 35.0))
            fresh = wire.encode_transfer(wire.make_array_command([(0, wire.COMMAND_TYPE_UNITLESS, value)]),
                                         10, tid, 8)
            assert [bytes(m.data) for m in sent] == [bytes(m.data) for m in fresh]
            assert [m.arbitration_id for m in sent] == [m.arbitration_id for m in fresh]
    finally:
        r.close()
