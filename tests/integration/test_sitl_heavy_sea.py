"""AUTO_HEAVY over the real links: the run's ground station sets it (PARAM_SET), the default
sails a harder-sea mission into the rudder's stop, and the autopilot process sets the two
heavy_weather parameters itself, at the moment and with the effect the lockstep
measurement (tools/stop_advisory.py) assumes.

Harder set, seed 1, mission 40 (the earliest warning of the set: 238 s), cut at 600 s.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from autopilot.configio import parse_sets
from hil.lockstep import run_lockstep
from hil.missions import MissionSetParams, generate_missions, mission_overrides
from hil.scenario import load_scenario
from hil.sitl import SitlError, run_sitl

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
from tools.stop_advisory import FollowsAdvice, advised_at  # noqa: E402

pytestmark = pytest.mark.timeout(300)


def test_auto_heavy_sets_the_parameters_in_the_running_vehicle(tmp_path):
    mission = generate_missions(MissionSetParams(count=50, seed=1))[40]
    scenario = load_scenario(REPO / "configs" / "scenarios" / "track_hard.yaml",
                             parse_sets(mission_overrides(mission) + ["duration_s=600"]))
    default = run_lockstep(scenario)
    t_rule = advised_at(default.track["t_s"], default.track["rudder_deg"],
                        default.controller.rudder.angle_max_deg)
    assert t_rule is not None and t_rule < 400.0
    made: list[FollowsAdvice] = []

    def follower(cfg):
        made.append(FollowsAdvice(cfg, scenario.controller))
        return made[-1]

    follows = run_lockstep(scenario, make_controller=follower)

    res = run_sitl(scenario, tmp_path / "sitl", lockstep=True, params={"AUTO_HEAVY": 1})
    said = [(t, text) for t, _sev, text in res.sitl["statustexts"]
            if "stop" in text or "AUTO_HEAVY" in text]
    assert [text for _t, text in said][1] == "AUTO_HEAVY: GUID_PRED_N 0, GUID_TRN_RSVF 1.6 set"
    assert said[0][1].endswith("of AUTO: heavy sea")
    assert abs(said[1][0] - t_rule) <= 2.0                   # the same rule, the same moment
    persisted = json.loads((tmp_path / "sitl" / "state" / "params.json").read_text())
    assert persisted["AUTO_HEAVY"] == 1.0 and persisted["GUID_PRED_N"] == 0.0
    assert persisted["GUID_TRN_RSVF"] == pytest.approx(1.6)
    # after the switch the vehicle sails as the lockstep run that takes the advice (the
    # track kept, PathController.reconfigure), not as the default
    t = np.arange(t_rule + 20.0, 590.0, 1.0)

    def rms(a, b, key):
        return float(np.sqrt(np.mean((np.interp(t, a.track["t_s"], a.track[key])
                                      - np.interp(t, b.track["t_s"], b.track[key])) ** 2)))

    assert rms(res, follows, "psi_d_deg") < 0.2 < rms(res, default, "psi_d_deg")
    assert rms(res, follows, "rudder_deg") < 2.0 < rms(res, default, "rudder_deg")


def test_a_refused_parameter_stops_the_run_with_its_name(tmp_path):
    scenario = load_scenario(REPO / "configs" / "scenarios" / "paper_prediction.yaml",
                             [("duration_s", 30.0)])
    with pytest.raises(SitlError, match="AUTO_HEAVY=5"):
        run_sitl(scenario, tmp_path / "sitl", lockstep=True, params={"AUTO_HEAVY": 5})


@pytest.mark.parametrize("extra, message", [(["--lockstep", "--param", "AUTO_HEAVY=1"], "links only"),
                                            (["--links-lockstep", "--param", "AUTO_HEAVY"], "NAME=NUMBER")])
def test_param_flag_errors_are_clear(tmp_path, capsys, extra, message):
    from hil.cli import main

    rc = main(["run", str(REPO / "configs" / "scenarios" / "paper_prediction.yaml"), "--out",
               str(tmp_path), *extra])
    assert rc == 2 and message in capsys.readouterr().err
