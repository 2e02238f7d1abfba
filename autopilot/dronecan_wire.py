"""DroneCAN (UAVCAN v0) on a python-can bus: the wire helpers both CAN nodes share.

A leaf module (imports only dronecan, python-can, the standard library and
`autopilot.configio`), so that the autopilot's adapter (`autopilot.links.can_servo`)
and the simulated servo node (`sim_bridge.can_servo_node`) speak exactly the same wire.

Serialization, transfer IDs in the tail byte, multi-frame splitting and the transfer
CRC all come from the `dronecan` package (`Transfer.to_frames`, `Transfer.from_frames`);
nothing here packs bits by hand. What this module adds:

- `check_bus_params` / `open_can_bus`: the bus from one line of config, refusing IPv4
  multicast and non interface-local IPv6 groups for `udp_multicast` (docs/can.md).
- `WireBus`: a thin transport over a python-can bus with optional ASC/BLF logging;
  python-can exceptions become `CanBusError`; undecodable datagrams are counted.
- `Receiver`: frame filter (by CAN ID, before reassembly) + reassembly + decode, where
  every frame that is not ours or is malformed is counted in `RxCounters`, never raised;
  an exception from the library is contained there too (counted, logged, the frame dropped).
- `TransferAssembler`: the multi-frame bookkeeping, ours rather than dronecan's
  `TransferManager`: dronecan 1.0.27's `remove_inactive_transfers` deletes from the dict it
  iterates, so one never-finished transfer made it raise `RuntimeError: dictionary changed
  size during iteration` (docs/can.md); ours is timed by the caller's clock and bounded.
- `encode_transfer` and small message builders/readers.

Units: angles in radians, times in seconds.
"""
from __future__ import annotations

import collections
import ipaddress
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import can
import dronecan
from dronecan import uavcan
from dronecan.transport import Frame, Transfer, TransferError

from autopilot.configio import ConfigError

log = logging.getLogger(__name__)

# Data type IDs (DSDL defaults) and the one service we use.
DTID_NODE_STATUS = 341
DTID_ARRAY_COMMAND = 1010
DTID_ACTUATOR_STATUS = 1011
DTID_ARMING_STATUS = 1100
DTID_SAFETY_STATE = 20000
STID_GET_NODE_INFO = 1

# libcanard's named priorities (0 most urgent).
PRIORITY_HIGHEST = 0
PRIORITY_HIGH = 8
PRIORITY_MEDIUM = 16
PRIORITY_LOW = 24
PRIORITY_LOWEST = 31

COMMAND_TYPE_UNITLESS = 0
COMMAND_TYPE_POSITION = 1

HEALTH_OK = 0
HEALTH_WARNING = 1
HEALTH_ERROR = 2
HEALTH_CRITICAL = 3
MODE_OPERATIONAL = 0
MODE_INITIALIZATION = 1
MODE_OFFLINE = 7

SAFETY_ON = 0
SAFETY_OFF = 255
ARMING_DISARMED = 0
ARMING_FULLY_ARMED = 255

NODE_OFFLINE_TIMEOUT_S = 3.0          # uavcan.protocol.NodeStatus.OFFLINE_TIMEOUT_MS
TRANSFER_ID_TIMEOUT_S = 2.0           # spec: receivers may drop idle half-transfers
MAX_ACTIVE_TRANSFERS = 64             # half transfers kept at once; the oldest goes first

# Payload length [bytes] of the fixed-size messages we read; anything else is malformed
# (a random single frame must not pass as a truncated Status or NodeStatus).
FIXED_PAYLOAD_BYTES = {
    DTID_ACTUATOR_STATUS: 8,
    DTID_NODE_STATUS: 7,
    DTID_SAFETY_STATE: 1,
    DTID_ARMING_STATUS: 1,
}

INTERFACES = ("socketcan", "udp_multicast", "virtual")


class CanBusError(Exception):
    """The CAN bus failed (open, send or receive): our boundary exception for python-can."""


