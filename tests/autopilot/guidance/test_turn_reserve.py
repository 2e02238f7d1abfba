"""The rudder reserve: scaled turn designs, the estimate by heading, re-plans ahead of the ship."""
import math

import numpy as np
import pytest

from autopilot.control.path_controller import (RESERVE_HOLD_M, PathController, TurnReplan,
                                               parse_turn_replans,
                                               controller_config, replan_turn, replay_replans,
                                               turn_design)
from autopilot.guidance.planner import plan_track
from autopilot.guidance.turn_reserve import ReserveEstimate, in_turn_rad, turn_scale, turn_taken_rad
from autopilot.guidance.turns import TurnDesign, rudder_profile, turn_shape
from autopilot.types import Waypoint

DESIGN = TurnDesign.from_nomoto(0.048, 92.3, 7.2, math.radians(5), math.radians(9),
                                math.radians(6), math.radians(9))
DEG = math.radians(1.0)
# a mission with room for its turns: 6 km legs, 60 deg to starboard, 90 deg to port
MISSION = [Waypoint(0.0, 0.0), Waypoint(6000.0, 0.0), Waypoint(9000.0, 5196.2),
           Waypoint(14196.2, 2196.2), Waypoint(20000.0, 2196.2)]


def test_scaled_design_divides_every_rudder_of_a_turn():
    k = 1.8
    gentle = DESIGN.scaled(k)
    assert gentle.design_radius_m == pytest.approx(k * DESIGN.design_radius_m)
    assert gentle.least_radius_m == pytest.approx(k * DESIGN.least_radius_m)
    for d in (DESIGN, gentle):
        assert d.transition_m(d.design_radius_m) == pytest.approx(DESIGN.transition_m(DESIGN.design_radius_m))
    peak = np.abs(rudder_profile(turn_shape(math.radians(90), DESIGN.design_radius_m, DESIGN).pieces,
                                 DESIGN)).max()
    peak_k = np.abs(rudder_profile(turn_shape(math.radians(90), gentle.design_radius_m, gentle).pieces,
                                   gentle)).max()
    assert peak == pytest.approx(math.radians(9), rel=1e-3)
    assert peak_k == pytest.approx(peak / k, rel=1e-3)
    with pytest.raises(ValueError):
        DESIGN.scaled(0.5)


def test_turn_scale_is_one_with_reserve_and_the_shortfall_without():
    args = dict(limit_rad=35 * DEG, peak_rad=9 * DEG, sigmas=2.0, margin_rad=2 * DEG, max_scale=3.0)
    assert turn_scale(0.5, taken_rad=10 * DEG, std_rad=4 * DEG, **args) == 1.0      # 15 left
    # 35 - 2 - 2*4 - 19 = 6 deg left for a 9 deg turn: 1.5 times gentler
    assert turn_scale(0.5, taken_rad=19 * DEG, std_rad=4 * DEG, **args) == pytest.approx(1.5)
    assert turn_scale(0.5, taken_rad=30 * DEG, std_rad=4 * DEG, **args) == 3.0        # capped
    # the sea helping the turn (taken < 0) leaves more than the limit's margin
    assert turn_scale(-0.5, taken_rad=-19 * DEG, std_rad=4 * DEG, **args) == 1.0


def test_turn_factor_on_all_or_only_beyond_a_threshold():
    # factor 1.6 on all of 20 deg (the presets): 32 deg
    assert in_turn_rad(20 * DEG, 1.6) == pytest.approx(32 * DEG)
    # beyond 14 deg only (turn_reserve_factor_from_deg, docs/results.md "Tuning" step 10):
    # 20 + 1.0 * (20 - 14) = 26 deg; below the threshold, and the sea helping the turn, unchanged
    assert in_turn_rad(20 * DEG, 2.0, 14 * DEG) == pytest.approx(26 * DEG)
    assert in_turn_rad(10 * DEG, 2.0, 14 * DEG) == pytest.approx(10 * DEG)
    assert in_turn_rad(-5 * DEG, 1.6) == pytest.approx(-5 * DEG)
    assert in_turn_rad(20 * DEG, 1.0, 14 * DEG) == pytest.approx(20 * DEG)


