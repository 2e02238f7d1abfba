"""The NMEA nav source: the recorded logs, freshness and stamps, heading priority, and bad
input fed through it (docs/nmea.md)."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from autopilot.clock import ManualClock
from autopilot.links.nmea.parse import parse_sentence
from autopilot.units import KNOT_MPS

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from nmea_helpers import DATA, GGA, HDG, HDM, HDT, RMC, counts, deg_min, lines, make, nmea  # noqa: E402


# --- the recorded logs --------------------------------------------------------------------
@pytest.fixture(scope="module")
def data_dir() -> Path:
    """The vendored logs (tests/data/nmea): part of the repository, so never skipped."""
    assert DATA.is_dir(), f"recorded NMEA logs missing at {DATA}"
    return DATA


def log_body(path: Path) -> tuple[bytes, int]:
    """A log without its gpsd '#' header lines (README: not NMEA), and how many there were.

    A file's end terminates its last line (pynmea2-data.log has no final newline); in a
    live stream such a line would still be waiting for its LF.
    """
    raw = path.read_bytes()
    kept = [ln for ln in raw.splitlines(keepends=True) if not ln.startswith(b"#")]
    body = b"".join(kept)
    if body and not body.endswith(b"\n"):
        body += b"\n"
    return body, len(raw.splitlines()) - len(kept)


# Verified by reading the files (docs/nmea.md has the table). received = accepted + invalid +
# ignored + rejected; received counts sentences, i.e. pieces of lines cut at each '$'/'!'.
EXPECTED = {
    # file: (header lines, received, accepted, invalid, ignored, rejected)
    "bundg_zeus_9.log": (10, 4999, 2036, 0, 2963, 0),
    "gp-320fw-2019-04-07-coldboot.log": (20, 139, 7, 37, 49, 46),
    "humminbird-M37.log": (11, 98, 41, 0, 57, 0),
    "nmea-rtk.log": (9, 244, 244, 0, 0, 0),
    "pynmea2-data.log": (0, 5, 1, 0, 3, 1),
    "pypilot.log": (4, 29, 7, 7, 15, 0),
    "saab-r4.log": (4, 122, 72, 0, 50, 0),
    "skytraq-PX1172RH_DS.log": (8, 198, 54, 0, 141, 3),
}
EXPECTED_BY = {
    "bundg_zeus_9.log": dict(
        accepted={"GGA": 138, "GLL": 147, "HDG": 1457, "RMC": 146, "VTG": 148},
        invalid={}, rejected={},
        ignored={"AAM": 147, "APB": 147, "BOD": 149, "DBT": 148, "DPT": 149, "GSA": 144, "GSV": 436,
                 "MTW": 149, "MWD": 150, "MWV": 300, "RMB": 147, "VHW": 150, "VLW": 150, "XDR": 148,
                 "XTE": 149, "ZDA": 154, "unknown GLC": 146}),
    "gp-320fw-2019-04-07-coldboot.log": dict(
        accepted={"GGA": 2, "GLL": 2, "RMC": 1, "VTG": 2},
        invalid={"GGA quality 0": 8, "GLL status V": 6, "RMC status V": 15, "VTG mode N": 8},
        ignored={"GSA": 15, "GSV": 27, "ZDA": 7},
        rejected={"binary": 1, "checksum": 20, "no checksum": 6, "no start": 2, "unparseable": 17}),
    "humminbird-M37.log": dict(
        accepted={"GGA": 8, "GLL": 8, "RMC": 17, "VTG": 8}, invalid={}, rejected={},
        ignored={"DPT": 33, "MTW": 16, "ZDA": 8}),
    "nmea-rtk.log": dict(accepted={"GGA": 122, "RMC": 122}, invalid={}, ignored={}, rejected={}),
    "pynmea2-data.log": dict(accepted={"GGA": 1}, invalid={}, ignored={"MWV": 1, "R00": 1, "RTE": 1},
                             rejected={"no start": 1}),
    "pypilot.log": dict(accepted={"ROT": 7}, invalid={"HDM without variation": 7}, ignored={"XDR": 15},
                        rejected={}),
    "saab-r4.log": dict(
        accepted={"GGA": 12, "GLL": 12, "HDT": 12, "RMC": 12, "ROT": 12, "VTG": 12}, invalid={}, rejected={},
        ignored={"DTM": 12, "PFEC": 12, "ZDA": 12, "encapsulated (AIS)": 14}),
    "skytraq-PX1172RH_DS.log": dict(
        accepted={"GGA": 9, "GLL": 9, "HDT": 9, "RMC": 9, "THS": 9, "VTG": 9}, invalid={},
        ignored={"GSA": 36, "GSV": 42, "PSTI": 54, "ZDA": 9}, rejected={"no start": 3}),
}


def test_every_log_in_the_folder_has_expected_counts(data_dir):
    assert sorted(p.name for p in data_dir.glob("*.log")) == sorted(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_log_counts(data_dir, name):
    body, header = log_body(data_dir / name)
    src = make()
    src.feed(body, 0.0)
    st = src.stats
    assert (header, *counts(src)) == EXPECTED[name]
    assert st.received == st.accepted + st.invalid + st.ignored + st.rejected
    by = EXPECTED_BY[name]
    assert (st.accepted_by, st.invalid_by, st.ignored_by, st.rejected_by) == (
        by["accepted"], by["invalid"], by["ignored"], by["rejected"])


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_log_counts_do_not_depend_on_chunking(data_dir, name):
    """Lines split across datagrams/reads are reassembled: random chunks give the same counts."""
    body, _ = log_body(data_dir / name)
    rng = np.random.default_rng(7)
    src = make()
    i = 0
    while i < len(body):
        n = int(rng.integers(1, 120))
        src.feed(body[i:i + n], 0.0)
        i += n
    assert counts(src) == EXPECTED[name][1:]


def test_long_sentences_on_the_rtk_log_are_accepted_and_counted(data_dir):
    body, _ = log_body(data_dir / "nmea-rtk.log")
    src = make()
    src.feed(body, 0.0)
    assert src.stats.long_sentences == 244                    # every one is over 82 characters
    # too strict a limit rejects them all (the standard's 82 incl. CR LF = 80 here)
    strict = make(max_line_chars=82)
    strict.feed(body, 0.0)
    assert strict.stats.accepted == 0 and strict.stats.rejected_by == {"too long": 244}


@pytest.mark.parametrize("name, lat, lon, heading_deg, sog_kn, cog_deg, source", [
    # last fixes in each file, converted by hand from ddmm.mmmm (S/W negative)
    ("saab-r4.log", deg_min(50, 12.7926), -deg_min(8, 6.8796), 4.1, 0.5, 2.5, "HEHDT"),
    ("skytraq-PX1172RH_DS.log", deg_min(44, 4.1271062), -deg_min(121, 18.8438377), 244.67, 0.0, 171.0,
     "GNHDT"),
    ("bundg_zeus_9.log", deg_min(52, 50.8729), deg_min(5, 18.5074), 233.4 + 1.3, None, None, "SDHDG"),
])
def test_log_final_state(data_dir, name, lat, lon, heading_deg, sog_kn, cog_deg, source):
    body, _ = log_body(data_dir / name)
    src = make()
    src.feed(body, 0.0)
    nav = src.latest(0.0)
    assert nav is not None, src.why
    assert src.frame is not None
    got_lat, got_lon = src.frame.to_geodetic(nav.north_m, nav.east_m)
    assert got_lat == pytest.approx(lat, abs=1e-8) and got_lon == pytest.approx(lon, abs=1e-8)
    assert src.last_fix == pytest.approx((lat, lon), abs=1e-12)
    assert math.degrees(nav.heading_rad) == pytest.approx(heading_deg, abs=1e-9)
    assert src.heading_source == source
    if sog_kn is not None:
        assert nav.sog_mps == pytest.approx(sog_kn * KNOT_MPS)
        assert math.degrees(nav.cog_rad) == pytest.approx(cog_deg)


def test_rtk_log_keeps_eight_decimals_of_minutes(data_dir):
    body, _ = log_body(data_dir / "nmea-rtk.log")
    src = make()
    src.feed(body, 0.0)
    assert src.last_fix == pytest.approx((deg_min(41, 34.50180366), -deg_min(93, 45.03586734)), abs=1e-12)
    assert src.variation_deg == pytest.approx(11.5982)
    nav = src.latest(0.0)                           # position flows without a heading
    assert nav is not None and nav.heading_kind == "none" and not nav.has_heading
    assert src.status == "missing" and "no valid heading" in src.why


def test_humminbird_has_position_but_no_heading(data_dir):
    body, _ = log_body(data_dir / "humminbird-M37.log")
    src = make()
    src.feed(body, 0.0)
    # issue 9, defect 6: a GPS without heading gave no position at all (3 of 5 receiver logs)
    nav = src.latest(0.0)
    assert nav is not None and nav.heading_kind == "none" and src.why == "no valid heading yet"
    assert src.last_fix == pytest.approx((deg_min(44, 26.1219), -deg_min(71, 40.4965)))
    assert src.variation_deg == pytest.approx(-15.8)           # 15.8 W from RMC


def test_pypilot_hdm_needs_variation(data_dir):
    body, _ = log_body(data_dir / "pypilot.log")
    src = make(variation_deg=-2.5)
    src.feed(body, 0.0)
    assert src.stats.accepted_by == {"HDM": 7, "ROT": 7} and src.stats.invalid == 0
    hdg = src.best_heading(0.0)
    assert hdg is not None and hdg.rank == 2 and math.degrees(hdg.heading_rad) == pytest.approx(218.652 - 2.5)
    assert src._rate is not None and src._rate.yaw_rate_rad_s == pytest.approx(math.radians(0.014 / 60.0))
    assert src.latest(0.0) is None and src.why == "no valid position yet"


def test_coldboot_gives_no_position_after_the_reboot(data_dir):
    body, _ = log_body(data_dir / "gp-320fw-2019-04-07-coldboot.log")
    clock = ManualClock(0.0)
    src = make(clock)
    src.feed(body, 0.0)
    # the last valid fix was before the reboot; everything since says "no fix"
    assert src.last_fix == pytest.approx((deg_min(48, 8.9993), deg_min(11, 35.0798)))
    assert not src.latest(0.0).has_heading   # no heading in this file; the fix is 0 s old here
    assert src.latest(3.1) is None           # and stale after position_max_age_s
    assert src._invalid["position"][1] in ("GGA quality 0", "RMC status V", "GLL status V")


# --- the source: freshness, priority, stamps ----------------------------------------------
def test_navstate_needs_fresh_position_and_heading_with_receipt_stamps():
    clock = ManualClock(10.0)
    src = make(clock, position_max_age_s=3.0, heading_max_age_s=0.5, origin_lat_deg=50.0,
               origin_lon_deg=-8.0)
    assert src.latest(10.0) is None and src.status == "missing"
    src.feed(lines(RMC))                                   # stamped with clock.now() = 10.0
    assert src.latest(10.0).heading_kind == "none" and src.why == "no valid heading yet"
    clock.advance(0.2)
    src.feed(lines(HDT))
    nav = src.latest(clock.now())
    assert nav is not None and src.status == "ok" and src.why == ""
    assert nav.stamp_s == 10.0                             # the older of position (10.0) and heading (10.2)
    assert (nav.north_m, nav.east_m) == pytest.approx((0.0, 0.0), abs=1e-6)
    assert math.degrees(nav.heading_rad) == pytest.approx(90.0)
    assert nav.sog_mps == pytest.approx(10.0 * KNOT_MPS) and math.degrees(nav.cog_rad) == pytest.approx(45.0)
    assert nav.yaw_rate_rad_s is None
    assert src.latest(clock.now()) is nav                  # nothing new: same object
    # heading goes stale after 0.5 s: position only, the reason names it, counted once
    assert src.latest(10.71).heading_kind == "none" and src.status == "stale"
    assert src.why.startswith("heading stale (0.5 s old")
    assert not src.latest(10.8).has_heading
    assert (src.stats.heading_stale, src.stats.stale_events) == (1, 0)
    # heading back, then position stale after 3 s
    clock.advance(1.0)
    src.feed(lines(HDT))
    assert src.latest(11.2) is not None
    clock.advance(2.0)
    src.feed(lines(HDT))
    assert src.latest(13.2) is None and src.why.startswith("position stale (3.2 s old")
    assert (src.stats.position_stale, src.stats.stale_events) == (1, 1)


def test_invalid_sentences_update_nothing_but_say_why():
    clock = ManualClock(0.0)
    src = make(clock, position_max_age_s=3.0)
    src.feed(lines(GGA, HDT))
    assert src.latest(0.0) is not None
    clock.advance(1.0)
    src.feed(lines(nmea("GPGGA,120001,5000.0000,N,00800.0000,W,0,08,1.0,0.0,M,0.0,M,,"), HDT))
    assert src.latest(1.0) is not None                     # the fix of t=0 is still fresh
    clock.advance(2.5)
    src.feed(lines(nmea("GPRMC,120003,V,,,,,,,010125,,,N"), HDT))
    assert src.latest(3.5) is None and src.status == "invalid"
    assert src.why == "position invalid (RMC status V)" and src.stats.position_invalid == 1
    assert src.stats.invalid_by == {"GGA quality 0": 1, "RMC status V": 1}
    assert src.latest(10.0) is None and src.status == "stale"   # nothing at all for a while


def test_velocity_and_rate_are_optional_with_their_own_ages():
    clock = ManualClock(0.0)
    src = make(clock, velocity_max_age_s=1.0, rate_max_age_s=1.0, position_max_age_s=5.0,
               heading_max_age_s=5.0)
    src.feed(lines(RMC, HDT, nmea("HEROT,6.0,A")))
    nav = src.latest(0.0)
    assert nav.sog_mps > 5.0 and nav.yaw_rate_rad_s == pytest.approx(math.radians(0.1))
    clock.advance(2.0)
    src.feed(lines(GGA, HDT))
    nav = src.latest(2.0)
    assert nav is not None and nav.sog_mps == 0.0 and nav.cog_rad == nav.heading_rad
    assert nav.yaw_rate_rad_s is None


def test_heading_priority_and_failover():
    clock = ManualClock(0.0)
    src = make(clock, heading_max_age_s=0.5, variation_deg=5.0)
    src.feed(lines(GGA, HDM, HDG, HDT))
    assert math.degrees(src.latest(0.0).heading_rad) == pytest.approx(90.0) and src.heading_source == "HEHDT"
    src.feed(lines(HDM, HDG, nmea("GNTHS,45.0,V")))        # an invalid THS does not displace HDT
    assert math.degrees(src.latest(0.0).heading_rad) == pytest.approx(90.0)
    clock.advance(0.4)
    src.feed(lines(GGA, HDM, HDG))
    clock.advance(0.4)                                     # HDT now 0.8 s old: HDG takes over
    src.feed(lines(GGA, HDM, HDG))
    assert math.degrees(src.latest(clock.now()).heading_rad) == pytest.approx(81.0)
    assert src.heading_source == "HCHDG"
    clock.advance(0.4)
    src.feed(lines(GGA, HDM))
    clock.advance(0.4)                                     # only HDM left: magnetic + the variation
    src.feed(lines(GGA, HDM))                              # HDG sent (1.0 E), preferred over configured 5.0
    assert math.degrees(src.latest(clock.now()).heading_rad) == pytest.approx(71.0)
    assert src.heading_source == "HCHDM"
    src.feed(lines(HDT))                                   # the gyro is back: it wins again
    assert math.degrees(src.latest(clock.now()).heading_rad) == pytest.approx(90.0)
    assert src.stats.heading_source_changes == 3


def test_received_variation_is_preferred_for_hdm():
    src = make(variation_deg=5.0)
    src.feed(lines(HDM), 0.0)
    assert math.degrees(src.best_heading(0.0).heading_rad) == pytest.approx(75.0)
    src.feed(lines(nmea("GPRMC,120000,A,5000.0000,N,00800.0000,W,1.0,45.0,010125,3.0,W,A"), HDM), 0.0)
    assert src.variation_deg == -3.0
    assert math.degrees(src.best_heading(0.0).heading_rad) == pytest.approx(67.0)


def test_origin_is_the_first_fix_when_not_configured():
    src = make()
    assert src.frame is None
    src.feed(lines(GGA, HDT), 0.0)
    assert src.frame is not None and (src.frame.lat0_deg, src.frame.lon0_deg) == (50.0, -8.0)
    src.feed(lines(nmea("GPGGA,120011,5000.0540,N,00800.0000,W,1,08,1.0,0.0,M,0.0,M,,"), HDT), 10.0)
    nav = src.latest(10.0)                        # 100 m in 10 s: plausible
    assert nav.north_m == pytest.approx(100.1, abs=0.5) and abs(nav.east_m) < 0.01


# --- plausibility gates (issue 9, defects 1 and 7) ------------------------------------------
def test_huge_speed_is_rejected_and_counted():
    # `$GPVTG,45.0,T,,M,1e308,N,,K,A*53` killed the process in the GLOBAL_POSITION_INT encoder
    src = make()
    src.feed(lines(GGA, HDT, "$GPVTG,45.0,T,,M,1e308,N,,K,A*53", nmea("GPVTG,45.0,T,,M,1000.0,N,,K,A")), 0.0)
    assert src.stats.rejected_by == {"speed": 2} and src.stats.rejected == 2
    nav = src.latest(0.0)
    assert nav is not None and nav.sog_mps == 0.0          # no velocity taken
    src.feed(lines(nmea("GPVTG,45.0,T,,M,10.0,N,,K,A")), 0.0)
    assert src.latest(0.0).sog_mps == pytest.approx(10.0 * KNOT_MPS)


def test_huge_rate_of_turn_is_rejected():
    src = make()
    src.feed(lines(GGA, HDT, nmea("HEROT,1e308,A"), nmea("HEROT,-3000.0,A"), nmea("HEROT,-30.0,A")), 0.0)
    assert src.stats.rejected_by == {"yaw rate": 2}
    assert src.latest(0.0).yaw_rate_rad_s == pytest.approx(math.radians(-0.5))


def test_a_position_jump_is_rejected_until_it_is_reachable():
    # thousands of km were accepted and three waypoints "reached" within 0.2 s
    src = make(max_speed_mps=10.0, jump_margin_m=20.0)
    src.feed(lines(GGA, HDT), 0.0)
    far = nmea("GPGGA,120001,5010.0000,N,00800.0000,W,1,08,1.0,0.0,M,0.0,M,,")   # 18.5 km north
    src.feed(lines(far, HDT), 1.0)
    assert src.stats.rejected_by == {"jump": 1}
    assert src.latest(1.0).north_m == pytest.approx(0.0, abs=1e-6)   # the old fix, still fresh
    near = nmea("GPGGA,120002,5000.0054,N,00800.0000,W,1,08,1.0,0.0,M,0.0,M,,")  # 10 m
    src.feed(lines(near, HDT), 2.0)
    assert src.latest(2.0).north_m == pytest.approx(10.0, abs=0.1)
    src.feed(lines(far, HDT), 2000.0)           # 18.5 km in ~2000 s at 10 m/s: reachable
    assert src.latest(2000.0).north_m == pytest.approx(18_530.0, abs=20.0)
    assert src.stats.rejected == 1


def test_a_position_beyond_the_range_is_rejected():
    src = make(origin_lat_deg=50.0, origin_lon_deg=-8.0, max_range_m=10_000.0, max_speed_mps=100.0)
    far = nmea("GPGGA,120001,5010.0000,N,00800.0000,W,1,08,1.0,0.0,M,0.0,M,,")   # 18.5 km
    src.feed(lines(far, HDT), 0.0)
    assert src.stats.rejected_by == {"range": 1} and src.latest(0.0) is None
    src.feed(lines(GGA, HDT), 0.0)
    assert src.latest(0.0) is not None


# --- bad input never raises and is counted ------------------------------------------------
def test_garbage_binary_truncated_overlong_are_counted():
    src = make()
    src.feed(b"\x00\xff\xfe\x10binary noise\r\n", 0.0)
    src.feed(b"hello world\r\n", 0.0)
    src.feed(lines(HDT[:-3] + "*00"), 0.0)                   # wrong checksum
    src.feed(b"$GPGGA,120000,50\r\n", 0.0)                   # truncated
    src.feed(b"$" + b"A" * 300 + b"*00\r\n", 0.0)            # overlong sentence
    src.feed(b"\x01" * 5000, 0.0)                            # noise without any newline...
    src.feed(b"\x02" * 5000 + b"\n", 0.0)                    # ...ends here: one overlong line
    src.feed(lines(HDT), 0.0)
    assert src.stats.rejected_by == {"binary": 1, "no start": 1, "checksum": 1, "no checksum": 1, "too long": 2}
    assert src.stats.accepted == 1 and src.best_heading(0.0) is not None


def test_random_bytes_never_raise_and_counts_add_up():
    rng = np.random.default_rng(42)
    src = make()
    good = lines(GGA, RMC, HDT, HDG, nmea("HEROT,1.0,A"), nmea("GNTHS,12.0,A"))
    for _ in range(300):
        src.feed(bytes(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8)), 0.0)
        if rng.random() < 0.5:
            src.feed(b"\n" + good, 0.0)
    st = src.stats
    assert st.received == st.accepted + st.invalid + st.ignored + st.rejected
    assert st.accepted >= 6 * 100 and st.rejected > 100


def test_mutated_fields_with_valid_checksums_never_raise():
    """Fields cut, emptied, doubled or replaced, checksum recomputed: reaches every handler."""
    rng = np.random.default_rng(3)
    bodies = [s[1:-3] for s in (GGA, RMC, HDT, HDG, HDM, nmea("HEROT,1.0,A"), nmea("GNTHS,12.0,A"),
                                nmea("GPGLL,5012.790800,N,00806.879600,W,130711,A,D"),
                                nmea("GPVTG,3.0,T,,,0.50,N,,,D"))]
    junk = ["", "X", "-1", "nan", "inf", "999999", "1e400", "0", "N", "A", ".", "12.3.4", "60.0", "-0"]
    src = make(variation_deg=1.0)
    kinds = set()
    for _ in range(3000):
        fields = bodies[int(rng.integers(len(bodies)))].split(",")
        for _ in range(int(rng.integers(1, 4))):
            if len(fields) < 2:
                break
            i = int(rng.integers(1, len(fields)))             # field 0 is the address
            op = rng.integers(4)
            if op == 0:
                fields[i] = junk[int(rng.integers(len(junk)))]
            elif op == 1:
                del fields[i]
            elif op == 2:
                fields.insert(i, junk[int(rng.integers(len(junk)))])
            else:
                fields = fields[:i]
        out = parse_sentence(nmea(",".join(fields) or "GPXXX"), 0.0, variation_deg=1.0)
        kinds.add(out.kind)
        src.feed(lines(nmea(",".join(fields) or "GPXXX")), 0.0)
        src.latest(0.0)
    assert kinds == {"accepted", "invalid", "rejected"}
    st = src.stats
    assert st.received == 3000 == st.accepted + st.invalid + st.ignored + st.rejected
    assert st.rejected_by.get("malformed", 0) > 100 and st.accepted > 100 and st.invalid > 100


def test_a_sentence_split_at_every_position_is_reassembled():
    data = lines(RMC, HDT)
    for cut in range(1, len(data)):
        src = make()
        src.feed(data[:cut], 0.0)
        src.feed(data[cut:], 0.0)
        assert (src.stats.accepted, src.stats.rejected) == (2, 0), cut



def test_missing_checksum_accepted_only_when_configured():
    src = make(require_checksum=False)
    src.feed(b"$GPHDT,274.07,T\r\n", 0.0)
    assert src.stats.accepted == 1 and src.stats.missing_checksum_accepted == 1


def test_course_over_ground_stands_in_for_heading_when_configured():
    src = make(heading_from_cog_min_sog_mps=2.0)
    slow = nmea("GPRMC,120000,A,5000.0000,N,00800.0000,W,2.0,45.0,010125,,,A")      # 1.03 m/s
    src.feed(lines(slow), 0.0)
    assert src.latest(0.0).heading_kind == "none"          # too slow: COG is noise
    src.feed(lines(RMC), 0.1)                                # 10 kn, COG 45
    nav = src.latest(0.1)
    assert nav.heading_kind == "cog" and math.degrees(nav.heading_rad) == pytest.approx(45.0)
    assert src.heading_source == "COG (GPRMC)"
    src.feed(lines(HDT), 0.2)                                # a heading sensor wins
    nav = src.latest(0.2)
    assert nav.heading_kind == "true" and math.degrees(nav.heading_rad) == pytest.approx(90.0)


def test_heading_from_a_second_input(tmp_path):
    import socket
    from nmea_helpers import opened, poll
    src = opened(url="udpin:127.0.0.1:0", extra_urls=("udpin:127.0.0.1:0",))
    try:
        gps_port = src.transport.address[1]
        compass_port = src._extra[0][0].address[1]
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.sendto(lines(GGA), ("127.0.0.1", gps_port))
        tx.sendto(lines(HDT), ("127.0.0.1", compass_port))
        tx.close()
        assert poll(src, lambda: src.stats.accepted == 2)
        nav = src.latest(0.0)
        assert nav.heading_kind == "true" and math.degrees(nav.heading_rad) == pytest.approx(90.0)
    finally:
        src.close()


def test_heading_from_mavlink_attitude():
    import socket
    from nmea_helpers import opened, poll

    from autopilot.mavlink_wire import dialect as M
    src = opened(url="udpin:127.0.0.1:0", heading_mavlink_url="udpin:127.0.0.1:0")
    try:
        att_port = src.attitude._conn.port.getsockname()[1]
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mav = M.MAVLink(None, srcSystem=250, srcComponent=1)
        tx.sendto(lines(GGA), ("127.0.0.1", src.transport.address[1]))
        tx.sendto(M.MAVLink_attitude_message(0, 0.0, 0.0, math.radians(-30.0), 0.0, 0.0, 0.0).pack(mav),
                  ("127.0.0.1", att_port))
        tx.sendto(M.MAVLink_attitude_message(0, 0.0, 0.0, math.nan, 0.0, 0.0, 0.0).pack(mav), ("127.0.0.1", att_port))
        tx.close()
        assert poll(src, lambda: src.stats.received == 3)
        nav = src.latest(0.0)
        assert nav.heading_kind == "true" and math.degrees(nav.heading_rad) == pytest.approx(330.0)
        assert src.heading_source == "ATTITUDE"
        assert src.stats.accepted_by == {"GGA": 1, "ATTITUDE": 1} and src.stats.rejected_by == {"ATTITUDE invalid": 1}
    finally:
        src.close()
