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
import selectors
from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

from autopilot.clock import Clock
from autopilot.control_log import ControlLog
from autopilot.failsafe import Failsafes
from autopilot.modes.base import HOLD, SEV_CRITICAL, SEV_WARNING
from autopilot.modes.manager import ModeManager
from autopilot.types import NavState, RudderFeedback
from autopilot.units import clamp

log = logging.getLogger(__name__)

MAX_CONTROL_GAP_S = 2.0      # a longer gap re-seeds the active mode (observers, filters)
MAX_IDLE_S = 1.0             # longest wait with nothing due and nothing arriving
POLL_S = 0.005               # an input without a descriptor (virtual CAN bus) is looked at this often
# a deadline this close counts as reached: sums of a period drift by ulps (0.1 + 0.1 + 0.1 >
# 0.3), and a SITL frame stamped 0.3 s must trigger the control step due "at 0.3" (lockstep
# over the links waits for it; docs/sitl.md); SITL stamps are whole ms
DUE_EPS_S = 1e-6


# -- the schedule of the rate table -----------------------------------------------------------

FdSource = Callable[[], "Sequence[int] | None"]


@dataclass(frozen=True)
class Task:
    """One entry of the rate table, with the clock that times it and the work it does.

    A task runs when its period has come on its clock, and also at once when one of the
    descriptors `wake_fds()` returns becomes readable (input arrived), or when its own
    deadline `next_due_s()` (on its clock: telemetry streams) has come. Runs for input or
    for the own deadline do not move the rate schedule.
    """

    name: str
    rate_hz: float           # > 0
    clock: Clock
    run: Callable[[], object]   # its result, if any, is not used
    # the descriptors of its input, looked up before each wait (sockets may be re-opened);
    # None from the call: some input has none now (virtual bus, a port being opened), so the
    # loop looks again after at most POLL_S
    wake_fds: FdSource | None = None
    next_due_s: Callable[[], float] | None = None   # own deadline beside the rate [s, its clock]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ValueError(f"task {self.name}: rate_hz={self.rate_hz}: expected > 0")


@dataclass
class SchedulerStats:
    """Why the loop woke (logged at shutdown): input, a deadline, or the poll of an input
    without a descriptor."""

    waits: int = 0
    woke_on_input: int = 0       # a descriptor became readable before the deadline
    polled: int = 0              # waits cut to POLL_S because an input had no descriptor
    input_runs: int = 0          # task runs for input (beside the rate schedule)


