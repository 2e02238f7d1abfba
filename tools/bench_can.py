"""CAN rudder link latency benchmark: `can_latency_p50_ms`, `can_latency_p99_ms`.

Time from the autopilot adapter's send of an ArrayCommand to the arrival, back in the
autopilot process, of the servo's Status that reflects it, with the simulated servo
(`python -m sim_bridge.servo_cli`) in a second process, over python-can udp_multicast
(IPv6 interface-local group, hop_limit 0, a port of its own).

"Reflects it": commands alternate between +0.5 and -0.5 deg at 50 Hz; the servo (rate
100 deg/s here, so it settles on each target within 10 ms, before the next command)
answers each command with a Status; the first Status whose position has left the old
target toward the new one closes the measurement. Run: `python tools/bench_can.py` (prints JSON).

The floor beside it (`can_bare_roundtrip_p50_ms` / `_p99_ms`): one classic frame out and
one back between the same two kinds of process on the same interface, python-can alone
(an echo child, `python tools/bench_can.py --echo PORT`), no DroneCAN and none of our
code. The command -> Status path is three frames (a one-frame ArrayCommand out, the
two-frame Status transfer back: 8 bytes of payload and the tail byte) plus both codecs.
"""
from __future__ import annotations

import json
import math
import os
import signal
import statistics
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from autopilot.clock import MonotonicClock  # noqa: E402
from autopilot.links.can_bus import CanBusConfig, open_bus  # noqa: E402
from autopilot.links.can_servo import CanServoAdapter, CanServoConfig  # noqa: E402
from autopilot.types import ServoLimits  # noqa: E402


def bench_can_latency(samples: int = 400, warmup: int = 25) -> dict:
    """Measure command -> reflecting Status latency between two processes.

    Args:
        samples: measured command cycles (50 Hz). warmup: cycles discarded first.
    Returns:
        {"can_latency_p50_ms", "can_latency_p99_ms", "can_latency_max_ms",
         "can_latency_samples", "can_latency_missed"}.
    """
    bus_cfg = _udp_cfg(52000 + os.getpid() % 4000)
    limits = ServoLimits(angle_max_deg=35.0, rate_max_deg_s=100.0)
    with tempfile.TemporaryDirectory() as tmp:
        vessel = Path(tmp) / "vessel.yaml"
        vessel.write_text("servo:\n  angle_max_deg: 35.0\n  rate_max_deg_s: 100.0\n")
        proc = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge.servo_cli", "--can-interface", "udp_multicast",
             "--can-channel", bus_cfg.channel, "--can-port", str(bus_cfg.port), "--vessel", str(vessel)],
            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        clock = MonotonicClock()
        try:
            with CanServoAdapter(open_bus(bus_cfg), CanServoConfig(command_type="position"),
                                 limits, clock) as a:
                return _measure(a, clock, samples, warmup)
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()


def _udp_cfg(port: int) -> CanBusConfig:
    """The benchmarks' bus: an interface-local IPv6 group of its own port, hop limit 0."""
    return CanBusConfig(interface="udp_multicast", channel=f"ff01::6472:6f6e:{port:x}",
                        port=port, hop_limit=0)


def _p99(sorted_ms: list[float]) -> float:
    """The 99th percentile of sorted samples (nearest rank)."""
    return sorted_ms[min(len(sorted_ms) - 1, int(math.ceil(0.99 * len(sorted_ms))) - 1)]


def _f16(x: float) -> float:
    """x rounded to float16, as Status.position carries it."""
    return struct.unpack("<e", struct.pack("<e", x))[0]


