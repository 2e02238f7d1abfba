"""The autopilot as a MAVLink vehicle: the services put together (docs/mavlink.md).

Identity: MAV_TYPE_SURFACE_BOAT, MAV_AUTOPILOT_ARDUPILOTMEGA, component 1, MAVLink 2,
Rover mode numbers, home as mission item 0. The services, one file each (the way
ArduPilot splits GCS_Common / GCS_Param / MissionItemProtocol):

    link.py              links, sending, the dispatch of received messages
    telemetry.py         PRODUCERS + DEFAULT_RATE_HZ, per-link schedules, heartbeat
    commands.py          COMMAND_LONG / COMMAND_INT through the COMMANDS table, SET_MODE
    mission_protocol.py  upload / download / clear / set-current, MISSION_CURRENT
    param_protocol.py    PARAM_REQUEST_LIST / _READ / PARAM_SET
    mode_control.py      every change to mode state, through the ModeManager
    signing.py           MAVLink 2 signing: the gate every received frame passes, signing out
    tlog.py              the .tlog writer

Wire messages stop here: the core sees `ModeManager`, `MissionStore`, `ParamStore`.
Bad or unexpected input is counted in `LinkStats`, never raised. Two clocks come in:
`link_clock` (wall monotonic: heartbeats, retries, stream schedules, which a GCS
judges in real time) and the control clock (time_boot_ms, which in SITL is simulator time).
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Callable, Protocol

from autopilot.clock import Clock
from autopilot.failsafe import Health
from autopilot.geo import LocalFrame, OutOfRange
from autopilot.links.mavlink.commands import CommandService
from autopilot.links.mavlink.link import Dispatch, Handler, Link, LinkSet, MavlinkConfig, connect
from autopilot.links.mavlink.mission_protocol import MissionProtocol, mission_state
from autopilot.links.mavlink.mode_control import ModeControl
from autopilot.links.mavlink.param_protocol import ParamProtocol
from autopilot.links.mavlink.signing import Signing
from autopilot.links.mavlink.telemetry import Telemetry, VehicleView
from autopilot.links.mavlink.tlog import TlogWriter
from autopilot.mavlink_wire import dialect as M
from autopilot.mission import MissionStore
from autopilot.modes.manager import ModeManager
from autopilot.params import ParamStore
from autopilot.types import NavState

log = logging.getLogger(__name__)


class RudderState(Protocol):
    """What telemetry needs from the rudder output (app.py provides it)."""

    command_rad: float                 # last demand sent to the servo
    feedback_rad: float | None         # servo's reported angle, None when unknown
    angle_max_rad: float
    healthy: bool


class NavProvider(Protocol):
    """The nav source as the vehicle sees it (`stats`, a NavStats, is read when present)."""

    @property
    def frame(self) -> LocalFrame | None: ...

    def latest(self, now_s: float) -> NavState | None: ...


def _home_local(frame: LocalFrame | None, home: tuple[float, float, float] | None) -> tuple[float, float]:
    """Home in the local frame, (0, 0) when unknown: no frame, no home, or beyond the frame's
    range (the home set before a far first fix; geo.OutOfRange must not reach telemetry)."""
    if frame is None or home is None:
        return 0.0, 0.0
    try:
        return frame.to_local(home[0], home[1])
    except OutOfRange:
        return 0.0, 0.0


def merge_handlers(*tables: dict[int, Handler]) -> dict[int, Handler]:
    """One dispatch table from the services' tables.

    Raises:
        ValueError: two services claim the same message id (a wiring mistake).
    """
    merged: dict[int, Handler] = {}
    for table in tables:
        for msg_id, handler in table.items():
            if msg_id in merged:
                raise ValueError(f"message id {msg_id} has two handlers")
            merged[msg_id] = handler
    return merged


class MavlinkVehicle:
    """Serves the MAVLink protocols on all configured links.

    Args:
        cfg: the `mavlink:` section.
        manager: the mode manager (armed state, mode table, the modes' shared state).
        mission: mission store. params: parameter store.
        nav: position source (for telemetry, arming and mode entry).
        rudder: rudder state for SERVO_OUTPUT_RAW / SYS_STATUS.
        link_clock: wall monotonic clock for timeouts and schedules.
        control_clock: the control clock (nav stamps; in SITL simulator time).
        boot_s: control-clock time at start (time_boot_ms = control time - boot_s).
        tlog_path: where to write the .tlog, or None.
        wall_time_s: UNIX time for .tlog stamps and signing timestamps (never for intervals).
        connect: connection factory (tests may pass their own).
        health: the failsafes' SYS_STATUS view (autopilot.failsafe.Failsafes.health), or None.
        signing_state_path: where signing timestamps persist (None: memory only).
    Raises:
        ConfigError: a link cannot be opened, or the signing key file is refused.
    """

    def __init__(self, cfg: MavlinkConfig, manager: ModeManager, mission: MissionStore,
                 params: ParamStore, nav: NavProvider, rudder: RudderState, link_clock: Clock,
                 control_clock: Clock, boot_s: float = 0.0, tlog_path: Path | None = None,
                 wall_time_s: Callable[[], float] | None = None,
                 connect: Callable[[str, int], Any] = connect,
                 health: Callable[[], Health] | None = None,
                 signing_state_path: Path | None = None) -> None:
        self.cfg = cfg
        self.manager = manager
        self.mission = mission
        self.params = params
        self.nav = nav
        self._home_local_cache: tuple[Any, Any, tuple[float, float]] | None = None   # (frame, home, local)
        self.rudder = rudder
        self.clock = link_clock
        self.control_clock = control_clock
        self.boot_s = boot_s
        self.health = health
        # wall time only for .tlog stamps and signing timestamps (reports, not intervals)
        wall = wall_time_s or time.time
        self.signing = Signing(cfg.signing, signing_state_path, wall, link_clock.now)
        tlog = TlogWriter(tlog_path, wall) if tlog_path else None
        self.links = LinkSet(cfg, link_clock, tlog, connect, self.signing)
        self.modes = ModeControl(manager, self.links, self.now_nav, control_clock.now)
        self.telemetry = Telemetry(self.links, self.view)
        self.mission_protocol = MissionProtocol(cfg, self.links, mission, self.modes, link_clock, self.view)
        self.param_protocol = ParamProtocol(params, self.links, cfg.params_per_service)
        self.commands = CommandService(self, self.links)
        self.dispatch: Dispatch = merge_handlers(
            {M.MAVLINK_MSG_ID_HEARTBEAT: self.links.on_heartbeat,
             M.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
             M.MAVLINK_MSG_ID_PING: self._on_ping,
             M.MAVLINK_MSG_ID_SETUP_SIGNING: self._on_setup_signing},
            self.commands.handlers(), self.mission_protocol.handlers(), self.param_protocol.handlers(),
            self.telemetry.handlers(), self.modes.handlers())

    # -- the loop's one call -----------------------------------------------------------------
    def service(self) -> None:
        """Read every link (bounded), run timers, drain mode events, send due telemetry."""
        now = self.clock.now()
        for link in self.links:
            self.links.read(link, self.dispatch)
        with self.links.batched():          # this pass's output: one datagram per UDP link
            self.mission_protocol.poll(now)
            self._drain_events()
            self.param_protocol.stream()
            self.telemetry.send_due(now)
        self.signing.poll()
        self.links.flush()

    def filenos(self) -> list[int] | None:
        """The links' descriptors: input on one of them is served at once (app.py's loop)."""
        return self.links.filenos()

    def next_due_s(self) -> float:
        """When telemetry is next due [s, link clock]: the loop's timer for service()."""
        return self.telemetry.next_due_s()

    def close(self) -> None:
        """Close all links and the .tlog (idempotent)."""
        self.links.close()

    # -- shared views ----------------------------------------------------------------------------
    def boot_time_s(self) -> float:
        return self.control_clock.now() - self.boot_s

    def now_nav(self) -> NavState | None:
        return self.nav.latest(self.control_clock.now())

    def last_gcs_heartbeat_s(self) -> float | None:
        """Newest GCS heartbeat over all links [s, link clock] (for the GCS-loss failsafe)."""
        return self.links.last_gcs_heartbeat_s()

    def statustext(self, severity: int, text: str) -> None:
        """Broadcast a STATUSTEXT (at most 50 characters)."""
        self.links.statustext(severity, text)

    def _mission_status(self) -> tuple[int, int, int]:
        m, mgr = self.mission, self.manager
        state = mission_state(m.total, mgr.mission_complete, mgr.mode.number, mgr.armed, m.current_seq)
        return m.current_seq, m.total, state

    def view(self) -> VehicleView:
        """A snapshot of everything telemetry shows, now."""
        nav = self.now_nav()
        frame = self.nav.frame
        home = self.mission.home
        seq, total, state = self._mission_status()
        nav_stats = getattr(self.nav, "stats", None)
        return VehicleView(
            sysid=self.cfg.sysid,
            time_boot_ms=max(0, int(self.boot_time_s() * 1000.0)) & 0xFFFFFFFF,
            mode=self.manager.mode.number, autonomous=self.manager.mode.autonomous,
            armed=self.manager.armed, nav=nav,
            position_deg=self._position_deg(nav, frame),
            home=home,
            home_local=self._home_local(frame, home),
            control=self.manager.last_output, target_speed_mps=self.manager.target_speed_mps,
            rudder_command_rad=self.rudder.command_rad, rudder_angle_max_rad=self.rudder.angle_max_rad,
            rudder_healthy=self.rudder.healthy,
            mission_seq=seq, mission_total=total, mission_state=state,
            link_bad_data=self.links.total_bad_data(),
            link_handler_errors=self.links.total_handler_errors(),
            # errors_count3/4: the position input's bad input and its valid -> stale transitions
            nav_bad_data=nav_stats.rejected + nav_stats.bad_data if nav_stats is not None else 0,
            nav_stale_events=nav_stats.stale_events if nav_stats is not None else 0,
            health=self.health() if self.health is not None else None,
            signing_rejected=self.links.total_signing_rejected() if self.signing.enabled else None)

    def _home_local(self, frame: LocalFrame | None, home: tuple[float, float, float] | None) -> tuple[float, float]:
        """_home_local(frame, home), kept while neither changes (a pymap3d call per view saved)."""
        cached = self._home_local_cache
        if cached is not None and cached[0] is frame and cached[1] == home:
            return cached[2]
        local = _home_local(frame, home)
        self._home_local_cache = (frame, home, local)
        return local

    def _position_deg(self, nav: NavState | None, frame: LocalFrame | None) -> tuple[float, float] | None:
        """(lat_deg, lon_deg) of nav: the nav source's received fix when it has it (the MAVLink
        source: `fix_of`, the same point without the inverse's iterations), else the frame's
        inverse; None without a position or a frame."""
        if nav is None or frame is None:
            return None
        fix_of = getattr(self.nav, "fix_of", None)
        fix = fix_of(nav) if fix_of is not None else None
        return fix if fix is not None else frame.to_geodetic(nav.north_m, nav.east_m)

    # -- small services ----------------------------------------------------------------------------
    def _drain_events(self) -> None:
        for kind, payload in self.manager.drain_events():
            if kind == "text":
                self.links.statustext(*payload)
            elif kind == "reached":
                self.links.broadcast(M.MAVLink_mission_item_reached_message(payload))
            elif kind == "param_set":       # a mode's own change (AUTO_HEAVY): as a PARAM_SET
                for name, value in payload:
                    self.param_protocol.set_and_echo(name, value)
        self.mission_protocol.send_current_if_changed(*self._mission_status())

    def _on_timesync(self, link: Link, msg: Any) -> None:
        if msg.tc1 == 0:           # a request: answer with our time [ns, control clock]
            self.links.send(link, M.MAVLink_timesync_message(int(self.boot_time_s() * 1e9), msg.ts1))

    def _on_setup_signing(self, link: Link, msg: Any) -> None:
        """SETUP_SIGNING is ignored: the key comes only from mavlink.signing.key_file."""
        self.signing.stats.setup_signing_ignored += 1
        log.warning("SETUP_SIGNING from %d/%d ignored (the key is mavlink.signing.key_file)",
                    msg.get_srcSystem(), msg.get_srcComponent())
        self.links.send(link, M.MAVLink_statustext_message(
            4, b"SETUP_SIGNING ignored: key file only"))

    def _on_ping(self, link: Link, msg: Any) -> None:
        if msg.target_system == 0:
            self.links.send(link, M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                         msg.get_srcComponent()))
