"""The .tlog (links/mavlink/tlog.py): every packet in and out, readable by pymavlink's log reader."""
from __future__ import annotations

import struct

import pytest
from mavlink_bench import T0_S, NavStub, Pipe, Rudder, make_modes

from autopilot.clock import ManualClock
from autopilot.config import AutopilotConfig
from autopilot.links.mavlink import MavlinkConfig, MavlinkVehicle
from autopilot.links.mavlink.tlog import TlogWriter
from autopilot.mavlink_wire import mavutil
from autopilot.mission import MissionStore
from autopilot.params import ParamStore

WALL_S = 1_700_000_000.25


def test_stamp_is_big_endian_unix_microseconds(tmp_path):
    w = TlogWriter(tmp_path / "a" / "x.tlog", lambda: WALL_S)
    w.write(b"\xfdabc")
    w.close()
    w.close()                                        # idempotent
    w.write(b"late")                                 # after close: dropped, not raised
    raw = (tmp_path / "a" / "x.tlog").read_bytes()
    assert struct.unpack(">Q", raw[:8])[0] == int(WALL_S * 1e6) & ~3 and raw[8:] == b"\xfdabc"
    assert w.errors == 0


def test_vehicle_logs_both_directions_and_pymavlink_reads_it(tmp_path):
    path = tmp_path / "logs" / "run.tlog"
    pipe = Pipe()
    mission = MissionStore(None)
    _ctx, manager = make_modes(mission)
    vehicle = MavlinkVehicle(MavlinkConfig(links=("pipe:0",)), manager, mission, ParamStore(AutopilotConfig()),
                             NavStub(), Rudder(), ManualClock(T0_S), ManualClock(T0_S), boot_s=T0_S,
                             tlog_path=path, wall_time_s=lambda: WALL_S, connect=lambda url, sysid: pipe.connect(sysid))
    pipe.gcs.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    vehicle.service()
    sent = [m.get_type() for m in pipe.received()]
    vehicle.close()
    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    got = []
    while (m := log.recv_msg()) is not None:
        got.append((m.get_srcSystem(), m.get_type(), m._timestamp))
    assert got[0][:2] == (255, "COMMAND_LONG") and got[0][2] == pytest.approx(WALL_S, abs=1e-5)
    assert [t for s, t, _ in got if s == 1] == sent          # everything we sent, in order
    assert "COMMAND_ACK" in sent and len(got) == len(sent) + 1

