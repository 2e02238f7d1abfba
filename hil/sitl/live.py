"""`hil sitl`: the simulator and the autopilot kept running for a ground station to join
(docs/sitl.md, "A ground station of your own"), as ArduPilot users start sim_vehicle.py
and then connect QGroundControl, MAVProxy or MAVSDK.

    hil sitl --scenario S [--speed N] [--gcs-port P] [--set key=value ...] [--start-now]

Nothing is uploaded, set or armed here. The vehicle sends MAVLink to udp 127.0.0.1:P
(14550: QGroundControl's default, as ArduPilot SITL's output), listens for a second
station on its udpin port, and sends a copy to a private port this process watches
(passively: no heartbeat of ours, so the vehicle's GCS failsafe sees only real stations).
By default the ship waits at the scenario's initial state (the simulator held, the
frames' time running in real time with the ship pinned there, so the vehicle's position
stays live: `sim-bridge sitl --hold --hold-clock-runs`) until the vehicle is armed in AUTO
or GUIDED: setting up a
mission takes minutes of wall time, and a ship that sailed meanwhile would start the
mission from wherever it drifted, not from the scenario's start. `--start-now` releases
time at once (the ship sails on the initial rudder). Ctrl-C stops both processes.
"""
from __future__ import annotations

import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, TextIO

import yaml

from autopilot.configio import load_yaml
from autopilot.mavlink_wire import dialect as M
from hil.gcs import GcsError, GroundStation
from hil.scenario import Scenario
from hil.sitl.errors import SitlError
from hil.sitl.processes import ManagedProcess
from hil.sitl.setup import BASE_CONFIG, SitlPorts, allocate_ports, autopilot_config, effective_controller, \
    free_port, scenario_mapping
from hil.sitl.telemetry import VEHICLE_SYSID, Telemetry

DEFAULT_GCS_PORT = 14550
RELEASE_MODES = {10: "AUTO", 15: "GUIDED"}       # ArduRover custom_mode numbers (docs/mavlink.md)


@dataclass(frozen=True)
class LivePorts:
    """The ports of a `hil sitl` session."""

    gcs_port: int          # the vehicle sends here (udpout): the user's ground station
    gcs2_port: int         # the vehicle listens here (udpin): a second station
    monitor_port: int      # the vehicle sends a copy here: this process watches arming
    run: SitlPorts         # nav port, CAN port and group


def connect_help(ports: LivePorts, scenario: Scenario, speed: float, start_now: bool, out: Path) -> str:
    """What `hil sitl` prints once both processes are up."""
    o = scenario.origin
    start = ("time runs from now" if start_now else
             "the ship waits at its initial state until armed in AUTO or GUIDED")
    return "\n".join([
        f"SITL {scenario.name}: {speed:g}x real time, {start}",
        f"  origin {o.lat_deg:.6f} {o.lon_deg:.6f} (local north/east 0/0); ship at north "
        f"{scenario.initial.north_m:g} m, east {scenario.initial.east_m:g} m, heading {scenario.initial.heading_deg:g} deg",
        f"  the vehicle (sysid {VEHICLE_SYSID}) sends MAVLink to udp 127.0.0.1:{ports.gcs_port}; a second "
        f"station may send to udp 127.0.0.1:{ports.gcs2_port}",
        "  connect:",
        f"    QGroundControl: start it (it listens on UDP {ports.gcs_port} when that is 14550; "
        f"else Application Settings > Comm Links > UDP, port {ports.gcs_port})",
        f"    MAVProxy:       mavproxy.py --master=udpin:127.0.0.1:{ports.gcs_port}",
        f"    MAVSDK:         await System().connect(system_address=\"udpin://0.0.0.0:{ports.gcs_port}\")"
        f"  (MAVSDK < 2: \"udp://:{ports.gcs_port}\")",
        f"    pymavlink:      mavutil.mavlink_connection(\"udpin:127.0.0.1:{ports.gcs_port}\")",
        f"  nav UDP {ports.run.nav_port}, CAN udp_multicast {ports.run.can_group} port {ports.run.can_port}",
        f"  logs: {out / 'autopilot.log'}, {out / 'sim.log'}, truth {out / 'truth.csv'}, .tlog in {out}",
        "  Ctrl-C stops both.",
    ])


def live_ports(gcs_port: int) -> LivePorts:
    """Free ports for the rest (the GCS port is the user's choice), all distinct."""
    run = allocate_ports()
    taken = {gcs_port, run.gcs_port, run.gcs2_port, run.nav_port, run.can_port}
    while True:
        monitor = free_port()
        if monitor not in taken:
            break
    gcs2 = run.gcs2_port if run.gcs2_port != gcs_port else run.gcs_port
    return LivePorts(gcs_port, gcs2, monitor, run)