class Scheduler:
    """Runs each task at its rate on its own clock, and at once when its input arrives.

    Missed periods are skipped, not burst. Between passes the loop waits on the idle clock
    (the wall clock) until the earliest deadline of the tasks on that clock, or until one
    of the tasks' descriptors becomes readable (`selectors`; the idle clock's
    `wait_readable` does the waiting, so a ManualClock in a test only polls them and then
    moves to the deadline). Tasks on another clock (SITL's control clock, which follows
    the simulator's frames) have no deadline the wall clock can wait for: they are looked
    at on every pass, and the frame that moves their clock is input that wakes the loop.

    Args:
        tasks: the rate table (app.py's `rate_table` with the work of each entry), in the
            order a pass runs them (input readers before the control step).
        idle_clock: the clock the loop waits on between passes.
        max_idle_s: longest wait [s]. poll_s: longest wait while an input has no descriptor [s].
    """

    def __init__(self, tasks: Sequence[Task], idle_clock: Clock, max_idle_s: float = MAX_IDLE_S,
                 poll_s: float = POLL_S) -> None:
        self.tasks = tuple(tasks)
        self.idle_clock = idle_clock
        self.max_idle_s = max_idle_s
        self.poll_s = poll_s
        self.next_due_s = {t.name: t.clock.now() for t in self.tasks}
        self.runs = {t.name: 0 for t in self.tasks}
        self.stats = SchedulerStats()
        self._selector = _poll_selector()
        self._watched: dict[int, tuple[str, ...]] = {}    # fd -> names of the tasks it wakes
        self._ready: set[str] = set()                     # tasks whose input arrived

    def run_due(self) -> int:
        """Run, in table order, every task whose time has come or whose input arrived;
        returns how many ran."""
        ran = 0
        ready, self._ready = self._ready, set()
        for task in self.tasks:
            now = task.clock.now()
            due = self.next_due_s[task.name]
            on_rate = now + DUE_EPS_S >= due
            on_own = task.next_due_s is not None and now + DUE_EPS_S >= task.next_due_s()
            if not (on_rate or on_own or task.name in ready):
                continue
            if on_rate:
                # keep the phase; after a stall run once (it shows as late), skip what was missed
                period = 1.0 / task.rate_hz
                nxt = due + (math.floor((now - due) / period) + 1) * period
                self.next_due_s[task.name] = nxt if nxt > now + DUE_EPS_S else nxt + period
            elif not on_own:
                self.stats.input_runs += 1
            task.run()
            self.runs[task.name] += 1
            ran += 1
        return ran

    def idle(self) -> None:
        """Wait on the idle clock until the next deadline of a task on it (at most max_idle_s,
        poll_s while an input has no descriptor) or until input arrives for a task."""
        now = self.idle_clock.now()
        wake = now + self.max_idle_s
        fds: dict[int, list[str]] = {}
        poll = False
        for t in self.tasks:
            if t.clock is self.idle_clock:
                wake = min(wake, self.next_due_s[t.name])
                if t.next_due_s is not None:
                    wake = min(wake, t.next_due_s())
            if t.wake_fds is not None:
                got = t.wake_fds()
                if got is None:
                    poll = True
                    continue
                for fd in got:
                    if fd >= 0:
                        fds.setdefault(fd, []).append(t.name)
        if poll and now + self.poll_s < wake:
            wake = now + self.poll_s
            self.stats.polled += 1
        self._watch({fd: tuple(names) for fd, names in fds.items()})
        self.stats.waits += 1
        events = wait_readable(self.idle_clock, self._selector, wake) if self._watched else []
        if not self._watched and wake > now:
            self.idle_clock.sleep_until(wake)
        if events:
            self.stats.woke_on_input += 1
            for key, _mask in events:
                self._ready.update(key.data)

    def close(self) -> None:
        """Release the selector (idempotent)."""
        self._selector.close()
        self._watched = {}

    def _watch(self, fds: dict[int, tuple[str, ...]]) -> None:
        """Make the selector watch exactly these descriptors (for these tasks)."""
        if fds == self._watched:
            return
        sel = self._selector
        for fd in self._watched.keys() - fds.keys():
            try:
                sel.unregister(fd)
            except (KeyError, ValueError, OSError):
                pass
        for fd, names in fds.items():
            if fd in self._watched:
                if self._watched[fd] != names:
                    sel.modify(fd, selectors.EVENT_READ, names)
            else:
                sel.register(fd, selectors.EVENT_READ, names)
        self._watched = fds


def _poll_selector() -> selectors.BaseSelector:
    """A selector that asks the kernel about each descriptor at each wait (poll(2)), so a
    socket closed and re-opened under the same number (a TCP reconnect) is still watched;
    epoll would have dropped it silently. A handful of descriptors: poll costs as much."""
    factory = getattr(selectors, "PollSelector", selectors.SelectSelector)
    return factory()


def wait_readable(clock: Clock, selector: selectors.BaseSelector,
                  t_s: float) -> list[tuple[selectors.SelectorKey, int]]:
    """Wait until t_s [s, clock] or until a watched descriptor is readable.

    The clock says how (its `wait_readable`: MonotonicClock blocks in the selector,
    ManualClock polls it and moves to t_s when nothing is ready); a clock without one
    polls the selector and then sleeps until t_s (no earlier wake-up on input).

    Returns:
        The selector's ready (key, events) pairs; empty at the deadline.
    """
    method = getattr(clock, "wait_readable", None)
    if method is not None:
        return method(selector, t_s)
    ready = selector.select(0)
    if not ready:
        clock.sleep_until(t_s)
    return ready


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
        self.control_log: ControlLog | None = None   # autopilot.control_log, when configured
        self._last_s: float | None = None       # clock time of the previous step
        self._last_nav_s: float | None = None   # clock time of the previous step with a position

    def step(self) -> float:
        """Run the active mode once and send its demand; returns the demand sent [rad]."""
        if self.before_step is not None:
            self.before_step()
        now = self.clock.now()
        st = self.stats
        # the first step integrates one period, as every later one on time (and as the
        # lockstep runner's first step: the same command for the same sample, docs/sitl.md)
        dt = self.period_s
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
        if self.control_log is not None:
            self.control_log.record(now, manager.mode.name, manager.last_output, self.rudder.command_rad)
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
