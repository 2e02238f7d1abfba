"""The autopilot as a MAVLink vehicle: ArduPilot Rover dialect for a boat (docs/mavlink.md).

Identity: MAV_TYPE_SURFACE_BOAT, MAV_AUTOPILOT_ARDUPILOTMEGA, component 1, MAVLink 2,
Rover mode numbers, home as mission item 0. Protocols served on every link: heartbeat
(1 Hz), commands (one COMMAND_ACK addressed to the sender per command, UNSUPPORTED
for unknown ones, retransmissions answered without re-executing), missions
(transactional upload with vehicle-side retry, download, clear, set-current, progress),
parameters, telemetry streams with SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM, and
a .tlog of all traffic.

Wire messages stop here: the core sees `ModeManager`, `MissionStore`, `ParamStore`.
Bad or unexpected input is counted in `LinkStats`, never raised. Two clocks come in:
`link_clock` (wall monotonic: heartbeats, retries, stream schedules, which a GCS
judges in real time) and `boot_time_s()` (the control clock: time_boot_ms, which in
SITL is simulator time).
"""
from __future__ import annotations

import logging
import math
import struct
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol

from autopilot.mavlink_wire import mavutil
from autopilot.mavlink_wire import dialect as mavlink2

from autopilot.clock import Clock
from autopilot.configio import ConfigError
from autopilot.geo import LocalFrame, valid_lat_lon
from autopilot.mission import (GLOBAL_FRAMES, MISSION_ACCEPTED, MISSION_DENIED,
                               MISSION_ERROR, MISSION_INVALID_SEQUENCE, MISSION_NO_SPACE,
                               MISSION_UNSUPPORTED, MissionItem, MissionStore, MissionUpload,
                               UploadStep, validate_item)
from autopilot.modes.base import (AUTO, GUIDED, HOLD, MANUAL, RTL, SEV_ERROR, SEV_INFO,
                                  SEV_WARNING, ManualInput, ModeContext)
from autopilot.modes.manager import ModeManager
from autopilot.params import PARAM_TYPE_REAL32, ParamStore
from autopilot.types import NavState
from autopilot.units import wrap_2pi, wrap_pi

log = logging.getLogger(__name__)
M = mavlink2

COMPONENT_ID = 1
FIRMWARE_VERSION = (0, 1, 0, 0)     # major, minor, patch, FIRMWARE_VERSION_TYPE (0 = DEV)
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
FORCE_ARM_MAGIC = (21196.0, 2989.0)
MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME = 9   # newer than this pymavlink's dialect

# Default telemetry rates [Hz] per message id (0 = only on request). Halve for a radio.
DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 4.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 4.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 2.0,
    M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: 2.0,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 2.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: 2.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 0.0,
}
# REQUEST_DATA_STREAM groups (ArduPilot SRn_ contents, restricted to what we produce).
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_MISSION_CURRENT,
                                        M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_RC_CHANNELS: (M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,),
    M.MAV_DATA_STREAM_EXTRA3: (M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_SYSTEM_TIME),
}

MODE_NAMES = {MANUAL: "MANUAL", HOLD: "HOLD", AUTO: "AUTO", RTL: "RTL", GUIDED: "GUIDED"}


@dataclass(frozen=True)
class MavlinkConfig:
    """YAML section `mavlink:`."""

    sysid: int = 1
    # pymavlink connection strings: udpout:HOST:PORT towards a GCS (it hears us first),
    # udpin:HOST:PORT to wait for GCSs, /dev/ttyUSB0,57600 (device,baud) for a radio.
    links: tuple[str, ...] = ("udpout:127.0.0.1:14550",)
    tlog: bool = True
    mission_item_timeout_s: float = 0.5   # re-request an upload item after this silence
    mission_max_retries: int = 5          # re-requests of one item before cancelling
    max_mission_items: int = 500          # including the home slot
    params_per_service: int = 20          # PARAM_VALUEs sent per service() while listing
    max_messages_per_service: int = 500   # per link, so a flood cannot starve the loop

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 254:
            raise ConfigError(f"mavlink.sysid={self.sysid}: expected 1..254")
        if not self.links:
            raise ConfigError("mavlink.links: at least one link")
        if self.mission_item_timeout_s <= 0.0 or self.mission_max_retries < 1:
            raise ConfigError("mavlink.mission_item_timeout_s > 0 and mission_max_retries >= 1")
        if not 2 <= self.max_mission_items <= 65535:
            raise ConfigError("mavlink.max_mission_items: expected 2..65535")


@dataclass
class LinkStats:
    """Counters per link (sent out in SYS_STATUS errors_count1..4 summed over links)."""

    rx: int = 0
    tx: int = 0
    bad_data: int = 0
    not_for_us: int = 0
    ignored: int = 0
    handler_errors: int = 0
    send_errors: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    gcs_heartbeats: int = 0


@dataclass
class Link:
    """One MAVLink connection with its own stream schedule."""

    index: int
    url: str
    conn: Any
    rates_hz: dict[int, float]
    stats: LinkStats = field(default_factory=LinkStats)
    next_due_s: dict[int, float] = field(default_factory=dict)
    param_queue: deque[int] = field(default_factory=deque)
    last_gcs_heartbeat_s: float | None = None


