"""Helpers shared by the NMEA tests (imported from beside them: --import-mode=importlib)."""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import pynmea2

from autopilot.clock import ManualClock
from autopilot.links.nav import NavConfig
from autopilot.links.nmea import NmeaConfig, NmeaNavSource

REPO = Path(__file__).resolve().parents[4]
DATA = REPO / "tests" / "data" / "nmea"          # vendored recorded logs (README.md there)

_NAV_FIELDS = {f.name for f in dataclasses.fields(NavConfig)}


def nmea(body: str) -> str:
    """'GPHDT,274.07,T' -> '$GPHDT,274.07,T*03' (checksum by pynmea2)."""
    return f"${body}*{pynmea2.NMEASentence.checksum(body):02X}"


class NoTransport:
    """Bytes are given with feed(); nothing to read."""

    restarts = failures = 0

    def read(self):
        return []

    def close(self):
        pass


def configs(**kw) -> tuple[NavConfig, NmeaConfig]:
    """Split keyword settings into the shared nav fields and the nav.nmea ones."""
    nav = {k: v for k, v in kw.items() if k in _NAV_FIELDS}
    sub = {k: v for k, v in kw.items() if k not in _NAV_FIELDS}
    return NavConfig(**{"source": "nmea", **nav}), NmeaConfig(**sub)


def make(clock=None, **kw) -> NmeaNavSource:
    """A source fed by hand (feed()); kw: NavConfig or NmeaConfig fields."""
    nav, sub = configs(**kw)
    return NmeaNavSource(nav, sub, clock or ManualClock(0.0), transport=NoTransport())


def opened(clock=None, **kw) -> NmeaNavSource:
    """A source with the transport that `url` (in kw) names."""
    nav, sub = configs(**kw)
    return NmeaNavSource(nav, sub, clock or ManualClock(0.0))


def lines(*sentences: str) -> bytes:
    return "".join(s + "\r\n" for s in sentences).encode()


def counts(src: NmeaNavSource) -> tuple[int, int, int, int, int]:
    st = src.stats
    return st.received, st.accepted, st.invalid, st.ignored, st.rejected


def deg_min(deg: int, minutes: float) -> float:
    return deg + minutes / 60.0


def poll(src: NmeaNavSource, cond, timeout_s: float = 3.0) -> bool:
    """Service until cond() (socket delivery and port opening are asynchronous); no fixed sleeps."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        src.service()
        if cond():
            return True
        time.sleep(0.001)
    return False


HDT = nmea("HEHDT,90.0,T")
HDG = nmea("HCHDG,80.0,,,1.0,E")          # 81.0 true
HDM = nmea("HCHDM,70.0,M")                # 70 + variation
GGA = nmea("GPGGA,120000,5000.0000,N,00800.0000,W,1,08,1.0,0.0,M,0.0,M,,")
RMC = nmea("GPRMC,120000,A,5000.0000,N,00800.0000,W,10.0,45.0,010125,,,A")
