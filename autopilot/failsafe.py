"""Failsafes that act: nav loss, servo fault, GCS loss, control-loop overrun (docs/reliability.md).

`Failsafes.step` is stepped once per control step (the hook in tasks.ControlTask). It READS
the states other parts produce and ACTS only through the ModeManager, so every mode change
it makes is one a ground station could have made:

    failsafe   it reads                                   it does (parameter)
    nav        nav.latest(now) is None (the nav source:   HOLD with the rudder amidships or held
               position or heading missing, stale or      (FS_EKF_ACTION, FS_NAV_RUDDER); back to the
               rejected)                                  mode it left when asked, or by itself once
                                                          the position is back (FS_NAV_RESUME)
    servo      the rudder link's faults (CanServoAdapter: (the alarm is app.Autopilot.watch's); HOLD in
               no feedback, stuck, implausible, offline)  AUTO/GUIDED/RTL once the fault lasted
                                                          FS_TIMEOUT, so no controller integrates
                                                          against a rudder that does not move
    gcs        seconds since the last GCS heartbeat       after FS_GCS_TIMEOUT in AUTO/GUIDED: continue
               (the MAVLink link set, wall clock)         (FS_GCS_ENABLE 0, default), or FS_ACTION:
                                                          RTL (HOLD if refused) or HOLD
    overrun    the spacing of the control steps           counted, STATUSTEXT (rate-limited),
               (control clock)                            NAMED_VALUE_INT `ctl_ovrun`

Each one raises and clears with a STATUSTEXT and a log line, and shows in a SYS_STATUS health
bit (`Health`, read by the MAVLink telemetry). Mode choices follow ArduPilot Rover
(Rover/failsafe.cpp): the GCS failsafe does not act in MANUAL, HOLD or RTL; HOLD stays after a
failsafe clears unless FS_NAV_RESUME asks otherwise. Decisions the issue left open are in
docs/reliability.md ("Failsafes").

Pure logic: time comes in as arguments (`now_s`, the GCS silence [s] from a callable app.py
builds on the wall clock); no I/O, no clock (contract "physics and control use no I/O").
"""
from __future__ import annotations

import logging
import math
import typing
from dataclasses import dataclass
from typing import Any, Callable, Literal, Protocol

from autopilot.configio import ConfigError
from autopilot.modes.base import (AUTO, GUIDED, HOLD, RTL, SEV_CRITICAL, SEV_INFO, SEV_NOTICE,
                                  SEV_WARNING)
from autopilot.modes.manager import ModeManager
from autopilot.types import NavState

log = logging.getLogger(__name__)

LATE_FACTOR = 1.5            # a control step later than this many periods is an overrun
OVERRUN_HOLD_S = 5.0         # the timing health bit stays bad this long after an overrun [s]
OVERRUN_TEXT_EVERY_S = 10.0  # overrun STATUSTEXTs at least this far apart [s], and only when the count doubled
# fault values that alarm but do not HOLD: a bus error (counted, transient), and the servo's
# own NodeStatus health, which says WARNING for a second after any command gap (the servo's
# command timeout) and is not one of the faults the issue names (no feedback, stuck,
# implausible, offline)
SERVO_REPORT_ONLY = frozenset({"bus_error", "servo_unhealthy"})
EPISODE_TEXTS_MAX = 20       # overrun episodes said at most this many times (then doubling only)
REASON = "failsafe"          # ModeManager.mode_reason of the modes set here