# ---------------------------------------------------------------------------------------
# CAN identifier


@dataclass(frozen=True)
class CanId:
    """A DroneCAN 29-bit identifier, split into its fields (DroneCAN specification, CAN bus
    transport layer: priority, data type or service type, source and destination node)."""

    priority: int
    service: bool
    source_node_id: int               # 0 = anonymous message
    data_type_id: int                 # DTID for messages, service type ID for services
    request: bool = False             # services only
    dest_node_id: int | None = None   # services only


def parse_can_id(arbitration_id: int) -> CanId:
    """Split a 29-bit DroneCAN identifier into its fields (pure).

    Args:
        arbitration_id: the extended CAN ID.
    Returns:
        The fields; anonymous messages report only the two DTID bits they carry.
    """
    priority = (arbitration_id >> 24) & 0x1F
    source = arbitration_id & 0x7F
    if arbitration_id & 0x80:
        return CanId(priority, True, source, (arbitration_id >> 16) & 0xFF,
                     bool(arbitration_id & 0x8000), (arbitration_id >> 8) & 0x7F)
    if source == 0:
        return CanId(priority, False, 0, (arbitration_id >> 8) & 0x3)
    return CanId(priority, False, source, (arbitration_id >> 8) & 0xFFFF)


# ---------------------------------------------------------------------------------------
# Bus


def check_bus_params(interface: str, channel: str, port: int | None, hop_limit: int) -> None:
    """Validate bus parameters; the one place that refuses unsafe multicast groups.

    Args:
        interface: "socketcan", "udp_multicast" or "virtual".
        channel: interface name (socketcan), multicast group (udp_multicast), any name (virtual).
        port: UDP port (udp_multicast only; None = python-can's default).
        hop_limit: IPv6 hop limit (udp_multicast only).
    Raises:
        ConfigError: unknown interface; for udp_multicast an IPv4 group, a group that is
            not IPv6 multicast of interface-local scope (ff01::/16 style), a bad port or
            hop limit.
    """
    if interface not in INTERFACES:
        raise ConfigError(f"can.interface={interface!r}: expected one of {list(INTERFACES)}")
    if not channel:
        raise ConfigError("can.channel: empty")
    if interface != "udp_multicast":
        return
    try:
        addr = ipaddress.ip_address(channel)
    except ValueError as err:
        raise ConfigError(f"can.channel={channel!r}: udp_multicast needs an IPv6 multicast "
                          "group such as ff01::6472:6f6e:6563:616e") from err
    if addr.version == 4:
        raise ConfigError(f"can.channel={channel!r}: IPv4 multicast is refused (it joins and "
                          "transmits on the default-route interface); use an IPv6 "
                          "interface-local group ff01::...")
    if not addr.is_multicast:
        raise ConfigError(f"can.channel={channel!r}: not a multicast group")
    scope = (int(addr) >> 112) & 0xF
    if scope != 1:
        raise ConfigError(f"can.channel={channel!r}: scope {scope:x} would leave the host; "
                          "use an interface-local group (ff01::...)")
    if port is not None and not 1 <= port <= 65535:
        raise ConfigError(f"can.port={port}: expected 1..65535")
    if not 0 <= hop_limit <= 255:
        raise ConfigError(f"can.hop_limit={hop_limit}: expected 0..255")


