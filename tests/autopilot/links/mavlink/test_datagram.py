"""Each UDP datagram is parsed on its own (links/mavlink/datagram.py; issue 9, defect 9).

A truncated MAVLink frame used to stay in pymavlink's parser and swallow the datagrams
after it: the vehicle was deaf while a ground station sent 20 requests/s. Real loopback
sockets and the connections the vehicle and the nav source open.
"""
from __future__ import annotations

import socket
import time

import pytest

from autopilot.links.mavlink.datagram import DatagramReader, per_datagram
from autopilot.links.mavlink.link import connect
from autopilot.mavlink_wire import dialect as M
from autopilot.mavlink_wire import mavutil
from hil.sitl.setup import free_port

TX = M.MAVLink(None, srcSystem=255, srcComponent=190)


def command(i: int) -> bytes:
    return M.MAVLink_command_long_message(1, 1, 512, 0, float(i), 0, 0, 0, 0, 0, 0).pack(TX)


def read_commands(conn, want: int) -> list[int]:
    """param1 of the COMMAND_LONGs received, until `want` of them or 1 s."""
    out: list[int] = []
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline and len(out) < want:
        m = conn.recv_msg()
        if m is None:
            time.sleep(0.002)
        elif m.get_type() == "COMMAND_LONG":
            out.append(int(m.param1))
    return out


FULL = command(0)
CUTS = [1, 2, 5, 9, 10, len(FULL) - 3, len(FULL) - 1]


@pytest.mark.parametrize("cut", CUTS)
def test_a_truncated_frame_costs_only_its_own_datagram(cut):
    port = free_port()
    conn = connect(f"udpin:127.0.0.1:{port}", 1)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.sendto(FULL[:cut], ("127.0.0.1", port))
        for i in range(20):
            tx.sendto(command(i), ("127.0.0.1", port))
        time.sleep(0.05)
        assert read_commands(conn, 20) == list(range(20))
    finally:
        tx.close()
        conn.close()


def test_several_frames_in_one_datagram_and_the_tail_counted():
    port = free_port()
    conn = per_datagram(mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1))
    reader = conn.recv_msg.__self__
    assert isinstance(reader, DatagramReader)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.sendto(command(1) + command(2) + FULL[:7], ("127.0.0.1", port))
        tx.sendto(command(3), ("127.0.0.1", port))
        time.sleep(0.05)
        assert read_commands(conn, 3) == [1, 2, 3]
        assert reader.datagrams == 2 and reader.truncated == 1
    finally:
        tx.close()
        conn.close()


def test_streams_are_left_alone(tmp_path):
    class Stream:                                     # not a mavudp: e.g. serial or TCP
        def recv_msg(self):
            return "untouched"

    s = Stream()
    assert per_datagram(s) is s and s.recv_msg() == "untouched"


def test_a_listening_port_is_bound_exclusively():
    from autopilot.configio import ConfigError
    port = free_port()
    conn = connect(f"udpin:127.0.0.1:{port}", 1)
    try:
        with pytest.raises(ConfigError, match="already in use"):
            connect(f"udpin:127.0.0.1:{port}", 1)           # pymavlink alone would share it
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.sendto(command(7), ("127.0.0.1", port))
        tx.close()
        assert read_commands(conn, 1) == [7]                 # still ours, and still read
    finally:
        conn.close()


# -- the descriptors the loop waits on (connection_fd) ---------------------------------------------

import os as _os
import socket as _socket

from autopilot.links.mavlink.datagram import connection_fd


def test_udp_tcp_and_serial_connections_have_descriptors():
    udpin = mavutil.mavlink_connection("udpin:127.0.0.1:0")
    udpout = mavutil.mavlink_connection("udpout:127.0.0.1:9")
    server = _socket.socket(_socket.AF_INET, _socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    tcp = mavutil.mavlink_connection(f"tcp:127.0.0.1:{server.getsockname()[1]}")
    master, slave = _os.openpty()
    serial_conn = mavutil.mavlink_connection(_os.ttyname(slave), baud=57600)
    try:
        assert connection_fd(udpin) == udpin.port.fileno()
        assert connection_fd(udpout) == udpout.port.fileno()
        assert connection_fd(tcp) == tcp.port.fileno()
        assert connection_fd(serial_conn) == serial_conn.port.fileno()
        assert all(fd >= 0 for fd in (connection_fd(udpin), connection_fd(tcp), connection_fd(serial_conn)))
    finally:
        for c in (udpin, udpout, tcp, serial_conn):
            c.close()
        server.close()
        _os.close(master)
        _os.close(slave)
    assert connection_fd(udpin) is None                # closed: nothing to wait on


def test_a_connection_without_a_descriptor_is_none():
    class Pipe:                                        # a test's in-memory connection
        pass
    assert connection_fd(Pipe()) is None
