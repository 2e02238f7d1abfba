"""Helpers for the vehicle integration tests: the autopilot as a real subprocess on
loopback UDP ports unique per test, a kinematic position feeder and a pymavlink client.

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
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml

from autopilot.mavlink_wire import mavutil

REPO = Path(__file__).resolve().parents[2]
HOME = (59.9000000, 10.7000000)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def offset(lat: float, lon: float, north_m: float, east_m: float) -> tuple[float, float]:
    """Small-offset helper for building test missions (not used by the autopilot)."""
    dlat = north_m / 111_320.0
    dlon = east_m / (111_320.0 * math.cos(math.radians(lat)))
    return lat + dlat, lon + dlon


class VehicleProcess:
    """The autopilot as a subprocess with its own ports, state dir and logs dir."""

    def __init__(self, tmp_path: Path, state_dir: Path | None = None, extra: dict | None = None) -> None:
        self.tmp = tmp_path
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
                                               source_component=1, dialect="ardupilotmega")
        # the vehicle's second link: MISSION_CURRENT / HEARTBEAT tell the boat where to go
        self.monitor = mavutil.mavlink_connection(f"udpout:127.0.0.1:{monitor_port}", source_system=251,
                                                  source_component=190, dialect="ardupilotmega")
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
        next_hb = 0.0
        while not self._halt.is_set():
            if time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 1.0
                self.monitor.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                                mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            with self.lock:
                self._read_monitor()
                self.step()
            time.sleep(self.real_dt_s)

    def _read_monitor(self) -> None:
        while True:
            m = self.monitor.recv_msg()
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


class Client:
    """A pymavlink GCS on the vehicle's first link (it listens; the vehicle sends to it)."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 190, url: str | None = None) -> None:
        self.conn = mavutil.mavlink_connection(url or f"udpin:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid, dialect="ardupilotmega")
        self.sysid, self.compid = sysid, compid
        self.seen: list = []

    def wait_heartbeat(self, timeout_s: float = 15.0):
        hb = self.recv("HEARTBEAT", timeout_s, lambda m: m.get_srcComponent() == 1)
        assert hb is not None, "no vehicle heartbeat"
        return hb

    def recv(self, mtype, timeout_s: float = 3.0, cond=None):
        end = time.monotonic() + timeout_s
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        while time.monotonic() < end:
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            self.seen.append(m)
            if m.get_type() in types and (cond is None or cond(m)):
                return m
        return None

    def drain(self) -> int:
        """Discard everything queued (e.g. before a restart), return how many."""
        n = 0
        while self.conn.recv_msg() is not None:
            n += 1
        return n

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command(self, cmd: int, *params: float, confirmation: int = 0, timeout_s: float = 3.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, confirmation, *p)
        return self.recv("COMMAND_ACK", timeout_s, lambda m: m.command == cmd)

    def close(self) -> None:
        self.conn.close()


def mission_items(n: int = 6, spacing_m: float = 200.0, acceptance_m: float = 20.0) -> list[dict]:
    """Home + n NAV_WAYPOINTs going north-east in a zig-zag (seq 0 = home, ArduPilot style)."""
    items = [dict(command=16, frame=0, p=(0.0, 0.0, 0.0, 0.0), lat=HOME[0], lon=HOME[1], z=0.0)]
    for i in range(1, n + 1):
        lat, lon = offset(HOME[0], HOME[1], spacing_m * i, spacing_m * (i % 2))
        items.append(dict(command=16, frame=3, p=(0.0, acceptance_m, 0.0, math.nan), lat=lat, lon=lon,
                          z=10.0))
    return items


def upload(client: Client, items: list[dict], timeout_s: float = 10.0, drop_seq: int | None = None):
    """Upload as a GCS does: answer each MISSION_REQUEST_INT. Returns the MISSION_ACK.

    drop_seq: never answer that item (to test an interrupted upload); returns None then.
    """
    c = client.conn
    c.mav.mission_count_send(1, 1, len(items), 0)
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = client.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 1.0)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            return m
        assert (m.target_system, m.target_component) == (client.sysid, client.compid)
        if m.seq == drop_seq:
            return None
        it = items[m.seq]
        c.mav.mission_item_int_send(1, 1, m.seq, it["frame"], it["command"], 1 if m.seq == 0 else 0, 1,
                                    *it["p"], int(round(it["lat"] * 1e7)), int(round(it["lon"] * 1e7)),
                                    it["z"], 0)
    return None


def download(client: Client, timeout_s: float = 10.0) -> list:
    c = client.conn
    c.mav.mission_request_list_send(1, 1, 0)
    cnt = client.recv("MISSION_COUNT", 3.0)
    assert cnt is not None, "no MISSION_COUNT"
    out = []
    for seq in range(cnt.count):
        for _attempt in range(3):
            c.mav.mission_request_int_send(1, 1, seq, 0)
            m = client.recv("MISSION_ITEM_INT", 1.0, lambda m, s=seq: m.seq == s)
            if m is not None:
                out.append(m)
                break
        else:
            raise AssertionError(f"no MISSION_ITEM_INT {seq}")
    c.mav.mission_ack_send(1, 1, 0, 0)
    return out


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
