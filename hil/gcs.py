"""The project's one MAVLink ground-station client, on one pymavlink connection.

Used by the SITL orchestrator (hil/sitl/), `tools/mission.py` and the integration tests
(tests/integration/vehicle_harness.py). It does what a ground station does, as QGroundControl
and MAVProxy do it: wait for the vehicle's heartbeat, upload and download a mission, set the
mode, arm and disarm, read and set parameters, set stream rates, each with its ground-station
side retries. The connection is pymavlink's (`mavutil.mavlink_connection`: `udpin:`,
`udpout:`, serial); messages are the dialect's own objects (`autopilot.mavlink_wire`).

    with GroundStation("udpin:127.0.0.1:14550") as gcs:
        gcs.wait_heartbeat()
        assert gcs.upload_mission([home_item(59.9, 10.7), mission_item(16, 3, x=..., y=...)]) == 0
        gcs.set_mode("AUTO"); gcs.arm()

Mission lists are the vehicle's lists (docs/mavlink.md, "Mission upload from our ground
station"): item 0 is the home slot (ArduPilot convention), real items start at 1. On upload
every item goes out with its list index as `seq`, addressed to the vehicle, `mission_type`
MISSION, and `current = 1` on item 0 only (`upload_current_flag`), whatever the caller's
objects say. Items are MISSION_ITEM_INT messages (lat/lon degE7 in x/y); legacy MISSION_ITEM
objects, e.g. from pymavlink's `mavwp.MAVWPLoader`, are converted.

Every message received goes to `on_message(msg, wall_s)` first (the SITL recorder, a test's
log); `on_tick()` runs once a second inside every wait (the SITL orchestrator checks its
processes there, so every wait notices a dead process). The wall clock is read only to pace
waits, send heartbeats and time out.
"""
from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

from autopilot.mavlink_wire import DIALECT_NAME, mavutil
from autopilot.mavlink_wire import dialect as M

log = logging.getLogger(__name__)

GCS_SYSID, GCS_COMPID = 255, 190          # what MAVProxy and QGroundControl use
VEHICLE_COMPID = M.MAV_COMP_ID_AUTOPILOT1
TICK_S = 1.0                              # heartbeat and on_tick period [s, wall]
FORCE_ARM_MAGIC = 21196                   # COMPONENT_ARM_DISARM param2: skip the checks
GLOBAL_FRAMES = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_INT,
                           M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                           M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
MISSION_REPLIES = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")


class GcsError(RuntimeError):
    """A ground-station exchange failed (no answer in time, refused, bad connection)."""


class CommandRefused(GcsError):
    """The vehicle answered a command with a result other than ACCEPTED."""

    def __init__(self, command: int, result: int, detail: str) -> None:
        super().__init__(f"vehicle refused command {command} (MAV_RESULT {result}){detail}")
        self.command = command
        self.result = result


@dataclass
class GcsStats:
    """Counters of what this ground station received."""

    received: int = 0          # messages parsed
    bad_data: int = 0          # BAD_DATA: CRC or framing errors
    misaddressed: int = 0      # mission replies addressed to another ground station (ignored)
    bad_requests: int = 0      # upload requests for a seq outside the list (ignored)
    count_resends: int = 0     # MISSION_COUNT sent again (no first request in time)


# -- mission items ---------------------------------------------------------------------------

def e7(deg: float) -> int:
    """Degrees -> the int32 degE7 of MISSION_ITEM_INT x/y (rounded, not truncated)."""
    return int(round(deg * 1e7))


def mission_item(command: int, frame: int, params: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
                 x: int = 0, y: int = 0, z: float = 0.0, autocontinue: int = 1) -> Any:
    """One mission item as a MISSION_ITEM_INT message (seq, target, current set on upload).

    Args:
        command: MAV_CMD. frame: MAV_FRAME. params: param1..4 (NaN allowed, e.g. yaw).
        x, y: degE7 latitude/longitude in global frames, raw ints otherwise. z: altitude [m].
        autocontinue: 1 = go on to the next item.
    """
    p1, p2, p3, p4 = (float(v) for v in params)
    return M.MAVLink_mission_item_int_message(0, 0, 0, frame, command, 0, autocontinue, p1, p2, p3, p4,
                                              int(x), int(y), float(z), M.MAV_MISSION_TYPE_MISSION)


