"""Modes with the real PathController, stepped with hand-placed positions (no plant)."""
from __future__ import annotations

import dataclasses
import math

import pytest

from autopilot.configio import ConfigError
from autopilot.control.path_controller import PathController, controller_config
from autopilot.geo import LocalFrame
from autopilot.mission import MissionItem, MissionStore
from autopilot.modes.auto import Auto, build_segment
from autopilot.modes.base import AUTO, GUIDED, HOLD, MANUAL, RTL, ModeContext, ModesConfig, TargetedMode
from autopilot.modes.goto import Guided, Rtl
from autopilot.modes.manager import ModeManager
from autopilot.modes.simple import Hold, Manual
from autopilot.types import NavState

FRAME = LocalFrame(59.9, 10.7)


def item_at(north_m, east_m, command=16, p2=20.0, frame=3):
    lat, lon = FRAME.to_geodetic(north_m, east_m)
    return MissionItem(command, frame, 0.0, p2, 0.0, math.nan, int(round(lat * 1e7)), int(round(lon * 1e7)), 0.0, 1)


def nav_at(north_m, east_m, heading_rad=0.0, t=0.0):
    return NavState(stamp_s=t, north_m=north_m, east_m=east_m, heading_rad=heading_rad, sog_mps=5.0,
                    cog_rad=heading_rad, yaw_rate_rad_s=0.0)


class SpyController(PathController):
    def __init__(self, cfg):
        super().__init__(cfg)
        self.resets = []

    def reset(self, nav, rudder_rad):
        self.resets.append(rudder_rad)
        super().reset(nav, rudder_rad)


@pytest.fixture
def vehicle():
    mission = MissionStore(None)
    ctl = SpyController(controller_config({}))
    ctx = ModeContext(ctl, mission, ModesConfig(guided_on_arrival="stop"), FRAME)
    mgr = ModeManager(ctx, [Manual(ctx), Hold(ctx), Auto(ctx), Guided(ctx), Rtl(ctx)])
    mission.set_home(59.9, 10.7, 0.0)
    return mgr, ctx, mission, ctl


def events(ctx, kind):
    out = [p for k, p in ctx.events if k == kind]
    return out


def test_hold_and_manual(vehicle):
    mgr, ctx, _, _ = vehicle
    assert mgr.mode.number == HOLD
    assert mgr.arm(nav_at(0, 0))[0]
    assert mgr.step(None, 1.0, 0.1, 0.2).angle_rad == 0.0
    assert mgr.set_mode(MANUAL, None)[0]
    mgr.manual_input(0.5, 1.0)
    assert mgr.step(None, 1.5, 0.1, 0.0).angle_rad == pytest.approx(math.radians(35.0) * 0.5)
    assert mgr.step(None, 2.6, 0.1, 0.0).angle_rad == 0.0            # input older than 1 s


def test_disarmed_commands_amidships_and_unknown_mode_refused(vehicle):
    mgr, _, _, _ = vehicle
    assert mgr.step(nav_at(0, 0), 0.0, 0.1, 0.3).angle_rad == 0.0
    assert mgr.set_mode(7, nav_at(0, 0)) == (False, "mode 7 not supported")
    assert mgr.set_mode(AUTO, nav_at(0, 0))[0] is False               # no mission
    assert mgr.mode.number == HOLD


def test_segment_mapping():
    items = (item_at(0, 0), item_at(100, 0), MissionItem(178, 2, 1.0, 3.0), item_at(200, 0),
             item_at(200, 0), MissionItem(31337, 2), item_at(300, 0), MissionItem(20, 2), item_at(900, 0))
    seg = build_segment(items, 1, FRAME, (0.0, 0.0))
    assert seg.seqs == [1, 3, 6, 7]           # RTL appends home, items after it are not flown
    assert seg.merged == [[], [4], [], []]    # a repeated waypoint is reached with the first
    assert seg.do_items[1] == [2] and seg.skipped == [5]
    assert seg.waypoints[3].north_m == pytest.approx(0.0) and seg.waypoints[0].acceptance_m == 20.0


def test_auto_reports_items_and_ends_in_hold(vehicle):
    mgr, ctx, mission, ctl = vehicle
    mission.replace((item_at(0, 0), item_at(100, 0), MissionItem(178, 2, 1.0, 7.5), item_at(200, 0)))
    nav = nav_at(-50, 0)
    assert mgr.arm(nav)[0]
    ok, why = mgr.set_mode(AUTO, nav)
    assert ok, why
    assert ctl.resets[-1] == 0.0
    t = 0.0
    path = [(-50 + 10 * k, 0.0) for k in range(30)]
    for n, e in path:
        t += 0.1
        mgr.step(nav_at(n, e, t=t), t, 0.1, 0.05)
        if mgr.mode.number == HOLD:
            break
    assert events(ctx, "reached") == [1, 3]
    assert ctx.target_speed_mps == 7.5 and mission.current_seq == 3
    assert ctx.mission_complete and mgr.mode.number == HOLD


