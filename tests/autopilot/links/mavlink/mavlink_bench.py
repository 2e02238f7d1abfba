"""A MavlinkVehicle in-process: real MAVLink 2 bytes both ways, time from ManualClocks.

The links are in-memory byte pipes (the vehicle packs with its own pymavlink encoder,
the test's GCS parses the bytes, and the reverse), so every exchange is deterministic
and a minute of link time costs milliseconds.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from autopilot.clock import ManualClock
from autopilot.config import AutopilotConfig
from autopilot.control.path_controller import PathController, controller_config
from autopilot.geo import LocalFrame
from autopilot.links.mavlink import MavlinkConfig, MavlinkVehicle
from autopilot.mavlink_wire import dialect as M
from autopilot.mission import MissionItem, MissionStore
from autopilot.modes.auto import Auto
from autopilot.modes.base import ModeContext, ModesConfig
from autopilot.modes.goto import Guided, Rtl
from autopilot.modes.manager import ModeManager
from autopilot.modes.simple import Hold, Manual
from autopilot.params import ParamStore
from autopilot.types import NavState

HOME = (59.9, 10.7)
FRAME = LocalFrame(*HOME)
T0_S = 1000.0
TICK_S = 2.0 ** -7          # exact in binary: schedules land on exact multiples, counts are exact
GCS = (255, 190)


class Sink:
    """File-like end of a pipe for pymavlink's encoder."""

    def __init__(self, out: bytearray) -> None:
        self._out = out

    def write(self, buf: bytes) -> None:
        self._out.extend(buf)


class VehicleEnd:
    """What the vehicle sees as a pymavlink connection: `.mav`, `recv_msg()`, `close()`."""

    def __init__(self, sysid: int, inbound: bytearray, outbound: bytearray) -> None:
        self.mav = M.MAVLink(Sink(outbound), srcSystem=sysid, srcComponent=1)
        self._outbound = outbound
        self._parser = M.MAVLink(None)
        self._parser.robust_parsing = True
        self._inbound = inbound
        self._queue: deque = deque()
        self.closed = False

    def recv_msg(self):
        if self._inbound:
            data = bytes(self._inbound)
            self._inbound.clear()
            self._queue.extend(self._parser.parse_buffer(data) or [])
        return self._queue.popleft() if self._queue else None

    def write(self, buf: bytes) -> None:
        """Raw bytes out (the vehicle writes its signed frames itself)."""
        self._outbound.extend(buf)

    def close(self) -> None:
        self.closed = True


class Pipe:
    """One link: the vehicle's end and a GCS (sysid/compid) on the other end."""

    def __init__(self, sysid: int = GCS[0], compid: int = GCS[1]) -> None:
        self.to_vehicle = bytearray()
        self.to_gcs = bytearray()
        self.gcs = M.MAVLink(Sink(self.to_vehicle), srcSystem=sysid, srcComponent=compid)
        self._parser = M.MAVLink(None)
        self._parser.robust_parsing = True
        self.end: VehicleEnd | None = None

    def connect(self, vehicle_sysid: int) -> VehicleEnd:
        self.end = VehicleEnd(vehicle_sysid, self.to_vehicle, self.to_gcs)
        return self.end

    def received(self) -> list:
        """Everything the vehicle sent since the last call, decoded."""
        data = bytes(self.to_gcs)
        self.to_gcs.clear()
        return [m for m in (self._parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


@dataclass
class Rudder:
    command_rad: float = 0.0
    feedback_rad: float | None = None
    angle_max_rad: float = math.radians(35.0)
    healthy: bool = True


class NavStub:
    """A fixed position in FRAME (None = no position)."""

    def __init__(self) -> None:
        self.frame: LocalFrame | None = FRAME
        self.state: NavState | None = NavState(T0_S, 10.0, -5.0, math.radians(30.0), 4.0,
                                               math.radians(32.0), 0.01)

    def latest(self, now_s: float) -> NavState | None:
        return self.state


def waypoint(north_m: float, east_m: float, radius_m: float = 20.0) -> MissionItem:
    lat, lon = FRAME.to_geodetic(north_m, east_m)
    return MissionItem(16, 3, 0.0, radius_m, 0.0, math.nan, int(round(lat * 1e7)), int(round(lon * 1e7)),
                       5.0, 1)


def make_modes(mission: MissionStore) -> tuple[ModeContext, ModeManager]:
    """The real modes with the real PathController, as app.py builds them."""
    ctx = ModeContext(PathController(controller_config({})), mission, ModesConfig(), FRAME)
    return ctx, ModeManager(ctx, [Manual(ctx), Hold(ctx), Auto(ctx), Guided(ctx), Rtl(ctx)])


class Bench:
    """A vehicle with its real mode manager, mission and parameter stores on n pipes."""

    def __init__(self, n_links: int = 1, home: bool = True, mission: bool = True,
                 vehicle_kw: dict | None = None, **mav_kw) -> None:
        self.clock = ManualClock(T0_S)              # link clock: heartbeats, retries, schedules
        self.control_clock = ManualClock(T0_S)
        self.pipes = [Pipe() for _ in range(n_links)]
        self.params = ParamStore(AutopilotConfig())
        self.mission = MissionStore(None)
        if mission:
            self.mission.replace((waypoint(0, 0), waypoint(500, 0), waypoint(500, 500), waypoint(0, 500)))
        if home:
            self.mission.set_home(*HOME, 0.0)
        self.ctx, self.manager = make_modes(self.mission)
        self.nav = NavStub()
        self.rudder = Rudder()
        links = tuple(f"pipe:{i}" for i in range(n_links))
        self.vehicle = MavlinkVehicle(MavlinkConfig(links=links, **mav_kw), self.manager, self.mission,
                                      self.params, self.nav, self.rudder, self.clock, self.control_clock,
                                      boot_s=T0_S, connect=self._connect, **(vehicle_kw or {}))

    def _connect(self, url: str, sysid: int) -> VehicleEnd:
        return self.pipes[int(url.split(":")[1])].connect(sysid)

    @property
    def gcs(self):
        return self.pipes[0].gcs

    def service(self, link: int = 0) -> list:
        """One vehicle service(); returns what it sent on that link."""
        self.vehicle.service()
        return self.pipes[link].received()

    def run(self, seconds: float, link: int = 0) -> list[tuple[float, object]]:
        """Service every TICK_S for `seconds` of link time; (time, message) received."""
        out = []
        for _ in range(int(round(seconds / TICK_S))):
            now = self.clock.now()
            out += [(now, m) for m in self.service(link)]
            self.clock.advance(TICK_S)
            self.control_clock.advance(TICK_S)
        return out


def of_type(msgs, mtype: str) -> list:
    return [m for m in msgs if m.get_type() == mtype]


def timed(msgs, mtype: str) -> list[float]:
    return [t for t, m in msgs if m.get_type() == mtype]


def send_item(gcs, seq: int, item: MissionItem, target=(1, 1)) -> None:
    gcs.mission_item_int_send(*target, seq, item.frame, item.command, 0, item.autocontinue, item.param1,
                              item.param2, item.param3, item.param4, item.x, item.y, item.z, 0)
