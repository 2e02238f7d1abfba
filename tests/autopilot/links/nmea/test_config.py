"""The `nav.nmea:` sub-section: YAML keys, validation, the factory and the shipped example."""
from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
import yaml

from autopilot.app import nav_factories
from autopilot.clock import ManualClock, SimFollowerClock
from autopilot.config import config_from_mapping
from autopilot.configio import ConfigError, replace_dotted
from autopilot.links.nmea import NmeaConfig, NmeaNavSource

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from nmea_helpers import REPO  # noqa: E402


def test_yaml_keys_and_validation():
    cfg = config_from_mapping({"nav": {"source": "nmea", "url": "/dev/ttyUSB1,38400",
                                       "nmea": {"heading_max_age_s": 0.5, "variation_deg": -3.5}}})
    assert cfg.nav.nmea.heading_max_age_s == 0.5 and cfg.nav.nmea.variation_deg == -3.5
    assert cfg.nav.nmea.position_max_age_s == 3.0                    # a missing key: the default
    assert config_from_mapping({}).nav.source == "mavlink"           # old configs unchanged
    for bad in ({"heading_max_age_s": 0.0}, {"variation_deg": 200.0}, {"baud": 0},
                {"max_line_chars": 40}, {"reconnect_s": 601.0}):
        with pytest.raises(ConfigError):
            NmeaConfig(**bad)
    with pytest.raises(ConfigError, match="nmea_headng"):
        config_from_mapping({"nav": {"nmea_headng_max_age_s": 1.0}})


def test_unknown_and_moved_keys_are_errors_that_name_them():
    with pytest.raises(ConfigError, match=r"boat\.yaml.*nav\.nmea\.headng_max_age_s: unknown key"):
        config_from_mapping({"nav": {"nmea": {"headng_max_age_s": 1.0}}}, "boat.yaml")
    # the old flat names say where they went
    with pytest.raises(ConfigError, match=r"nav\.nmea_heading_max_age_s: .*nav\.nmea\.heading_max_age_s"):
        config_from_mapping({"nav": {"source": "nmea", "nmea_heading_max_age_s": 0.5}})
    with pytest.raises(ConfigError, match=r"nav\.nmea: expected a mapping"):
        config_from_mapping({"nav": {"nmea": 3}})
    with pytest.raises(ConfigError, match=r"nav\.nmea.*variation_deg=200"):
        config_from_mapping({"nav": {"nmea": {"variation_deg": 200.0}}})


def test_set_reaches_the_sub_section():
    data = replace_dotted({"nav": {"source": "nmea"}}, "nav.nmea.require_checksum", False)
    assert config_from_mapping(data).nav.nmea.require_checksum is False


def test_sim_clock_with_nmea_is_refused_at_load():
    with pytest.raises(ConfigError, match="clock: sim"):
        config_from_mapping({"nav": {"source": "nmea", "clock": "sim"}})


def test_factory_builds_nmea_and_refuses_sim_clock():
    cfg = config_from_mapping({"nav": {"source": "nmea", "url": "loop://", "clock": "monotonic"}})
    src = nav_factories()["nmea"](cfg, ManualClock(), None)
    assert isinstance(src, NmeaNavSource)
    src.close()
    src.close()                                            # idempotent
    src.service()                                          # after close: nothing, no raise
    with pytest.raises(ConfigError, match="clock: sim"):
        nav_factories()["nmea"](cfg, SimFollowerClock(), SimFollowerClock().observe)


def test_boat_example_nmea_section_is_a_valid_config():
    """configs/autopilot/boat.example.yaml carries the NMEA nav section commented out: it must load."""
    text = (REPO / "configs" / "autopilot" / "boat.example.yaml").read_text()
    block = re.search(r"^# nav:\n((?:#   .*\n)+)", text, re.M)
    assert block is not None
    nav = yaml.safe_load("nav:\n" + "".join(ln[1:] + "\n" for ln in block.group(1).splitlines()))["nav"]
    data = yaml.safe_load(text)
    data["nav"] = nav
    cfg = config_from_mapping(data, "boat.example.yaml")
    assert cfg.nav.source == "nmea" and cfg.nav.url.endswith(",38400")
    assert cfg.nav.nmea.heading_max_age_s == 0.5
    assert cfg.nav.nmea.variation_deg is None and cfg.nav.nmea.require_checksum is True
