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

from dataclasses import dataclass
from typing import Literal, Protocol

from autopilot.configio import ConfigError
from autopilot.geo import LocalFrame
from autopilot.types import NavState


@dataclass(frozen=True)
class NavConfig:
    """The fields of YAML section `nav:` that every source has."""

    source: Literal["mavlink", "nmea"] = "mavlink"
    url: str = "udpin:127.0.0.1:14660"      # where the input arrives; each source says which forms
    # control clock: "monotonic" on the boat, "sim" to follow the input's simulator time (SITL,
    # MAVLink only: NMEA carries no simulator time)
    clock: Literal["monotonic", "sim"] = "monotonic"
    origin_lat_deg: float | None = None     # local-frame origin [deg]; None = first valid fix
    origin_lon_deg: float | None = None

    def __post_init__(self) -> None:
        if (self.origin_lat_deg is None) != (self.origin_lon_deg is None):
            raise ConfigError("nav.origin_lat_deg and nav.origin_lon_deg: give both or neither")
        self.origin_frame()                 # range check of the origin (ConfigError)

    def origin_frame(self) -> LocalFrame | None:
        """The configured local frame, or None when the first valid fix is to set it.

        Raises:
            ConfigError: origin out of range.
        """
        if self.origin_lat_deg is None or self.origin_lon_deg is None:
            return None
        return LocalFrame(self.origin_lat_deg, self.origin_lon_deg)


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
