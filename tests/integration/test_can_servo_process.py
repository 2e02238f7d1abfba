"""Cross-process tests of the DroneCAN rudder link: the autopilot adapter here, the
simulated servo (`python -m sim_bridge.servo_cli`) in a subprocess.

Bus: python-can `udp_multicast` on an IPv6 interface-local group with hop_limit 0 and a
port of its own per test (groups on one port see each other); the same tests run on
SocketCAN `vcan0` where this host has it, and are skipped with the reason where not.
Real time, bounded by pytest-timeout.
"""
from __future__ import annotations

import itertools
import json
import math
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from autopilot import dronecan_wire as wire
from autopilot.clock import MonotonicClock
from autopilot.links.can_bus import CanBusConfig, open_bus
from autopilot.links.can_servo import CanServoAdapter, CanServoConfig, CanServoFault
from autopilot.types import ServoLimits

REPO = Path(__file__).resolve().parents[2]
LIM = ServoLimits(angle_max_deg=35.0, rate_max_deg_s=5.0)
_ports = itertools.count()


def vcan_reason() -> str | None:
    """None if vcan0 is usable here, else why not."""
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except (AttributeError, OSError) as err:
        return f"no SocketCAN in this kernel ({err}); run tools/vcan_setup.sh on a host with vcan"
    if not Path("/sys/class/net/vcan0").exists():
        return "SocketCAN present but no vcan0 (run tools/vcan_setup.sh)"
    return None


@pytest.fixture(params=["udp_multicast", "vcan0"])
def bus_cfg(request) -> CanBusConfig:
    """A bus of its own for this test: unique UDP port (and group) per test and process."""
    if request.param == "vcan0":
        reason = vcan_reason()
        if reason:
            print(f"skipping vcan0 variant: {reason}")
            pytest.skip(reason)
        return CanBusConfig(interface="socketcan", channel="vcan0")
    n = next(_ports)
    port = 41000 + (os.getpid() % 1500) * 16 + n % 16
    return CanBusConfig(interface="udp_multicast", channel=f"ff01::6472:6f6e:{port:x}",
                        port=port, hop_limit=0)


@pytest.fixture
def vessel(tmp_path) -> Path:
    p = tmp_path / "vessel.yaml"
    p.write_text("servo:\n  angle_max_deg: 35.0\n  rate_max_deg_s: 5.0\n")
    return p


class ServoProcess:
    """`python -m sim_bridge.servo_cli` on the test's bus."""

    def __init__(self, cfg: CanBusConfig, vessel: Path, *extra: str) -> None:
        cmd = [sys.executable, "-m", "sim_bridge.servo_cli",
               "--can-interface", cfg.interface, "--can-channel", cfg.channel,
               "--vessel", str(vessel), "--actuator-id", "0", "--node-id", "20", *extra]
        if cfg.port is not None:
            cmd += ["--can-port", str(cfg.port)]
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.stats: dict | None = None

    def stop(self) -> dict:
        if self.stats is None:
            if self.proc.poll() is None:
                self.proc.send_signal(signal.SIGTERM)
            out, err = self.proc.communicate(timeout=10)
            assert self.proc.returncode == 0, err
            self.stats = json.loads(out.strip().splitlines()[-1])
        return self.stats


@pytest.fixture
def start_servo(bus_cfg, vessel):
    procs: list[ServoProcess] = []

    def _start(*extra: str) -> ServoProcess:
        p = ServoProcess(bus_cfg, vessel, *extra)
        procs.append(p)
        return p

    yield _start
    for p in procs:
        if p.proc.poll() is None:
            p.proc.kill()
            p.proc.wait(timeout=5)


@pytest.fixture
def adapter(bus_cfg):
    clock = MonotonicClock()
    a = CanServoAdapter(open_bus(bus_cfg), CanServoConfig(), LIM, clock)
    yield a
    a.close()


def drive(a: CanServoAdapter, seconds: float, until=None, on_step=None) -> float | None:
    """Service the adapter at ~200 Hz for up to seconds; return the time until() held."""
    clock = MonotonicClock()
    end = clock.now() + seconds
    while (now := clock.now()) < end:
        a.service(now)
        if on_step is not None:
            on_step(now)
        if until is not None and until():
            return now
        a.wait(0.005)
    return None


def wait_for_servo(a: CanServoAdapter) -> None:
    assert drive(a, 10.0, lambda: a.feedback is not None and a.servo_health is not None), \
        "servo process never appeared on the bus"


def deg(x: float) -> float:
    return math.degrees(x)


# -- motion ----------------------------------------------------------------------------

