"""Track-control scoring on hand-made tracks with known answers, and a generated mission in lockstep."""
import math
from pathlib import Path

import numpy as np
import pytest

from autopilot.configio import parse_sets
from autopilot.control.path_controller import controller_config, planned_track
from autopilot.types import Waypoint
from hil.lockstep import run_lockstep
from hil.track import TRACK_COLUMNS, RunResult
from hil.metrics import score
from hil.missions import MissionSetParams, generate_mission, mission_overrides
from hil.scenario import Scenario, load_scenario
from hil.track_metrics import STARTUP_S, passing_indices, track_score

ROOT = Path(__file__).resolve().parents[2]
WPS = ((0.0, 0.0), (4000.0, 0.0), (4000.0, 5000.0))      # north, then a 90 deg turn to the east
CFG = controller_config({})


def run_along(offset_m=lambda s: 0.0, rudder_deg=None, speed=7.0):
    """A RunResult whose ship sails the planned track, offset_m(s) to its right."""
    track = planned_track(CFG, [Waypoint(n, e) for n, e in WPS])
    s = np.arange(0.0, track.end_s_m + 300.0, speed * 1.0)
    pts = [track.at(x) for x in s]
    off = np.array([offset_m(x) for x in s])
    north = np.array([p[0] for p in pts]) - off * np.sin([p[2] for p in pts])
    east = np.array([p[1] for p in pts]) + off * np.cos([p[2] for p in pts])
    n = len(s)
    tr = {c: np.zeros(n) for c in TRACK_COLUMNS}
    tr["t_s"] = np.arange(n) * 1.0
    tr["north_m"], tr["east_m"] = north, east
    tr["sog_mps"] = np.full(n, speed)
    idx = np.array(passing_indices(WPS, north, east))
    tr["active_index"] = np.where(np.arange(n) < idx[0], 1, 2).astype(float)
    if rudder_deg is not None:
        tr["rudder_deg"] = rudder_deg(n)
    sc = Scenario(name="synthetic", vessel="x.yaml", waypoints=WPS)
    return RunResult(sc, CFG, tr, 1.0, 2, True, 189.0, 0.0), track


def test_sailing_the_planned_track_scores_zero_deviation_and_the_planned_corner_cut():
    res, track = run_along()
    m = track_score(res)
    assert m["turn_dev_max_m"] == pytest.approx(0.0, abs=0.05)
    assert m["straight_xte_rms_m"] == pytest.approx(0.0, abs=0.05)
    assert m["polyline_overshoot_max_m"] == pytest.approx(0.0, abs=1e-6)   # round-off only
    assert m["waypoints_passed"] == 2 and m["passed_in_order"]
    assert m["turn_replans"] == 0 and m["turn_replan_max_scale"] == 1.0
    # the mission ends on the final waypoint's normal line: at the track's end_s, 7 m/s
    assert m["mission_time_s"] == pytest.approx(math.ceil(track.end_s_m / 7.0), abs=1.0)
    apex_n, apex_e, *_ = track.at(track.waypoint_s[1])
    assert m["corner_cut_max_m"] == pytest.approx(math.hypot(apex_n - 4000.0, apex_e), abs=4.0)
    assert m["corner_cut_max_m"] > 0.0                      # the planned turn is inside the corner
    assert m["rudder_at_limit_fraction"] == 0.0


def test_offset_on_straights_and_in_the_turn_are_scored_apart():
    res, track = run_along()
    (turn,) = track.turns
    inside = lambda s: 12.0 if turn.start_s_m <= s <= turn.end_s_m else (3.0 if s > 1500.0 else 0.0)  # noqa
    res, _ = run_along(inside)
    m = track_score(res)
    assert m["turn_dev_max_m"] == pytest.approx(12.0, abs=0.05)
    # straights after the start-up: 3 m right of the track everywhere but the first 1500 m
    t_startup_end = STARTUP_S * 7.0
    assert t_startup_end < 1500.0
    assert m["straight_xte_max_m"] == pytest.approx(3.0, abs=0.05)
    assert 0.0 < m["straight_xte_rms_m"] < 3.0


