"""Robustness of the autopilot process as a MAVLink vehicle (real subprocess, loopback UDP).

- an interrupted upload is retried by the vehicle, then cancelled, and leaves the
  previous mission intact; a second uploader meanwhile is DENIED;
- garbage bytes, unknown messages and every command id in a sweep (NaN params) never
  crash it, and every command gets exactly one COMMAND_ACK;
- a restart mid-mission resumes the same mission at the same item.

Position comes from the kinematic feeder of vehicle_harness (straight to the current
item; not a ship model) at 10x real time.
"""
from __future__ import annotations

import math
import os
import random
import socket
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from vehicle_harness import Client, Feeder, VehicleProcess, as_mission, mission_items  # noqa: E402

pytestmark = pytest.mark.timeout(60)


def _items_equal(got, items):
    assert len(got) == len(items)
    for it, m in list(zip(items, got))[1:]:
        assert (m.x, m.y) == (int(round(it["lat"] * 1e7)), int(round(it["lon"] * 1e7)))


def test_interrupted_upload_keeps_previous_mission(tmp_path):
    v = VehicleProcess(tmp_path).start()
    client = Client(v.gcs_port)
    other = Client(0, sysid=254, compid=190, url=f"udpout:127.0.0.1:{v.gcs2_port}")
    try:
        client.wait_heartbeat()
        first = mission_items(3, spacing_m=100.0)
        assert client.upload_mission(as_mission(first)) == 0
        second = mission_items(6, spacing_m=300.0)
        t0 = time.monotonic()
        assert client.upload_mission(as_mission(second), stop_at_seq=3) is None   # we stop answering at item 3
        # a second GCS trying to upload meanwhile is refused
        other.heartbeat()
        other.conn.mav.mission_count_send(1, 1, 2, 0)
        denied = other.recv("MISSION_ACK", 3.0)
        assert denied is not None and denied.type == 14          # MAV_MISSION_DENIED
        # the vehicle re-requests item 3, then gives up with OPERATION_CANCELLED
        retries, cancelled = 0, None
        end = time.monotonic() + 8.0
        while time.monotonic() < end and cancelled is None:
            m = client.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], 0.5)
            if m is None:
                continue
            if m.get_type() == "MISSION_ACK":
                cancelled = m
            elif m.seq == 3:
                retries += 1
        assert cancelled is not None and cancelled.type == 15, "upload not cancelled"
        assert retries >= 3
        assert 2.0 <= time.monotonic() - t0 <= 8.0
        _items_equal(client.download_mission(), first)
        assert client.stats.misaddressed == 0
    finally:
        client.close()
        other.close()
        rc = v.stop()
    assert rc == 0, v.log_text()[-3000:]


