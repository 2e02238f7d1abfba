"""End-to-end latency of the autopilot process: `e2e_latency_p50_ms`, `e2e_latency_p99_ms`.

This process plays the simulator of a SITL run: it sends a nav sample (GLOBAL_POSITION_INT +
ATTITUDE, sysid 250) over MAVLink UDP to the real autopilot process (`python -m
autopilot.app`, configured as `hil run` configures it: hil.sitl.setup.autopilot_config,
`nav.clock: sim`), and waits for the rudder command the autopilot computed from it on the
run's CAN bus (udp_multicast, an ff01:: group of its own, hop limit 0). The simulated servo
node (node 20) is embedded here as in `sim-bridge sitl`, so the autopilot sees a healthy
servo, and it is stepped by the sample's 0.1 s of ship time per sample.

"Computed from it": each sample advances ship time by one control period (0.1 s), so the
autopilot runs exactly one control step per sample. The ship is armed in AUTO on the paper
mission's first leg and its heading alternates between 30 deg either side of the leg every
40 samples, so the rate-limited rudder demand slews and changes at every step. The command
of sample k is the first ArrayCommand received after sample k was sent whose value differs
from the last value received before it (periodic repeats of the old demand do not count),
and before sample k+1 is sent; a sample without one is counted in `e2e_unmatched`.
Latency = kernel receive stamp of that CAN frame (SO_TIMESTAMPNS) - wall time just before
the first nav datagram of the sample went out; both are `time.time()` stamps.

Run: `python tools/bench_e2e.py [--samples 400] [--period-ms 10]` (prints JSON);
`tools/bench.py --only e2e_latency_p50_ms` (the defaults: 400 samples 10 ms apart, 10x).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import selectors
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from autopilot import dronecan_wire as wire  # noqa: E402
from autopilot.configio import load_yaml  # noqa: E402
from autopilot.control.path_controller import controller_config  # noqa: E402
from autopilot.geo import LocalFrame  # noqa: E402
from autopilot.links.can_servo import CanServoConfig  # noqa: E402
from autopilot.mavlink_wire import dialect as M  # noqa: E402
from autopilot.types import NavState  # noqa: E402
from hil.gcs import GroundStation  # noqa: E402
from hil.scenario import load_scenario  # noqa: E402
from hil.sitl.processes import process_cpu_s  # noqa: E402
from hil.sitl.setup import BASE_CONFIG, allocate_ports, autopilot_config, effective_controller, mission_items  # noqa: E402
from sim_bridge.can_servo_node import CanServoNode, CanServoNodeConfig  # noqa: E402
from sim_bridge.sitl import NavOutput  # noqa: E402
from sim_bridge.vessel import load_vessel  # noqa: E402

SCENARIO = REPO / "configs" / "scenarios" / "paper_prediction.yaml"
AUTOPILOT_NODE_ID = 10
SAMPLE_S = 0.1                 # ship time per sample: one control period
SWING_SAMPLES = 40             # heading side changes every this many samples
SWING_RAD = math.radians(30.0)


def _command_timing() -> str | None:
    """"on_step" where the CAN adapter has it (the command right after each control step,
    issue 10 section 1), else None: the 50 Hz periodic command (then most samples' commands
    arrive after the next sample, and count as unmatched)."""
    names = {f.name for f in dataclasses.fields(CanServoConfig)}
    return "on_step" if "command_timing" in names else None


def _pct(sorted_ms: list[float], q: float) -> float:
    return sorted_ms[min(len(sorted_ms) - 1, max(int(math.ceil(q * len(sorted_ms))) - 1, 0))]


class _Sim:
    """The simulator side: nav output, the embedded servo node, a sniffer on the bus."""

    def __init__(self, nav_port: int, group: str, can_port: int, limits: Any) -> None:
        self.out = NavOutput(f"udpout:127.0.0.1:{nav_port}")
        self.node = CanServoNode(wire.open_can_bus("udp_multicast", group, can_port, 0),
                                 CanServoNodeConfig(), limits)
        self.sniff_bus = wire.open_can_bus("udp_multicast", group, can_port, 0)
        self.rx = wire.Receiver(0, lambda cid: (not cid.service and cid.source_node_id == AUTOPILOT_NODE_ID
                                                and cid.data_type_id == wire.DTID_ARRAY_COMMAND),
                                wire.RxCounters())
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.sniff_bus.fileno(), selectors.EVENT_READ, "sniff")
        self.sel.register(self.node._bus.fileno(), selectors.EVENT_READ, "node")
        self.frame: LocalFrame | None = None
        self.commands: list[tuple[float, float]] = []      # (kernel receive time [s], wire value)

    def pump(self, timeout_s: float) -> None:
        """Wait up to timeout_s for CAN frames; record commands, let the node answer."""
        for key, _ in self.sel.select(timeout_s):
            if key.data == "sniff":
                while True:
                    msg = self.sniff_bus.recv(0.0)
                    if msg is None:
                        break
                    got = self.rx.feed(msg, time.monotonic())
                    if got is not None:
                        for _a, _c, v in wire.array_command_entries(got.payload):
                            self.commands.append((msg.timestamp, v))
            else:
                self.node.service(time.monotonic(), 0.0)

    def close(self) -> None:
        self.sel.close()
        self.out.close()
        self.node.close()
        self.sniff_bus.close()


def bench_e2e_latency(samples: int = 400, period_s: float = 0.01, warmup: int = 40,
                      trace: list | None = None) -> dict[str, Any]:
    """Measure sample -> command latency through the real autopilot process.

    Args:
        samples: measured samples. period_s: wall time between samples (0.01 s: 10x real
            time). warmup: samples sent first and not measured.
    Returns:
        {"e2e_latency_p50_ms", "e2e_latency_p99_ms", "e2e_latency_max_ms", "e2e_samples",
         "e2e_unmatched", "e2e_period_ms", "load_avg_1min"}.
    """
    scenario = load_scenario(SCENARIO)
    base = load_yaml(BASE_CONFIG)
    ctl_map = effective_controller(scenario, base)
    cfg = controller_config(ctl_map, "bench")
    ports = allocate_ports()
    frame = LocalFrame(scenario.origin.lat_deg, scenario.origin.lon_deg)
    limits = load_vessel(scenario.vessel_path).servo
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        ap_cfg = autopilot_config(scenario, ports, out, ctl_map, base)
        ap_cfg["mavlink"]["tlog"] = False
        timing = _command_timing()
        if timing:
            ap_cfg.setdefault("can_servo", {})["command_timing"] = timing
        (out / "autopilot.yaml").write_text(yaml.safe_dump(ap_cfg, sort_keys=False))
        sim = _Sim(ports.nav_port, ports.can_group, ports.can_port, limits)
        gcs = GroundStation(f"udpin:127.0.0.1:{ports.gcs_port}")
        log_fh = (out / "autopilot.log").open("w")
        proc = subprocess.Popen([sys.executable, "-m", "autopilot.app", "--config", str(out / "autopilot.yaml"),
                                 "--log-level", "WARNING"], cwd=REPO, stdout=log_fh, stderr=subprocess.STDOUT)
        ini = scenario.initial
        psi = math.radians(ini.heading_deg)
        ship = NavState(0.0, ini.north_m, ini.east_m, heading_rad=psi, sog_mps=ini.u_mps, cog_rad=psi,
                        yaw_rate_rad_s=0.0)
        halt = threading.Event()
        clock_k = [0]                  # samples sent so far (ship time = k * SAMPLE_S)

        def sail() -> None:            # while the ground station sets up: real time, ship at rest
            next_s = time.monotonic()
            while not halt.is_set():
                if time.monotonic() >= next_s:
                    sim.node.service(time.monotonic(), SAMPLE_S)
                    sim.out.send(dataclasses.replace(ship, stamp_s=clock_k[0] * SAMPLE_S), frame)
                    clock_k[0] += 1
                    next_s += SAMPLE_S
                sim.pump(0.01)

        feeder = threading.Thread(target=sail, daemon=True)
        feeder.start()
        try:
            gcs.wait_heartbeat(30.0)
            items = mission_items(scenario, frame, cfg.guidance.acceptance_radius_m)
            gcs.upload_mission(items)
            # arm only once the vehicle has a position (refused 'Arm: no position' when the
            # bench ran right after the CAN benchmark: the first samples were not read yet)
            if gcs.recv("GLOBAL_POSITION_INT", 15.0) is None:
                raise RuntimeError("bench_e2e: the vehicle reports no position")
            gcs.arm()                                   # in HOLD, then AUTO (as hil/sitl/run.py)
            gcs.set_mode("AUTO")
            gcs.execute(M.MAV_CMD_MISSION_START, 0, 0)
            halt.set()
            feeder.join(2.0)
            cpu0 = process_cpu_s(proc.pid)
            out = _measure(sim, gcs, ship, clock_k[0], frame, scenario, samples, period_s, warmup, trace)
            # the autopilot's CPU time per sample: what the code costs, whatever the load
            out["e2e_autopilot_cpu_ms_per_sample"] = round((process_cpu_s(proc.pid) - cpu0) * 1000.0 / (samples + warmup), 3)
            return out
        finally:
            halt.set()
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
            log_fh.close()
            gcs.close()
            sim.close()


def match_commands(sends: list[float], commands: list[tuple[float, float]],
                   trace: list | None = None) -> tuple[list[float], int]:
    """Latencies [ms] of the samples sent at sends[:-1] (module doc's rule), and how many had
    no command: the first command stamped in [send k, send k+1) whose value differs from the
    last command stamped before send k. sends ends with the end of the last window."""
    lat_ms: list[float] = []
    unmatched = 0
    i = 0
    last_value: float | None = None
    for k in range(len(sends) - 1):
        while i < len(commands) and commands[i][0] < sends[k]:
            last_value = commands[i][1]
            i += 1
        got = None
        j = i
        while j < len(commands) and commands[j][0] < sends[k + 1]:
            if got is None and commands[j][1] != last_value:
                got = commands[j][0] - sends[k]
            j += 1
        if trace is not None:
            trace.append((got, last_value, [(st - sends[k], v) for st, v in commands[i:j]]))
        if got is None:
            unmatched += 1
        else:
            lat_ms.append(got * 1000.0)
    return lat_ms, unmatched


def _measure(sim: _Sim, gcs: GroundStation, ship0: NavState, k0: int, frame: LocalFrame, scenario: Any,
             samples: int, period_s: float, warmup: int, trace: list | None = None) -> dict[str, Any]:
    """The measurement loop (module doc); trace, when given, gets per sample (latency [s] or None,
    the value before, [(receipt - send [s], value)] of the commands in its window)."""
    (n0, e0), (n1, e1) = scenario.waypoints[0], scenario.waypoints[1]
    leg = math.atan2(e1 - e0, n1 - n0)
    next_wall = time.monotonic()
    sends: list[float] = []                          # time.time() just before each sample
    for k in range(1, samples + warmup + 1):
        t = (k0 + k) * SAMPLE_S
        side = 1.0 if (k // SWING_SAMPLES) % 2 == 0 else -1.0
        hdg = leg + side * SWING_RAD
        d = ship0.sog_mps * k * SAMPLE_S
        nav = dataclasses.replace(ship0, stamp_s=t, north_m=ship0.north_m + d * math.cos(leg),
                                  east_m=ship0.east_m + d * math.sin(leg), heading_rad=hdg, cog_rad=leg)
        while True:                                  # until this sample's send time, serve the bus
            wait = next_wall - time.monotonic()
            if wait <= 0.0:
                break
            sim.pump(wait)
        sim.node.service(time.monotonic(), SAMPLE_S)  # the servo moves by the sample's ship time
        sends.append(time.time())
        sim.out.send(nav, frame)
        next_wall += period_s
        gcs.drain()                                   # keep the GCS socket from filling
    end = time.monotonic() + 5 * period_s
    while time.monotonic() < end:
        sim.pump(end - time.monotonic())
    lat_ms, unmatched = match_commands(sends[warmup:] + [math.inf], sim.commands, trace)
    lat_ms.sort()
    if not lat_ms:
        raise RuntimeError("e2e bench: no command matched a sample (autopilot not in AUTO?)")
    return {"e2e_latency_p50_ms": round(statistics.median(lat_ms), 3),
            "e2e_latency_p99_ms": round(_pct(lat_ms, 0.99), 3),
            "e2e_latency_max_ms": round(lat_ms[-1], 3),
            "e2e_samples": len(lat_ms), "e2e_unmatched": unmatched,
            "e2e_period_ms": period_s * 1000.0,
            "e2e_command_timing": _command_timing() or "periodic",
            "load_avg_1min": round(os.getloadavg()[0], 2)}


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=400)
    ap.add_argument("--period-ms", type=float, default=10.0, help="wall time between samples")
    args = ap.parse_args(argv)
    print(json.dumps(bench_e2e_latency(args.samples, args.period_ms / 1000.0)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
