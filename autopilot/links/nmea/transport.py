"""Byte transports of the NMEA source: non-blocking reads of datagrams, TCP or serial bytes.

`nav.url` picks one (docs/nmea.md, "Connecting a GPS compass"):

- `udpin:HOST:PORT`: `UdpTransport`, listens for datagrams (unicast or broadcast). pyserial
  has no UDP listener, so this one is a small socket of our own.
- everything else goes to pyserial's `serial_for_url` through `SerialTransport`: a device
  `/dev/ttyUSB0[,BAUD]`, `socket://HOST:PORT` (TCP client), `rfc2217://HOST:PORT`, `loop://`
  (tests). `tcp:HOST:PORT` is kept as another name for `socket://HOST:PORT`.

pyserial's `socket://` connects with a blocking 5 s timeout and sleeps 0.3 s when it closes,
and a device can be slow to open: `SerialTransport` therefore opens (and, after an error,
closes) the port on a short-lived helper thread, so `read()` never blocks the control loop.
Errors are counted in `failures` and retried after `nav.nmea.reconnect_s`; `restarts`
grows each time the port was opened again, so the source can drop a partial line.
"""
from __future__ import annotations

import errno
import logging
import math
import socket
import threading
from typing import Any, Protocol

import serial

from autopilot.clock import Clock
from autopilot.configio import ConfigError
from autopilot.links.nmea.config import NmeaConfig

log = logging.getLogger(__name__)


class Transport(Protocol):
    """Non-blocking byte source."""

    restarts: int          # times the input was opened again after its first open
    failures: int          # open/read errors (counted by the source as bad_data)

    def read(self) -> list[bytes]:
        """What has arrived since the last call (one item per datagram or read); never blocks."""
        ...

    def fileno(self) -> int | None:
        """The descriptor the bytes arrive on (the loop waits on it), None when there is none now."""
        ...

    def close(self) -> None:
        """Release the input (idempotent)."""
        ...


def _host_port(text: str, url: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    try:
        if not sep or not host:
            raise ValueError("expected HOST:PORT")
        p = int(port)
        if not 0 <= p <= 65535:
            raise ValueError(f"port {p}")
    except ValueError as err:
        raise ConfigError(f"nav.url {url!r}: {err}") from err
    return host, p


class UdpTransport:
    """Listens on HOST:PORT for datagrams (one or more sentences each, or pieces of one).

    The port is bound exclusively: no SO_REUSEADDR / SO_REUSEPORT, so a second process
    cannot bind it too and take half of the datagrams (Linux lets two UDP sockets share a
    port only when both ask for it); a port already taken fails the start.

    Raises:
        OSError: the address cannot be bound (open_transport makes it a ConfigError).
    """

    def __init__(self, host: str, port: int, max_datagrams: int = 256) -> None:
        self.restarts = self.failures = 0
        self._max = max_datagrams
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)

    @property
    def address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def fileno(self) -> int | None:
        fd = self._sock.fileno()
        return fd if fd >= 0 else None

    def read(self) -> list[bytes]:
        out = []
        for _ in range(self._max):
            try:
                out.append(self._sock.recv(65535))
            except (BlockingIOError, InterruptedError):
                break
        return out

    def close(self) -> None:
        self._sock.close()


def _close_quietly(port: Any) -> None:
    try:
        port.close()
    except (OSError, serial.SerialException) as err:
        log.debug("nmea: closing a failed port: %s", err)      # the failure itself is counted


