"""The crash guard over the real links (issue 9, defect 3; autopilot/guard.py, docs/reliability.md).

The autopilot process runs MANUAL with the stick hard to starboard, the simulated servo
(`sim_bridge.servo_cli`, holding its angle on command loss as steering gears do) at +35 deg,
on python-can udp_multicast (a group and port of the test's own, hop_limit 0). Then an
exception is raised inside the loop (tests/integration/crashing_autopilot.py). Before, the
shutdown path sent amidships for 0.3 s and the servo stopped near hard over; now the guard
sends amidships until the servo's Status confirms it, records the crash and exits 70. A
restarted process (what systemd's Restart=always does) reports the crash and has control
again; the times are printed (docs/reliability.md quotes them).
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from autopilot import dronecan_wire as wire

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from vehicle_harness import REPO, Client, VehicleProcess  # noqa: E402

pytestmark = pytest.mark.timeout(90)

AUTOPILOT_NODE_ID, SERVO_NODE_ID = 10, 20
EXIT_CRASH = 70


class BusWatch(threading.Thread):
    """Records (time, value) of the autopilot's ArrayCommands and (time, angle) of the servo's Status."""

    def __init__(self, group: str, port: int) -> None:
        super().__init__(daemon=True)
        self.bus = wire.open_can_bus("udp_multicast", group, port, hop_limit=0)
        self.rx = wire.Receiver(0, self._accept, wire.RxCounters())
        self.commands: list[tuple[float, float]] = []
        self.status: list[tuple[float, float]] = []
        self.lock = threading.Lock()
        self._halt = threading.Event()

    @staticmethod
    def _accept(cid: wire.CanId) -> bool:
        return not cid.service and (
            (cid.source_node_id == AUTOPILOT_NODE_ID and cid.data_type_id == wire.DTID_ARRAY_COMMAND)
            or (cid.source_node_id == SERVO_NODE_ID and cid.data_type_id == wire.DTID_ACTUATOR_STATUS))

    def run(self) -> None:
        while not self._halt.is_set():
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            now = time.monotonic()
            got = self.rx.feed(msg, now)
            if got is None:
                continue
            with self.lock:
                if got.can_id.data_type_id == wire.DTID_ARRAY_COMMAND:
                    self.commands += [(now, v) for _a, _c, v in wire.array_command_entries(got.payload)]
                else:
                    self.status.append((now, float(got.payload.position)))

    def angle_deg(self) -> float | None:
        with self.lock:
            return math.degrees(self.status[-1][1]) if self.status else None

    def commands_after(self, t: float) -> list[tuple[float, float]]:
        with self.lock:
            return [c for c in self.commands if c[0] >= t]

    def stop(self) -> None:
        self._halt.set()
        self.join(2.0)
        self.bus.close()


def wait_for(cond, timeout_s: float, step_s: float = 0.02) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step_s)
    return False


class CrashingVehicle(VehicleProcess):
    """VehicleProcess started through crashing_autopilot.py."""

    def __init__(self, tmp_path: Path, crash_file: Path) -> None:
        super().__init__(tmp_path)
        self.crash_file = crash_file

    def start(self) -> "CrashingVehicle":
        self.write_config()
        self.log_path = self.tmp / f"autopilot-{self.gcs_port}.log"
        self._log = open(self.log_path, "ab")
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).parent / "crashing_autopilot.py"),
                                      str(self.crash_file), "--config", str(self.config_path)],
                                     cwd=REPO, stdout=self._log, stderr=subprocess.STDOUT)
        return self


def test_crash_puts_the_rudder_amidships_confirmed_then_exits_70(tmp_path):
    crash = tmp_path / "crash-now"
    v = CrashingVehicle(tmp_path, crash)
    group = f"ff01::6472:6f6e:{v.can_port:x}"
    v.extra = {"nav": {"clock": "monotonic"}, "can": {"channel": group, "port": v.can_port, "hop_limit": 0},
               "controller": {"rudder": {"rate_max_deg_s": 10.0}}}       # the servo's own rate
    vessel = tmp_path / "vessel.yaml"
    vessel.write_text("servo:\n  angle_max_deg: 35.0\n  rate_max_deg_s: 10.0\n")
    watch = BusWatch(group, v.can_port)
    watch.start()
    servo = subprocess.Popen([sys.executable, "-m", "sim_bridge.servo_cli", "--can-interface", "udp_multicast",
                              "--can-channel", group, "--can-port", str(v.can_port), "--vessel", str(vessel)],
                             cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    v.start()
    client = Client(v.gcs_port)
    try:
        client.wait_heartbeat()
        assert client.command(176, 1, 0).result == 0                    # MANUAL
        assert client.command(400, 1, 21196).result == 0                # force-arm: no position here
        assert wait_for(lambda: (client.conn.mav.manual_control_send(1, 0, 1000, 0, 0, 0) or True)
                        and (watch.angle_deg() or 0.0) > 34.9, 10.0), watch.angle_deg()

        t_crash = time.monotonic()
        crash.touch()                                                   # the bug strikes
        rc = v.proc.wait(20)
        t_exit = time.monotonic()
        assert rc == EXIT_CRASH, v.log_text()[-3000:]
        time.sleep(0.3)
        assert abs(watch.angle_deg()) <= 1.0, watch.angle_deg()         # amidships, and it stays
        after = watch.commands_after(t_crash)
        zeros = [c for c in after if c[1] == 0.0]
        assert zeros and zeros[-1][0] <= t_exit + 0.2
        assert t_exit - t_crash == pytest.approx(35.0 / 10.0, abs=1.5)   # the servo's travel, not 0.3 s
        log = v.log_text()
        assert "servo confirmed amidships" in log and "injected fault" in log
        assert json.loads((v.state_dir / "crashes.json").read_text())["count"] == 1

        # the supervisor restarts it (systemd: Restart=always): control again, the crash reported
        crash.unlink()
        client.drain()
        v.start()
        hb = client.wait_heartbeat(15.0)
        t_heartbeat = time.monotonic()
        assert hb is not None
        assert client.wait_until(lambda: any("Restarted after a crash (1" in t for t in client.texts), 5.0), \
            list(client.texts)
        assert wait_for(lambda: watch.commands_after(t_exit + 0.2), 5.0), (len(watch.commands), watch.rx.counters)
        t_control = watch.commands_after(t_exit + 0.2)[0][0]
        print(f"\ncrash -> amidships confirmed and exit: {t_exit - t_crash:.2f} s; "
              f"exit -> first rudder command of the restarted process: {t_control - t_exit:.2f} s; "
              f"-> first heartbeat: {t_heartbeat - t_exit:.2f} s")
        assert t_control - t_exit < 10.0
    finally:
        client.close()
        crash.unlink(missing_ok=True)
        rc2 = v.stop()
        servo.terminate()
        servo.communicate(timeout=10)
        watch.stop()
    assert rc2 == 0, v.log_text()[-3000:]
