"""The Scheduler's waiting (autopilot/tasks.py): input on a descriptor wakes the loop before
its deadline, timers fire without input, an input without a descriptor is polled, and in
SITL a nav frame over real loopback UDP gets its control step in the pass it wakes.

Waits on the real clock are short and bounded generously (the host is shared): each test
asserts what woke the loop (the scheduler's counters) and a wall-time bound far from the
other outcome (a 2 s timeout against a wake-up in milliseconds).
"""
from __future__ import annotations

import dataclasses
import select
import socket
import threading
import time

import pytest

from autopilot.app import rate_table
from autopilot.clock import ManualClock, MonotonicClock, SimFollowerClock
from autopilot.config import AutopilotConfig
from autopilot.geo import LocalFrame
from autopilot.links.mavlink_nav import MavlinkNavConfig, MavlinkNavSource
from autopilot.mavlink_wire import mavutil
from autopilot.tasks import POLL_S, Scheduler, Task
from autopilot.types import NavState
from sim_bridge.mavlink_out import NAV_COMPID, NAV_SYSID, nav_messages


@pytest.fixture
def udp_pair():
    """A bound receiving socket and a sender aimed at it (loopback)."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.connect(rx.getsockname())
    yield rx, tx
    rx.close()
    tx.close()


def _reader(sock: socket.socket, got: list[bytes]):
    def run() -> None:
        while True:
            try:
                got.append(sock.recv(2048))
            except BlockingIOError:
                return
    return run


def test_a_datagram_wakes_the_loop_before_the_timeout(udp_pair):
    rx, tx = udp_pair
    clock = MonotonicClock()
    got: list[bytes] = []
    task = Task("input", 0.5, clock, _reader(rx, got), wake_fds=lambda: [rx.fileno()])
    sched = Scheduler([task], idle_clock=clock)
    assert sched.run_due() == 1                       # its first period, at once
    threading.Timer(0.05, tx.send, args=(b"frame",)).start()
    t0 = time.monotonic()
    sched.idle()                                      # next period in 2 s: only input can end this early
    waited = time.monotonic() - t0
    assert sched.run_due() == 1
    assert got == [b"frame"]
    assert sched.stats.woke_on_input == 1 and sched.stats.input_runs == 1
    assert 0.03 < waited < 1.0, waited
    assert sched.next_due_s["input"] == pytest.approx(t0 + 2.0, abs=0.1)   # rate schedule kept


def test_data_already_waiting_is_served_without_waiting(udp_pair):
    rx, tx = udp_pair
    clock = ManualClock(10.0)
    got: list[bytes] = []
    task = Task("input", 1.0, clock, _reader(rx, got), wake_fds=lambda: [rx.fileno()])
    sched = Scheduler([task], idle_clock=clock)
    sched.run_due()
    tx.send(b"a")
    assert select.select([rx], [], [], 2.0)[0]        # delivered on loopback
    sched.idle()                                      # a ManualClock polls the selector first
    assert clock.now() == 10.0                        # woken by input: time did not move to 11
    assert sched.run_due() == 1 and got == [b"a"]


def test_timers_fire_without_input(udp_pair):
    rx, _tx = udp_pair
    clock = ManualClock()
    counts = {"fast": 0, "slow": 0}

    def count(name):
        def run() -> None:
            counts[name] += 1
        return run

    sched = Scheduler([Task("fast", 20.0, clock, count("fast"), wake_fds=lambda: [rx.fileno()]),
                       Task("slow", 2.0, clock, count("slow"))], idle_clock=clock)
    while clock.now() < 5.0 - 1e-9:
        sched.run_due()
        sched.idle()
    assert counts == {"fast": 100, "slow": 10}
    assert sched.stats.woke_on_input == 0


def test_a_timer_on_the_real_clock_ends_the_wait(udp_pair):
    rx, _tx = udp_pair
    clock = MonotonicClock()
    runs = []
    sched = Scheduler([Task("t", 25.0, clock, lambda: runs.append(time.monotonic()),
                            wake_fds=lambda: [rx.fileno()])], idle_clock=clock)
    sched.run_due()
    t0 = time.monotonic()
    sched.idle()
    sched.run_due()
    assert len(runs) == 2 and sched.stats.woke_on_input == 0
    assert 0.03 <= runs[1] - t0 < 1.0                # its 40 ms period, not the 1 s idle limit


def test_an_input_without_a_descriptor_is_polled():
    clock = ManualClock()
    sched = Scheduler([Task("virtual", 1.0, clock, lambda: None, wake_fds=lambda: None)], idle_clock=clock)
    sched.run_due()
    sched.idle()
    assert clock.now() == pytest.approx(POLL_S)       # not the 1 s period
    assert sched.stats.polled == 1


def test_an_own_deadline_runs_the_task_without_moving_its_rate():
    clock = ManualClock()
    runs = []
    own = [0.25]
    sched = Scheduler([Task("tel", 1.0, clock, lambda: runs.append(clock.now()), next_due_s=lambda: own[0])],
                      idle_clock=clock)
    sched.run_due()                                   # t = 0: its period
    sched.idle()
    assert clock.now() == pytest.approx(0.25)         # woke at the own deadline
    sched.run_due()
    own[0] = 10.0                                     # (telemetry moves its deadline when it sends)
    sched.idle()
    sched.run_due()
    assert runs == pytest.approx([0.0, 0.25, 1.0])


def test_a_descriptor_reused_after_a_close_is_still_watched():
    """A TCP reconnect may give the new socket the old number (poll(2) asks each time;
    epoll would have dropped the old registration with the old socket)."""
    clock = MonotonicClock()
    box: dict[str, socket.socket] = {}

    def reopen() -> None:
        box["rx"] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        box["rx"].bind(("127.0.0.1", 0))
        box["rx"].setblocking(False)

    got: list[bytes] = []
    reopen()
    sched = Scheduler([Task("in", 0.5, clock, lambda: _reader(box["rx"], got)(),
                            wake_fds=lambda: [box["rx"].fileno()])], idle_clock=clock)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sched.run_due()
        for payload in (b"1", b"2"):
            if payload == b"2":
                old_fd = box["rx"].fileno()
                box["rx"].close()
                reopen()
                assert box["rx"].fileno() == old_fd   # the case this test is about
            tx.sendto(payload, box["rx"].getsockname())
            t0 = time.monotonic()
            sched.idle()
            sched.run_due()
            assert time.monotonic() - t0 < 1.0        # the period is 2 s: input woke it
        assert got == [b"1", b"2"] and sched.stats.woke_on_input == 2
    finally:
        tx.close()
        box["rx"].close()
        sched.close()


# -- SITL: a frame moves the control clock and gets its step at once --------------------------------

ORIGIN = (59.9, 10.7)


def test_a_nav_frame_wakes_the_loop_and_runs_the_control_step():
    cfg = AutopilotConfig()
    wall, sim = MonotonicClock(), SimFollowerClock()
    rx = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=220)
    tx = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rx.port.getsockname()[1]}",
                                    source_system=NAV_SYSID, source_component=NAV_COMPID)
    nav = MavlinkNavSource(MavlinkNavConfig(origin_lat_deg=ORIGIN[0], origin_lon_deg=ORIGIN[1]),
                           sim, sim.observe, own_sysid=1, conn=rx, wall_clock=wall)
    steps: list[tuple[float, float]] = []            # (control time, wall time) of each step
    work = {"nav": (nav.service, wall, nav.filenos), "gcs": (lambda: None, wall, None),
            "can_servo": (lambda: None, wall, None),
            "control": (lambda: steps.append((sim.now(), time.monotonic())), sim, None),
            "watch": (lambda: None, wall, None)}
    sched = Scheduler([Task(n, hz, work[n][1], work[n][0], wake_fds=work[n][2]) for n, hz in rate_table(cfg)],
                      idle_clock=wall)
    frame = LocalFrame(*ORIGIN)
    ship = NavState(0.0, 0.0, 0.0, heading_rad=0.0, sog_mps=5.0, cog_rad=0.0, yaw_rate_rad_s=0.0)
    sent: list[float] = []
    try:
        sched.run_due()
        for k in range(1, 21):                        # 2 s of ship time, a frame every 0.1 s
            for msg in nav_messages(dataclasses.replace(ship, stamp_s=0.1 * k), frame):
                tx.mav.send(msg)
            sent.append(time.monotonic())
            end = time.monotonic() + 2.0
            while len(steps) < k + 1 and time.monotonic() < end:
                sched.idle()                          # the wall timers are 10-100 Hz: input wakes it
                sched.run_due()
        assert [round(t, 3) for t, _w in steps] == [round(0.1 * k, 3) for k in range(0, 21)]
        delays = sorted(w - s for (_t, w), s in zip(steps[1:], sent))
        assert delays[len(delays) // 2] < 0.005, delays   # woken by the frame, not a 10 ms timer
        assert sched.stats.woke_on_input >= 20
    finally:
        rx.close()
        tx.close()
        sched.close()