def serve_sitl(scenario: Scenario, out_dir: str | Path, speed: float = 1.0, gcs_port: int = DEFAULT_GCS_PORT,
               start_now: bool = False, stop: threading.Event | None = None, python: str = sys.executable,
               echo: TextIO = sys.stdout, startup_timeout_s: float = 30.0,
               on_ready: Callable[[LivePorts], None] | None = None) -> int:
    """Run simulator + autopilot until stop is set (Ctrl-C: SIGINT sets it); returns 0.

    Args:
        scenario: the scenario (vessel, environment, initial state; its waypoints are not
            uploaded). out_dir: config, logs, .tlog, truth. speed: simulated seconds per wall
            second. gcs_port: where the vehicle sends. start_now: no hold. stop: ends the
            session. python: interpreter for the children. echo: where the help goes.
        startup_timeout_s: wall time for the first heartbeat. on_ready: called with the ports.
    Raises:
        SitlError: a process died or did not come up; the message names its log.
    """
    if not speed > 0.0:
        raise SitlError(f"--speed {speed}: expected > 0")
    stop = stop or threading.Event()
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    for f in ("mission.json", "params.json"):       # a fresh vehicle every session
        (out / "state" / f).unlink(missing_ok=True)
    ports = live_ports(gcs_port)
    base = load_yaml(BASE_CONFIG)
    cfg = autopilot_config(scenario, ports.run, out, effective_controller(scenario, base), base)
    cfg["nav"]["stale_after_s"] = base.get("nav", {}).get("stale_after_s", 1.0)   # the clock runs while held
    cfg["mavlink"]["links"] = [f"udpout:127.0.0.1:{ports.gcs_port}", f"udpin:127.0.0.1:{ports.gcs2_port}",
                               f"udpout:127.0.0.1:{ports.monitor_port}"]
    (out / "autopilot.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    (out / "scenario.yaml").write_text(yaml.safe_dump(scenario_mapping(scenario), sort_keys=False))
    ap = ManagedProcess("autopilot", [python, "-m", "autopilot.app", "--config", str(out / "autopilot.yaml"),
                                      "--log-level", "INFO"], out / "autopilot.log")
    sim_argv = [python, "-m", "sim_bridge.sitl", "--scenario", str(out / "scenario.yaml"), "--speed", f"{speed:g}",
                "--nav-url", f"udpout:127.0.0.1:{ports.run.nav_port}", "--can-channel", ports.run.can_group,
                "--can-port", str(ports.run.can_port), "--truth", str(out / "truth.csv"), "--log-level", "INFO"]
    sim = ManagedProcess("simulator", sim_argv + ([] if start_now else ["--hold", "--hold-clock-runs"]),
                         out / "sim.log",
                         stdout_path=out / "sim-summary.json", may_finish=True)
    tel = Telemetry()
    monitor: GroundStation | None = None
    try:
        monitor = GroundStation(f"udpin:127.0.0.1:{ports.monitor_port}", target_sysid=VEHICLE_SYSID,
                                heartbeats=False, on_message=tel.feed,
                                on_tick=lambda: (ap.check(), sim.check()))
        ap.start()
        sim.start()
        if not monitor.wait_until(lambda: tel.heartbeats > 0 or stop.is_set(), startup_timeout_s):
            raise SitlError(f"no autopilot heartbeat within {startup_timeout_s:.0f} s; see {ap.log_path}: {ap.tail()}")
        print(connect_help(ports, scenario, speed, start_now, out), file=echo, flush=True)
        if on_ready is not None:
            on_ready(ports)
        released = start_now
        while not stop.is_set():
            monitor.pump(0.2)
            if not released and tel.armed and tel.mode in RELEASE_MODES:
                sim.signal(signal.SIGUSR1)
                released = True
                print(f"armed in {RELEASE_MODES[tel.mode]}: time runs ({speed:g}x)", file=echo, flush=True)
            if not sim.alive():
                print(f"the simulator ended at t = {tel.last_t_s:.0f} s (the scenario's duration_s)",
                      file=echo, flush=True)
                break
    except GcsError as err:
        raise SitlError(f"{err}; see {ap.log_path}: {ap.tail()}") from err
    finally:
        sim.stop()
        ap.stop()
        if monitor is not None:
            monitor.close()
    print(f"stopped; logs in {out}", file=echo, flush=True)
    return 0


def run_until_interrupted(run: Callable[[threading.Event], int]) -> int:
    """Run with SIGINT/SIGTERM setting the stop event (a clean stop of both children)."""
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return run(stop)
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
