"""hil's Scenario is the simulator's scenario plus the runners' keys: one declaration each."""
import dataclasses
from pathlib import Path

import pytest

from autopilot.configio import ConfigError
from hil.scenario import Scenario, load_scenario
from sim_bridge.scenario import FOREIGN_KEYS, SimScenario, load_sim_scenario

PRED = Path(__file__).resolve().parents[2] / "configs" / "scenarios" / "paper_prediction.yaml"


def test_fields_are_the_simulators_plus_the_foreign_keys():
    sim = {f.name: f.type for f in dataclasses.fields(SimScenario)}
    hil = {f.name: f.type for f in dataclasses.fields(Scenario)}
    assert set(hil) == set(sim) | set(FOREIGN_KEYS)
    assert all(hil[k] == sim[k] for k in sim)          # inherited, not re-declared
    assert issubclass(Scenario, SimScenario)


def test_both_readers_see_the_same_simulator_sections():
    sets = [("seed", 7), ("sensors.heading_deg", 0.2), ("initial.u_mps", 6.0)]
    hil, sim = load_scenario(PRED, sets), load_sim_scenario(PRED, sets)
    for f in dataclasses.fields(SimScenario):
        assert getattr(hil, f.name) == getattr(sim, f.name), f.name
    assert hil.name == "paper_prediction" and len(hil.waypoints) == 6 and hil.after_finish_s == 60.0


@pytest.mark.parametrize("key, value, match", [
    ("waypoints", [[0.0, 0.0]], "at least two"),
    ("duration_s", 0.0, "duration_s"),                 # the simulator's check, inherited
    ("controller_period_s", 0.15, "whole multiple"),
    ("after_finish_s", -1.0, "after_finish_s"),
])
def test_bad_values_are_refused_with_the_key(key, value, match):
    with pytest.raises(ConfigError, match=match):
        load_scenario(PRED, [(key, value)])