def feed(est, heading_deg, hold_deg, seconds, rudder=lambda t: 0.0, dt=0.1):
    t = 0.0
    while t < seconds:
        est.update(math.radians(heading_deg), math.radians(hold_deg), rudder(t), dt)
        t += dt


def test_estimate_by_heading_and_the_worst_for_unseen_headings():
    est = ReserveEstimate(tau_s=60.0, settle_s=120.0)
    feed(est, 90.0, 40.0, 100.0)            # the observer's start-up: left out of the bins
    feed(est, 90.0, 10.0, 300.0)
    feed(est, 135.0, 20.0, 300.0)
    feed(est, 300.0, -5.0, 300.0)
    assert math.degrees(est.bin_mean_rad(math.radians(95.0))) == pytest.approx(10.0)
    assert est.bin_mean_rad(math.radians(200.0)) is None
    # a starboard turn from 90 to 120 sweeps the 90 and 120 bins: the worst of them is 20
    assert math.degrees(est.taken_rad(1.0, math.radians(90), math.radians(30))) == pytest.approx(20.0)
    # from 60 to 80 nothing seen: the worst seen toward starboard (20)
    assert math.degrees(est.taken_rad(1.0, math.radians(60), math.radians(20))) == pytest.approx(20.0)
    # toward port the sea takes at most 5 deg (heading 300)
    assert math.degrees(est.taken_rad(-1.0, math.radians(300), -math.radians(10))) == pytest.approx(5.0)
    # an overshooting port turn at 300 also rejoins to starboard, past 255 deg: unseen -> 20
    assert math.degrees(turn_taken_rad(est, math.radians(330), -math.radians(30), False)) == pytest.approx(20.0)


def test_spread_is_the_waves_part_of_the_applied_rudder():
    est = ReserveEstimate(tau_s=60.0, settle_s=120.0)
    amp = math.radians(6.0)
    feed(est, 0.0, 12.0, 1200.0, rudder=lambda t: math.radians(12.0) + amp * math.sin(2 * math.pi * t / 10.0))
    assert est.std_rad == pytest.approx(amp / math.sqrt(2.0), rel=0.1)
    est.update(math.nan, 0.0, 0.0, 0.1)      # bad samples are ignored
    assert math.isfinite(est.std_rad)


def test_planner_keeps_fixed_turns_and_holds_a_replanned_turn_ahead():
    base = plan_track(MISSION, DESIGN)
    t1, t2 = base.turns[0], base.turns[1]
    assert t1.fitted and t2.fitted
    s_ship = t1.end_s_m + 500.0
    designs = {2: DESIGN.scaled(2.0)}
    new = plan_track(MISSION, DESIGN, designs=designs, fixed_radii={1: t1.radius_m},
                     hold_s_m=s_ship + RESERVE_HOLD_M, hold_index=2)
    n1, n2 = new.turns[0], new.turns[1]
    assert (n1.start_s_m, n1.end_s_m, n1.radius_m) == pytest.approx((t1.start_s_m, t1.end_s_m, t1.radius_m))
    assert n2.radius_m > t2.radius_m * 1.2
    assert n2.start_s_m >= s_ship + RESERVE_HOLD_M - 1e-6
    # the track behind the ship is the same, node for node
    k = int(np.searchsorted(base.s, s_ship))
    assert np.array_equal(base.s[:k], new.s[:k])
    assert np.max(np.hypot(base.north[:k] - new.north[:k], base.east[:k] - new.east[:k])) < 1e-9


