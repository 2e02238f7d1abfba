"""Position and heading input over NMEA 0183 (docs/nmea.md): GNSS receivers, GPS compasses, gyros.

Selected with `nav.source: nmea`; `nav.url` names the port: `udpin:HOST:PORT` (listen for
datagrams, also broadcast), `tcp:HOST:PORT` (client, reconnects), `/dev/ttyUSB0[,BAUD]` or
a pyserial URL (`loop://`, `socket://HOST:PORT`, `rfc2217://...`; opened with
`serial_for_url`).

Layers, as STYLE.md §6 wants them:

- pure functions: `LineAssembler` (bytes of datagrams/reads -> lines, bounded),
  `split_sentences` (a line -> one piece per start character, so glued sentences are
  parsed on their own), `parse_sentence` (one piece -> an `Outcome`: accepted with typed
  samples, invalid (the device says "no data"), ignored (not for us) or rejected (bad
  input)). pynmea2 does framing, checksum and fields; we add the validity rules of
  nmea.md §4 and the range checks of §5.
- `NmeaNavSource`: a thin transport + state class implementing `NavSource`. It keeps the
  newest valid sample per quantity (position, SOG/COG, heading per priority rank, rate of
  turn), each with its receipt stamp from the Clock, and makes a NavState only when
  position and heading are both fresh; otherwise `latest()` returns None and `status` /
  `why` say which quantity is missing, stale or invalid (with counters in `stats`).

Heading priority (nmea.md §7.6): rank 0 true heading (THS mode A, HDT) > rank 1 HDG with
the variation in the sentence > rank 2 HDM, or HDG without variation, corrected with the
newest variation received (RMC/HDG) or else `nav.nmea_variation_deg`. The best fresh rank
wins; a lower rank takes over when a better one goes stale (failover) and gives back when
it returns.

Bad input never raises: it is counted in `NmeaStats` and logged at a limited rate.
"""
from __future__ import annotations

import dataclasses
import errno
import json
import logging
import math
import re
import select
import socket
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import pynmea2

from autopilot.clock import Clock
from autopilot.configio import ConfigError
from autopilot.geo import LocalFrame
from autopilot.links.mavlink_nav import NavConfig, NavStats
from autopilot.types import NavState
from autopilot.units import KNOT_MPS

log = logging.getLogger(__name__)

# pynmea2 1.19.0 has no THS (upstream master has, with the same field names). Defining the
# subclass registers it with pynmea2's parser (nmea.md §8.4); done only when missing, so
# a later pynmea2 keeps its own class and this module reads it the same way.
if "THS" not in pynmea2.TalkerSentence.sentence_types:
    class THS(pynmea2.TalkerSentence):
        """THS, true heading and status: `$--THS,x.x,a*hh` (mode A/E/M/S/V)."""

        fields = (("True heading", "heading", float), ("Mode indicator", "status"))


FAA_VALID = frozenset("ADFRP")        # autonomous, differential, RTK float/integer, precise
GGA_VALID = frozenset(range(1, 6))    # 6 dead reckoning, 7 manual, 8 simulation: not a fix
STANDARD_MAX_CHARS = 80               # 82 with CR LF: longer ones are counted, not rejected

Kind = Literal["accepted", "invalid", "ignored", "rejected"]


# --- samples ------------------------------------------------------------------------------
@dataclass(frozen=True)
class PositionFix:
    stamp_s: float            # clock time at receipt
    lat_deg: float
    lon_deg: float
    sentence: str             # talker + type, e.g. "GPGGA"


@dataclass(frozen=True)
class GroundVelocity:
    stamp_s: float
    sog_mps: float
    cog_rad: float | None     # None: course empty (typical when nearly stopped)
    sentence: str


@dataclass(frozen=True)
class HeadingFix:
    stamp_s: float
    heading_rad: float        # true heading, [0, 2 pi)
    rank: int                 # 0 true (THS/HDT), 1 HDG + own variation, 2 magnetic + other variation
    sentence: str


@dataclass(frozen=True)
class TurnRate:
    stamp_s: float
    yaw_rate_rad_s: float     # positive: bow to starboard
    sentence: str


@dataclass(frozen=True)
class Outcome:
    """What one sentence gave (see module doc for the four kinds)."""

    kind: Kind
    reason: str = ""                          # counter key: "RMC status V", "checksum", "GSV" ...
    sentence: str = ""
    quantity: str = ""                        # position / velocity / heading / rate (for invalid)
    position: PositionFix | None = None
    velocity: GroundVelocity | None = None
    heading: HeadingFix | None = None
    rate: TurnRate | None = None
    variation_deg: float | None = None        # magnetic variation carried by RMC/HDG, E positive


