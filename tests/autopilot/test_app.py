"""The loop of autopilot/app.py, driven by a ManualClock: the rate table's schedule and the
control step's fault handling (gap re-seed, fault -> HOLD, non-finite demand -> amidships).

The control part is the one app.py wires (`build_control`): the real PathController, mode
table, ModeManager, RudderView and ControlTask; position from the real MAVLink nav source
over loopback UDP (pymavlink on both ends); the rudder through the real DroneCAN adapter and
the simulated servo node on a python-can `virtual` bus. Where a test needs the controller to
fail, it wraps the real controller's `update` (the real one cannot produce a non-finite
demand: its rudder shaper maps NaN to the midpoint), so the fault enters exactly where a
bug in a mode or controller would.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
import select

import pytest

from autopilot.app import build_control, rate_table
from autopilot.clock import ManualClock, SimFollowerClock
from autopilot.config import AutopilotConfig
from autopilot.geo import LocalFrame
from autopilot.links.can_bus import CanBusConfig, open_bus
from autopilot import dronecan_wire as wire
from autopilot.links.can_servo import CanServoAdapter, CanServoFault
from autopilot.links.mavlink_nav import MavlinkNavConfig, MavlinkNavSource
from autopilot.mavlink_wire import mavutil
from autopilot.mission import MissionStore
from autopilot.modes.base import HOLD, RTL, SEV_CRITICAL
from autopilot.tasks import MAX_CONTROL_GAP_S, Scheduler, Task
from autopilot.types import NavState
from sim_bridge.can_servo_node import CanServoNode, CanServoNodeConfig
from sim_bridge.mavlink_out import NAV_COMPID, NAV_SYSID, nav_messages

ORIGIN = (59.9, 10.7)
HOME_EAST_M = 3000.0          # home abeam to starboard: RTL demands a hard starboard turn
_channels = itertools.count()


class Rig:
    """The control part of the app, stepped like the loop does: read links, CAN, control."""

    def __init__(self, channel: str) -> None:
        self.channel = channel
        self.cfg = AutopilotConfig()
        self.clock = ManualClock(100.0)
        self.frame = LocalFrame(*ORIGIN)
        self.rx = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=220)
        port = self.rx.port.getsockname()[1]
        self.tx = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=NAV_SYSID,
                                             source_component=NAV_COMPID)
        self.nav = MavlinkNavSource(MavlinkNavConfig(origin_lat_deg=ORIGIN[0], origin_lon_deg=ORIGIN[1]),
                                    self.clock, own_sysid=1, conn=self.rx)
        limits = self.cfg.controller.rudder
        self.servo = CanServoAdapter(open_bus(CanBusConfig(interface="virtual", channel=channel)),
                                     self.cfg.can_servo, limits, self.clock)
        self.node = CanServoNode(open_bus(CanBusConfig(interface="virtual", channel=channel)),
                                 CanServoNodeConfig(), limits)
        self.mission = MissionStore(None)
        self.part = build_control(self.cfg, self.mission, self.nav, self.servo, self.clock)
        self.ship = NavState(0.0, 0.0, 0.0, heading_rad=0.0, sog_mps=5.0, cog_rad=0.0, yaw_rate_rad_s=0.0)
        self.last_dt = 0.0

    def send_nav(self) -> None:
        """One position + attitude sample at the present time; returns once it is read."""
        accepted = self.nav.stats.accepted
        sample = dataclasses.replace(self.ship, stamp_s=self.clock.now())
        for msg in nav_messages(sample, self.frame):
            self.tx.mav.send(msg)
        while self.nav.stats.accepted == accepted:
            assert select.select([self.rx.port], [], [], 2.0)[0], "nav datagram lost on loopback"
            self.nav.service()
        self.part.ctx.frame = self.nav.frame              # as the app's read_nav does

    def tick(self, dt: float = 0.1) -> float:
        """Advance the clock, then one pass of the app's tasks; returns the demand sent [rad]."""
        self.clock.advance(dt)
        now = self.clock.now()
        self.send_nav()
        self.node.service(now, dt)
        self.servo.service(now)
        self.part.rudder.observe(self.servo.control_feedback, healthy=not self.servo.faults)
        return self.part.task.step()

    def start_rtl(self) -> None:
        """Armed in RTL towards a home 3 km to starboard, rudder swinging over."""
        self.tick()
        home = self.frame.to_geodetic(0.0, HOME_EAST_M)
        self.mission.set_home(home[0], home[1], 0.0)
        nav = self.nav.latest(self.clock.now())
        assert self.part.manager.set_mode(RTL, nav) == (True, "")
        assert self.part.manager.arm(nav) == (True, "")
        for _ in range(30):
            self.tick()

    def close(self) -> None:
        self.servo.close()
        self.node.close()
        self.rx.close()
        self.tx.close()