def test_replan_refuses_to_change_the_track_behind_or_start_behind_the_ship():
    base = plan_track(MISSION, DESIGN)
    t2 = base.turns[1]
    # the ship 50 m before turn 2's start: a re-plan cannot start it 100 m ahead and fit
    # a tangent turn, so it is re-planned as an overshoot from the hold, or refused
    s_ship = t2.start_s_m - 50.0
    new = replan_turn(MISSION, DESIGN, base, {2: DESIGN.scaled(3.0)}, 2, s_ship)
    if new is not None:
        turn = next(t for t in new.turns if t.index == 2)
        assert turn.start_s_m >= s_ship + RESERVE_HOLD_M - 1e-6
    # a turn already begun is never re-planned
    assert replan_turn(MISSION, DESIGN, base, {2: DESIGN.scaled(2.0)}, 2, t2.start_s_m + 10.0) is None


def test_replay_of_logged_replans_gives_the_track_the_controller_sailed():
    cfg = controller_config({"preset": "default", "guidance": {"turn_reserve": True}})
    base_design = turn_design(cfg)
    track = plan_track(MISSION, base_design)
    designs = {}
    replans = []
    for index, scale in ((1, 1.4), (2, 2.0), (3, 1.2)):
        turn = next(t for t in track.turns if t.index == index)
        s = turn.start_s_m - 2500.0
        designs[index] = base_design.scaled(scale)
        new = replan_turn(MISSION, base_design, track, dict(designs), index, s)
        assert new is not None
        track = new
        replans.append(TurnReplan(index, scale, s, 0.0, 0.0, 0.0, 0.0))
    again = replay_replans(cfg, MISSION, replans)
    assert np.array_equal(again.s, track.s) and np.array_equal(again.north, track.north)
    assert [t.radius_m for t in again.turns] == [t.radius_m for t in track.turns]


def test_controller_replans_a_turn_toward_the_side_the_sea_takes(monkeypatch):
    """PathController with turn_reserve: a sea that takes 25 deg of starboard rudder makes
    the starboard turn gentler, lead_m before it; the port turn stays as planned."""
    cfg = controller_config({"preset": "default", "guidance": {"turn_reserve": True}})
    ctl = PathController(cfg)
    ctl.set_path(MISSION)
    before = {t.index: t.radius_m for t in ctl.track.turns}
    est = ctl._reserve
    feed(est, 0.0, 25.0, 600.0, rudder=lambda t: math.radians(25.0))
    feed(est, 60.0, 25.0, 300.0, rudder=lambda t: math.radians(25.0))
    feed(est, 330.0, 0.0, 300.0)
    monkeypatch.setattr(est, "update", lambda *a: None)   # keep the sea fed above
    t1 = ctl.track.turns[0]
    ctl._s_m = t1.start_s_m - cfg.guidance.turn_reserve_lead_m + 10.0
    ctl._turn_reserve_step(0.0, math.radians(25.0), 0.1)
    assert [rp.index for rp in ctl.replans] == [1]
    rp = ctl.replans[0]
    # 35 deg limit - 2 margin - 2 spreads - 25 taken, against the design's 9 deg peak
    assert rp.scale == pytest.approx(9.0 / (35.0 - 2.0 - 2.0 * rp.std_deg - 25.0))
    assert rp.scale > 1.3 and rp.radius_m > before[1] * 1.3
    assert rp.taken_deg == pytest.approx(25.0)
    turn1 = next(t for t in ctl.track.turns if t.index == 1)
    assert turn1.radius_m == pytest.approx(rp.radius_m)
    # looked at again only after turn_reserve_recheck_s of following (the estimate is frozen)
    ctl._turn_reserve_step(0.0, math.radians(25.0), 0.1)
    assert len(ctl.replans) == 1


def _recheck_controller(recheck_s):
    cfg = controller_config({"preset": "default", "guidance": {
        "turn_reserve": True, "turn_reserve_recheck_s": recheck_s}})
    ctl = PathController(cfg)
    ctl.set_path(MISSION)
    assert ctl._last_heading is None          # no heading step yet: the steps below feed nothing
    feed(ctl._reserve, 0.0, 5.0, 600.0)       # the leg's heading: the sea takes 5 deg
    t1 = ctl.track.turns[0]
    ctl._s_m = t1.start_s_m - cfg.guidance.turn_reserve_lead_m + 10.0
    ctl._turn_reserve_step(0.0, 0.0, 0.1)     # first decision: 35 - 2 - 5 leaves the 9 deg peak
    assert ctl.replans == []
    # the sea at 30-60 deg, which the starboard turn sweeps, turns out to take 25 deg
    feed(ctl._reserve, 40.0, 25.0, 300.0)
    ctl._s_m += 1500.0
    return cfg, ctl, t1