def test_rudder_at_its_limit_counts_the_mission_time_only():
    def rudder(n):
        r = np.zeros(n)
        r[: n // 10] = 35.0
        return r
    res, track = run_along(rudder_deg=rudder)
    m = track_score(res)
    n_mission = int(math.ceil(track.end_s_m / 7.0)) + 1
    assert m["rudder_at_limit_fraction"] == pytest.approx((len(res.track["t_s"]) // 10) / n_mission, rel=0.02)


def test_overshoot_beyond_the_polyline_outside_the_turn():
    # a ship that swings 25 m beyond the new (eastward) leg, i.e. north of it, after the corner
    res, track = run_along()
    tr = res.track
    after = (tr["east_m"] > 500.0) & (tr["east_m"] < 2000.0)
    tr["north_m"] = np.where(after, 4025.0, tr["north_m"])
    m = track_score(res)
    assert m["polyline_overshoot_max_m"] == pytest.approx(25.0, abs=0.01)


def test_passing_lines_bisector_then_normal():
    north = np.array([0.0, 3000.0, 3990.0, 4100.0, 4100.0, 4000.0, 4000.0])
    east = np.array([0.0, 0.0, 0.0, 0.0, 200.0, 4999.0, 5001.0])
    # the 90 deg corner's bisector runs north-east/south-west through (4000, 0)
    assert passing_indices(WPS, north, east) == [3, 6]
    assert passing_indices(WPS, north[:4], east[:4]) == [3, None]


def test_a_line_crossed_far_before_its_waypoint_on_the_track_is_not_a_pass():
    """An overshooting turn swings across the final waypoint's normal line long before the
    ship gets there along the track: by the lines alone the mission ended then."""
    wps = ((0.0, 0.0), (4000.0, 0.0), (4000.0, -500.0))
    # past WP1's bisector (n - e >= 4000), out to e = -900 (beyond the final waypoint's
    # normal line e <= -500) at s = 4600, back inside, then along the last leg past it
    north = np.array([0.0, 4100.0, 5200.0, 4800.0, 4000.0, 4000.0])
    east = np.array([0.0, 50.0, -900.0, -100.0, -400.0, -510.0])
    s = np.array([0.0, 4150.0, 4600.0, 5600.0, 6400.0, 6510.0])
    waypoint_s = (0.0, 4100.0, 6500.0)
    assert passing_indices(wps, north, east) == [1, 2]              # the lines alone
    assert passing_indices(wps, north, east, s, waypoint_s) == [1, 5]


@pytest.fixture(scope="module")
def short_mission_run():
    # three legs of 3-4 km, turns of 40-100 deg (88 deg to port, then 66 to starboard)
    params = MissionSetParams(count=1, seed=3, legs_min=3, legs_max=3, leg_min_m=3000.0,
                              leg_max_m=4000.0, turn_min_deg=40.0, turn_max_deg=100.0)
    m = generate_mission(params, 0)
    res = run_lockstep(load_scenario(ROOT / "configs/scenarios/paper_prediction.yaml",
                                     parse_sets(mission_overrides(m))))
    return m, res


def test_default_preset_sails_a_generated_mission_on_its_planned_track(short_mission_run):
    m, res = short_mission_run
    t = track_score(res)
    assert abs(m.turns_deg[0]) >= 40.0 and abs(m.turns_deg[1]) >= 40.0
    assert t["waypoints_passed"] == 3 and t["passed_in_order"]
    assert t["planned_turns_not_fitted"] == 0
    assert t["turn_dev_max_m"] < 15.0                      # the p95 target
    assert t["straight_xte_rms_m"] is not None and t["straight_xte_rms_m"] < 3.0
    assert t["polyline_overshoot_max_m"] < 10.0
    assert t["rudder_at_limit_fraction"] <= 0.02
    # the same numbers come with metrics.json
    assert score(res)["track"]["turn_dev_max_m"] == pytest.approx(t["turn_dev_max_m"])


def test_paper_overshoot_on_a_planned_track_is_not_the_next_corners_planned_cut():
    # north, east, north: a starboard then a port turn; the planned track cuts the second
    # corner on its inside, which is beyond the middle leg on the outside of the first turn
    wps = ((0.0, 0.0), (4000.0, 0.0), (4000.0, 6000.0), (10000.0, 6000.0))
    track = planned_track(CFG, [Waypoint(n, e) for n, e in wps])
    s = np.arange(0.0, track.end_s_m + 300.0, 7.0)
    pts = np.array([track.at(x)[:2] for x in s])
    n = len(s)
    tr = {c: np.zeros(n) for c in TRACK_COLUMNS}
    tr["t_s"] = np.arange(n) * 1.0
    tr["north_m"], tr["east_m"] = pts[:, 0], pts[:, 1]
    tr["sog_mps"] = np.full(n, 7.0)
    idx = passing_indices(wps, pts[:, 0], pts[:, 1])
    tr["active_index"] = (1 + sum(np.arange(n) >= k for k in idx[:-1])).astype(float)
    # the controller's y_e is to the active leg (right of it > 0)
    leg = np.clip(tr["active_index"].astype(int), 1, 3)
    a, b = np.array(wps)[leg - 1], np.array(wps)[leg]
    th = np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0])
    tr["y_e_m"] = -(pts[:, 0] - a[:, 0]) * np.sin(th) + (pts[:, 1] - a[:, 1]) * np.cos(th)
    res = RunResult(Scenario(name="zigzag", vessel="x.yaml", waypoints=wps), CFG, tr, 1.0, 3, True,
                    189.0, 0.0)
    m = score(res)
    # sailed exactly: no overshoot, although on the middle leg the ship is well beyond it
    # on the outside of the first turn while that leg is active (the second corner's cut)
    on_middle = tr["active_index"] == 2
    assert (tr["y_e_m"][on_middle] < -50.0).any()
    assert m["overshoot_metric"] == "planned track"
    assert m["max_overshoot_m"] == pytest.approx(0.0, abs=0.05)
    assert m["xte_rms_m"] == pytest.approx(0.0, abs=0.05)
    polyline = controller_config({"guidance": {"track": "polyline"}})
    legacy = score(RunResult(res.scenario, polyline, tr, 1.0, 3, True, 189.0, 0.0))
    assert legacy["overshoot_metric"] == "active leg" and legacy["max_overshoot_m"] > 50.0


def test_turn_deviation_after_the_start_up_leaves_out_only_the_first_seconds():
    res, track = run_along()
    (turn,) = track.turns

    def off(s: float) -> float:        # 40 m off in the turn's first 70 m, 5 m in the rest
        if turn.start_s_m <= s <= turn.start_s_m + 70.0:
            return 40.0
        return 5.0 if turn.start_s_m < s <= turn.end_s_m else 0.0

    res, _ = run_along(off)
    t_turn0 = turn.start_s_m / 7.0
    assert t_turn0 + 10.0 > STARTUP_S               # as sailed, the turn begins after the start-up
    m = track_score(res)
    assert m["turn_dev_max_m"] == pytest.approx(40.0, abs=0.05)
    assert m["turn_dev_settled_max_m"] == pytest.approx(40.0, abs=0.05)
    # the same samples on a clock running twice as fast: the 40 m now lie in the start-up
    res.track["t_s"] = res.track["t_s"] * 0.5
    assert 0.5 * (t_turn0 + 10.0) < STARTUP_S
    m = track_score(res)
    assert m["turn_dev_max_m"] == pytest.approx(40.0, abs=0.05)
    assert m["turn_dev_settled_max_m"] == pytest.approx(5.0, abs=0.05)


def test_rudder_reserve_replans_in_lockstep_and_the_scoring_replays_the_sailed_track():
    """heavy_weather on a short generated mission in the harder sea (seed 5, mission 2: one
    turn re-planned): the run carries the controller's re-plans, the scored track is the
    controller's own final track node for node, and the rudder never leaves its limits."""
    from autopilot.control.path_controller import PathController
    from hil.missions import generate_missions
    from hil.track_metrics import planned_track_of

    made = []

    class Spy(PathController):
        def __init__(self, cfg):
            super().__init__(cfg)
            made.append(self)

    m = generate_missions(MissionSetParams(count=3, seed=5, legs_min=2, legs_max=3))[2]
    sc = load_scenario(ROOT / "configs" / "scenarios" / "track_hard.yaml",
                       parse_sets(mission_overrides(m) + ["controller.preset=heavy_weather"]))
    res = run_lockstep(sc, make_controller=Spy)
    ctl = made[-1]
    assert res.turn_replans and res.turn_replans == tuple(ctl.replans)
    sailed = planned_track_of(res)
    assert np.array_equal(sailed.north, ctl.track.north) and np.array_equal(sailed.east, ctl.track.east)
    static = planned_track(res.controller, [Waypoint(n, e) for n, e in sc.waypoints])
    rp = res.turn_replans[0]
    assert next(t for t in sailed.turns if t.index == rp.index).radius_m > \
        1.2 * next(t for t in static.turns if t.index == rp.index).radius_m
    limit = res.controller.rudder.angle_max_deg
    assert np.abs(res.track["rudder_cmd_deg"]).max() <= limit + 1e-9
    t = track_score(res)
    assert t["passed_in_order"] and t["rudder_at_limit_fraction"] <= 0.02
    assert t["turn_replans"] == len(ctl.replans)
    assert t["turn_replan_max_scale"] == max(r.scale for r in ctl.replans) > 1.0