class _Invalid(Exception):
    """The sentence is well formed but its flags/fields say: no valid data."""

    def __init__(self, reason: str, quantity: str) -> None:
        super().__init__(reason)
        self.reason, self.quantity = reason, quantity


class _Malformed(ValueError):
    """A field does not convert or is out of its range although the checksum is right."""


# --- framing ------------------------------------------------------------------------------
class LineAssembler:
    """Bytes as they arrive (datagrams, TCP/serial reads) -> complete lines.

    A line split across reads is reassembled; a line longer than `max_line_bytes` without
    a newline is dropped up to the next newline and counted in `overflows` (binary noise
    cannot grow the buffer).
    """

    def __init__(self, max_line_bytes: int) -> None:
        self.max_line_bytes = max_line_bytes
        self._buf = b""
        self._discarding = False
        self.overflows = 0

    def feed(self, data: bytes) -> list[bytes]:
        """Add data; return the lines it completed (without the LF; CR is left for the caller)."""
        parts = data.split(b"\n")
        tail = parts.pop()
        lines: list[bytes] = []
        if parts:
            if self._discarding:
                self._discarding = False
                parts = parts[1:]                       # the end of an overlong line
            else:
                parts[0] = self._buf + parts[0]
            self._buf = b""
            lines = parts
        if not self._discarding:
            self._buf += tail
            if len(self._buf) > self.max_line_bytes:
                self._buf = b""
                self._discarding = True
                self.overflows += 1
        return lines

    def reset(self) -> bytes:
        """Forget the partial line (connection restarted); return what was pending."""
        pending, self._buf, self._discarding = self._buf, b"", False
        return pending


_START = re.compile(r"(?:\\[^\\$!]*\\)?[$!]")     # optional IEC 61162-450 tag block, then $ or !
_PRINTABLE = re.compile(r"[\x20-\x7e]*")


def split_sentences(line: str) -> list[str]:
    """Cut a line before every start character (`$`, `!`, or a tag block `\\...\\` before one).

    Receivers that reset mid-sentence glue a truncated sentence to the next one
    (`$GPGSA,A,1,,*1E$GPRMC,...`); each piece is parsed on its own. Text before the
    first start character is returned as a piece too (it is garbage, and counted).
    Whitespace around pieces is stripped; empty pieces are dropped.
    """
    cuts = [m.start() for m in _START.finditer(line)]
    if not cuts or cuts[0] != 0:
        cuts.insert(0, 0)
    pieces = (line[a:b].strip() for a, b in zip(cuts, cuts[1:] + [len(line)]))
    return [p for p in pieces if p]


# --- field helpers ------------------------------------------------------------------------
def _number(value: Any) -> float | None:
    """A pynmea2 field value (float, Decimal, str or None) -> float or None (empty).

    pynmea2 returns the raw string when a conversion fails (nmea.md §8.5): that is malformed.
    """
    if value is None or value == "":
        return None
    try:
        x = float(value)
    except (TypeError, ValueError) as err:
        raise _Malformed(f"not a number: {value!r}") from err
    if not math.isfinite(x):
        raise _Malformed(f"not finite: {value!r}")
    return x


def _signed(value: Any, direction: str) -> float | None:
    """Variation/deviation value + E/W -> signed degrees (E positive); None when unknown."""
    x = _number(value)
    if x is None or direction not in ("E", "W"):
        return None
    if not 0.0 <= x <= 180.0:
        raise _Malformed(f"variation/deviation {value!r} out of range")
    return x if direction == "E" else -x


def _position(msg: Any, stamp_s: float, sentence: str) -> PositionFix:
    """Latitude/longitude of a GGA/RMC/GLL whose flags are already checked (nmea.md §5)."""
    if not msg.lat or not msg.lon:
        raise _Invalid(f"{msg.sentence_type} position empty", "position")
    if msg.lat_dir not in ("N", "S") or msg.lon_dir not in ("E", "W"):
        raise _Invalid(f"{msg.sentence_type} hemisphere missing", "position")
    lat, lon = msg.latitude, msg.longitude            # pynmea2: ValueError when not ddmm.mm
    if float(msg.lat) % 100.0 >= 60.0 or float(msg.lon) % 100.0 >= 60.0:
        raise _Malformed(f"minutes >= 60: {msg.lat} {msg.lon}")
    if abs(lat) > 90.0 or abs(lon) > 180.0:
        raise _Malformed(f"out of range: {lat} {lon}")
    if lat == 0.0 and lon == 0.0:                     # zero-filled: a no-fix receiver
        raise _Invalid(f"{msg.sentence_type} position (0, 0)", "position")
    return PositionFix(stamp_s, lat, lon, sentence)