@pytest.fixture
def rig():
    r = Rig(f"test-app-{next(_channels)}")
    yield r
    r.close()


# -- the rate table's schedule ------------------------------------------------------------------

def _counting_tasks(cfg: AutopilotConfig, clocks: dict[str, object]) -> tuple[list[Task], dict[str, int]]:
    counts = {name: 0 for name, _ in rate_table(cfg)}

    def counter(name: str):
        def run() -> None:
            counts[name] += 1
        return run

    return [Task(name, hz, clocks[name], counter(name)) for name, hz in rate_table(cfg)], counts


def test_every_task_runs_at_its_rate_on_one_clock():
    cfg = AutopilotConfig()
    clock = ManualClock(50.0)
    tasks, counts = _counting_tasks(cfg, {name: clock for name, _ in rate_table(cfg)})
    sched = Scheduler(tasks, idle_clock=clock)
    while clock.now() < 60.0:
        sched.run_due()
        sched.idle()                      # a ManualClock "sleeps" by moving to the next due time
    rates = dict(rate_table(cfg))
    for name, hz in rates.items():
        assert counts[name] == pytest.approx(10.0 * hz, abs=1), name
    assert rates["control"] == pytest.approx(1.0 / cfg.controller.sample_s)


def test_a_stalled_loop_runs_each_task_once_then_keeps_its_phase():
    cfg = AutopilotConfig()
    clock = ManualClock()
    tasks, counts = _counting_tasks(cfg, {name: clock for name, _ in rate_table(cfg)})
    sched = Scheduler(tasks, idle_clock=clock)
    sched.run_due()
    clock.advance(3.05)                   # the process was paused for 3.05 s
    assert sched.run_due() == 5           # once each: no burst of the 305 missed can_servo periods
    assert sched.run_due() == 0           # and not again at the same instant
    assert counts == {"nav": 2, "gcs": 2, "can_servo": 2, "control": 2, "watch": 2}
    assert sched.next_due_s["control"] == pytest.approx(3.1)      # on the old 10 Hz grid


def test_the_control_task_follows_its_own_clock():
    """SITL: control runs on simulator time, which moves only when frames arrive."""
    cfg = AutopilotConfig()
    wall, sim = ManualClock(), SimFollowerClock()
    tasks, counts = _counting_tasks(cfg, {"nav": wall, "gcs": wall, "can_servo": wall, "control": sim,
                                          "watch": wall})
    sched = Scheduler(tasks, idle_clock=wall)
    for frame in range(100):              # 1 s of wall time at 4x: a 40 ms frame per 10 ms
        sim.observe(0.04 * frame)
        while wall.now() < 0.01 * (frame + 1):
            sched.run_due()
            sched.idle()
    assert counts["can_servo"] == pytest.approx(100, abs=1)
    assert counts["control"] == pytest.approx(sim.now() / cfg.controller.sample_s, abs=1)


# -- the control step ---------------------------------------------------------------------------

def test_a_long_gap_reseeds_the_mode_at_the_applied_rudder(rig):
    rig.start_rtl()
    task, controller = rig.part.task, rig.part.controller
    lim = rig.cfg.controller.rudder
    assert abs(rig.part.rudder.command_rad) > math.radians(5.0)  # well into the turn (either way)
    rig.tick(0.9 * MAX_CONTROL_GAP_S)                          # a short stall: no re-seed
    assert task.stats.gaps == 0
    # the process stops for 5 s; meanwhile the boat has turned (heading and rate change)
    rig.ship = dataclasses.replace(rig.ship, heading_rad=0.4, cog_rad=0.4, yaw_rate_rad_s=0.01)
    rig.clock.advance(5.0)
    cmd = rig.tick()
    assert task.stats.gaps == 1 and rig.part.manager.mode.number == RTL
    assert task.stats.max_dt_s == pytest.approx(5.1)
    est, gains = controller.heading.observer.estimate, controller.heading.observer.gains
    applied = rig.part.rudder.feedback_rad                     # what the step saw
    assert applied is not None and abs(applied) > math.radians(5.0)
    assert est.heading_rad == pytest.approx(0.4, abs=1e-6)     # seeded from the measurement
    assert est.yaw_rate_rad_s == pytest.approx(0.01, abs=1e-6)
    # f_hat at the steady state of the Nomoto model with the rudder applied now (eso.py)
    f0 = 0.01 / gains.time_constant_s - gains.b0_per_s2 * applied
    assert est.disturbance_rad_s2 == pytest.approx(f0, rel=1e-6)
    assert cmd == pytest.approx(applied, abs=1e-12)            # no kick: dt = 0 after the seed
    cmd2 = rig.tick()                                          # then the normal rate limit
    assert abs(cmd2 - cmd) <= lim.rate_max_rad_s * 0.1 + 1e-9


