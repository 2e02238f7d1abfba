"""Cross-process SITL runner: the autopilot and the simulator as separate processes over
the real links (docs/sitl.md).

    run_sitl(scenario, out_dir, speed) -> SitlRunResult (a hil.lockstep.RunResult)

    hil (this process, a pymavlink ground station on the vehicle's first link)
      |  mission upload, DO_SET_HOME, AUTO, arm, MISSION_START; telemetry (50 Hz wall)
      v
    autopilot --config out/autopilot.yaml   <--- GLOBAL_POSITION_INT + ATTITUDE (UDP) ---+
      |  DroneCAN ArrayCommand (udp_multicast, ff01:: group, own port)                     |
      v                                                                                    |
    sim-bridge sitl --scenario out/scenario.yaml --hold   (MMG ship + servo node) ---------+
      writes out/truth.csv

The track has the lockstep runner's columns on the simulator's time base (one row per
sensor sample): the truth from the simulator's CSV, the controller's internals (psi_d,
r_hat, f_hat from NAMED_VALUE_FLOAT, the cross-track error from NAV_CONTROLLER_OUTPUT,
the active waypoint from MISSION_CURRENT) from the autopilot's telemetry, stamped with
its time_boot_ms (= simulator time) and interpolated onto the truth's times. So
`hil.metrics.score` and `hil.report.write_run` work unchanged.

Mission: home (item 0) and item 1 are the scenario's first waypoint (the path start),
items 2..N the other waypoints. Item 1's acceptance radius covers the initial position,
so the autopilot reaches it at its first step and steers leg 1 from then on, as the
lockstep runner does (path starting at the first waypoint, waypoint 1 active). When
the scenario runs on after the last waypoint (after_finish_s > 0), one run-out waypoint
N+1 on the extension of the last leg follows, far enough not to be reached in that
time: the lockstep controller keeps steering the last leg's line after the finish, and
so does the autopilot then, where at the end of a mission it would go to HOLD (rudder
amidships) and coast. The finish is MISSION_ITEM_REACHED of item N. Track
`active_index` = mission seq - 1, within 1 .. the last waypoint.

The wall clock is read here only to pace waits, time out and report.
"""
from __future__ import annotations

import copy
import csv
import itertools
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from autopilot.mavlink_wire import mavutil

from autopilot.configio import ConfigError, load_yaml
from autopilot.control.path_controller import ControllerConfig, controller_config
from autopilot.control.presets import deep_merge
from autopilot.geo import LocalFrame
from autopilot.units import wrap_pi
from hil.lockstep import TRACK_COLUMNS, RunResult
from hil.scenario import Scenario
from sim_bridge.vessel import load_vessel

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[1]
BASE_CONFIG = REPO / "configs" / "autopilot" / "sitl.yaml"
DEFAULT_SPEED = 12.0             # make run: ~3040 s simulated in ~4.3 min (docs/sitl.md)
VEHICLE_SYSID, VEHICLE_COMPID = 1, 1
GCS_SYSID, GCS_COMPID = 255, 190
TELEMETRY_HZ = 50.0              # the vehicle's maximum stream rate (docs/mavlink.md)
M = mavutil.mavlink
_port_counter = itertools.count()


class SitlError(RuntimeError):
    """A SITL run failed; the message names the process and its log."""


# -- set-up ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class SitlPorts:
    """Loopback ports and the CAN group of one run (unique per run)."""

    gcs_port: int          # the vehicle's udpout towards us (we listen)
    gcs2_port: int         # the vehicle's udpin: another ground station may connect here
    nav_port: int          # the vehicle's nav input (udpin), the simulator sends to it
    can_port: int          # udp_multicast port of this run's CAN bus
    can_group: str         # interface-local IPv6 group (ff01::/16), hop limit 0