def test_switch_is_bumpless_seed(vehicle):
    mgr, ctx, mission, ctl = vehicle
    mission.replace((item_at(0, 0), item_at(500, 0)))
    assert mgr.arm(nav_at(0, 0))[0]
    assert mgr.set_mode(AUTO, nav_at(0, 0))[0]
    ctx.rudder_applied_rad = 0.12
    assert mgr.set_mode(AUTO, nav_at(5, 0))[0]
    assert ctl.resets[-1] == pytest.approx(0.12)      # observer seeded with the applied rudder


def test_guided_goes_to_target_then_stops(vehicle):
    mgr, ctx, _, _ = vehicle
    lat, lon = FRAME.to_geodetic(300, 0)
    mgr.set_target(lat, lon, nav_at(0, 0))          # in HOLD: kept for GUIDED's entry
    assert ctx.guided_target == (lat, lon)
    assert mgr.arm(nav_at(0, 0))[0]
    assert mgr.set_mode(GUIDED, nav_at(0, 0))[0]
    t = 0.0
    for k in range(40):
        t += 0.1
        mgr.step(nav_at(10 * k, 0, t=t), t, 0.1, 0.0)
    assert mgr.mode.number == HOLD and ctx.guided_target is None


def test_rtl_goes_home_then_hold(vehicle):
    mgr, ctx, _, _ = vehicle
    assert mgr.arm(nav_at(400, 0))[0]
    assert mgr.set_mode(RTL, nav_at(400, 0, heading_rad=math.pi))[0]
    t = 0.0
    for k in range(50):
        t += 0.1
        mgr.step(nav_at(400 - 10 * k, 0, heading_rad=math.pi, t=t), t, 0.1, 0.0)
    assert mgr.mode.number == HOLD
    assert any("home reached" in p[1] for p in events(ctx, "text"))


def test_auto_on_first_waypoint_reports_it(vehicle):
    mgr, ctx, mission, _ = vehicle
    mission.replace((item_at(0, 0), item_at(100, 0), item_at(300, 0)))
    assert mgr.arm(nav_at(100, 0))[0]
    assert mgr.set_mode(AUTO, nav_at(100, 0))[0]
    assert events(ctx, "reached") == [1] and mission.current_seq == 2


def test_guided_is_the_targeted_mode():
    targeted = [cls.__name__ for cls in (Manual, Hold, Auto, Guided, Rtl) if issubclass(cls, TargetedMode)]
    assert targeted == ["Guided"]


def test_set_target_in_guided_replans_from_the_present_position(vehicle):
    mgr, ctx, _, ctl = vehicle
    assert mgr.arm(nav_at(0, 0))[0]
    assert mgr.set_mode(GUIDED, nav_at(0, 0))[0]              # no target yet: holds the course
    resets = len(ctl.resets)
    mgr.set_target(*FRAME.to_geodetic(0, 300), nav_at(10, 0))
    assert len(ctl.resets) == resets + 1
    out = None
    for k in range(3):
        mgr.step(nav_at(10, 0, t=0.1 * (k + 1)), 0.1 * (k + 1), 0.1, 0.0)
        out = ctx.last_output
    assert math.degrees(out.target_bearing_rad) == pytest.approx(90.0 + math.degrees(math.atan2(10, 300)), abs=0.5)
    assert mgr.mode.number == GUIDED


def test_set_target_without_position_only_stores_it(vehicle):
    mgr, ctx, _, ctl = vehicle
    assert mgr.set_mode(GUIDED, nav_at(0, 0))[0]
    resets = len(ctl.resets)
    mgr.set_target(59.91, 10.71, None)
    assert ctx.guided_target == (59.91, 10.71) and len(ctl.resets) == resets


def test_target_speed_and_back_to_cruise(vehicle):
    mgr, ctx, _, _ = vehicle
    mgr.set_target_speed(2.5)
    assert mgr.target_speed_mps == ctx.target_speed_mps == 2.5
    mgr.set_target_speed(None)
    assert mgr.target_speed_mps == ModesConfig().cruise_speed_mps == 5.0