def test_a_position_outage_longer_than_the_limit_reseeds_when_it_ends(rig):
    # the nav failsafe would leave RTL for HOLD (tests/autopilot/test_failsafe.py); report-only
    # keeps RTL, so this is the control step's own re-seed at the end of the outage
    rig.part.failsafes.cfg = dataclasses.replace(rig.part.failsafes.cfg, nav_action="report")
    rig.start_rtl()
    task = rig.part.task
    for _ in range(40):                                       # 4 s of loop without position
        rig.clock.advance(0.1)
        task.step()
        if rig.nav.latest(rig.clock.now()) is None:           # stale: RTL steers amidships
            assert rig.part.rudder.command_rad == 0.0
    assert rig.nav.stats.stale_events == 1 and task.stats.gaps == 0
    rig.tick()                                                # position back
    assert task.stats.gaps == 1
    assert rig.part.controller.heading.observer.estimate.heading_rad == pytest.approx(0.0, abs=1e-6)


def test_a_control_fault_goes_to_hold_and_amidships(rig):
    rig.start_rtl()
    controller = rig.part.controller
    assert abs(rig.part.rudder.command_rad) > math.radians(5.0)   # turning (either way)

    def broken(*args, **kw):
        raise ZeroDivisionError("injected controller bug")

    controller.update = broken
    cmd = rig.tick()
    task, manager = rig.part.task, rig.part.manager
    assert task.stats.faults == 1 and manager.mode.number == HOLD and manager.armed
    assert cmd == 0.0 and rig.servo.commanded_rad == 0.0
    texts = [e[1] for e in rig.part.ctx.events if e[0] == "text"]
    assert (SEV_CRITICAL, "RTL: control fault, HOLD") in texts
    for _ in range(100):                                      # HOLD keeps the rudder amidships
        assert rig.tick() == 0.0
    assert task.stats.faults == 1
    assert abs(rig.node.angle_rad) < 1e-9                     # the servo went back amidships


@pytest.mark.parametrize("bad_rad, expected, counted", [
    (math.nan, "amidships", 1),
    (math.inf, "amidships", 1),
    (-math.inf, "amidships", 1),
    (2.0, "limit", 0),                                         # finite: clamped to the limit
    (-2.0, "-limit", 0),
])
def test_a_bad_controller_output_is_clamped_and_counted(rig, bad_rad, expected, counted):
    rig.start_rtl()
    controller = rig.part.controller
    real_update = controller.update
    lim = rig.cfg.controller.rudder.angle_max_rad
    sent_rad = {"amidships": 0.0, "limit": lim, "-limit": -lim}[expected]

    def corrupt(*args, **kw):
        return dataclasses.replace(real_update(*args, **kw), rudder_cmd_rad=bad_rad)

    controller.update = corrupt
    cmd = rig.tick()
    assert cmd == pytest.approx(sent_rad) and rig.part.rudder.command_rad == pytest.approx(sent_rad)
    assert rig.part.task.stats.nonfinite == counted
    assert rig.part.task.stats.faults == 0 and rig.part.manager.mode.number == RTL
    rig.servo.service(rig.clock.now())
    assert rig.servo.stats.commands_nonfinite == 0            # nothing non-finite reached the link
    assert rig.servo.commanded_rad == pytest.approx(sent_rad)


def test_a_forged_servo_status_does_not_reach_the_heading_observer(rig):
    # issue 9, defect 4: Status 65504 rad from the servo's node id drove r_hat from -0.6 to
    # 7,002 deg/s, still over 3,000 deg/s 43 s after the forgery stopped; rudder pinned, no fault
    rig.start_rtl()
    r_before = abs(rig.part.ctx.last_output.r_hat_rad_s)
    forger = open_bus(CanBusConfig(interface="virtual", channel=rig.channel))   # anyone on the bus
    tids = wire.TransferIdCounter()
    r_hat, demands = [], []
    try:
        for _ in range(50):                                       # 5 s of forgeries at 10 Hz
            for f in wire.encode_transfer(wire.make_status(0, 65504.0), 20, tids.next("st"),
                                          wire.PRIORITY_MEDIUM):
                forger.send(f)
            demands.append(rig.tick())
            r_hat.append(rig.part.ctx.last_output.r_hat_rad_s)
    finally:
        forger.close()
    assert CanServoFault.FEEDBACK_IMPLAUSIBLE in rig.servo.faults
    assert rig.servo.stats.rx_status_implausible == 50
    assert max(abs(math.degrees(r)) for r in r_hat) < 2.0, max(r_hat)
    lim = rig.cfg.controller.rudder.angle_max_rad
    assert all(abs(d) <= lim for d in demands)
    for _ in range(30):                                           # 3 s after the forgery stopped
        rig.tick()
    assert not {CanServoFault.FEEDBACK_IMPLAUSIBLE} & rig.servo.faults
    assert abs(rig.part.ctx.last_output.r_hat_rad_s) < r_before + math.radians(1.0)
