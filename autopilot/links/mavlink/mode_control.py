"""The link's one door to the mode manager: arming, mode changes, go-to targets, steering.

Every change the MAVLink side makes to mode state goes through `ModeControl`, which calls
`ModeManager` methods (never `ModeContext` fields) and turns their answers into MAV_RESULT
codes and STATUSTEXTs. It also serves the steering inputs: MANUAL_CONTROL and
RC_CHANNELS_OVERRIDE (MANUAL) and SET_POSITION_TARGET_GLOBAL_INT (GUIDED).
"""
from __future__ import annotations

from typing import Any, Callable

from autopilot.geo import valid_lat_lon
from autopilot.links.mavlink.link import Handler, Link, LinkSet
from autopilot.mavlink_wire import dialect as M
from autopilot.mission import MissionItem
from autopilot.modes.auto import upload_warnings
from autopilot.modes.base import GUIDED, SEV_ERROR, SEV_INFO, SEV_WARNING
from autopilot.modes.manager import ModeManager
from autopilot.types import NavState

MANUAL_AXIS_MAX = 1000            # MANUAL_CONTROL axes: -1000..1000
RC_NEUTRAL_US, RC_HALF_RANGE_US = 1500, 500
RC_VALID_US = (800, 2200)         # outside: not a pulse width (0 / UINT16_MAX mean "no change")


class ModeControl:
    """Mode changes for the link, with MAV_RESULT answers.

    Args:
        manager: the mode manager. links: for STATUSTEXT.
        now_nav: the present position (None = none), for mode entry and arming.
        control_now_s: the control clock [s], which stamps manual input.
    """

    def __init__(self, manager: ModeManager, links: LinkSet, now_nav: Callable[[], NavState | None],
                 control_now_s: Callable[[], float]) -> None:
        self.manager = manager
        self._links = links
        self._now_nav = now_nav
        self._control_now_s = control_now_s

    def handlers(self) -> dict[int, Handler]:
        return {M.MAVLINK_MSG_ID_MANUAL_CONTROL: self.on_manual_control,
                M.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE: self.on_rc_override,
                M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: self.on_position_target}

    @property
    def mode_number(self) -> int:
        return self.manager.mode.number

    # -- arming and modes --------------------------------------------------------------------
    def change_mode(self, number: int) -> int:
        """Switch (or re-enter) mode `number`; a refusal is said in a STATUSTEXT.

        Returns:
            MAV_RESULT: ACCEPTED, DENIED (mode refused), UNSUPPORTED (no such mode).
        """
        ok, why = self.manager.set_mode(number, self._now_nav(), reason="gcs")
        if not ok:
            self._links.statustext(SEV_WARNING, why or f"mode {number} refused")
            return M.MAV_RESULT_DENIED if number in self.manager.table else M.MAV_RESULT_UNSUPPORTED
        return M.MAV_RESULT_ACCEPTED

    def arm(self, force: bool) -> int:
        """Arm (force skips the position check); returns MAV_RESULT."""
        ok, why = self.manager.arm(self._now_nav(), force=force)
        if not ok:
            self._links.statustext(SEV_ERROR, f"PreArm: {why}")
            return M.MAV_RESULT_DENIED
        self._links.statustext(SEV_INFO, "Armed")
        return M.MAV_RESULT_ACCEPTED

    def disarm(self) -> int:
        self.manager.disarm()
        self._links.statustext(SEV_INFO, "Disarmed")
        return M.MAV_RESULT_ACCEPTED

    def go_to(self, lat_deg: float, lon_deg: float) -> int:
        """Steer to a point in GUIDED, switching to GUIDED first if needed.

        The caller decides whether a switch is allowed (DO_REPOSITION's change-mode flag).
        Returns:
            MAV_RESULT: DENIED for an invalid point or a refused switch.
        """
        if not valid_lat_lon(lat_deg, lon_deg):
            return M.MAV_RESULT_DENIED
        self.manager.set_target(lat_deg, lon_deg, self._now_nav())
        if self.manager.mode.number != GUIDED:
            return self.change_mode(GUIDED)       # GUIDED takes the target at its entry
        return M.MAV_RESULT_ACCEPTED

    def set_target_speed(self, speed_mps: float | None) -> None:
        """Target speed [m/s] (DO_CHANGE_SPEED); None = the configured cruise speed."""
        self.manager.set_target_speed(speed_mps)

    # -- mission changes (the manager restarts or leaves AUTO) -----------------------------------
    def replace_mission(self, items: tuple[MissionItem, ...]) -> None:
        self.manager.replace_mission(items, self._now_nav())

    def track_warnings(self, items: tuple[MissionItem, ...]) -> list[str]:
        """Turns of the mission the planned track cannot fit (STATUSTEXTs for the upload)."""
        return upload_warnings(self.manager.ctx, items, self._now_nav())

    def clear_mission(self) -> None:
        self.manager.clear_mission(self._now_nav())

    def set_mission_current(self, seq: int) -> bool:
        return self.manager.set_mission_current(seq, self._now_nav())

    # -- steering inputs ---------------------------------------------------------------------------
    def on_manual_control(self, link: Link, msg: Any) -> None:
        """MANUAL_CONTROL: y axis steers (the rudder in MANUAL)."""
        if -MANUAL_AXIS_MAX <= msg.y <= MANUAL_AXIS_MAX:
            self.manager.manual_input(msg.y / MANUAL_AXIS_MAX, self._control_now_s())
        else:
            link.stats.ignored += 1

    def on_rc_override(self, link: Link, msg: Any) -> None:
        """RC_CHANNELS_OVERRIDE: channel 1 steers, 1500 +- 500 us."""
        pwm = msg.chan1_raw
        if pwm in (0, 65535) or not RC_VALID_US[0] <= pwm <= RC_VALID_US[1]:
            return
        # 800-2200 us reads as -1.4..+1.4: ModeManager.manual_input bounds it to +-1, so pulses
        # beyond 1000/2000 us (extended travel) are full deflection (found by tools/fuzz.py)
        self.manager.manual_input((pwm - RC_NEUTRAL_US) / RC_HALF_RANGE_US, self._control_now_s())

    def on_position_target(self, link: Link, msg: Any) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT: a new go-to point, only while in GUIDED."""
        if self.manager.mode.number != GUIDED:
            return
        if msg.type_mask & 0b11:                      # x/y ignored: not a position target
            return
        self.go_to(msg.lat_int * 1e-7, msg.lon_int * 1e-7)