def test_garbage_and_command_sweep_never_crash(tmp_path):
    v = VehicleProcess(tmp_path).start()
    client = Client(v.gcs_port)
    rng = random.Random(5)
    try:
        client.wait_heartbeat()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for _ in range(300):        # random datagrams, some starting like MAVLink frames
            head = rng.choice([b"", b"\xfd", b"\xfe", b"\xfd\x09\x00\x00"])
            sock.sendto(head + os.urandom(rng.randint(0, 280)), ("127.0.0.1", v.gcs2_port))
            sock.sendto(head + os.urandom(rng.randint(0, 280)), ("127.0.0.1", v.nav_port))
        sock.close()
        mav = client.conn.mav
        # odd but well-formed messages
        mav.mission_request_int_send(1, 1, 999, 0)
        assert client.recv("MISSION_ACK", 3.0).type == 13        # INVALID_SEQUENCE
        mav.mission_item_int_send(1, 1, 5, 3, 16, 0, 1, 0, 0, 0, 0, 1, 1, 0, 0)   # no upload open
        mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, 9)
        mav.param_request_read_send(1, 1, b"", 9999)
        mav.manual_control_send(1, 30000, -30000, 0, 0, 0)
        mav.set_position_target_global_int_send(0, 1, 1, 6, 0, 900000000, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        mav.mission_count_send(1, 1, 60000, 0)                    # more than the store holds
        assert client.recv("MISSION_ACK", 3.0).type == 4          # NO_SPACE
        mav.mission_count_send(1, 1, 3, 1)                        # fence: not supported
        assert client.recv("MISSION_ACK", 3.0).type == 3
        mav.set_mode_send(1, 1, 99)                               # unknown mode
        ack = client.recv("COMMAND_ACK", 3.0, lambda m: m.command == 11)
        assert ack is not None and ack.result != 0
        # command sweep: every id answered exactly once, NaN params everywhere
        ids = sorted(set(list(range(0, 600, 7)) + [16, 20, 176, 178, 179, 192, 193, 224, 246, 300,
                                                   400, 410, 510, 511, 512, 520, 31000]))
        for cmd in ids:
            mav.command_long_send(1, 1, cmd, 0, *([math.nan] * 7))
            mav.command_int_send(1, 1, 6, cmd, 0, 0, math.nan, math.nan, math.nan, math.nan, 0, 0, math.nan)
        acks: dict[int, int] = {}
        end = time.monotonic() + 8.0
        while time.monotonic() < end and sum(acks.values()) < 2 * len(ids):
            m = client.recv("COMMAND_ACK", 0.5)
            if m is not None and m.command in ids:
                acks[m.command] = acks.get(m.command, 0) + 1
                assert (m.target_system, m.target_component) == (255, 190)
        missing = [c for c in ids if acks.get(c, 0) != 2]
        assert not missing, missing
        assert v.alive()
        hb = client.wait_heartbeat(3.0)
        assert hb.custom_mode in (0, 4, 10, 11, 15)
    finally:
        client.close()
        rc = v.stop()
    assert rc == 0, v.log_text()[-3000:]
    assert "Traceback" not in v.log_text()


def test_restart_mid_mission_resumes_same_item(tmp_path):
    v = VehicleProcess(tmp_path)
    v.start()
    items = mission_items(6, spacing_m=200.0)
    feeder = Feeder(v.nav_port, v.gcs2_port, speed_mps=10.0, sim_dt_s=0.5, real_dt_s=0.025)
    feeder.waypoints = {i: (it["lat"], it["lon"]) for i, it in enumerate(items)}
    feeder.start()
    client = Client(v.gcs_port)
    try:
        client.wait_heartbeat()
        assert client.upload_mission(as_mission(items)) == 0
        time.sleep(0.3)
        assert client.command(176, 1, 10).result == 0
        assert client.command(400, 1).result == 0
        end = time.monotonic() + 20
        while time.monotonic() < end and feeder.reached[-1:] != [2]:
            time.sleep(0.05)
        assert feeder.reached == [1, 2]
        assert v.stop() == 0                                      # SIGTERM mid-mission
        time.sleep(0.3)
        seq_before = feeder.current_seq
        assert seq_before == 3
        feeder.reached.clear()
        client.drain()
        v.start()                                                 # same state dir and ports
        client.wait_heartbeat()
        mc = client.recv("MISSION_CURRENT", 5.0)
        assert mc is not None and mc.seq == 3 and mc.total == 6
        _items_equal(client.download_mission(), items)
        assert feeder.is_alive()
        # AUTO needs a position: the restarted process has its first fix only after the
        # feeder's next samples arrive (it refused AUTO when asked within 0.3 s, 2 of 8 runs)
        assert client.recv("GLOBAL_POSITION_INT", 10.0) is not None, "no position after the restart"
        # and the feeder's monitor link known to the new process (its udpin learns the address
        # from the monitor's 1 Hz heartbeat): else MISSION_ITEM_REACHED of item 3, reached at
        # the first step (the boat coasted onto it while the vehicle restarted), goes nowhere
        restarted = time.monotonic()
        end = time.monotonic() + 5
        while time.monotonic() < end and feeder.last_heartbeat < restarted:
            time.sleep(0.05)
        assert feeder.last_heartbeat >= restarted, "the restarted vehicle never reached the monitor link"
        ack = client.command(176, 1, 10)
        assert ack is not None and ack.result == 0, list(client.texts)
        assert client.command(400, 1).result == 0
        end = time.monotonic() + 30
        while time.monotonic() < end and feeder.reached[-1:] != [6]:
            time.sleep(0.05)
        assert feeder.reached == [3, 4, 5, 6], feeder.reached
    finally:
        client.close()
        feeder.stop()
        rc = v.stop()
    assert rc == 0, v.log_text()[-3000:]
