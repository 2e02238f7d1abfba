"""MANUAL and HOLD: the two modes that need no position."""
from __future__ import annotations

import math

from autopilot.modes.base import HOLD, MANUAL, Mode
from autopilot.types import NavState, RudderCommand


class Manual(Mode):
    """Rudder from MANUAL_CONTROL.y / RC override channel 1; amidships when the input is stale."""

    number, name, requires_position, autonomous = MANUAL, "MANUAL", False, False

    def update(self, nav: NavState | None, now_s: float, dt: float) -> RudderCommand:
        cfg = self.ctx.config
        inp = self.ctx.manual
        if inp is None or now_s - inp.stamp_s > cfg.manual_timeout_s:
            return RudderCommand(angle_rad=0.0, stamp_s=now_s)
        steer = max(-1.0, min(1.0, inp.steer))
        return RudderCommand(angle_rad=steer * math.radians(cfg.manual_rudder_max_deg), stamp_s=now_s)


class Hold(Mode):
    """Rudder amidships (the boat has no throttle to stop; it coasts straight), or the angle a
    failsafe holds (`ModeManager.failsafe_hold`, autopilot/failsafe.py)."""

    number, name, requires_position, autonomous = HOLD, "HOLD", False, False

    def update(self, nav: NavState | None, now_s: float, dt: float) -> RudderCommand:
        return RudderCommand(angle_rad=self.ctx.hold_rudder_rad, stamp_s=now_s)
