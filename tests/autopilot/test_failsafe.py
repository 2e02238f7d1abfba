"""The failsafes (autopilot/failsafe.py) in the control part app.py wires (build_control).

The real modes, PathController and ModeManager, stepped through the real ControlTask on a
ManualClock; the nav source and the rudder link are small stand-ins whose answers the test
sets (the real links over real sockets and CAN: tests/integration/test_failsafes.py).
"""
from __future__ import annotations

import dataclasses
import math

import pytest

from autopilot.app import build_control
from autopilot.clock import ManualClock
from autopilot.config import AutopilotConfig, config_from_mapping
from autopilot.configio import ConfigError
from autopilot.failsafe import LATE_FACTOR, OVERRUN_HOLD_S, FailsafeConfig
from autopilot.geo import LocalFrame
from autopilot.links.can_servo import CanServoFault
from autopilot.mission import MissionItem, MissionStore
from autopilot.modes.base import AUTO, GUIDED, HOLD, MANUAL, RTL
from autopilot.params import PARAM_TABLE, ParamStore, param_table
from autopilot.types import NavState

ORIGIN = (59.9, 10.7)
FRAME = LocalFrame(*ORIGIN)
DT = 0.1                      # controller.sample_s default
FS_TEXTS = ("Failsafe", "No position", "Nav back", "GCS", "Servo", "Control overrun")


def waypoint(north_m: float, east_m: float) -> MissionItem:
    lat, lon = FRAME.to_geodetic(north_m, east_m)
    return MissionItem(16, 3, 0.0, 20.0, 0.0, math.nan, int(round(lat * 1e7)), int(round(lon * 1e7)), 0.0, 1)


class Nav:
    """The nav source's answer, set by the test (None = position or heading lost)."""

    def __init__(self) -> None:
        self.state: NavState | None = NavState(0.0, 0.0, 0.0, heading_rad=0.3, sog_mps=5.0, cog_rad=0.3,
                                               yaw_rate_rad_s=0.0)

    def latest(self, now_s: float) -> NavState | None:
        return None if self.state is None else dataclasses.replace(self.state, stamp_s=now_s)


class Servo:
    """The rudder link: records demands, reports the faults the test sets."""

    def __init__(self) -> None:
        self.faults: frozenset[CanServoFault] = frozenset()
        self.sent: list[float] = []

    def command(self, angle_rad: float) -> None:
        self.sent.append(angle_rad)


class Rig:
    def __init__(self, gcs_silence: bool = True, **failsafe) -> None:
        failsafe.setdefault("timeout_s", 0.0)              # servo faults act at once (FS_TIMEOUT: its own test)
        self.cfg = dataclasses.replace(AutopilotConfig(), failsafe=FailsafeConfig(**failsafe))
        self.clock = ManualClock(100.0)
        self.nav, self.servo = Nav(), Servo()
        self.mission = MissionStore(None)
        self.mission.replace((waypoint(0, 0), waypoint(2000, 0), waypoint(2000, 2000)))
        self.mission.set_home(*FRAME.to_geodetic(0.0, -500.0), 0.0)
        self.part = build_control(self.cfg, self.mission, self.nav, self.servo, self.clock)
        self.part.ctx.frame = FRAME
        self.fs, self.mgr, self.task = self.part.failsafes, self.part.manager, self.part.task
        self.silence_s: float | None = None
        if gcs_silence:
            self.fs.gcs_silence_s = lambda: self.silence_s

    def step(self, n: int = 1, dt: float = DT) -> float:
        for _ in range(n):
            self.clock.advance(dt)
            if self.silence_s is not None:
                self.silence_s += dt
            out = self.task.step()
        return out

    def start(self, mode: int = AUTO) -> None:
        nav = self.nav.latest(self.clock.now())
        assert self.mgr.set_mode(mode, nav, reason="gcs") == (True, "")
        assert self.mgr.arm(nav) == (True, "")
        self.step(20)
        self.texts()

    def texts(self) -> list[str]:
        """The failsafes' STATUSTEXTs queued since the last call (the modes' own are left out)."""
        return [p[1] for kind, p in self.mgr.drain_events() if kind == "text" and p[1].startswith(FS_TEXTS)]


