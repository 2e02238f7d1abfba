"""Mission files to and from the vehicle, and between formats.

    python tools/mission.py upload   FILE --to   udpin:127.0.0.1:14550
    python tools/mission.py download FILE --from udpin:127.0.0.1:14550
    python tools/mission.py convert  A B

FILE is a QGroundControl `.plan` (JSON) or a `.waypoints` file (QGC WPL 110, read with
pymavlink's mavwp.MAVWPLoader). Both are normalised to the vehicle's list: item 0 is
home (the plan's plannedHomePosition, the .waypoints line 0; ArduPilot convention),
real items from 1. `.waypoints` are written with 8 decimals (pymavlink's own writer
uses %f, ~0.1 m). NaN (`null` in a .plan) survives both formats.

URLs are pymavlink connection strings; the default vehicle config sends to
udp 14550, so `udpin:127.0.0.1:14550` listens for it (udpout:127.0.0.1:14551 reaches its
second link).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from pymavlink import mavwp
from autopilot.mavlink_wire import mavutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from autopilot.mission import FRAME_GLOBAL, GLOBAL_FRAMES, MissionItem


class MissionFileError(Exception):
    """A mission file could not be read or written."""


def _nan(v):
    return math.nan if v is None else float(v)


def load_plan(path: Path) -> list[MissionItem]:
    """QGC .plan -> [home, items...]. ComplexItems (surveys) are refused."""
    try:
        data = json.loads(path.read_text())
        mission = data["mission"]
        home = mission["plannedHomePosition"]
        out = [MissionItem(16, FRAME_GLOBAL, 0.0, 0.0, 0.0, 0.0, int(round(home[0] * 1e7)),
                           int(round(home[1] * 1e7)), float(home[2] or 0.0), 1)]
        for i, it in enumerate(mission["items"]):
            if it.get("type") != "SimpleItem":
                raise MissionFileError(f"{path}: item {i} is a {it.get('complexItemType', it.get('type'))}: "
                                       "only SimpleItems are supported")
            p = it["params"]
            frame = int(it["frame"])
            scale = frame in GLOBAL_FRAMES
            x = int(round(_nan(p[4]) * 1e7)) if scale and p[4] is not None else int(p[4] or 0)
            y = int(round(_nan(p[5]) * 1e7)) if scale and p[5] is not None else int(p[5] or 0)
            out.append(MissionItem(int(it["command"]), frame, _nan(p[0]), _nan(p[1]), _nan(p[2]), _nan(p[3]),
                                   x, y, _nan(p[6]), 1 if it.get("autoContinue", True) else 0))
    except (OSError, ValueError, KeyError, TypeError, IndexError) as err:
        raise MissionFileError(f"{path}: {err}") from err
    return out


def save_plan(path: Path, items: list[MissionItem]) -> None:
    """[home, items...] -> QGC .plan (firmwareType 3 ArduPilot, vehicleType 11 boat)."""
    def num(v):
        return None if isinstance(v, float) and math.isnan(v) else v
    home = items[0] if items else MissionItem(16, 0)
    simple = []
    for i, it in enumerate(items[1:], start=1):
        scale = it.frame in GLOBAL_FRAMES
        lat = it.x * 1e-7 if scale else it.x
        lon = it.y * 1e-7 if scale else it.y
        simple.append({"type": "SimpleItem", "command": it.command, "frame": it.frame, "doJumpId": i,
                       "autoContinue": bool(it.autocontinue), "AMSLAltAboveTerrain": None,
                       "Altitude": num(it.z), "AltitudeMode": 1,
                       "params": [num(it.param1), num(it.param2), num(it.param3), num(it.param4),
                                  lat, lon, num(it.z)]})
    plan = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "geoFence": {"version": 2, "polygons": [], "circles": []},
            "rallyPoints": {"version": 2, "points": []},
            "mission": {"version": 2, "firmwareType": 3, "vehicleType": 11, "cruiseSpeed": 5,
                        "hoverSpeed": 5, "globalPlanAltitudeMode": 1,
                        "plannedHomePosition": [home.x * 1e-7, home.y * 1e-7, num(home.z) or 0.0],
                        "items": simple}}
    path.write_text(json.dumps(plan, indent=2))


def load_waypoints(path: Path) -> list[MissionItem]:
    """QGC WPL 110 -> [home, items...] with pymavlink's loader (line 0 = home)."""
    loader = mavwp.MAVWPLoader()
    try:
        loader.load(str(path))
    except (OSError, ValueError, mavwp.MAVWPError) as err:
        raise MissionFileError(f"{path}: {err}") from err
    out = []
    for i in range(loader.count()):
        w = loader.wp(i)
        scale = w.frame in GLOBAL_FRAMES
        x = int(round(w.x * 1e7)) if scale else int(w.x)
        y = int(round(w.y * 1e7)) if scale else int(w.y)
        out.append(MissionItem(int(w.command), int(w.frame), float(w.param1), float(w.param2),
                               float(w.param3), float(w.param4), x, y, float(w.z), int(w.autocontinue)))
    return out