def test_replace_mission_restarts_auto_from_item_1(vehicle):
    mgr, ctx, mission, _ = vehicle
    mission.replace((item_at(0, 0), item_at(100, 0), item_at(200, 0)))
    assert mgr.arm(nav_at(-50, 0))[0] and mgr.set_mode(AUTO, nav_at(-50, 0))[0]
    mission.set_current(2)
    ctx.mission_complete = True
    changes = mgr.mode_changes
    mgr.replace_mission((item_at(0, 0), item_at(0, 400), item_at(400, 400)), nav_at(-50, 0))
    assert mgr.mode.number == AUTO and mgr.mode_changes == changes + 1
    assert mission.current_seq == 1 and not mgr.mission_complete


def test_replace_mission_with_nothing_to_fly_gives_hold(vehicle):
    mgr, _, mission, _ = vehicle
    mission.replace((item_at(0, 0), item_at(100, 0)))
    assert mgr.set_mode(AUTO, nav_at(-50, 0))[0]
    mgr.replace_mission((), nav_at(-50, 0))
    assert mgr.mode.number == HOLD and mission.count == 0


def test_replace_mission_outside_auto_keeps_the_mode(vehicle):
    mgr, _, mission, _ = vehicle
    mgr.replace_mission((item_at(0, 0), item_at(100, 0)), nav_at(0, 0))
    assert mgr.mode.number == HOLD and mission.current_seq == 1


def test_clear_mission_leaves_auto(vehicle):
    mgr, ctx, mission, _ = vehicle
    mission.replace((item_at(0, 0), item_at(100, 0)))
    assert mgr.set_mode(AUTO, nav_at(-50, 0))[0]
    ctx.mission_complete = True
    mgr.clear_mission(nav_at(-50, 0))
    assert mgr.mode.number == HOLD and mission.count == 0 and not mgr.mission_complete


def test_set_mission_current_replans_auto_and_refuses_missing_items(vehicle):
    mgr, ctx, mission, _ = vehicle
    mission.replace((item_at(0, 0), item_at(100, 0), item_at(200, 0), item_at(300, 0)))
    assert mgr.set_mode(AUTO, nav_at(-50, 0))[0]
    changes = mgr.mode_changes
    assert mgr.set_mission_current(3, nav_at(-50, 0))
    assert mission.current_seq == 3 and mgr.mode_changes == changes + 1 and mgr.mode.active_seq == 3
    assert not mgr.set_mission_current(9, nav_at(-50, 0))
    assert mission.current_seq == 3 and mgr.mode_changes == changes + 1


def test_drain_events_hands_out_each_event_once(vehicle):
    mgr, ctx, _, _ = vehicle
    ctx.text(4, "one")
    ctx.reached(2)
    assert mgr.drain_events() == [("text", (4, "one")), ("reached", 2)]
    assert mgr.drain_events() == []


def test_rtl_plans_a_turn_from_the_present_heading_onto_the_line_home(vehicle):
    mgr, ctx, _, ctl = vehicle
    assert mgr.arm(nav_at(3000, 0))[0]
    assert mgr.set_mode(RTL, nav_at(3000, 0, heading_rad=math.radians(90.0)))[0]   # heading east
    track = ctl.track
    assert track is not None and track.turns[0].index == 0          # the start turn
    assert math.degrees(track.at(0.0)[2]) == pytest.approx(90.0)
    n, e, th, *_ = track.at(track.turns[0].end_s_m)
    assert th == pytest.approx(math.atan2(-e, -n), abs=1e-4)          # then the line home


def test_a_turn_that_cannot_fit_is_said_at_upload_and_at_auto_entry(vehicle):
    from autopilot.modes.auto import upload_warnings

    mgr, ctx, mission, _ = vehicle
    # 1 km north, then back 150 deg on a 1 km leg: no turn the ship can sail fits
    back = math.radians(150.0)
    items = (item_at(0, 0), item_at(1000, 0), item_at(2000, 0),
             item_at(2000 + 1000 * math.cos(back), 1000 * math.sin(back)))
    texts = upload_warnings(ctx, items, nav_at(0, 0))
    assert len(texts) == 1 and texts[0].startswith("WP2 turn") and len(texts[0]) <= 50
    mission.replace(items)
    assert mgr.arm(nav_at(0, 0))[0]
    assert mgr.set_mode(AUTO, nav_at(0, 0))[0]
    assert texts[0] in [p[1] for p in events(ctx, "text")]


