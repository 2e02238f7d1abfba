"""What every position/heading source has in common (docs/mavlink.md, docs/nmea.md).

A nav source turns one input (MAVLink GLOBAL_POSITION_INT + ATTITUDE, NMEA 0183
sentences, ...) into `NavState`s for the core. Each one offers the `NavSource`
interface, takes the shared fields of the `nav:` section (`NavConfig`; its own fields
live in its module and are composed into the section by `autopilot/config.py`), counts
its input in a subclass of `NavStats`, and judges staleness the same way: a sample is
fresh while `now_s - stamp_s <= max_age_s` on the control clock, and each change from
"a NavState" to "none" is one `stale_events` (`ValidityEdge`).

A new source: a module (or package) in `autopilot/links/` with a class offering
`NavSource`, its counters a `NavStats` subclass, its settings a frozen dataclass added
to `autopilot.config.NavSection` as a sub-section (`nav.<name>:`, like `nav.nmea:`), a
name in `NavConfig.source`, and an entry in `autopilot.app.nav_factories`.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Literal, Protocol

from autopilot.configio import ConfigError
from autopilot.geo import DEFAULT_RANGE_M, EXACT_RANGE_M, LocalFrame, OutOfRange
from autopilot.types import NavState

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class NavConfig:
    """The fields of YAML section `nav:` that every source has.

    The plausibility gates (`NavGate`, docs/reliability.md): a finite number is not yet a
    valid value. A speed over ground above `max_speed_mps`, a rate of turn above
    `max_yaw_rate_deg_s`, a position farther than `max_range_m` from the origin, or one that
    moved from the last accepted position faster than `max_speed_mps` (plus `jump_margin_m`
    for receiver noise) is rejected and counted, never handed on.
    """

    source: Literal["mavlink", "nmea"] = "mavlink"
    url: str = "udpin:127.0.0.1:14660"      # where the input arrives; each source says which forms
    # control clock: "monotonic" on the boat, "sim" to follow the input's simulator time (SITL,
    # MAVLink only: NMEA carries no simulator time)
    clock: Literal["monotonic", "sim"] = "monotonic"
    origin_lat_deg: float | None = None     # local-frame origin [deg]; None = first valid fix
    origin_lon_deg: float | None = None
    max_speed_mps: float = 25.0             # fastest the vessel goes over ground (about 49 kn)
    max_yaw_rate_deg_s: float = 45.0        # fastest rate of turn a reading may show
    jump_margin_m: float = 50.0             # a position may move this much more than speed x time
    max_range_m: float = DEFAULT_RANGE_M    # positions farther from the origin are rejected

    def __post_init__(self) -> None:
        if (self.origin_lat_deg is None) != (self.origin_lon_deg is None):
            raise ConfigError("nav.origin_lat_deg and nav.origin_lon_deg: give both or neither")
        if not 0.0 < self.max_speed_mps <= 150.0:
            raise ConfigError(f"nav.max_speed_mps={self.max_speed_mps}: expected (0, 150]")
        if not 0.0 < self.max_yaw_rate_deg_s <= 360.0:
            raise ConfigError(f"nav.max_yaw_rate_deg_s={self.max_yaw_rate_deg_s}: expected (0, 360]")
        if not 0.0 <= self.jump_margin_m <= 10_000.0:
            raise ConfigError(f"nav.jump_margin_m={self.jump_margin_m}: expected [0, 10000]")
        if not 1_000.0 <= self.max_range_m <= EXACT_RANGE_M:
            raise ConfigError(f"nav.max_range_m={self.max_range_m}: expected [1000, {EXACT_RANGE_M:.0f}] "
                              "(beyond it the local frame is not exact)")
        self.origin_frame()                 # range check of the origin (ConfigError)

    def origin_frame(self) -> LocalFrame | None:
        """The configured local frame, or None when the first valid fix is to set it.

        Raises:
            ConfigError: origin out of range.
        """
        if self.origin_lat_deg is None or self.origin_lon_deg is None:
            return None
        return LocalFrame(self.origin_lat_deg, self.origin_lon_deg, self.max_range_m)

    def first_fix_frame(self, lat_deg: float, lon_deg: float) -> LocalFrame:
        """The local frame a source makes at its first valid fix when no origin is configured."""
        return LocalFrame(lat_deg, lon_deg, self.max_range_m)


@dataclass
class NavStats:
    """Counters every nav source keeps (SYS_STATUS sends rejected + bad_data and stale_events).

    A source subclasses it with its own counters and says what "received" counts.
    """

    received: int = 0          # input units of the source (messages, sentences)
    accepted: int = 0          # input units whose data was taken
    rejected: int = 0          # bad input: out of range, NaN, (0, 0), checksum, garbage
    ignored: int = 0           # well formed but not for us (other types, other systems)
    bad_data: int = 0          # transport/parser errors (socket, serial, undecodable bytes)
    stale_events: int = 0      # transitions "a NavState" -> "none" (ValidityEdge)
    rejected_by: dict[str, int] = field(default_factory=dict)   # rejected, by reason


class NavSource(Protocol):
    """The one interface of every position/heading input (app.py's nav factory builds one)."""

    stats: NavStats

    @property
    def frame(self) -> LocalFrame | None:
        """The local frame (configured origin, else set by the first valid fix); None before."""
        ...

    def service(self) -> None:
        """Read what has arrived; never blocks, never raises."""
        ...

    def latest(self, now_s: float) -> NavState | None:
        """The NavState valid at now_s [s, control clock], or None (missing, stale, invalid)."""
        ...

    def filenos(self) -> list[int] | None:
        """The descriptors input arrives on, for the loop's selector (app.py: a frame wakes the
        loop and runs service() at once); None when some input has none now (a serial port
        being opened, pyserial's loop://): the loop then polls every few ms."""
        ...

    def close(self) -> None:
        """Release the input (idempotent)."""
        ...


def is_fresh(stamp_s: float | None, now_s: float, max_age_s: float) -> bool:
    """True when a sample stamped at stamp_s [s] is at most max_age_s [s] old at now_s [s].

    Stamps are control-clock times of receipt, never the sender's own time (which can
    go backwards: docs/nmea.md). None (no sample) is never fresh.
    """
    return stamp_s is not None and now_s - stamp_s <= max_age_s


class ValidityEdge:
    """Remembers whether the last answer of `latest()` was a NavState, to count losses."""

    def __init__(self) -> None:
        self.valid = False

    def update(self, valid: bool) -> bool:
        """Record this answer; True when it is a loss (valid before, not now): one stale event."""
        lost = self.valid and not valid
        self.valid = valid
        return lost


class Implausible(ValueError):
    """A sample failed a plausibility gate; `reason` is its counter key (`rejected_by`)."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def count_rejected(stats: NavStats, reason: str) -> None:
    """One rejected input unit, with its reason (`rejected` and `rejected_by` together)."""
    stats.rejected += 1
    stats.rejected_by[reason] = stats.rejected_by.get(reason, 0) + 1


class NavGate:
    """The plausibility gates of one nav source (NavConfig's doc; STYLE.md §6).

    The jump gate compares a position with the last one it accepted: the boat cannot
    have moved farther than `max_speed_mps` times the time between their receipt stamps,
    plus `jump_margin_m`. The allowance grows while nothing is accepted, so after a real
    jump (or a long outage) the position is taken again once it is physically reachable.

    Args:
        cfg: the `nav:` section (its gate fields).
    """

    def __init__(self, cfg: NavConfig) -> None:
        self.cfg = cfg
        self._ref: tuple[float, float, float] | None = None    # north_m, east_m, stamp_s
        self._last_log_s = -math.inf

    def speed(self, sog_mps: float) -> None:
        """Raises Implausible when a speed over ground [m/s] is not finite or above the maximum."""
        if not (math.isfinite(sog_mps) and 0.0 <= sog_mps <= self.cfg.max_speed_mps):
            raise Implausible("speed", f"{sog_mps!r} m/s > nav.max_speed_mps={self.cfg.max_speed_mps:g}")

    def yaw_rate(self, rate_rad_s: float) -> None:
        """Raises Implausible when a rate of turn [rad/s] is not finite or above the maximum."""
        lim = math.radians(self.cfg.max_yaw_rate_deg_s)
        if not (math.isfinite(rate_rad_s) and abs(rate_rad_s) <= lim):
            raise Implausible("yaw rate", f"{rate_rad_s!r} rad/s > nav.max_yaw_rate_deg_s")

    def position(self, frame: LocalFrame, lat_deg: float, lon_deg: float,
                 stamp_s: float, now_s: float | None = None) -> tuple[float, float]:
        """Gate a position and return it in the local frame (north_m, east_m).

        Args:
            frame: the local frame. lat_deg, lon_deg: the position [deg]. stamp_s: its
                receipt stamp [s, control clock]. now_s: for the log rate limit (default stamp_s).
        Raises:
            Implausible: "range" (farther than nav.max_range_m from the origin) or "jump".
        """
        now = stamp_s if now_s is None else now_s
        try:
            north, east = frame.to_local(lat_deg, lon_deg)
        except OutOfRange as err:
            self._log(now, str(err))
            raise Implausible("range", str(err)) from err
        if self._ref is not None:
            n0, e0, t0 = self._ref
            moved = math.hypot(north - n0, east - e0)
            allowed = self.cfg.max_speed_mps * max(stamp_s - t0, 0.0) + self.cfg.jump_margin_m
            if moved > allowed:
                why = f"position jumped {moved:.0f} m in {stamp_s - t0:.2f} s (at most {allowed:.0f} m)"
                self._log(now, why)
                raise Implausible("jump", why)
        self._ref = (north, east, stamp_s)
        return north, east

    def _log(self, now_s: float, why: str) -> None:
        if now_s - self._last_log_s >= 5.0:
            self._last_log_s = now_s
            log.warning("nav position rejected: %s", why)
