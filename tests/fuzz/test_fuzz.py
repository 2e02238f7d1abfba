"""Property-based fuzz suites of the input edges, 10,000 cases per kind (issue 9, section 4).

Hypothesis draws each case's seed (derandomized: CI runs the same cases every time; no
example database is written), tests/fuzz/fuzzlib.py makes the case from random.Random(seed) and
feeds it to the real parse/gate code in-process, and the rig checks the invariant after
every case: nothing raised out of the edge, the rudder the control part commands stays
within its limits, and the counters account for every input. `tools/fuzz.py --cases N`
runs the same generators for the long run (docs/reliability.md has its counts).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import random
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
import fuzzlib as F  # noqa: E402

CI_CASES = 10_000
SEEDS = st.integers(0, 2**63 - 1)      # one case per seed: reproducible with fuzzlib and random.Random(seed)
FUZZ = settings(max_examples=CI_CASES, deadline=None, database=None, derandomize=True,
                suppress_health_check=list(HealthCheck))


@pytest.fixture(autouse=True)
def quiet_logs():
    """The edges log bad input at a limited rate; 10,000 cases of it are not worth keeping."""
    logging.disable(logging.CRITICAL)
    yield
    logging.disable(logging.NOTSET)


def test_nmea_mutated_real_lines():
    rig = F.NmeaRig()

    @FUZZ
    @given(SEEDS)
    def case(seed: int) -> None:
        rng = random.Random(seed)
        rig.case(F.make_nmea(rng, rig.corpus))

    case()
    assert rig.cases >= CI_CASES
    st_ = rig.src.stats
    assert st_.rejected > 0.3 * rig.cases and st_.accepted > rig.cases      # both kinds were exercised
    assert {"speed", "range", "malformed", "checksum"} <= set(st_.rejected_by)


_NMEA_NUMBER = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                         st.floats(-1e6, 1e6).map(lambda x: f"{x:.4f}"), st.integers().map(str),
                         st.sampled_from(F.HUGE_TEXT), st.text(max_size=12))


def test_nmea_every_used_sentence_with_hypothesis_fields():
    # a further 3,000 NMEA cases: every sentence type the source uses, each field drawn by hypothesis
    rig = F.NmeaRig()
    kinds = {"GPRMC": 12, "GPGGA": 14, "GPVTG": 9, "HEHDT": 2, "HETHS": 2, "HCHDG": 5, "HCHDM": 2, "HEROT": 2,
             "GPGLL": 7}

    @settings(FUZZ, max_examples=3000)
    @given(st.sampled_from(sorted(kinds)).flatmap(
        lambda k: st.tuples(st.just(k), st.lists(_NMEA_NUMBER, min_size=kinds[k], max_size=kinds[k]))))
    def case(sentence):
        name, fields = sentence
        body = ",".join([name] + [f.replace(",", "").replace("*", "").replace("$", "") for f in fields])
        if not body.isascii():
            body = body.encode("ascii", "replace").decode()
        rig.case((F.nmea_sentence(body) + "\r\n").encode("latin-1", "replace"))

    case()
    assert rig.cases >= 3000


def test_mavlink_random_truncated_corrupted_and_hostile():
    rig = F.MavlinkRig()

    @FUZZ
    @given(SEEDS)
    def case(seed: int) -> None:
        rng = random.Random(seed)
        rig.case(F.make_mavlink(rng, rig.tx), rng)

    case()
    assert rig.cases >= CI_CASES
    stats = rig.bench.vehicle.links[0].stats
    assert stats.bad_data > 0.2 * rig.cases and stats.rx > 0.3 * rig.cases
    assert rig.nav.stats.rejected > 0 and sum(rig.nav.stats.rejected_by.values()) == rig.nav.stats.rejected


def test_can_random_frames_transfers_and_forged_status():
    rig = F.CanRig()
    try:
        @FUZZ
        @given(SEEDS)
        def case(seed: int) -> None:
            rng = random.Random(seed)
            rig.case(F.make_can(rng), rng)

        case()
        assert rig.cases >= CI_CASES
        st_ = rig.adapter.stats
        assert st_.rx_status_implausible > 0 and st_.rx.partial > 0 and st_.rx.malformed > 0
        assert st_.rx.expired > 0 and st_.rx_status > 0
    finally:
        rig.close()


def test_configuration_files():
    rig = F.ConfigRig()

    @FUZZ
    @given(SEEDS)
    def case(seed: int) -> None:
        rng = random.Random(seed)
        rig.case(F.make_config(rng, rig.corpus))

    case()
    assert rig.cases >= CI_CASES
    assert 0.2 * rig.cases < rig.refused < rig.cases          # both refused and accepted configs


@settings(max_examples=1000, deadline=None, database=None, derandomize=True)
@given(st.text(max_size=400))
def test_yaml_text_is_a_config_error_or_a_config(tmp_path_factory, text):
    path = tmp_path_factory.getbasetemp() / "fuzz.yaml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass") if text.isprintable() else \
        path.write_bytes(text.encode("utf-8", "surrogatepass"))
    try:
        data = F.load_yaml(path)
        F.ConfigRig().case(data) if isinstance(data, dict) else None
    except F.ConfigError:
        pass


_F64 = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=1000, deadline=None, database=None, derandomize=True)
@given(sog=_F64, cog=_F64, heading=_F64, rate=_F64, lat=_F64, lon=_F64, x=_F64, dist=_F64, cmd=_F64)
def test_no_value_raises_in_a_telemetry_encoder(sog, cog, heading, rate, lat, lon, x, dist, cmd):
    sys.path.insert(0, str(F.REPO / "tests" / "autopilot" / "links" / "mavlink"))
    from test_telemetry import FULL, NAV, OUT, packed_and_parsed

    from autopilot.links.mavlink.telemetry import PRODUCERS
    nav = dataclasses.replace(NAV, sog_mps=sog, cog_rad=cog, heading_rad=heading, yaw_rate_rad_s=rate)
    out = dataclasses.replace(OUT, psi_d_rad=heading, wp_dist_m=dist, cross_track_m=x, r_hat_rad_s=rate,
                              f_hat_rad_s2=x, target_bearing_rad=cog)
    view = dataclasses.replace(FULL, nav=nav, control=out, position_deg=(lat, lon), home=(lat, lon, x),
                               home_local=(x, x), rudder_command_rad=cmd, target_speed_mps=sog)
    for msg_id, producer in PRODUCERS.items():
        for msg in producer(view):
            assert packed_and_parsed(msg)[1].get_msgId() == msg_id