@dataclass(frozen=True)
class FailsafeConfig:
    """YAML section `failsafe:`; each field is a ground-station parameter (autopilot/params.py).

    The choices are words in YAML and ArduPilot's numbers on the wire (their index here).
    """

    # FS_EKF_ACTION (ArduPilot Rover: 0 disabled, 1 hold, 2 report only): nav lost in a mode
    # that needs a position (AUTO, GUIDED, RTL)
    nav_action: Literal["disabled", "hold", "report"] = "hold"
    nav_rudder: Literal["amidships", "hold"] = "amidships"   # FS_NAV_RUDDER: rudder in that HOLD
    # FS_NAV_RESUME: back to the mode left only when the GCS asks, or by itself
    nav_resume: Literal["when_asked", "automatic"] = "when_asked"
    nav_resume_delay_s: float = 3.0      # FS_NAV_RES_S: position back this long before resuming
    # FS_GCS_ENABLE (ArduPilot Rover: 0 disabled, 1 enabled, 2 enabled but continue in AUTO)
    gcs_enable: Literal["disabled", "enabled", "continue_auto"] = "disabled"
    gcs_timeout_s: float = 5.0           # FS_GCS_TIMEOUT: no GCS heartbeat this long: GCS lost
    action: Literal["none", "rtl", "hold"] = "hold"   # FS_ACTION (Rover: 0 nothing, 1 RTL, 2 hold)
    # FS_TIMEOUT (Rover: how long a failsafe condition must last before its action, default
    # 1.5 s): a servo fault this long [s, wall clock, as the servo's own timeouts] -> HOLD (a
    # lost position has FS_NAV_TIMEOUT, a lost GCS FS_GCS_TIMEOUT); a late Status on a loaded
    # bus must not end a mission
    timeout_s: float = 1.5

    def __post_init__(self) -> None:
        for name in ("nav_action", "nav_rudder", "nav_resume", "gcs_enable", "action"):
            allowed = typing.get_args(typing.get_type_hints(FailsafeConfig)[name])
            if getattr(self, name) not in allowed:      # PARAM_SET builds with replace(): check here too
                raise ConfigError(f"failsafe.{name}={getattr(self, name)!r}: expected one of {list(allowed)}")
        if not 0.0 < self.gcs_timeout_s <= 600.0:
            raise ConfigError(f"failsafe.gcs_timeout_s={self.gcs_timeout_s}: expected (0, 600]")
        if not 0.0 <= self.timeout_s <= 100.0:
            raise ConfigError(f"failsafe.timeout_s={self.timeout_s}: expected [0, 100]")
        if not 0.0 <= self.nav_resume_delay_s <= 600.0:
            raise ConfigError(f"failsafe.nav_resume_delay_s={self.nav_resume_delay_s}: expected [0, 600]")


class FaultSource(Protocol):
    """What the failsafes read of the rudder link (autopilot.links.can_servo.CanServoAdapter)."""

    @property
    def faults(self) -> frozenset[Any]:
        """Active faults (enum members; `.value` names them); empty when healthy."""
        ...


@dataclass(frozen=True)
class Health:
    """What SYS_STATUS shows of the failsafes at the last step (True = healthy)."""

    nav_ok: bool = True          # no nav failsafe active (position control possible)
    servo_ok: bool = True        # no servo fault that acts
    gcs_ok: bool = True          # a GCS heard within FS_GCS_TIMEOUT (or none ever heard)
    timing_ok: bool = True       # no control-loop overrun within OVERRUN_HOLD_S
    overruns: int = 0            # control-loop overruns since start


@dataclass
class FailsafeStats:
    """Counters of the failsafes (logged at shutdown; `overruns` also in telemetry)."""

    nav_losses: int = 0          # nav lost while a position mode was armed
    nav_holds: int = 0           # ... that went to HOLD
    nav_resumes: int = 0         # automatic returns to the mode left
    servo_faults: int = 0        # fault sets raised (each change of the set counts)
    servo_holds: int = 0
    gcs_losses: int = 0
    gcs_actions: int = 0         # RTL or HOLD taken on GCS loss
    overruns: int = 0
    max_step_gap_s: float = 0.0  # longest spacing of two control steps [s]


def _names(faults: frozenset[Any]) -> tuple[str, ...]:
    return tuple(sorted(str(getattr(f, "value", f)) for f in faults))


