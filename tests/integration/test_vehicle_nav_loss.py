"""A dead simulator is visible with `nav.clock: sim` (issue 9, defect 5; docs/reliability.md).

The autopilot process runs AUTO with the kinematic feeder of vehicle_harness as its
simulator (GLOBAL_POSITION_INT + ATTITUDE from sysid 250, its own time in time_boot_ms,
10x real time). When the feeder stops, simulator time stops with it: before, nothing
ever went stale (the rudder kept its demand, position was still reported as current, no
STATUSTEXT). Now liveness is judged on the monotonic clock too: within about a second
the position leaves telemetry, SYS_STATUS drops the GPS bit, the rudder goes amidships and
a STATUSTEXT says why.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from vehicle_harness import Client, Feeder, VehicleProcess, as_mission, mission_items  # noqa: E402

pytestmark = pytest.mark.timeout(60)

GPS_BIT = 0x20                 # MAV_SYS_STATUS_SENSOR_GPS


def test_dead_simulator_is_seen_in_real_time(tmp_path):
    v = VehicleProcess(tmp_path)
    v.extra = {"nav": {"stale_after_s": 1.0}}
    v.start()
    items = mission_items(6, spacing_m=400.0)
    feeder = Feeder(v.nav_port, v.gcs2_port, speed_mps=5.0, sim_dt_s=0.5, real_dt_s=0.05)
    feeder.waypoints = {i: (it["lat"], it["lon"]) for i, it in enumerate(items)}
    feeder.start()
    client = Client(v.gcs_port)
    stopped = False
    try:
        client.wait_heartbeat()
        assert client.upload_mission(as_mission(items)) == 0
        time.sleep(0.3)
        assert client.command(176, 1, 10).result == 0              # AUTO
        assert client.command(400, 1).result == 0                  # arm
        assert client.recv("GLOBAL_POSITION_INT", 3.0) is not None
        time.sleep(1.0)
        feeder.stop()                                              # the simulator dies
        stopped = True
        t_dead = time.monotonic()
        text = client.recv("STATUSTEXT", 5.0, lambda m: "no position" in m.text)
        assert text is not None, "no STATUSTEXT about the lost position"
        t_text = time.monotonic() - t_dead
        assert t_text < 2.5, t_text
        client.drain()
        assert client.recv("GLOBAL_POSITION_INT", 1.5) is None     # no longer reported as current
        st = client.recv("SYS_STATUS", 3.0)
        assert st is not None and not st.onboard_control_sensors_health & GPS_BIT
        pwm = client.recv("SERVO_OUTPUT_RAW", 3.0)
        assert pwm is not None and pwm.servo1_raw == 1500           # rudder amidships
        assert v.alive()
    finally:
        client.close()
        if not stopped:
            feeder.stop()
        rc = v.stop()
    assert rc == 0, v.log_text()[-3000:]