def open_can_bus(interface: str, channel: str, port: int | None = None, hop_limit: int = 0,
                 log_file: str | None = None) -> "WireBus":
    """Open a python-can bus after `check_bus_params`.

    Args:
        interface, channel, port, hop_limit: see `check_bus_params`.
        log_file: optional CAN log (.asc or .blf, python-can's writers) of every frame
            sent and received.
    Returns:
        An open `WireBus` (close it, or use it as a context manager).
    Raises:
        ConfigError: invalid parameters. CanBusError: the bus could not be opened.
    """
    check_bus_params(interface, channel, port, hop_limit)
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel}
    if interface == "udp_multicast":
        kwargs["hop_limit"] = hop_limit
        kwargs["fd"] = False      # classic CAN: 8-byte frames, tail-array optimisation on
        if port is not None:
            kwargs["port"] = port
    try:
        bus = can.Bus(**kwargs)
    except (can.CanError, OSError, ImportError, ValueError) as err:
        raise CanBusError(f"cannot open CAN bus {interface}:{channel}: {err}") from err
    writer = None
    if log_file is not None:
        suffix = Path(log_file).suffix.lower()
        if suffix not in (".asc", ".blf"):
            bus.shutdown()
            raise ConfigError(f"can.log_file={log_file!r}: expected a .asc or .blf file")
        try:
            writer = can.Logger(log_file)
        except OSError as err:
            bus.shutdown()
            raise CanBusError(f"cannot open CAN log {log_file}: {err}") from err
    return WireBus(bus, writer, f"{interface}:{channel}" + (f":{port}" if port else ""))