class RudderState(Protocol):
    """What telemetry needs from the rudder output (app.py provides it)."""

    command_rad: float                 # last demand sent to the servo
    feedback_rad: float | None         # servo's reported angle, None when unknown
    angle_max_rad: float
    healthy: bool


class NavProvider(Protocol):
    """The nav source as the vehicle sees it."""

    @property
    def frame(self) -> LocalFrame | None: ...

    def latest(self, now_s: float) -> NavState | None: ...


def _finite(v: float, default: float = 0.0) -> float:
    return v if isinstance(v, (int, float)) and math.isfinite(v) else default


def _as_int(v: float, default: int = 0) -> int:
    """Command params arrive as float, NaN when unused: never int() a NaN."""
    return int(round(v)) if isinstance(v, (int, float)) and math.isfinite(v) else default


def _text(s: Any) -> str:
    if isinstance(s, bytes):
        s = s.decode("ascii", "replace")
    return str(s).split("\x00", 1)[0]


class TlogWriter:
    """Append raw MAVLink packets with an 8-byte big-endian UNIX-microsecond stamp."""

    def __init__(self, path: Path, wall_time_s: Callable[[], float]) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._f = open(path, "ab")
        self._wall = wall_time_s
        self.errors = 0

    def write(self, buf: bytes) -> None:
        if self._f is None:
            return
        try:
            self._f.write(struct.pack(">Q", int(self._wall() * 1e6) & ~3) + buf)
        except (OSError, ValueError):
            self.errors += 1

    def flush(self) -> None:
        if self._f is not None:
            try:
                self._f.flush()
            except OSError:
                self.errors += 1

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


