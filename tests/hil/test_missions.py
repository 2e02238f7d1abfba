"""The seeded mission generator: ranges, clearance, determinism, --set round trip."""
import math
from pathlib import Path

import numpy as np
import pytest

from autopilot.configio import ConfigError, parse_sets
from hil.missions import (DURATION_SPEED_MPS, START_BEFORE_M, MissionSetParams, generate_mission, generate_missions,
                          min_nonadjacent_distance, mission_overrides, turn_angles_deg)
from hil.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
PRED = ROOT / "configs/scenarios/paper_prediction.yaml"


@pytest.fixture(scope="module")
def missions():
    return generate_missions(MissionSetParams(count=200, seed=7))


def test_leg_count_lengths_and_turns_are_within_their_ranges(missions):
    assert len(missions) == 200
    counts = {len(m.waypoints) - 1 for m in missions}
    assert counts == {4, 5, 6, 7, 8}
    for m in missions:
        w = np.asarray(m.waypoints)
        legs = np.hypot(*np.diff(w, axis=0).T)
        assert legs.min() >= 1500.0 - 0.2 and legs.max() <= 6000.0 + 0.2      # 0.1 m rounding
        assert len(m.turns_deg) == len(legs) - 1
        mags = np.abs(m.turns_deg)
        assert mags.min() >= 20.0 - 0.01 and mags.max() <= 150.0 + 0.01
        assert m.turns_deg == pytest.approx(turn_angles_deg(m.waypoints))
        assert m.waypoints[0] == (0.0, 0.0)


def test_turns_go_to_both_sides_and_span_the_range(missions):
    turns = np.concatenate([m.turns_deg for m in missions])
    assert np.mean(turns > 0) == pytest.approx(0.5, abs=0.05)
    assert np.abs(turns).min() < 25.0 and np.abs(turns).max() > 145.0
    # and within single missions, not only across the set
    assert sum(1 for m in missions if min(m.turns_deg) < 0 < max(m.turns_deg)) > 150


def test_non_adjacent_legs_keep_the_clearance(missions):
    for m in missions:
        assert min_nonadjacent_distance(m.waypoints) >= 1500.0


def test_clearance_check_sees_a_crossing_and_a_near_pass():
    crossing = ((0.0, 0.0), (2000.0, 0.0), (2000.0, 2000.0), (1000.0, 2000.0), (1000.0, -1000.0))
    assert min_nonadjacent_distance(crossing) == 0.0
    near = ((0.0, 0.0), (2000.0, 0.0), (2000.0, 2000.0), (500.0, 2000.0), (500.0, 700.0))
    assert min_nonadjacent_distance(near) == pytest.approx(700.0)


def test_generation_is_deterministic_and_mission_k_does_not_depend_on_count(missions):
    again = generate_missions(MissionSetParams(count=200, seed=7))
    assert again == missions
    few = generate_missions(MissionSetParams(count=5, seed=7))
    assert few == missions[:5]
    assert generate_mission(MissionSetParams(seed=7), 123) == missions[123]
    other = generate_missions(MissionSetParams(count=5, seed=8))
    assert all(a.waypoints != b.waypoints for a, b in zip(few, other))


def test_initial_state_is_on_the_first_leg_before_the_start(missions):
    for m in missions[:50]:
        (n0, e0), (n1, e1) = m.waypoints[0], m.waypoints[1]
        course = math.atan2(e1 - e0, n1 - n0)
        assert math.radians(m.initial.heading_deg) % (2 * math.pi) == pytest.approx(
            course % (2 * math.pi), abs=1e-5)
        assert m.initial.north_m == pytest.approx(n0 - START_BEFORE_M * math.cos(course), abs=0.01)
        assert m.initial.east_m == pytest.approx(e0 - START_BEFORE_M * math.sin(course), abs=0.01)
        assert 0.0 <= m.initial.heading_deg < 360.0


def test_overrides_turn_a_scenario_into_the_mission(missions):
    for m in missions[:20]:
        sc = load_scenario(PRED, parse_sets(mission_overrides(m)))
        assert sc.waypoints == m.waypoints                      # exact, not approximate
        assert sc.initial.north_m == m.initial.north_m
        assert sc.initial.east_m == m.initial.east_m
        assert sc.initial.heading_deg == m.initial.heading_deg
        assert sc.initial.r_deg_s == sc.initial.v_mps == 0.0
        assert sc.initial.u_mps == 7.2                          # the scenario's own speed
        assert sc.duration_s == m.duration_s >= m.length_m / DURATION_SPEED_MPS
    sc = load_scenario(PRED, parse_sets(mission_overrides(missions[0], with_duration=False)))
    assert sc.duration_s == 4500.0


@pytest.mark.parametrize("kwargs", [{"count": 0}, {"legs_min": 5, "legs_max": 4},
                                    {"leg_min_m": 0.0}, {"turn_max_deg": 180.0},
                                    {"turn_min_deg": 30.0, "turn_max_deg": 20.0},
                                    {"clearance_m": -1.0}])
def test_bad_parameters_are_config_errors(kwargs):
    with pytest.raises(ConfigError):
        MissionSetParams(**kwargs)


def test_impossible_clearance_is_a_clear_error():
    with pytest.raises(ConfigError, match="clearance"):
        generate_mission(MissionSetParams(legs_min=8, leg_min_m=1500.0, leg_max_m=1500.0,
                                          turn_min_deg=140.0, turn_max_deg=149.0,
                                          clearance_m=5000.0), 0)