class Failsafes:
    """The four failsafes, stepped once per control step.

    Args:
        cfg: the `failsafe:` section (replaced by PARAM_SET: assign `cfg`).
        manager: the mode manager, the only thing the failsafes act through.
        servo: the rudder link's faults, or None (no servo failsafe).
        period_s: the control period [s] (overrun threshold: LATE_FACTOR periods).
        gcs_silence_s: seconds since the last GCS heartbeat on any link, None before any
            (app.py builds it on the wall clock); None here = no GCS failsafe yet.
        link_now_s: the wall (link) clock's time [s], which times FS_TIMEOUT as the rudder
            link times its faults (app.py: the wall clock's `now`; in SITL the control clock
            runs faster); None = the control clock's time.
    """

    def __init__(self, cfg: FailsafeConfig, manager: ModeManager, servo: FaultSource | None,
                 period_s: float, gcs_silence_s: Callable[[], float | None] | None = None,
                 link_now_s: Callable[[], float] | None = None) -> None:
        self.cfg = cfg
        self.manager = manager
        self.servo = servo
        self.period_s = period_s
        self.gcs_silence_s = gcs_silence_s
        self.link_now_s = link_now_s
        self.stats = FailsafeStats()
        # nav
        self._nav_lost = False
        self._nav_hold = False                    # HOLD set here, not yet resumed or taken over
        self._nav_left_mode: int | None = None
        self._nav_back_s: float | None = None     # position back since (control clock)
        # servo
        self._servo_faults: tuple[str, ...] = ()
        self._servo_since_s: float | None = None  # acting faults present since (link clock)
        # gcs
        self._gcs_lost = False
        self._gcs_acted = False
        # overrun
        self._last_step_s: float | None = None
        self._last_overrun_s: float | None = None
        self._last_overrun_text_s = -math.inf
        self._overruns_texted = 0
        self._episodes_texted = 0
        self._now_s = 0.0

    # -- the hook ---------------------------------------------------------------------------
    def step(self, now_s: float, nav: NavState | None, rudder_applied_rad: float) -> None:
        """Judge every failsafe at control time now_s [s] and act through the manager.

        Args:
            now_s: control-clock time of this step [s].
            nav: the nav source's answer for now (None: position or heading missing or stale).
            rudder_applied_rad: the rudder applied now [rad] (held by FS_NAV_RUDDER = hold, and
                what a resumed mode is seeded with).
        """
        self._now_s = now_s
        self._overrun(now_s)
        self._servo(self.link_now_s() if self.link_now_s is not None else now_s)
        self._nav(now_s, nav, rudder_applied_rad)
        self._gcs(nav)

    def health(self) -> Health:
        """The SYS_STATUS view of the last step."""
        silence = self.gcs_silence_s() if self.gcs_silence_s is not None else None
        recent = self._last_overrun_s is not None and self._now_s - self._last_overrun_s <= OVERRUN_HOLD_S
        return Health(nav_ok=not self._nav_lost, servo_ok=not self._acting_servo_faults(),
                      gcs_ok=silence is None or silence <= self.cfg.gcs_timeout_s,
                      timing_ok=not recent, overruns=self.stats.overruns)

    # -- overrun ------------------------------------------------------------------------------
    def _overrun(self, now_s: float) -> None:
        last, self._last_step_s = self._last_step_s, now_s
        if last is None:
            return
        gap = now_s - last
        st = self.stats
        st.max_step_gap_s = max(st.max_step_gap_s, gap)
        if gap <= LATE_FACTOR * self.period_s:
            return
        st.overruns += 1
        # the first overrun after OVERRUN_HOLD_S without one (the timing bit was good again) is
        # always said; within a run of them only the 2nd, 4th, 8th ... at least
        # OVERRUN_TEXT_EVERY_S apart: a loop that keeps overrunning (SITL on a loaded machine)
        # must not flood the link
        new_episode = self._last_overrun_s is None or now_s - self._last_overrun_s > OVERRUN_HOLD_S
        new_episode = new_episode and self._episodes_texted < EPISODE_TEXTS_MAX
        self._last_overrun_s = now_s
        doubled = st.overruns >= 2 * self._overruns_texted
        if new_episode or (doubled and now_s - self._last_overrun_text_s >= OVERRUN_TEXT_EVERY_S):
            self._episodes_texted += new_episode
            new = st.overruns - self._overruns_texted
            self._last_overrun_text_s, self._overruns_texted = now_s, st.overruns
            log.warning("control loop overrun: step %.0f ms after the last (period %.0f ms); "
                        "%d overruns (+%d)", gap * 1e3, self.period_s * 1e3, st.overruns, new)
            self.manager.ctx.text(SEV_WARNING, f"Control overrun {gap * 1e3:.0f} ms, {st.overruns} total")

    # -- servo ----------------------------------------------------------------------------------
    def _acting_servo_faults(self) -> tuple[str, ...]:
        faults = self.servo.faults if self.servo is not None else frozenset()
        return tuple(n for n in _names(faults) if n not in SERVO_REPORT_ONLY)

    def _servo(self, link_s: float) -> None:
        faults = self._acting_servo_faults()
        if not faults:
            self._servo_since_s = None
        elif self._servo_since_s is None:
            self._servo_since_s = link_s
        if faults != self._servo_faults:
            if faults:
                # the alarm itself ("Servo fault: <name>", every fault, on the wall clock even
                # when the control clock stands still) is app.Autopilot.watch's
                self.stats.servo_faults += 1
                log.error("servo failsafe: %s (HOLD in an autonomous mode after %.1f s)",
                          ", ".join(faults), self.cfg.timeout_s)
            else:
                log.warning("servo failsafe cleared (mode %s)", self.manager.mode.name)
                self.manager.ctx.text(SEV_INFO, "Servo fault cleared")
            self._servo_faults = faults
        mgr = self.manager
        # every step, not only at the raise: AUTO asked for while the servo is still faulty
        # is left again, so no controller integrates against a rudder that does not follow
        lasted = self._servo_since_s is not None and link_s - self._servo_since_s >= self.cfg.timeout_s
        if lasted and mgr.armed and mgr.mode.autonomous:
            left = mgr.mode.name
            mgr.failsafe_hold(0.0, REASON)
            self.stats.servo_holds += 1
            log.error("servo failsafe: %s -> HOLD", left)
            mgr.ctx.text(SEV_CRITICAL, f"Failsafe: servo, {left} -> HOLD")

    # -- nav ----------------------------------------------------------------------------------
    def _nav(self, now_s: float, nav: NavState | None, applied_rad: float) -> None:
        mgr, cfg = self.manager, self.cfg
        if self._nav_hold and not (mgr.armed and mgr.mode.number == HOLD and mgr.mode_reason == REASON):
            self._nav_hold = False                # disarmed, or the GCS chose a mode: its call now
        if nav is None:
            self._nav_back_s = None
            in_position_mode = mgr.armed and mgr.mode.requires_position
            if in_position_mode and not self._nav_lost and cfg.nav_action != "disabled":
                self._nav_lost = True
                self.stats.nav_losses += 1
                self._nav_lost_in(mgr.mode.number, applied_rad)
            return
        if not self._nav_lost:
            return
        if self._nav_back_s is None:
            self._nav_back_s = now_s
        if self._nav_hold and cfg.nav_resume == "automatic":
            if now_s - self._nav_back_s < cfg.nav_resume_delay_s:
                return
            self._nav_lost = self._nav_hold = False
            self._resume(nav, applied_rad)
            return
        self._nav_lost = False
        log.warning("nav failsafe cleared (mode %s)", mgr.mode.name)
        if self._nav_hold:
            self._nav_hold = False
            mgr.ctx.text(SEV_NOTICE, "Nav back: HOLD, set a mode to resume")
        else:
            mgr.ctx.text(SEV_INFO, "Nav back")

    def _nav_lost_in(self, mode: int, applied_rad: float) -> None:
        mgr, cfg = self.manager, self.cfg
        name = mgr.mode.name
        if cfg.nav_action == "report":
            log.error("nav failsafe: no position in %s (report only: rudder amidships)", name)
            mgr.ctx.text(SEV_CRITICAL, f"No position in {name}: report only")
            return
        rudder = applied_rad if cfg.nav_rudder == "hold" else 0.0
        mgr.failsafe_hold(rudder, REASON)
        self._nav_hold = True
        self._nav_left_mode = mode
        self.stats.nav_holds += 1
        log.error("nav failsafe: no position in %s -> HOLD, rudder %s (%.1f deg)", name,
                  cfg.nav_rudder, math.degrees(rudder))
        mgr.ctx.text(SEV_CRITICAL, f"Failsafe: no position, {name} -> HOLD")

    def _resume(self, nav: NavState, applied_rad: float) -> None:
        mgr = self.manager
        mode = self._nav_left_mode if self._nav_left_mode is not None else HOLD
        mgr.ctx.rudder_applied_rad = applied_rad       # what enter() seeds the controller with
        ok, why = mgr.set_mode(mode, nav, reason=REASON)
        name = mgr.table[mode].name if mode in mgr.table else str(mode)
        if ok:
            self.stats.nav_resumes += 1
            log.warning("nav failsafe cleared: resuming %s", name)
            mgr.ctx.text(SEV_NOTICE, f"Nav back: resuming {name}")
        else:
            log.warning("nav failsafe cleared: %s refused (%s), HOLD", name, why)
            mgr.ctx.text(SEV_WARNING, f"Nav back, {why}: HOLD"[:50])

    # -- gcs ----------------------------------------------------------------------------------
    def _gcs(self, nav: NavState | None) -> None:
        if self.gcs_silence_s is None:
            return
        silence = self.gcs_silence_s()
        lost = silence is not None and silence > self.cfg.gcs_timeout_s
        mgr, cfg = self.manager, self.cfg
        if not lost:
            if self._gcs_lost:
                self._gcs_lost = self._gcs_acted = False
                log.warning("GCS failsafe cleared (mode %s)", mgr.mode.name)
                mgr.ctx.text(SEV_INFO, "GCS Failsafe Cleared")
            return
        if not self._gcs_lost:
            self._gcs_lost = True
            self.stats.gcs_losses += 1
            log.warning("GCS lost: no heartbeat for %.1f s (FS_GCS_ENABLE %s, mode %s)", silence,
                        cfg.gcs_enable, mgr.mode.name)
            if cfg.gcs_enable == "disabled":
                mgr.ctx.text(SEV_WARNING, "GCS lost: continuing")
        if self._gcs_acted or cfg.gcs_enable == "disabled" or not mgr.armed:
            return
        mode = mgr.mode.number
        if mode not in (AUTO, GUIDED):            # ArduPilot: not in MANUAL, HOLD, RTL
            return
        if mode == AUTO and cfg.gcs_enable == "continue_auto":
            return
        self._gcs_acted = True
        name = mgr.mode.name
        if cfg.action == "none":
            log.warning("GCS failsafe: FS_ACTION none, %s continues", name)
            mgr.ctx.text(SEV_WARNING, f"Failsafe trigger: GCS, {name} continues")
            return
        self.stats.gcs_actions += 1
        if cfg.action == "rtl":
            ok, why = mgr.set_mode(RTL, nav, reason=REASON)
            if ok:
                log.warning("GCS failsafe: %s -> RTL", name)
                mgr.ctx.text(SEV_WARNING, f"Failsafe trigger: GCS, {name} -> RTL")
                return
            log.warning("GCS failsafe: RTL refused (%s): HOLD", why)
        mgr.failsafe_hold(0.0, REASON)
        log.warning("GCS failsafe: %s -> HOLD", name)
        mgr.ctx.text(SEV_WARNING, f"Failsafe trigger: GCS, {name} -> HOLD")