def home_item(lat_deg: float, lon_deg: float, alt_m: float = 0.0) -> Any:
    """The home slot (item 0): NAV_WAYPOINT in MAV_FRAME_GLOBAL, as ArduPilot reports it."""
    return mission_item(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL, x=e7(lat_deg), y=e7(lon_deg), z=alt_m)


def upload_current_flag(seq: int) -> int:
    """`current` of upload slot seq: 1 on item 0 (the home slot), 0 on every other item.

    MAVSDK requires exactly one item with current = 1 and its planner marks the first,
    QGroundControl marks the first uploaded item, and Mission Planner / MAVProxy files mark
    the home line; the vehicle ignores 0/1 during an upload (docs/mavlink.md).
    """
    return 1 if seq == 0 else 0


def item_for_upload(item: Any, seq: int, target: tuple[int, int]) -> Any:
    """A new MISSION_ITEM_INT of `item` for slot seq to target (sysid, compid).

    Legacy MISSION_ITEM (float lat/lon in degrees) is converted to degE7 in global frames.
    """
    x, y = item.x, item.y
    if item.get_type() == "MISSION_ITEM":
        scale = item.frame in GLOBAL_FRAMES
        x, y = (e7(x), e7(y)) if scale else (int(x), int(y))
    return M.MAVLink_mission_item_int_message(
        target[0], target[1], seq, item.frame, item.command, upload_current_flag(seq), item.autocontinue,
        item.param1, item.param2, item.param3, item.param4, int(x), int(y), item.z, M.MAV_MISSION_TYPE_MISSION)


# -- the ground station ----------------------------------------------------------------------

