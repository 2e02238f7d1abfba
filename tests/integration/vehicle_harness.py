"""Helpers for the vehicle integration tests: the autopilot as a real subprocess on
loopback UDP ports unique per test, a kinematic position feeder, and the project's
ground-station client (hil.gcs.GroundStation) with a log of what it received.

The feeder is NOT a ship model: each step it moves the boat a fixed distance straight
toward the mission item the vehicle reports as current (MISSION_CURRENT), with heading
along the motion. It exercises the mission protocol, waypoint switching and the
reported progress, not the controller's steering (the HIL issue does that with MMG).
It sends GLOBAL_POSITION_INT + ATTITUDE from sysid 250 with time_boot_ms carrying its
own simulated time, which runs faster than real time (the autopilot runs `nav.clock: sim`).
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml

from autopilot.mavlink_wire import DIALECT_NAME, mavutil
from hil.gcs import GroundStation, e7, mission_item
from hil.sitl.setup import free_port as free_udp_port

REPO = Path(__file__).resolve().parents[2]
HOME = (59.9000000, 10.7000000)


def offset(lat: float, lon: float, north_m: float, east_m: float) -> tuple[float, float]:
    """Small-offset helper for building test missions (not used by the autopilot)."""
    dlat = north_m / 111_320.0
    dlon = east_m / (111_320.0 * math.cos(math.radians(lat)))
    return lat + dlat, lon + dlon


class VehicleProcess:
    """The autopilot as a subprocess with its own ports, state dir and logs dir, and (servo =
    True) the simulated DroneCAN servo node on its CAN bus: a vehicle without a working rudder
    does not stay in AUTO (the servo failsafe, autopilot/failsafe.py)."""

    def __init__(self, tmp_path: Path, state_dir: Path | None = None, extra: dict | None = None,
                 servo: bool = True) -> None:
        self.tmp = tmp_path
        self.servo = servo
        self.servo_proc: subprocess.Popen | None = None
        self.state_dir = state_dir or tmp_path / "state"
        self.logs_dir = tmp_path / "logs"
        self.gcs_port = free_udp_port()      # vehicle udpout -> client udpin (first GCS)
        self.gcs2_port = free_udp_port()     # vehicle udpin <- client udpout (second GCS)
        self.nav_port = free_udp_port()
        self.can_port = free_udp_port()
        self.extra = extra or {}
        self.proc: subprocess.Popen | None = None
        self.config_path = tmp_path / f"autopilot-{self.gcs_port}.yaml"

    def write_config(self) -> Path:
        cfg = {
            "mavlink": {"sysid": 1, "links": [f"udpout:127.0.0.1:{self.gcs_port}",
                                              f"udpin:127.0.0.1:{self.gcs2_port}"],
                        "tlog": True},
            "nav": {"source": "mavlink", "url": f"udpin:127.0.0.1:{self.nav_port}", "clock": "sim",
                    "stale_after_s": 5.0, "max_skew_s": 0.05,
                    "origin_lat_deg": HOME[0], "origin_lon_deg": HOME[1]},
            "can": {"interface": "udp_multicast", "channel": "ff01::6472:6f6e:6563:616e",
                    "port": self.can_port, "hop_limit": 0},
            "modes": {"initial_mode": 4},
            "state_dir": str(self.state_dir),
            "logs_dir": str(self.logs_dir),
        }
        for key, value in self.extra.items():
            cfg.setdefault(key, {}).update(value) if isinstance(value, dict) else cfg.__setitem__(key, value)
        self.config_path.write_text(yaml.safe_dump(cfg))
        return self.config_path

    def start(self) -> "VehicleProcess":
        self.write_config()
        env = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
        if self.servo:
            can = yaml.safe_load(self.config_path.read_text())["can"]
            self.servo_proc = subprocess.Popen(
                [sys.executable, "-m", "sim_bridge.servo_cli", "--can-interface", "udp_multicast",
                 "--can-channel", can["channel"], "--can-port", str(can["port"]),
                 "--vessel", str(REPO / "configs/vessels/yupeng.yaml")],
                cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.log_path = self.tmp / f"autopilot-{self.gcs_port}.log"
        self._log = open(self.log_path, "ab")
        self.proc = subprocess.Popen([sys.executable, "-m", "autopilot.app", "--config", str(self.config_path),
                                      "--log-level", "INFO"],
                                     cwd=REPO, env=env, stdout=self._log, stderr=subprocess.STDOUT)
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        assert self.proc is not None
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._log.close()
        if self.servo_proc is not None and self.servo_proc.poll() is None:
            self.servo_proc.terminate()
            try:
                self.servo_proc.wait(5)
            except subprocess.TimeoutExpired:
                self.servo_proc.kill()
                self.servo_proc.wait(5)
        return self.proc.returncode

    def log_text(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""


class Feeder(threading.Thread):
    """Kinematic boat (see module doc): moves toward the current mission item.

    Args:
        nav_port: the vehicle's nav input port. waypoints: {seq: (lat, lon)} of the mission.
        speed_mps: boat speed in feeder time. sim_dt_s / real_dt_s: time step in the
            feeder's simulated time and in real time (ratio = speed-up).
    """

    def __init__(self, nav_port: int, monitor_port: int, start: tuple[float, float] = HOME,
                 speed_mps: float = 10.0, sim_dt_s: float = 0.5, real_dt_s: float = 0.05) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{nav_port}", source_system=250,
                                               source_component=1, dialect=DIALECT_NAME)
        # the vehicle's second link: MISSION_CURRENT / HEARTBEAT tell the boat where to go; a
        # ground station (its heartbeat at 1 Hz lets the vehicle's udpin learn our address)
        self.monitor = GroundStation(f"udpout:127.0.0.1:{monitor_port}", sysid=251, target_sysid=1)
        self.reached: list[int] = []
        self.mission_currents: list[int] = []
        self.texts: list[str] = []
        self.armed = False
        self.mode = -1
        self.last_heartbeat = -1e9
        self.lat, self.lon = start
        self.heading_rad = 0.0
        self.speed_mps = speed_mps
        self.sim_dt_s = sim_dt_s
        self.real_dt_s = real_dt_s
        self.t_s = 0.0
        self.waypoints: dict[int, tuple[float, float]] = {}
        self.current_seq = 0
        self._halt = threading.Event()
        self.lock = threading.Lock()

    def run(self) -> None:
        while not self._halt.is_set():
            with self.lock:
                self._read_monitor()
                self.step()
            time.sleep(self.real_dt_s)

    def _read_monitor(self) -> None:
        while True:
            m = self.monitor.recv(None, 0.0)
            if m is None:
                return
            t = m.get_type()
            if t == "HEARTBEAT" and m.get_srcComponent() == 1:
                self.last_heartbeat = time.monotonic()
                self.armed = bool(m.base_mode & 128)
                self.mode = m.custom_mode
            elif t == "MISSION_CURRENT":
                self.current_seq = m.seq
                if not self.mission_currents or self.mission_currents[-1] != m.seq:
                    self.mission_currents.append(m.seq)
            elif t == "MISSION_ITEM_REACHED":
                self.reached.append(m.seq)
            elif t == "STATUSTEXT":
                self.texts.append(m.text)

    def step(self) -> None:
        self.t_s += self.sim_dt_s
        # the boat stops when the vehicle is silent (e.g. while it restarts)
        moving = self.armed and self.mode == 10 and time.monotonic() - self.last_heartbeat < 1.5
        target = self.waypoints.get(self.current_seq) if moving else None
        if target is not None:
            dn = (target[0] - self.lat) * 111_320.0
            de = (target[1] - self.lon) * 111_320.0 * math.cos(math.radians(self.lat))
            dist = math.hypot(dn, de)
            if dist > 1e-6:
                self.heading_rad = math.atan2(de, dn)
                step = min(dist, self.speed_mps * self.sim_dt_s)
                self.lat += step * dn / dist / 111_320.0
                self.lon += step * de / dist / (111_320.0 * math.cos(math.radians(self.lat)))
        speed = self.speed_mps if target is not None else 0.0
        vn = speed * math.cos(self.heading_rad)
        ve = speed * math.sin(self.heading_rad)
        t_ms = int(self.t_s * 1000)
        hdg = int(math.degrees(self.heading_rad % (2 * math.pi)) * 100) % 36000
        self.conn.mav.global_position_int_send(t_ms, int(self.lat * 1e7), int(self.lon * 1e7), 0, 0,
                                               int(vn * 100), int(ve * 100), 0, hdg)
        yaw = (self.heading_rad + math.pi) % (2 * math.pi) - math.pi
        self.conn.mav.attitude_send(t_ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)

    def stop(self) -> None:
        self._halt.set()
        self.join(2.0)
        self.conn.close()
        self.monitor.close()


class Client(GroundStation):
    """hil.gcs.GroundStation on the vehicle's first link (it listens; the vehicle sends to it),
    keeping every message it received in `seen`. Sends no heartbeat of its own (call
    heartbeat()); the vehicle is sysid 1.
    """

    def __init__(self, port: int, sysid: int = 255, compid: int = 190, url: str | None = None) -> None:
        self.seen: list = []
        super().__init__(url or f"udpin:127.0.0.1:{port}", sysid=sysid, compid=compid, target_sysid=1,
                         heartbeats=False, on_message=lambda m, _wall_s: self.seen.append(m))


def mission_items(n: int = 6, spacing_m: float = 200.0, acceptance_m: float = 20.0) -> list[dict]:
    """Home + n NAV_WAYPOINTs going north-east in a zig-zag (seq 0 = home, ArduPilot style)."""
    items = [dict(command=16, frame=0, p=(0.0, 0.0, 0.0, 0.0), lat=HOME[0], lon=HOME[1], z=0.0)]
    for i in range(1, n + 1):
        lat, lon = offset(HOME[0], HOME[1], spacing_m * i, spacing_m * (i % 2))
        items.append(dict(command=16, frame=3, p=(0.0, acceptance_m, 0.0, math.nan), lat=lat, lon=lon,
                          z=10.0))
    return items


def as_mission(items: list[dict]) -> list:
    """mission_items' dicts as the MISSION_ITEM_INT messages GroundStation.upload_mission takes."""
    return [mission_item(it["command"], it["frame"], it["p"], e7(it["lat"]), e7(it["lon"]), it["z"])
            for it in items]


def write_plan(path: Path, items: list[dict]) -> Path:
    """A QGroundControl .plan with plannedHomePosition = items[0] and SimpleItems for the rest."""
    simple = []
    for i, it in enumerate(items[1:], start=1):
        p = [None if isinstance(v, float) and math.isnan(v) else v for v in it["p"]]
        simple.append({"type": "SimpleItem", "command": it["command"], "frame": it["frame"],
                       "params": p + [it["lat"], it["lon"], it["z"]], "autoContinue": True,
                       "doJumpId": i, "AMSLAltAboveTerrain": None, "Altitude": it["z"], "AltitudeMode": 1})
    plan = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "geoFence": {"version": 2, "polygons": [], "circles": []},
            "rallyPoints": {"version": 2, "points": []},
            "mission": {"version": 2, "firmwareType": 3, "vehicleType": 11, "cruiseSpeed": 5,
                        "hoverSpeed": 5, "globalPlanAltitudeMode": 1,
                        "plannedHomePosition": [items[0]["lat"], items[0]["lon"], 0], "items": simple}}
    path.write_text(json.dumps(plan, indent=1))
    return path
