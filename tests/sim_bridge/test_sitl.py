"""sim_bridge.sitl without processes: scenario sections, sensors, servo node in the loop."""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from autopilot import dronecan_wire as wire
from autopilot.configio import ConfigError
from autopilot.links.can_servo import CanServoConfig
from hil import scenario as hil_scenario
from sim_bridge import sitl
from sim_bridge.scenario import InitialState, SensorNoise
from sim_bridge.can_servo_node import CanServoNode, CanServoNodeConfig

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "configs" / "scenarios" / "paper_prediction.yaml"


def test_reads_the_paper_scenario_and_refuses_typos():
    sc = sitl.load_sim_scenario(PAPER)
    assert sc.sensors.heading_deg == 0.05 and sc.initial.east_m == 100.0 and sc.substeps == 1
    assert sc.vessel_path.name == "yupeng.yaml"
    with pytest.raises(ConfigError, match="sensor: unknown key"):
        sitl.load_sim_scenario(PAPER, [("sensor.heading_deg", 1.0)])


def test_sensors_are_exact_without_noise_and_draw_the_configured_sigma():
    """The one sensor model of both runners (sim_bridge.scenario.sense)."""
    sc = sitl.load_sim_scenario(PAPER)
    sim = sitl.build_simulator(sc, np.random.default_rng(1))
    for _ in range(50):
        sim.step(0.1)
    s = sim.state
    exact = sitl.sense(sim, sim.t_s, SensorNoise(), np.random.default_rng(7))
    assert (exact.north_m, exact.east_m, exact.yaw_rate_rad_s) == (s.north_m, s.east_m, s.r_rad_s)
    assert exact.sog_mps == sim.sog_mps and exact.cog_rad == pytest.approx(sim.cog_rad)
    rng = np.random.default_rng(7)
    noisy = [sitl.sense(sim, sim.t_s, SensorNoise(heading_deg=0.5, position_m=2.0), rng)
             for _ in range(4000)]
    dpsi = np.degrees([(n.heading_rad - exact.heading_rad + math.pi) % (2 * math.pi) - math.pi
                       for n in noisy])
    assert np.std(dpsi) == pytest.approx(0.5, rel=0.05)
    assert np.std([n.north_m - s.north_m for n in noisy]) == pytest.approx(2.0, rel=0.05)
    # hil's lockstep runner reads the same sections into the same classes
    assert hil_scenario.SensorNoise is SensorNoise and hil_scenario.InitialState is InitialState


def _node(channel: str) -> CanServoNode:
    bus = wire.open_can_bus("virtual", channel)
    from autopilot.types import ServoLimits
    return CanServoNode(bus, CanServoNodeConfig(), ServoLimits(35.0, 5.0))


def test_rudder_is_the_node_angle_and_holds_without_commands():
    sc = sitl.load_sim_scenario(PAPER, [("initial.rudder_deg", 4.0)])
    node = _node("sitl-test-hold")
    ship = sitl.SitlShip(sc, node)
    assert math.degrees(node.angle_rad) == pytest.approx(4.0)
    sender = wire.open_can_bus("virtual", "sitl-test-hold")
    tids = wire.TransferIdCounter()

    def command(unitless: float) -> None:
        msg = wire.make_array_command([(0, wire.COMMAND_TYPE_UNITLESS, unitless)])
        for f in wire.encode_transfer(msg, 10, tids.next("cmd"), 8):
            sender.send(f)

    wall = 0.0
    command(1.0)                         # full starboard: 35 deg at 5 deg/s of ship time
    for _ in range(30):                  # 3 s of ship time in 0.3 s of wall time
        wall += 0.01
        ship.step(wall)
        assert ship.sim.rudder_angle_rad == pytest.approx(node.angle_rad, abs=1e-12)
    assert math.degrees(node.angle_rad) == pytest.approx(4.0 + 15.0, abs=1e-6)
    for _ in range(100):                 # silence for 1 s of wall time: the node holds
        wall += 0.01
        ship.step(wall)
    assert node.timed_out
    held = node.angle_rad
    for _ in range(10):
        wall += 0.01
        ship.step(wall)
    assert node.angle_rad == held and ship.sim.rudder_angle_rad == pytest.approx(held, abs=1e-12)
    for f in [wire.encode_transfer(wire.make_array_command([(0, wire.COMMAND_TYPE_POSITION, 1e9)]),
                                   10, tids.next("cmd"), 8)[0]]:
        sender.send(f)                   # garbage command: refused, counted, no crash
    ship.step(wall + 0.01)
    assert node.stats.commands_rejected >= 1 and ship.node_errors == 0
    assert abs(math.degrees(ship.sim.rudder_angle_rad)) <= 35.0
    sender.close()
    node.close()