class GroundStation:
    """A ground station on one pymavlink connection (see module doc).

    Args:
        url: pymavlink connection string (`udpin:HOST:PORT` listens for a vehicle that sends
            to us; `udpout:HOST:PORT` talks first to a vehicle's `udpin`; `DEVICE,BAUD`).
        sysid, compid: our identity. target_sysid: the vehicle's sysid; None = learn it from
            the first autopilot heartbeat. target_compid: the vehicle's component.
        heartbeats: send a GCS HEARTBEAT every TICK_S while waiting (a vehicle's `udpin` link
            learns our address from it).
        on_message: called with (message, wall time [s]) for every message received.
        on_tick: called every TICK_S while waiting; its exceptions end the wait.
    Raises:
        GcsError: the connection cannot be opened (bad URL, port in use).
    """

    def __init__(self, url: str, *, sysid: int = GCS_SYSID, compid: int = GCS_COMPID,
                 target_sysid: int | None = None, target_compid: int = VEHICLE_COMPID,
                 heartbeats: bool = True, on_message: Callable[[Any, float], None] | None = None,
                 on_tick: Callable[[], None] | None = None) -> None:
        try:
            self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid,
                                                   dialect=DIALECT_NAME)
        except (OSError, ValueError) as err:
            raise GcsError(f"{url}: {err}") from err
        self.url = url
        self.sysid, self.compid = sysid, compid
        self.target_sysid = target_sysid
        self.target_compid = target_compid
        self.heartbeats = heartbeats
        self.on_message = on_message
        self.on_tick = on_tick
        self.stats = GcsStats()
        self.texts: deque[str] = deque(maxlen=5)       # the vehicle's last STATUSTEXTs
        self._next_tick = 0.0
        self._closed = False

    # -- receiving ---------------------------------------------------------------------------
    def recv(self, types: str | Iterable[str] | None = None, timeout_s: float = 3.0,
             cond: Callable[[Any], bool] | None = None) -> Any | None:
        """The next message of one of `types` (None = any) satisfying cond, or None.

        Every message read on the way goes to on_message; the others are not kept.
        """
        wanted = None if types is None else ({types} if isinstance(types, str) else set(types))
        end = time.monotonic() + timeout_s
        while True:
            now = time.monotonic()
            self._tick(now)
            msg = self.conn.recv_msg()
            if msg is None:
                if now >= end:
                    return None
                self.conn.select(min(0.02, max(end - now, 0.0)))
                continue
            if msg.get_type() == "BAD_DATA":
                self.stats.bad_data += 1
                continue
            self.stats.received += 1
            if msg.get_type() == "STATUSTEXT" and self._from_vehicle(msg):
                self.texts.append(str(msg.text))
            if self.on_message is not None:
                self.on_message(msg, now)
            if (wanted is None or msg.get_type() in wanted) and (cond is None or cond(msg)):
                return msg
            if now >= end:                 # a steady stream must not hold us past the timeout
                return None

    def pump(self, duration_s: float) -> None:
        """Receive (into on_message) for duration_s [s, wall]."""
        self.recv((), duration_s)

    def wait_until(self, cond: Callable[[], bool], timeout_s: float) -> bool:
        """Receive until cond() holds (checked between messages); False on timeout."""
        end = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() >= end:
                return False
            self.recv((), 0.02)
        return True

    def drain(self) -> int:
        """Read everything queued now (it still reaches on_message); returns how many."""
        n = 0
        while self.recv(None, 0.0) is not None:
            n += 1
        return n

    def wait_heartbeat(self, timeout_s: float = 15.0) -> Any:
        """The vehicle's next HEARTBEAT (learning its sysid if not given).

        Raises:
            GcsError: none within timeout_s.
        """
        hb = self.recv("HEARTBEAT", timeout_s, self._is_vehicle_heartbeat)
        if hb is None:
            raise GcsError(f"{self.url}: no vehicle heartbeat within {timeout_s:g} s")
        if self.target_sysid is None:
            self.target_sysid = hb.get_srcSystem()
        return hb

    def heartbeat(self) -> None:
        """Send one GCS HEARTBEAT now."""
        self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    # -- commands ----------------------------------------------------------------------------
    def command(self, command: int, *params: float, confirmation: int = 0, timeout_s: float = 3.0) -> Any | None:
        """One COMMAND_LONG (params padded to 7 with 0) and its COMMAND_ACK, or None."""
        ts, tc = self._target()
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(ts, tc, command, confirmation, *p)
        return self.recv("COMMAND_ACK", timeout_s, lambda m: m.command == command and self._from_vehicle(m))

    def command_int(self, command: int, *params: float, frame: int = M.MAV_FRAME_GLOBAL, x: int = 0,
                    y: int = 0, z: float = 0.0, timeout_s: float = 3.0) -> Any | None:
        """One COMMAND_INT (param1..4, x/y degE7, z) and its COMMAND_ACK, or None."""
        ts, tc = self._target()
        p = [float(v) for v in params] + [0.0] * (4 - len(params))
        self.conn.mav.command_int_send(ts, tc, frame, command, 0, 0, *p[:4], int(x), int(y), float(z))
        return self.recv("COMMAND_ACK", timeout_s, lambda m: m.command == command and self._from_vehicle(m))

    def execute(self, command: int, *params: float, attempts: int = 3, timeout_s: float = 5.0,
                use_int: bool = False, frame: int = M.MAV_FRAME_GLOBAL, x: int = 0, y: int = 0) -> Any:
        """Send a command until it is acknowledged (COMMAND_LONG retransmissions count up
        `confirmation`), and require ACCEPTED; returns the COMMAND_ACK.

        Raises:
            CommandRefused: the vehicle answered with another result (its last STATUSTEXTs
                are in the message). GcsError: no COMMAND_ACK in timeout_s over all attempts.
        """
        per_try_s = timeout_s / attempts
        for attempt in range(attempts):
            if use_int:
                ack = self.command_int(command, *params[:4], frame=frame, x=x, y=y,
                                       z=params[6] if len(params) > 6 else 0.0, timeout_s=per_try_s)
            else:
                ack = self.command(command, *params, confirmation=attempt, timeout_s=per_try_s)
            if ack is not None:
                if ack.result != M.MAV_RESULT_ACCEPTED:
                    texts = "; ".join(self.texts)
                    raise CommandRefused(command, ack.result, f": {texts}" if texts else "")
                return ack
        raise GcsError(f"no COMMAND_ACK for command {command} within {timeout_s:g} s")

    def set_mode(self, mode: int | str) -> None:
        """DO_SET_MODE with a custom mode: a Rover number or name (MANUAL, HOLD, AUTO, ...).

        Raises:
            GcsError: an unknown mode name; the vehicle refused or did not answer.
        """
        if isinstance(mode, str):
            names = mavutil.mode_mapping_byname(M.MAV_TYPE_SURFACE_BOAT)
            if mode.upper() not in names:
                raise GcsError(f"mode {mode!r}: not a Rover mode ({', '.join(sorted(names))})")
            mode = names[mode.upper()]
        self.execute(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def arm(self, force: bool = False) -> None:
        """Arm (force: skip the vehicle's checks, e.g. no position). Raises GcsError if refused."""
        self.execute(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_ARM_MAGIC if force else 0)

    def disarm(self, force: bool = False) -> None:
        """Disarm. Raises GcsError if refused or unanswered."""
        self.execute(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_ARM_MAGIC if force else 0)

    def set_message_interval(self, msg_ids: Sequence[int], rate_hz: float, timeout_s: float = 5.0) -> None:
        """SET_MESSAGE_INTERVAL for each id, sent in one burst (so the streams stay in phase).

        Raises:
            GcsError: an id refused, or not every command acknowledged within timeout_s.
        """
        ts, tc = self._target()
        for mid in msg_ids:
            self.conn.mav.command_long_send(ts, tc, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 1e6 / rate_hz,
                                            0, 0, 0, 0, 0)
        acks: list[Any] = []
        end = time.monotonic() + timeout_s
        while len(acks) < len(msg_ids) and time.monotonic() < end:
            ack = self.recv("COMMAND_ACK", end - time.monotonic(),
                            lambda m: m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL and self._from_vehicle(m))
            if ack is not None:
                acks.append(ack)
        if len(acks) < len(msg_ids):
            raise GcsError(f"SET_MESSAGE_INTERVAL: {len(acks)} of {len(msg_ids)} acknowledged")
        refused = [a.result for a in acks if a.result != M.MAV_RESULT_ACCEPTED]
        if refused:
            raise CommandRefused(M.MAV_CMD_SET_MESSAGE_INTERVAL, refused[0], f" for {len(refused)} message(s)")

    # -- mission -----------------------------------------------------------------------------
    def upload_mission(self, items: Sequence[Any], timeout_s: float = 15.0, count_timeout_s: float = 1.5,
                       stop_at_seq: int | None = None) -> int | None:
        """Upload items (item 0 = home slot; see module doc) and return the MISSION_ACK result.

        The vehicle drives the exchange (it requests each seq and re-requests on silence);
        MISSION_COUNT is sent again, up to three times, while no request has come within
        count_timeout_s. Requests addressed to another ground station are ignored and counted.

        Args:
            items: MISSION_ITEM_INT (or MISSION_ITEM) messages; seq/target/current are set here.
            timeout_s: for the whole upload [s]. count_timeout_s: first-request wait [s].
            stop_at_seq: stop answering when the vehicle asks for this seq and return None
                (an interrupted upload, for tests of the vehicle's retries).
        Returns:
            The MAV_MISSION_RESULT of the vehicle's MISSION_ACK (0 = accepted), or None.
        Raises:
            GcsError: no MISSION_ACK within timeout_s.
        """
        target = self._target()
        count = len(items)
        self.conn.mav.mission_count_send(*target, count, M.MAV_MISSION_TYPE_MISSION)
        count_sent_s, requested, resends = time.monotonic(), False, 0
        end = count_sent_s + timeout_s
        while (now := time.monotonic()) < end:
            m = self.recv(MISSION_REPLIES, min(0.1, end - now), self._from_vehicle)
            if m is None:
                if not requested and resends < 3 and time.monotonic() - count_sent_s >= count_timeout_s:
                    self.conn.mav.mission_count_send(*target, count, M.MAV_MISSION_TYPE_MISSION)
                    count_sent_s, resends = time.monotonic(), resends + 1
                    self.stats.count_resends += 1
                continue
            if (m.target_system, m.target_component) != (self.sysid, self.compid):
                self.stats.misaddressed += 1
                continue
            if getattr(m, "mission_type", 0) != M.MAV_MISSION_TYPE_MISSION:
                continue
            if m.get_type() == "MISSION_ACK":
                return int(m.type)
            requested = True
            if not 0 <= m.seq < count:
                self.stats.bad_requests += 1
                continue
            if m.seq == stop_at_seq:
                return None
            self.conn.mav.send(item_for_upload(items[m.seq], m.seq, target))
        raise GcsError(f"mission upload: no MISSION_ACK within {timeout_s:g} s")

    def download_mission(self, attempts: int = 5, timeout_s: float = 1.0) -> list[Any]:
        """The vehicle's mission as MISSION_ITEM_INT messages in seq order (item 0 = home).

        Each request (the list, then every item) is sent up to `attempts` times, waiting
        timeout_s [s] for the answer; the exchange ends with MISSION_ACK ACCEPTED.

        Raises:
            GcsError: the vehicle refused (MISSION_ACK, e.g. DENIED during an upload) or
                did not answer a request.
        """
        target = self._target()
        reply = None
        for _ in range(attempts):
            self.conn.mav.mission_request_list_send(*target, M.MAV_MISSION_TYPE_MISSION)
            reply = self.recv(("MISSION_COUNT", "MISSION_ACK"), timeout_s,
                              lambda m: self._from_vehicle(m) and self._to_us(m))
            if reply is not None:
                break
        if reply is None:
            raise GcsError(f"mission download: no MISSION_COUNT after {attempts} requests")
        if reply.get_type() == "MISSION_ACK":
            raise GcsError(f"mission download refused (MISSION_ACK {reply.type})")
        out = []
        for seq in range(reply.count):
            for _ in range(attempts):
                self.conn.mav.mission_request_int_send(*target, seq, M.MAV_MISSION_TYPE_MISSION)
                m = self.recv("MISSION_ITEM_INT", timeout_s,
                              lambda m, s=seq: m.seq == s and self._from_vehicle(m) and self._to_us(m))
                if m is not None:
                    out.append(m)
                    break
            else:
                raise GcsError(f"mission download: item {seq} not received after {attempts} requests")
        self.conn.mav.mission_ack_send(*target, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)
        return out

    # -- parameters --------------------------------------------------------------------------
    def param_get(self, name: str, attempts: int = 3, timeout_s: float = 1.0) -> float:
        """A parameter's value (PARAM_REQUEST_READ by name).

        Raises:
            GcsError: no PARAM_VALUE for it after `attempts` requests.
        """
        target = self._target()
        for _ in range(attempts):
            self.conn.mav.param_request_read_send(*target, name.encode("ascii"), -1)
            pv = self.recv("PARAM_VALUE", timeout_s, lambda m: m.param_id == name and self._from_vehicle(m))
            if pv is not None:
                return float(pv.param_value)
        raise GcsError(f"parameter {name}: no PARAM_VALUE after {attempts} requests")

    def param_set(self, name: str, value: float, param_type: int = M.MAV_PARAM_TYPE_REAL32,
                  attempts: int = 3, timeout_s: float = 1.0) -> float:
        """PARAM_SET and its echo; returns the value in effect (the old one if refused).

        Raises:
            GcsError: no PARAM_VALUE echo after `attempts` sends.
        """
        target = self._target()
        for _ in range(attempts):
            self.conn.mav.param_set_send(*target, name.encode("ascii"), float(value), param_type)
            pv = self.recv("PARAM_VALUE", timeout_s, lambda m: m.param_id == name and self._from_vehicle(m))
            if pv is not None:
                return float(pv.param_value)
        raise GcsError(f"parameter {name}: no PARAM_VALUE echo after {attempts} sets")

    # -- plumbing ----------------------------------------------------------------------------
    def close(self) -> None:
        """Close the connection (idempotent)."""
        if not self._closed:
            self._closed = True
            self.conn.close()

    def __enter__(self) -> "GroundStation":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _tick(self, now: float) -> None:
        if now < self._next_tick:
            return
        self._next_tick = now + TICK_S
        if self.heartbeats:
            self.heartbeat()
        if self.on_tick is not None:
            self.on_tick()

    def _target(self) -> tuple[int, int]:
        if self.target_sysid is None:
            raise GcsError(f"{self.url}: vehicle unknown (no heartbeat yet: call wait_heartbeat)")
        return self.target_sysid, self.target_compid

    def _is_vehicle_heartbeat(self, msg: Any) -> bool:
        if msg.get_srcComponent() != self.target_compid or msg.type == M.MAV_TYPE_GCS:
            return False
        return self.target_sysid is None or msg.get_srcSystem() == self.target_sysid

    def _from_vehicle(self, msg: Any) -> bool:
        return (self.target_sysid is not None and msg.get_srcSystem() == self.target_sysid
                and msg.get_srcComponent() == self.target_compid)

    def _to_us(self, msg: Any) -> bool:
        return (msg.target_system, msg.target_component) == (self.sysid, self.compid)