def _measure(a: CanServoAdapter, clock: MonotonicClock, samples: int, warmup: int) -> dict:
    end = clock.now() + 10.0
    while a.feedback is None and clock.now() < end:     # wait for the servo process
        a.service(clock.now())
        a.wait(0.01)
    if a.feedback is None:
        raise RuntimeError("servo process did not appear on the bus")
    lat_ms: list[float] = []
    missed = 0
    target = math.radians(0.5)
    for i in range(samples + warmup):
        target = -target
        a.command(target)
        a.poll(clock.now())
        old = _f16(-target)                             # where the servo has settled
        sent = a.stats.tx_commands
        while a.stats.tx_commands == sent:              # send at the 50 Hz schedule
            a.service(clock.now())
            if a.stats.tx_commands == sent:
                a.wait(0.0005)
        t_send = a.stats.last_command_tx_s
        n_status = a.stats.rx_status
        deadline = t_send + 0.1
        got = None
        while clock.now() < deadline:
            a.wait(deadline - clock.now())
            a.poll(clock.now())
            st = a.stats
            if st.rx_status != n_status:
                n_status = st.rx_status
                fb = a.feedback
                if (fb.angle_rad - old) * target > 0.0:
                    got = fb.stamp_s - t_send
                    break
        if i < warmup:
            continue
        if got is None:
            missed += 1
        else:
            lat_ms.append(got * 1000.0)
    lat_ms.sort()
    return {"can_latency_p50_ms": round(statistics.median(lat_ms), 3),
            "can_latency_p99_ms": round(_p99(lat_ms), 3),
            "can_latency_max_ms": round(lat_ms[-1], 3),
            "can_latency_samples": len(lat_ms),
            "can_latency_missed": missed}


_ECHO_REQ, _ECHO_REP = 0x100, 0x200


def _bare_bus(port: int):
    """python-can's own bus on _udp_cfg(port), without our wire layer."""
    import can

    cfg = _udp_cfg(port)
    return can.Bus(interface=cfg.interface, channel=cfg.channel, port=cfg.port,
                   hop_limit=cfg.hop_limit, receive_own_messages=False)


def _echo(port: int, duration_s: float = 60.0) -> None:
    """Child of bare_roundtrip: answer every request frame with one frame, at once."""
    import can

    bus = _bare_bus(port)
    clock = MonotonicClock()
    end = clock.now() + duration_s
    try:
        while clock.now() < end:
            m = bus.recv(0.5)
            if m is not None and m.arbitration_id == _ECHO_REQ:
                bus.send(can.Message(arbitration_id=_ECHO_REP, data=m.data, is_extended_id=True))
    finally:
        bus.shutdown()


def _ping(bus, clock: MonotonicClock, seq: int, period_s: float = 0.02) -> float | None:
    """Send request seq, wait for its echo within the period; the round trip [ms] or None.
    Returns at the end of the period (the 50 Hz schedule)."""
    import can

    t0 = clock.now()
    bus.send(can.Message(arbitration_id=_ECHO_REQ, data=seq.to_bytes(4, "little"), is_extended_id=True))
    got = None
    while got is None and clock.now() < t0 + period_s:
        m = bus.recv(max(t0 + period_s - clock.now(), 0.0))
        if m is not None and m.arbitration_id == _ECHO_REP and int.from_bytes(m.data, "little") == seq:
            got = (clock.now() - t0) * 1000.0
    clock.sleep_until(t0 + period_s)
    return got


def bare_roundtrip(samples: int = 400, warmup: int = 25) -> dict:
    """One frame out, one back, python-can udp_multicast between two processes, 50 Hz."""
    port = 56000 + os.getpid() % 4000
    proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--echo", str(port)],
                            cwd=REPO, stdout=subprocess.DEVNULL)
    clock = MonotonicClock()
    bus = _bare_bus(port)
    lat_ms: list[float] = []
    try:
        seq = 0
        while _ping(bus, clock, seq) is None:          # until the child answers (<= 10 s)
            seq += 1
            if seq > 500:
                raise RuntimeError("bare round trip: the echo process never answered")
        for i in range(samples + warmup):
            got = _ping(bus, clock, seq + 1 + i)
            if i >= warmup and got is not None:
                lat_ms.append(got)
    finally:
        bus.shutdown()
        proc.kill()
        proc.wait(10)
    lat_ms.sort()
    return {"can_bare_roundtrip_p50_ms": round(statistics.median(lat_ms), 3),
            "can_bare_roundtrip_p99_ms": round(_p99(lat_ms), 3),
            "can_bare_roundtrip_missed": samples - len(lat_ms)}


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--echo":
        _echo(int(sys.argv[2]))
    else:
        print(json.dumps({**bench_can_latency(), **bare_roundtrip()}))
