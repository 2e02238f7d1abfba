"""The DroneCAN receive path: our transfer bookkeeping and the containment of library errors."""
from __future__ import annotations

import can
import pytest

from autopilot import dronecan_wire as wire
from autopilot.dronecan_wire import Frame, TransferAssembler

SERVO = 20
STATUS_ID = (wire.PRIORITY_MEDIUM << 24) | (wire.DTID_ACTUATOR_STATUS << 8) | SERVO


def _frame(tail: int, payload: bytes = b"\x01\x02") -> Frame:
    return Frame(STATUS_ID, payload + bytes([tail]))


def _accept(cid: wire.CanId) -> bool:
    return cid.source_node_id == SERVO


def test_unfinished_transfer_expires_on_the_callers_clock():
    asm = TransferAssembler(timeout_s=2.0)
    assert asm.receive(_frame(0x80 | 3), now_s=10.0) == (None, 0)
    assert len(asm) == 1 and asm.active((STATUS_ID, 3))
    assert asm.expire(11.9) == 0 and len(asm) == 1
    assert asm.expire(12.1) == 1 and len(asm) == 0
    assert asm.expire(20.0) == 0


def test_many_unfinished_transfers_are_expired_together():
    # dronecan 1.0.27 raised RuntimeError here (deleting from the dict it iterated)
    asm = TransferAssembler(timeout_s=1.0)
    for tid in range(20):
        asm.receive(Frame(STATUS_ID + (tid << 8 if tid % 2 else 0), bytes([0x80 | tid])), now_s=0.0)
    assert asm.expire(5.0) == 20 and len(asm) == 0


def test_start_frames_are_bounded_oldest_first():
    asm = TransferAssembler(timeout_s=100.0, max_active=4)
    for tid in range(4):
        assert asm.receive(_frame(0x80 | tid), now_s=float(tid)) == (None, 0)
    assert asm.receive(_frame(0x80 | 9), now_s=5.0) == (None, 1)
    assert len(asm) == 4 and not asm.active((STATUS_ID, 0)) and asm.active((STATUS_ID, 9))


def test_a_transfer_completes_and_a_restart_replaces_it():
    asm = TransferAssembler()
    asm.receive(_frame(0x80 | 1, b"a"), 0.0)
    asm.receive(_frame(0x80 | 1, b"b"), 0.1)                     # start again: restart
    frames, _ = asm.receive(_frame(0x40 | 0x20 | 1, b"c"), 0.2)   # end (toggle set)
    assert [bytes(f.bytes[:-1]) for f in frames] == [b"b", b"c"]
    assert len(asm) == 0


def test_receiver_counts_an_expired_half_transfer():
    c = wire.RxCounters()
    rx = wire.Receiver(10, _accept, c)
    msg = can.Message(arbitration_id=STATUS_ID, is_extended_id=True, data=bytes([1, 2, 3, 4, 5, 6, 7, 0x83]))
    assert rx.feed(msg, 0.0) is None
    status = wire.encode_transfer(wire.make_status(0, 0.1), SERVO, 4, wire.PRIORITY_MEDIUM)
    assert len(status) == 2
    assert rx.feed(status[0], 3.0) is None        # 3 s later: the half transfer is dropped
    got = rx.feed(status[1], 3.0)
    assert got is not None and got.payload.position == pytest.approx(0.1, abs=1e-4)   # float16 on the wire
    assert (c.frames, c.partial, c.expired, c.accepted, c.library_errors) == (3, 2, 1, 1, 0)


def test_an_exception_while_handling_a_frame_is_counted_not_raised():
    def accept(cid):
        raise RuntimeError("library trouble")

    c = wire.RxCounters()
    rx = wire.Receiver(10, accept, c)
    msg = can.Message(arbitration_id=STATUS_ID, is_extended_id=True, data=bytes([0xC0]))
    assert rx.feed(msg, 0.0) is None
    assert rx.feed(msg, 0.1) is None
    assert c.library_errors == 2 and c.frames == 2


# -- the control path's codec without pydronecan (Status, one-entry ArrayCommand) ------------------

import math as _math
import random as _random

from dronecan.transport import Transfer as _Transfer
from dronecan.transport import f16_from_f32 as _lib_f16

from autopilot.links.can_bus import CanBusConfig, open_bus


def _library_frames(payload, source: int, tid: int, priority: int) -> list[tuple[int, bytes]]:
    t = _Transfer(payload=payload, source_node_id=source, transfer_id=tid, transfer_priority=priority,
                  service_not_message=False)
    return [(f.message_id, bytes(f.bytes)) for f in t.to_frames()]