def _velocity(sog_kn: Any, cog_deg: Any, stamp_s: float, sentence: str) -> GroundVelocity | None:
    sog, cog = _number(sog_kn), _number(cog_deg)
    if sog is None:
        return None
    if sog < 0.0 or (cog is not None and not 0.0 <= cog <= 360.0):
        raise _Malformed(f"SOG/COG out of range: {sog_kn!r} {cog_deg!r}")
    return GroundVelocity(stamp_s, sog * KNOT_MPS, None if cog is None else math.radians(cog % 360.0),
                          sentence)


def _heading_deg(msg: Any, unit_field: str, unit: str) -> float:
    """Heading field of HDT/HDM/HDG/THS in [0, 360], checked (empty means no heading)."""
    h = _number(msg.heading)
    name = msg.sentence_type
    if h is None:
        raise _Invalid(f"{name} empty", "heading")
    if unit_field and getattr(msg, unit_field) not in (unit, ""):
        raise _Malformed(f"{name} unit {getattr(msg, unit_field)!r}")
    if not 0.0 <= h <= 360.0:
        raise _Invalid(f"{name} out of range", "heading")
    return h


def _check_mode(name: str, mode: str | None, quantity: str) -> None:
    if mode and mode not in FAA_VALID:
        raise _Invalid(f"{name} mode {mode}", quantity)


def _true_heading(h_deg: float, stamp_s: float, rank: int, sentence: str) -> HeadingFix:
    return HeadingFix(stamp_s, math.radians(h_deg % 360.0), rank, sentence)


# --- one handler per sentence type ----------------------------------------------------------
def _gga(msg: Any, stamp_s: float, name: str, _var: float | None) -> Outcome:
    q = msg.gps_qual
    if q is None:
        raise _Invalid("GGA quality empty", "position")
    if not isinstance(q, int):
        raise _Malformed(f"GGA quality {q!r}")
    if q not in GGA_VALID:
        raise _Invalid(f"GGA quality {q}", "position")
    return Outcome("accepted", sentence=name, position=_position(msg, stamp_s, name))


def _rmc(msg: Any, stamp_s: float, name: str, _var: float | None) -> Outcome:
    mode, var_dir = msg.mode_indicator, msg.mag_var_dir
    if not mode and len(msg.data) == 11 and var_dir not in ("", "E", "W"):
        mode, var_dir = var_dir, ""        # Saab R4: one field short, the mode sits in f11
    if msg.status != "A":
        raise _Invalid(f"RMC status {msg.status or 'empty'}", "position")
    _check_mode("RMC", mode, "position")
    # nav status f13 (NMEA 4.10): S safe, C caution, U unsafe; V = "equipment does not provide
    # a navigational status" (IEC 61162-1), which says nothing about the fix (docs/nmea.md)
    if msg.nav_status == "U":
        raise _Invalid("RMC nav status U", "position")
    pos = _position(msg, stamp_s, name)
    return Outcome("accepted", sentence=name, position=pos,
                   velocity=_velocity(msg.spd_over_grnd, msg.true_course, stamp_s, name),
                   variation_deg=_signed(msg.mag_variation, var_dir))


def _gll(msg: Any, stamp_s: float, name: str, _var: float | None) -> Outcome:
    if msg.status != "A":
        raise _Invalid(f"GLL status {msg.status or 'empty'}", "position")
    _check_mode("GLL", msg.faa_mode, "position")
    return Outcome("accepted", sentence=name, position=_position(msg, stamp_s, name))


def _vtg(msg: Any, stamp_s: float, name: str, _var: float | None) -> Outcome:
    if len(msg.data) == 4:                  # old form: true, magnetic, knots, km/h (no letters)
        vel = _velocity(msg.mag_track, msg.true_track, stamp_s, name)
    else:
        _check_mode("VTG", msg.faa_mode, "velocity")
        sog_kn: Any = msg.spd_over_grnd_kts
        if _number(sog_kn) is None and _number(msg.spd_over_grnd_kmph) is not None:
            sog_kn = _number(msg.spd_over_grnd_kmph) / 1.852
        vel = _velocity(sog_kn, msg.true_track, stamp_s, name)
    if vel is None:
        raise _Invalid("VTG empty", "velocity")
    return Outcome("accepted", sentence=name, velocity=vel)


def _hdt(msg: Any, stamp_s: float, name: str, _var: float | None) -> Outcome:
    h = _heading_deg(msg, "hdg_true", "T")
    return Outcome("accepted", sentence=name, heading=_true_heading(h, stamp_s, 0, name))


def _ths(msg: Any, stamp_s: float, name: str, _var: float | None) -> Outcome:
    if msg.status != "A":                   # E estimated, M manual, S simulator, V invalid
        raise _Invalid(f"THS mode {msg.status or 'empty'}", "heading")
    h = _heading_deg(msg, "", "")
    return Outcome("accepted", sentence=name, heading=_true_heading(h, stamp_s, 0, name))


