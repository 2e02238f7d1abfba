"""The failsafes act over the real links (issue 9 section 2; docs/reliability.md "Failsafes").

Each test runs the autopilot process with its rudder on python-can `udp_multicast` (an
interface-local group and port of its own) to the simulated DroneCAN servo node
(`sim_bridge.servo_cli`, a process), position over MAVLink/UDP from a small sender here, and
the project's ground-station client (hil.gcs via vehicle_harness.Client) on the vehicle's
first link. A CAN listener records every ArrayCommand the autopilot sends. Faults are made
for real: the position stops or turns invalid, the servo node is killed or sticks, the
ground station stops its heartbeats, the process is stopped (SIGSTOP) to make the control
loop overrun.

Every test asserts: the failsafe acted (mode in the HEARTBEAT, STATUSTEXT, SYS_STATUS bit),
no ArrayCommand outside the rudder limit, the process alive and exit 0 at SIGTERM, the
mission intact. Each prints one `FAILSAFE_ROW {...}` line (run with -s) with the numbers of
docs/reliability.md. Real time, bounded by pytest-timeout; the control clock is the
monotonic one (`nav.clock: monotonic`), so the sender's time does not matter.
"""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from autopilot import dronecan_wire as wire
from autopilot.mavlink_wire import DIALECT_NAME, mavutil
from autopilot.mavlink_wire import dialect as M

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from vehicle_harness import (HOME, REPO, Client, VehicleProcess, as_mission, mission_items,  # noqa: E402
                             offset)

pytestmark = pytest.mark.timeout(120)

AUTOPILOT_NODE_ID = 10
HOLD, AUTO, RTL = 4, 10, 11
GPS, YAW, XY = 0x20, 0x1000, 0x4000
MOTORS, GCS_LINK, TIMING = 0x8000, 0x10000, 0x800


class NavSender(threading.Thread):
    """Position + heading at 10 Hz from sysid 250: the boat moves north at speed_mps.

    `mode`: "good", "silent" (nothing sent: the source goes stale) or "invalid" (lat/lon
    (0, 0), which the nav source rejects, so it goes stale too).
    """

    def __init__(self, port: int, speed_mps: float = 3.0, heading_deg: float = 0.0) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250,
                                               source_component=1, dialect=DIALECT_NAME)
        self.mode = "good"
        self.speed_mps = speed_mps
        self.heading_rad = math.radians(heading_deg)
        self.north_m = 0.0
        self._halt = threading.Event()

    def run(self) -> None:
        t0 = time.monotonic()
        while not self._halt.wait(0.1):
            t = time.monotonic() - t0
            self.north_m += self.speed_mps * 0.1
            if self.mode == "silent":
                continue
            lat, lon = offset(HOME[0], HOME[1], self.north_m, 0.0)
            if self.mode == "invalid":
                lat = lon = 0.0
            ms = int(t * 1000)
            hdg = int(round(math.degrees(self.heading_rad) * 100)) % 36000
            self.conn.mav.global_position_int_send(ms, int(lat * 1e7), int(lon * 1e7), 0, 0,
                                                   int(self.speed_mps * 100), 0, 0, hdg)
            self.conn.mav.attitude_send(ms, 0.0, 0.0, self.heading_rad, 0.0, 0.0, 0.0)

    def stop(self) -> None:
        self._halt.set()
        self.join(2.0)
        self.conn.close()


class CanListener(threading.Thread):
    """Every ArrayCommand of the autopilot on the bus: (receipt time [s], unitless value)."""

    def __init__(self, group: str, port: int) -> None:
        super().__init__(daemon=True)
        self.bus = wire.open_can_bus("udp_multicast", group, port, hop_limit=0)
        self.counters = wire.RxCounters()
        self.rx = wire.Receiver(0, self._accept, self.counters)
        self.commands: list[tuple[float, float]] = []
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
            if got is not None:
                with self._lock:
                    self.commands += [(now, v) for _a, _c, v in wire.array_command_entries(got.payload)]

    def since(self, t_s: float) -> list[tuple[float, float]]:
        with self._lock:
            return [c for c in self.commands if c[0] >= t_s]

    def out_of_limits(self) -> int:
        with self._lock:
            return sum(1 for _t, v in self.commands if not (math.isfinite(v) and abs(v) <= 1.0 + 1e-6))

    def stop(self) -> None:
        self._halt.set()
        self.join(2.0)
        self.bus.close()


