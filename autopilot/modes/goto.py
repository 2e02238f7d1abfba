"""GUIDED (go to a point, then hold course or stop) and RTL (go home, then HOLD)."""
from __future__ import annotations

import math

from autopilot.modes.base import GUIDED, HOLD, RTL, SEV_INFO, Mode, TargetedMode, distance_m
from autopilot.types import NavState, RudderCommand, Waypoint

MIN_GOTO_M = 1.0     # a target this close needs no path (the controller refuses a 0 m leg)


class _GoTo(Mode):
    """Steer from the boat's position at entry to a target.

    The path is the two points, planned (with the controller's `guidance.track: planned`)
    as a track: a turn from the present heading onto the straight line to the target, then
    that line, flown by the same guidance and heading control as a mission; arrival (within
    the arrival radius or across the target's normal line) as before.
    """

    def __init__(self, ctx) -> None:
        super().__init__(ctx)
        self._target: tuple[float, float] | None = None   # north_m, east_m
        self._arrived = False
        self._course_rad = 0.0

    def _arrive_m(self) -> float:
        raise NotImplementedError

    def _start(self, nav: NavState, target: tuple[float, float]) -> None:
        ctx = self.ctx
        self._target = target
        self._arrived = False
        self._course_rad = math.atan2(target[1] - nav.east_m, target[0] - nav.north_m)
        if math.hypot(target[0] - nav.north_m, target[1] - nav.east_m) < MIN_GOTO_M:
            self._arrived = True              # already there: no path to plan
            self._on_arrival()
            return
        ctx.controller.set_path([Waypoint(nav.north_m, nav.east_m),
                                 Waypoint(target[0], target[1], self._arrive_m())], active_index=1,
                                start_heading_rad=nav.heading_rad)
        ctx.controller.reset(nav, ctx.rudder_applied_rad)

    def _on_arrival(self) -> None:
        pass

    def _step_path(self, nav: NavState, now_s: float, dt: float) -> RudderCommand:
        ctx = self.ctx
        if self._target is None or self._arrived:
            out = ctx.controller.hold_course(self._course_rad, nav, ctx.rudder_applied_rad, dt)
            ctx.last_output = out
            return RudderCommand(angle_rad=out.rudder_cmd_rad, stamp_s=now_s)
        out = ctx.controller.update(nav, ctx.rudder_applied_rad, dt)
        ctx.last_output = out
        if out.finished or distance_m(nav, *self._target) <= self._arrive_m():
            self._arrived = True
            self._on_arrival()
        return RudderCommand(angle_rad=out.rudder_cmd_rad, stamp_s=now_s)


class Guided(_GoTo, TargetedMode):
    """Go to the point of DO_REPOSITION / SET_POSITION_TARGET_GLOBAL_INT, then per config.

    With no target yet, holds the course the boat had at entry.
    """

    number, name = GUIDED, "GUIDED"

    def _arrive_m(self) -> float:
        return self.ctx.config.guided_arrive_m

    def enter(self, nav: NavState | None) -> bool:
        if nav is None or self.ctx.frame is None:
            self.refusal = "GUIDED: no position"
            return False
        self._target = None
        self._arrived = False
        self._course_rad = nav.heading_rad
        self.ctx.controller.reset(nav, self.ctx.rudder_applied_rad)
        if self.ctx.guided_target is not None:
            self.set_target(nav, *self.ctx.guided_target)
        return True

    def set_target(self, nav: NavState, lat_deg: float, lon_deg: float) -> None:
        """New go-to point (the vehicle already checked it is valid)."""
        assert self.ctx.frame is not None
        self.ctx.guided_target = (lat_deg, lon_deg)
        self._start(nav, self.ctx.frame.to_local(lat_deg, lon_deg))

    def _on_arrival(self) -> None:
        self.ctx.text(SEV_INFO, "GUIDED: target reached")
        self.ctx.guided_target = None
        if self.ctx.config.guided_on_arrival == "stop":
            self.ctx.request_mode(HOLD)

    def update(self, nav: NavState | None, now_s: float, dt: float) -> RudderCommand:
        assert nav is not None
        return self._step_path(nav, now_s, dt)


class Rtl(_GoTo):
    """Back to home, then HOLD."""

    number, name = RTL, "RTL"

    def _arrive_m(self) -> float:
        return self.ctx.config.rtl_arrive_m

    def enter(self, nav: NavState | None) -> bool:
        home = self.ctx.home_local()
        if nav is None or home is None:
            self.refusal = "RTL: no position or no home"
            return False
        self._start(nav, home)
        return True

    def _on_arrival(self) -> None:
        self.ctx.text(SEV_INFO, "RTL: home reached")
        self.ctx.request_mode(HOLD)

    def update(self, nav: NavState | None, now_s: float, dt: float) -> RudderCommand:
        assert nav is not None
        return self._step_path(nav, now_s, dt)
