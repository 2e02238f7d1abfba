"""YAML sub-section `nav.nmea:` of the NMEA 0183 source (docs/nmea.md).

The shared fields (`nav.source`, `nav.url`, `nav.clock`, `nav.origin_*`) are
`autopilot.links.nav.NavConfig`; `autopilot/config.py` composes both into `nav:`.
"""
from __future__ import annotations

from dataclasses import dataclass

from autopilot.configio import ConfigError


@dataclass(frozen=True)
class NmeaConfig:
    """YAML section `nav.nmea:`: freshness, input checks and the port settings.

    The URL forms (`nav.url`): `udpin:HOST:PORT` (listen), `tcp:HOST:PORT` (client,
    reconnects), `/dev/ttyUSB0[,BAUD]` or a pyserial URL (`loop://`, `socket://HOST:PORT`).
    """

    baud: int = 4800                        # serial, when the url gives none (IEC 61162-1: 4800)
    position_max_age_s: float = 3.0         # no valid GGA/RMC/GLL this long: no NavState
    heading_max_age_s: float = 1.5          # no valid THS/HDT/HDG/HDM this long: no NavState
    velocity_max_age_s: float = 3.0         # older SOG/COG (RMC/VTG) is not used (SOG 0, COG = heading)
    rate_max_age_s: float = 1.5             # older ROT is not used (yaw rate unknown)
    require_checksum: bool = True           # False: also accept sentences without *hh (counted)
    max_line_chars: int = 256               # longer sentences are rejected (82 is the standard's limit)
    variation_deg: float | None = None      # magnetic variation [deg, E positive] for HDM/HDG without one
    reconnect_s: float = 2.0                # TCP / serial: wait this long before reopening
    # more NMEA inputs read into the same source (e.g. a separate compass on its own port); same URL forms
    extra_urls: tuple[str, ...] = ()
    # ATTITUDE.yaw from this MAVLink connection is a true heading (rank 0), e.g. a flight controller's AHRS
    heading_mavlink_url: str | None = None
    # without a heading sensor, course over ground stands in for the heading above this SOG [m/s]
    # (degraded: heading_kind "cog"); None: never (position flows without a heading)
    heading_from_cog_min_sog_mps: float | None = None

    def __post_init__(self) -> None:
        ages = {"position_max_age_s": self.position_max_age_s, "heading_max_age_s": self.heading_max_age_s,
                "velocity_max_age_s": self.velocity_max_age_s, "rate_max_age_s": self.rate_max_age_s,
                "reconnect_s": self.reconnect_s}
        for name, value in ages.items():
            if not 0.0 < value <= 600.0:
                raise ConfigError(f"nav.nmea.{name}={value}: expected (0, 600] s")
        if self.baud <= 0:
            raise ConfigError(f"nav.nmea.baud={self.baud}: expected > 0")
        if not 82 <= self.max_line_chars <= 4096:
            raise ConfigError(f"nav.nmea.max_line_chars={self.max_line_chars}: expected [82, 4096]")
        if self.heading_from_cog_min_sog_mps is not None and not 0.5 <= self.heading_from_cog_min_sog_mps <= 50.0:
            raise ConfigError(f"nav.nmea.heading_from_cog_min_sog_mps={self.heading_from_cog_min_sog_mps}: "
                              "expected [0.5, 50] m/s (COG is noise when nearly stopped)")
        if self.variation_deg is not None and not -180.0 <= self.variation_deg <= 180.0:
            raise ConfigError(f"nav.nmea.variation_deg={self.variation_deg}: expected [-180, 180]")
