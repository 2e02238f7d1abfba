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
second link). Upload and download are hil.gcs.GroundStation's (the project's one
ground-station client; its rule for item 0 and `current`: docs/mavlink.md).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from pymavlink import mavwp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from autopilot.mission import FRAME_GLOBAL, GLOBAL_FRAMES, MissionItem  # noqa: E402
from hil.gcs import GcsError, GroundStation, mission_item, upload_current_flag  # noqa: E402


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
        fields = [str(seq), str(upload_current_flag(seq)), str(it.frame), str(it.command),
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


def to_message(item: MissionItem) -> Any:
    """A MissionItem as the MISSION_ITEM_INT the ground station uploads."""
    return mission_item(item.command, item.frame, (item.param1, item.param2, item.param3, item.param4),
                        item.x, item.y, item.z, item.autocontinue)


def from_message(m: Any) -> MissionItem:
    """A downloaded MISSION_ITEM_INT as a MissionItem."""
    return MissionItem(m.command, m.frame, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z,
                       m.autocontinue)


def upload(url: str, items: list[MissionItem], timeout_s: float) -> int:
    """Wait for the vehicle on url, upload [home, items...]; the MISSION_ACK result (0 = accepted).

    Raises:
        GcsError: no vehicle, or the upload did not finish within timeout_s.
    """
    with GroundStation(url) as gcs:
        gcs.wait_heartbeat(timeout_s)
        return gcs.upload_mission([to_message(it) for it in items], timeout_s)


def download(url: str, timeout_s: float) -> list[MissionItem]:
    """Wait for the vehicle on url and download its mission [home, items...].

    Raises:
        GcsError: no vehicle, or a request not answered.
    """
    with GroundStation(url) as gcs:
        gcs.wait_heartbeat(timeout_s)
        return [from_message(m) for m in gcs.download_mission()]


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
            result = upload(args.to, items, args.timeout_s)
            print(f"upload: {len(items)} items, MISSION_ACK {result}")
            return 0 if result == 0 else 1
        else:
            items = download(args.src, args.timeout_s)
            save(Path(args.file), items)
            print(f"download: {len(items)} items -> {args.file}")
    except (MissionFileError, GcsError) as err:
        print(f"mission: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
