"""Parameter table: names, unit scale, validation through the config, persistence."""
from __future__ import annotations

import json
import math

import pytest

from autopilot.config import AutopilotConfig
from autopilot.configio import ConfigError
from autopilot.params import PARAM_TABLE, PARAM_TYPE_INT32, ParamSpec, ParamStore, replace_path


def test_table_names_unique_short_and_paths_exist():
    store = ParamStore(AutopilotConfig())        # raises if a path does not exist
    names = [s.name for s in PARAM_TABLE]
    assert len(names) == len(set(names)) == store.count
    assert all(len(n) <= 16 and n.isascii() and n == n.upper() for n in names)


def test_unit_scale_and_set_reaches_config(tmp_path):
    seen = []
    store = ParamStore(AutopilotConfig(), tmp_path / "p.json", on_change=seen.append)
    i = store.index_of("GUID_GAIN_KM")
    assert store.value(i) == pytest.approx(store.config.controller.guidance.gain_per_m * 1000.0)
    index, ok = store.set("GUID_GAIN_KM", 5.0)
    assert ok and index == i
    assert store.config.controller.guidance.gain_per_m == pytest.approx(0.005)
    assert seen and seen[-1].controller.guidance.gain_per_m == pytest.approx(0.005)
    assert json.loads((tmp_path / "p.json").read_text()) == {"GUID_GAIN_KM": 5.0}


@pytest.mark.parametrize("name, value", [("WP_RADIUS", -1.0), ("GUID_AMP_DEG", 95.0),
                                         ("GUID_PRED_N", 2.5), ("GUID_USE_BETA", 3.0),
                                         ("ADRC_KP", math.nan)])
def test_refused_values_keep_old(name, value):
    store = ParamStore(AutopilotConfig())
    i = store.index_of(name)
    old = store.value(i)
    index, ok = store.set(name, value)
    assert index == i and not ok and store.value(i) == old or (math.isnan(old) and math.isnan(store.value(i)))
    assert store.stats.sets_refused == 1


def test_running_system_may_refuse():
    def refuse(_cfg):
        raise ConfigError("no")
    store = ParamStore(AutopilotConfig(), on_change=refuse)
    before = store.config.controller.guidance.acceptance_radius_m
    _, ok = store.set("WP_RADIUS", before + 100.0)
    assert not ok and store.config.controller.guidance.acceptance_radius_m == before


def test_int_and_bool_params():
    store = ParamStore(AutopilotConfig())
    assert store.specs[store.index_of("GUID_PRED_N")].param_type == PARAM_TYPE_INT32
    assert store.set("GUID_USE_BETA", 0.0)[1]
    assert store.config.controller.guidance.use_sideslip is False
    assert store.set("GUID_PRED_N", 12.0)[1] and store.config.controller.guidance.prediction_steps == 12


def test_persisted_overrides_survive_restart(tmp_path):
    path = tmp_path / "params.json"
    ParamStore(AutopilotConfig(), path).set("WP_RADIUS", 321.0)
    path_text = path.read_text()
    again = ParamStore(AutopilotConfig(), path)
    assert again.load() == 1
    assert again.config.controller.guidance.acceptance_radius_m == 321.0
    assert again.stats.sets_accepted == 0 and path.read_text() == path_text


def test_bad_persisted_file_is_counted(tmp_path):
    path = tmp_path / "params.json"
    path.write_text(json.dumps({"WP_RADIUS": -3, "NOPE": 1, "GUID_AMP_DEG": "x"}))
    store = ParamStore(AutopilotConfig(), path)
    assert store.load() == 0 and store.stats.load_errors == 3


def test_spec_rejects_long_names_and_missing_paths():
    with pytest.raises(ConfigError):
        ParamSpec("A_VERY_LONG_NAME_X", "modes.rtl_arrive_m")
    with pytest.raises(ConfigError):
        ParamStore(AutopilotConfig(), specs=(ParamSpec("X", "modes.nope"),))
    with pytest.raises(ConfigError):
        replace_path(AutopilotConfig(), "modes.nope", 1)