def _free_port(family: int, host: str) -> int:
    with socket.socket(family, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def allocate_ports() -> SitlPorts:
    """Ports the OS reports free now (UDP on 127.0.0.1; the CAN port free on IPv6 too), and a
    group unique to this process and call, so parallel runs never share a bus."""
    ports: list[int] = []
    while len(ports) < 4:
        p = _free_port(socket.AF_INET, "127.0.0.1")
        if p in ports:
            continue
        if len(ports) == 3:
            try:
                with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s6:
                    s6.bind(("::", p))
            except OSError:
                continue
        ports.append(p)
    n = next(_port_counter)
    group = f"ff01::5349:544c:{os.getpid() & 0xFFFF:x}:{n & 0xFFFF:x}"
    return SitlPorts(ports[0], ports[1], ports[2], ports[3], group)


def effective_controller(scenario: Scenario, base: dict[str, Any],
                         overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The autopilot's `controller:` section: the scenario's laid over the base config's
    (so presets and --set act exactly as in lockstep), then the overrides."""
    return deep_merge(deep_merge(base.get("controller") or {}, scenario.controller), overrides or {})


def autopilot_config(scenario: Scenario, ports: SitlPorts, out_dir: Path,
                     controller: dict[str, Any], base: dict[str, Any]) -> dict[str, Any]:
    """configs/autopilot/sitl.yaml with this run's links, origin, bus, controller and dirs."""
    cfg = copy.deepcopy(base)
    cfg.setdefault("mavlink", {})["links"] = [f"udpout:127.0.0.1:{ports.gcs_port}",
                                              f"udpin:127.0.0.1:{ports.gcs2_port}"]
    cfg["mavlink"]["tlog"] = True
    cfg.setdefault("nav", {}).update(
        source="mavlink", url=f"udpin:127.0.0.1:{ports.nav_port}", clock="sim",
        origin_lat_deg=scenario.origin.lat_deg, origin_lon_deg=scenario.origin.lon_deg,
        source_sysid=250)
    cfg["can"] = {"interface": "udp_multicast", "channel": ports.can_group, "port": ports.can_port,
                  "hop_limit": 0}
    cfg["controller"] = controller
    cfg["state_dir"] = str(out_dir / "state")
    cfg["logs_dir"] = str(out_dir)
    return cfg


def scenario_mapping(scenario: Scenario) -> dict[str, Any]:
    """The effective scenario (after --set) as YAML data, vessel path absolute."""
    def plain(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v

    from dataclasses import asdict
    data = plain(asdict(scenario))
    data["vessel"] = str(scenario.vessel_path)
    data.pop("base_dir", None)
    return data


@dataclass(frozen=True)
class MissionItemSpec:
    seq: int
    frame: int
    command: int
    params: tuple[float, float, float, float]
    lat_e7: int
    lon_e7: int
    z: float


def mission_items(scenario: Scenario, frame: LocalFrame,
                  acceptance_radius_m: float) -> list[MissionItemSpec]:
    """Home + the scenario's waypoints (+ the run-out) as NAV_WAYPOINTs (see module doc).

    Args:
        scenario: the scenario. frame: local frame at the scenario's origin.
        acceptance_radius_m: the controller's circle of acceptance (run-out distance).
    """
    def e7(n: float, e: float) -> tuple[int, int]:
        lat, lon = frame.to_geodetic(n, e)
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    wps = scenario.waypoints
    ini = scenario.initial
    start_radius = max(1.2 * math.hypot(ini.north_m - wps[0][0], ini.east_m - wps[0][1]), 10.0)
    items = [MissionItemSpec(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, (0.0, 0.0, 0.0, 0.0),
                             *e7(*wps[0]), 0.0)]
    for i, (n, e) in enumerate(wps):
        radius = start_radius if i == 0 else 0.0          # 0: the autopilot's WP_RADIUS
        items.append(MissionItemSpec(i + 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT,
                                     (0.0, radius, 0.0, math.nan), *e7(n, e), 0.0))
    if scenario.after_finish_s > 0.0:
        (n0, e0), (n1, e1) = wps[-2], wps[-1]
        length = math.hypot(n1 - n0, e1 - e0)
        # farther than the ship can get in after_finish_s (speed + 2 m/s of current), twice
        run_out = acceptance_radius_m + 2.0 * scenario.after_finish_s * (abs(ini.u_mps) + 2.0) + 100.0
        n2, e2 = n1 + (n1 - n0) / length * run_out, e1 + (e1 - e0) / length * run_out
        items.append(MissionItemSpec(len(items), M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT,
                                     (0.0, 0.0, 0.0, math.nan), *e7(n2, e2), 0.0))
    return items


# -- processes ------------------------------------------------------------------------------

class ManagedProcess:
    """One child process with its log file; stop() is SIGINT, wait, SIGTERM, kill."""

    def __init__(self, name: str, argv: list[str], log_path: Path, stdout_path: Path | None = None,
                 cwd: Path = REPO, may_finish: bool = False) -> None:
        self.name = name
        self.may_finish = may_finish      # exit code 0 on its own is a normal end (simulator)
        self.argv = argv
        self.log_path = log_path
        self.stdout_path = stdout_path
        self.cwd = cwd
        self.proc: subprocess.Popen | None = None
        self.returncode: int | None = None
        self.stopped_by_us = False
        self._files: list[Any] = []

    def start(self) -> "ManagedProcess":
        env = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
        err = self.log_path.open("wb")
        out = self.stdout_path.open("wb") if self.stdout_path else err
        self._files = [err] + ([out] if out is not err else [])
        self.proc = subprocess.Popen(self.argv, cwd=self.cwd, env=env, stdout=out,
                                     stderr=subprocess.STDOUT if out is err else err)
        log.info("started %s (pid %d): %s", self.name, self.proc.pid, " ".join(self.argv))
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def check(self) -> None:
        """Raise SitlError if the process has ended on its own (but for a normal end)."""
        if self.proc is None or self.stopped_by_us or self.proc.poll() is None:
            return
        if not (self.may_finish and self.proc.returncode == 0):
            raise SitlError(f"{self.name} exited with code {self.proc.returncode} during the run; "
                            f"see {self.log_path}: {self.tail()}")

    def signal(self, sig: int) -> None:
        if self.alive():
            assert self.proc is not None
            self.proc.send_signal(sig)

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """End the process cleanly if it still runs; returns its exit code (idempotent)."""
        if self.proc is None:
            return None
        self.stopped_by_us = True
        if self.proc.poll() is None:
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.proc.send_signal(sig)
                try:
                    self.proc.wait(timeout_s)
                    break
                except subprocess.TimeoutExpired:
                    log.warning("%s did not stop on signal %d within %.0f s", self.name, sig, timeout_s)
            else:
                self.proc.kill()
                self.proc.wait(5.0)
        self.returncode = self.proc.returncode
        for f in self._files:
            f.close()
        self._files = []
        return self.returncode

    def cpu_s(self) -> float | None:
        """User + system CPU time used so far [s] (Linux /proc; None elsewhere or after exit)."""
        if not self.alive():
            return None
        assert self.proc is not None
        try:
            fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, ValueError, IndexError):
            return None

    def tail(self, n: int = 600) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-n:].strip()
        except OSError:
            return "(no log)"


# -- the ground station and its records -----------------------------------------------------

@dataclass
class Telemetry:
    """What the run records from the vehicle; stamps are time_boot_ms = simulator time [s]."""

    last_t_s: float = 0.0                       # newest time_boot_ms seen
    nvf: dict[float, dict[str, float]] = field(default_factory=dict)   # t -> name -> value
    # (t, y_e_m, seq): seq is the MISSION_CURRENT received before it. Order, not stamps,
    # tells which leg a sample belongs to: the vehicle sends MISSION_CURRENT before any
    # output of the new leg, and the stamps (the newest time_boot_ms seen) may tie.
    xtrack: list[tuple[float, float, int]] = field(default_factory=list)
    current: list[tuple[float, int]] = field(default_factory=list)     # (t, seq) on change
    reached: dict[int, float] = field(default_factory=dict)            # seq -> t
    complete_t_s: float | None = None
    texts: list[tuple[float, str]] = field(default_factory=list)
    acks: list[Any] = field(default_factory=list)
    mission_msgs: list[Any] = field(default_factory=list)
    armed: bool = False
    mode: int = -1
    heartbeats: int = 0
    last_heartbeat_wall_s: float | None = None
    position_seen: bool = False
    messages: int = 0

    def feed(self, msg: Any, wall_s: float) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA" or msg.get_srcSystem() != VEHICLE_SYSID:
            return
        self.messages += 1
        t_ms = getattr(msg, "time_boot_ms", None)
        if t_ms is not None and mtype in ("GLOBAL_POSITION_INT", "ATTITUDE", "NAMED_VALUE_FLOAT"):
            self.last_t_s = max(self.last_t_s, t_ms * 1e-3)
        t = self.last_t_s
        if mtype == "HEARTBEAT" and msg.get_srcComponent() == VEHICLE_COMPID:
            self.heartbeats += 1
            self.last_heartbeat_wall_s = wall_s
            self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            self.mode = msg.custom_mode
        elif mtype == "GLOBAL_POSITION_INT":
            self.position_seen = True
        elif mtype == "NAMED_VALUE_FLOAT":
            name = msg.name.rstrip("\x00") if isinstance(msg.name, str) else msg.name.decode().rstrip("\x00")
            self.nvf.setdefault(msg.time_boot_ms * 1e-3, {})[name] = float(msg.value)
        elif mtype == "NAV_CONTROLLER_OUTPUT":
            self.xtrack.append((t, float(msg.xtrack_error), self.current[-1][1] if self.current else 1))
        elif mtype == "MISSION_CURRENT":
            if not self.current or self.current[-1][1] != msg.seq:
                self.current.append((t, int(msg.seq)))
            if msg.mission_state == M.MISSION_STATE_COMPLETE and self.complete_t_s is None:
                self.complete_t_s = t
        elif mtype == "MISSION_ITEM_REACHED":
            self.reached.setdefault(int(msg.seq), t)
        elif mtype == "STATUSTEXT":
            text = msg.text.rstrip("\x00") if isinstance(msg.text, str) else str(msg.text)
            self.texts.append((t, text))
        elif mtype == "COMMAND_ACK":
            self.acks.append(msg)
        elif mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
            self.mission_msgs.append(msg)


class GroundStation:
    """pymavlink ground station on the vehicle's udpout link; pump() feeds Telemetry and
    checks the processes, so every wait notices a dead process."""

    def __init__(self, port: int, procs: list[ManagedProcess]) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=GCS_SYSID,
                                               source_component=GCS_COMPID, dialect="ardupilotmega")
        self.tel = Telemetry()
        self.procs = procs
        self._next_hb = 0.0

    def pump(self, duration_s: float) -> None:
        """Read and record for duration_s [s] wall; heartbeat at 1 Hz; check the processes."""
        end = time.monotonic() + duration_s
        while True:
            now = time.monotonic()
            if now >= self._next_hb:
                self._next_hb = now + 1.0
                self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                for p in self.procs:
                    p.check()
            msg = self.conn.recv_msg()
            if msg is None:
                if now >= end:
                    return
                self.conn.select(min(0.02, max(end - now, 0.0)))
                continue
            self.tel.feed(msg, now)

    def wait_for(self, what: str, cond: Any, timeout_s: float, proc: ManagedProcess) -> None:
        end = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > end:
                raise SitlError(f"{what} within {timeout_s:.0f} s; see {proc.name} log {proc.log_path}: "
                                f"{proc.tail()}")
            self.pump(0.05)

    def command(self, proc: ManagedProcess, command: int, *params: float, timeout_s: float = 5.0,
                use_int: bool = False, frame: int = 0, x: int = 0, y: int = 0) -> None:
        """Send a command (COMMAND_LONG, or COMMAND_INT with x/y) and require ACCEPTED."""
        n0 = len(self.tel.acks)
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(3):
            if use_int:
                self.conn.mav.command_int_send(VEHICLE_SYSID, VEHICLE_COMPID, frame, command, 0, 0,
                                               p[0], p[1], p[2], p[3], x, y, p[6])
            else:
                self.conn.mav.command_long_send(VEHICLE_SYSID, VEHICLE_COMPID, command, attempt, *p)
            end = time.monotonic() + timeout_s / 3
            while time.monotonic() < end:
                self.pump(0.02)
                for ack in self.tel.acks[n0:]:
                    if ack.command == command:
                        if ack.result != M.MAV_RESULT_ACCEPTED:
                            texts = "; ".join(t for _, t in self.tel.texts[-3:])
                            raise SitlError(f"autopilot refused command {command} (result {ack.result}: "
                                            f"{texts}); see {proc.log_path}")
                        return
        raise SitlError(f"no COMMAND_ACK for command {command}; see {proc.log_path}: {proc.tail()}")

    def set_rates(self, proc: ManagedProcess, msg_ids: list[int], rate_hz: float) -> None:
        """Raise the streams we record; sent in one burst so they stay in phase."""
        n0 = len(self.tel.acks)
        for mid in msg_ids:
            self.conn.mav.command_long_send(VEHICLE_SYSID, VEHICLE_COMPID,
                                            M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 1e6 / rate_hz,
                                            0, 0, 0, 0, 0)
        self.wait_for("no SET_MESSAGE_INTERVAL acks",
                      lambda: sum(a.command == M.MAV_CMD_SET_MESSAGE_INTERVAL
                                  for a in self.tel.acks[n0:]) >= len(msg_ids), 5.0, proc)

    def upload(self, proc: ManagedProcess, items: list[MissionItemSpec], timeout_s: float = 15.0) -> None:
        """Mission upload as a ground station does it (answer each request)."""
        self.tel.mission_msgs.clear()
        self.conn.mav.mission_count_send(VEHICLE_SYSID, VEHICLE_COMPID, len(items), 0)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.pump(0.02)
            while self.tel.mission_msgs:
                m = self.tel.mission_msgs.pop(0)
                if m.get_type() == "MISSION_ACK":
                    if m.type != M.MAV_MISSION_ACCEPTED:
                        raise SitlError(f"mission upload refused (MISSION_ACK {m.type}); see {proc.log_path}")
                    return
                it = items[m.seq]
                self.conn.mav.mission_item_int_send(VEHICLE_SYSID, VEHICLE_COMPID, it.seq, it.frame,
                                                    it.command, 1 if it.seq == 0 else 0, 1, *it.params,
                                                    it.lat_e7, it.lon_e7, it.z, 0)
        raise SitlError(f"mission upload did not finish within {timeout_s:.0f} s; see {proc.log_path}")

    def close(self) -> None:
        self.conn.close()


