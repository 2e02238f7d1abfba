"""Cross-process SITL runner: the autopilot and the simulator as separate processes over
the real links (docs/sitl.md).

    run_sitl(scenario, out_dir, speed) -> SitlRunResult (a hil.track.RunResult)

    hil (this process: hil.gcs.GroundStation on the vehicle's first link)
      |  mission upload, DO_SET_HOME, AUTO, arm, MISSION_START; telemetry (50 Hz wall)
      v
    autopilot --config out/autopilot.yaml   <--- GLOBAL_POSITION_INT + ATTITUDE (UDP) ---+
      |  DroneCAN ArrayCommand (udp_multicast, ff01:: group, own port)                     |
      v                                                                                    |
    sim-bridge sitl --scenario out/scenario.yaml --hold   (MMG ship + servo node) ---------+
      writes out/truth.csv

The parts: hil.sitl.setup (ports, the autopilot's config, the scenario file, the mission),
hil.sitl.processes (the children), hil.gcs (the ground station), hil.sitl.telemetry (what it
records), hil.sitl.merge (telemetry onto the truth). This module puts them in order. The
finish is MISSION_ITEM_REACHED of item N (the scenario's last waypoint); the run ends
after_finish_s later. The wall clock is read here only to pace waits, time out and report.
"""
from __future__ import annotations

import json
import logging
import math
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import yaml

from autopilot.configio import ConfigError, load_yaml
from autopilot.control_log import read_control_log
from autopilot.control.path_controller import controller_config, parse_turn_replans, planned_track
from autopilot.geo import LocalFrame
from autopilot.mavlink_wire import dialect as M
from autopilot.types import Waypoint
from hil.gcs import GcsError, GroundStation
from hil.scenario import Scenario
from hil.sitl.errors import SitlError
from hil.sitl.merge import merge_track, read_truth
from hil.sitl.processes import ManagedProcess
from hil.sitl.setup import (BASE_CONFIG, SitlPorts, allocate_ports, autopilot_config, effective_controller,
                            mission_items, scenario_mapping)
from hil.sitl.telemetry import VEHICLE_COMPID, VEHICLE_SYSID, Telemetry
from hil.track import RunResult
from sim_bridge.vessel import load_vessel

log = logging.getLogger(__name__)

DEFAULT_SPEED = 12.0             # make run: ~3040 s simulated in ~4.3 min (docs/sitl.md)
TELEMETRY_HZ = 50.0              # the vehicle's maximum stream rate (docs/mavlink.md)
RECORDED = (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT,
            M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT)


@dataclass
class SitlRunResult(RunResult):
    """RunResult plus what only a cross-process run has (metrics.json `sitl`)."""

    sitl: dict[str, Any] = field(default_factory=dict)


def parse_control_stats(log_text: str) -> dict[str, Any] | None:
    """The autopilot's control-task counters (its shutdown line), if present."""
    for line in reversed(log_text.splitlines()):
        if "control task:" in line:
            _, _, rest = line.partition("control task:")
            try:
                return json.loads(rest)
            except ValueError:
                return None
    return None


@dataclass
class _Run:
    """One run's files, processes and timings (wall monotonic [s])."""

    out: Path
    ports: SitlPorts
    ap: ManagedProcess
    sim: ManagedProcess
    truth_path: Path
    wall0_s: float = 0.0
    released_s: float | None = None
    end_s: float | None = None
    cpu_s: dict[str, float | None] = field(default_factory=dict)


