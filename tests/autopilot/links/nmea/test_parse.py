"""NMEA parsing, pure: sentences -> typed samples with the validity rules, checksums,
splitting glued sentences, the line assembler, and THS given to pynmea2 only when a parser
is constructed (docs/nmea.md)."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pynmea2
import pytest

from autopilot.links.nmea.parse import (
    LineAssembler,
    SentenceParser,
    parse_sentence,
    register_ths,
    split_sentences,
)
from autopilot.units import KNOT_MPS

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from nmea_helpers import REPO, deg_min, nmea  # noqa: E402


# --- typed edge cases (docs/nmea.md, "What is accepted") ------------------------------------
def one(sentence: str, **kw):
    return parse_sentence(sentence, 1.0, **kw)


@pytest.mark.parametrize("sentence, lat, lon", [
    (nmea("GPGGA,184353.07,1929.045,S,02410.506,E,1,04,2.6,100.00,M,-33.9,M,,0000"),
     -deg_min(19, 29.045), deg_min(24, 10.506)),
    (nmea("GPGGA,120000,3351.4100,S,15112.7800,E,4,12,0.6,5.0,M,20.0,M,,"), -33.856833333333, 151.213),
    (nmea("GPRMC,120000,A,2254.4321,S,04310.1234,W,3.0,90.0,010125,,,A"),
     -deg_min(22, 54.4321), -deg_min(43, 10.1234)),
    (nmea("GPGLL,6000.0000,N,00000.5000,W,120000,A,D"), 60.0, -0.5 / 60.0),
    (nmea("GPGGA,120000,0000.6000,S,17959.9999,W,1,08,1.0,0.0,M,0.0,M,,"), -0.01, -deg_min(179, 59.9999)),
])
def test_hemispheres_give_signs(sentence, lat, lon):
    out = one(sentence)
    assert out.kind == "accepted", out
    assert out.position.lat_deg == pytest.approx(lat, abs=1e-9)
    assert out.position.lon_deg == pytest.approx(lon, abs=1e-9)


@pytest.mark.parametrize("body, kind, reason", [
    ("GPRMC,120000,V,5251.0093,N,00518.8170,E,5.6,230.5,200818,1.4,E,N", "invalid", "RMC status V"),
    ("GPRMC,120000,A,5251.0093,N,00518.8170,E,5.6,230.5,200818,1.4,E,N", "invalid", "RMC mode N"),
    ("GPRMC,120000,A,5251.0093,N,00518.8170,E,5.6,230.5,200818,1.4,E,E", "invalid", "RMC mode E"),
    ("GPRMC,120000,A,5251.0093,N,00518.8170,E,5.6,230.5,200818,1.4,E,A,U", "invalid", "RMC nav status U"),
    ("GPRMC,120000,A,5251.0093,N,00518.8170,E,5.6,230.5,200818,1.4,E,D,S", "accepted", ""),
    ("GPRMC,120000,A,5251.0093,N,00518.8170,E,5.6,230.5,200818,1.4,E,F,V", "accepted", ""),   # V: no nav status
    ("GPRMC,130711.00,A,5012.790800,N,00806.879600,W,0.5,3.0,010611,,N", "invalid", "RMC mode N"),  # Saab shift
    ("GPRMC,120000,A,,,,,,,200818,,,A", "invalid", "RMC position empty"),
    ("GPRMC,120000,A,5251.0093,,00518.8170,E,5.6,230.5,200818,,,A", "invalid", "RMC hemisphere missing"),
    ("GPRMC,120000,A,0000.0000,N,00000.0000,E,,,200818,,,A", "invalid", "RMC position (0, 0)"),
    ("GPRMC,120000,A,5261.0093,N,00518.8170,E,5.6,230.5,200818,,,A", "rejected", "malformed"),  # 61 minutes
    ("GPRMC,120000,A,52x1.0093,N,00518.8170,E,5.6,230.5,200818,,,A", "rejected", "malformed"),
    ("GPGGA,094736,5251.0094,N,00518.8172,E,0,12,0.60,-4,M,46.8,M,,", "invalid", "GGA quality 0"),
    ("GPGGA,094736,5251.0094,N,00518.8172,E,6,12,0.60,-4,M,46.8,M,,", "invalid", "GGA quality 6"),
    ("GPGGA,094736,5251.0094,N,00518.8172,E,X,12,0.60,-4,M,46.8,M,,", "rejected", "malformed"),
    ("GPGGA,,,,,,0,,,,M,,M,,", "invalid", "GGA quality 0"),
    ("GPGGA,094736,,,,,1,12,0.60,-4,M,46.8,M,,", "invalid", "GGA position empty"),
    ("GPGGA,094736,5251.0094,N,00518.8172,E,,12,0.60,-4,M,46.8,M,,", "invalid", "GGA quality empty"),
    ("GPGLL,5012.790800,N,00806.879600,W,130711,V,N", "invalid", "GLL status V"),
    ("GPGLL,5012.790800,N,00806.879600,W,130711,A,N", "invalid", "GLL mode N"),
    ("GPVTG,,T,,M,,N,,K,N", "invalid", "VTG mode N"),
    ("GPVTG,,T,,M,,N,,K,A", "invalid", "VTG empty"),
    ("GNTHS,244.28,V", "invalid", "THS mode V"),
    ("GNTHS,244.28,E", "invalid", "THS mode E"),
    ("GNTHS,,A", "invalid", "THS empty"),
    ("GPHDT,,T", "invalid", "HDT empty"),
    ("GPHDT,361.0,T", "invalid", "HDT out of range"),
    ("GPHDT,12.0,M", "rejected", "malformed"),
    ("APHDM,,M", "invalid", "HDM empty"),
    ("APHDM,218.6,M", "invalid", "HDM without variation"),
    ("SDHDG,229.8,,,,", "invalid", "HDG without variation"),
    ("HEROT,0.0,V", "invalid", "ROT status V"),
    ("HEROT,,A", "invalid", "ROT empty"),
    ("HEROT,abc,A", "rejected", "malformed"),
    ("GPGSV,3,3,12,2,40,16,00,090,", "ignored", "GSV"),
    ("GPGLC,1,2,3", "ignored", "unknown GLC"),
    ("PFEC,GPatt,4.0,0.1,0.2", "ignored", "PFEC"),
])
def test_validity_flags_and_missing_fields(body, kind, reason):
    out = one(nmea(body))
    assert (out.kind, out.reason) == (kind, reason), out
    if kind == "invalid":
        assert out.position is out.heading is out.velocity is out.rate is None


def test_accepted_values_and_units():
    rmc = one(nmea("GPRMC,094737,A,5251.0093,N,00518.8170,E,5.6,230.5,200818,1.4,W,A"))
    assert rmc.velocity.sog_mps == pytest.approx(5.6 * 1852 / 3600)
    assert rmc.velocity.cog_rad == pytest.approx(math.radians(230.5)) and rmc.variation_deg == -1.4
    stopped = one(nmea("GPRMC,094737,A,5251.0093,N,00518.8170,E,0.0,,200818,,,A"))
    assert stopped.velocity.sog_mps == 0.0 and stopped.velocity.cog_rad is None
    vtg = one("$GPVTG,3.0,T,,,0.50,N,,,D*16")                 # Saab: no letters on empty fields
    assert vtg.velocity.sog_mps == pytest.approx(0.5 * KNOT_MPS) and vtg.velocity.cog_rad == pytest.approx(
        math.radians(3.0))
    kmh_only = one(nmea("GPVTG,90.0,T,,M,,N,18.52,K,A"))
    assert kmh_only.velocity.sog_mps == pytest.approx(18.52 / 3.6)
    old = one(nmea("GPVTG,45.0,40.0,6.0,11.1"))                # 4-field pre-2.3 form
    assert old.velocity.sog_mps == pytest.approx(6.0 * KNOT_MPS) and old.velocity.cog_rad == pytest.approx(
        math.radians(45.0))
    rot = one(nmea("HEROT,-30.0,A"))                           # deg/min, negative = to port
    assert rot.rate.yaw_rate_rad_s == pytest.approx(math.radians(-0.5))
    ths = one("$GNTHS,244.28,A*11")
    assert ths.heading.rank == 0 and math.degrees(ths.heading.heading_rad) == pytest.approx(244.28)
    wrap = one(nmea("GPHDT,360.0,T"))
    assert wrap.heading.heading_rad == 0.0
    assert one("$HEHDT,4.0,T*2b").kind == "accepted"          # lower-case hex digits


@pytest.mark.parametrize("body, variation, expected_deg, rank", [
    ("SDHDG,229.8,,,1.3,E", None, 231.1, 1),            # B&G: variation, no deviation
    ("HCHDG,10.0,2.0,W,3.0,W", None, 5.0, 1),           # 10 - 2 - 3
    ("HCHDG,359.0,0.5,E,1.0,E", None, 0.5, 1),          # wraps past north
    ("HCHDG,100.0,1.0,E,,", -4.0, 97.0, 2),             # variation from elsewhere
    ("APHDM,218.634,M", 2.0, 220.634, 2),
    ("APHDM,1.0,M", -3.0, 358.0, 2),
])
def test_magnetic_headings_become_true(body, variation, expected_deg, rank):
    out = one(nmea(body), variation_deg=variation)
    assert out.kind == "accepted" and out.heading.rank == rank
    assert math.degrees(out.heading.heading_rad) == pytest.approx(expected_deg)


def test_checksum_rules():
    good = nmea("GPHDT,274.07,T")
    assert one(good).kind == "accepted"
    assert (one(good[:-2] + "00").kind, one(good[:-2] + "00").reason) == ("rejected", "checksum")
    bare = "$GPHDT,274.07,T"
    assert (one(bare).kind, one(bare).reason) == ("rejected", "no checksum")
    assert one(bare, require_checksum=False).kind == "accepted"
    assert one("$GPHDT,274.07,T*03").kind == "accepted" and one("$GPHDT,274.07,T*03  ").kind == "accepted"
    assert one("$GPHDT,274.07,T*0").reason == "unparseable"       # truncated inside the checksum
    # pynmea2 raises IndexError (not a ParseError) on these short proprietary sentences
    assert one(nmea("PASH")).reason == "unparseable" and one(nmea("PASHR")).reason == "unparseable"


@pytest.mark.parametrize("line, pieces", [
    ("$GPGSA,A,1,,,,,*1E$GPRMC,1,V*44", ["$GPGSA,A,1,,,,,*1E", "$GPRMC,1,V*44"]),
    ("garbage$GPHDT,1,T*00", ["garbage", "$GPHDT,1,T*00"]),
    ("\\s:GPS1,c:1577836800*5B\\$GPHDT,1,T*00", ["\\s:GPS1,c:1577836800*5B\\$GPHDT,1,T*00"]),
    ("!AIVDO,1,1,,B,13`kv,0*5B$GPZDA", ["!AIVDO,1,1,,B,13`kv,0*5B", "$GPZDA"]),
    ("   ", []),
])
def test_split_sentences(line, pieces):
    assert split_sentences(line) == pieces


def test_tag_block_is_stripped():
    assert one("\\s:GPS1,c:1577836800*5B\\" + nmea("GPHDT,274.07,T")).kind == "accepted"


def test_line_assembler_is_bounded():
    a = LineAssembler(16)
    assert a.feed(b"abc") == [] and a.feed(b"def\nxy") == [b"abcdef"]
    assert a.feed(b"z" * 20) == [] and a.overflows == 1      # dropped, not buffered
    assert a.feed(b"zz\nok\n") == [b"ok"] and a.overflows == 1
    assert a.feed(b"pending") == [] and a.reset() == b"pending"


# --- THS: registered with pynmea2 at construction, never at import (STYLE.md §8) --------------
IMPORT_CHECK = """
import pynmea2
before = dict(pynmea2.TalkerSentence.sentence_types)
import autopilot.app, autopilot.config, autopilot.links.nmea, autopilot.links.nmea.parse
after = dict(pynmea2.TalkerSentence.sentence_types)
assert after == before, sorted(set(after) - set(before))
assert "THS" not in after, "this pynmea2 has its own THS: the check below needs one without"
from autopilot.links.nmea.parse import SentenceParser
SentenceParser()
ths = pynmea2.TalkerSentence.sentence_types["THS"]
SentenceParser(require_checksum=False)
assert pynmea2.TalkerSentence.sentence_types["THS"] is ths              # idempotent
assert set(pynmea2.TalkerSentence.sentence_types) - set(before) == {"THS"}
print("ok", ths.__module__)
"""


def test_importing_registers_nothing_and_construction_registers_ths_once():
    """A fresh interpreter (this one has constructed parsers already): import, then construct."""
    done = subprocess.run([sys.executable, "-c", IMPORT_CHECK], cwd=REPO, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["ok", "autopilot.links.nmea.parse"]


def test_an_existing_ths_class_is_kept():
    """A later pynmea2 brings its own THS (other field names, maybe): it is kept and read by position."""
    known = pynmea2.TalkerSentence.sentence_types
    ours = register_ths()
    try:
        del known["THS"]
        theirs = type("THS", (pynmea2.TalkerSentence,), {
            "fields": (("True Heading", "heading", float), ("Mode Indicator", "mode_indicator"))})
        assert register_ths() is theirs and known["THS"] is theirs
        out = SentenceParser().parse("$GNTHS,244.28,A*11", 1.0)
        assert out.kind == "accepted" and math.degrees(out.heading.heading_rad) == pytest.approx(244.28)
        assert SentenceParser().parse(nmea("GNTHS,244.28,V"), 1.0).reason == "THS mode V"
    finally:
        known["THS"] = ours
    assert register_ths() is ours
