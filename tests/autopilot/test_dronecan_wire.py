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