def _hdg(msg: Any, stamp_s: float, name: str, var: float | None) -> Outcome:
    h = _heading_deg(msg, "", "")
    deviation = _signed(msg.deviation, msg.dev_dir) or 0.0    # empty: compensated sensor (docs)
    own = _signed(msg.variation, msg.var_dir)
    if own is not None:
        return Outcome("accepted", sentence=name, variation_deg=own,
                       heading=_true_heading(h + deviation + own, stamp_s, 1, name))
    if var is None:
        raise _Invalid("HDG without variation", "heading")
    return Outcome("accepted", sentence=name, heading=_true_heading(h + deviation + var, stamp_s, 2, name))


def _hdm(msg: Any, stamp_s: float, name: str, var: float | None) -> Outcome:
    h = _heading_deg(msg, "magnetic", "M")
    if var is None:
        raise _Invalid("HDM without variation", "heading")
    return Outcome("accepted", sentence=name, heading=_true_heading(h + var, stamp_s, 2, name))


def _rot(msg: Any, stamp_s: float, name: str, _var: float | None) -> Outcome:
    if msg.status != "A":
        raise _Invalid(f"ROT status {msg.status or 'empty'}", "rate")
    rate = _number(msg.rate_of_turn)        # degrees per minute, a str in pynmea2
    if rate is None:
        raise _Invalid("ROT empty", "rate")
    return Outcome("accepted", sentence=name, rate=TurnRate(stamp_s, math.radians(rate / 60.0), name))


HANDLERS = {"GGA": _gga, "RMC": _rmc, "GLL": _gll, "VTG": _vtg, "HDT": _hdt, "THS": _ths,
            "HDG": _hdg, "HDM": _hdm, "ROT": _rot}


def parse_sentence(text: str, stamp_s: float, *, require_checksum: bool = True,
                   max_chars: int = 256, variation_deg: float | None = None) -> Outcome:
    """Turn one sentence (a piece from `split_sentences`) into an Outcome; never raises.

    Args:
        text: one sentence, CR/LF stripped. stamp_s: clock time of its receipt [s].
        require_checksum: reject a sentence without `*hh` (nmea.md §7.2).
        max_chars: longer sentences are rejected as overlong.
        variation_deg: magnetic variation known from elsewhere (E positive), for HDM and
            HDG without their own; None = unknown.
    Returns:
        The Outcome: `accepted` with its samples, `invalid` (flags or empty fields say no
        data; `quantity` names what), `ignored` (well formed, not used) or `rejected`.
    """
    if not _PRINTABLE.fullmatch(text):
        return Outcome("rejected", "binary")
    if text[0] == "\\":                                       # tag block: strip (nmea.md §1)
        end = text.find("\\", 1)
        text = text[end + 1:] if end > 0 else ""
        if not text:
            return Outcome("rejected", "no start")
    if text[0] not in "$!":
        return Outcome("rejected", "no start")
    if len(text) > max_chars:
        return Outcome("rejected", "too long")
    if text[0] == "!":
        return Outcome("ignored", "encapsulated (AIS)")
    try:
        msg = pynmea2.parse(text, check=require_checksum)
    except pynmea2.ChecksumError:
        return Outcome("rejected", "checksum" if "*" in text else "no checksum")
    except pynmea2.SentenceTypeError:                         # checksum was right: unknown type
        return Outcome("ignored", f"unknown {text[3:6]}")
    except Exception:   # noqa: BLE001  ParseError, and IndexError from short $PASH/$PASHR (counted)
        return Outcome("rejected", "unparseable")
    if isinstance(msg, pynmea2.ProprietarySentence):
        return Outcome("ignored", f"P{msg.manufacturer}")
    if not isinstance(msg, pynmea2.TalkerSentence):
        return Outcome("ignored", "query")
    name = f"{msg.talker}{msg.sentence_type}"
    handler = HANDLERS.get(msg.sentence_type)
    if handler is None:
        return Outcome("ignored", msg.sentence_type, name)
    try:
        return handler(msg, stamp_s, name, variation_deg)
    except _Invalid as inv:
        return Outcome("invalid", inv.reason, name, inv.quantity)
    except Exception as err:   # noqa: BLE001  malformed field with a right checksum (counted)
        log.debug("nmea %s malformed: %s", name, err)
        return Outcome("rejected", "malformed", name)


