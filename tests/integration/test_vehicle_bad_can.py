"""Bad CAN input against the autopilot process (issue 9, defect 2; docs/reliability.md).

One start-of-transfer actuator Status frame with the servo's node id (priority 16) that
never completes -- what a servo that loses power mid-transfer leaves on the bus -- made
dronecan's `TransferManager.remove_inactive_transfers` raise `RuntimeError: dictionary
changed size during iteration` 2-3 s later, uncaught, and the process exited. The bus is
python-can `udp_multicast` on an interface-local group and port of the test's own
(hop_limit 0); the process runs MANUAL with the rudder commanded, no servo node.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import can
import pytest

from autopilot import dronecan_wire as wire

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from vehicle_harness import Client, VehicleProcess  # noqa: E402

pytestmark = pytest.mark.timeout(40)

SERVO_NODE_ID = 20             # can_servo.servo_node_id default


def can_stats_from_log(text: str) -> dict:
    marker = "can servo stats: "
    line = [ln for ln in text.splitlines() if marker in ln][-1]
    return json.loads(line.split(marker, 1)[1])


def test_unfinished_status_transfer_does_not_kill_the_process(tmp_path):
    v = VehicleProcess(tmp_path, servo=False)      # the test is the servo node id 20 here
    group = f"ff01::6472:6f6e:{v.can_port:x}"
    v.extra = {"nav": {"clock": "monotonic"},
               "can": {"channel": group, "port": v.can_port, "hop_limit": 0}}
    bus = wire.open_can_bus("udp_multicast", group, v.can_port, hop_limit=0)
    v.start()
    client = Client(v.gcs_port)
    try:
        client.wait_heartbeat()
        arb = (wire.PRIORITY_MEDIUM << 24) | (wire.DTID_ACTUATOR_STATUS << 8) | SERVO_NODE_ID
        # first frame of a multi-frame transfer (start bit, no end bit, transfer id 3)
        bus.send(can.Message(arbitration_id=arb, is_extended_id=True,
                             data=bytes([0x12, 0x34, 0, 0, 0, 0, 0, 0x80 | 3])))
        # the servo goes on with its NodeStatus (1 Hz): each frame it sends lets the receiver
        # look for idle half transfers, which the library dropped after 2 s
        tids = wire.TransferIdCounter()
        end = time.monotonic() + 5.0
        while time.monotonic() < end and v.alive():
            status = wire.make_node_status(time.monotonic() - end + 10.0, wire.HEALTH_OK,
                                           wire.MODE_OPERATIONAL)
            for frame in wire.encode_transfer(status, SERVO_NODE_ID, tids.next("ns"),
                                              wire.PRIORITY_LOWEST):
                bus.send(frame)
            client.recv("HEARTBEAT", 1.0)
        assert v.alive(), v.log_text()[-3000:]
        assert client.wait_heartbeat(3.0) is not None
    finally:
        client.close()
        rc = v.stop()
        bus.close()
    log = v.log_text()
    assert rc == 0, log[-3000:]
    assert "Traceback" not in log
    rx = can_stats_from_log(log)["rx"]
    assert rx["partial"] == 1 and rx["expired"] == 1, rx      # the half transfer, dropped once
