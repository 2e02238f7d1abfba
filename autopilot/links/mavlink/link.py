"""The link set: connections, sending, and the dispatch of received messages to handlers.

One `Link` per connection string of `mavlink.links`, all served at once. Received
messages go through one table from message id to handler (`Dispatch`), which the
vehicle assembles from the protocol services; there is no if-chain on message types.
Everything a peer sends that is not for us, garbled, refused by the signing gate
(signing.py), or makes a handler fail is counted in the link's `LinkStats`, never raised.
"""
from __future__ import annotations

import logging
import struct
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Mapping

from autopilot.clock import Clock
from autopilot.configio import ConfigError
from autopilot.links.mavlink.datagram import bind_exclusively, connection_fd, per_datagram
from autopilot.links.mavlink.signing import Signing, SigningConfig
from autopilot.links.mavlink.tlog import TlogWriter
from autopilot.mavlink_wire import DIALECT_NAME, mavutil
from autopilot.mavlink_wire import dialect as M

log = logging.getLogger(__name__)

COMPONENT_ID = 1            # MAV_COMP_ID_AUTOPILOT1
# a datagram of coalesced messages (LinkSet.batched) stays within a 1500-byte Ethernet MTU
MAX_BATCH_BYTES = 1200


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
    signing: SigningConfig = field(default_factory=SigningConfig)   # MAVLink 2 signing (signing.py)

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
    """Counters per link (sent out in SYS_STATUS errors_count1..2 summed over links)."""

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
    signing_rejected: int = 0      # refused by the signing gate (reasons in SigningStats)


@dataclass
class Link:
    """One MAVLink connection (per-link protocol state lives in the services, by `index`)."""

    index: int
    url: str
    conn: Any                                  # pymavlink connection: .mav, recv_msg(), close()
    stats: LinkStats
    last_gcs_heartbeat_s: float | None = None  # link clock


# A handler gets the link a message came on and the message (a pymavlink MAVLink_message).
Handler = Callable[[Link, Any], None]
Dispatch = Mapping[int, Handler]               # message id -> handler


def connect(url: str, sysid: int) -> Any:
    """Open one pymavlink connection as our system/component (MAVLink 2, our dialect);
    UDP ones parse each datagram on its own and listen on a port of their own (datagram.py).

    Raises:
        ConfigError: the connection string cannot be opened.
    """
    try:
        kw: dict[str, Any] = {}
        if "," in url and not url.startswith(("udp", "tcp")):     # /dev/ttyX,57600
            url, baud = url.split(",", 1)
            kw["baud"] = int(baud)
        conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=COMPONENT_ID,
                                          dialect=DIALECT_NAME, autoreconnect=True, **kw)
        return per_datagram(bind_exclusively(conn, url))
    except (OSError, ValueError) as err:
        raise ConfigError(f"mavlink link {url!r}: {err}") from err


class DatagramBatcher:
    """The `mav.file` of a UDP link: a packet is written at once, except inside
    `LinkSet.batched()`, where the packets are coalesced into datagrams of at most
    MAX_BATCH_BYTES (MAVLink over UDP may carry several packets per datagram; ground
    stations parse a datagram as a stream, and our own reader parses it whole, datagram.py).
    One datagram instead of one per message: one wake-up of the ground station per pass.

    Args:
        write: the connection's own write (pymavlink's mavudp.write: one datagram per call).
    """

    def __init__(self, write: Callable[[bytes], None]) -> None:
        self._write = write
        self._pending: list[bytes] = []
        self._size = 0
        self.batching = False
        self.datagrams = 0

    def write(self, buf: bytes) -> None:
        if not self.batching:
            self._send(bytes(buf))
            return
        if self._pending and self._size + len(buf) > MAX_BATCH_BYTES:
            self.flush()
        self._pending.append(bytes(buf))
        self._size += len(buf)

    def flush(self) -> None:
        """Send what was coalesced (nothing: no datagram)."""
        if self._pending:
            data = b"".join(self._pending)
            self._pending.clear()
            self._size = 0
            self._send(data)

    def _send(self, data: bytes) -> None:
        self._write(data)
        self.datagrams += 1


