"""Rudder output of the process through the real CAN adapter to the simulated servo node.

MANUAL mode with MANUAL_CONTROL: the demand shows in SERVO_OUTPUT_RAW, the servo's
feedback makes the motor-output bit of SYS_STATUS healthy; SIGTERM ends with exit 0.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from vehicle_harness import REPO, Client, VehicleProcess  # noqa: E402

pytestmark = pytest.mark.timeout(40)


def test_manual_rudder_reaches_servo_over_can(tmp_path):
    # no simulator here: the control clock is the monotonic one (with `sim` it would wait for frames)
    v = VehicleProcess(tmp_path, extra={"nav": {"clock": "monotonic"}}, servo=False).start()   # its own node
    node = subprocess.Popen([sys.executable, "-m", "sim_bridge.servo_cli", "--can-interface", "udp_multicast",
                             "--can-channel", "ff01::6472:6f6e:6563:616e", "--can-port", str(v.can_port),
                             "--vessel", str(REPO / "configs/vessels/kvlcc2.yaml")],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    client = Client(v.gcs_port)
    try:
        client.wait_heartbeat()
        assert client.command(176, 1, 0).result == 0                    # MANUAL
        assert client.command(400, 1, 21196).result == 0                # force: no position fed here
        end = time.monotonic() + 4.0
        status, pwm = None, []
        while time.monotonic() < end:
            client.conn.mav.manual_control_send(1, 0, 1000, 0, 0, 0)   # full starboard
            m = client.recv(["SYS_STATUS", "SERVO_OUTPUT_RAW"], 0.2)
            if m is not None and m.get_type() == "SERVO_OUTPUT_RAW":
                pwm.append(m.servo1_raw)
            elif m is not None and m.onboard_control_sensors_health & 0x8000:
                status = m
        assert status is not None, "servo feedback never healthy"
        assert pwm and pwm[-1] == 2000, pwm
    finally:
        client.close()
        rc = v.stop()
        node.send_signal(signal.SIGTERM)
        out, _err = node.communicate(timeout=10)
    assert rc == 0, v.log_text()[-2000:]
    assert '"commands"' in out
