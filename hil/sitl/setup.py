"""Set-up of one SITL run: its ports and CAN group, the autopilot's config, the simulator's
scenario file and the mission (docs/sitl.md).

Mission: home (item 0) and item 1 are the scenario's first waypoint (the path start),
items 2..N the other waypoints. Item 1's acceptance radius covers the initial position,
so the autopilot reaches it at its first step and steers leg 1 from then on, as the
lockstep runner does (path starting at the first waypoint, waypoint 1 active). When
the scenario runs on after the last waypoint (after_finish_s > 0), one run-out waypoint
N+1 on the extension of the last leg follows, far enough not to be reached in that
time: the lockstep controller keeps steering the last leg's line after the finish, and
so does the autopilot then, where at the end of a mission it would go to HOLD (rudder
amidships) and coast.
"""
from __future__ import annotations

import copy
import itertools
import math
import os
import random
import socket
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from autopilot.configio import deep_merge
from autopilot.geo import LocalFrame
from autopilot.mavlink_wire import dialect as M
from hil.gcs import e7, home_item, mission_item
from hil.scenario import Scenario

REPO = Path(__file__).resolve().parents[2]
BASE_CONFIG = REPO / "configs" / "autopilot" / "sitl.yaml"
NAV_SOURCE_SYSID = 250           # the simulator's sensor frames (docs/mavlink.md, position input)
HELD_STALE_AFTER_S = 10.0        # nav.stale_after_s of a hil run: the set-up while held (below)
_port_counter = itertools.count()


@dataclass(frozen=True)
class SitlPorts:
    """Loopback ports and the CAN group of one run (unique per run)."""

    gcs_port: int          # the vehicle's udpout towards us (we listen)
    gcs2_port: int         # the vehicle's udpin: another ground station may connect here
    nav_port: int          # the vehicle's nav input (udpin), the simulator sends to it
    can_port: int          # udp_multicast port of this run's CAN bus
    can_group: str         # interface-local IPv6 group (ff01::/16), hop limit 0


_handed_out: set[int] = set()
_port_rng = random.Random()            # seeded from the OS: parallel processes pick apart


def _below_ephemeral() -> tuple[int, int] | None:
    """Ports below the kernel's ephemeral range (Linux: ip_local_port_range), or None."""
    try:
        low = int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None
    return (10000, low - 1) if low > 12000 else None


def free_port(family: int = socket.AF_INET, host: str = "127.0.0.1",
              kind: int = socket.SOCK_DGRAM) -> int:
    """A port free now for someone else to bind, never the same twice in this process.

    Taken below the ephemeral range where the OS allows: a port found with bind(0) and
    closed is in that range, and the kernel may give it to the next socket that sends or
    connects without binding (an udpout link) before its user binds it ("Address already
    in use": MAVProxy's udpin once in the full test suite). Falls back to bind(0).
    """
    span = _below_ephemeral()
    for _ in range(500):
        want = _port_rng.randint(*span) if span else 0
        if want and want in _handed_out:
            continue
        try:
            with socket.socket(family, kind) as s:
                s.bind((host, want))
                port = s.getsockname()[1]
        except OSError:
            continue
        if port not in _handed_out:
            _handed_out.add(port)
            return port
    raise OSError("no free port found")


