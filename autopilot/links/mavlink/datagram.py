"""UDP MAVLink, one datagram at a time: a truncated frame costs only its own datagram.

pymavlink's UDP connection feeds every datagram into one stream parser. A frame cut short
(a lost fragment, a sender that died mid-write, a fuzzer) stays in that parser and takes
the bytes of the datagrams after it as its missing tail: a ground station's next requests
were lost until the parser found its way back (issue 9, defect 9; docs/reliability.md).
A datagram is a whole unit on UDP (MAVLink over UDP never splits a frame across two), so
`DatagramReader` starts the parser afresh at each datagram, parses all of it, and turns
an unfinished tail into one BAD_DATA message (the link counts it in `bad_data`).

`per_datagram(conn)` installs the reader on a pymavlink UDP connection (`mavudp`: udpin,
udpout, udpbcast) and leaves streams (serial, TCP) as they are. The connection's parser
object is kept, so its dialect, MAVLink version and signing state stay what they were.

`bind_exclusively(conn)` re-binds a listening (udpin) connection's port without
SO_REUSEADDR, which pymavlink sets: as for the NMEA port (issue 9, defect 8), a second
process could otherwise bind the same port and take the datagrams meant for us (seen
between concurrent test runs that drew the same free port); a port already taken is
refused with a clear error.
"""
from __future__ import annotations

import errno
import socket
from collections import deque
from typing import Any

from autopilot.configio import ConfigError

from autopilot.mavlink_wire import dialect as M
from autopilot.mavlink_wire import mavutil

MAX_DATAGRAMS_PER_CALL = 64     # datagrams of only garbage read in one recv_msg() before giving up


def reset_parser(mav: Any) -> bytes:
    """Forget what the pymavlink parser holds (the MAVLink object's stream state); returns it.

    These are pymavlink 2.4's parser fields (MAVLink.__init__); tests/autopilot/links/mavlink/
    test_datagram.py fails if a pymavlink release changes their meaning.
    """
    pending = bytes(mav.buf[mav.buf_index:])
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = M.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False
    return pending


class DatagramReader:
    """`recv_msg()` for a pymavlink UDP connection, parsing each datagram on its own.

    Args:
        conn: a `mavutil.mavudp` connection (its `recv()` returns one datagram, or "").
    Attributes:
        datagrams: datagrams read. truncated: datagrams that ended inside a frame.
    """

    def __init__(self, conn: Any) -> None:
        self._conn = conn
        self._queue: deque[Any] = deque()
        self.datagrams = 0
        self.truncated = 0

    def recv_msg(self) -> Any | None:
        """The next message (BAD_DATA included, as pymavlink gives them), or None; never blocks."""
        conn = self._conn
        for _ in range(MAX_DATAGRAMS_PER_CALL):
            if self._queue:
                return self._queue.popleft()
            data = conn.recv()
            if not data:
                return None
            self.datagrams += 1
            if conn.first_byte:
                conn.auto_mavlink_version(data)
            mav = conn.mav
            reset_parser(mav)
            msgs = mav.parse_buffer(data) or []
            tail = reset_parser(mav)
            if tail:
                self.truncated += 1
                msgs.append(M.MAVLink_bad_data(tail, "truncated frame at the end of a datagram"))
            for msg in msgs:
                conn.post_message(msg)
            self._queue.extend(msgs)
        return self._queue.popleft() if self._queue else None


def per_datagram(conn: Any) -> Any:
    """Make a pymavlink UDP connection parse per datagram (module doc); other kinds unchanged.

    Returns:
        The same connection object (its `recv_msg` replaced by a DatagramReader's).
    """
    if isinstance(conn, mavutil.mavudp):
        conn.recv_msg = DatagramReader(conn).recv_msg
    return conn


def connection_fd(conn: Any) -> int | None:
    """The descriptor a pymavlink connection reads from, for the loop's selector; None when
    it has none to wait on (a test's in-memory pipe, a serial port without one, a TCP link
    being reconnected).

    udpin/udpout/udpbcast and tcp read their socket `port` (re-created by a TCP reconnect,
    so it is looked up here each time, not kept); tcpin its listening socket until a peer
    connects, then that connection (pymavlink keeps `fd` current); serial the port's
    descriptor (`fd`, None where pyserial has no fileno).
    """
    if isinstance(conn, (mavutil.mavudp, mavutil.mavtcp)):
        port = getattr(conn, "port", None)
        try:
            fd = port.fileno() if port is not None else -1
        except (OSError, ValueError):
            return None
        return fd if fd >= 0 else None
    fd = getattr(conn, "fd", None)
    return fd if isinstance(fd, int) and fd >= 0 else None


def bind_exclusively(conn: Any, url: str) -> Any:
    """Give a pymavlink udpin connection a socket of its own on the same address (module doc).

    Returns:
        The same connection (its `port` and `fd` replaced); other kinds unchanged.
    Raises:
        ConfigError: the address is in use by another socket.
    """
    if not (isinstance(conn, mavutil.mavudp) and conn.udp_server):
        return conn
    addr = conn.port.getsockname()
    conn.port.close()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(addr)
    except OSError as err:
        sock.close()
        if err.errno == errno.EADDRINUSE:
            raise ConfigError(f"{url!r}: {addr[0]}:{addr[1]} is already in use by another socket "
                              "(a second autopilot?); the port is bound exclusively") from err
        raise ConfigError(f"{url!r}: {err}") from err
    sock.setblocking(False)
    sock.set_inheritable(False)
    conn.port = sock
    conn.fd = sock.fileno()
    return conn