# -- nav loss -------------------------------------------------------------------------------------

@pytest.mark.parametrize("mode", [AUTO, GUIDED, RTL])
def test_nav_loss_in_a_position_mode_holds_amidships(mode):
    r = Rig()
    r.start(mode)
    r.part.rudder.feedback_rad = math.radians(12.0)      # the rudder stands over when nav goes
    r.nav.state = None
    cmd = r.step()
    assert (r.mgr.mode.number, r.mgr.mode_reason) == (HOLD, "failsafe")
    assert cmd == 0.0 and r.servo.sent[-1] == 0.0
    name = r.mgr.table[mode].name
    assert r.texts() == [f"Failsafe: no position, {name} -> HOLD"]
    assert not r.fs.health().nav_ok
    assert (r.fs.stats.nav_losses, r.fs.stats.nav_holds) == (1, 1)
    r.step(50)                                           # still lost: no repeat
    assert r.texts() == [] and r.fs.stats.nav_holds == 1


def test_nav_loss_can_hold_the_rudder_where_it_stands():
    r = Rig(nav_rudder="hold")
    r.start()
    r.part.rudder.feedback_rad = math.radians(12.0)
    r.nav.state = None
    assert r.step() == pytest.approx(math.radians(12.0))
    assert r.step(30) == pytest.approx(math.radians(12.0))   # kept, also after a re-seed
    nav = None
    assert r.mgr.set_mode(HOLD, nav, reason="gcs")[0]       # a chosen HOLD is amidships again
    assert r.step() == 0.0


def test_after_nav_loss_auto_resumes_only_when_asked_by_default():
    r = Rig()
    r.start()
    r.nav.state = None
    r.step(10)
    r.texts()
    r.nav.state = dataclasses.replace(r.nav.state or Nav().state, north_m=50.0)
    r.step(100)                                          # 10 s of good position
    assert r.mgr.mode.number == HOLD
    assert r.texts() == ["Nav back: HOLD, set a mode to resume"]
    assert r.fs.health().nav_ok
    assert r.mgr.set_mode(AUTO, r.nav.latest(r.clock.now()), reason="gcs")[0]
    r.step(5)
    assert r.mgr.mode.number == AUTO


def test_automatic_resume_waits_for_the_delay_and_restarts_from_the_present_position():
    r = Rig(nav_resume="automatic", nav_resume_delay_s=3.0)
    r.start()
    r.nav.state = None
    r.step(10)
    back = Nav().state
    r.nav.state = back
    r.step(20)                                           # 2 s back: not yet
    assert r.mgr.mode.number == HOLD
    r.nav.state = None                                   # lost again: the wait starts over
    r.step(5)
    r.nav.state = back
    r.step(29)                                           # 2.8 s since it came back
    assert r.mgr.mode.number == HOLD
    r.step(3)                                            # 3.1 s
    assert (r.mgr.mode.number, r.fs.stats.nav_resumes) == (AUTO, 1)
    assert r.texts()[-1] == "Nav back: resuming AUTO"
    assert r.part.controller.path.waypoints[0].north_m == pytest.approx(back.north_m)


def test_automatic_resume_leaves_a_mode_the_gcs_chose_alone():
    r = Rig(nav_resume="automatic", nav_resume_delay_s=0.0)
    r.start()
    r.nav.state = None
    r.step(5)
    assert r.mgr.set_mode(MANUAL, None, reason="gcs")[0]
    r.nav.state = Nav().state
    r.step(20)
    assert r.mgr.mode.number == MANUAL and r.fs.stats.nav_resumes == 0