def save_waypoints(path: Path, items: list[MissionItem]) -> None:
    """[home, items...] -> QGC WPL 110, tab separated, lat/lon with 8 decimals."""
    lines = ["QGC WPL 110"]
    for seq, it in enumerate(items):
        scale = it.frame in GLOBAL_FRAMES
        lat = f"{it.x * 1e-7:.8f}" if scale else str(it.x)
        lon = f"{it.y * 1e-7:.8f}" if scale else str(it.y)
        fields = [str(seq), "1" if seq == 0 else "0", str(it.frame), str(it.command),
                  *(repr(float(v)) if not math.isnan(v) else "nan"
                    for v in (it.param1, it.param2, it.param3, it.param4)),
                  lat, lon, f"{it.z:.6f}" if not math.isnan(it.z) else "nan", str(it.autocontinue)]
        lines.append("\t".join(fields))
    path.write_text("\n".join(lines) + "\n")


def load(path: Path) -> list[MissionItem]:
    if path.suffix == ".plan":
        return load_plan(path)
    if path.suffix in (".waypoints", ".txt"):
        return load_waypoints(path)
    raise MissionFileError(f"{path}: unknown format (expected .plan or .waypoints)")


def save(path: Path, items: list[MissionItem]) -> None:
    if path.suffix == ".plan":
        save_plan(path, items)
    elif path.suffix in (".waypoints", ".txt"):
        save_waypoints(path, items)
    else:
        raise MissionFileError(f"{path}: unknown format (expected .plan or .waypoints)")


def connect(url: str, timeout_s: float):
    conn = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="ardupilotmega")
    hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout_s,
                         condition="HEARTBEAT.get_srcComponent() == 1")
    if hb is None:
        conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout_s)
    if hb is None:
        raise MissionFileError(f"{url}: no vehicle heartbeat")
    return conn, hb.get_srcSystem()


def upload(conn, sysid: int, items: list[MissionItem], timeout_s: float = 10.0) -> int:
    """MISSION_COUNT, answer each request; returns the MISSION_ACK result (0 = accepted)."""
    conn.mav.mission_count_send(sysid, 1, len(items), 0)
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True,
                            timeout=1.0)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            return m.type
        if not 0 <= m.seq < len(items):
            continue
        it = items[m.seq]
        conn.mav.mission_item_int_send(sysid, 1, m.seq, it.frame, it.command, 1 if m.seq == 1 else 0,
                                       it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                                       it.x, it.y, it.z, 0)
    raise MissionFileError("upload timed out")


def download(conn, sysid: int, timeout_s: float = 10.0) -> list[MissionItem]:
    conn.mav.mission_request_list_send(sysid, 1, 0)
    cnt = conn.recv_match(type="MISSION_COUNT", blocking=True, timeout=3.0)
    if cnt is None:
        raise MissionFileError("no MISSION_COUNT")
    out = []
    for seq in range(cnt.count):
        for _ in range(5):
            conn.mav.mission_request_int_send(sysid, 1, seq, 0)
            m = conn.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=1.0,
                                condition=f"MISSION_ITEM_INT.seq == {seq}")
            if m is not None:
                out.append(MissionItem(m.command, m.frame, m.param1, m.param2, m.param3, m.param4,
                                       m.x, m.y, m.z, m.autocontinue))
                break
        else:
            raise MissionFileError(f"item {seq} not received")
    conn.mav.mission_ack_send(sysid, 1, 0, 0)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    u = sub.add_parser("upload")
    u.add_argument("file")
    u.add_argument("--to", required=True)
    d = sub.add_parser("download")
    d.add_argument("file")
    d.add_argument("--from", dest="src", required=True)
    c = sub.add_parser("convert")
    c.add_argument("a")
    c.add_argument("b")
    for s in (u, d):
        s.add_argument("--timeout-s", type=float, default=10.0)
    args = p.parse_args(argv)
    try:
        if args.cmd == "convert":
            items = load(Path(args.a))
            save(Path(args.b), items)
            print(f"{args.a} -> {args.b}: home + {len(items) - 1} items")
        elif args.cmd == "upload":
            items = load(Path(args.file))
            conn, sysid = connect(args.to, args.timeout_s)
            result = upload(conn, sysid, items, args.timeout_s)
            print(f"upload: {len(items)} items, MISSION_ACK {result}")
            return 0 if result == 0 else 1
        else:
            conn, sysid = connect(args.src, args.timeout_s)
            items = download(conn, sysid, args.timeout_s)
            save(Path(args.file), items)
            print(f"download: {len(items)} items -> {args.file}")
    except MissionFileError as err:
        print(f"mission: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
