"""The main loop's parts: the rate-table scheduler and the control step (built by app.py).

Both read time only through a `Clock` (autopilot/clock.py), so a test or the in-process
lockstep drives them with a `ManualClock`: the boat's loop is `MonotonicClock`, SITL's
control clock a `SimFollowerClock`, and nothing here sleeps or reads the wall clock itself.

The control step owns the loop's fault handling (STYLE.md §2), visible here rather than
inside a controller:

- dt comes from two readings of the control clock and is clamped to [0, max_gap_s];
- a gap longer than max_gap_s since the last step that had a position (the loop stalled,
  the process was paused, the position was lost) re-enters the active mode, which re-seeds
  its observers and filters from the present state, and that step runs with dt = 0, so
  the rudder demand starts at the rudder applied (no kick);
- a mode step that raises goes to HOLD (rudder amidships) with a STATUSTEXT;
- a non-finite rudder demand becomes amidships; the demand is clamped to the rudder limit;
- before the mode runs, the failsafes (autopilot/failsafe.py: nav, servo, GCS, overrun) are
  stepped once, with the nav answer and the rudder applied; they act through the manager.

Each of these is counted in `ControlTaskStats` (logged at shutdown; hil's SITL run reads it).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

from autopilot.clock import Clock
from autopilot.failsafe import Failsafes
from autopilot.modes.base import HOLD, SEV_CRITICAL, SEV_WARNING
from autopilot.modes.manager import ModeManager
from autopilot.types import NavState, RudderFeedback
from autopilot.units import clamp

log = logging.getLogger(__name__)

MAX_CONTROL_GAP_S = 2.0      # a longer gap re-seeds the active mode (observers, filters)
MAX_IDLE_S = 0.005           # the loop sleeps at most this long between two looks at the tasks
# a due time this close counts as reached: sums of a period drift by ulps (0.1 + 0.1 + 0.1 >
# 0.3), and a SITL frame stamped 0.3 s must trigger the control step due "at 0.3" (lockstep
# over the links waits for it; docs/sitl.md)
DUE_TOLERANCE_S = 1e-9


# -- the schedule of the rate table -----------------------------------------------------------

@dataclass(frozen=True)
class Task:
    """One entry of the rate table, with the clock that times it and the work it does."""

    name: str
    rate_hz: float           # > 0
    clock: Clock
    run: Callable[[], object]   # its result, if any, is not used

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ValueError(f"task {self.name}: rate_hz={self.rate_hz}: expected > 0")


class Scheduler:
    """Runs each task at its rate on its own clock; missed periods are skipped, not burst.

    Args:
        tasks: the rate table (app.py's `rate_table` with the work of each entry).
        idle_clock: the clock the loop sleeps on between looks (the wall clock): tasks on
            another clock (SITL's control clock follows the simulator's frames) are looked
            at whenever the loop wakes.
        max_idle_s: longest sleep [s].
    """

    def __init__(self, tasks: Sequence[Task], idle_clock: Clock, max_idle_s: float = MAX_IDLE_S) -> None:
        self.tasks = tuple(tasks)
        self.idle_clock = idle_clock
        self.max_idle_s = max_idle_s
        self.next_due_s = {t.name: t.clock.now() for t in self.tasks}
        self.runs = {t.name: 0 for t in self.tasks}

    def run_due(self) -> int:
        """Run, in table order, every task whose time has come; returns how many ran."""
        ran = 0
        for task in self.tasks:
            now = task.clock.now()
            due = self.next_due_s[task.name]
            if now >= due - DUE_TOLERANCE_S:
                # keep the phase; after a stall run once (it shows as late), skip what was missed
                period = 1.0 / task.rate_hz
                nxt = due + (math.floor(max(now - due, 0.0) / period) + 1) * period
                self.next_due_s[task.name] = nxt if nxt > now + DUE_TOLERANCE_S else nxt + period
                task.run()
                self.runs[task.name] += 1
                ran += 1
        return ran

    def idle(self) -> None:
        """Sleep on the idle clock until the next task on it is due, at most max_idle_s."""
        now = self.idle_clock.now()
        due = [self.next_due_s[t.name] for t in self.tasks if t.clock is self.idle_clock]
        wake = min([now + self.max_idle_s] + due)
        if wake > now:
            self.idle_clock.sleep_until(wake)


# -- the control step ----------------------------------------------------------------------------

@dataclass
class RudderView:
    """Rudder state for telemetry (implements the MAVLink vehicle's RudderState)."""

    command_rad: float = 0.0
    feedback_rad: float | None = None
    angle_max_rad: float = math.radians(35.0)
    healthy: bool = False

    def observe(self, feedback: RudderFeedback | None, healthy: bool) -> None:
        """Take the servo link's newest feedback (None before any) and its health."""
        self.feedback_rad = feedback.angle_rad if feedback is not None else None
        self.healthy = feedback is not None and healthy

    @property
    def applied_rad(self) -> float:
        """The rudder actually applied: feedback when known, else the last (limited) demand."""
        return self.feedback_rad if self.feedback_rad is not None else self.command_rad


class NavInput(Protocol):
    """What the control step needs of the nav source (autopilot.links: any NavSource)."""

    def latest(self, now_s: float) -> NavState | None: ...


class RudderOutput(Protocol):
    """What the control step needs of the rudder link (CanServoAdapter)."""

    def command(self, angle_rad: float) -> None: ...


@dataclass
class ControlTaskStats:
    """Counters of the control task (logged at shutdown as one JSON line).

    In SITL a late step means the loop missed at least one simulator frame, i.e. the
    autopilot did not keep up with the speed-up (docs/sitl.md).
    """

    steps: int = 0
    late: int = 0              # dt > 1.5 control periods
    max_dt_s: float = 0.0
    gaps: int = 0              # re-seeds after a gap longer than max_gap_s
    faults: int = 0            # mode steps that raised (-> HOLD)
    nonfinite: int = 0         # non-finite rudder demands (-> amidships)


class ControlTask:
    """The control step of the loop: one mode step per call, with the fault handling above.

    Args:
        clock: the control clock. nav: the nav source. manager: the mode manager.
        rudder: the rudder view (its angle_max_rad is the live limit, PARAM_SET included).
        servo: the rudder link. period_s: the task's period [s] (late-step threshold).
        max_gap_s: gap [s] beyond which the active mode is re-seeded.
        failsafes: stepped once per step before the mode (None: no failsafes, unit tests).
    """

    def __init__(self, clock: Clock, nav: NavInput, manager: ModeManager, rudder: RudderView,
                 servo: RudderOutput, period_s: float, max_gap_s: float = MAX_CONTROL_GAP_S,
                 failsafes: Failsafes | None = None) -> None:
        self.clock = clock
        self.nav = nav
        self.manager = manager
        self.rudder = rudder
        self.servo = servo
        self.period_s = period_s
        self.max_gap_s = max_gap_s
        self.failsafes = failsafes
        self.stats = ControlTaskStats()
        self.after_step: Callable[[], None] | None = None   # e.g. the service watchdog's keep-alive
        # e.g. lockstep SITL: read the servo's newest Status first, so the step uses the
        # rudder of its own sample's instant (docs/sitl.md)
        self.before_step: Callable[[], None] | None = None
        self._last_s: float | None = None       # clock time of the previous step
        self._last_nav_s: float | None = None   # clock time of the previous step with a position

    def step(self) -> float:
        """Run the active mode once and send its demand; returns the demand sent [rad]."""
        if self.before_step is not None:
            self.before_step()
        now = self.clock.now()
        st = self.stats
        dt = 0.0
        if self._last_s is not None:
            dt = now - self._last_s
            st.steps += 1
            st.late += dt > 1.5 * self.period_s
            st.max_dt_s = max(st.max_dt_s, dt)
        self._last_s = now
        dt = min(max(dt, 0.0), self.max_gap_s)
        applied = self.rudder.applied_rad
        nav = self.nav.latest(now)
        if self.failsafes is not None:
            self.failsafes.step(now, nav, applied)          # may switch mode (HOLD, RTL, back)
        if nav is not None:
            if self._last_nav_s is not None and now - self._last_nav_s > self.max_gap_s and self.manager.armed:
                self._reseed(nav, now - self._last_nav_s, applied)
                dt = 0.0                  # the seed is of now: integrate nothing across the gap
            self._last_nav_s = now
        manager = self.manager
        try:
            angle = manager.step(nav, now, dt, applied).angle_rad
        except Exception:   # noqa: BLE001  (a control fault must not kill the process)
            st.faults += 1
            failed = manager.mode.name
            log.exception("control step in %s failed: HOLD", failed)
            manager.set_mode(HOLD, nav)
            manager.ctx.text(SEV_CRITICAL, f"{failed}: control fault, HOLD")
            angle = 0.0
        if not math.isfinite(angle):
            st.nonfinite += 1
            if st.nonfinite == 1 or st.nonfinite % 100 == 0:
                log.error("%s: non-finite rudder demand %r (%d so far): amidships",
                          manager.mode.name, angle, st.nonfinite)
            angle = 0.0
        lim = self.rudder.angle_max_rad
        self.rudder.command_rad = clamp(angle, -lim, lim)
        self.servo.command(self.rudder.command_rad)
        if self.after_step is not None:
            self.after_step()
        return self.rudder.command_rad

    def _reseed(self, nav: NavState, gap_s: float, applied_rad: float) -> None:
        """Re-enter the active mode (HOLD if it refuses), seeded at the rudder applied now."""
        manager = self.manager
        mode = manager.mode
        self.stats.gaps += 1
        log.warning("control gap %.1f s: re-seeding %s", gap_s, mode.name)
        manager.ctx.rudder_applied_rad = applied_rad     # what enter() seeds the filters with
        ok, why = manager.set_mode(mode.number, nav)
        if not ok:
            manager.set_mode(HOLD, nav)
            manager.ctx.text(SEV_WARNING, f"{mode.name} after a gap: {why}; HOLD")
