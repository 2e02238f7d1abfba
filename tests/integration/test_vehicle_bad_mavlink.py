"""Bad MAVLink datagrams against the autopilot process (issue 9, defect 9; docs/reliability.md).

One truncated frame made the vehicle deaf while a ground station sent 20 requests/s:
pymavlink's stream parser took the following datagrams as the frame's missing tail. Now
each datagram is parsed on its own: every request after the truncated one is answered.
"""
from __future__ import annotations

import socket
import sys
import time
from pathlib import Path

import pytest

from autopilot.mavlink_wire import dialect as M

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from vehicle_harness import Client, VehicleProcess  # noqa: E402

pytestmark = pytest.mark.timeout(60)

REQUESTS = 20                   # at 20 Hz: one second of a ground station's requests


def test_truncated_frames_cost_only_their_own_datagram(tmp_path):
    v = VehicleProcess(tmp_path, extra={"nav": {"clock": "monotonic"}})
    v.start()
    client = Client(0, url=f"udpout:127.0.0.1:{v.gcs2_port}")       # the vehicle's udpin link
    client.heartbeats = True                      # 1 Hz: the vehicle answers whoever it heard last
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = M.MAVLink(None, srcSystem=255, srcComponent=190)
    try:
        client.wait_heartbeat()
        frame = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                               M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0).pack(tx)
        lost = []
        for cut in (1, 6, 10, len(frame) - 1):
            client.drain()
            raw.sendto(frame[:cut], ("127.0.0.1", v.gcs2_port))           # the truncated one
            for i in range(REQUESTS):
                client.conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                  M.MAVLINK_MSG_ID_SYSTEM_TIME, 0, 0, 0, 0, 0, 0)
                time.sleep(1.0 / REQUESTS)
            acks = 0
            end = time.monotonic() + 2.0
            while time.monotonic() < end and acks < REQUESTS:
                m = client.recv("COMMAND_ACK", 0.2, lambda m: m.command == M.MAV_CMD_REQUEST_MESSAGE)
                acks += m is not None
            lost.append(REQUESTS - acks)
        assert lost == [0, 0, 0, 0], lost
        assert v.alive()
    finally:
        raw.close()
        client.close()
        rc = v.stop()
    assert rc == 0, v.log_text()[-3000:]
