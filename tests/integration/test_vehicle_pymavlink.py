"""The autopilot process against a pymavlink ground station over loopback UDP.

Position comes from the kinematic feeder of vehicle_harness (moves straight to the
current item; not a ship model), with time_boot_ms carrying feeder time at 10x real time.
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from vehicle_harness import Client, Feeder, VehicleProcess, as_mission, mission_items

pytestmark = pytest.mark.timeout(60)

MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_ARM = 400


@pytest.fixture
def vehicle(tmp_path):
    v = VehicleProcess(tmp_path).start()
    feeder = Feeder(v.nav_port, v.gcs2_port, speed_mps=20.0, sim_dt_s=0.5, real_dt_s=0.025)
    feeder.start()
    client = Client(v.gcs_port)
    yield v, feeder, client
    client.close()
    feeder.stop()
    rc = v.stop()
    assert rc == 0, v.log_text()[-3000:]


def test_identity_commands_mission_params_and_auto(vehicle):
    v, feeder, client = vehicle
    hb = client.wait_heartbeat()
    assert (hb.type, hb.autopilot, hb.get_srcComponent()) == (11, 3, 1)
    assert hb.custom_mode == 4 and hb.base_mode & 1

    # AUTOPILOT_VERSION via REQUEST_MESSAGE: ACK addressed to us, then the message
    ack = client.command(MAV_CMD_REQUEST_MESSAGE, 148)
    assert ack.result == 0 and (ack.target_system, ack.target_component) == (255, 190)
    ver = client.recv("AUTOPILOT_VERSION", 3.0)
    assert ver is not None and ver.capabilities & 4 and ver.capabilities & 8192

    # unknown command: UNSUPPORTED, and a retransmission is answered again
    assert client.command(31999, 1.0).result == 3
    assert client.command(31999, 1.0, confirmation=1).result == 3
    # NaN params do not break anything
    assert client.command(MAV_CMD_REQUEST_MESSAGE, math.nan).result == 3

    # mission upload (home + 6) and download back identical
    items = mission_items(6)
    result = client.upload_mission(as_mission(items))
    assert result == 0, result
    assert client.stats.misaddressed == 0                     # every request addressed to us
    got = client.download_mission()
    assert len(got) == 7
    for it, m in zip(items[1:], got[1:]):
        assert (m.command, m.frame, m.x, m.y, m.z) == (it["command"], it["frame"], int(round(it["lat"] * 1e7)),
                                                       int(round(it["lon"] * 1e7)), it["z"])
        assert m.param2 == it["p"][1] and math.isnan(m.param4)
    assert got[1].current == 1

    # parameters: list, read, set (echo with the value in effect), refused set keeps old
    client.conn.mav.param_request_list_send(1, 1)
    values = {}
    count = None
    end = time.monotonic() + 5
    while time.monotonic() < end and (count is None or len(values) < count):
        m = client.recv("PARAM_VALUE", 1.0)
        if m is not None:
            values[m.param_index] = m
            count = m.param_count
    assert count is not None and len(values) == count and set(values) == set(range(count))
    names = {m.param_id for m in values.values()}
    assert "WP_RADIUS" in names and all(len(n) <= 16 for n in names)
    assert client.param_set("WP_RADIUS", 123.0) == pytest.approx(123.0)     # the echo's value
    assert client.param_set("WP_RADIUS", -5.0) == pytest.approx(123.0)      # refused: old value

    # telemetry rate by SET_MESSAGE_INTERVAL: GLOBAL_POSITION_INT at 10 Hz (default 4)
    assert client.command(511, 33, 100_000).result == 0
    client.drain()
    t0 = time.monotonic()
    n = 0
    while time.monotonic() - t0 < 2.0:
        if client.recv("GLOBAL_POSITION_INT", 0.2) is not None:
            n += 1
    assert 15 <= n <= 25, n
    assert client.command(511, 99999, 100_000).result == 3     # a message we do not produce
    home = client.recv("HOME_POSITION", 5.0)
    assert home is not None and home.latitude == int(round(items[0]["lat"] * 1e7))

    # mode AUTO, arm: the boat goes round the mission, every item reported reached once
    feeder.waypoints = {i: (it["lat"], it["lon"]) for i, it in enumerate(items)}
    time.sleep(0.5)
    assert client.command(MAV_CMD_DO_SET_MODE, 1, 10).result == 0
    assert client.command(MAV_CMD_ARM, 1).result == 0
    hb = client.recv("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1 and m.base_mode & 128)
    assert hb is not None and hb.custom_mode == 10
    end = time.monotonic() + 30
    while time.monotonic() < end and feeder.reached[-1:] != [6]:
        time.sleep(0.1)
    assert feeder.reached == [1, 2, 3, 4, 5, 6], (feeder.reached, feeder.texts)
    mc = client.recv("MISSION_CURRENT", 3.0, lambda m: m.mission_state == 5)
    assert mc is not None and mc.seq == 6 and mc.total == 6
    hb = client.recv("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1 and m.custom_mode == 4)
    assert hb is not None, "did not switch to HOLD at the end of the mission"
    # controller internals for plotting, and the rudder output
    names = set()
    end = time.monotonic() + 3
    while time.monotonic() < end and len(names) < 3:
        m = client.recv("NAMED_VALUE_FLOAT", 0.5)
        if m is not None:
            names.add(m.name)
    assert names == {"psi_d_deg", "r_hat_dps", "f_hat_dps2"}
    servo = client.recv("SERVO_OUTPUT_RAW", 3.0)
    assert servo is not None and 1000 <= servo.servo1_raw <= 2000
    texts = [m.text for m in client.seen if m.get_type() == "STATUSTEXT"]
    assert any("Reached waypoint #6" in t for t in texts) and any("Mission complete" in t for t in texts)
