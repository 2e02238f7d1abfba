"""The top-level crash guard and the service manager's keep-alive (docs/reliability.md, docs/deploy.md).

An unexpected exception out of the loop must not leave the rudder where it was: the servo
holds its angle when commands stop (as steering gears do), and the old shutdown path sent
amidships for only 0.3 s, so a servo turning at 5 deg/s stopped at -35 or -27.5 deg (issue 9,
defect 3). `run_guarded` turns such an exception into

1. a CRITICAL log line with the traceback and a count (`crashes.json` in `state_dir`, so
   repeated crashes under a restarting supervisor add up and the next start reports them);
2. rudder amidships, sent again and again until the servo's Status confirms it
   (|feedback| <= `AMIDSHIPS_TOLERANCE_DEG`, received after the crash) or a bounded time
   (the servo's full travel at its rate, plus `AMIDSHIPS_MARGIN_S`);
3. the normal shutdown (links closed) and the exit status `EXIT_CRASH` (70, EX_SOFTWARE),
   for the supervisor (systemd `Restart=always`, deploy/autopilot.service) to restart it.

What the guard cannot catch (SIGKILL, a hung interpreter, a power cut) is covered by the
supervisor's watchdog (`Notifier`: sd_notify `WATCHDOG=1` from the control loop, so a loop
that stops stepping is killed and restarted) and, for the rudder, by the servo's own
command-loss behaviour (hold or return to centre, sim_bridge/can_servo_node.py).
"""
from __future__ import annotations

import json
import logging
import math
import os
import socket
import time
from pathlib import Path
from typing import Any, Protocol

from autopilot.clock import Clock
from autopilot.types import RudderFeedback, ServoLimits

log = logging.getLogger(__name__)

EXIT_CRASH = 70                  # EX_SOFTWARE (sysexits.h): an internal error
AMIDSHIPS_TOLERANCE_DEG = 1.0    # the servo's Status within this of 0 confirms amidships
AMIDSHIPS_MARGIN_S = 2.0         # beyond the full travel at the rate limit
AMIDSHIPS_POLL_S = 0.02
CRASH_FILE = "crashes.json"


class Servo(Protocol):
    """What the guard needs of the rudder link (CanServoAdapter)."""

    @property
    def feedback(self) -> RudderFeedback | None: ...

    def command(self, angle_rad: float) -> None: ...

    def service(self, now_s: float) -> None: ...


class Guarded(Protocol):
    """What the guard needs of the process (autopilot.app.Autopilot)."""

    servo: Servo
    wall: Clock
    cfg: Any

    def loop(self) -> None: ...

    def shutdown(self) -> None: ...


def amidships_timeout_s(limits: ServoLimits) -> float:
    """Longest wait for the servo to reach amidships: full travel (one side) at its rate + margin [s]."""
    return limits.angle_max_deg / limits.rate_max_deg_s + AMIDSHIPS_MARGIN_S


def amidships_until_confirmed(servo: Servo, clock: Clock, timeout_s: float,
                              tolerance_deg: float = AMIDSHIPS_TOLERANCE_DEG) -> tuple[bool, float]:
    """Command amidships and keep the link serviced until the servo reports it, or timeout.

    Args:
        servo: the rudder link (still open). clock: the wall clock. timeout_s: bound [s].
        tolerance_deg: |feedback| that counts as amidships [deg].
    Returns:
        (confirmed by a Status received after the start, seconds it took or waited).
    """
    t0 = clock.now()
    tol = math.radians(tolerance_deg)
    servo.command(0.0)
    while True:
        now = clock.now()
        servo.command(0.0)
        servo.service(now)
        fb = servo.feedback
        if fb is not None and fb.stamp_s > t0 and abs(fb.angle_rad) <= tol:
            return True, now - t0
        if now - t0 >= timeout_s:
            return False, now - t0
        clock.sleep_until(now + AMIDSHIPS_POLL_S)


def record_crash(state_dir: str | Path, what: str, wall_time_s: float) -> int:
    """Add one crash to `state_dir/crashes.json`; returns the count so far (never raises)."""
    path = Path(state_dir) / CRASH_FILE
    count = previous_crashes(state_dir) + 1
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"count": count, "last": what[:500], "last_unix_s": wall_time_s}))
        os.replace(tmp, path)
    except OSError as err:
        log.error("cannot record the crash in %s: %s", path, err)
    return count


def previous_crashes(state_dir: str | Path) -> int:
    """The crash count in `state_dir/crashes.json` (0 when none or unreadable)."""
    try:
        return int(json.loads((Path(state_dir) / CRASH_FILE).read_text())["count"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0


def run_guarded(app: Guarded, limits: ServoLimits) -> int:
    """Run the loop; on an unexpected exception do the module doc's steps. Returns the exit status.

    Args:
        app: the process (its `loop()` runs until stopped, `shutdown()` closes everything).
        limits: the rudder's limits (they bound the wait for amidships).
    Returns:
        0 after a normal stop, EXIT_CRASH after a crash.
    """
    try:
        app.loop()
    except Exception as err:   # noqa: BLE001  (this is the guard: everything unexpected lands here)
        t_crash = app.wall.now()
        what = f"{type(err).__name__}: {err}"
        count = record_crash(app.cfg.state_dir, what, time.time())     # wall time: a report only
        log.critical("unexpected exception (crash %d): %s: rudder amidships, then exit %d",
                     count, what, EXIT_CRASH, exc_info=True)
        try:
            ok, took_s = amidships_until_confirmed(app.servo, app.wall, amidships_timeout_s(limits))
            if ok:
                log.critical("crash guard: servo confirmed amidships %.2f s after the crash", took_s)
            else:
                log.critical("crash guard: no amidships Status from the servo within %.1f s", took_s)
        except Exception:   # noqa: BLE001  (the rudder link itself failed: nothing more to do here)
            log.critical("crash guard: rudder amidships failed", exc_info=True)
        app.shutdown()
        log.critical("crash guard: exit %d, %.2f s after the crash", EXIT_CRASH, app.wall.now() - t_crash)
        return EXIT_CRASH
    app.shutdown()
    return 0


class Notifier:
    """sd_notify over the service manager's socket: READY=1 once, WATCHDOG=1 from the control
    loop (systemd's `Type=notify` and `WatchdogSec=`; the protocol of sd_notify(3)).

    Args:
        address: the `NOTIFY_SOCKET` systemd passes (a path, or "@name" for the abstract
            namespace); None: notifications off (not under systemd, tests).
        clock: times the keep-alive. period_s: at most one WATCHDOG=1 per this [s]
            (systemd recommends half of WatchdogSec).
    """

    def __init__(self, address: str | None, clock: Clock, period_s: float = 1.0) -> None:
        self._clock = clock
        self.period_s = period_s
        self._next_s = -math.inf
        self.sent = 0
        self.errors = 0
        self._sock: socket.socket | None = None
        self._addr = ""
        if address:
            self._addr = "\0" + address[1:] if address.startswith("@") else address
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)

    def notify(self, state: str) -> None:
        """Send one notification line (e.g. "READY=1"); failures are counted, never raised."""
        if self._sock is None:
            return
        try:
            self._sock.sendto(state.encode("ascii"), self._addr)
            self.sent += 1
        except OSError as err:
            self.errors += 1
            if self.errors == 1:
                log.warning("sd_notify to %r failed: %s", self._addr, err)

    def keep_alive(self) -> None:
        """WATCHDOG=1, at most once per period_s (called after every control step)."""
        now = self._clock.now()
        if now >= self._next_s:
            self._next_s = now + self.period_s
            self.notify("WATCHDOG=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