# --- counters -----------------------------------------------------------------------------
@dataclass
class NmeaStats(NavStats):
    """Counters of the NMEA input; received = accepted + invalid + ignored + rejected.

    Meanings here: `received` sentences (pieces of non-blank lines), `accepted` sentences
    whose data was taken, `invalid` sentences of a used type whose flags/empty fields say
    "no data" (RMC V, GGA 0, ...), `ignored` well-formed sentences not used (GSV, $P...,
    AIS), `rejected` bad input (checksum, garbage, truncated, binary, overlong, malformed),
    `bad_data` transport errors (socket/serial). The *_stale/*_invalid/*_missing counters
    count transitions of latest() into that state; `stale_events` any valid -> none.
    """

    invalid: int = 0
    missing_checksum_accepted: int = 0      # with nav.nmea_require_checksum false
    long_sentences: int = 0                 # accepted although longer than 82 characters
    reconnects: int = 0                     # TCP/serial reopened
    heading_source_changes: int = 0
    position_stale: int = 0
    position_invalid: int = 0
    heading_stale: int = 0
    heading_invalid: int = 0
    rejected_by: dict[str, int] = field(default_factory=dict)
    invalid_by: dict[str, int] = field(default_factory=dict)
    ignored_by: dict[str, int] = field(default_factory=dict)
    accepted_by: dict[str, int] = field(default_factory=dict)


def _bump(d: dict[str, int], key: str) -> None:
    d[key] = d.get(key, 0) + 1


# --- transports ---------------------------------------------------------------------------
class Transport(Protocol):
    """Non-blocking byte source; `restarts` grows when the connection was reopened."""

    restarts: int
    failures: int

    def read(self) -> list[bytes]: ...

    def close(self) -> None: ...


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
    """Listens on HOST:PORT for datagrams (one or more sentences each, or pieces of one)."""

    def __init__(self, host: str, port: int, max_datagrams: int = 256) -> None:
        self.restarts = self.failures = 0
        self._max = max_datagrams
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.bind((host, port))
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)

    @property
    def address(self) -> tuple[str, int]:
        return self._sock.getsockname()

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


class TcpTransport:
    """TCP client to a multiplexer/GPS server; connects without blocking and reconnects."""

    def __init__(self, host: str, port: int, clock: Clock, reconnect_s: float,
                 connect_timeout_s: float = 5.0) -> None:
        self.restarts = self.failures = 0
        self._addr = (host, port)
        self._clock = clock
        self._reconnect_s = reconnect_s
        self._timeout_s = connect_timeout_s
        self._sock: socket.socket | None = None
        self._connecting_since: float | None = None
        self._next_try = -math.inf
        self._opened_once = False

    def _open(self, now: float) -> None:
        try:
            infos = socket.getaddrinfo(self._addr[0], self._addr[1], socket.AF_UNSPEC, socket.SOCK_STREAM)
            family, kind, proto, _, addr = infos[0]
            sock = socket.socket(family, kind, proto)
        except OSError as err:
            self._fail(now, f"resolve: {err}")
            return
        sock.setblocking(False)
        rc = sock.connect_ex(addr)
        if rc not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
            sock.close()
            self._fail(now, f"connect: {errno.errorcode.get(rc, rc)}")
            return
        self._sock, self._connecting_since = sock, now

    def _fail(self, now: float, why: str) -> None:
        if self._sock is not None:
            self._sock.close()
        self._sock, self._connecting_since = None, None
        self._next_try = now + self._reconnect_s
        self.failures += 1
        if self.failures <= 3 or self.failures % 100 == 0:
            log.warning("nmea tcp %s:%d: %s (failure %d, retry in %.1f s)", *self._addr, why,
                        self.failures, self._reconnect_s)

    def read(self) -> list[bytes]:
        now = self._clock.now()
        if self._sock is None:
            if now >= self._next_try:
                self._open(now)
            return []
        if self._connecting_since is not None:
            _r, w, x = select.select([], [self._sock], [self._sock], 0)
            if not w and not x:
                if now - self._connecting_since > self._timeout_s:
                    self._fail(now, "connect timeout")
                return []
            err = self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err:
                self._fail(now, f"connect: {errno.errorcode.get(err, err)}")
                return []
            self._connecting_since = None
            if self._opened_once:
                self.restarts += 1
            self._opened_once = True
            log.info("nmea tcp %s:%d: connected", *self._addr)
        out = []
        for _ in range(256):
            try:
                data = self._sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as err:
                self._fail(now, f"recv: {err}")
                break
            if not data:
                self._fail(now, "closed by peer")
                break
            out.append(data)
        return out

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class SerialTransport:
    """A serial port or pyserial URL (serial_for_url), read without blocking; reopens on error."""

    def __init__(self, url: str, baud: int, clock: Clock, reconnect_s: float) -> None:
        try:
            import serial               # pyserial: only needed for serial inputs
        except ImportError as err:
            raise ConfigError(f"nav.url {url!r}: serial input needs pyserial") from err
        self._serial = serial
        self.restarts = self.failures = 0
        self._url, self._baud = url, baud
        self._clock = clock
        self._reconnect_s = reconnect_s
        self._next_try = -math.inf
        self._opened_once = False
        self.port: Any = None
        self._open(clock.now(), first=True)

    def _open(self, now: float, first: bool = False) -> None:
        try:
            self.port = self._serial.serial_for_url(self._url, baudrate=self._baud, timeout=0)
        except ValueError as err:       # unknown URL scheme, bad settings: a config error
            if first:
                raise ConfigError(f"nav.url {self._url!r}: {err}") from err
            self._fail(now, str(err))
            return
        except (OSError, self._serial.SerialException) as err:   # device not there (yet)
            self._fail(now, str(err))
            return
        if self._opened_once:
            self.restarts += 1
        self._opened_once = True

    def _fail(self, now: float, why: str) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except (OSError, self._serial.SerialException):
                pass                    # closing a port that already failed; the failure is counted
        self.port = None
        self._next_try = now + self._reconnect_s
        self.failures += 1
        if self.failures <= 3 or self.failures % 100 == 0:
            log.warning("nmea serial %s: %s (failure %d, retry in %.1f s)", self._url, why,
                        self.failures, self._reconnect_s)

    def read(self) -> list[bytes]:
        now = self._clock.now()
        if self.port is None:
            if now >= self._next_try:
                self._open(now)
            return []
        out = []
        try:
            for _ in range(64):
                data = self.port.read(4096)
                if not data:
                    break
                out.append(bytes(data))
        except (OSError, self._serial.SerialException) as err:
            self._fail(now, f"read: {err}")
        return out

    def close(self) -> None:
        if self.port is not None:
            self.port.close()
            self.port = None