@pytest.mark.parametrize("mode, armed", [(HOLD, True), (MANUAL, True), (AUTO, False)])
def test_nav_loss_outside_an_armed_position_mode_does_nothing(mode, armed):
    r = Rig()
    nav = r.nav.latest(r.clock.now())
    assert r.mgr.set_mode(mode, nav, reason="gcs")[0]
    if armed:
        assert r.mgr.arm(nav)[0]
    r.nav.state = None
    r.step(20)
    assert r.mgr.mode.number == mode and r.fs.stats.nav_losses == 0
    assert r.fs.health().nav_ok and r.texts() == []


def test_nav_action_report_keeps_the_mode_with_the_rudder_amidships():
    r = Rig(nav_action="report")
    r.start()
    r.nav.state = None
    assert r.step() == 0.0
    assert r.mgr.mode.number == AUTO
    assert r.texts()[0] == "No position in AUTO: report only"
    r.nav.state = Nav().state
    r.step()
    assert r.mgr.mode.number == AUTO and "Nav back" in r.texts()


# -- servo faults ---------------------------------------------------------------------------------

def test_a_servo_fault_in_auto_alarms_holds_and_the_controller_stops_integrating():
    r = Rig()
    r.start()
    r.servo.faults = frozenset({CanServoFault.TRACKING_ERROR})
    r.step()
    assert r.mgr.mode.number == HOLD and r.servo.sent[-1] == 0.0
    assert r.texts() == ["Failsafe: servo, AUTO -> HOLD"]      # ("Servo fault: ..." is app.watch's)
    est = r.part.controller.heading.observer.estimate
    r.part.rudder.feedback_rad = math.radians(30.0)      # a rudder that no longer follows
    r.step(50)
    assert r.part.controller.heading.observer.estimate == est     # nothing integrated
    assert not r.fs.health().servo_ok
    # AUTO asked for while the servo is still faulty is left again at the next step
    assert r.mgr.set_mode(AUTO, r.nav.latest(r.clock.now()), reason="gcs")[0]
    r.step()
    assert r.mgr.mode.number == HOLD and r.fs.stats.servo_holds == 2
    r.servo.faults = frozenset()
    r.step()
    assert r.texts()[-1] == "Servo fault cleared" and r.mgr.mode.number == HOLD
    assert r.fs.health().servo_ok


def test_a_servo_fault_holds_only_once_it_lasted_fs_timeout():
    r = Rig(timeout_s=1.0)
    r.start()
    r.servo.faults = frozenset({CanServoFault.FEEDBACK_TIMEOUT})
    r.step(9)
    assert r.mgr.mode.number == AUTO
    r.servo.faults = frozenset()                                   # a blip: cleared within FS_TIMEOUT
    r.step()
    r.servo.faults = frozenset({CanServoFault.FEEDBACK_TIMEOUT})
    r.step(9)                                                      # 0.8 s since it came back
    assert r.mgr.mode.number == AUTO                               # the wait started over
    r.step(3)                                                      # 1.1 s
    assert r.mgr.mode.number == HOLD
    assert FailsafeConfig().timeout_s == 1.5                      # ArduPilot Rover's default


def test_fs_timeout_runs_on_the_link_clock_when_there_is_one():
    """In SITL the control clock runs 12x real time; the servo's faults are judged in real time."""
    r = Rig(timeout_s=1.0)
    link = ManualClock(0.0)
    r.fs.link_now_s = link.now
    r.start()
    r.servo.faults = frozenset({CanServoFault.SERVO_OFFLINE})
    for _ in range(30):                  # 3 s of control time, 0.25 s of link time
        link.advance(DT / 12)
        r.step()
    assert r.mgr.mode.number == AUTO
    for _ in range(14):                  # then 0.82 s of link time: 1.07 s in all
        link.advance(DT / 12 * 7)
        r.step()
    assert r.mgr.mode.number == HOLD