def test_link_defaults_are_those_of_the_sitl_autopilot_config():
    """`sim-bridge sitl` with no link options talks to `autopilot --config configs/autopilot/sitl.yaml`."""
    ap = yaml.safe_load((REPO / "configs/autopilot/sitl.yaml").read_text())
    args = sitl.add_sitl_arguments(argparse.ArgumentParser()).parse_args(["--scenario", "x.yaml"])
    assert args.nav_url.replace("udpout:", "udpin:") == ap["nav"]["url"]
    assert (args.can_interface, args.can_channel, args.can_port, args.can_hop_limit) == (
        ap["can"]["interface"], ap["can"]["channel"], ap["can"]["port"], ap["can"]["hop_limit"])
    servo = ap.get("can_servo", {})
    assert args.node_id == servo.get("servo_node_id", CanServoConfig().servo_node_id)
    assert args.autopilot_node_id == servo.get("node_id", CanServoConfig().node_id)


@pytest.mark.parametrize("t_s, period_s, expected", [
    (0.0, 0.1, False),            # stamp 0 is the held instant: never awaited
    (0.3, 0.1, True),             # 0.3 != 3 * 0.1 in floats: on the grid all the same
    (0.30000000000000004, 0.1, True),
    (0.2, 0.2, True), (0.3, 0.2, False), (0.4, 0.2, True),
    (12.345, 0.1, False),
])
def test_the_control_grid_decides_which_samples_await_a_command(t_s, period_s, expected):
    assert sitl.on_control_grid(t_s, period_s) is expected


class FakeAutopilot:
    """Answers each nav sample on the control grid with a command computed from its time
    (unitless = time_boot_ms / 1e5), except the samples at the times in `silent_at_ms`."""

    def __init__(self, port: int, channel: str, period_ms: int, silent_at_ms: set[int]) -> None:
        import threading
        from autopilot.mavlink_wire import mavutil
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="ardupilotmega")
        self.bus = wire.open_can_bus("virtual", channel)
        self.tids = wire.TransferIdCounter()
        self.period_ms, self.silent = period_ms, silent_at_ms
        self.halt = threading.Event()
        self.answered: list[int] = []
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        seen = -1
        while not self.halt.is_set():
            msg = self.conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.05)
            if msg is None or msg.time_boot_ms <= seen:
                continue
            seen = msg.time_boot_ms
            if seen % self.period_ms or seen in self.silent:
                continue
            cmd = wire.make_array_command([(0, wire.COMMAND_TYPE_UNITLESS, seen / 1e5)])
            for f in wire.encode_transfer(cmd, 10, self.tids.next("cmd"), 8):
                self.bus.send(f)
            self.answered.append(seen)

    def close(self) -> None:
        self.halt.set()
        self.thread.join(2.0)
        self.conn.close()
        self.bus.close()


@pytest.mark.parametrize("period_s", [0.1, 0.2])
def test_lockstep_steps_each_sample_with_the_command_computed_from_it(tmp_path, period_s):
    import csv
    import threading

    from autopilot.clock import MonotonicClock
    from hil.sitl.setup import free_port
    port = free_port()
    channel = f"sitl-lockstep-{period_s}"
    sc = sitl.load_sim_scenario(PAPER, [("environment", {}), ("sensors", {})])
    bus = wire.open_can_bus("virtual", channel)
    from autopilot.types import ServoLimits
    node = CanServoNode(bus, CanServoNodeConfig(), ServoLimits(35.0, 5.0))
    ship = sitl.SitlShip(sc, node)
    ap = FakeAutopilot(port, channel, int(round(period_s * 1000)), silent_at_ms={1000})
    out = sitl.NavOutput(f"udpout:127.0.0.1:{port}")
    truth = sitl.TruthWriter(tmp_path / "truth.csv")
    start, stop = threading.Event(), threading.Event()
    start.set()
    try:
        st = sitl.run_lockstep_loop(ship, out, truth, bus, 3.0, stop, start, MonotonicClock(),
                                    period_s, timeout_s=0.3, wait_for_autopilot=False)
    finally:
        truth.close()
        out.close()
        ap.close()
        node.close()
    n = int(round(3.0 / period_s))                           # grid samples, t = 0 included
    assert st.samples == 30 and st.awaited == n
    assert st.missed == 1 and st.answered == n - 1           # the silent one timed out, no hang
    assert st.wall_s >= 0.3 and st.max_wait_s < 0.3           # it waited the timeout for that one only
    rows = list(csv.DictReader((tmp_path / "truth.csv").open()))
    cmd_deg = {round(float(r["t_s"]) * 1000): math.degrees(float(r["rudder_cmd_rad"])) for r in rows}
    offset_ms = int(round(period_s * 1000))                   # stamps: simulated time + one period
    assert ap.answered[0] == offset_ms
    for stamp_ms in ap.answered:                              # each sample's row: its own command
        assert cmd_deg[stamp_ms - offset_ms] == pytest.approx(stamp_ms / 1e5 * 35.0, abs=0.02)  # float16
    silent = 1000 - offset_ms                                 # missed: stepped on the last rudder
    assert cmd_deg[silent] == pytest.approx(cmd_deg[silent - offset_ms])