@pytest.mark.timeout(30)
def test_20_degree_step_slews_at_5_deg_s_and_stops(adapter, start_servo):
    servo = start_servo()
    wait_for_servo(adapter)
    samples: list[tuple[float, float]] = []

    def record(now: float) -> None:
        fb = adapter.feedback
        if fb is not None and (not samples or fb.stamp_s != samples[-1][0]):
            samples.append((fb.stamp_s, deg(fb.angle_rad)))

    adapter.command(math.radians(20.0))
    assert drive(adapter, 6.0, lambda: adapter.feedback.angle_rad >= math.radians(19.98),
                 record) is not None
    drive(adapter, 1.0, on_step=record)
    mid = [(t, a) for t, a in samples if 2.0 <= a <= 18.0]
    n = len(mid)
    t_mean = sum(t for t, _ in mid) / n
    a_mean = sum(a for _, a in mid) / n
    slope = sum((t - t_mean) * (a - a_mean) for t, a in mid) / \
        sum((t - t_mean) ** 2 for t, _ in mid)
    print(f"measured slew rate {slope:.3f} deg/s over {n} Status samples")
    assert slope == pytest.approx(5.0, rel=0.05)
    final = [a for t, a in samples if t > samples[-1][0] - 0.8]
    assert max(final) == pytest.approx(20.0, abs=0.05)
    assert min(final) == pytest.approx(20.0, abs=0.05)
    assert max(a for _, a in samples) <= 20.05
    assert adapter.faults == frozenset()
    st = servo.stop()
    assert abs(st["angle_deg"] - 20.0) < 0.05


@pytest.mark.timeout(30)
def test_80_degree_command_stops_at_35(adapter, start_servo):
    servo = start_servo()
    wait_for_servo(adapter)
    adapter.command(math.radians(-80.0))
    t0 = time.monotonic()
    t = drive(adapter, 9.0, lambda: adapter.feedback.angle_rad <= math.radians(-34.99))
    assert t is not None and t - t0 == pytest.approx(7.0, rel=0.05)
    peak = [0.0]
    drive(adapter, 0.7, on_step=lambda now: peak.__setitem__(
        0, min(peak[0], deg(adapter.feedback.angle_rad))))
    assert deg(adapter.feedback.angle_rad) == pytest.approx(-35.0, abs=0.03)
    assert peak[0] >= -35.03
    assert adapter.stats.last_command_wire == pytest.approx(-1.0)    # unitless, clamped
    assert servo.stop()["angle_deg"] == pytest.approx(-35.0, abs=0.03)


# -- faults ----------------------------------------------------------------------------

@pytest.mark.timeout(30)
def test_silent_servo_feedback_timeout_detected_in_time(adapter, start_servo):
    start_servo("--fault", "silent", "--fault-after-s", "1.5")
    wait_for_servo(adapter)
    adapter.command(math.radians(5.0))
    t = drive(adapter, 5.0, lambda: CanServoFault.FEEDBACK_TIMEOUT in adapter.faults)
    assert t is not None
    delay = t - adapter.feedback.stamp_s
    print(f"feedback timeout detected {delay * 1000:.1f} ms after the last Status "
          f"(configured {adapter.cfg.feedback_timeout_s * 1000:.0f} ms)")
    assert adapter.cfg.feedback_timeout_s <= delay <= adapter.cfg.feedback_timeout_s + 0.03
    assert CanServoFault.SERVO_OFFLINE not in adapter.faults   # NodeStatus continues


@pytest.mark.timeout(30)
def test_stuck_servo_detected_in_time(adapter, start_servo):
    start_servo("--fault", "stuck", "--fault-after-s", "1.5")
    wait_for_servo(adapter)
    adapter.command(math.radians(30.0))
    last = {"angle": None, "changed_s": None}

    def watch(now: float) -> None:
        fb = adapter.feedback
        if fb.angle_rad != last["angle"]:
            last["angle"], last["changed_s"] = fb.angle_rad, fb.stamp_s

    t = drive(adapter, 8.0, lambda: CanServoFault.TRACKING_ERROR in adapter.faults, watch)
    assert t is not None
    cfg = adapter.cfg
    bound = cfg.tracking_tolerance_deg / LIM.rate_max_deg_s + cfg.tracking_slack_s
    delay = t - last["changed_s"]
    print(f"stuck servo detected {delay:.3f} s after it stopped moving (bound {bound:.2f} s)")
    assert cfg.tracking_slack_s <= delay <= bound + 0.1
    assert CanServoFault.FEEDBACK_TIMEOUT not in adapter.faults


# -- robustness ------------------------------------------------------------------------

