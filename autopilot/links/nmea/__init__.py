"""NMEA 0183 position and heading input (docs/nmea.md): the facade app.py and config.py import.

    parse.py      pure: bytes -> lines -> sentences -> typed samples (pynmea2 + validity rules)
    transport.py  non-blocking bytes: UDP datagrams, or any pyserial URL (serial, socket://)
    source.py     NmeaNavSource: samples -> NavState, staleness, heading priority, counters
    config.py     NmeaConfig, the YAML sub-section `nav.nmea:`

Importing this package registers nothing anywhere: the THS sentence class is given to
pynmea2 when a SentenceParser (and so an NmeaNavSource) is constructed.
"""
from autopilot.links.nmea.config import NmeaConfig
from autopilot.links.nmea.source import NmeaNavSource, NmeaStats

__all__ = ["NmeaConfig", "NmeaNavSource", "NmeaStats"]