def open_transport(cfg: NavConfig, clock: Clock) -> Transport:
    """The transport named by `cfg.url` (see module doc).

    Raises:
        ConfigError: malformed URL, UDP port that cannot be bound, unknown pyserial scheme.
    """
    url = cfg.url.strip()
    if url.startswith(("udpin:", "udp:")):
        host, port = _host_port(url.split(":", 1)[1], url)
        try:
            return UdpTransport(host, port)
        except OSError as err:
            raise ConfigError(f"nav.url {url!r}: {err}") from err
    if url.startswith("tcp:"):
        host, port = _host_port(url[4:], url)
        return TcpTransport(host, port, clock, cfg.nmea_reconnect_s)
    if url.startswith(("udpout:", "tcpin:")):
        raise ConfigError(f"nav.url {url!r}: NMEA input listens on udpin: or connects with tcp:")
    baud = cfg.nmea_baud
    if "://" not in url and "," in url:                   # /dev/ttyUSB0,38400
        url, text = url.rsplit(",", 1)
        try:
            baud = int(text)
        except ValueError as err:
            raise ConfigError(f"nav.url {cfg.url!r}: baud {text!r}") from err
    return SerialTransport(url, baud, clock, cfg.nmea_reconnect_s)


# --- the source ---------------------------------------------------------------------------
_QUANTITY_OF = {"GGA": "position", "RMC": "position", "GLL": "position", "VTG": "velocity",
                "HDT": "heading", "THS": "heading", "HDG": "heading", "HDM": "heading", "ROT": "rate"}


@dataclass(frozen=True)
class _Judgement:
    state: Literal["ok", "missing", "stale", "invalid"]
    why: str


