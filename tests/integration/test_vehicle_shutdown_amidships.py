"""SIGTERM puts the rudder amidships on the bus before the process exits (app.py shutdown).

The autopilot process runs MANUAL with full CAN output on python-can `udp_multicast`
(an IPv6 interface-local group and a port of its own, hop_limit 0); a listener on the
same bus decodes every ArrayCommand with the dronecan helpers of autopilot.dronecan_wire.
The stick stays deflected through the SIGTERM, so zeros on the wire come from the
shutdown path and not from the manual-input timeout. Real time, bounded by pytest-timeout.
"""
from __future__ import annotations

import math
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

from autopilot import dronecan_wire as wire

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from vehicle_harness import Client, VehicleProcess  # noqa: E402

pytestmark = pytest.mark.timeout(40)

AUTOPILOT_NODE_ID = 10        # can_servo.node_id default
STICK = 600                   # MANUAL_CONTROL.y: 0.6 of full starboard
SHUTDOWN_AMIDSHIPS_S = 0.3    # app.py keeps sending amidships this long
COMMAND_RATE_HZ = 50.0        # can_servo.command_rate_hz default


class ArrayCommandListener(threading.Thread):
    """Collects (receipt time [s], actuator_id, command_type, value) of the autopilot's ArrayCommands."""

    def __init__(self, group: str, port: int) -> None:
        super().__init__(daemon=True)
        self.bus = wire.open_can_bus("udp_multicast", group, port, hop_limit=0)
        self.counters = wire.RxCounters()
        self.rx = wire.Receiver(0, self._accept, self.counters)
        self.commands: list[tuple[float, int, int, float]] = []
        self._lock = threading.Lock()
        self._halt = threading.Event()

    @staticmethod
    def _accept(cid: wire.CanId) -> bool:
        return (not cid.service and cid.source_node_id == AUTOPILOT_NODE_ID
                and cid.data_type_id == wire.DTID_ARRAY_COMMAND)

    def run(self) -> None:
        while not self._halt.is_set():
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            now = time.monotonic()
            got = self.rx.feed(msg, now)
            if got is None:
                continue
            with self._lock:
                self.commands += [(now, a, c, v) for a, c, v in wire.array_command_entries(got.payload)]

    def snapshot(self) -> list[tuple[float, int, int, float]]:
        with self._lock:
            return list(self.commands)

    def stop(self) -> None:
        self._halt.set()
        self.join(2.0)
        self.bus.close()


class Stick(threading.Thread):
    """Sends MANUAL_CONTROL at 20 Hz until stopped (the GCS keeps the stick over)."""

    def __init__(self, client: Client, y: int) -> None:
        super().__init__(daemon=True)
        self.client, self.y = client, y
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.wait(0.05):
            try:
                self.client.conn.mav.manual_control_send(1, 0, self.y, 0, 0, 0)
            except OSError:
                return

    def stop(self) -> None:
        self._halt.set()
        self.join(2.0)


def test_sigterm_sends_amidships_before_exit(tmp_path):
    v = VehicleProcess(tmp_path)
    group = f"ff01::6472:6f6e:{v.can_port:x}"       # a group of its own, interface-local scope
    v.extra = {"nav": {"clock": "monotonic"},         # no simulator here to drive a sim clock
               "can": {"channel": group, "port": v.can_port, "hop_limit": 0}}
    listener = ArrayCommandListener(group, v.can_port)
    listener.start()
    v.start()
    client = Client(v.gcs_port)
    stick = Stick(client, STICK)
    try:
        client.wait_heartbeat()
        assert client.command(176, 1, 0).result == 0                    # MANUAL
        assert client.command(400, 1, 21196).result == 0                # force: no position fed
        stick.start()
        expected = STICK / 1000.0         # MAN_RUD_DEG = RUD_MAX_DEG = 35: unitless = stick
        end = time.monotonic() + 10.0
        while time.monotonic() < end:
            recent = listener.snapshot()[-10:]
            if len(recent) == 10 and all(abs(c[3] - expected) < 1e-3 for c in recent):
                break
            time.sleep(0.05)
        else:
            raise AssertionError(f"rudder never at {expected}: {listener.snapshot()[-10:]}")

        t_term = time.monotonic()
        v.proc.send_signal(signal.SIGTERM)
        v.proc.wait(10)
        t_exit = time.monotonic()
        time.sleep(0.2)                                  # frames still in the socket buffer
    finally:
        stick.stop()
        client.close()
        rc = v.stop()
        listener.stop()
    assert rc == 0, v.log_text()[-3000:]

    cmds = listener.snapshot()
    assert {(a, c) for _t, a, c, _v in cmds} == {(0, wire.COMMAND_TYPE_UNITLESS)}
    after = [(t, value) for t, _a, _c, value in cmds if t >= t_term]
    values = [value for _t, value in after]
    # the loop may finish the step it was in (at most a couple of frames), then only zeros
    first_zero = next((i for i, x in enumerate(values) if x == 0.0), None)
    assert first_zero is not None, f"no amidships frame after SIGTERM: {values}"
    assert first_zero <= 3, values[:10]
    assert all(abs(x - expected) < 1e-3 for x in values[:first_zero]), values
    zeros = values[first_zero:]
    assert all(x == 0.0 for x in zeros), values
    n_expected = SHUTDOWN_AMIDSHIPS_S * COMMAND_RATE_HZ                 # 15 frames
    assert n_expected - 5 <= len(zeros) <= n_expected + 5, len(zeros)
    t_first_zero = after[first_zero][0]
    assert t_first_zero - t_term < 0.1, t_first_zero - t_term         # promptly after the signal
    assert after[-1][0] <= t_exit + 0.2 and math.isfinite(after[-1][1])
    assert listener.counters.malformed == 0