def _vcan_available() -> bool:
    return Path("/sys/class/net/vcan0").exists()


@pytest.mark.parametrize("interface, channel", [
    ("virtual", "sitl-hil-external"),
    pytest.param("socketcan", "vcan0", marks=pytest.mark.skipif(
        not _vcan_available(), reason="no vcan0 here (no SocketCAN in this kernel; tools/vcan_setup.sh)")),
])
def test_external_servo_status_is_the_ships_rudder(interface, channel):
    # hardware in the loop (docs/hil.md): no embedded node; a servo on the bus (here the
    # simulated node class, standing in for the real one) obeys the autopilot's commands,
    # and the simulator steers the hull with the angle its Status reports
    from autopilot.types import ServoLimits
    lim = ServoLimits(35.0, 5.0)
    real = CanServoNode(wire.open_can_bus(interface, channel), CanServoNodeConfig(), lim)
    ext = sitl.ExternalServo(wire.open_can_bus(interface, channel), lim)
    sc = sitl.load_sim_scenario(PAPER, [("environment", {}), ("sensors", {})])
    ship = sitl.SitlShip(sc, ext)
    autopilot = wire.open_can_bus(interface, channel)
    tids = wire.TransferIdCounter()
    try:
        for k in range(40):                          # 4 s of 0.1 s steps, wall time passed in
            now = k * 0.1
            msg = wire.make_array_command([(0, wire.COMMAND_TYPE_UNITLESS, 10.0 / 35.0)])
            for f in wire.encode_transfer(msg, 10, tids.next("cmd"), 8):
                autopilot.send(f)
            real.service(now, 0.1)                   # the real servo: its own time, its own motion
            ship.step(now)
            # the hull follows the Status (at most the float16 step over the rate limit behind)
            assert ship.sim.rudder_angle_rad == pytest.approx(ext.angle_rad, abs=1e-4)
        # the servo moved 5 deg/s toward 10 deg and the hull saw its reported angle (float16)
        assert math.degrees(ext.angle_rad) == pytest.approx(math.degrees(real.angle_rad), abs=0.02)
        assert 9.0 < math.degrees(ext.angle_rad) <= 10.02
        assert math.degrees(ext.servo.command_rad) == pytest.approx(10.0, abs=0.02)   # recorded command
        st = ext.stats
        assert st.status >= 40 and st.commands == 40 and st.status_rejected == 0
        assert ship.truth_row()[TRUTH_RUDDER] == pytest.approx(ext.angle_rad)
    finally:
        autopilot.close()
        real.close()
        ext.close()


TRUTH_RUDDER = sitl.TRUTH_COLUMNS.index("rudder_rad")


def test_external_servo_refuses_lockstep_and_speed_up(tmp_path, capsys):
    rc = sitl.main(["--scenario", str(PAPER), "--servo", "external", "--speed", "5",
                    "--can-interface", "virtual", "--can-channel", "sitl-hil-refuse"])
    assert rc == 2 and "real time" in capsys.readouterr().err