class MavlinkVehicle:
    """Serves the MAVLink protocols on all configured links.

    Args:
        cfg: the `mavlink:` section.
        manager: mode manager (armed state, mode table). ctx: the modes' shared context.
        mission: mission store. params: parameter store.
        nav: position source (for telemetry, arming and mode entry).
        rudder: rudder state for SERVO_OUTPUT_RAW / SYS_STATUS.
        link_clock: wall monotonic clock for timeouts and schedules.
        control_clock: the control clock (nav stamps; in SITL simulator time).
        boot_s: control-clock time at start (time_boot_ms = control time - boot_s).
        tlog_path: where to write the .tlog, or None.
        wall_time_s: UNIX time for .tlog stamps only.
        connect: connection factory (tests may pass their own).
    """

    def __init__(self, cfg: MavlinkConfig, manager: ModeManager, ctx: ModeContext,
                 mission: MissionStore, params: ParamStore, nav: NavProvider, rudder: RudderState,
                 link_clock: Clock, control_clock: Clock, boot_s: float = 0.0,
                 tlog_path: Path | None = None, wall_time_s: Callable[[], float] | None = None,
                 connect: Callable[[str, int], Any] | None = None) -> None:
        self.cfg = cfg
        self.manager = manager
        self.ctx = ctx
        self.mission = mission
        self.params = params
        self.nav = nav
        self.rudder = rudder
        self.clock = link_clock
        self.control_clock = control_clock
        self.boot_s = boot_s
        connect = connect or self._connect
        self.links: list[Link] = []
        for i, url in enumerate(cfg.links):
            self.links.append(Link(i, url, connect(url, cfg.sysid), dict(DEFAULT_RATES_HZ)))
        import time as _time   # wall time only for .tlog stamps (a report, not control)
        self.tlog = TlogWriter(tlog_path, wall_time_s or _time.time) if tlog_path else None
        self._upload: MissionUpload | None = None
        self._last_upload: tuple[tuple[int, int, int], int] | None = None  # sender, count
        self._ack_cache: dict[tuple[int, int, int, int], tuple[int, int]] = {}
        self._next_heartbeat_s = 0.0
        self._sent_current: tuple[int, int, int] | None = None
        self._closed = False
        self._commands: dict[int, Callable[[Link, Any, list[float], Any], int]] = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            M.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            M.MAV_CMD_MISSION_START: self._cmd_mission_start,
            M.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_current,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            M.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            M.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            M.MAV_CMD_DO_PAUSE_CONTINUE: self._cmd_pause_continue,
            M.MAV_CMD_DO_SET_HOME: self._cmd_set_home,
            M.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
        }
        self._handlers: dict[str, Callable[[Link, Any], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_CLEAR_ALL": self._on_mission_clear,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "MISSION_ACK": lambda link, msg: None,
            "PARAM_REQUEST_LIST": self._on_param_list,
            "PARAM_REQUEST_READ": self._on_param_read,
            "PARAM_SET": self._on_param_set,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "MANUAL_CONTROL": self._on_manual_control,
            "RC_CHANNELS_OVERRIDE": self._on_rc_override,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_position_target,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
        }

    # ------------------------------------------------------------------ transport
    @staticmethod
    def _connect(url: str, sysid: int) -> Any:
        try:
            kw: dict[str, Any] = {}
            if "," in url and not url.startswith(("udp", "tcp")):     # /dev/ttyX,57600
                url, baud = url.split(",", 1)
                kw["baud"] = int(baud)
            return mavutil.mavlink_connection(url, source_system=sysid, source_component=COMPONENT_ID,
                                              dialect="ardupilotmega", autoreconnect=True, **kw)
        except (OSError, ValueError) as err:
            raise ConfigError(f"mavlink link {url!r}: {err}") from err

    def _send(self, link: Link, msg: Any) -> None:
        try:
            link.conn.mav.send(msg)
            link.stats.tx += 1
        except (OSError, ValueError, struct.error) as err:
            link.stats.send_errors += 1
            log.debug("send on %s failed: %s", link.url, err)
            return
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())

    def _broadcast(self, msg: Any) -> None:
        for link in self.links:
            self._send(link, msg)

    @property
    def _mav(self) -> Any:
        return self.links[0].conn.mav

    def close(self) -> None:
        """Close all links and the .tlog (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for link in self.links:
            try:
                link.conn.close()
            except OSError:
                pass
        if self.tlog is not None:
            self.tlog.close()

    # ------------------------------------------------------------------ service loop
    def service(self) -> None:
        """Read every link (bounded), run timers, drain mode events, send due telemetry."""
        now = self.clock.now()
        for link in self.links:
            self._read(link, now)
        self._poll_upload(now)
        self._drain_events()
        self._stream_params()
        self._send_due(now)
        if self.tlog is not None:
            self.tlog.flush()

    def _read(self, link: Link, now: float) -> None:
        for _ in range(self.cfg.max_messages_per_service):
            try:
                msg = link.conn.recv_msg()
            except Exception as err:   # noqa: BLE001  (any parser/socket failure is counted)
                link.stats.bad_data += 1
                log.debug("recv on %s: %s", link.url, err)
                return
            if msg is None:
                return
            mtype = msg.get_type()
            if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN"):
                link.stats.bad_data += 1
                continue
            link.stats.rx += 1
            if self.tlog is not None:
                self.tlog.write(msg.get_msgbuf())
            if msg.get_srcSystem() == self.cfg.sysid and msg.get_srcComponent() == COMPONENT_ID:
                link.stats.ignored += 1          # our own echo (multicast, loops)
                continue
            if not self._for_us(msg):
                link.stats.not_for_us += 1
                continue
            handler = self._handlers.get(mtype)
            if handler is None:
                link.stats.ignored += 1
                continue
            try:
                handler(link, msg)
            except Exception:   # noqa: BLE001  (nothing a GCS sends may crash the vehicle)
                link.stats.handler_errors += 1
                log.exception("handling %s from %d/%d", mtype, msg.get_srcSystem(),
                              msg.get_srcComponent())

    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", None)
        if ts is None:
            ts = getattr(msg, "target", None)          # MANUAL_CONTROL
        if ts is not None and ts not in (0, self.cfg.sysid):
            return False
        tc = getattr(msg, "target_component", None)
        return tc is None or tc in (0, COMPONENT_ID)

    # ------------------------------------------------------------------ helpers
    def boot_time_s(self) -> float:
        return self.control_clock.now() - self.boot_s

    def _now_nav(self) -> NavState | None:
        return self.nav.latest(self.control_clock.now())

    def _time_boot_ms(self) -> int:
        return max(0, int(self.boot_time_s() * 1000.0)) & 0xFFFFFFFF

    def statustext(self, severity: int, text: str) -> None:
        """Broadcast a STATUSTEXT (at most 50 characters)."""
        self._broadcast(self._mav.statustext_encode(severity, text[:50].encode("ascii", "replace")))

    def _drain_events(self) -> None:
        while self.ctx.events:
            kind, payload = self.ctx.events.popleft()
            if kind == "text":
                self.statustext(*payload)
            elif kind == "reached":
                self._broadcast(self._mav.mission_item_reached_encode(payload))
        state = (self.mission.current_seq, self.mission.total, self._mission_state())
        if state != self._sent_current:
            self._send_mission_current()

    def _mission_state(self) -> int:
        if self.mission.total == 0:
            return M.MISSION_STATE_NO_MISSION
        if self.ctx.mission_complete:
            return M.MISSION_STATE_COMPLETE
        if self.manager.mode.number == AUTO:
            return M.MISSION_STATE_ACTIVE if self.manager.armed else M.MISSION_STATE_PAUSED
        return M.MISSION_STATE_NOT_STARTED if self.mission.current_seq <= 1 else M.MISSION_STATE_PAUSED

    def _send_mission_current(self, link: Link | None = None) -> None:
        total = self.mission.total if self.mission.total else 65535   # UINT16_MAX = no mission
        state = self._mission_state()
        mode = 1 if self.manager.mode.number == AUTO else 2
        msg = self._mav.mission_current_encode(self.mission.current_seq, total, state, mode)
        self._sent_current = (self.mission.current_seq, self.mission.total, state)
        if link is None:
            self._broadcast(msg)
        else:
            self._send(link, msg)

    # ------------------------------------------------------------------ telemetry
    def _send_due(self, now: float) -> None:
        if now >= self._next_heartbeat_s:
            self._next_heartbeat_s = now + 1.0
            self._broadcast(self._heartbeat())
        for link in self.links:
            for msg_id, rate in link.rates_hz.items():
                if rate <= 0.0:
                    continue
                due = link.next_due_s.get(msg_id, 0.0)
                if now < due:
                    continue
                link.next_due_s[msg_id] = max(due + 1.0 / rate, now) if due else now + 1.0 / rate
                for msg in self._produce(msg_id):
                    self._send(link, msg)

    def _heartbeat(self) -> Any:
        mode = self.manager.mode
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.manager.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if mode.number == MANUAL:
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if mode.autonomous:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
            if mode.number == AUTO:
                base |= M.MAV_MODE_FLAG_AUTO_ENABLED
        status = M.MAV_STATE_ACTIVE if self.manager.armed else M.MAV_STATE_STANDBY
        return self._mav.heartbeat_encode(M.MAV_TYPE_SURFACE_BOAT, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                          base, mode.number, status)

    def producible(self, msg_id: int) -> bool:
        return msg_id in DEFAULT_RATES_HZ or msg_id in (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                                        M.MAVLINK_MSG_ID_HEARTBEAT)

    def _produce(self, msg_id: int) -> list[Any]:
        """Messages for one stream id (may be empty: e.g. no position yet)."""
        mav = self._mav
        nav = self._now_nav()
        frame = self.nav.frame
        geo = frame.to_geodetic(nav.north_m, nav.east_m) if (nav and frame) else None
        t_ms = self._time_boot_ms()
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return [self._heartbeat()]
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [self._autopilot_version()]
        if msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
            return [self._sys_status(nav)]
        if msg_id == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if nav is None or geo is None:
                return []
            vn = nav.sog_mps * math.cos(nav.cog_rad)
            ve = nav.sog_mps * math.sin(nav.cog_rad)
            hdg = int(round(math.degrees(wrap_2pi(nav.heading_rad)) * 100.0)) % 36000
            return [mav.global_position_int_encode(t_ms, int(round(geo[0] * 1e7)), int(round(geo[1] * 1e7)),
                                                   0, 0, int(vn * 100), int(ve * 100), 0, hdg)]
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE:
            if nav is None:
                return []
            return [mav.attitude_encode(t_ms, 0.0, 0.0, wrap_pi(nav.heading_rad), 0.0, 0.0,
                                        _finite(nav.yaw_rate_rad_s or 0.0))]
        if msg_id == M.MAVLINK_MSG_ID_VFR_HUD:
            if nav is None:
                return []
            speed = nav.u_mps if nav.u_mps is not None else nav.sog_mps
            return [mav.vfr_hud_encode(speed, nav.sog_mps, int(math.degrees(wrap_2pi(nav.heading_rad))) % 360,
                                       0, 0.0, 0.0)]
        if msg_id == M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT:
            out = self.ctx.last_output
            if out is None or not (self.manager.armed and self.manager.mode.autonomous):
                return []
            speed_err = self.ctx.target_speed_mps - (nav.sog_mps if nav else 0.0)
            return [mav.nav_controller_output_encode(
                0.0, 0.0, int(round(math.degrees(wrap_pi(out.psi_d_rad)))),
                int(round(math.degrees(wrap_pi(out.target_bearing_rad)))),
                int(min(max(out.wp_dist_m, 0.0), 65535.0)), 0.0, speed_err, out.cross_track_m)]
        if msg_id == M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            r = self.rudder
            frac = r.command_rad / r.angle_max_rad if r.angle_max_rad > 0 else 0.0
            pwm = int(round(1500 + 500 * max(-1.0, min(1.0, frac))))
            return [mav.servo_output_raw_encode((t_ms * 1000) & 0xFFFFFFFF, 0, pwm, 0, 0, 0, 0, 0, 0, 0)]
        if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
            return self._home_position()
        if msg_id == M.MAVLINK_MSG_ID_MISSION_CURRENT:
            total = self.mission.total if self.mission.total else 65535
            return [mav.mission_current_encode(self.mission.current_seq, total, self._mission_state(),
                                               1 if self.manager.mode.number == AUTO else 2)]
        if msg_id == M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            out = self.ctx.last_output
            if out is None:
                return []
            return [mav.named_value_float_encode(t_ms, b"psi_d_deg", math.degrees(out.psi_d_rad)),
                    mav.named_value_float_encode(t_ms, b"r_hat_dps", math.degrees(out.r_hat_rad_s)),
                    mav.named_value_float_encode(t_ms, b"f_hat_dps2", math.degrees(out.f_hat_rad_s2))]
        if msg_id == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            return [mav.system_time_encode(0, t_ms)]
        return []

    def _autopilot_version(self) -> Any:
        major, minor, patch, kind = FIRMWARE_VERSION
        sw = (major << 24) | (minor << 16) | (patch << 8) | kind
        return self._mav.autopilot_version_encode(CAPABILITIES, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                  0, 0, self.cfg.sysid)

    def _sys_status(self, nav: NavState | None) -> Any:
        gps, yaw, xy, motors = 0x20, 0x1000, 0x4000, 0x8000
        present = gps | yaw | xy | motors
        enabled = present if self.manager.armed else gps | yaw | motors
        health = 0
        if nav is not None:
            health |= gps | yaw | xy
        if self.rudder.healthy:
            health |= motors
        bad = sum(link.stats.bad_data for link in self.links)
        errs = sum(link.stats.handler_errors for link in self.links)
        # errors_count3/4: the position input's bad input and its valid -> stale transitions
        # (NavStats of the MAVLink or NMEA source), so a bad nav link shows as a number.
        nav_stats = getattr(self.nav, "stats", None)
        nav_bad = nav_stats.rejected + nav_stats.bad_data if nav_stats is not None else 0
        nav_stale = nav_stats.stale_events if nav_stats is not None else 0
        return self._mav.sys_status_encode(present, enabled, health, 0, 65535, -1, -1, 0, 0,
                                           min(bad, 65535), min(errs, 65535),
                                           min(nav_bad, 65535), min(nav_stale, 65535))

    def _home_position(self) -> list[Any]:
        home = self.mission.home
        if home is None:
            return []
        lat, lon, alt = home
        x = y = 0.0
        if self.nav.frame is not None:
            x, y = self.nav.frame.to_local(lat, lon)
        return [self._mav.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                               int(alt * 1000), x, y, 0.0, [1.0, 0.0, 0.0, 0.0],
                                               0.0, 0.0, 0.0)]

    # ------------------------------------------------------------------ small messages
    def _on_heartbeat(self, link: Link, msg: Any) -> None:
        if msg.type == M.MAV_TYPE_GCS:
            link.stats.gcs_heartbeats += 1
            link.last_gcs_heartbeat_s = self.clock.now()

    def last_gcs_heartbeat_s(self) -> float | None:
        """Newest GCS heartbeat over all links (for the GCS-loss failsafe)."""
        seen = [link.last_gcs_heartbeat_s for link in self.links if link.last_gcs_heartbeat_s is not None]
        return max(seen) if seen else None

    def _on_timesync(self, link: Link, msg: Any) -> None:
        if msg.tc1 == 0:
            self._send(link, self._mav.timesync_encode(int(self.boot_time_s() * 1e9), msg.ts1))

    def _on_ping(self, link: Link, msg: Any) -> None:
        if msg.target_system == 0:
            self._send(link, self._mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                   msg.get_srcComponent()))

    def _on_manual_control(self, link: Link, msg: Any) -> None:
        if -1000 <= msg.y <= 1000:
            self.ctx.manual = ManualInput(msg.y / 1000.0, self.control_clock.now())
        else:
            link.stats.ignored += 1

    def _on_rc_override(self, link: Link, msg: Any) -> None:
        pwm = msg.chan1_raw
        if pwm in (0, 65535) or not 800 <= pwm <= 2200:      # 0 / UINT16_MAX: "no change"
            return
        self.ctx.manual = ManualInput((pwm - 1500) / 500.0, self.control_clock.now())

    def _on_position_target(self, link: Link, msg: Any) -> None:
        if self.manager.mode.number != GUIDED:
            return
        if msg.type_mask & 0b11:                      # x/y ignored: not a position target
            return
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        self._guided_goto(lat, lon)

    def _guided_goto(self, lat: float, lon: float) -> bool:
        if not valid_lat_lon(lat, lon):
            return False
        nav = self._now_nav()
        self.ctx.guided_target = (lat, lon)
        mode = self.manager.mode
        if mode.number == GUIDED and nav is not None and hasattr(mode, "set_target"):
            mode.set_target(nav, lat, lon)
        return True

    def _on_request_data_stream(self, link: Link, msg: Any) -> None:
        ids = (tuple(i for group in STREAM_GROUPS.values() for i in group)
               if msg.req_stream_id == M.MAV_DATA_STREAM_ALL else STREAM_GROUPS.get(msg.req_stream_id, ()))
        rate = float(msg.req_message_rate) if msg.start_stop else 0.0
        for i in ids:
            link.rates_hz[i] = rate
            link.next_due_s.pop(i, None)

    # ------------------------------------------------------------------ commands
    def _ack(self, link: Link, msg: Any, command: int, result: int, param2: int = 0) -> None:
        self._send(link, self._mav.command_ack_encode(command, result, 0, param2,
                                                      msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_command_long(self, link: Link, msg: Any) -> None:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self._run_command(link, msg, msg.command, params, msg.confirmation, None)

    def _on_command_int(self, link: Link, msg: Any) -> None:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
        self._run_command(link, msg, msg.command, params, 0, msg)

    def _run_command(self, link: Link, msg: Any, command: int, params: list[float],
                     confirmation: int, int_msg: Any) -> None:
        link.stats.commands += 1
        key = (link.index, msg.get_srcSystem(), msg.get_srcComponent(), command)
        if confirmation > 0 and key in self._ack_cache:
            result, p2 = self._ack_cache[key]          # a retransmission: answer, do not redo
            self._ack(link, msg, command, result, p2)
            return
        handler = self._commands.get(command)
        after: Callable[[], None] | None = None
        if handler is None:
            link.stats.commands_unsupported += 1
            result = M.MAV_RESULT_UNSUPPORTED
        else:
            try:
                out = handler(link, msg, params, int_msg)
            except Exception:   # noqa: BLE001
                link.stats.handler_errors += 1
                log.exception("command %d", command)
                out = M.MAV_RESULT_FAILED
            if isinstance(out, tuple):
                result, after = out
            else:
                result = out
        self._ack_cache[key] = (result, 0)
        self._ack(link, msg, command, result)
        if after is not None:
            after()                                    # messages that must follow the ACK

    def _mode_change(self, number: int) -> int:
        ok, why = self.manager.set_mode(number, self._now_nav())
        if not ok:
            self.statustext(SEV_WARNING, why or f"mode {number} refused")
            return M.MAV_RESULT_DENIED if number in self.manager.table else M.MAV_RESULT_UNSUPPORTED
        return M.MAV_RESULT_ACCEPTED

    def _cmd_arm(self, link: Link, msg: Any, p: list[float], _i: Any) -> int:
        action = _as_int(p[0], -1)          # NaN (unused) must not read as 0 = disarm
        if action == 1:
            force = _finite(p[1]) in FORCE_ARM_MAGIC
            ok, why = self.manager.arm(self._now_nav(), force=force)
            if not ok:
                self.statustext(SEV_ERROR, f"PreArm: {why}")
                return M.MAV_RESULT_DENIED
            self.statustext(SEV_INFO, "Armed")
            return M.MAV_RESULT_ACCEPTED
        if action == 0:
            self.manager.disarm()
            self.statustext(SEV_INFO, "Disarmed")
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_DENIED

    def _cmd_set_mode(self, link: Link, msg: Any, p: list[float], _i: Any) -> int:
        if not _as_int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED
        return self._mode_change(_as_int(p[1], -1))

    def _on_set_mode(self, link: Link, msg: Any) -> None:
        """Deprecated SET_MODE message: ArduPilot answers it with COMMAND_ACK(command=11)."""
        if not msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = M.MAV_RESULT_DENIED
        else:
            result = self._mode_change(int(msg.custom_mode))
        self._ack(link, msg, M.MAVLINK_MSG_ID_SET_MODE, result)

    def _cmd_mission_start(self, link: Link, msg: Any, p: list[float], _i: Any) -> int:
        first = _as_int(p[0])
        if first > 0 and not self.mission.set_current(first):
            return M.MAV_RESULT_DENIED
        if self.manager.mode.number == AUTO:
            return M.MAV_RESULT_ACCEPTED            # already flying the mission
        return self._mode_change(AUTO)

    def _cmd_set_current(self, link: Link, msg: Any, p: list[float], _i: Any) -> Any:
        seq = _as_int(p[0], -1)
        if seq != -1 and not self._set_current(seq):
            return M.MAV_RESULT_DENIED
        return M.MAV_RESULT_ACCEPTED, self._send_mission_current

    def _set_current(self, seq: int) -> bool:
        if not self.mission.set_current(seq):
            self.statustext(SEV_WARNING, f"Mission item {seq} does not exist")
            return False
        self.ctx.mission_complete = False
        if self.manager.mode.number == AUTO:
            self.manager.set_mode(AUTO, self._now_nav())   # re-plan from the new item
        return True

    def _cmd_request_message(self, link: Link, msg: Any, p: list[float], _i: Any) -> Any:
        msg_id = _as_int(p[0], -1)
        if not self.producible(msg_id):
            return M.MAV_RESULT_UNSUPPORTED
        out = self._produce(msg_id)
        if not out:
            return M.MAV_RESULT_FAILED              # e.g. HOME_POSITION before home is known
        return M.MAV_RESULT_ACCEPTED, lambda: [self._send(link, m) for m in out]

    def _cmd_capabilities(self, link: Link, msg: Any, p: list[float], _i: Any) -> Any:
        return M.MAV_RESULT_ACCEPTED, lambda: self._send(link, self._autopilot_version())

    def _cmd_get_home(self, link: Link, msg: Any, p: list[float], _i: Any) -> Any:
        out = self._home_position()
        if not out:
            return M.MAV_RESULT_FAILED
        return M.MAV_RESULT_ACCEPTED, lambda: self._send(link, out[0])

    def _cmd_set_interval(self, link: Link, msg: Any, p: list[float], _i: Any) -> int:
        msg_id, interval_us = _as_int(p[0], -1), _finite(p[1], 0.0)
        if msg_id not in DEFAULT_RATES_HZ:
            return M.MAV_RESULT_UNSUPPORTED
        if interval_us < 0:
            rate = 0.0
        elif interval_us == 0:
            rate = DEFAULT_RATES_HZ[msg_id]
        else:
            rate = min(1e6 / interval_us, 50.0)
        link.rates_hz[msg_id] = rate
        link.next_due_s.pop(msg_id, None)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_get_interval(self, link: Link, msg: Any, p: list[float], _i: Any) -> Any:
        msg_id = _as_int(p[0], -1)
        if msg_id not in DEFAULT_RATES_HZ:
            return M.MAV_RESULT_UNSUPPORTED
        rate = link.rates_hz.get(msg_id, 0.0)
        interval = int(1e6 / rate) if rate > 0 else -1
        return M.MAV_RESULT_ACCEPTED, lambda: self._send(link, self._mav.message_interval_encode(msg_id, interval))

    def _cmd_rtl(self, link: Link, msg: Any, p: list[float], _i: Any) -> int:
        return self._mode_change(RTL)

    def _cmd_reposition(self, link: Link, msg: Any, p: list[float], int_msg: Any) -> int:
        if int_msg is not None:
            if int_msg.frame not in GLOBAL_FRAMES:
                return MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME
            lat, lon = int_msg.x * 1e-7, int_msg.y * 1e-7
        else:
            lat, lon = _finite(p[4], math.nan), _finite(p[5], math.nan)
        if not valid_lat_lon(lat, lon):
            return M.MAV_RESULT_DENIED
        if self.manager.mode.number != GUIDED:
            if not _as_int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                return M.MAV_RESULT_DENIED
            self.ctx.guided_target = (lat, lon)
            return self._mode_change(GUIDED)
        self._guided_goto(lat, lon)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_pause_continue(self, link: Link, msg: Any, p: list[float], _i: Any) -> int:
        return self._mode_change(AUTO if _as_int(p[0]) == 1 else HOLD)

    def _cmd_set_home(self, link: Link, msg: Any, p: list[float], int_msg: Any) -> Any:
        if _as_int(p[0]) == 1:
            nav = self._now_nav()
            if nav is None or self.nav.frame is None:
                return M.MAV_RESULT_FAILED
            lat, lon = self.nav.frame.to_geodetic(nav.north_m, nav.east_m)
            alt = 0.0
        elif int_msg is not None:
            lat, lon, alt = int_msg.x * 1e-7, int_msg.y * 1e-7, _finite(int_msg.z)
        else:
            lat, lon, alt = _finite(p[4], math.nan), _finite(p[5], math.nan), _finite(p[6])
        if not valid_lat_lon(lat, lon):
            return M.MAV_RESULT_DENIED
        self.mission.set_home(lat, lon, alt)
        return M.MAV_RESULT_ACCEPTED, lambda: [self._broadcast(m) for m in self._home_position()]

    def _cmd_change_speed(self, link: Link, msg: Any, p: list[float], _i: Any) -> int:
        speed = _finite(p[1], -1.0)
        if speed == -2.0:
            self.ctx.target_speed_mps = self.ctx.config.cruise_speed_mps
        elif speed > 0.0:
            self.ctx.target_speed_mps = speed
        elif speed != -1.0:
            return M.MAV_RESULT_DENIED
        return M.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ missions
    @staticmethod
    def _sender(link: Link, msg: Any) -> tuple[int, int, int]:
        return (link.index, msg.get_srcSystem(), msg.get_srcComponent())

    def _mission_ack(self, link: Link, msg: Any, result: int, mission_type: int = 0) -> None:
        self._send(link, self._mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                      result, mission_type))

    def _upload_link(self) -> Link | None:
        if self._upload is None:
            return None
        return self.links[self._upload.sender[0]]

    def _request_item(self, seq: int) -> None:
        up = self._upload
        link = self._upload_link()
        if up is None or link is None:
            return
        _, sysid, compid = up.sender
        self._send(link, self._mav.mission_request_int_encode(sysid, compid, seq, 0))

    def _apply_step(self, step: UploadStep) -> None:
        up = self._upload
        link = self._upload_link()
        if up is None or link is None:
            return
        if step.request_seq is not None:
            self._request_item(step.request_seq)
        if step.ack is None:
            return
        _, sysid, compid = up.sender
        self._upload = None
        if step.ack == MISSION_ACCEPTED and step.items is not None:
            self._commit(step.items)
            self._last_upload = (up.sender, up.count)
            self.mission.stats.uploads_completed += 1
        else:
            self.mission.stats.uploads_failed += 1
            self.statustext(SEV_WARNING, f"Mission upload failed ({step.ack}); old mission kept")
        self._send(link, self._mav.mission_ack_encode(sysid, compid, step.ack, 0))
        if step.ack == MISSION_ACCEPTED:
            self._send_mission_current()

    def _commit(self, items: tuple[MissionItem, ...]) -> None:
        self.mission.replace(items)
        self.ctx.mission_complete = False
        skipped = [i for i, it in enumerate(items) if i > 0 and it.command not in
                   (16, 20, 178)]
        self.statustext(SEV_INFO, f"Mission received: {max(len(items) - 1, 0)} items")
        if skipped:
            self.statustext(SEV_WARNING, f"Items {skipped[:8]} unsupported: will be skipped"[:50])
        if self.manager.mode.number == AUTO:
            ok, _why = self.manager.set_mode(AUTO, self._now_nav())   # restart on the new mission
            if not ok:
                self.manager.set_mode(HOLD, self._now_nav())

    def _poll_upload(self, now: float) -> None:
        if self._upload is None:
            return
        step = self._upload.poll(now)
        if step is not None:
            self._apply_step(step)

    def _on_mission_count(self, link: Link, msg: Any) -> None:
        mtype = getattr(msg, "mission_type", 0)
        if mtype != M.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(link, msg, MISSION_UNSUPPORTED, mtype)
            return
        sender = self._sender(link, msg)
        if self._upload is not None and self._upload.sender != sender:
            self._mission_ack(link, msg, MISSION_DENIED)
            return
        if msg.count == 0:
            self._upload = None
            self._commit(())
            self._mission_ack(link, msg, MISSION_ACCEPTED)
            self._send_mission_current()
            return
        if msg.count > self.cfg.max_mission_items:
            self._upload = None
            self._mission_ack(link, msg, MISSION_NO_SPACE)
            return
        self._upload = MissionUpload(sender, msg.count, self.clock.now(),
                                     self.cfg.mission_item_timeout_s, self.cfg.mission_max_retries)
        self._apply_step(self._upload.first_step())

    @staticmethod
    def _item_from(msg: Any) -> MissionItem:
        if msg.get_type() == "MISSION_ITEM":             # legacy float lat/lon
            scale = msg.frame in GLOBAL_FRAMES
            x = int(round(msg.x * 1e7)) if scale else int(msg.x)
            y = int(round(msg.y * 1e7)) if scale else int(msg.y)
        else:
            x, y = int(msg.x), int(msg.y)
        return MissionItem(int(msg.command), int(msg.frame), float(msg.param1), float(msg.param2),
                           float(msg.param3), float(msg.param4), x, y, float(msg.z),
                           int(msg.autocontinue))

    def _on_mission_item(self, link: Link, msg: Any) -> None:
        mtype = getattr(msg, "mission_type", 0)
        sender = self._sender(link, msg)
        if self._upload is None:
            if msg.current == 2:                          # ArduPilot/QGC "go to here"
                item = self._item_from(msg)
                ok = self._guided_here(item)
                self._mission_ack(link, msg, MISSION_ACCEPTED if ok else MISSION_ERROR, mtype)
            elif msg.current == 3:                        # altitude change: nothing for a boat
                self._mission_ack(link, msg, MISSION_ACCEPTED, mtype)
            elif self._last_upload == (sender, msg.seq + 1):
                self._mission_ack(link, msg, MISSION_ACCEPTED, mtype)   # our final ACK was lost
            else:
                link.stats.ignored += 1
            return
        if sender != self._upload.sender:
            self._mission_ack(link, msg, MISSION_DENIED, mtype)
            return
        if mtype != M.MAV_MISSION_TYPE_MISSION:
            link.stats.ignored += 1
            return
        self._apply_step(self._upload.on_item(msg.seq, self._item_from(msg), self.clock.now()))

    def _guided_here(self, item: MissionItem) -> bool:
        if not item.is_global or validate_item(1, item) != MISSION_ACCEPTED:
            return False
        if self.manager.mode.number != GUIDED:
            self.ctx.guided_target = (item.lat_deg, item.lon_deg)
            return self._mode_change(GUIDED) == M.MAV_RESULT_ACCEPTED
        return self._guided_goto(item.lat_deg, item.lon_deg)

    def _on_mission_request_list(self, link: Link, msg: Any) -> None:
        mtype = getattr(msg, "mission_type", 0)
        if mtype != M.MAV_MISSION_TYPE_MISSION:
            count = 0                                     # no fence / rally stored
        else:
            if self._upload is not None:
                self._mission_ack(link, msg, MISSION_DENIED, mtype)
                return
            count = self.mission.count
        self._send(link, self._mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                        count, mtype))

    def _on_mission_request(self, link: Link, msg: Any) -> None:
        mtype = getattr(msg, "mission_type", 0)
        item = self.mission.item_for_download(msg.seq) if mtype == M.MAV_MISSION_TYPE_MISSION else None
        if item is None:
            self._mission_ack(link, msg, MISSION_INVALID_SEQUENCE, mtype)
            return
        current = 1 if msg.seq == self.mission.current_seq else 0
        self._send(link, self._mav.mission_item_int_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), msg.seq, item.frame, item.command, current,
            item.autocontinue, item.param1, item.param2, item.param3, item.param4, item.x, item.y,
            item.z, mtype))

    def _on_mission_clear(self, link: Link, msg: Any) -> None:
        mtype = getattr(msg, "mission_type", 0)
        if mtype in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL):
            self._upload = None
            if self.manager.mode.number == AUTO:
                self.manager.set_mode(HOLD, self._now_nav())
            self.mission.clear()
            self.ctx.mission_complete = False
            self._send_mission_current()
        self._mission_ack(link, msg, MISSION_ACCEPTED, mtype)

    def _on_mission_set_current(self, link: Link, msg: Any) -> None:
        if self._set_current(msg.seq):
            self._send_mission_current()

    # ------------------------------------------------------------------ parameters
    def _param_value(self, index: int) -> Any:
        spec = self.params.specs[index]
        return self._mav.param_value_encode(spec.name.encode("ascii"), self.params.value(index),
                                            spec.param_type, self.params.count, index)

    def _on_param_list(self, link: Link, msg: Any) -> None:
        link.param_queue = deque(range(self.params.count))

    def _stream_params(self) -> None:
        for link in self.links:
            for _ in range(min(self.cfg.params_per_service, len(link.param_queue))):
                self._send(link, self._param_value(link.param_queue.popleft()))

    def _on_param_read(self, link: Link, msg: Any) -> None:
        if msg.param_index >= 0:
            index = msg.param_index if msg.param_index < self.params.count else None
        else:
            index = self.params.index_of(_text(msg.param_id))
        if index is None:
            self.statustext(SEV_WARNING, f"Unknown parameter {_text(msg.param_id)}"[:50])
            return
        self._send(link, self._param_value(index))

    def _on_param_set(self, link: Link, msg: Any) -> None:
        name = _text(msg.param_id)
        index, ok = self.params.set(name, float(msg.param_value))
        if index is None:
            self.statustext(SEV_WARNING, f"Unknown parameter {name}"[:50])
            return
        if not ok:
            self.statustext(SEV_WARNING, f"{name}: value refused"[:50])
        self._broadcast(self._param_value(index))


__all__ = ["MavlinkConfig", "MavlinkVehicle", "LinkStats", "TlogWriter", "CAPABILITIES",
           "DEFAULT_RATES_HZ", "PARAM_TYPE_REAL32"]
