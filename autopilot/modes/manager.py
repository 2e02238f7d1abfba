"""Mode table, arming and mode switching (exit -> enter; enter re-seeds for bumplessness)."""
from __future__ import annotations

import logging

from autopilot.modes.base import HOLD, SEV_WARNING, Mode, ModeContext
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
        self._warned_no_nav = False

    def set_mode(self, number: int, nav: NavState | None) -> tuple[bool, str]:
        """Switch mode; returns (accepted, reason). Re-selecting the current mode re-enters it."""
        new = self.table.get(number)
        if new is None:
            return False, f"mode {number} not supported"
        if new.requires_position and nav is None:
            return False, f"{new.name}: no position"
        try:
            entered = new.enter(nav)
        except (ValueError, RuntimeError, ArithmeticError) as err:   # e.g. a degenerate path
            log.warning("%s refused: %s", new.name, err)
            new.refusal = f"{new.name}: {err}"[:50]
            entered = False
        if not entered:
            return False, new.refusal or f"{new.name} refused"
        if new is not self.mode:
            self.mode.exit()
        self.mode = new
        self.mode_changes += 1
        log.info("mode %s", new.name)
        return True, ""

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

    def step(self, nav: NavState | None, now_s: float, dt: float,
             rudder_applied_rad: float) -> RudderCommand:
        """Run the current mode once and apply a switch it asked for."""
        self.ctx.rudder_applied_rad = rudder_applied_rad
        if not self.armed:
            return RudderCommand(angle_rad=0.0, stamp_s=now_s)
        if self.mode.requires_position and nav is None:
            if not self._warned_no_nav:
                self.ctx.text(SEV_WARNING, f"{self.mode.name}: no position, rudder amidships")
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