def test_a_decided_turn_is_looked_at_again_and_only_made_gentler():
    cfg, ctl, t1 = _recheck_controller(30.0)
    ctl._turn_reserve_step(0.0, 0.0, 0.1)
    assert [rp.index for rp in ctl.replans] == [1]
    rp = ctl.replans[0]
    assert rp.taken_deg == pytest.approx(25.0)
    assert rp.scale == pytest.approx(9.0 / (35.0 - 2.0 - 2.0 * rp.std_deg - 25.0)) and rp.scale > 1.1
    assert rp.s_m == ctl._s_m and next(t for t in ctl.track.turns if t.index == 1).start_s_m >= \
        ctl._s_m + RESERVE_HOLD_M
    # the sea eases: no re-plan back to the sharper turn
    feed(ctl._reserve, 40.0, 0.0, 3600.0)
    ctl._s_m += 200.0
    ctl._turn_reserve_step(0.0, 0.0, 0.1)
    assert len(ctl.replans) == 1
    # within RESERVE_HOLD_M of the turn's start it is sailed as it is, whatever comes
    feed(ctl._reserve, 40.0, 30.0, 3600.0)
    turn = next(t for t in ctl.track.turns if t.index == 1)
    ctl._s_m = turn.start_s_m - RESERVE_HOLD_M + 1.0
    ctl._turn_reserve_step(0.0, 0.0, 0.1)
    ctl._s_m = turn.start_s_m - 0.5 * RESERVE_HOLD_M
    feed(ctl._reserve, 40.0, 30.0, 100.0)
    ctl._turn_reserve_step(0.0, 0.0, 0.1)
    assert len(ctl.replans) == 1
    # the sailed track is still the first re-plan's, and replays from the log's record
    again = replay_replans(cfg, MISSION, ctl.replans)
    assert np.array_equal(again.north, ctl.track.north)


def test_a_recheck_does_not_make_a_fitted_turn_overshoot():
    """500 m before a fitted turn the sea turns out to leave 3 deg: the 3x turn would need
    to begin far behind the ship, so it could only overshoot and rejoin; it is sailed as it is."""
    cfg, ctl, t1 = _recheck_controller(30.0)
    assert t1.fitted
    feed(ctl._reserve, 40.0, 30.0, 3600.0)
    ctl._s_m = t1.start_s_m - 500.0
    before = ctl.track
    ctl._turn_reserve_step(0.0, 0.0, 0.1)
    assert ctl.replans == [] and ctl.track is before
    base = turn_design(cfg)
    wider = replan_turn(MISSION, base, before, {1: base.scaled(2.5)}, 1, ctl._s_m)
    assert wider is not None and not next(t for t in wider.turns if t.index == 1).fitted
    # a first decision (nothing decided yet) re-plans it in the same sea, fitted or not
    cfg, ctl, t1 = _recheck_controller(0.0)
    ctl._reserve_decided.clear()
    feed(ctl._reserve, 40.0, 30.0, 3600.0)
    ctl._turn_reserve_step(0.0, 0.0, 0.1)
    assert [rp.index for rp in ctl.replans] == [1] and ctl.replans[0].scale > 2.5


def test_recheck_zero_decides_each_turn_once():
    _, ctl, _ = _recheck_controller(0.0)
    ctl._turn_reserve_step(0.0, 0.0, 0.1)
    assert ctl.replans == []