def test_a_turn_the_rudder_reserve_replans_is_said_once_with_its_mission_item(vehicle):
    from autopilot.control.path_controller import TurnReplan

    mgr, ctx, mission, ctl = vehicle
    # items 1..4; item 2 is a DO_CHANGE_SPEED, so the path's waypoint 2 (the turn) is item 3
    mission.replace((item_at(0, 0), item_at(3000, 0), MissionItem(178, 2, 1.0, 5.0),
                     item_at(6000, 3000), item_at(9000, 3000)))
    nav = nav_at(-100, 0)
    assert mgr.arm(nav)[0] and mgr.set_mode(AUTO, nav)[0]
    mgr.step(nav_at(-90, 0, t=0.1), 0.1, 0.1, 0.0)
    assert not [p for p in events(ctx, "text") if "widened" in p[1]]
    # what PathController._turn_reserve_step appends when it re-plans (tests/autopilot/
    # guidance/test_turn_reserve.py drives the real one in a sea)
    ctl.replans.append(TurnReplan(2, 1.32, 50.0, 2083.6, 1718.9, 18.4, 3.9))
    mgr.step(nav_at(-80, 0, t=0.2), 0.2, 0.1, 0.0)
    mgr.step(nav_at(-70, 0, t=0.3), 0.3, 0.1, 0.0)
    said = [p for p in events(ctx, "text") if "widened" in p[1]]
    assert said == [(5, "Turn #3 widened R1719->2084m: rudder reserve")]
    assert len(said[0][1]) <= 50
    # a new mission is a new path (the controller's re-plans start again): its first
    # re-plan is said too, with the new mission's item numbers
    mgr.replace_mission((item_at(0, 0), item_at(3000, 0), item_at(6000, 3000)), nav_at(-60, 0))
    assert mgr.mode.number == AUTO and ctl.replans == []
    ctl.replans.append(TurnReplan(1, 1.1, 10.0, 1900.0, 1718.9, 15.0, 3.0))
    mgr.step(nav_at(-50, 0, t=0.4), 0.4, 0.1, 0.0)
    said = [p[1] for p in events(ctx, "text") if "widened" in p[1]]
    assert said == ["Turn #3 widened R1719->2084m: rudder reserve",
                    "Turn #1 widened R1719->1900m: rudder reserve"]


def test_rudder_at_its_stop_for_long_is_said_once_with_the_heavy_weather_parameters(vehicle):
    mgr, ctx, mission, ctl = vehicle
    limit = math.radians(ctl.cfg.rudder.angle_max_deg)
    mission.replace((item_at(0, 0), item_at(30000, 0), item_at(60000, 0)))
    assert mgr.arm(nav_at(-100, 0))[0] and mgr.set_mode(AUTO, nav_at(-100, 0))[0]
    t, dt = 0.0, 0.5

    def sail(seconds, rudder_rad):
        nonlocal t
        for _ in range(int(round(seconds / dt))):
            t += dt
            mgr.step(nav_at(-100 + 5.0 * t, 0, t=t), t, dt, rudder_rad)

    def said():
        return [p for p in events(ctx, "text") if "stop" in p[1] or "GUID_PRED_N" in p[1]]

    sail(3100.0, limit - math.radians(0.1))        # hard over but off the stop: not counted
    sail(60.0, limit)                              # 60 s at the stop: not more than 60 s
    assert said() == []
    sail(1.0, -limit)                              # 61 s of 3161 s: 1.93 %, not above 2 %
    assert said() == []
    sail(3.0, limit)                               # 64 s of 3164 s: 2.02 %
    assert said() == [(4, "Rudder at its stop 2.0% of AUTO: heavy sea"),
                      (4, "Set GUID_PRED_N 0, GUID_TRN_RSVF 1.6")]
    assert all(len(text) <= 50 for _sev, text in said())
    sail(120.0, limit)                             # once per path
    assert len(said()) == 2
    # a new mission starts the count afresh
    mgr.replace_mission((item_at(0, 0), item_at(30000, 0), item_at(60000, 0)), nav_at(-100 + 5 * t, 0))
    sail(61.0, limit)
    assert len(said()) == 4