class NmeaNavSource:
    """NavSource over NMEA 0183 (see module doc).

    Args:
        cfg: the `nav:` section (url and the nmea_* fields). clock: the control clock
            (receipt stamps; monotonic on the boat).
        transport: an open Transport (tests), else one is opened from cfg.url.
    Raises:
        ConfigError: see open_transport.
    """

    def __init__(self, cfg: NavConfig, clock: Clock, transport: Transport | None = None) -> None:
        self.cfg = cfg
        self._clock = clock
        self.transport = transport if transport is not None else open_transport(cfg, clock)
        self._restarts = self.transport.restarts
        self._lines = LineAssembler(max(1024, 4 * cfg.nmea_max_line_chars))
        self._frame = (LocalFrame(cfg.origin_lat_deg, cfg.origin_lon_deg)
                       if cfg.origin_lat_deg is not None and cfg.origin_lon_deg is not None else None)
        self._pos: PositionFix | None = None
        self._vel: GroundVelocity | None = None
        self._headings: dict[int, HeadingFix] = {}
        self._rate: TurnRate | None = None
        self._variation_rx_deg: float | None = None      # newest variation from RMC/HDG
        self._invalid: dict[str, tuple[float, str]] = {}  # quantity -> (stamp, reason), newest
        self._cache_key: tuple[Any, ...] = ()
        self._cache: NavState | None = None
        self._states = {"position": "missing", "heading": "missing"}
        self._was_valid = False
        self._last_heading_source = ""
        self._last_bad_log_s = -math.inf
        self._last_state_log_s = {"position": -math.inf, "heading": -math.inf}
        self._unlogged = {"position": 0, "heading": 0}     # transitions not logged (flapping)
        self._read_errors = 0
        self._logged_rejected = 0
        self.status = "missing"                 # ok / missing / stale / invalid (the worse of the two)
        self.why = "no position and no heading yet"
        self.position_source = ""               # sentence of the newest valid position, e.g. "GPRMC"
        self.heading_source = ""                # sentence of the heading in use, e.g. "HEHDT"
        self.last_fix: tuple[float, float] | None = None    # lat_deg, lon_deg of the newest fix
        self.stats = NmeaStats()

    @property
    def frame(self) -> LocalFrame | None:
        return self._frame

    @property
    def variation_deg(self) -> float | None:
        """Variation used for magnetic headings: received (RMC/HDG) first, else configured."""
        return self._variation_rx_deg if self._variation_rx_deg is not None else self.cfg.nmea_variation_deg

    # -- input ---------------------------------------------------------------------------
    def service(self) -> None:
        """Read what has arrived on the transport; never blocks, never raises."""
        if self.transport is None:
            return
        try:
            chunks = self.transport.read()
        except Exception as err:   # noqa: BLE001  (socket/serial trouble is counted, the loop goes on)
            self._read_errors += 1
            log.debug("nmea read: %s", err)
            chunks = []
        if self.transport.restarts != self._restarts:
            self._restarts = self.transport.restarts
            self.stats.reconnects += 1
            if self._lines.reset():
                self._count(Outcome("rejected", "truncated"))
        self.stats.bad_data = self._read_errors + self.transport.failures
        if chunks:
            now = self._clock.now()
            for chunk in chunks:
                self.feed(chunk, now)

    def feed(self, data: bytes, stamp_s: float | None = None) -> None:
        """Process received bytes (any chunking) stamped at stamp_s (default: clock now)."""
        stamp = self._clock.now() if stamp_s is None else stamp_s
        overflows = self._lines.overflows
        lines = self._lines.feed(data)
        for _ in range(self._lines.overflows - overflows):
            self._count(Outcome("rejected", "too long"))
        for raw in lines:
            if len(raw) > self._lines.max_line_bytes:
                self._count(Outcome("rejected", "too long"))
                continue
            for piece in split_sentences(raw.decode("latin-1")):
                self._handle(piece, stamp)
        self._log_bad_input(stamp)

    def _handle(self, text: str, stamp_s: float) -> None:
        out = parse_sentence(text, stamp_s, require_checksum=self.cfg.nmea_require_checksum,
                             max_chars=self.cfg.nmea_max_line_chars, variation_deg=self.variation_deg)
        self._count(out)
        if out.kind == "invalid":
            self._invalid[out.quantity] = (stamp_s, out.reason)
            return
        if out.kind != "accepted":
            return
        if len(text) > STANDARD_MAX_CHARS:
            self.stats.long_sentences += 1
        if "*" not in text:
            self.stats.missing_checksum_accepted += 1
        if out.position is not None:
            self._pos = out.position
            if self._frame is None:
                self._frame = LocalFrame(out.position.lat_deg, out.position.lon_deg)
            self.last_fix = (out.position.lat_deg, out.position.lon_deg)
            self.position_source = out.sentence
        if out.velocity is not None:
            self._vel = out.velocity
        if out.heading is not None:
            self._headings[out.heading.rank] = out.heading
        if out.rate is not None:
            self._rate = out.rate
        if out.variation_deg is not None:
            self._variation_rx_deg = out.variation_deg

    def _count(self, out: Outcome) -> None:
        st = self.stats
        st.received += 1
        if out.kind == "accepted":
            st.accepted += 1
            _bump(st.accepted_by, out.sentence[2:] or out.sentence)
        elif out.kind == "invalid":
            st.invalid += 1
            _bump(st.invalid_by, out.reason)
        elif out.kind == "ignored":
            st.ignored += 1
            _bump(st.ignored_by, out.reason)
        else:
            st.rejected += 1
            _bump(st.rejected_by, out.reason)

    def _log_bad_input(self, now_s: float) -> None:
        if self.stats.rejected > self._logged_rejected and now_s - self._last_bad_log_s >= 10.0:
            self._last_bad_log_s = now_s
            self._logged_rejected = self.stats.rejected
            log.warning("nmea %s: %d bad sentences so far %s", self.cfg.url, self.stats.rejected,
                        json.dumps(self.stats.rejected_by, sort_keys=True))

    # -- output --------------------------------------------------------------------------
    def _judge(self, quantity: str, sample: Any, max_age_s: float, now_s: float) -> _Judgement:
        if sample is not None and now_s - sample.stamp_s <= max_age_s:
            return _Judgement("ok", "")
        bad = self._invalid.get(quantity)
        if bad is not None and now_s - bad[0] <= max_age_s:
            return _Judgement("invalid", f"{quantity} invalid ({bad[1]})")
        if sample is not None:
            return _Judgement("stale", f"{quantity} stale ({now_s - sample.stamp_s:.1f} s old, "
                                       f"limit {max_age_s:g} s)")
        return _Judgement("missing", f"no valid {quantity} yet")

    def best_heading(self, now_s: float) -> HeadingFix | None:
        """The fresh heading of the best rank (priority with failover), or None."""
        max_age = self.cfg.nmea_heading_max_age_s
        for rank in sorted(self._headings):
            h = self._headings[rank]
            if now_s - h.stamp_s <= max_age:
                return h
        return None

    def latest(self, now_s: float) -> NavState | None:
        """The NavState from fresh position and heading, or None (then `status`/`why` say why)."""
        cfg = self.cfg
        hdg = self.best_heading(now_s)
        newest_hdg = max(self._headings.values(), key=lambda h: h.stamp_s, default=None)
        judged = {"position": self._judge("position", self._pos, cfg.nmea_position_max_age_s, now_s),
                  "heading": self._judge("heading", hdg or newest_hdg, cfg.nmea_heading_max_age_s, now_s)}
        self._track_states(judged, now_s)
        valid = all(j.state == "ok" for j in judged.values())
        if self._was_valid and not valid:
            self.stats.stale_events += 1
        self._was_valid = valid
        if not valid:
            bad = [j for j in judged.values() if j.state != "ok"]
            order = ("invalid", "stale", "missing")
            self.status = min((j.state for j in bad), key=order.index)
            self.why = "; ".join(j.why for j in bad)
            return None
        assert self._pos is not None and hdg is not None
        self.status, self.why = "ok", ""
        if hdg.sentence != self._last_heading_source:
            if self._last_heading_source:
                self.stats.heading_source_changes += 1
                log.info("nmea heading source: %s -> %s", self._last_heading_source, hdg.sentence)
            self._last_heading_source = hdg.sentence
        self.heading_source = hdg.sentence
        vel, rate = self._vel, self._rate
        if vel is not None and now_s - vel.stamp_s > cfg.nmea_velocity_max_age_s:
            vel = None
        if rate is not None and now_s - rate.stamp_s > cfg.nmea_rate_max_age_s:
            rate = None
        key = (self._pos, hdg, vel, rate)
        if self._cache is not None and len(self._cache_key) == 4 and all(
                a is b for a, b in zip(key, self._cache_key)):
            return self._cache
        self._cache_key, self._cache = key, self._combine(self._pos, hdg, vel, rate)
        return self._cache

    def _combine(self, pos: PositionFix, hdg: HeadingFix, vel: GroundVelocity | None,
                 rate: TurnRate | None) -> NavState:
        """One NavState; stamped with the older of its two essential parts (conservative age)."""
        assert self._frame is not None             # set at the first valid position
        north, east = self._frame.to_local(pos.lat_deg, pos.lon_deg)
        sog = vel.sog_mps if vel is not None else 0.0
        cog = vel.cog_rad if vel is not None and vel.cog_rad is not None else hdg.heading_rad
        return NavState(stamp_s=min(pos.stamp_s, hdg.stamp_s), north_m=north, east_m=east,
                        heading_rad=hdg.heading_rad, sog_mps=sog, cog_rad=cog,
                        yaw_rate_rad_s=rate.yaw_rate_rad_s if rate is not None else None)

    def _track_states(self, judged: dict[str, _Judgement], now_s: float) -> None:
        """Count transitions into stale/invalid and log them (a flapping input: one line per second)."""
        st = self.stats
        for quantity, j in judged.items():
            if j.state == self._states[quantity]:
                continue
            self._states[quantity] = j.state
            if j.state in ("stale", "invalid"):
                name = f"{quantity}_{j.state}"
                setattr(st, name, getattr(st, name) + 1)
            if now_s - self._last_state_log_s[quantity] < 1.0:
                self._unlogged[quantity] += 1
                continue
            self._last_state_log_s[quantity] = now_s
            skipped = self._unlogged[quantity]
            self._unlogged[quantity] = 0
            log.log(logging.INFO if j.state == "ok" else logging.WARNING, "nmea: %s%s",
                    j.why or f"{quantity} ok", f" ({skipped} changes not logged)" if skipped else "")

    def stats_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self.stats)

    def close(self) -> None:
        """Close the transport (idempotent) and log the counters."""
        if self.transport is None:
            return
        try:
            self.transport.close()
        except OSError as err:
            log.warning("nmea close: %s", err)
        self.transport = None   # type: ignore[assignment]
        log.info("nmea nav stats: %s", json.dumps(self.stats_dict(), sort_keys=True))
