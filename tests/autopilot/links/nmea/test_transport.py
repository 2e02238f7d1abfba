"""NMEA byte transports on real loopback sockets and pyserial URLs: UDP datagrams, TCP through
pyserial's socket:// (reassembly, reconnect, an open that hangs does not block), loop://, a
missing device, and malformed URLs (docs/nmea.md, "Connecting a GPS compass")."""
from __future__ import annotations

import socket
import sys
from pathlib import Path

import pytest

from autopilot.clock import ManualClock
from autopilot.configio import ConfigError
from autopilot.links.nmea.transport import SerialTransport, UdpTransport, pyserial_url

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from nmea_helpers import GGA, HDT, RMC, lines, opened, poll  # noqa: E402


@pytest.mark.parametrize("url", ["udpin:nohostport", "udpin:127.0.0.1:99999", "tcp:host:port",
                                 "udpout:127.0.0.1:10110", "nosuchscheme://x", "/dev/ttyUSB0,fast"])
def test_bad_urls_are_config_errors(url):
    with pytest.raises(ConfigError):
        opened(url=url)


@pytest.mark.parametrize("url, expected", [
    ("tcp:127.0.0.1:10110", ("socket://127.0.0.1:10110", 4800)),   # the old name of pyserial's socket://
    ("tcp:::1:10110", ("socket://[::1]:10110", 4800)),
    (" socket://127.0.0.1:10110", ("socket://127.0.0.1:10110", 4800)),
    ("/dev/ttyUSB7,38400", ("/dev/ttyUSB7", 38400)),
    ("/dev/serial/by-id/usb-FTDI-if00", ("/dev/serial/by-id/usb-FTDI-if00", 4800)),
    ("loop://", ("loop://", 4800)),
])
def test_tcp_and_device_urls_go_to_pyserial(url, expected):
    assert pyserial_url(url, 4800) == expected


def test_udp_datagrams_with_split_and_multiple_sentences():
    clock = ManualClock(0.0)
    src = opened(clock, url="udpin:127.0.0.1:0")
    assert isinstance(src.transport, UdpTransport)
    port = src.transport.address[1]
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        data = lines(GGA, HDT)
        tx.sendto(data[:25], ("127.0.0.1", port))           # GGA split across two datagrams
        tx.sendto(data[25:], ("127.0.0.1", port))
        tx.sendto(b"\xff\xfe garbage\n", ("127.0.0.1", port))
        assert poll(src, lambda: src.stats.received == 3)
        assert (src.stats.accepted, src.stats.rejected) == (2, 1)
        assert src.latest(0.0) is not None
    finally:
        tx.close()
        src.close()


def test_tcp_client_reassembles_and_reconnects():
    clock = ManualClock(0.0)
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    server.settimeout(3.0)
    port = server.getsockname()[1]
    src = opened(clock, url=f"tcp:127.0.0.1:{port}", reconnect_s=1.0)
    assert isinstance(src.transport, SerialTransport)        # pyserial's socket:// underneath
    try:
        conn, _ = server.accept()                          # the helper thread connects
        # pyserial empties its input when the open completes: send only after that
        assert poll(src, lambda: src.transport.port is not None)
        data = lines(RMC, HDT)
        conn.sendall(data[:30])
        assert poll(src, lambda: src.stats.received == 0 and src.transport.port is not None)
        conn.sendall(data[30:] + b"$GPHDT,12")              # a partial line, then the peer goes away
        assert poll(src, lambda: src.stats.accepted == 2)
        conn.close()
        assert poll(src, lambda: src.transport.failures == 1)
        assert src.stats.bad_data == 1
        clock.advance(1.5)                                 # reconnect after nav.nmea.reconnect_s
        src.service()
        conn2, _ = server.accept()
        assert poll(src, lambda: src.transport.port is not None)
        conn2.sendall(lines(HDT))
        assert poll(src, lambda: src.stats.accepted == 3)
        assert src.stats.reconnects == 1 and src.stats.rejected_by == {"truncated": 1}
        conn2.close()
    finally:
        src.close()
        server.close()


def test_a_tcp_connect_that_hangs_does_not_block_service():
    """A server whose accept queue is full drops our SYN: pyserial's connect waits its 5 s
    timeout on the helper thread while service() keeps returning (the loop goes on)."""
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(0)                                       # room for one pending connection
    filler = socket.create_connection(server.getsockname(), timeout=3.0)
    src = opened(url=f"tcp:127.0.0.1:{server.getsockname()[1]}", reconnect_s=1.0)
    try:
        src.service()
        assert src.transport.opening                       # service() returned with the connect under way
        assert not poll(src, lambda: not src.transport.opening, timeout_s=0.5)   # still hanging, not blocking
        assert src.stats.bad_data == 0 and src.latest(0.0) is None
    finally:
        src.close()                                        # the helper closes the port if it ever connects
        filler.close()
        server.close()
    src.service()                                          # after close: nothing, no raise


def test_serial_loop_url_and_missing_device():
    clock = ManualClock(0.0)
    src = opened(clock, url="loop://", baud=38400)
    try:
        assert poll(src, lambda: src.transport.port is not None)
        assert src.transport.port.baudrate == 38400
        data = lines(GGA, HDT)
        src.transport.port.write(data[:10])
        src.service()
        src.transport.port.write(data[10:])
        src.service()
        assert src.stats.accepted == 2 and src.latest(0.0) is not None
    finally:
        src.close()
    # a device that is not there (yet) is retried, counted, never raised
    gone = opened(clock, url="/dev/does-not-exist-nmea,4800", reconnect_s=1.0)
    assert poll(gone, lambda: not gone.transport.opening)
    assert gone.stats.bad_data == 1 and gone.latest(0.0) is None
    gone.service()
    assert gone.stats.bad_data == 1                        # no retry before reconnect_s
    clock.advance(1.5)
    assert poll(gone, lambda: gone.stats.bad_data == 2)
    gone.close()


def test_udp_port_is_bound_exclusively():
    # issue 9, defect 8: with SO_REUSEADDR a second listener bound the same port and the
    # datagrams were split between the two processes
    first = opened(url="udpin:127.0.0.1:0")
    port = first.transport.address[1]
    try:
        with pytest.raises(ConfigError, match=f"127.0.0.1:{port} is already in use"):
            opened(url=f"udpin:127.0.0.1:{port}")
        plain = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        plain.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        with pytest.raises(OSError):
            plain.bind(("127.0.0.1", port))              # nor can anyone else share it
        plain.close()
    finally:
        first.close()
