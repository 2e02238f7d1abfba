"""Modes with the real PathController, stepped with hand-placed positions (no plant)."""
from __future__ import annotations

import math

import pytest

from autopilot.control.path_controller import PathController, controller_config
from autopilot.geo import LocalFrame
from autopilot.mission import MissionItem, MissionStore
from autopilot.modes.auto import Auto, build_segment
from autopilot.modes.base import AUTO, GUIDED, HOLD, MANUAL, RTL, ManualInput, ModeContext, ModesConfig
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
    ctx.manual = ManualInput(0.5, 1.0)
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
    ctx.guided_target = (lat, lon)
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
