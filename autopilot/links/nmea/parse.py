"""NMEA 0183 parsing, pure: bytes -> lines -> sentences -> typed samples (docs/nmea.md).

- `LineAssembler`: bytes of datagrams/reads -> complete lines, bounded.
- `split_sentences`: a line -> one piece per start character, so glued sentences (a
  receiver that resets mid-sentence) are parsed on their own.
- `SentenceParser.parse` / `parse_sentence`: one piece -> an `Outcome`: accepted with
  typed samples (`PositionFix`, `GroundVelocity`, `HeadingFix`, `TurnRate`), invalid (the
  device says "no data"), ignored (not for us) or rejected (bad input). pynmea2 does
  framing, checksum and fields; we add the validity flags and range checks of
  IEC 61162-1 / NMEA 0183 as docs/nmea.md lists them. Never raises.

pynmea2 1.19.0 has no THS: constructing a `SentenceParser` registers a two-field THS class
with pynmea2 (`register_ths`), once, and never at import (STYLE.md §8).

Nothing here reads a clock or a socket: stamps come in as arguments.
"""
from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from typing import Any, Literal

import pynmea2

from autopilot.units import KNOT_MPS

log = logging.getLogger(__name__)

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

    pynmea2 returns the raw string when a conversion fails (a GGA quality `X` stays 'X'):
    that is malformed.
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
    """Latitude/longitude of a GGA/RMC/GLL whose flags are already checked (docs/nmea.md, Positions)."""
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
    """Heading field of HDT/HDM/HDG in [0, 360], checked (empty means no heading)."""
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
    # by position (heading, mode), whatever a THS class calls the fields (register_ths)
    heading, mode = (list(msg.data) + ["", ""])[:2]
    if mode != "A":                         # E estimated, M manual, S simulator, V invalid
        raise _Invalid(f"THS mode {mode or 'empty'}", "heading")
    h = _number(heading)
    if h is None:
        raise _Invalid("THS empty", "heading")
    if not 0.0 <= h <= 360.0:
        raise _Invalid("THS out of range", "heading")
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


class SentenceParser:
    """Parses sentences with fixed settings; constructing one makes pynmea2 know THS.

    Args:
        require_checksum: reject a sentence without `*hh` (IEC 61162-1 requires it; old
            devices omit it).
        max_chars: longer sentences are rejected as overlong (the standard's 82 including
            CR LF is exceeded by real RTK receivers, so the default is 256).
    """

    def __init__(self, *, require_checksum: bool = True, max_chars: int = 256) -> None:
        register_ths()
        self.require_checksum = require_checksum
        self.max_chars = max_chars

    def parse(self, text: str, stamp_s: float, variation_deg: float | None = None) -> Outcome:
        """Turn one sentence (a piece from `split_sentences`) into an Outcome; never raises.

        Args:
            text: one sentence, CR/LF stripped. stamp_s: clock time of its receipt [s].
            variation_deg: magnetic variation known from elsewhere [deg, E positive], for
                HDM and HDG without their own; None = unknown.
        Returns:
            The Outcome: `accepted` with its samples, `invalid` (flags or empty fields say no
            data; `quantity` names what), `ignored` (well formed, not used) or `rejected`.
        """
        if not _PRINTABLE.fullmatch(text):
            return Outcome("rejected", "binary")
        if text[0] == "\\":                                   # IEC 61162-450 tag block: strip
            end = text.find("\\", 1)
            text = text[end + 1:] if end > 0 else ""
            if not text:
                return Outcome("rejected", "no start")
        if text[0] not in "$!":
            return Outcome("rejected", "no start")
        if len(text) > self.max_chars:
            return Outcome("rejected", "too long")
        if text[0] == "!":
            return Outcome("ignored", "encapsulated (AIS)")
        try:
            msg = pynmea2.parse(text, check=self.require_checksum)
        except pynmea2.ChecksumError:
            return Outcome("rejected", "checksum" if "*" in text else "no checksum")
        except pynmea2.SentenceTypeError:                     # checksum was right: unknown type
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


def parse_sentence(text: str, stamp_s: float, *, require_checksum: bool = True,
                   max_chars: int = 256, variation_deg: float | None = None) -> Outcome:
    """One sentence -> Outcome with a parser made for this call (see SentenceParser); never raises."""
    return SentenceParser(require_checksum=require_checksum, max_chars=max_chars).parse(
        text, stamp_s, variation_deg)


def register_ths() -> type:
    """Make pynmea2's parser know THS, true heading and status (`$--THS,x.x,a*hh`).

    pynmea2 1.19.0 lacks it. Its sentence classes register themselves by class name when
    they are created (a metaclass fills `TalkerSentence.sentence_types`), so the class is
    made here, called from SentenceParser's constructor, never at import. Idempotent: a THS
    already known (ours, or a later pynmea2's own) is kept; `_ths` reads the fields by
    position, so either class reads the same.

    Returns:
        The THS class pynmea2 uses.
    """
    known = pynmea2.TalkerSentence.sentence_types
    if "THS" not in known:
        type("THS", (pynmea2.TalkerSentence,), {
            "__doc__": "THS, true heading and status: `$--THS,x.x,a*hh` (mode A/E/M/S/V).",
            "__module__": __name__,
            "fields": (("True heading", "heading", float), ("Mode indicator", "status")),
        })
    return known["THS"]