def run_sitl(scenario: Scenario, out_dir: str | Path, speed: float = DEFAULT_SPEED,
             controller_overrides: dict[str, Any] | None = None, ports: SitlPorts | None = None,
             startup_timeout_s: float = 30.0, python: str = sys.executable,
             lockstep: bool = False, progress: Callable[[Progress], None] | None = None,
             hil_can: str | None = None, params: Mapping[str, float] | None = None) -> SitlRunResult:
    """Run one scenario with the autopilot and the simulator as separate processes.

    Args:
        scenario: the scenario. out_dir: where config, logs, .tlog, truth go.
        speed: simulated seconds per wall second (free-running; ignored with lockstep).
            controller_overrides: laid over the
            scenario's controller section (as run_lockstep). ports: this run's ports
            (default: allocate_ports()). startup_timeout_s: wall time allowed for each of
            heartbeat and first position. python: interpreter for the children.
        lockstep: the simulator steps only when the autopilot's command for the sample
            has arrived over CAN (`sim-bridge sitl --lockstep`, docs/sitl.md), as fast
            as the two processes go.
        progress: called about 5 times a second of wall time while sailing (a progress bar).
        hil_can: hardware in the loop (docs/hil.md): the SocketCAN channel of a real servo
            (can0); the simulator runs no servo of its own and takes the real one's Status as
            the rudder, in real time (speed 1, no lockstep).
        params: ground-station parameters the run's GCS sets over MAVLink (PARAM_SET, the
            echo checked) before it uploads the mission, as a user would (e.g. AUTO_HEAVY 1).
    Returns:
        The result (scored by hil.metrics.score like a lockstep run).
    Raises:
        SitlError: a process died or refused, no heartbeat/position in time; the
            message names the process and its log.
        ConfigError: bad speed or controller section (before anything starts).
    """
    if not (math.isfinite(speed) and speed > 0.0):
        raise ConfigError(f"SITL speed {speed}: expected > 0")
    if hil_can is not None and (lockstep or speed != 1.0):
        raise ConfigError("hardware in the loop: a real servo turns in real time (speed 1, no lockstep)")
    base = load_yaml(BASE_CONFIG)
    ctl_map = effective_controller(scenario, base, controller_overrides)
    cfg = controller_config(ctl_map, f"{scenario.name}: controller")
    run = _prepare(scenario, Path(out_dir).resolve(), ports or allocate_ports(), speed, ctl_map, base, python,
                   cfg.sample_s if lockstep else None, hil_can)
    frame = LocalFrame(scenario.origin.lat_deg, scenario.origin.lon_deg)
    track_s = None
    if cfg.guidance.track == "planned":
        def track_s(points: list[tuple[float, float]]) -> tuple[float, ...]:
            return planned_track(cfg, [Waypoint(n, e) for n, e in points]).waypoint_s
    items = mission_items(scenario, frame, cfg.guidance.acceptance_radius_m, track_s)
    tel = Telemetry(time_offset_s=cfg.sample_s if lockstep else 0.0)
    gcs: GroundStation | None = None
    run.wall0_s = time.monotonic()
    try:
        # listening before the vehicle sends; every wait checks both processes once a second
        gcs = GroundStation(f"udpin:127.0.0.1:{run.ports.gcs_port}", target_sysid=VEHICLE_SYSID,
                            target_compid=VEHICLE_COMPID, on_message=tel.feed,
                            on_tick=lambda: (run.ap.check(), run.sim.check()))
        run.ap.start()
        run.sim.start()
        _start_mission(gcs, tel, run, items, startup_timeout_s, params or {})
        run.sim.signal(signal.SIGUSR1)                   # time starts
        run.released_s = time.monotonic()
        log.info("SITL %s released, %s", scenario.name, "lockstep" if lockstep else f"{speed:.1f}x")
        _sail(gcs, tel, run, scenario, progress)
        run.end_s = time.monotonic()
        run.cpu_s = {"autopilot": run.ap.cpu_s(), "simulator": run.sim.cpu_s()}
    except GcsError as err:
        raise SitlError(f"{err}; see {run.ap.log_path}: {run.ap.tail()}") from err
    finally:
        sim_rc = run.sim.stop()
        ap_rc = run.ap.stop()
        if gcs is not None:
            gcs.close()
    for proc, rc in ((run.sim, sim_rc), (run.ap, ap_rc)):
        if rc != 0:
            raise SitlError(f"{proc.name} did not stop cleanly (exit code {proc.returncode}); see "
                            f"{proc.log_path}: {proc.tail()}")
    return _result(scenario, cfg, tel, run, None if lockstep else speed)


def _prepare(scenario: Scenario, out: Path, ports: SitlPorts, speed: float, ctl_map: dict[str, Any],
             base: dict[str, Any], python: str, lockstep_period_s: float | None = None,
             hil_can: str | None = None) -> _Run:
    """A fresh out directory (no old state, .tlog or truth), both config files, the processes
    (lockstep_period_s: the controller's sample_s for a lockstep run, None for free-running)."""
    out.mkdir(parents=True, exist_ok=True)
    for f in ("mission.json", "params.json"):       # a fresh vehicle every run
        (out / "state" / f).unlink(missing_ok=True)
    for old in out.glob("autopilot-*.tlog"):
        old.unlink()
    lockstep = lockstep_period_s is not None
    (out / "autopilot.yaml").write_text(yaml.safe_dump(autopilot_config(scenario, ports, out, ctl_map, base,
                                                                        lockstep, hil_can), sort_keys=False))
    (out / "scenario.yaml").write_text(yaml.safe_dump(scenario_mapping(scenario), sort_keys=False))
    truth_path = out / "truth.csv"
    truth_path.unlink(missing_ok=True)
    ap = ManagedProcess("autopilot", [python, "-m", "autopilot.app", "--config", str(out / "autopilot.yaml"),
                                      "--log-level", "INFO"], out / "autopilot.log")
    pace = ["--lockstep", "--control-period-s", f"{lockstep_period_s!r}"] if lockstep else ["--speed", f"{speed:g}"]
    bus = ["--can-channel", ports.can_group, "--can-port", str(ports.can_port)] if hil_can is None else \
        ["--can-interface", "socketcan", "--can-channel", hil_can, "--servo", "external"]
    sim = ManagedProcess("simulator", [python, "-m", "sim_bridge.sitl", "--scenario", str(out / "scenario.yaml"),
                                       *pace, "--nav-url", f"udpout:127.0.0.1:{ports.nav_port}",
                                       *bus, "--truth", str(truth_path), "--hold", "--log-level", "INFO"],
                         out / "sim.log", stdout_path=out / "sim-summary.json", may_finish=True)
    return _Run(out, ports, ap, sim, truth_path)