def test_a_servo_fault_in_manual_leaves_the_pilot_in_control():
    r = Rig()
    r.start(MANUAL)
    r.servo.faults = frozenset({CanServoFault.FEEDBACK_TIMEOUT, CanServoFault.SERVO_OFFLINE})
    r.step(20)
    assert r.mgr.mode.number == MANUAL and r.texts() == [] and not r.fs.health().servo_ok


@pytest.mark.parametrize("fault", [CanServoFault.BUS_ERROR, CanServoFault.SERVO_UNHEALTHY])
def test_a_bus_error_or_the_servos_own_warning_is_reported_but_does_not_hold(fault):
    r = Rig()
    r.start()
    r.servo.faults = frozenset({fault})
    r.step(50)
    assert r.mgr.mode.number == AUTO and r.fs.health().servo_ok and r.texts() == []


# -- GCS loss ----------------------------------------------------------------------------------

def test_gcs_loss_continues_by_default():
    r = Rig()
    r.start()
    r.silence_s = 0.0
    r.step(100)                                          # 10 s without a heartbeat
    assert r.mgr.mode.number == AUTO
    assert r.texts() == ["GCS lost: continuing"] and not r.fs.health().gcs_ok
    r.silence_s = 0.0
    r.step()
    assert r.texts() == ["GCS Failsafe Cleared"] and r.fs.health().gcs_ok


@pytest.mark.parametrize("action, expected", [("hold", HOLD), ("rtl", RTL), ("none", AUTO)])
def test_gcs_loss_acts_after_the_timeout(action, expected):
    r = Rig(gcs_enable="enabled", gcs_timeout_s=5.0, action=action)
    r.start()
    r.silence_s = 0.0
    r.step(49)                                           # 4.9 s: not yet
    assert r.mgr.mode.number == AUTO
    r.step(2)
    assert r.mgr.mode.number == expected
    assert r.mgr.mode_reason == ("failsafe" if action != "none" else "gcs")
    r.step(50)
    assert r.fs.stats.gcs_losses == 1 and r.fs.stats.gcs_actions == (0 if action == "none" else 1)


def test_gcs_loss_rtl_without_home_holds():
    r = Rig(gcs_enable="enabled", action="rtl")
    r.mission.home = None
    r.start()
    r.silence_s = 0.0
    r.step(60)
    assert r.mgr.mode.number == HOLD
    assert r.texts()[-1] == "Failsafe trigger: GCS, AUTO -> HOLD"


@pytest.mark.parametrize("mode, expected", [(AUTO, AUTO), (GUIDED, HOLD)])
def test_continue_auto_acts_everywhere_but_in_auto(mode, expected):
    r = Rig(gcs_enable="continue_auto")
    r.start(mode)
    r.silence_s = 0.0
    r.step(60)
    assert r.mgr.mode.number == expected


@pytest.mark.parametrize("mode", [MANUAL, HOLD, RTL])
def test_gcs_failsafe_does_not_act_in_manual_hold_or_rtl(mode):
    r = Rig(gcs_enable="enabled")
    r.start(mode)
    r.silence_s = 0.0
    r.step(60)
    assert r.mgr.mode.number == mode and r.fs.stats.gcs_actions == 0


def test_no_gcs_ever_heard_is_no_gcs_loss():
    r = Rig(gcs_enable="enabled")
    r.start()
    r.step(100)                                          # silence_s stays None
    assert r.mgr.mode.number == AUTO and r.fs.stats.gcs_losses == 0 and r.fs.health().gcs_ok


# -- overrun ---------------------------------------------------------------------------------------

