"""The crash guard's parts (autopilot/guard.py): amidships until confirmed, the crash count,
the systemd notifier over a real unix datagram socket. The whole guard over the real links is
tests/integration/test_vehicle_crash_guard.py."""
from __future__ import annotations

import math
import socket

import pytest

from autopilot.clock import ManualClock
from autopilot.guard import (AMIDSHIPS_MARGIN_S, EXIT_CRASH, Notifier, amidships_timeout_s,
                             amidships_until_confirmed, previous_crashes, record_crash, run_guarded)
from autopilot.types import RudderFeedback, ServoLimits

LIM = ServoLimits(angle_max_deg=35.0, rate_max_deg_s=5.0)


class ModelServo:
    """A servo at `rate_deg_s` that reports its angle (or nothing) when serviced."""

    def __init__(self, clock: ManualClock, angle_deg: float, rate_deg_s: float | None) -> None:
        self.clock, self.angle, self.rate = clock, math.radians(angle_deg), rate_deg_s
        self.feedback: RudderFeedback | None = None
        self.cmd = self.angle
        self.commands = 0
        self._last = clock.now()

    def command(self, angle_rad: float) -> None:
        self.cmd = angle_rad
        self.commands += 1

    def service(self, now_s: float) -> None:
        if self.rate is None:
            return                                   # a silent servo
        step = math.radians(self.rate) * (now_s - self._last)
        self.angle += max(-step, min(step, self.cmd - self.angle))
        self._last = now_s
        self.feedback = RudderFeedback(self.angle, now_s)


def test_amidships_waits_for_the_servo_to_get_there():
    clock = ManualClock(10.0)
    servo = ModelServo(clock, -35.0, 5.0)
    ok, took = amidships_until_confirmed(servo, clock, amidships_timeout_s(LIM))
    assert ok and took == pytest.approx((35.0 - 1.0) / 5.0, abs=0.05)     # within 1 deg of 0
    assert servo.commands > 300 and servo.cmd == 0.0


def test_amidships_gives_up_after_the_bound_without_a_status():
    clock = ManualClock(10.0)
    ok, took = amidships_until_confirmed(ModelServo(clock, 20.0, None), clock, amidships_timeout_s(LIM))
    assert not ok and took == pytest.approx(35.0 / 5.0 + AMIDSHIPS_MARGIN_S, abs=0.05)


def test_crashes_are_counted_across_starts(tmp_path):
    assert previous_crashes(tmp_path) == 0
    assert record_crash(tmp_path, "RuntimeError: one", 1.0) == 1
    assert record_crash(tmp_path, "RuntimeError: two", 2.0) == 2
    assert previous_crashes(tmp_path) == 2
    (tmp_path / "crashes.json").write_text("{not json")
    assert previous_crashes(tmp_path) == 0 and record_crash(tmp_path, "x", 3.0) == 1


class App:
    def __init__(self, clock, servo, state_dir, fail: bool) -> None:
        self.wall, self.servo, self.fail = clock, servo, fail
        self.cfg = type("Cfg", (), {"state_dir": str(state_dir)})()
        self.shut = 0

    def loop(self) -> None:
        if self.fail:
            raise ZeroDivisionError("a bug")

    def shutdown(self) -> None:
        self.shut += 1


@pytest.mark.parametrize("fail, code", [(False, 0), (True, EXIT_CRASH)])
def test_run_guarded_exit_status_and_shutdown(tmp_path, fail, code):
    clock = ManualClock()
    app = App(clock, ModelServo(clock, 30.0, 5.0), tmp_path, fail)
    assert run_guarded(app, LIM) == code
    assert app.shut == 1 and previous_crashes(tmp_path) == int(fail)
    if fail:
        assert abs(app.servo.angle) <= math.radians(1.0)


def test_notifier_sends_ready_and_rate_limited_keep_alives(tmp_path):
    path = str(tmp_path / "notify")
    rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    rx.bind(path)
    rx.settimeout(1.0)
    clock = ManualClock()
    n = Notifier(path, clock, period_s=1.0)
    try:
        n.notify("READY=1")
        for _ in range(25):                          # 2.5 s of control steps at 10 Hz
            n.keep_alive()
            clock.advance(0.1)
        got = [rx.recv(64) for _ in range(4)]
        assert got == [b"READY=1", b"WATCHDOG=1", b"WATCHDOG=1", b"WATCHDOG=1"]
        rx.settimeout(0.05)
        with pytest.raises(socket.timeout):
            rx.recv(64)
    finally:
        n.close()
        rx.close()


def test_notifier_off_and_unreachable_never_raise(tmp_path):
    clock = ManualClock()
    Notifier(None, clock).keep_alive()
    n = Notifier(str(tmp_path / "nobody-listens"), clock)
    n.notify("READY=1")
    n.keep_alive()
    assert n.errors == 2 and n.sent == 0
    n.close()