def _wait(gcs: GroundStation, what: str, cond: Callable[[], bool], timeout_s: float,
          proc: ManagedProcess) -> None:
    if not gcs.wait_until(cond, timeout_s):
        raise SitlError(f"{what} within {timeout_s:.0f} s; see {proc.name} log {proc.log_path}: {proc.tail()}")


def _start_mission(gcs: GroundStation, tel: Telemetry, run: _Run, items: list[Any],
                   startup_timeout_s: float, params: Mapping[str, float]) -> None:
    """Heartbeat and first fix, stream rates, parameters, mission, home, AUTO, armed (time
    still held)."""
    _wait(gcs, "no autopilot heartbeat", lambda: tel.heartbeats > 0, startup_timeout_s, run.ap)
    _wait(gcs, "no position in the autopilot (simulator frames not arriving?)",
          lambda: tel.position_seen, startup_timeout_s, run.sim)
    gcs.set_message_interval(RECORDED, TELEMETRY_HZ)
    for name, value in params.items():
        got = gcs.param_set(name, float(value))
        if not math.isclose(got, float(value), rel_tol=1e-6, abs_tol=1e-6):
            raise SitlError(f"parameter {name}={value} refused (in effect: {got:g}); see {run.ap.log_path}")
    result = gcs.upload_mission(items)
    if result != M.MAV_MISSION_ACCEPTED:
        raise SitlError(f"mission upload refused (MISSION_ACK {result}); see {run.ap.log_path}")
    home = items[0]
    gcs.execute(M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, 0, 0, use_int=True, frame=M.MAV_FRAME_GLOBAL,
                x=home.x, y=home.y)
    # armed in HOLD first, then AUTO: arming re-enters the present mode, and a second AUTO
    # entry would start from the mission's current item, past the first waypoint that the
    # first entry reached (the boat starts inside its circle), instead of at that waypoint
    gcs.arm()
    gcs.set_mode("AUTO")
    gcs.execute(M.MAV_CMD_MISSION_START, 0, 0)
    _wait(gcs, "autopilot not armed in AUTO", lambda: tel.armed and tel.mode == 10, 5.0, run.ap)


@dataclass(frozen=True)
class Progress:
    """Where a run is (for a progress bar): simulated time, waypoint, cross-track, speed-up."""

    t_s: float                 # simulated time
    expected_s: float          # estimated end of the run [s simulated] (path length / speed)
    waypoint: int              # the active waypoint, 1..waypoints (the path start is 0)
    waypoints: int
    cross_track_m: float | None
    speedup: float | None      # simulated seconds per wall second since the release


def expected_duration_s(scenario: Scenario) -> float:
    """Path length at the initial speed plus after_finish_s, within duration_s (an estimate)."""
    wps = scenario.waypoints
    length = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(wps, wps[1:]))
    est = length / max(abs(scenario.initial.u_mps), 0.5) + scenario.after_finish_s
    return min(est, scenario.duration_s)


def _progress(tel: Telemetry, run: _Run, scenario: Scenario) -> Progress:
    seq = tel.current[-1][1] if tel.current else 2
    wall = time.monotonic() - run.released_s if run.released_s is not None else 0.0
    return Progress(tel.last_t_s, expected_duration_s(scenario), min(max(seq - 1, 1), len(scenario.waypoints) - 1),
                    len(scenario.waypoints) - 1, tel.xtrack[-1][1] if tel.xtrack else None,
                    tel.last_t_s / wall if wall > 0.5 else None)