def _frames(msgs) -> list[tuple[int, bytes]]:
    return [(m.arbitration_id, bytes(m.data)) for m in msgs]


@pytest.mark.parametrize("x", [0.0, -0.0, 1.0, -1.0, 0.1234, 65504.0, 65519.99, 65520.0, 1e6, -1e6,
                               _math.inf, -_math.inf, _math.nan, 6e-5, 5.96e-8, 2.9e-8, 1e-8, 3.4e38])
def test_float16_bits_as_libuavcan_rounds_them(x):
    assert wire.f16_bits(x) == _lib_f16(x)


def test_float16_bits_on_many_values():
    rng = _random.Random(7)
    xs = [rng.uniform(-2.0, 2.0) for _ in range(5000)] + [10 ** rng.uniform(-9, 4.8) for _ in range(2000)]
    assert [wire.f16_bits(x) for x in xs] == [_lib_f16(x) for x in xs]


def test_beyond_float32_saturates_instead_of_raising():
    assert wire.f16_bits(1e39) == 0x7C00 and wire.f16_bits(-1e39) == 0xFC00


def test_status_and_command_frames_equal_pydronecans():
    rng = _random.Random(3)
    for i in range(500):
        st = wire.make_status(rng.randrange(256), rng.uniform(-1.0, 1.0),
                              rng.choice([_math.nan, rng.uniform(-0.2, 0.2)]))
        assert _frames(wire.encode_transfer(st, 20, i % 32, 24)) == _library_frames(st, 20, i % 32, 24)
        assert _frames(wire.encode_status(20, i % 32, 24, int(st.actuator_id), float(st.position),
                                          float(st.speed))) == _library_frames(st, 20, i % 32, 24)
        cmd = wire.make_array_command([(rng.randrange(256), rng.choice([0, 1]), rng.uniform(-1.0, 1.0))])
        assert _frames(wire.encode_transfer(cmd, 10, i % 32, 8)) == _library_frames(cmd, 10, i % 32, 8)
    two = wire.make_array_command([(0, 0, 0.5), (1, 0, -0.5)])       # two frames: the library's path
    assert _frames(wire.encode_transfer(two, 10, 1, 8)) == _library_frames(two, 10, 1, 8)


def test_the_fast_decoder_reads_what_the_library_reads():
    counters = wire.RxCounters()
    rx = wire.Receiver(0, lambda cid: True, counters)
    st = wire.make_status(2, 0.4321, -0.05)
    got = [rx.feed(f, 0.0) for f in wire.encode_transfer(st, 20, 9, 24)][-1]
    assert got.transfer_id == 9 and got.payload.actuator_id == 2 and got.payload.power_rating_pct == 127
    assert got.payload.position == pytest.approx(0.4321, abs=2e-4) and _math.isnan(got.payload.force)
    assert got.payload.speed == pytest.approx(-0.05, abs=1e-4)
    cmd = wire.make_array_command([(0, wire.COMMAND_TYPE_POSITION, 0.3)])
    got = rx.feed(wire.encode_transfer(cmd, 10, 4, 8)[0], 0.0)
    assert wire.array_command_entries(got.payload) == [(0, 1, pytest.approx(0.3, abs=2e-4))]
    assert counters.accepted == 2 and counters.malformed == 0


def test_a_status_with_a_bad_crc_is_malformed():
    counters = wire.RxCounters()
    rx = wire.Receiver(0, lambda cid: True, counters)
    first, second = wire.encode_status(20, 3, 24, 0, 0.2)
    bad = can.Message(arbitration_id=first.arbitration_id, is_extended_id=True,
                      data=bytes([first.data[0] ^ 0x01]) + bytes(first.data[1:]))
    assert rx.feed(bad, 0.0) is None and rx.feed(second, 0.0) is None
    assert counters.malformed == 1 and counters.accepted == 0


def test_which_buses_have_a_descriptor():
    """udp_multicast (and socketcan) can be waited on; python-can's virtual bus cannot."""
    udp = open_bus(CanBusConfig(interface="udp_multicast", channel="ff01::6472:6f6e:7465:7374",
                                port=None, hop_limit=0))
    virtual = open_bus(CanBusConfig(interface="virtual", channel="test-fileno"))
    try:
        assert isinstance(udp.fileno(), int) and udp.fileno() >= 0
        assert virtual.fileno() is None
    finally:
        udp.close()
        virtual.close()
    assert udp.fileno() is None                        # closed