def test_warm_inverse_gives_the_frames_own_answer_on_the_wire():
    # GLOBAL_POSITION_INT carries 1e-7 deg: the fast inverse must give the same integers
    from autopilot.geo import LocalFrame
    frame = LocalFrame(38.60, 121.90)
    fast = sitl.WarmInverse(frame)
    rng = np.random.default_rng(3)
    n, e = 0.0, 100.0
    for _ in range(300):
        n, e = n + rng.normal(0.0, 1.0), e + rng.normal(0.0, 1.0)
        a, b = fast.to_geodetic(n, e), frame.to_geodetic(n, e)
        assert (round(a[0] * 1e7), round(a[1] * 1e7)) == (round(b[0] * 1e7), round(b[1] * 1e7))
        assert frame.to_local(*a) == pytest.approx((n, e), abs=1e-5)
    a = fast.to_geodetic(19000.0, 5000.0)                # a jump of 19 km: still exact
    assert frame.to_local(*a) == pytest.approx((19000.0, 5000.0), abs=1e-5) and fast.fallbacks == 0


def test_nav_output_sends_both_halves_of_a_sample_in_one_datagram():
    """One sendto per sample: GLOBAL_POSITION_INT then ATTITUDE of the same time_boot_ms in one
    datagram, which a pymavlink parser (the autopilot's per-datagram reader) splits in two."""
    import socket
    from autopilot.geo import LocalFrame
    from autopilot.mavlink_wire import dialect as M
    from autopilot.types import NavState
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    out = sitl.NavOutput(f"udpout:127.0.0.1:{rx.getsockname()[1]}")
    try:
        frame = LocalFrame(59.9, 10.7)
        for k in range(3):
            out.send(NavState(stamp_s=0.1 * k, north_m=10.0 * k, east_m=-5.0, heading_rad=0.3,
                              sog_mps=7.0, cog_rad=0.31, yaw_rate_rad_s=0.01), frame)
        for k in range(3):
            data = rx.recv(4096)
            msgs = M.MAVLink(None).parse_buffer(data)
            assert [m.get_type() for m in msgs] == ["GLOBAL_POSITION_INT", "ATTITUDE"]
            assert msgs[0].time_boot_ms == msgs[1].time_boot_ms == 100 * k
            assert all(m.get_srcSystem() == 250 for m in msgs)
        assert out.samples == 3 and out.send_errors == 0
    finally:
        out.close()
        rx.close()


class _SteppingClock:
    """Wall time that moves by step_s at every look, no sleeping; `hook` runs once, when the
    time first reaches hook_at_s (a frame "arriving" then)."""

    def __init__(self, step_s: float, hook_at_s: float = math.inf, hook=None) -> None:
        self._k, self._step, self._hook_at, self._hook = 0, step_s, hook_at_s, hook

    def now(self) -> float:
        t = self._k * self._step
        self._k += 1
        if self._hook is not None and t >= self._hook_at - 1e-12:
            self._hook()
            self._hook = None
        return t


def test_a_free_running_step_applies_a_command_from_the_moment_it_arrives():
    """sitl._paced_step cuts the plant step where a frame arrives: a command that arrives at
    0.18 of a 0.3 s wall-time slot (0.06 s of the 0.1 s step) moves the rudder for the last
    0.04 s of the step (not for the whole step, nor only from the next one, which cost every
    free-running run a whole step of extra delay)."""
    import threading

    sc = sitl.load_sim_scenario(PAPER)
    node = _node("sitl-test-paced")
    ship = sitl.SitlShip(sc, node)
    sender = wire.open_can_bus("virtual", "sitl-test-paced")
    stop = threading.Event()
    # no frame: one part, the same numbers as the lockstep step
    twin = sitl.SitlShip(sc, _node("sitl-test-paced-twin"))
    sitl._paced_step(ship, _SteppingClock(0.03), stop, 0.02)
    twin.step(0.0)
    assert ship.sim.state_values == twin.sim.state_values and ship.steps == twin.steps == 1

    def command() -> None:
        msg = wire.make_array_command([(0, wire.COMMAND_TYPE_UNITLESS, 1.0)])   # full starboard
        for f in wire.encode_transfer(msg, 10, 0, 8):
            sender.send(f)

    before = node.angle_rad
    # looks at 0.03, 0.06, ...: the frame is sent at the look of 0.15, read at 0.18
    sitl._paced_step(ship, _SteppingClock(0.03, 0.15, command), stop, 0.3)
    moved = math.degrees(node.angle_rad - before)
    assert moved == pytest.approx(5.0 * 0.04, rel=1e-9)           # 5 deg/s for 0.04 s
    assert ship.sim.rudder_angle_rad == pytest.approx(node.angle_rad, abs=1e-12)
    assert ship.sim.t_s == pytest.approx(0.2) and node.commands == 1
    for part in (node, twin.node, sender):
        part.close()