def servo_node(group: str, port: int, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "sim_bridge.servo_cli", "--can-interface", "udp_multicast",
                             "--can-channel", group, "--can-port", str(port),
                             "--vessel", str(REPO / "configs/vessels/yupeng.yaml"), *extra],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


class Boat:
    """Autopilot process + servo node + position sender + CAN listener + ground station."""

    def __init__(self, tmp_path: Path, failsafe: dict | None = None, servo_args: tuple[str, ...] = (),
                 first_wp_east_m: float = 0.0) -> None:
        self.v = VehicleProcess(tmp_path, servo=False)      # the node is started here
        self.group = f"ff01::6472:6f6e:{self.v.can_port:x}"
        self.v.extra = {"nav": {"clock": "monotonic", "stale_after_s": 1.0},
                        "can": {"channel": self.group, "port": self.v.can_port, "hop_limit": 0},
                        "modes": {"rtl_arrive_m": 5.0},       # RTL from tens of metres off home
                        "failsafe": failsafe or {}}
        self.listener = CanListener(self.group, self.v.can_port)
        self.listener.start()
        self.node = servo_node(self.group, self.v.can_port, *servo_args)
        self.v.start()
        self.nav = NavSender(self.v.nav_port)
        self.nav.start()
        self.client = Client(self.v.gcs_port)
        self.items = mission_items(6, spacing_m=400.0)
        if first_wp_east_m:
            # the first leg goes east of a boat heading north: the controller asks for a hard turn
            lat, lon = offset(HOME[0], HOME[1], 0.0, first_wp_east_m)
            self.items[1] = dict(self.items[1], lat=lat, lon=lon)
        self.t0 = time.monotonic()

    def start_auto(self) -> None:
        c = self.client
        c.wait_heartbeat()
        assert c.upload_mission(as_mission(self.items)) == 0
        assert c.wait_until(lambda: self.status(GPS), 10.0), "no position at the vehicle"
        assert c.command(176, 1, AUTO).result == 0
        assert c.command(400, 1).result == 0
        self.t_armed = time.monotonic()
        assert self.wait_mode(AUTO, 3.0)

    def status(self, bit: int) -> bool:
        st = self.client.recv("SYS_STATUS", 2.0)
        return st is not None and bool(st.onboard_control_sensors_health & bit)

    def mode(self, timeout_s: float = 2.0) -> int | None:
        hb = self.client.recv("HEARTBEAT", timeout_s, lambda m: m.get_srcComponent() == 1)
        return None if hb is None else hb.custom_mode

    def wait_mode(self, mode: int, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.mode(0.5) == mode:
                return True
        return False

    def mark(self) -> int:
        """A place in what the client received; wait_text looks from there on."""
        return len(self.client.seen)

    def wait_text(self, needle: str, timeout_s: float, since: int | None = None) -> float | None:
        """Seconds until a STATUSTEXT containing needle was received after `since` (a mark;
        None: from now); None when none arrives in time."""
        start = self.mark() if since is None else since
        t = time.monotonic()

        def seen() -> bool:
            return any(m.get_type() == "STATUSTEXT" and needle in m.text for m in self.client.seen[start:])

        return time.monotonic() - t if self.client.wait_until(seen, timeout_s) else None

    def amidships_after(self, t_s: float, timeout_s: float = 3.0) -> float | None:
        """Seconds from t_s to the first of 10 amidships ArrayCommands in a row (None: never)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            cmds = self.listener.since(t_s)
            for i in range(len(cmds) - 9):
                if all(v == 0.0 for _t, v in cmds[i:i + 10]):
                    return cmds[i][0] - t_s
            time.sleep(0.05)
        return None

    def mission_intact(self) -> bool:
        return len(self.client.download_mission()) == len(self.items)

    def close(self) -> tuple[int, int]:
        """Stop everything; returns (autopilot exit code, out-of-limit rudder commands)."""
        self.client.close()
        self.nav.stop()
        rc = self.v.stop()
        if self.node.poll() is None:
            self.node.send_signal(signal.SIGTERM)
        try:
            self.node.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.node.kill()
        self.listener.stop()
        return rc, self.listener.out_of_limits()

    def failsafe_overruns(self) -> int:
        m = self.client.recv("NAMED_VALUE_INT", 3.0, lambda m: m.name == "ctl_ovrun")
        assert m is not None, "no ctl_ovrun counter in telemetry"
        return m.value

    def failsafe_stats(self) -> dict:
        line = [ln for ln in self.v.log_text().splitlines() if "failsafes: {" in ln]
        return json.loads(line[-1].split("failsafes: ", 1)[1]) if line else {}


def row(name: str, **numbers) -> None:
    print("FAILSAFE_ROW " + json.dumps({"case": name, **numbers}))


@pytest.fixture
def boat_factory(tmp_path):
    boats: list[Boat] = []

    def make(**kw) -> Boat:
        (tmp_path / f"b{len(boats)}").mkdir()
        b = Boat(tmp_path / f"b{len(boats)}", **kw)
        boats.append(b)
        return b

    yield make
    for b in boats:
        if b.v.alive():
            b.close()


# -- nav loss ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("how", ["silent", "invalid"])
def test_nav_loss_holds_amidships_and_auto_resumes_only_when_asked(boat_factory, how):
    b = boat_factory()
    b.start_auto()
    b.client.pump(1.0)
    t_loss, mark = time.monotonic(), b.mark()
    b.nav.mode = how
    assert b.wait_text("Failsafe: no position, AUTO -> HOLD", 4.0, mark) is not None
    t_act = time.monotonic() - t_loss
    assert b.wait_mode(HOLD, 2.0)
    t_amidships = b.amidships_after(t_loss)
    assert t_amidships is not None and t_amidships < 2.5, t_amidships
    assert not b.status(GPS) and not b.status(XY)
    mark = b.mark()
    b.nav.mode = "good"
    t_restored = b.wait_text("Nav back: HOLD, set a mode to resume", 4.0, mark)
    assert t_restored is not None
    b.client.pump(3.0)
    assert b.mode() == HOLD                                       # stays until asked
    t_ask = time.monotonic()
    assert b.client.command(176, 1, AUTO).result == 0
    assert b.wait_mode(AUTO, 2.0)
    t_resumed = time.monotonic() - t_ask
    assert b.status(XY) and b.mission_intact()
    assert b.v.alive()
    rc, bad = b.close()
    assert rc == 0, b.v.log_text()[-3000:]
    assert bad == 0
    stats = b.failsafe_stats()
    assert stats["nav_holds"] == 1 and stats["nav_resumes"] == 0
    row(f"nav loss ({how})", act_s=round(t_act, 2), amidships_s=round(t_amidships, 2),
        restored_s=round(t_restored, 2), resume_after_ask_s=round(t_resumed, 2), out_of_limit=bad, rc=rc)


def test_nav_loss_resumes_by_itself_when_set_so(boat_factory):
    b = boat_factory(failsafe={"nav_rudder": "hold"})
    b.start_auto()
    b.client.param_set("FS_NAV_RESUME", 1, M.MAV_PARAM_TYPE_INT32)     # over MAVLink, as a GCS would
    b.client.param_set("FS_NAV_RES_S", 1.0)
    mark = b.mark()
    b.nav.mode = "invalid"
    assert b.wait_text("Failsafe: no position, AUTO -> HOLD", 4.0, mark) is not None
    b.client.pump(2.0)
    t_good, mark = time.monotonic(), b.mark()
    b.nav.mode = "good"
    assert b.wait_text("Nav back: resuming AUTO", 5.0, mark) is not None
    t_resumed = time.monotonic() - t_good
    assert b.wait_mode(AUTO, 2.0)
    assert 1.0 <= t_resumed < 3.5, t_resumed                      # stale_after + FS_NAV_RES_S
    assert b.mission_intact()
    rc, bad = b.close()
    assert rc == 0 and bad == 0, b.v.log_text()[-3000:]
    assert b.failsafe_stats()["nav_resumes"] == 1
    row("nav loss, automatic resume", resumed_s=round(t_resumed, 2), out_of_limit=bad, rc=rc)


# -- servo faults -----------------------------------------------------------------------------------

def test_servo_node_gone_alarms_and_holds(boat_factory):
    b = boat_factory()
    b.start_auto()
    assert b.client.wait_until(lambda: b.status(MOTORS), 5.0), "servo feedback never healthy"
    t_kill, mark = time.monotonic(), b.mark()
    b.node.kill()                                                 # power cut: no Status, no NodeStatus
    assert b.wait_text("Servo fault:", 4.0, mark) is not None
    assert b.wait_text("Failsafe: servo, AUTO -> HOLD", 3.0, mark) is not None
    t_act = time.monotonic() - t_kill
    assert b.wait_mode(HOLD, 2.0) and not b.status(MOTORS)
    t_amidships = b.amidships_after(t_kill)
    assert t_amidships is not None and t_amidships < 3.5, t_amidships   # 0.5 s no feedback + FS_TIMEOUT 1.5 s
    mark = b.mark()
    b.node = servo_node(b.group, b.v.can_port)                    # the servo comes back
    assert b.wait_text("Servo fault cleared", 8.0, mark) is not None
    t_ask = time.monotonic()
    assert b.client.command(176, 1, AUTO).result == 0
    assert b.wait_mode(AUTO, 2.0)
    t_resumed = time.monotonic() - t_ask
    assert b.mission_intact()
    rc, bad = b.close()
    assert rc == 0 and bad == 0, b.v.log_text()[-3000:]
    assert b.failsafe_stats()["servo_holds"] >= 1
    row("servo node killed", act_s=round(t_act, 2), amidships_s=round(t_amidships, 2),
        resume_after_ask_s=round(t_resumed, 2), out_of_limit=bad, rc=rc)


def test_stuck_servo_alarms_holds_and_the_controller_stops(boat_factory):
    # the servo freezes amidships 1 s after its start; then AUTO asks for a hard turn to starboard
    b = boat_factory(servo_args=("--fault", "stuck", "--fault-after-s", "1"), first_wp_east_m=600.0)
    mark = b.mark()
    b.start_auto()
    assert b.wait_text("Servo fault: tracking_error", 8.0, mark) is not None
    assert b.wait_text("Failsafe: servo, AUTO -> HOLD", 3.0, mark) is not None
    t_fault = time.monotonic()
    t_act = t_fault - b.t_armed                                  # the demand moves from the arming on
    assert b.wait_mode(HOLD, 2.0)
    # the controller no longer runs: its reported internals stand still
    values = []
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        m = b.client.recv("NAMED_VALUE_FLOAT", 1.0, lambda m: m.name == "f_hat_dps2")
        if m is not None:
            values.append(m.value)
    assert len(values) >= 3 and max(values) == min(values), values
    assert b.amidships_after(t_fault - 1.0) is not None           # HOLD demands amidships
    assert b.v.alive() and b.mission_intact()
    rc, bad = b.close()
    assert rc == 0 and bad == 0, b.v.log_text()[-3000:]
    row("servo stuck", act_after_arming_s=round(t_act, 2), controller_frozen=True, out_of_limit=bad, rc=rc)


# -- GCS loss ----------------------------------------------------------------------------------------

def _heartbeats_then_silence(b: Boat, n: int = 3) -> float:
    """A GCS heartbeat a second for n seconds, then none; returns the time of the last one."""
    for _ in range(n):
        b.client.heartbeat()
        b.client.pump(1.0)
    b.client.heartbeat()
    return time.monotonic()


def test_gcs_loss_in_auto_continues_by_default(boat_factory):
    b = boat_factory()
    b.start_auto()
    mark = b.mark()
    t_last = _heartbeats_then_silence(b)
    assert b.wait_text("GCS lost: continuing", 8.0, mark) is not None
    t_seen = time.monotonic() - t_last
    assert 4.5 <= t_seen < 7.5, t_seen                            # FS_GCS_TIMEOUT 5 s
    assert not b.status(GCS_LINK)
    b.client.pump(3.0)
    assert b.mode() == AUTO
    mark = b.mark()
    b.client.heartbeat()
    assert b.wait_text("GCS Failsafe Cleared", 3.0, mark) is not None
    rc, bad = b.close()
    assert rc == 0 and bad == 0, b.v.log_text()[-3000:]
    row("GCS loss, FS_GCS_ENABLE 0", detected_s=round(t_seen, 2), mode="AUTO", out_of_limit=bad, rc=rc)


@pytest.mark.parametrize("action, mode", [(2, HOLD), (1, RTL)])
def test_gcs_loss_in_auto_takes_fs_action(boat_factory, action, mode):
    b = boat_factory()
    b.start_auto()
    for name, value, ptype in (("FS_GCS_ENABLE", 1, M.MAV_PARAM_TYPE_INT32), ("FS_ACTION", action,
                               M.MAV_PARAM_TYPE_INT32), ("FS_GCS_TIMEOUT", 2.0, M.MAV_PARAM_TYPE_REAL32)):
        assert b.client.param_set(name, value, ptype) == value
    mark = b.mark()
    t_last = _heartbeats_then_silence(b)
    name = {HOLD: "HOLD", RTL: "RTL"}[mode]
    assert b.wait_text(f"Failsafe trigger: GCS, AUTO -> {name}", 6.0, mark) is not None
    t_act = time.monotonic() - t_last
    assert 1.8 <= t_act < 4.0, t_act
    assert b.wait_mode(mode, 2.0) and not b.status(GCS_LINK)
    mark = b.mark()
    b.client.heartbeat()
    assert b.wait_text("GCS Failsafe Cleared", 3.0, mark) is not None
    # the link's health first: one heartbeat keeps it healthy for FS_GCS_TIMEOUT (2 s), and the
    # next SYS_STATUS (1 Hz) comes within ~1 s of the text; read after the next HEARTBEAT
    # (another 1 s at most) it could come after the 2 s (seen once in CI)
    assert b.status(GCS_LINK) and b.mode() == mode               # the mode stays: ArduPilot's rule
    assert b.mission_intact()
    rc, bad = b.close()
    assert rc == 0 and bad == 0, b.v.log_text()[-3000:]
    row(f"GCS loss, FS_ACTION {action}", act_s=round(t_act, 2), mode=name, out_of_limit=bad, rc=rc)


# -- control-loop overrun --------------------------------------------------------------------------

def test_a_stalled_control_loop_is_counted_and_reported(boat_factory):
    b = boat_factory()
    b.start_auto()
    # start-up (imports, the first fsyncs) may have been late once: wait for the bit to be good
    assert b.client.wait_until(lambda: b.status(TIMING), 9.0)
    before = b.failsafe_overruns()
    mark = b.mark()
    # the loop stalls 0.3 s: an overrun, but shorter than the servo's own command timeout
    # (0.5 s), after which the servo holds and reports WARNING (a servo fault, which is the
    # servo failsafe's business: a stall of 0.6-0.7 s here was seen to end in HOLD that way)
    b.v.proc.send_signal(signal.SIGSTOP)
    time.sleep(0.3)
    b.v.proc.send_signal(signal.SIGCONT)
    assert b.wait_text("Control overrun", 3.0, mark) is not None
    assert not b.status(TIMING)
    m = b.client.recv("NAMED_VALUE_INT", 3.0, lambda m: m.name == "ctl_ovrun")
    assert m is not None and m.value >= before + 1
    assert b.client.wait_until(lambda: b.status(TIMING), 9.0)   # healthy again after 5 s
    assert b.mode() == AUTO and b.v.alive()
    rc, bad = b.close()
    assert rc == 0 and bad == 0, b.v.log_text()[-3000:]
    stats = b.failsafe_stats()
    assert stats["overruns"] >= 1 and stats["max_step_gap_s"] >= 0.3
    row("control loop stalled 0.3 s", overruns=stats["overruns"], max_gap_s=round(stats["max_step_gap_s"], 2),
        out_of_limit=bad, rc=rc)
