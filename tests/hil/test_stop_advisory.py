"""tools/stop_advisory.py: its offline rule is AUTO's (autopilot.modes.auto constants), and the
controller that takes the advice switches when that rule fires, on one real lockstep mission."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from autopilot.modes.auto import STOP_ADVISE_FRACTION, STOP_ADVISE_S  # noqa: E402
from hil.missions import MissionSetParams, generate_missions, mission_overrides  # noqa: E402
from tools.stop_advisory import _run, advised_at  # noqa: E402


def test_rule_needs_both_the_time_and_the_fraction():
    t = np.arange(0.0, 10_000.0, 1.0)
    rudder = np.zeros_like(t)
    rudder[(t >= 100.0) & (t < 100.0 + STOP_ADVISE_S)] = 35.0          # exactly 60 s: not more
    assert advised_at(t, rudder, 35.0) is None
    rudder[(t >= 5000.0) & (t < 5100.0)] = -34.96                       # within the margin
    # 60 s before, then more than 60 s: fires once the fraction also holds
    at = advised_at(t, rudder, 35.0)
    assert at is not None and 5000.0 < at < 5100.0
    stop_s = STOP_ADVISE_S + (at - 5000.0) + 1.0
    assert stop_s > STOP_ADVISE_FRACTION * at
    assert advised_at(t, np.full_like(t, 34.0), 35.0) is None            # off the stop


def test_follower_switches_where_the_rule_fires_harder_mission_48():
    mission = generate_missions(MissionSetParams(count=50, seed=1))[48]
    default = _run(("harder", 48, mission_overrides(mission), False))
    follows = _run(("harder", 48, mission_overrides(mission), True))
    advised = default["advised_t_s"][0]              # AUTO's rule, the only one asked
    assert advised is not None
    assert follows["switched_t_s"] is not None
    assert abs(follows["switched_t_s"] - advised) <= 0.2   # one control step
    assert follows["at_limit_fraction"] != default["at_limit_fraction"]   # the advice did change the run