class SerialTransport:
    """A serial port or pyserial URL (`serial_for_url`), read without blocking; reopens on error.

    Args:
        url: device path or pyserial URL. baud: serial speed [bit/s] (ignored by socket://).
        clock: times the retries. reconnect_s: wait after a failure before reopening [s].
    Raises:
        ConfigError: pyserial does not know the URL's scheme or settings.
    """

    def __init__(self, url: str, baud: int, clock: Clock, reconnect_s: float) -> None:
        self.restarts = self.failures = 0
        self._url, self._baud = url, baud
        self._clock = clock
        self._reconnect_s = reconnect_s
        self._next_try = -math.inf
        self._opened_once = False
        self._lock = threading.Lock()            # close() against an open finishing on the helper
        self._closed = False
        self._opening: tuple[threading.Thread, dict[str, Any]] | None = None
        self.port: Any = None                    # the open pyserial port, None while closed/opening
        self._start_open(clock.now(), first=True)

    @property
    def opening(self) -> bool:
        """True while an open runs on the helper thread."""
        return self._opening is not None

    def _start_open(self, now: float, first: bool = False) -> None:
        try:
            port = serial.serial_for_url(self._url, baudrate=self._baud, timeout=0, do_not_open=True)
        except ValueError as err:               # unknown URL scheme, bad settings: a config error
            if first:
                raise ConfigError(f"nav.url {self._url!r}: {err}") from err
            self._fail(now, str(err))
            return
        box: dict[str, Any] = {}

        def work() -> None:
            try:
                port.open()
            except Exception as err:   # noqa: BLE001  handed to read() on the loop thread, counted there
                box["error"] = err
                return
            with self._lock:
                if self._closed:                 # close() came while we were connecting
                    _close_quietly(port)
                else:
                    box["port"] = port

        thread = threading.Thread(target=work, name=f"nmea-open {self._url}", daemon=True)
        self._opening = (thread, box)
        thread.start()

    def _opened(self, now: float) -> bool:
        """Take over a finished open; True when the port is now open."""
        assert self._opening is not None
        thread, box = self._opening
        if thread.is_alive():
            return False
        self._opening = None
        if "port" not in box:
            self._fail(now, f"open: {box.get('error', 'closed')}")
            return False
        self.port = box["port"]
        if self._opened_once:
            self.restarts += 1
        self._opened_once = True
        log.info("nmea %s: open", self._url)
        return True

    def _fail(self, now: float, why: str) -> None:
        if self.port is not None:
            # off the loop thread: pyserial's socket:// sleeps 0.3 s in close()
            threading.Thread(target=_close_quietly, args=(self.port,), daemon=True).start()
        self.port = None
        self._next_try = now + self._reconnect_s
        self.failures += 1
        if self.failures <= 3 or self.failures % 100 == 0:
            log.warning("nmea %s: %s (failure %d, retry in %.1f s)", self._url, why,
                        self.failures, self._reconnect_s)

    def fileno(self) -> int | None:
        """The open port's descriptor; None while closed or opening (the loop polls then, and
        read() takes the open over), or for a pyserial URL without one (loop://)."""
        port = self.port
        if port is None or self._closed:
            return None
        try:
            fd = port.fileno()
        except (AttributeError, OSError, ValueError, NotImplementedError, serial.SerialException):
            return None
        return fd if isinstance(fd, int) and fd >= 0 else None

    def read(self) -> list[bytes]:
        if self._closed:
            return []
        now = self._clock.now()
        if self.port is None:
            if self._opening is None:
                if now >= self._next_try:
                    self._start_open(now)
                return []
            if not self._opened(now):
                return []
        out = []
        try:
            for _ in range(64):
                data = self.port.read(4096)
                if not data:
                    break
                out.append(bytes(data))
        except (OSError, serial.SerialException) as err:
            self._fail(now, f"read: {err}")
        return out

    def close(self) -> None:
        with self._lock:
            self._closed = True
            port, self.port = self.port, None
        if port is not None:
            port.close()


def pyserial_url(url: str, default_baud: int) -> tuple[str, int]:
    """`nav.url` -> (pyserial URL or device, baud [bit/s]) for everything but `udpin:`.

    `tcp:HOST:PORT` becomes `socket://HOST:PORT` (IPv6 literals bracketed); `DEVICE,BAUD`
    splits into the device and its speed; anything else passes unchanged with default_baud.

    Raises:
        ConfigError: malformed HOST:PORT or baud.
    """
    text = url.strip()
    if text.startswith("tcp:"):
        host, port = _host_port(text[4:], url)
        if ":" in host and not host.startswith("["):
            host = f"[{host}]"                              # IPv6 literal in a URL
        return f"socket://{host}:{port}", default_baud
    if "://" not in text and "," in text:                    # /dev/ttyUSB0,38400
        device, baud_text = text.rsplit(",", 1)
        try:
            return device, int(baud_text)
        except ValueError as err:
            raise ConfigError(f"nav.url {url!r}: baud {baud_text!r}") from err
    return text, default_baud


def open_transport(url: str, cfg: NmeaConfig, clock: Clock) -> Transport:
    """The transport named by `url` (`nav.url`, see module doc).

    Args:
        url: `nav.url`. cfg: `nav.nmea` (baud, reconnect_s). clock: times the retries.
    Raises:
        ConfigError: malformed URL, UDP port that cannot be bound, unknown pyserial scheme.
    """
    text = url.strip()
    if text.startswith(("udpin:", "udp:")):
        host, port = _host_port(text.split(":", 1)[1], url)
        try:
            return UdpTransport(host, port)
        except OSError as err:
            if err.errno == errno.EADDRINUSE:
                raise ConfigError(f"nav.url {url!r}: {host}:{port} is already in use by another "
                                  "socket (a second autopilot or NMEA reader?); the NMEA port is "
                                  "bound exclusively") from err
            raise ConfigError(f"nav.url {url!r}: {err}") from err
    if text.startswith(("udpout:", "tcpin:")):
        raise ConfigError(f"nav.url {url!r}: NMEA input listens on udpin: or connects with tcp:")
    port_url, baud = pyserial_url(text, cfg.baud)
    return SerialTransport(port_url, baud, clock, cfg.reconnect_s)