def _sail(gcs: GroundStation, tel: Telemetry, run: _Run, scenario: Scenario,
          progress: Callable[[Progress], None] | None = None) -> None:
    """Record until after_finish_s past the last waypoint, or duration_s, or the simulator ends.

    Raises:
        SitlError: simulator time stuck for 10 s, or no autopilot heartbeat for 5 s (wall).
    """
    last_seq = len(scenario.waypoints)          # item N: the scenario's last waypoint
    last_progress = (tel.last_t_s, time.monotonic())
    while True:
        gcs.pump(0.2)
        if progress is not None:
            progress(_progress(tel, run, scenario))
        now = time.monotonic()
        if tel.last_t_s > last_progress[0]:
            last_progress = (tel.last_t_s, now)
        elif now - last_progress[1] > 10.0:
            raise SitlError(f"simulator time stuck at {tel.last_t_s:.1f} s for 10 s; see "
                            f"{run.sim.log_path} and {run.ap.log_path}")
        if tel.last_heartbeat_wall_s is not None and now - tel.last_heartbeat_wall_s > 5.0:
            raise SitlError(f"no autopilot heartbeat for 5 s; see {run.ap.log_path}: {run.ap.tail()}")
        done_t = tel.reached.get(last_seq, tel.complete_t_s)
        if done_t is not None and tel.last_t_s >= done_t + scenario.after_finish_s:
            return
        if tel.last_t_s >= scenario.duration_s - scenario.controller_period_s or not run.sim.alive():
            # duration_s: the simulator ends there by itself; let it (a SIGINT that arrives
            # while it exits ends it with -2, an unclean stop)
            gcs.wait_until(lambda: not run.sim.alive(), 10.0)
            return


def _result(scenario: Scenario, cfg: Any, tel: Telemetry, run: _Run, speed: float | None) -> SitlRunResult:
    """Cut the truth at the end of the scored span, merge, and collect the run's counters
    (speed: None for a lockstep run; metrics.json sitl.speed is then the speed achieved)."""
    wall_total = time.monotonic() - run.wall0_s
    truth = read_truth(run.truth_path)
    last_seq = len(scenario.waypoints)
    finish_t = tel.reached.get(last_seq, tel.complete_t_s)
    t_end = (finish_t + scenario.after_finish_s) if finish_t is not None else scenario.duration_s
    keep = truth["t_s"] < t_end - 1e-6
    truth = {k: v[keep] for k, v in truth.items()}
    logs = sorted(run.out.glob("control-*.csv"))    # the autopilot's control log (setup: control_log)
    control = read_control_log(logs[-1]) if logs else None
    track, rate_limited = merge_track(truth, tel, scenario, cfg, control)
    try:
        sim_summary = json.loads((run.out / "sim-summary.json").read_text().strip().splitlines()[-1])
    except (OSError, ValueError, IndexError):
        sim_summary = {}
    ap_log = run.ap.log_path.read_text(errors="replace")
    control = parse_control_stats(ap_log)
    replans, replan_heading, replan_assist = parse_turn_replans(ap_log)
    tlogs = sorted(run.out.glob("autopilot-*.tlog"))
    # wall time of the scored span, at the pace the simulator loop achieved
    loop = sim_summary.get("loop") or {}
    span_s = float(track["t_s"][-1] - track["t_s"][0]) if len(track["t_s"]) > 1 else 0.0
    if loop.get("wall_s") and loop.get("sim_s"):
        loop_wall = span_s * loop["wall_s"] / loop["sim_s"]
    elif run.end_s and run.released_s:
        loop_wall = run.end_s - run.released_s
    else:
        loop_wall = wall_total
    ports = run.ports
    achieved = (loop["sim_s"] / loop["wall_s"]) if loop.get("wall_s") and loop.get("sim_s") else None
    sitl = {
        "mode": "free-running" if speed is not None else "lockstep",
        "speed": speed if speed is not None else achieved,
        "speed_achieved": achieved,
        "wall_total_s": wall_total,
        "ports": {"gcs": ports.gcs_port, "gcs2": ports.gcs2_port, "nav": ports.nav_port,
                  "can": ports.can_port, "can_group": ports.can_group},
        "exit_codes": {"autopilot": run.ap.returncode, "simulator": run.sim.returncode},
        "cpu_s": run.cpu_s,
        "autopilot_control": control,
        "simulator_loop": sim_summary.get("loop"),
        "servo_node": {k: sim_summary.get("servo", {}).get(k) for k in
                       ("commands", "commands_rejected", "timeouts", "tx_status")},
        "nav_send_errors": sim_summary.get("nav_send_errors"),
        "telemetry_messages": tel.messages,
        "telemetry_samples": len(tel.nvf),
        "reached": {str(k): v for k, v in sorted(tel.reached.items())},
        "statustexts": [[round(t, 1), sev, text] for t, sev, text in tel.texts],
        "finish_t_s": finish_t,
        "tlog": tlogs[-1].name if tlogs else None,
        "logs": ["autopilot.log", "sim.log"],
    }
    reached = sum(1 for s in tel.reached if 2 <= s <= last_seq)
    vessel = load_vessel(scenario.vessel_path)
    return SitlRunResult(scenario, cfg, track, float(loop_wall), reached, finish_t is not None,
                         vessel.principal.length_m, rate_limited, replans,
                         (replan_heading, replan_assist), sitl)