class LinkSet:
    """All links of the vehicle: send, broadcast, read-and-dispatch, close.

    Args:
        cfg: the `mavlink:` section (sysid, links, per-service bound).
        clock: link clock (wall monotonic) for GCS heartbeat times.
        tlog: where every packet in and out is logged, or None.
        connect: connection factory (url, sysid) -> connection; tests pass in-memory pipes.
        signing: the signing gate (None: no signing at all, as without a key file).
    """

    def __init__(self, cfg: MavlinkConfig, clock: Clock, tlog: TlogWriter | None,
                 connect: Callable[[str, int], Any] = connect, signing: Signing | None = None) -> None:
        self.cfg = cfg
        self.clock = clock
        self.tlog = tlog
        self.signing = signing
        self._links = [Link(i, url, connect(url, cfg.sysid), LinkStats()) for i, url in enumerate(cfg.links)]
        self._closed = False
        # UDP links write through a batcher (pymavlink's MAVLink.send writes to mav.file)
        self._batchers: dict[int, DatagramBatcher] = {}
        for link in self._links:
            if isinstance(link.conn, mavutil.mavudp):
                batcher = DatagramBatcher(link.conn.write)
                link.conn.mav.file = batcher
                self._batchers[link.index] = batcher

    @contextmanager
    def batched(self) -> Iterator[None]:
        """Coalesce what is sent on each UDP link meanwhile into as few datagrams as fit
        (DatagramBatcher); sent when the block ends, in the order written."""
        for b in self._batchers.values():
            b.batching = True
        try:
            yield
        finally:
            for b in self._batchers.values():
                b.batching = False
                b.flush()

    def __iter__(self) -> Iterator[Link]:
        return iter(self._links)

    def __getitem__(self, index: int) -> Link:
        return self._links[index]

    def __len__(self) -> int:
        return len(self._links)

    # -- out -------------------------------------------------------------------------------
    def send(self, link: Link, msg: Any) -> None:
        """Pack (and sign, with a key) and send one message on one link; a failure is counted
        (send_errors). The link id of a signature is the link's index."""
        try:
            if self.signing is not None and self.signing.enabled:
                mav = link.conn.mav
                frame = self.signing.sign(msg.pack(mav), msg.crc_extra, link.index)
                msg._msgbuf = bytearray(frame)       # what the .tlog records
                batcher = self._batchers.get(link.index)
                (batcher.write if batcher is not None else link.conn.write)(frame)
                mav.seq = (mav.seq + 1) % 256
            else:
                link.conn.mav.send(msg)
            link.stats.tx += 1
        except (OSError, ValueError, ArithmeticError, struct.error) as err:   # OverflowError: a float32 field
            link.stats.send_errors += 1
            log.debug("send on %s failed: %s", link.url, err)
            return
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())

    def broadcast(self, msg: Any) -> None:
        for link in self._links:
            self.send(link, msg)

    def statustext(self, severity: int, text: str) -> None:
        """Broadcast a STATUSTEXT (MAV_SEVERITY, at most 50 ASCII characters)."""
        self.broadcast(M.MAVLink_statustext_message(severity, text[:50].encode("ascii", "replace")))

    # -- in --------------------------------------------------------------------------------
    def read(self, link: Link, dispatch: Dispatch) -> None:
        """Read up to `max_messages_per_service` messages from one link and dispatch them."""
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
            if self.signing is not None and not self.signing.admit(msg):
                link.stats.signing_rejected += 1  # unsigned, wrongly signed, replayed, MAVLink 1
                continue
            if not self.for_us(msg):
                link.stats.not_for_us += 1
                continue
            handler = dispatch.get(msg.get_msgId())
            if handler is None:
                link.stats.ignored += 1
                continue
            try:
                handler(link, msg)
            except Exception:   # noqa: BLE001  (nothing a GCS sends may crash the vehicle)
                link.stats.handler_errors += 1
                log.exception("handling %s from %d/%d", mtype, msg.get_srcSystem(), msg.get_srcComponent())

    def for_us(self, msg: Any) -> bool:
        """True when the message is addressed to us or broadcast (target 0 / no target)."""
        ts = getattr(msg, "target_system", None)
        if ts is None:
            ts = getattr(msg, "target", None)          # MANUAL_CONTROL
        if ts is not None and ts not in (0, self.cfg.sysid):
            return False
        tc = getattr(msg, "target_component", None)
        return tc is None or tc in (0, COMPONENT_ID)

    def on_heartbeat(self, link: Link, msg: Any) -> None:
        """HEARTBEAT handler: remember when a ground station was last heard (link clock).

        With signing on, only a signed heartbeat counts (an unsigned one may pass with
        `required: false`, but must not keep the GCS failsafe from acting)."""
        if self.signing is not None and self.signing.enabled and not msg.get_signed():
            return
        if msg.type == M.MAV_TYPE_GCS:
            link.stats.gcs_heartbeats += 1
            link.last_gcs_heartbeat_s = self.clock.now()

    def last_gcs_heartbeat_s(self) -> float | None:
        """Newest GCS heartbeat over all links [s, link clock] (for the GCS-loss failsafe)."""
        seen = [link.last_gcs_heartbeat_s for link in self._links if link.last_gcs_heartbeat_s is not None]
        return max(seen) if seen else None

    def filenos(self) -> list[int] | None:
        """The links' descriptors for the loop's selector; None when a link has none now
        (the loop then polls, datagram.connection_fd)."""
        fds = []
        for link in self._links:
            fd = connection_fd(link.conn)
            if fd is None:
                return None
            fds.append(fd)
        return fds

    # -- counters for SYS_STATUS ---------------------------------------------------------------
    def total_bad_data(self) -> int:
        return sum(link.stats.bad_data for link in self._links)

    def total_handler_errors(self) -> int:
        return sum(link.stats.handler_errors for link in self._links)

    def total_signing_rejected(self) -> int:
        return sum(link.stats.signing_rejected for link in self._links)

    # -- life ------------------------------------------------------------------------------------
    def flush(self) -> None:
        if self.tlog is not None:
            self.tlog.flush()

    def close(self) -> None:
        """Close every link and the .tlog (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for link in self._links:
            try:
                link.conn.close()
            except OSError:
                pass
        if self.signing is not None:
            self.signing.close()
        if self.tlog is not None:
            self.tlog.close()