# -- merging telemetry onto the truth -------------------------------------------------------

def read_truth(path: Path) -> dict[str, np.ndarray]:
    """The simulator's truth CSV (sim_bridge.sitl.TRUTH_COLUMNS) as arrays."""
    with path.open() as fh:
        rows = list(csv.reader(fh))
    if len(rows) < 2:
        raise SitlError(f"the simulator's truth {path} has no rows")
    header, body = rows[0], np.array(rows[1:], dtype=float)
    return {name: body[:, i] for i, name in enumerate(header)}


def _cross_track(north: np.ndarray, east: np.ndarray, a: tuple[float, float],
                 b: tuple[float, float]) -> np.ndarray:
    """Signed distance from the leg a -> b, positive to its right (docs/controller.md)."""
    theta = math.atan2(b[1] - a[1], b[0] - a[0])
    return -(north - a[0]) * math.sin(theta) + (east - a[1]) * math.cos(theta)


def merge_track(truth: dict[str, np.ndarray], tel: Telemetry, scenario: Scenario,
                cfg: ControllerConfig) -> tuple[dict[str, np.ndarray], float]:
    """The track (TRACK_COLUMNS) on the truth's times, and the rate-limited fraction.

    Controller values are interpolated linearly between telemetry samples (held before
    the first and after the last); the cross-track error only between samples of the same
    active leg. After the mission is complete the autopilot holds (HOLD: rudder amidships,
    no NAV_CONTROLLER_OUTPUT): y_e is then the ship's true distance from the last leg.
    """
    t = truth["t_s"]
    n = len(t)
    if not tel.nvf:
        raise SitlError("no NAMED_VALUE_FLOAT telemetry recorded (controller never ran?)")
    tv = np.array(sorted(tel.nvf))
    vals = [tel.nvf[x] for x in tv]

    def series(name: str) -> np.ndarray:
        return np.array([v.get(name, np.nan) for v in vals])

    psi_d = np.unwrap(np.radians(series("psi_d_deg")))
    psi_d_deg = np.degrees([wrap_pi(x) for x in np.interp(t, tv, psi_d)])
    r_hat_deg_s = np.interp(t, tv, series("r_hat_dps"))
    f_hat = np.radians(np.interp(t, tv, series("f_hat_dps2")))

    # active waypoint (ZOH of MISSION_CURRENT), seq - 1, at least 1
    if tel.current:
        ct = np.array([c[0] for c in tel.current])
        cs = np.array([c[1] for c in tel.current])
        k = np.searchsorted(ct, t, side="right") - 1
        seq = np.where(k >= 0, cs[np.clip(k, 0, None)], cs[0])
    else:
        seq = np.full(n, 2)
    last = len(scenario.waypoints) - 1
    active = np.clip(seq - 1, 1, last).astype(float)

    # cross-track: per active leg, interpolate that leg's samples
    y_e = np.full(n, np.nan)
    if tel.xtrack:
        xt = np.array([x[0] for x in tel.xtrack])
        xv = np.array([x[1] for x in tel.xtrack])
        xs = np.clip(np.array([x[2] for x in tel.xtrack]) - 1, 1, last)
        for leg in np.unique(active):
            rows = active == leg
            sel = xs == leg
            if sel.any():
                y_e[rows] = np.interp(t[rows], xt[sel], xv[sel])
    wps = scenario.waypoints
    done_t = tel.complete_t_s
    fill = np.isnan(y_e) | ((t > done_t) if done_t is not None else np.zeros(n, dtype=bool))
    for leg in np.unique(active[fill]):
        rows = fill & (active == leg)
        i = int(leg)
        y_e[rows] = _cross_track(truth["north_m"][rows], truth["east_m"][rows], wps[i - 1], wps[i])

    rudder = np.degrees(truth["rudder_rad"])
    cmd = np.degrees(truth["rudder_cmd_rad"])
    rate_limited = _rate_limited(t, cmd, cfg.rudder.rate_max_deg_s, cfg.rudder.angle_max_deg)
    h = cfg.heading
    f_true = (truth["yaw_accel_rad_s2"] + truth["r_rad_s"] / h.nomoto_time_constant_s
              - h.b0_per_s2 * truth["rudder_rad"])
    track = {
        "t_s": t, "north_m": truth["north_m"], "east_m": truth["east_m"],
        "heading_deg": np.degrees([wrap_pi(x) for x in truth["psi_rad"]]),
        "psi_d_deg": psi_d_deg, "rudder_cmd_deg": cmd, "rudder_deg": rudder, "y_e_m": y_e,
        "r_deg_s": np.degrees(truth["r_rad_s"]), "r_hat_deg_s": r_hat_deg_s,
        "f_rad_s2": f_true, "f_hat_rad_s2": f_hat, "active_index": active,
        "u_mps": truth["u_mps"], "v_mps": truth["v_mps"], "sog_mps": truth["sog_mps"],
        "saturated": rate_limited.astype(float),
    }
    assert set(track) == set(TRACK_COLUMNS)
    return {c: np.asarray(track[c], dtype=float) for c in TRACK_COLUMNS}, float(rate_limited.mean())