def bad_frames(seed: int) -> tuple[list[can.Message], int, int]:
    """Random frames from foreign nodes + malformed ones from both peers' IDs.

    Returns (frames, expected not_ours at the adapter, expected malformed at the adapter).
    """
    rng = random.Random(seed)
    frames: list[can.Message] = []
    for _ in range(150):
        src = rng.choice([n for n in range(1, 128) if n not in (10, 20)])
        frames.append(can.Message(arbitration_id=(rng.getrandbits(22) << 7) | src,
                                  data=rng.randbytes(rng.randint(1, 8))))
    for _ in range(10):
        frames.append(can.Message(arbitration_id=rng.getrandbits(11), is_extended_id=False,
                                  data=rng.randbytes(8)))
    not_ours = len(frames)
    good = wire.encode_transfer(wire.make_status(0, 0.3), 20, 7, 24)
    malformed = 0
    for i in range(15):
        d = bytearray(good[0].data)
        d[3] ^= 1 << (i % 8)
        frames += [can.Message(arbitration_id=good[0].arbitration_id, data=bytes(d)), good[1]]
        malformed += 1
    for n in range(1, 7):
        frames.append(can.Message(arbitration_id=0x1803F314, data=rng.randbytes(n) + b"\xc0"))
        malformed += 1
    servo_side = 0
    for n in (1, 2, 3, 5, 6, 7):
        frames.append(can.Message(arbitration_id=0x0803F20A, data=rng.randbytes(n) + b"\xc2"))
        servo_side += 1
    return frames, not_ours, malformed


@pytest.mark.timeout(30)
def test_random_and_malformed_frames_change_nothing_and_are_counted(adapter, start_servo, bus_cfg):
    servo = start_servo()
    wait_for_servo(adapter)
    adapter.command(math.radians(10.0))
    assert drive(adapter, 4.0, lambda: adapter.feedback.angle_rad >= math.radians(9.98))
    drive(adapter, 0.3)
    before = adapter.stats
    frames, not_ours, malformed = bad_frames(seed=11)
    garbage = 0
    with open_bus(bus_cfg) as injector:
        for i, f in enumerate(frames):
            injector.send(f)
            if bus_cfg.interface == "udp_multicast" and i % 20 == 0:
                injector.bus._multicast.send(os.urandom(12))   # not even a CAN frame
                garbage += 1
            adapter.service(time.monotonic())
            time.sleep(0.0005)
        drive(adapter, 1.0)
    after = adapter.stats
    print(f"adapter counted not_ours +{after.rx.not_ours - before.rx.not_ours}, "
          f"malformed +{after.rx.malformed - before.rx.malformed}, "
          f"undecodable +{after.rx_undecodable - before.rx_undecodable}")
    assert after.rx.not_ours - before.rx.not_ours == not_ours
    assert after.rx.malformed - before.rx.malformed == malformed
    assert after.rx_undecodable - before.rx_undecodable == garbage
    assert deg(adapter.feedback.angle_rad) == pytest.approx(10.0, abs=0.02)
    assert adapter.faults == frozenset()
    st = servo.stop()
    assert st["angle_deg"] == pytest.approx(10.0, abs=0.02)
    assert st["rx"]["malformed"] >= 6 and st["rx_undecodable"] == garbage
    assert st["commands_rejected"] == 0


@pytest.mark.timeout(30)
def test_wild_upstream_values_never_reach_the_wire(adapter, start_servo, bus_cfg):
    start_servo()
    wait_for_servo(adapter)
    values: list[float] = []
    rx = wire.Receiver(0, lambda cid: cid.data_type_id == wire.DTID_ARRAY_COMMAND
                       and not cid.service, wire.RxCounters())
    with open_bus(bus_cfg) as sniffer:
        adapter.start(rate_hz=100.0)          # background-thread mode
        for wild in (1e9, math.nan, -1e9, math.inf, -math.inf, math.nan):
            adapter.command(wild)
            end = time.monotonic() + 0.4
            while time.monotonic() < end:
                m = sniffer.recv(0.05)
                if m is not None and (got := rx.feed(m, 0.0)) is not None \
                        and got.can_id.source_node_id == 10:
                    values += [v for _, _, v in wire.array_command_entries(got.payload)]
        adapter.stop()
    print(f"sniffed {len(values)} ArrayCommand values, max |value| {max(map(abs, values))}")
    assert len(values) >= 80
    assert all(math.isfinite(v) and abs(v) <= 1.0 for v in values)
    assert adapter.stats.commands_nonfinite == 4
    fb = adapter.feedback
    assert abs(fb.angle_rad) <= LIM.angle_max_rad