def test_replans_logged_as_json_lines_are_parsed_back(caplog):
    import logging
    cfg = controller_config({"preset": "default", "guidance": {"turn_reserve": True}})
    ctl = PathController(cfg)
    ctl.set_path(MISSION, start_heading_rad=math.radians(10.0))
    feed(ctl._reserve, 0.0, 25.0, 900.0, rudder=lambda t: math.radians(25.0))
    ctl._s_m = ctl.track.turns[1].start_s_m - cfg.guidance.turn_reserve_lead_m + 10.0
    with caplog.at_level(logging.INFO, logger="autopilot.control.path_controller"):
        ctl._turn_reserve_step(0.0, math.radians(25.0), 0.1)
    text = "\n".join(f"2026-12-25 INFO {r.getMessage()}" for r in caplog.records) + "\nnoise: {"
    replans, heading, assist = parse_turn_replans(text)
    assert replans == tuple(ctl.replans) and len(replans) == 1
    assert heading == pytest.approx(math.radians(10.0))
    again = replay_replans(cfg, MISSION, replans, heading, assist)
    assert np.array_equal(again.north, ctl.track.north)
    assert parse_turn_replans("nothing here") == ((), None, 0.0)


@pytest.mark.parametrize("law", ["adrc", "pid"])
def test_the_reserve_is_the_observers_own(law):
    """With the PID law there is no observer (f_hat 0): the reserve stays out of it."""
    from autopilot.types import NavState
    cfg = controller_config({"preset": "default", "heading": {"law": law},
                             "guidance": {"turn_reserve": True}})
    ctl = PathController(cfg)
    ctl.set_path(MISSION)
    feed(ctl._reserve, 0.0, 25.0, 900.0, rudder=lambda t: math.radians(25.0))
    north = ctl.track.turns[0].start_s_m - cfg.guidance.turn_reserve_lead_m + 10.0
    ctl._s_m = north
    ctl.update(NavState(0.0, north, 0.0, 0.0, 7.0, 0.0), math.radians(25.0), 0.1)
    assert [rp.index for rp in ctl.replans] == ([1] if law == "adrc" else [])


def _reconfigured(cfg, **guidance):
    return controller_config({"preset": "default", "guidance": {
        "turn_reserve": True, "turn_reserve_recheck_s": cfg.guidance.turn_reserve_recheck_s, **guidance}})


def test_a_param_set_the_plan_does_not_depend_on_keeps_the_sailed_track():
    """GUID_PRED_N and the reserve's own parameters mid-mission (the stop advisory's two):
    the track, its re-plans and the ship's place on it are kept; a parameter the plan is
    made from (the design rudder) plans the track again from the waypoints."""
    cfg, ctl, t1 = _recheck_controller(30.0)
    ctl._turn_reserve_step(0.0, 0.0, 0.1)
    assert [rp.index for rp in ctl.replans] == [1]
    track, replans, s = ctl.track, ctl.replans, ctl._s_m
    ctl._reserve_decided[3] = (1.0, math.inf)                 # one sailed as it is
    ctl.reconfigure(_reconfigured(cfg, prediction_steps=0))
    assert ctl.cfg.guidance.prediction_steps == 0
    assert ctl.track is track and ctl.replans is replans and len(replans) == 1 and ctl._s_m == s
    decided = dict(ctl._reserve_decided)
    assert decided[1][1] > ctl._reserve.weight_s              # its re-check still ahead
    # the reserve's own parameter: decided turns are checked again at once, not those held
    ctl.reconfigure(_reconfigured(cfg, prediction_steps=0, turn_reserve_turn_factor=1.6))
    assert ctl.track is track and ctl.replans is replans
    assert ctl._reserve_decided[1] == (decided[1][0], ctl._reserve.weight_s)
    assert ctl._reserve_decided[3] == (1.0, math.inf)
    # a plan input: planned again, the re-plans start afresh
    arc = cfg.guidance.turn_arc_rudder_deg
    ctl.reconfigure(_reconfigured(cfg, turn_arc_rudder_deg=arc - 1.0))
    assert ctl.track is not track and ctl.replans == [] and ctl._reserve_decided == {}
    assert next(t for t in ctl.track.turns if t.index == 2).radius_m > \
        next(t for t in track.turns if t.index == 2).radius_m