def test_control_overruns_are_counted_reported_and_shown_for_a_while():
    r = Rig()
    r.start()
    r.step(1, dt=LATE_FACTOR * DT * 0.99)                # late but within the tolerance
    assert r.fs.stats.overruns == 0
    r.step(1, dt=0.5)
    assert r.fs.stats.overruns == 1 and not r.fs.health().timing_ok
    assert r.texts() == ["Control overrun 500 ms, 1 total"]
    r.step(1, dt=0.3)                                    # within 10 s: counted, not texted again
    assert r.fs.stats.overruns == 2 and r.texts() == []
    r.step(int(OVERRUN_HOLD_S / DT) + 1)
    assert r.fs.health().timing_ok and r.fs.health().overruns == 2
    r.step(1, dt=0.3)                                    # 5.4 s after the last: a new episode, said
    assert r.texts() == ["Control overrun 300 ms, 3 total"]
    for _ in range(5):                                   # a run of them, 2.2 s apart
        r.step(19)
        r.step(1, dt=0.3)
    assert r.texts() == ["Control overrun 300 ms, 8 total"]     # doubled (>= 6) and 11 s on
    for _ in range(5):
        r.step(19)
        r.step(1, dt=0.3)
    assert r.texts() == [] and r.fs.stats.overruns == 13        # 13 < 2 x 8
    assert r.fs.stats.max_step_gap_s == pytest.approx(0.5)


# -- parameters and configuration --------------------------------------------------------------

@pytest.mark.parametrize("name, value, path, expected", [
    ("FS_GCS_ENABLE", 1, "gcs_enable", "enabled"), ("FS_GCS_ENABLE", 2, "gcs_enable", "continue_auto"),
    ("FS_ACTION", 1, "action", "rtl"), ("FS_ACTION", 0, "action", "none"),
    ("FS_EKF_ACTION", 2, "nav_action", "report"), ("FS_NAV_RUDDER", 1, "nav_rudder", "hold"),
    ("FS_NAV_RESUME", 1, "nav_resume", "automatic"), ("FS_GCS_TIMEOUT", 12.5, "gcs_timeout_s", 12.5),
    ("FS_TIMEOUT", 2.5, "timeout_s", 2.5),
])
def test_failsafe_parameters_set_their_field_by_arduPilot_number(name, value, path, expected):
    store = ParamStore(AutopilotConfig())
    index, ok = store.set(name, value, persist=False)
    assert ok and getattr(store.config.failsafe, path) == expected
    assert store.value(index) == value


@pytest.mark.parametrize("name, value", [("FS_GCS_ENABLE", 3), ("FS_ACTION", 1.5), ("FS_ACTION", -1),
                                         ("FS_GCS_TIMEOUT", 0.0), ("FS_NAV_RES_S", -1.0)])
def test_failsafe_parameters_refuse_values_outside_their_choices(name, value):
    store = ParamStore(AutopilotConfig())
    before = store.config
    assert store.set(name, value, persist=False)[1] is False
    assert store.config == before


def test_fs_servo_tmo_is_the_can_feedback_timeout_and_fs_nav_timeout_follows_the_source():
    store = ParamStore(AutopilotConfig())
    assert store.set("FS_SERVO_TMO", 0.8, persist=False)[1]
    assert store.config.can_servo.feedback_timeout_s == 0.8
    nmea = config_from_mapping({"nav": {"source": "nmea", "url": "udpin:127.0.0.1:10110"}})
    store = ParamStore(nmea, specs=param_table("nmea"))
    assert store.set("FS_NAV_TIMEOUT", 4.0, persist=False)[1]
    assert store.config.nav.nmea.position_max_age_s == 4.0
    assert [s.name for s in param_table("mavlink")] == [s.name for s in PARAM_TABLE]


@pytest.mark.parametrize("section, message", [
    ({"servo_timeout_s": 1.0}, "can_servo.feedback_timeout_s"),
    ({"gcs_enable": True}, "write gcs_enable: enabled"),
    ({"action": "land"}, "not one of"),
])
def test_removed_or_changed_failsafe_keys_say_what_to_write(section, message):
    with pytest.raises(ConfigError, match=message):
        config_from_mapping({"failsafe": section}, "boat.yaml")
