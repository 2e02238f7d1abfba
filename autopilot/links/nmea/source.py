"""The NMEA 0183 nav source: sentences in, NavState out (docs/nmea.md).

`NmeaNavSource` implements `autopilot.links.nav.NavSource`. It keeps the newest valid
sample per quantity (position, SOG/COG, heading per priority rank, rate of turn), each
with its receipt stamp from the control clock, and makes a NavState whenever the position
is fresh: with `heading_kind` "true" when a heading is fresh too, "cog" when instead course
over ground stands in for it (`nav.nmea.heading_from_cog_min_sog_mps`, above that speed),
else "none" (position only: the modes that steer refuse, docs/nmea.md). Without a fresh
position `latest()` returns None; `status` / `why` say which quantity is missing, stale or
invalid (with counters in `stats`). More inputs (`nav.nmea.extra_urls`, e.g. a compass on
its own port) feed the same samples.

Heading priority with failover: rank 0 true heading (THS mode A, HDT) > rank 1 HDG with
the variation in the sentence > rank 2 HDM, or HDG without variation, corrected with the
newest variation received (RMC/HDG) or else `nav.nmea.variation_deg`. The best fresh rank
wins; a lower rank takes over when a better one goes stale and gives back when it returns.

Parsing is `parse.py` (pure), the bytes come from a `transport.py` Transport. Bad input
never raises: it is counted in `NmeaStats` and logged at a limited rate.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
from dataclasses import dataclass, field
from typing import Any, Literal

from autopilot.clock import Clock
from autopilot.geo import LocalFrame
from autopilot.links.mavlink_nav import AttitudeHeading
from autopilot.links.nav import Implausible, NavConfig, NavGate, NavStats, ValidityEdge, is_fresh
from autopilot.links.nmea.config import NmeaConfig
from autopilot.links.nmea.parse import (
    STANDARD_MAX_CHARS,
    GroundVelocity,
    HeadingFix,
    LineAssembler,
    Outcome,
    PositionFix,
    SentenceParser,
    TurnRate,
    split_sentences,
)
from autopilot.links.nmea.transport import Transport, open_transport
from autopilot.types import NavState

log = logging.getLogger(__name__)


@dataclass
class NmeaStats(NavStats):
    """Counters of the NMEA input; received = accepted + invalid + ignored + rejected.

    Meanings here: `received` sentences (pieces of non-blank lines), `accepted` sentences
    whose data was taken, `invalid` sentences of a used type whose flags/empty fields say
    "no data" (RMC V, GGA 0, ...), `ignored` well-formed sentences not used (GSV, $P...,
    AIS), `rejected` bad input (checksum, garbage, truncated, binary, overlong, malformed),
    `bad_data` transport errors (socket/serial). The position_/heading_ stale/invalid counters
    count transitions of latest() into that state; `stale_events` any valid -> none.
    """

    invalid: int = 0
    missing_checksum_accepted: int = 0      # with nav.nmea.require_checksum false
    long_sentences: int = 0                 # accepted although longer than 82 characters
    reconnects: int = 0                     # TCP/serial reopened
    heading_source_changes: int = 0
    position_stale: int = 0
    position_invalid: int = 0
    heading_stale: int = 0
    heading_invalid: int = 0
    invalid_by: dict[str, int] = field(default_factory=dict)
    ignored_by: dict[str, int] = field(default_factory=dict)
    accepted_by: dict[str, int] = field(default_factory=dict)


def _bump(d: dict[str, int], key: str) -> None:
    d[key] = d.get(key, 0) + 1


@dataclass(frozen=True)
class _Judgement:
    state: Literal["ok", "missing", "stale", "invalid"]
    why: str


class NmeaNavSource:
    """NavSource over NMEA 0183 (see module doc).

    Args:
        cfg: the shared fields of `nav:` (url, origin). nmea: the `nav.nmea:` sub-section.
        clock: the control clock (receipt stamps; monotonic on the boat).
        transport: an open Transport (tests), else one is opened from cfg.url.
    Raises:
        ConfigError: see open_transport.
    """

    def __init__(self, cfg: NavConfig, nmea: NmeaConfig, clock: Clock,
                 transport: Transport | None = None) -> None:
        self.cfg = cfg
        self.nmea = nmea
        self._clock = clock
        self._parser = SentenceParser(require_checksum=nmea.require_checksum, max_chars=nmea.max_line_chars)
        self.transport = transport if transport is not None else open_transport(cfg.url, nmea, clock)
        self._restarts = self.transport.restarts
        self._lines = LineAssembler(max(1024, 4 * nmea.max_line_chars))
        self._extra: list[tuple[Transport, LineAssembler]] = []
        self._frame = cfg.origin_frame()
        self._gate = NavGate(cfg)
        self._pos: PositionFix | None = None
        self._vel: GroundVelocity | None = None
        self._headings: dict[int, HeadingFix] = {}
        self._rate: TurnRate | None = None
        self._variation_rx_deg: float | None = None      # newest variation from RMC/HDG
        self._invalid: dict[str, tuple[float, str]] = {}  # quantity -> (stamp, reason), newest
        self._cache_key: tuple[Any, ...] = ()
        self._cache: NavState | None = None
        self._states = {"position": "missing", "heading": "missing"}
        self._edge = ValidityEdge()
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
        self.attitude: AttitudeHeading | None = None      # nav.nmea.heading_mavlink_url
        try:
            for url in nmea.extra_urls:
                self._extra.append((open_transport(url, nmea, clock), LineAssembler(self._lines.max_line_bytes)))
            if nmea.heading_mavlink_url is not None:
                self.attitude = AttitudeHeading(nmea.heading_mavlink_url)
        except Exception:
            self.close()
            raise

    @property
    def frame(self) -> LocalFrame | None:
        return self._frame

    @property
    def variation_deg(self) -> float | None:
        """Variation used for magnetic headings: received (RMC/HDG) first, else configured."""
        return self._variation_rx_deg if self._variation_rx_deg is not None else self.nmea.variation_deg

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
        for transport, lines in self._extra:
            try:
                extra = transport.read()
            except Exception as err:   # noqa: BLE001  (counted like the main input's)
                self._read_errors += 1
                log.debug("nmea read: %s", err)
                continue
            if extra:
                now = self._clock.now()
                for chunk in extra:
                    self.feed(chunk, now, lines)
        if self.attitude is not None:
            self._read_attitude(self.attitude)
        self.stats.bad_data = self._read_errors + self.transport.failures + sum(
            t.failures for t, _l in self._extra) + (self.attitude.bad_data if self.attitude else 0)

    def filenos(self) -> list[int] | None:
        """The descriptors of every input (NavSource.filenos); None when one has none now."""
        fds = []
        for transport in [self.transport] + [t for t, _l in self._extra]:
            fileno = getattr(transport, "fileno", None)      # (a test's transport may have none)
            fd = fileno() if fileno is not None else None
            if fd is None:
                return None
            fds.append(fd)
        if self.attitude is not None:
            att = self.attitude.filenos()
            if att is None:
                return None
            fds += att
        return fds

    def _read_attitude(self, attitude: AttitudeHeading) -> None:
        """ATTITUDEs as true headings (rank 0), counted like sentences ("ATTITUDE")."""
        rejected = attitude.rejected
        headings = attitude.read()
        now = self._clock.now()
        for _ in range(attitude.rejected - rejected):
            self._count(Outcome("rejected", "ATTITUDE invalid", "ATTITUDE"))
        for heading in headings:
            self._count(Outcome("accepted", sentence="ATTITUDE"))
            self._headings[0] = HeadingFix(now, heading, 0, "ATTITUDE")

    def feed(self, data: bytes, stamp_s: float | None = None, assembler: LineAssembler | None = None) -> None:
        """Process received bytes (any chunking) stamped at stamp_s (default: clock now);
        assembler: the line assembler of the input they came on (default: the main one)."""
        stamp = self._clock.now() if stamp_s is None else stamp_s
        asm = assembler or self._lines
        overflows = asm.overflows
        lines = asm.feed(data)
        for _ in range(asm.overflows - overflows):
            self._count(Outcome("rejected", "too long"))
        for raw in lines:
            if len(raw) > asm.max_line_bytes:
                self._count(Outcome("rejected", "too long"))
                continue
            for piece in split_sentences(raw.decode("latin-1")):
                self._handle(piece, stamp)
        self._log_bad_input(stamp)

    def _handle(self, text: str, stamp_s: float) -> None:
        out = self._parser.parse(text, stamp_s, self.variation_deg)
        if out.kind == "accepted":
            out = self._plausible(out, stamp_s)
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

    def _plausible(self, out: Outcome, stamp_s: float) -> Outcome:
        """The accepted outcome, or a rejected one when a field fails a gate (the whole
        sentence is dropped: one implausible field makes the others suspect too)."""
        gate = self._gate
        try:
            if out.velocity is not None:
                gate.speed(out.velocity.sog_mps)
            if out.rate is not None:
                gate.yaw_rate(out.rate.yaw_rate_rad_s)
            if out.position is not None:
                pos = out.position
                frame = self._frame or self.cfg.first_fix_frame(pos.lat_deg, pos.lon_deg)
                gate.position(frame, pos.lat_deg, pos.lon_deg, stamp_s)
                self._frame = frame
        except Implausible as bad:
            return Outcome("rejected", bad.reason, out.sentence)
        return out

    def _count(self, out: Outcome) -> None:
        st = self.stats
        st.received += 1
        if out.kind == "accepted":
            st.accepted += 1
            _bump(st.accepted_by, out.sentence[2:] if len(out.sentence) == 5 else out.sentence)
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
        if sample is not None and is_fresh(sample.stamp_s, now_s, max_age_s):
            return _Judgement("ok", "")
        bad = self._invalid.get(quantity)
        if bad is not None and is_fresh(bad[0], now_s, max_age_s):
            return _Judgement("invalid", f"{quantity} invalid ({bad[1]})")
        if sample is not None:
            return _Judgement("stale", f"{quantity} stale ({now_s - sample.stamp_s:.1f} s old, "
                                       f"limit {max_age_s:g} s)")
        return _Judgement("missing", f"no valid {quantity} yet")

    def best_heading(self, now_s: float) -> HeadingFix | None:
        """The fresh heading of the best rank (priority with failover), or None."""
        max_age = self.nmea.heading_max_age_s
        for rank in sorted(self._headings):
            h = self._headings[rank]
            if is_fresh(h.stamp_s, now_s, max_age):
                return h
        return None

    def latest(self, now_s: float) -> NavState | None:
        """The NavState from a fresh position (module doc for its heading), or None without
        one; `status` / `why` say what is missing, stale or invalid."""
        cfg = self.nmea
        hdg = self.best_heading(now_s)
        newest_hdg = max(self._headings.values(), key=lambda h: h.stamp_s, default=None)
        judged = {"position": self._judge("position", self._pos, cfg.position_max_age_s, now_s),
                  "heading": self._judge("heading", hdg or newest_hdg, cfg.heading_max_age_s, now_s)}
        self._track_states(judged, now_s)
        pos_ok = judged["position"].state == "ok"
        if self._edge.update(pos_ok):
            self.stats.stale_events += 1
        bad = [j for j in judged.values() if j.state != "ok"]
        if bad:
            order = ("invalid", "stale", "missing")
            self.status = min((j.state for j in bad), key=order.index)
            self.why = "; ".join(j.why for j in bad)
        else:
            self.status, self.why = "ok", ""
        if not pos_ok:
            return None
        assert self._pos is not None
        if hdg is not None:
            if hdg.sentence != self._last_heading_source:
                if self._last_heading_source:
                    self.stats.heading_source_changes += 1
                    log.info("nmea heading source: %s -> %s", self._last_heading_source, hdg.sentence)
                self._last_heading_source = hdg.sentence
            self.heading_source = hdg.sentence
        vel, rate = self._vel, self._rate
        if vel is not None and not is_fresh(vel.stamp_s, now_s, cfg.velocity_max_age_s):
            vel = None
        if rate is not None and not is_fresh(rate.stamp_s, now_s, cfg.rate_max_age_s):
            rate = None
        key = (self._pos, hdg, vel, rate)
        if self._cache is not None and len(self._cache_key) == 4 and all(
                a is b for a, b in zip(key, self._cache_key)):
            return self._cache
        self._cache_key, self._cache = key, self._combine(self._pos, hdg, vel, rate)
        return self._cache

    def _combine(self, pos: PositionFix, hdg: HeadingFix | None, vel: GroundVelocity | None,
                 rate: TurnRate | None) -> NavState:
        """One NavState; with a heading stamped with the older of position and heading
        (conservative age); without one, COG above the configured speed, else "none"."""
        assert self._frame is not None             # set at the first valid position
        north, east = self._frame.to_local(pos.lat_deg, pos.lon_deg)
        sog = vel.sog_mps if vel is not None else 0.0
        course = vel.cog_rad if vel is not None else None
        min_sog = self.nmea.heading_from_cog_min_sog_mps
        if hdg is not None:
            heading, kind, stamp = hdg.heading_rad, "true", min(pos.stamp_s, hdg.stamp_s)
        elif course is not None and min_sog is not None and sog >= min_sog:
            assert vel is not None
            heading, kind, stamp = course, "cog", min(pos.stamp_s, vel.stamp_s)
            self.heading_source = f"COG ({vel.sentence})"
        else:
            heading, kind, stamp = course if course is not None else 0.0, "none", pos.stamp_s
            self.heading_source = ""
        cog = course if course is not None else heading
        return NavState(stamp_s=stamp, north_m=north, east_m=east, heading_rad=heading, sog_mps=sog,
                        cog_rad=cog, yaw_rate_rad_s=rate.yaw_rate_rad_s if rate is not None else None,
                        heading_kind=kind)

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
        """Close the transports (idempotent) and log the counters."""
        if self.transport is None:
            return
        if self.attitude is not None:
            self.attitude.close()
            self.attitude = None
        for transport in [self.transport] + [t for t, _l in self._extra]:
            try:
                transport.close()
            except OSError as err:
                log.warning("nmea close: %s", err)
        self._extra = []
        self.transport = None   # type: ignore[assignment]
        log.info("nmea nav stats: %s", json.dumps(self.stats_dict(), sort_keys=True))