def _rate_limited(t: np.ndarray, cmd_deg: np.ndarray, rate_max_deg_s: float,
                  angle_max_deg: float) -> np.ndarray:
    """Rows where the command that came over CAN was at the rate or angle limit.

    The command arrives as samples (50 Hz wall); the rate is taken between successive
    changes and marks the rows of that interval.
    """
    out = np.abs(cmd_deg) >= angle_max_deg - 0.05
    changes = np.flatnonzero(np.diff(cmd_deg) != 0.0) + 1
    prev = 0
    for k in changes:
        dt = t[k] - t[prev]
        if dt > 0 and abs(cmd_deg[k] - cmd_deg[prev]) >= 0.98 * rate_max_deg_s * dt:
            out[prev + 1:k + 1] = True
        prev = k
    return out


# -- the run --------------------------------------------------------------------------------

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


def run_sitl(scenario: Scenario, out_dir: str | Path, speed: float = DEFAULT_SPEED,
             controller_overrides: dict[str, Any] | None = None, ports: SitlPorts | None = None,
             startup_timeout_s: float = 30.0, python: str = sys.executable) -> SitlRunResult:
    """Run one scenario with the autopilot and the simulator as separate processes.

    Args:
        scenario: the scenario. out_dir: where config, logs, .tlog, truth go.
        speed: simulated seconds per wall second. controller_overrides: laid over the
            scenario's controller section (as run_lockstep). ports: this run's ports
            (default: allocate_ports()). startup_timeout_s: wall time allowed for each of
            heartbeat and first position. python: interpreter for the children.
    Returns:
        The result (scored by hil.metrics.score like a lockstep run).
    Raises:
        SitlError: a process died or refused, no heartbeat/position in time; the
            message names the process and its log.
        ConfigError: bad speed or controller section (before anything starts).
    """
    if not (math.isfinite(speed) and speed > 0.0):
        raise ConfigError(f"SITL speed {speed}: expected > 0")
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    state = out / "state"
    for f in ("mission.json", "params.json"):       # a fresh vehicle every run
        (state / f).unlink(missing_ok=True)
    for old in out.glob("autopilot-*.tlog"):
        old.unlink()
    ports = ports or allocate_ports()
    base = load_yaml(BASE_CONFIG)
    ctl_map = effective_controller(scenario, base, controller_overrides)
    cfg = controller_config(ctl_map, f"{scenario.name}: controller")
    frame = LocalFrame(scenario.origin.lat_deg, scenario.origin.lon_deg)
    (out / "autopilot.yaml").write_text(yaml.safe_dump(autopilot_config(scenario, ports, out, ctl_map, base),
                                                       sort_keys=False))
    (out / "scenario.yaml").write_text(yaml.safe_dump(scenario_mapping(scenario), sort_keys=False))
    truth_path = out / "truth.csv"
    truth_path.unlink(missing_ok=True)
    ap = ManagedProcess("autopilot", [python, "-m", "autopilot.app", "--config", str(out / "autopilot.yaml"),
                                      "--log-level", "INFO"], out / "autopilot.log")
    sim = ManagedProcess("simulator", [python, "-m", "sim_bridge.sitl", "--scenario", str(out / "scenario.yaml"),
                                       "--speed", f"{speed:g}", "--nav-url", f"udpout:127.0.0.1:{ports.nav_port}",
                                       "--can-channel", ports.can_group, "--can-port", str(ports.can_port),
                                       "--truth", str(truth_path), "--hold", "--log-level", "INFO"],
                         out / "sim.log", stdout_path=out / "sim-summary.json", may_finish=True)
    wall0 = time.monotonic()
    gcs: GroundStation | None = None
    released_wall = end_wall = None
    cpu: dict[str, float | None] = {}
    try:
        gcs = GroundStation(ports.gcs_port, [ap, sim])     # listening before the vehicle sends
        tel = gcs.tel
        ap.start()
        sim.start()
        gcs.wait_for("no autopilot heartbeat", lambda: tel.heartbeats > 0, startup_timeout_s, ap)
        gcs.wait_for("no position in the autopilot (simulator frames not arriving?)",
                     lambda: tel.position_seen, startup_timeout_s, sim)
        gcs.set_rates(ap, [M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT,
                           M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT], TELEMETRY_HZ)
        items = mission_items(scenario, frame, cfg.guidance.acceptance_radius_m)
        last_seq = len(scenario.waypoints)          # item N: the scenario's last waypoint
        gcs.upload(ap, items)
        home = items[0]
        gcs.command(ap, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, 0, 0, use_int=True,
                    frame=M.MAV_FRAME_GLOBAL, x=home.lat_e7, y=home.lon_e7)
        gcs.command(ap, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 10)
        gcs.command(ap, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        gcs.command(ap, M.MAV_CMD_MISSION_START, 0, 0)
        gcs.wait_for("autopilot not armed in AUTO", lambda: tel.armed and tel.mode == 10, 5.0, ap)
        sim.signal(signal.SIGUSR1)                   # time starts
        released_wall = time.monotonic()
        log.info("SITL %s released at %.1fx", scenario.name, speed)
        last_progress = (tel.last_t_s, time.monotonic())
        while True:
            gcs.pump(0.2)
            now = time.monotonic()
            if tel.last_t_s > last_progress[0]:
                last_progress = (tel.last_t_s, now)
            elif now - last_progress[1] > 10.0:
                raise SitlError(f"simulator time stuck at {tel.last_t_s:.1f} s for 10 s; see "
                                f"{sim.log_path} and {ap.log_path}")
            if tel.last_heartbeat_wall_s is not None and now - tel.last_heartbeat_wall_s > 5.0:
                raise SitlError(f"no autopilot heartbeat for 5 s; see {ap.log_path}: {ap.tail()}")
            done_t = tel.reached.get(last_seq, tel.complete_t_s)
            if done_t is not None and tel.last_t_s >= done_t + scenario.after_finish_s:
                break
            if tel.last_t_s >= scenario.duration_s - scenario.controller_period_s or not sim.alive():
                break                                # duration_s: the simulator ends there
        end_wall = time.monotonic()
        cpu = {"autopilot": ap.cpu_s(), "simulator": sim.cpu_s()}
    finally:
        sim_rc = sim.stop()
        ap_rc = ap.stop()
        if gcs is not None:
            gcs.close()
    wall_total = time.monotonic() - wall0
    tel = gcs.tel
    if sim_rc != 0 or ap_rc != 0:
        bad = sim if sim_rc != 0 else ap
        raise SitlError(f"{bad.name} did not stop cleanly (exit code {bad.returncode}); see {bad.log_path}: "
                        f"{bad.tail()}")
    truth = read_truth(truth_path)
    last_seq = len(scenario.waypoints)
    finish_t = tel.reached.get(last_seq, tel.complete_t_s)
    t_end = (finish_t + scenario.after_finish_s) if finish_t is not None else scenario.duration_s
    keep = truth["t_s"] < t_end - 1e-6
    truth = {k: v[keep] for k, v in truth.items()}
    track, rate_limited = merge_track(truth, tel, scenario, cfg)
    try:
        sim_summary = json.loads((out / "sim-summary.json").read_text().strip().splitlines()[-1])
    except (OSError, ValueError, IndexError):
        sim_summary = {}
    control = parse_control_stats(ap.log_path.read_text(errors="replace"))
    tlogs = sorted(out.glob("autopilot-*.tlog"))
    # wall time of the scored span, at the pace the simulator loop achieved
    loop = sim_summary.get("loop") or {}
    span_s = float(track["t_s"][-1] - track["t_s"][0]) if len(track["t_s"]) > 1 else 0.0
    if loop.get("wall_s") and loop.get("sim_s"):
        loop_wall = span_s * loop["wall_s"] / loop["sim_s"]
    else:
        loop_wall = (end_wall - released_wall) if end_wall and released_wall else wall_total
    sitl = {
        "speed": speed,
        "wall_total_s": wall_total,
        "ports": {"gcs": ports.gcs_port, "gcs2": ports.gcs2_port, "nav": ports.nav_port,
                  "can": ports.can_port, "can_group": ports.can_group},
        "exit_codes": {"autopilot": ap_rc, "simulator": sim_rc},
        "cpu_s": cpu,
        "autopilot_control": control,
        "simulator_loop": sim_summary.get("loop"),
        "servo_node": {k: sim_summary.get("servo", {}).get(k) for k in
                       ("commands", "commands_rejected", "timeouts", "tx_status")},
        "nav_send_errors": sim_summary.get("nav_send_errors"),
        "telemetry_messages": tel.messages,
        "telemetry_samples": len(tel.nvf),
        "reached": {str(k): v for k, v in sorted(tel.reached.items())},
        "finish_t_s": finish_t,
        "tlog": tlogs[-1].name if tlogs else None,
        "logs": ["autopilot.log", "sim.log"],
    }
    reached = sum(1 for s in tel.reached if 2 <= s <= last_seq)
    vessel = load_vessel(scenario.vessel_path)
    return SitlRunResult(scenario, cfg, track, float(loop_wall), reached, finish_t is not None,
                         vessel.principal.length_m, rate_limited, sitl)