class WireBus:
    """Thin transport over one python-can bus.

    Args:
        bus: an open python-can bus (this object closes it).
        writer: optional python-can log writer (ASCWriter/BLFWriter), fed every frame.
        name: for messages.
    Attributes:
        undecodable: datagrams the interface could not unpack (udp_multicast garbage).
        tx_frames, rx_frames: frames sent / received.
    """

    def __init__(self, bus: can.BusABC, writer: Any = None, name: str = "can") -> None:
        self.bus = bus
        self.name = name
        self._writer = writer
        self._pending: collections.deque[can.Message] = collections.deque()
        self._closed = False
        self.undecodable = 0
        self.tx_frames = 0
        self.rx_frames = 0

    def send(self, msg: can.Message) -> None:
        """Send one frame.

        Raises:
            CanBusError: the interface refused or failed to send.
        """
        try:
            self.bus.send(msg)
        except (can.CanError, OSError) as err:
            raise CanBusError(f"{self.name}: send failed: {err}") from err
        self.tx_frames += 1
        if self._writer is not None:
            self._writer(can.Message(timestamp=time.time(), arbitration_id=msg.arbitration_id,
                                     is_extended_id=msg.is_extended_id, data=msg.data,
                                     is_rx=False, channel=self.name))

    def recv(self, timeout_s: float = 0.0) -> can.Message | None:
        """Return the next frame, or None after timeout_s [s] (0 = do not wait).

        Undecodable datagrams are counted in `undecodable` and skipped.

        Raises:
            CanBusError: the interface failed (not for bad input).
        """
        if self._pending:
            return self._pending.popleft()
        wait_s: float | None = timeout_s
        while True:
            try:
                msg = self.bus.recv(wait_s)
            except can.CanOperationError as err:
                if "unpack" not in str(err):      # python-can's wording for bad datagrams
                    raise CanBusError(f"{self.name}: receive failed: {err}") from err
                self.undecodable += 1
                wait_s = 0.0
                continue
            except (can.CanError, OSError) as err:
                raise CanBusError(f"{self.name}: receive failed: {err}") from err
            if msg is None:
                return None
            self.rx_frames += 1
            if self._writer is not None:
                self._writer(msg)
            return msg

    def fileno(self) -> int | None:
        """The bus's descriptor for a selector (udp_multicast and socketcan have one), None
        when the interface has none (python-can's `virtual`: poll instead), the bus is closed,
        or a frame is already waiting in `wait()`'s buffer (then there is nothing to wait for)."""
        if self._closed or self._pending:
            return None
        try:
            fd = self.bus.fileno()
        except (NotImplementedError, can.CanError, OSError, ValueError):
            return None
        return fd if isinstance(fd, int) and fd >= 0 else None

    def wait(self, timeout_s: float) -> bool:
        """Block up to timeout_s [s] until a frame is available (kept for `recv`).

        Returns:
            True if a frame is waiting.
        """
        if self._pending:
            return True
        msg = self.recv(max(timeout_s, 0.0))
        if msg is None:
            return False
        self._pending.append(msg)
        return True

    def close(self) -> None:
        """Shut the bus and the log down; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self.bus.shutdown()
        finally:
            if self._writer is not None:
                self._writer.stop()

    def __enter__(self) -> "WireBus":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------
# Encode


class TransferIdCounter:
    """One 5-bit transfer ID per (kind, type, destination), as the spec requires."""

    def __init__(self) -> None:
        self._ids: dict[tuple[Any, ...], int] = {}

    def next(self, *key: Any) -> int:
        """Return the transfer ID to use for key and advance it (wraps 31 -> 0)."""
        tid = self._ids.get(key, 0)
        self._ids[key] = (tid + 1) & 0x1F
        return tid


def encode_transfer(payload: Any, source_node_id: int, transfer_id: int, priority: int,
                    dest_node_id: int | None = None, request: bool = False) -> list[can.Message]:
    """Serialize one DroneCAN message (or service call) into CAN frames with pydronecan.

    Args:
        payload: a dronecan message object, or a service Request/Response object.
        source_node_id: 1..127. transfer_id: 0..31. priority: 0..31.
        dest_node_id: set for a service transfer. request: service request (else response).
    Returns:
        python-can messages (extended IDs) in send order.
    """
    service = dest_node_id is not None
    t = Transfer(payload=payload, source_node_id=source_node_id, transfer_id=transfer_id,
                 transfer_priority=priority, dest_node_id=dest_node_id,
                 service_not_message=service, request_not_response=request)
    return [can.Message(arbitration_id=f.message_id, is_extended_id=True, data=bytes(f.bytes))
            for f in t.to_frames()]


def make_array_command(entries: list[tuple[int, int, float]]) -> Any:
    """ArrayCommand from (actuator_id, command_type, value) entries (value in its type's unit)."""
    cmd_t = uavcan.equipment.actuator.Command
    return uavcan.equipment.actuator.ArrayCommand(commands=[
        cmd_t(actuator_id=a, command_type=c, command_value=v) for a, c, v in entries])


def array_command_entries(msg: Any) -> list[tuple[int, int, float]]:
    """The (actuator_id, command_type, value) entries of a decoded ArrayCommand."""
    return [(int(c.actuator_id), int(c.command_type), float(c.command_value))
            for c in msg.commands]


def make_status(actuator_id: int, position_rad: float, speed_rad_s: float = math.nan,
                force_nm: float = math.nan, power_rating_pct: int = 127) -> Any:
    """uavcan.equipment.actuator.Status (unknown floats NaN, 127 = power unknown)."""
    return uavcan.equipment.actuator.Status(actuator_id=actuator_id, position=position_rad,
                                            force=force_nm, speed=speed_rad_s,
                                            power_rating_pct=power_rating_pct)


def make_node_status(uptime_s: float, health: int, mode: int, vendor_code: int = 0) -> Any:
    """uavcan.protocol.NodeStatus (uptime whole seconds, clamped to uint32)."""
    return uavcan.protocol.NodeStatus(uptime_sec=min(max(int(uptime_s), 0), 0xFFFFFFFF),
                                      health=health, mode=mode, sub_mode=0,
                                      vendor_specific_status_code=vendor_code & 0xFFFF)


def make_safety_state(status: int) -> Any:
    """ardupilot.indication.SafetyState (0 safety on, 255 safety off = outputs may run)."""
    return dronecan.ardupilot.indication.SafetyState(status=status)


def make_arming_status(status: int) -> Any:
    """uavcan.equipment.safety.ArmingStatus (0 disarmed, 255 fully armed)."""
    return uavcan.equipment.safety.ArmingStatus(status=status)


def make_node_info_request() -> Any:
    """An (empty) uavcan.protocol.GetNodeInfo request."""
    return uavcan.protocol.GetNodeInfo.Request()


def make_node_info_response(name: str, uptime_s: float, health: int, mode: int,
                            sw_major: int = 0, sw_minor: int = 1) -> Any:
    """uavcan.protocol.GetNodeInfo response describing this node."""
    resp = uavcan.protocol.GetNodeInfo.Response()
    resp.status = make_node_status(uptime_s, health, mode)
    resp.software_version.major = sw_major
    resp.software_version.minor = sw_minor
    resp.name = name
    return resp


# ---------------------------------------------------------------------------------------
# Decode


@dataclass
class RxCounters:
    """What happened to received frames (every frame lands in exactly one counter,
    except non-final frames of a multi-frame transfer, counted in `partial`).

    `expired` counts transfers, not frames: half transfers dropped unfinished (idle longer
    than the transfer-ID timeout, or the oldest when too many were open).
    """

    frames: int = 0
    own_echo: int = 0         # our own frames looped back (udp_multicast)
    not_ours: int = 0         # other IDs/types, 11-bit and remote frames
    error_frames: int = 0
    malformed: int = 0        # bad tail/toggle/CRC, wrong length, undecodable payload
    partial: int = 0          # frames that started or continued a transfer
    accepted: int = 0         # complete transfers handed to the node
    library_errors: int = 0   # frames whose handling raised in the dronecan library (dropped)
    expired: int = 0          # unfinished transfers dropped (see above)


@dataclass(frozen=True)
class Received:
    """One decoded transfer."""

    can_id: CanId
    transfer_id: int
    payload: Any


class TransferAssembler:
    """Collects the frames of multi-frame transfers until their end frame (pure bookkeeping).

    A transfer is keyed as dronecan keys it, by (CAN ID, transfer ID); a start frame
    (re)starts it, a continuation joins a started one, an end frame hands the frames over.
    Half transfers idle longer than `timeout_s` are dropped by `expire(now_s)`, and at
    most `max_active` are kept (a new start drops the oldest), so random start frames
    cannot grow memory.

    Args:
        timeout_s: idle time [s] after which a half transfer is dropped.
        max_active: half transfers kept at once.
    """

    def __init__(self, timeout_s: float = TRANSFER_ID_TIMEOUT_S,
                 max_active: int = MAX_ACTIVE_TRANSFERS) -> None:
        self.timeout_s = timeout_s
        self.max_active = max_active
        self._frames: dict[tuple[int, int], list[Frame]] = {}
        self._last_s: dict[tuple[int, int], float] = {}

    def __len__(self) -> int:
        return len(self._frames)

    def active(self, key: tuple[int, int]) -> bool:
        """True while a transfer with this (CAN ID, transfer ID) is being collected."""
        return key in self._frames

    def receive(self, frame: Frame, now_s: float) -> tuple[list[Frame] | None, int]:
        """Take one frame (non-empty data) at clock time now_s [s].

        Returns:
            (the frames of the transfer it completed, or None; how many half transfers
            it pushed out because too many were open).
        """
        tail = frame.bytes[-1]
        key = (frame.message_id, tail & 0x1F)
        evicted = 0
        if tail & 0x80:                                   # start of transfer
            if key not in self._frames and len(self._frames) >= self.max_active:
                oldest = min(self._last_s, key=self._last_s.__getitem__)
                self._drop(oldest)
                evicted = 1
            self._frames[key] = []
        elif key not in self._frames:
            return None, evicted
        self._frames[key].append(frame)
        self._last_s[key] = now_s
        if tail & 0x40:                                   # end of transfer
            frames = self._frames[key]
            self._drop(key)
            return frames, evicted
        return None, evicted

    def expire(self, now_s: float) -> int:
        """Drop half transfers idle longer than timeout_s at now_s [s]; returns how many."""
        idle = [k for k, t in self._last_s.items() if now_s - t > self.timeout_s]
        for key in idle:                                  # a list: never delete while iterating
            self._drop(key)
        return len(idle)

    def _drop(self, key: tuple[int, int]) -> None:
        del self._frames[key]
        del self._last_s[key]


class Receiver:
    """Filter, reassemble and decode DroneCAN frames; bad input is counted, never raised.

    Args:
        own_node_id: frames with this source are our own echoes (dropped).
        accept: predicate on the parsed CAN ID, applied to every frame before
            reassembly; False means "not ours".
        counters: where to count (shared with the owner's stats).
    """

    def __init__(self, own_node_id: int, accept: Callable[[CanId], bool],
                 counters: RxCounters) -> None:
        self._own = own_node_id
        self._accept = accept
        self.counters = counters
        self._asm = TransferAssembler()
        self._last_cleanup_s = -math.inf
        self._last_warn_s = -math.inf
        self._last_error_log_s = -math.inf

    def feed(self, msg: can.Message, now_s: float) -> Received | None:
        """Take one frame; return a complete, valid transfer addressed to us, else None.

        Never raises: an exception from the dronecan library while reassembling or
        decoding is counted in `library_errors` and logged (at most every 5 s), and the
        frame is dropped.

        Args:
            msg: the received frame. now_s: clock time [s] (for log rate limiting and
                dropping idle half-transfers).
        """
        try:
            return self._feed(msg, now_s)
        except Exception:   # noqa: BLE001  (a library defect must not end the process: counted)
            self.counters.library_errors += 1
            if now_s - self._last_error_log_s > 5.0:
                self._last_error_log_s = now_s
                log.exception("CAN frame %x dropped: the dronecan library raised (%d so far)",
                              getattr(msg, "arbitration_id", -1), self.counters.library_errors)
            return None

    def _feed(self, msg: can.Message, now_s: float) -> Received | None:
        c = self.counters
        c.frames += 1
        if msg.is_error_frame:
            c.error_frames += 1
            return None
        if not msg.is_extended_id or msg.is_remote_frame:
            c.not_ours += 1
            return None
        cid = parse_can_id(msg.arbitration_id)
        if cid.source_node_id == self._own and self._own != 0:
            c.own_echo += 1
            return None
        if not self._accept(cid):
            c.not_ours += 1
            return None
        data = bytes(msg.data)
        if not data:
            return self._reject(now_s, "empty frame")
        if now_s - self._last_cleanup_s > 1.0:
            self._last_cleanup_s = now_s
            c.expired += self._asm.expire(now_s)
        frames, evicted = self._asm.receive(Frame(msg.arbitration_id, data), now_s)
        c.expired += evicted
        if frames is None:
            tail = data[-1]
            if tail & 0x80 or self._asm.active((msg.arbitration_id, tail & 0x1F)):
                c.partial += 1
                return None
            return self._reject(now_s, "continuation frame without start")
        size = sum(len(f.bytes) - 1 for f in frames) - (2 if len(frames) > 1 else 0)
        if not cid.service:
            want = FIXED_PAYLOAD_BYTES.get(cid.data_type_id)
            if want is not None and size != want:
                return self._reject(now_s, f"DTID {cid.data_type_id}: {size} bytes, want {want}")
            if cid.data_type_id == DTID_ARRAY_COMMAND and (size == 0 or size % 4):
                return self._reject(now_s, f"ArrayCommand: {size} bytes")
        t = Transfer()
        try:
            t.from_frames(frames)
        except (TransferError, ValueError, IndexError, KeyError, AssertionError) as err:
            return self._reject(now_s, f"{type(err).__name__}: {err}")
        c.accepted += 1
        return Received(cid, t.transfer_id, t.payload)

    def _reject(self, now_s: float, why: str) -> None:
        self.counters.malformed += 1
        if now_s - self._last_warn_s > 5.0:
            self._last_warn_s = now_s
            log.warning("rejected CAN frame(s): %s (malformed so far: %d)",
                        why, self.counters.malformed)
        return None