def test_auto_heavy_set_queues_the_two_parameters_for_the_vehicle(vehicle):
    """AUTO_HEAVY 1 (modes.heavy_sea: set): the same moment, the two parameters are queued
    for the vehicle to apply as PARAM_SETs, and the text says they were set."""
    from autopilot.modes.auto import STOP_ADVISE_S

    mgr, ctx, mission, ctl = vehicle
    ctx.config = ModesConfig(guided_on_arrival="stop", heavy_sea="set")
    mission.replace((item_at(0, 0), item_at(30000, 0), item_at(60000, 0)))
    assert mgr.arm(nav_at(-100, 0))[0] and mgr.set_mode(AUTO, nav_at(-100, 0))[0]
    limit = math.radians(ctl.cfg.rudder.angle_max_deg)
    t, dt = 0.0, 0.5
    while t < STOP_ADVISE_S + 5.0:
        t += dt
        mgr.step(nav_at(-100 + 5.0 * t, 0, t=t), t, dt, limit)
    assert events(ctx, "param_set") == [(("GUID_PRED_N", 0.0), ("GUID_TRN_RSVF", 1.6))]
    said = [p for p in events(ctx, "text") if "stop" in p[1] or "GUID_PRED_N" in p[1]]
    assert said == [(4, "Rudder at its stop 100.0% of AUTO: heavy sea"),
                    (4, "AUTO_HEAVY: GUID_PRED_N 0, GUID_TRN_RSVF 1.6 set")]
    assert all(len(text) <= 50 for _sev, text in said)
    with pytest.raises(ConfigError, match="heavy_sea"):
        ModesConfig(heavy_sea="always")


@pytest.mark.parametrize("controller", [{"preset": "heavy_weather"}, {"preset": "paper"},
                                        {"guidance": {"track": "polyline"}},
                                        {"guidance": {"turn_reserve": False}}])
def test_rudder_at_its_stop_without_the_reserve_to_strengthen_is_said_as_a_fact(controller):
    """heavy_weather already, the paper's preset, the polyline, the reserve off: the two
    parameters would not be the answer, so only the stop is said."""
    from autopilot.modes.auto import STOP_ADVISE_FRACTION, STOP_ADVISE_S

    mission = MissionStore(None)
    ctl = PathController(controller_config(controller))
    ctx = ModeContext(ctl, mission, ModesConfig(guided_on_arrival="stop"), FRAME)
    mgr = ModeManager(ctx, [Manual(ctx), Hold(ctx), Auto(ctx), Guided(ctx), Rtl(ctx)])
    mission.set_home(59.9, 10.7, 0.0)
    mission.replace((item_at(0, 0), item_at(30000, 0), item_at(60000, 0)))
    assert mgr.arm(nav_at(-100, 0))[0] and mgr.set_mode(AUTO, nav_at(-100, 0))[0]
    limit = math.radians(ctl.cfg.rudder.angle_max_deg)
    t, dt = 0.0, 0.5
    while t < STOP_ADVISE_S + 10.0:                 # at the stop from the start: both hold
        t += dt
        mgr.step(nav_at(-100 + 5.0 * t, 0, t=t), t, dt, limit)
    assert STOP_ADVISE_S + 10.0 > STOP_ADVISE_FRACTION * t
    said = [p for p in events(ctx, "text") if "stop" in p[1] or "GUID_PRED_N" in p[1]]
    assert said == [(4, "Rudder at its stop 100.0% of AUTO")]


def test_replans_after_a_reconfiguring_param_set_are_said_too(vehicle):
    from autopilot.control.path_controller import TurnReplan

    mgr, ctx, mission, ctl = vehicle
    mission.replace((item_at(0, 0), item_at(3000, 0), item_at(6000, 3000), item_at(9000, 3000)))
    assert mgr.arm(nav_at(-100, 0))[0] and mgr.set_mode(AUTO, nav_at(-100, 0))[0]
    ctl.replans.append(TurnReplan(2, 1.2, 50.0, 2000.0, 1718.9, 18.0, 3.0))
    mgr.step(nav_at(-90, 0, t=0.1), 0.1, 0.1, 0.0)
    # GUID_PRED_N from the ground station: the track and its re-plans are kept, nothing said again
    g = ctl.cfg.guidance
    ctl.reconfigure(dataclasses.replace(ctl.cfg, guidance=dataclasses.replace(g, prediction_steps=0)),
                    nav_at(-90, 0, t=0.1), 0.0)
    assert len(ctl.replans) == 1
    mgr.step(nav_at(-85, 0, t=0.15), 0.15, 0.05, 0.0)
    # a parameter the track is planned from: PathController.reconfigure plans again
    ctl.reconfigure(dataclasses.replace(ctl.cfg, guidance=dataclasses.replace(
        g, turn_arc_rudder_deg=g.turn_arc_rudder_deg - 1.0)), nav_at(-90, 0, t=0.1), 0.0)
    assert ctl.replans == []
    ctl.replans.append(TurnReplan(2, 1.5, 60.0, 2500.0, 1718.9, 18.0, 3.0))
    mgr.step(nav_at(-80, 0, t=0.2), 0.2, 0.1, 0.0)
    said = [p[1] for p in events(ctx, "text") if "widened" in p[1]]
    assert said == ["Turn #2 widened R1719->2000m: rudder reserve",
                    "Turn #2 widened R1719->2500m: rudder reserve"]
