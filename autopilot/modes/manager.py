"""Mode table, arming and mode switching (exit -> enter; enter re-seeds for bumplessness).

The manager is the one door to the modes' shared state for everything outside the modes:
the MAVLink vehicle arms, switches, gives targets, manual input, target speeds and mission
changes through the methods here and reads the state through the read-only properties,
so a rule such as "a new mission restarts AUTO" lives in one place.
"""
from __future__ import annotations

import logging
import math
from typing import Any

from autopilot.mission import MissionItem
from autopilot.modes.base import AUTO, HOLD, SEV_WARNING, ManualInput, Mode, ModeContext, TargetedMode
from autopilot.types import NavState, RudderCommand

log = logging.getLogger(__name__)


class ModeManager:
    """Owns the current mode and the armed state.

    While disarmed no mode runs and the rudder demand is amidships; arming re-enters the
    current mode so that its controller starts from the present heading and rudder.

    Args:
        ctx: the shared mode context. modes: one instance per mode number.
    """

    def __init__(self, ctx: ModeContext, modes: list[Mode]) -> None:
        self.ctx = ctx
        self.table: dict[int, Mode] = {m.number: m for m in modes}
        self.mode: Mode = self.table[ctx.config.initial_mode]
        self.armed = False
        self.mode_changes = 0
        self.mode_reason = "start"     # who chose the mode: "gcs", "failsafe", "request", ...
        self._warned_no_nav = False

    def set_mode(self, number: int, nav: NavState | None, reason: str | None = None) -> tuple[bool, str]:
        """Switch mode; returns (accepted, why refused). Re-selecting the current mode re-enters it.

        Args:
            number: the mode's Rover number. nav: present position, or None.
            reason: who asks ("gcs", "failsafe", ...), kept in `mode_reason`. None re-enters
                without changing who chose the mode (a re-seed after a gap); a switch to
                another mode without a reason is a "request" (e.g. RTL -> HOLD on arrival).
        """
        new = self.table.get(number)
        if new is None:
            return False, f"mode {number} not supported"
        if new.requires_position and nav is None:
            return False, f"{new.name}: no position"
        if new.requires_position and not nav.has_heading:       # modes that steer need a heading
            return False, f"{new.name}: no heading (position only)"
        try:
            entered = new.enter(nav)
        except (ValueError, RuntimeError, ArithmeticError) as err:   # e.g. a degenerate path
            log.warning("%s refused: %s", new.name, err)
            new.refusal = f"{new.name}: {err}"[:50]
            entered = False
        if not entered:
            return False, new.refusal or f"{new.name} refused"
        if reason is not None or new is not self.mode:
            self.mode_reason = reason or "request"
            self.ctx.hold_rudder_rad = 0.0        # a chosen HOLD steers amidships
        if new is not self.mode:
            self.mode.exit()
        self.mode = new
        self.mode_changes += 1
        log.info("mode %s (%s)", new.name, self.mode_reason)
        return True, ""

    def failsafe_hold(self, rudder_rad: float, reason: str) -> None:
        """HOLD now (it needs no position, so it never refuses), the rudder at rudder_rad.

        Args:
            rudder_rad: the rudder HOLD keeps [rad]: 0 (amidships) or the angle applied when
                the failsafe struck (failsafe.nav_rudder = hold); the control step clamps it.
            reason: kept in `mode_reason` ("failsafe").
        """
        self.set_mode(HOLD, None, reason=reason)
        self.ctx.hold_rudder_rad = rudder_rad

    def arm(self, nav: NavState | None, force: bool = False) -> tuple[bool, str]:
        if self.armed:
            return True, ""
        if not force and self.ctx.config.require_position_to_arm and nav is None:
            return False, "Arm: no position"
        if self.mode.requires_position:
            ok, why = self.set_mode(self.mode.number, nav)   # re-enter: seed from the present state
            if not ok:
                return False, why or "Arm: mode needs position"
        self.armed = True
        return True, ""

    def disarm(self) -> None:
        self.armed = False

    # -- inputs from the ground station ---------------------------------------------------
    def set_target(self, lat_deg: float, lon_deg: float, nav: NavState | None) -> None:
        """A go-to point: the current mode takes it now if it is a TargetedMode (and a
        position is known); otherwise it waits in the context for a targeted mode's entry.

        Args:
            lat_deg, lon_deg: the point [deg], already checked valid by the caller.
            nav: present position, or None.
        """
        self.ctx.guided_target = (lat_deg, lon_deg)
        if isinstance(self.mode, TargetedMode) and nav is not None:
            self.mode.set_target(nav, lat_deg, lon_deg)

    def manual_input(self, steer: float, stamp_s: float) -> None:
        """Pilot steering, -1 (port) .. +1 (starboard), received at stamp_s (control clock) [s].

        Any source's value is bounded here as well (non-finite: ignored; beyond +-1: full
        deflection), so no input path can ask MANUAL for more than the rudder limit.
        """
        if not math.isfinite(steer):
            return
        self.ctx.manual = ManualInput(max(-1.0, min(1.0, steer)), stamp_s)

    def set_target_speed(self, speed_mps: float | None) -> None:
        """Target speed [m/s]; None = back to the configured cruise speed."""
        self.ctx.target_speed_mps = self.ctx.config.cruise_speed_mps if speed_mps is None else speed_mps

    def replace_mission(self, items: tuple[MissionItem, ...], nav: NavState | None) -> None:
        """Install a complete uploaded mission; AUTO restarts on it from item 1, or HOLDs if
        it cannot (e.g. the new mission is empty)."""
        self.ctx.mission.replace(items)
        self.ctx.mission_complete = False
        if self.mode.number == AUTO:
            ok, _why = self.set_mode(AUTO, nav)
            if not ok:
                self.set_mode(HOLD, nav)

    def clear_mission(self, nav: NavState | None) -> None:
        """Delete the mission (AUTO gives way to HOLD first)."""
        if self.mode.number == AUTO:
            self.set_mode(HOLD, nav)
        self.ctx.mission.clear()
        self.ctx.mission_complete = False

    def set_mission_current(self, seq: int, nav: NavState | None) -> bool:
        """Make seq the current item; AUTO re-plans from it (and keeps its old plan if it
        cannot). Returns False, changing nothing, when the item does not exist."""
        if not self.ctx.mission.set_current(seq):
            return False
        self.ctx.mission_complete = False
        if self.mode.number == AUTO:
            self.set_mode(AUTO, nav)
        return True

    def drain_events(self) -> list[tuple[str, Any]]:
        """Take the queued ground-station events (("text", (severity, text)) / ("reached", seq) /
        ("param_set", ((name, value), ...)): a mode's own parameter change, AUTO_HEAVY)."""
        events = list(self.ctx.events)
        self.ctx.events.clear()
        return events

    # -- state for telemetry (read-only) ---------------------------------------------------
    @property
    def mission_complete(self) -> bool:
        return self.ctx.mission_complete

    @property
    def target_speed_mps(self) -> float:
        return self.ctx.target_speed_mps

    @property
    def last_output(self) -> Any:
        """ControlOutput of the last controller step, None before the first."""
        return self.ctx.last_output

    def step(self, nav: NavState | None, now_s: float, dt: float,
             rudder_applied_rad: float) -> RudderCommand:
        """Run the current mode once and apply a switch it asked for."""
        self.ctx.rudder_applied_rad = rudder_applied_rad
        if not self.armed:
            return RudderCommand(angle_rad=0.0, stamp_s=now_s)
        if self.mode.requires_position and (nav is None or not nav.has_heading):
            if not self._warned_no_nav:
                lost = "position" if nav is None else "heading"
                self.ctx.text(SEV_WARNING, f"{self.mode.name}: no {lost}, rudder amidships")
                self._warned_no_nav = True
            return RudderCommand(angle_rad=0.0, stamp_s=now_s)
        self._warned_no_nav = False
        cmd = self.mode.update(nav, now_s, dt)
        req, self.ctx.requested_mode = self.ctx.requested_mode, None
        if req is not None and req != self.mode.number:
            ok, why = self.set_mode(req, nav)
            if not ok:
                self.set_mode(HOLD, nav)
        return cmd