def allocate_ports() -> SitlPorts:
    """Ports the OS reports free now (UDP on 127.0.0.1; the CAN port free on IPv6 too), and a
    group unique to this process and call, so parallel runs never share a bus."""
    ports: list[int] = []
    while len(ports) < 4:
        p = free_port()                  # never one handed out before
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
                     controller: dict[str, Any], base: dict[str, Any], lockstep: bool = False,
                     hil_can: str | None = None) -> dict[str, Any]:
    """configs/autopilot/sitl.yaml with this run's links, origin, bus, controller and dirs;
    lockstep: the rudder command goes out once right after each control step (on_step);
    hil_can: a SocketCAN channel with a real servo on it (docs/hil.md) instead of the run's
    udp_multicast bus."""
    cfg = copy.deepcopy(base)
    if lockstep:
        cfg.setdefault("can_servo", {})["command_timing"] = "on_step"
    cfg.setdefault("mavlink", {})["links"] = [f"udpout:127.0.0.1:{ports.gcs_port}",
                                              f"udpin:127.0.0.1:{ports.gcs2_port}"]
    cfg["mavlink"]["tlog"] = True
    cfg.setdefault("nav", {}).update(
        source="mavlink", url=f"udpin:127.0.0.1:{ports.nav_port}", clock="sim",
        origin_lat_deg=scenario.origin.lat_deg, origin_lon_deg=scenario.origin.lon_deg,
        source_sysid=NAV_SOURCE_SYSID)
    # the held simulator repeats its t = 0 instant, which refreshes no liveness: with the
    # boat's 1 s, AUTO refused 'no position' when the set-up took longer on a loaded host;
    # a dead simulator is caught by the orchestrator within 1 s all the same
    cfg["nav"]["stale_after_s"] = max(float(cfg["nav"].get("stale_after_s", 1.0)), HELD_STALE_AFTER_S)
    cfg["can"] = {"interface": "udp_multicast", "channel": ports.can_group, "port": ports.can_port,
                  "hop_limit": 0} if hil_can is None else {"interface": "socketcan", "channel": hil_can}
    cfg["controller"] = controller
    cfg["state_dir"] = str(out_dir / "state")
    cfg["logs_dir"] = str(out_dir)
    # psi_d, r_hat and f_hat of every control step for the scoring (hil.sitl.merge), not the
    # telemetry's samples of them (docs/sitl.md)
    cfg["control_log"] = True
    return cfg


def scenario_mapping(scenario: Scenario) -> dict[str, Any]:
    """The effective scenario (after --set) as YAML data, vessel path absolute."""
    def plain(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v

    data = plain(asdict(scenario))
    data["vessel"] = str(scenario.vessel_path)
    data.pop("base_dir", None)
    return data


def mission_items(scenario: Scenario, frame: LocalFrame, acceptance_radius_m: float,
                  track_s: Callable[[list[tuple[float, float]]], Sequence[float]] | None = None) -> list[Any]:
    """Home + the scenario's waypoints (+ the run-out) as NAV_WAYPOINTs (see module doc).

    Args:
        scenario: the scenario. frame: local frame at the scenario's origin.
        acceptance_radius_m: the controller's circle of acceptance (run-out distance).
        track_s: for a planned track, the passing arc lengths of a list of waypoints (the
            controller's planner): the run-out is then moved on until it also lies that far
            along the track beyond the final waypoint's passing (a last turn that does not
            fit overshoots and rejoins the last leg beyond its waypoint, kilometres on).
    Returns:
        MISSION_ITEM_INT messages for hil.gcs.GroundStation.upload_mission (item 0 = home).
    """
    def waypoint(n: float, e: float, radius_m: float) -> Any:
        lat, lon = frame.to_geodetic(n, e)
        # param2 0: the autopilot's WP_RADIUS; NaN yaw: not specified
        return mission_item(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                            (0.0, radius_m, 0.0, math.nan), e7(lat), e7(lon), 0.0)

    wps = scenario.waypoints
    ini = scenario.initial
    start_radius = max(1.2 * math.hypot(ini.north_m - wps[0][0], ini.east_m - wps[0][1]), 10.0)
    items = [home_item(*frame.to_geodetic(*wps[0]))]
    items += [waypoint(n, e, start_radius if i == 0 else 0.0) for i, (n, e) in enumerate(wps)]
    if scenario.after_finish_s > 0.0:
        (n0, e0), (n1, e1) = wps[-2], wps[-1]
        length = math.hypot(n1 - n0, e1 - e0)
        # farther than the ship can get in after_finish_s (speed + 2 m/s of current), twice
        run_out = acceptance_radius_m + 2.0 * scenario.after_finish_s * (abs(ini.u_mps) + 2.0) + 100.0
        ux, uy = (n1 - n0) / length, (e1 - e0) / length
        extra = 0.0
        if track_s is not None:
            s = track_s(list(wps) + [(n1 + ux * run_out, e1 + uy * run_out)])
            extra = max(0.0, run_out - (s[-1] - s[-2]))
        items.append(waypoint(n1 + ux * (run_out + extra), e1 + uy * (run_out + extra), 0.0))
    return items
