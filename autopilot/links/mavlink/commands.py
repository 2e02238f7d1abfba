"""The command micro-service: COMMAND_LONG / COMMAND_INT through one table, and SET_MODE.

Every command gets exactly one COMMAND_ACK addressed to its sender; a retransmission
(confirmation > 0) gets the cached result without running again; a command not in
`COMMANDS` is answered UNSUPPORTED. A handler returns a MAV_RESULT, or a MAV_RESULT and
a function that sends what must follow the ACK (e.g. the requested message).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Union

from autopilot.geo import valid_lat_lon
from autopilot.links.mavlink.link import Handler, Link, LinkSet
from autopilot.mavlink_wire import dialect as M
from autopilot.mission import GLOBAL_FRAMES
from autopilot.modes.base import AUTO, GUIDED, HOLD, RTL

if TYPE_CHECKING:
    from autopilot.links.mavlink.vehicle import MavlinkVehicle

log = logging.getLogger(__name__)

FORCE_ARM_MAGIC = (21196.0, 2989.0)            # ARM_DISARM param2 that skips the checks
MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME = 9   # newer than this pymavlink's dialect
SPEED_NO_CHANGE, SPEED_DEFAULT = -1.0, -2.0    # DO_CHANGE_SPEED param2 special values


@dataclass(frozen=True)
class Command:
    """One received command, COMMAND_LONG or COMMAND_INT, in one shape."""

    link: Link
    msg: Any                       # the COMMAND_LONG / COMMAND_INT message
    params: tuple[float, ...]      # param1..7; for COMMAND_INT x, y as float, z as param7
    int_msg: Any = None            # the COMMAND_INT (frame, degE7 x/y), None for COMMAND_LONG


Outcome = Union[int, tuple[int, Callable[[], None]]]
CommandHandler = Callable[["MavlinkVehicle", Command], Outcome]


def _finite(v: float, default: float = 0.0) -> float:
    return v if isinstance(v, (int, float)) and math.isfinite(v) else default


def _as_int(v: float, default: int = 0) -> int:
    """Command params arrive as float, NaN when unused: never int() a NaN."""
    return int(round(v)) if isinstance(v, (int, float)) and math.isfinite(v) else default


def _within_frame(v: MavlinkVehicle, lat_deg: float, lon_deg: float) -> bool:
    """False for a point beyond the local frame's range (it would be refused there: geo.py);
    True while there is no frame yet (the first fix decides)."""
    frame = v.nav.frame
    if frame is None:
        return True
    if frame.distance_m(lat_deg, lon_deg) <= frame.max_range_m:
        return True
    log.warning("point (%.5f, %.5f) refused: beyond the local frame's %.0f km", lat_deg, lon_deg,
                frame.max_range_m / 1000.0)
    return False


def _position(c: Command) -> tuple[float, float]:
    """lat, lon [deg] of a positional command (COMMAND_INT: degE7 in a global frame)."""
    if c.int_msg is not None:
        return c.int_msg.x * 1e-7, c.int_msg.y * 1e-7
    return _finite(c.params[4], math.nan), _finite(c.params[5], math.nan)


# -- the handlers (v: the vehicle with its services; c: the command) ---------------------------
def arm_disarm(v: MavlinkVehicle, c: Command) -> Outcome:
    action = _as_int(c.params[0], -1)          # NaN (unused) must not read as 0 = disarm
    if action == 1:
        return v.modes.arm(force=_finite(c.params[1]) in FORCE_ARM_MAGIC)
    if action == 0:
        return v.modes.disarm()
    return M.MAV_RESULT_DENIED


def do_set_mode(v: MavlinkVehicle, c: Command) -> Outcome:
    if not _as_int(c.params[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return M.MAV_RESULT_DENIED
    return v.modes.change_mode(_as_int(c.params[1], -1))


def mission_start(v: MavlinkVehicle, c: Command) -> Outcome:
    first = _as_int(c.params[0])
    if first > 0 and not v.mission.set_current(first):
        return M.MAV_RESULT_DENIED
    if v.modes.mode_number == AUTO:
        return M.MAV_RESULT_ACCEPTED            # already flying the mission
    return v.modes.change_mode(AUTO)


def do_set_mission_current(v: MavlinkVehicle, c: Command) -> Outcome:
    seq = _as_int(c.params[0], -1)
    if seq != -1 and not v.mission_protocol.set_current(seq):
        return M.MAV_RESULT_DENIED
    return M.MAV_RESULT_ACCEPTED, v.mission_protocol.send_current


def request_message(v: MavlinkVehicle, c: Command) -> Outcome:
    msg_id = _as_int(c.params[0], -1)
    if not v.telemetry.producible(msg_id):
        return M.MAV_RESULT_UNSUPPORTED
    out = v.telemetry.produce(msg_id)
    if not out:
        return M.MAV_RESULT_FAILED              # e.g. HOME_POSITION before home is known
    return M.MAV_RESULT_ACCEPTED, lambda: [v.links.send(c.link, m) for m in out]


def set_message_interval(v: MavlinkVehicle, c: Command) -> Outcome:
    ok = v.telemetry.set_interval(c.link, _as_int(c.params[0], -1), _finite(c.params[1], 0.0))
    return M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_UNSUPPORTED


def get_message_interval(v: MavlinkVehicle, c: Command) -> Outcome:
    msg_id = _as_int(c.params[0], -1)
    interval = v.telemetry.interval_us(c.link, msg_id)
    if interval is None:
        return M.MAV_RESULT_UNSUPPORTED
    return M.MAV_RESULT_ACCEPTED, lambda: v.links.send(c.link, M.MAVLink_message_interval_message(msg_id, interval))


def _send_produced(v: MavlinkVehicle, c: Command, msg_id: int) -> Outcome:
    out = v.telemetry.produce(msg_id)
    if not out:
        return M.MAV_RESULT_FAILED
    return M.MAV_RESULT_ACCEPTED, lambda: v.links.send(c.link, out[0])


def request_autopilot_capabilities(v: MavlinkVehicle, c: Command) -> Outcome:
    return _send_produced(v, c, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)


def get_home_position(v: MavlinkVehicle, c: Command) -> Outcome:
    return _send_produced(v, c, M.MAVLINK_MSG_ID_HOME_POSITION)


def return_to_launch(v: MavlinkVehicle, c: Command) -> Outcome:
    return v.modes.change_mode(RTL)


def do_reposition(v: MavlinkVehicle, c: Command) -> Outcome:
    """GUIDED go-to; outside GUIDED only with the change-mode flag (param2)."""
    if c.int_msg is not None and c.int_msg.frame not in GLOBAL_FRAMES:
        return MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME
    pos = _position(c)
    if not valid_lat_lon(*pos) or not _within_frame(v, *pos):
        return M.MAV_RESULT_DENIED
    if v.modes.mode_number != GUIDED and not _as_int(c.params[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
        return M.MAV_RESULT_DENIED
    return v.modes.go_to(*pos)


def do_pause_continue(v: MavlinkVehicle, c: Command) -> Outcome:
    return v.modes.change_mode(AUTO if _as_int(c.params[0]) == 1 else HOLD)


def do_set_home(v: MavlinkVehicle, c: Command) -> Outcome:
    """Home here (param1 = 1) or at the given point; HOME_POSITION to all links follows."""
    if _as_int(c.params[0]) == 1:
        nav = v.now_nav()
        frame = v.nav.frame
        if nav is None or frame is None:
            return M.MAV_RESULT_FAILED
        lat, lon = frame.to_geodetic(nav.north_m, nav.east_m)
        alt = 0.0
    elif c.int_msg is not None:
        lat, lon, alt = c.int_msg.x * 1e-7, c.int_msg.y * 1e-7, _finite(c.int_msg.z)
    else:
        lat, lon, alt = _finite(c.params[4], math.nan), _finite(c.params[5], math.nan), _finite(c.params[6])
    if not valid_lat_lon(lat, lon) or not _within_frame(v, lat, lon):
        return M.MAV_RESULT_DENIED
    v.mission.set_home(lat, lon, alt)
    return M.MAV_RESULT_ACCEPTED, lambda: [v.links.broadcast(m) for m in
                                           v.telemetry.produce(M.MAVLINK_MSG_ID_HOME_POSITION)]


def do_change_speed(v: MavlinkVehicle, c: Command) -> Outcome:
    """Target speed [m/s] in param2; -1 = no change, -2 = back to the cruise speed."""
    speed = _finite(c.params[1], SPEED_NO_CHANGE)
    if speed == SPEED_DEFAULT:
        v.modes.set_target_speed(None)
    elif speed > 0.0:
        v.modes.set_target_speed(speed)
    elif speed != SPEED_NO_CHANGE:
        return M.MAV_RESULT_DENIED
    return M.MAV_RESULT_ACCEPTED


COMMANDS: dict[int, CommandHandler] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: arm_disarm,
    M.MAV_CMD_DO_SET_MODE: do_set_mode,
    M.MAV_CMD_MISSION_START: mission_start,
    M.MAV_CMD_DO_SET_MISSION_CURRENT: do_set_mission_current,
    M.MAV_CMD_REQUEST_MESSAGE: request_message,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: set_message_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: get_message_interval,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: request_autopilot_capabilities,
    M.MAV_CMD_GET_HOME_POSITION: get_home_position,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: return_to_launch,
    M.MAV_CMD_DO_REPOSITION: do_reposition,
    M.MAV_CMD_DO_PAUSE_CONTINUE: do_pause_continue,
    M.MAV_CMD_DO_SET_HOME: do_set_home,
    M.MAV_CMD_DO_CHANGE_SPEED: do_change_speed,
}


class CommandService:
    """Receives commands on every link, runs them from `COMMANDS`, answers each once.

    Args:
        vehicle: what the handlers act on (its services and stores).
        links: the link set (for the ACKs).
    """

    def __init__(self, vehicle: MavlinkVehicle, links: LinkSet) -> None:
        self._vehicle = vehicle
        self._links = links
        self._ack_cache: dict[tuple[int, int, int, int], int] = {}   # (link, sys, comp, cmd) -> result

    def handlers(self) -> dict[int, Handler]:
        return {M.MAVLINK_MSG_ID_COMMAND_LONG: self.on_command_long,
                M.MAVLINK_MSG_ID_COMMAND_INT: self.on_command_int,
                M.MAVLINK_MSG_ID_SET_MODE: self.on_set_mode}

    def _ack(self, link: Link, msg: Any, command: int, result: int) -> None:
        self._links.send(link, M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                             msg.get_srcComponent()))

    def on_command_long(self, link: Link, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._run(Command(link, msg, params), msg.command, msg.confirmation)

    def on_command_int(self, link: Link, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._run(Command(link, msg, params, msg), msg.command, 0)

    def on_set_mode(self, link: Link, msg: Any) -> None:
        """Deprecated SET_MODE message: ArduPilot answers it with COMMAND_ACK(command=11)."""
        if not msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = M.MAV_RESULT_DENIED
        else:
            result = self._vehicle.modes.change_mode(int(msg.custom_mode))
        self._ack(link, msg, M.MAVLINK_MSG_ID_SET_MODE, result)

    def _run(self, c: Command, command: int, confirmation: int) -> None:
        link, msg = c.link, c.msg
        link.stats.commands += 1
        key = (link.index, msg.get_srcSystem(), msg.get_srcComponent(), command)
        if confirmation > 0 and key in self._ack_cache:
            self._ack(link, msg, command, self._ack_cache[key])   # a retransmission: answer, do not redo
            return
        handler = COMMANDS.get(command)
        after: Callable[[], None] | None = None
        if handler is None:
            link.stats.commands_unsupported += 1
            result = M.MAV_RESULT_UNSUPPORTED
        else:
            try:
                out = handler(self._vehicle, c)
            except Exception:   # noqa: BLE001  (a failing command is answered FAILED, never raised)
                link.stats.handler_errors += 1
                log.exception("command %d", command)
                out = M.MAV_RESULT_FAILED
            result, after = out if isinstance(out, tuple) else (out, None)
        self._ack_cache[key] = result
        self._ack(link, msg, command, result)
        if after is not None:
            after()                                    # messages that must follow the ACK
