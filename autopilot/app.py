"""`autopilot --config FILE.yaml`: the one place that builds and wires the objects.

    nav source --NavState--> ModeManager (modes + PathController) --rudder--> CanServoAdapter
         ^                          ^   MissionStore, ParamStore
         |                          |
    simulator / GPS          MavlinkVehicle <--UDP/serial--> ground stations

Two clocks: the control clock (monotonic on the boat; in SITL the simulator time carried
in the nav messages, so a run may go faster than real time) times the control task and
stamps nav samples; a wall monotonic clock times the links (heartbeats, retries, stream
schedules, CAN), which peers judge in real time.

The loop's parts live in autopilot/tasks.py: a Scheduler runs the rate table below, each
task on its own clock, and waits on the wall clock and on the links' descriptors (a nav
frame, a ground station's message or a CAN frame wakes it at once; docs/architecture.md,
"The loop"); ControlTask is the control step with
its fault handling (gap re-seed, fault -> HOLD, non-finite demand -> amidships, counted)
and its one hook for the failsafes (autopilot/failsafe.py: nav, servo, GCS, overrun).

Shutdown on SIGINT/SIGTERM: rudder amidships first (sent on the bus), then close links.
An unexpected exception goes through the crash guard (autopilot/guard.py): logged and
counted, rudder amidships until the servo confirms it, then exit status 70.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from autopilot.clock import Clock, MonotonicClock, SimFollowerClock
from autopilot.config import AutopilotConfig, config_from_mapping
from autopilot.configio import ConfigError, load_yaml, parse_sets, replace_dotted
from autopilot.control.path_controller import PathController
from autopilot.control_log import ControlLog
from autopilot.failsafe import Failsafes, FaultSource
from autopilot.guard import Notifier, previous_crashes, run_guarded
from autopilot.links.can_bus import CanBusError, open_bus
from autopilot.links.can_servo import CanServoAdapter
from autopilot.links.mavlink_nav import MavlinkNavSource
from autopilot.links.mavlink import MavlinkVehicle
from autopilot.links.nav import NavSource
from autopilot.links.nmea import NmeaNavSource
from autopilot.mission import MissionStore
from autopilot.modes.auto import Auto
from autopilot.modes.base import SEV_CRITICAL, SEV_INFO, SEV_WARNING, Mode, ModeContext
from autopilot.modes.goto import Guided, Rtl
from autopilot.modes.manager import ModeManager
from autopilot.modes.simple import Hold, Manual
from autopilot.params import ParamStore, param_table
from autopilot.tasks import ControlTask, NavInput, RudderOutput, RudderView, Scheduler, Task

log = logging.getLogger(__name__)

SHUTDOWN_AMIDSHIPS_S = 0.3   # keep sending amidships this long before closing the bus


def rate_table(cfg: AutopilotConfig) -> tuple[tuple[str, float], ...]:
    """The task rates [Hz]: architecture and timing in a few lines (STYLE.md §8).

    The input tasks also run at once when their input arrives (the loop waits on the links'
    descriptors, tasks.Scheduler): nav on a frame, gcs on a ground station's message (and
    when telemetry is due), can_servo on a CAN frame; their rates here are the timers of
    what they do without input (timeouts, retries, the 50 Hz command, an input without a
    descriptor). A pass runs them in this order: a nav frame that moves the control clock
    gets its control step in the same pass, after the servo feedback that is waiting and
    before the ground-station work, so that the rudder command leaves first (telemetry due
    in the same pass no longer waits in front of it; tools/bench_e2e.py did not resolve the
    difference within its run-to-run spread); a ground station's command reaches the next
    pass's control step.
    """
    return (
        ("nav", 10.0),                                   # nav input (on frames; timer: liveness)
        ("can_servo", 100.0),                            # drain feedback, send due command
        ("control", 1.0 / cfg.controller.sample_s),      # mode step (control clock)
        ("gcs", 10.0),                                   # MAVLink links (on messages, telemetry due)
        ("watch", 10.0),                                 # stopped control clock, alarms (wall clock)
    )


def nav_factories() -> dict[str, Callable[..., NavSource]]:
    """Nav sources by `nav.source` (docs/mavlink.md, docs/nmea.md)."""
    def mavlink(cfg: AutopilotConfig, clock: Clock, observe: Callable[[float], None] | None,
                wall: Clock | None = None) -> NavSource:
        return MavlinkNavSource(cfg.nav, clock, observe, own_sysid=cfg.mavlink.sysid, wall_clock=wall)

    def nmea(cfg: AutopilotConfig, clock: Clock, observe: Callable[[float], None] | None,
             wall: Clock | None = None) -> NavSource:
        if observe is not None:
            raise ConfigError("nav.clock: sim needs nav.source: mavlink (NMEA carries no simulator "
                              "time); use nav.clock: monotonic with nav.source: nmea")
        return NmeaNavSource(cfg.nav, cfg.nav.nmea, clock)

    return {"mavlink": mavlink, "nmea": nmea}


def mode_table(ctx: ModeContext) -> list[Mode]:
    """The modes, one instance per MAVLink mode number (STYLE.md §7)."""
    return [Manual(ctx), Hold(ctx), Auto(ctx), Guided(ctx), Rtl(ctx)]


@dataclass
class ControlPart:
    """What the control task steps: controller, modes, rudder state, and the task itself."""

    controller: PathController
    ctx: ModeContext
    manager: ModeManager
    rudder: RudderView
    task: ControlTask
    failsafes: Failsafes


def build_control(cfg: AutopilotConfig, mission: MissionStore, nav: NavInput, servo: RudderOutput,
                  clock: Clock) -> ControlPart:
    """Wire the control part (the Autopilot's, and the unit tests' with a ManualClock).

    Args:
        cfg: the configuration. mission: the mission store. nav: the nav source.
        servo: the rudder link (its `faults`, when it has them, feed the servo failsafe).
        clock: the control clock.
    Raises:
        ConfigError: the controller refuses the configuration.
    """
    controller = PathController(cfg.controller)
    ctx = ModeContext(controller, mission, cfg.modes)
    manager = ModeManager(ctx, mode_table(ctx))
    rudder = RudderView(angle_max_rad=cfg.controller.rudder.angle_max_rad)
    faults: FaultSource | None = servo if hasattr(servo, "faults") else None   # type: ignore[assignment]
    failsafes = Failsafes(cfg.failsafe, manager, faults, period_s=cfg.controller.sample_s)
    task = ControlTask(clock, nav, manager, rudder, servo, period_s=cfg.controller.sample_s,
                       failsafes=failsafes)
    return ControlPart(controller, ctx, manager, rudder, task, failsafes)


class Autopilot:
    """All the parts, built from one config; `run()` is the loop."""

    def __init__(self, cfg: AutopilotConfig, wall_clock: Clock | None = None,
                 notify_socket: str | None = None) -> None:
        self.cfg = cfg
        self.wall = wall_clock or MonotonicClock()
        self.notifier = Notifier(notify_socket, self.wall)      # systemd keep-alive (guard.py)
        if cfg.nav.clock == "sim":
            sim = SimFollowerClock()
            self.control_clock: Clock = sim
            observe: Callable[[float], None] | None = sim.observe
            boot_s = 0.0
        else:
            self.control_clock = self.wall
            observe = None
            boot_s = self.wall.now()
        self._stop = False
        self._closed = False
        self.params = ParamStore(cfg, cfg.params_path, specs=param_table(cfg.nav.source),
                                 on_change=self._apply_config)
        self.params.load()                          # persisted PARAM_SETs over the YAML
        cfg = self.params.config
        self.cfg = cfg
        self.mission = MissionStore(cfg.mission_path, cfg.mavlink.max_mission_items)
        self.mission.load()
        self.nav = nav_factories()[cfg.nav.source](cfg, self.control_clock, observe, self.wall)
        self._watched_control_s: float | None = None
        self._alarmed_faults: frozenset = frozenset()
        self._observer_resets = 0
        self.observer_resets_total = 0          # heading observer re-seeds (envelope), all time
        self.bus = open_bus(cfg.can)
        # the servo's feedback is judged in the time its motion is physical in (SITL: simulator time)
        self.servo = CanServoAdapter(self.bus, cfg.can_servo, cfg.controller.rudder, self.wall,
                                     servo_clock=self.control_clock)
        part = build_control(cfg, self.mission, self.nav, self.servo, self.control_clock)
        self.controller, self.ctx, self.manager = part.controller, part.ctx, part.manager
        self.rudder, self.control_task, self.failsafes = part.rudder, part.task, part.failsafes
        self.control_task.after_step = self.notifier.keep_alive   # a loop that stops stepping is restarted
        if cfg.can_servo.command_timing == "on_step":             # lockstep SITL (docs/sitl.md)
            self.control_task.before_step = self.can_servo
        if cfg.control_log:           # autopilot/control_log.py; one file per start, as the .tlog
            self.control_task.control_log = ControlLog(
                Path(cfg.logs_dir) / time.strftime("control-%Y%m%d-%H%M%S.csv"))
        tlog = Path(cfg.logs_dir) / time.strftime("autopilot-%Y%m%d-%H%M%S.tlog") if cfg.mavlink.tlog else None
        self.vehicle = MavlinkVehicle(cfg.mavlink, self.manager, self.mission, self.params,
                                      self.nav, self.rudder, self.wall, self.control_clock, boot_s,
                                      tlog_path=tlog, health=self.failsafes.health,
                                      signing_state_path=cfg.signing_state_path)
        self.failsafes.gcs_silence_s = self._gcs_silence_s
        self.failsafes.link_now_s = self.wall.now          # FS_TIMEOUT in real time, as the servo's

    def _gcs_silence_s(self) -> float | None:
        """Seconds since the last GCS heartbeat on any link (wall clock), None before any."""
        last = self.vehicle.last_gcs_heartbeat_s()
        return None if last is None else self.wall.now() - last

    # -- configuration changes from PARAM_SET -------------------------------------------
    def _apply_config(self, new: AutopilotConfig) -> None:
        nav = self.nav.latest(self.control_clock.now()) if hasattr(self, "nav") else None
        self.controller.reconfigure(new.controller, nav, self.rudder.command_rad)  # may refuse
        self.ctx.config = new.modes
        if hasattr(self, "nav") and hasattr(self.nav, "cfg"):
            self.nav.cfg = new.nav           # type: ignore[attr-defined]
        if hasattr(self, "nav") and hasattr(self.nav, "nmea"):
            self.nav.nmea = new.nav.nmea     # type: ignore[attr-defined]  (FS_NAV_TIMEOUT with NMEA)
        self.servo.cfg = new.can_servo       # FS_SERVO_TMO: the feedback timeout, read each service()
        self.failsafes.cfg = new.failsafe
        self.rudder.angle_max_rad = new.controller.rudder.angle_max_rad
        self.cfg = new

    # -- tasks ---------------------------------------------------------------------------
    def read_nav(self) -> None:
        """Read the nav input; the first fix sets the modes' frame and home."""
        self.nav.service()
        if self.ctx.frame is None and self.nav.frame is not None:
            self.ctx.frame = self.nav.frame
        nav = self.nav.latest(self.control_clock.now())
        if nav is not None and self.mission.home is None and self.nav.frame is not None:
            lat, lon = self.nav.frame.to_geodetic(nav.north_m, nav.east_m)
            self.mission.set_home(lat, lon, 0.0)
            self.ctx.text(SEV_INFO, "Home set from first fix")

    def watch(self) -> None:
        """On the wall clock: step control while the control clock stands still without a
        position, and raise the alarms of new servo faults and observer re-seeds.

        With `nav.clock: sim` the control clock is the simulator's time, which stops when the
        simulator dies: the control task would never run again and the rudder would keep its
        last demand. The nav source judges liveness on the wall clock as well, so here it says
        "no position" and the step (dt = 0) puts the rudder amidships with a STATUSTEXT, as any
        position loss does (issue 9, defect 5). On the boat both clocks are one.
        """
        if self.control_clock is not self.wall:
            now = self.control_clock.now()
            if now == self._watched_control_s and self.nav.latest(now) is None:
                self.control_task.step()
            self._watched_control_s = now
        for fault in sorted(self.servo.faults - self._alarmed_faults, key=lambda f: f.value):
            self.ctx.text(SEV_CRITICAL, f"Servo fault: {fault.value}")      # (the adapter logs it)
        self._alarmed_faults = self.servo.faults
        resets = getattr(getattr(self.controller.heading, "observer", None), "envelope_resets", 0)
        if resets != self._observer_resets:
            if resets > self._observer_resets:          # (a PARAM_SET rebuilds the observer at 0)
                self.observer_resets_total += resets - self._observer_resets
                self.ctx.text(SEV_WARNING, f"Observer out of envelope: re-seeded ({self.observer_resets_total})")
                log.warning("heading observer left its envelope: re-seeded (%d so far)",
                            self.observer_resets_total)
            self._observer_resets = resets

    def can_servo(self) -> None:
        self.servo.service(self.wall.now())
        self.rudder.observe(self.servo.control_feedback, healthy=not self.servo.faults)

    # -- loop ----------------------------------------------------------------------------
    def stop(self, *_args: Any) -> None:
        self._stop = True

    def scheduler(self) -> Scheduler:
        """The rate table with each task's work, clock and input (links on the wall clock)."""
        nav_fds = getattr(self.nav, "filenos", None)
        work: dict[str, tuple[Callable[[], object], Clock, Any, Any]] = {
            "nav": (self.read_nav, self.wall, nav_fds, None),
            "gcs": (self.vehicle.service, self.wall, self.vehicle.filenos, self.vehicle.next_due_s),
            "can_servo": (self.can_servo, self.wall, self._can_fds, None),
            "control": (self.control_task.step, self.control_clock, None, None),
            "watch": (self.watch, self.wall, None, None),
        }
        return Scheduler([Task(name, hz, work[name][1], work[name][0], wake_fds=work[name][2],
                               next_due_s=work[name][3]) for name, hz in rate_table(self.cfg)],
                         idle_clock=self.wall)

    def _can_fds(self) -> list[int] | None:
        if self.control_task.before_step is not None:
            # lockstep SITL (on_step): every control step reads the bus first, and the 100 Hz
            # timer does the rest; a frame needs no wake-up of its own (per sample they are the
            # servo's Status, just before the sample, and our own command's echo, just after
            # it: waking for them cost 0.7 extra passes of the loop per sample)
            return []
        fd = self.bus.fileno()
        return None if fd is None else [fd]

    def loop(self) -> None:
        """Run the tasks until stop(), waking on input and timers (exceptions propagate:
        autopilot/guard.py)."""
        sched = self.scheduler()
        self.ctx.text(SEV_INFO, "Autopilot started")
        crashes = previous_crashes(self.cfg.state_dir)
        if crashes:
            log.warning("%d crash(es) recorded in %s/crashes.json", crashes, self.cfg.state_dir)
            self.ctx.text(SEV_WARNING, f"Restarted after a crash ({crashes} so far)")
        self.notifier.notify("READY=1")
        try:
            while not self._stop:
                sched.run_due()
                sched.idle()
        finally:
            log.info("loop: %s", json.dumps({"runs": sched.runs, **dataclasses.asdict(sched.stats)}))
            sched.close()

    def run(self) -> None:
        """Run the tasks at their rates until stop(); then shut down cleanly."""
        try:
            self.loop()
        finally:
            self.shutdown()

    def shutdown(self) -> None:
        """Rudder amidships on the bus, then close the links (idempotent)."""
        if self._closed:
            return
        self._closed = True
        log.info("control task: %s", json.dumps(dataclasses.asdict(self.control_task.stats)))
        log.info("failsafes: %s", json.dumps(dataclasses.asdict(self.failsafes.stats)))
        try:
            self.manager.disarm()
            self.rudder.command_rad = 0.0
            self.servo.command(0.0)
            end = self.wall.now() + SHUTDOWN_AMIDSHIPS_S
            while self.wall.now() < end:
                self.servo.service(self.wall.now())
                self.wall.sleep_until(self.wall.now() + 0.02)
        except Exception:   # noqa: BLE001  (closing must go on whatever happened)
            log.exception("rudder amidships at shutdown")
        closers = [self.vehicle.close, self.nav.close, self.servo.close, self.notifier.close]
        if self.control_task.control_log is not None:
            closers.append(self.control_task.control_log.close)
        for close in closers:
            try:
                close()
            except Exception:   # noqa: BLE001
                log.exception("closing %s", close)


def build_config(path: str, overrides: list[str]) -> AutopilotConfig:
    """Load the YAML and apply `--set a.b.c=value` overrides."""
    data = load_yaml(path)
    for key, value in parse_sets(overrides):
        data = replace_dotted(data, key, value)
    return config_from_mapping(data, path)


def main(argv: list[str] | None = None) -> int:
    """Console entry point."""
    p = argparse.ArgumentParser(prog="autopilot", description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True, help="autopilot YAML (configs/autopilot/sitl.yaml)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config value, e.g. --set mavlink.sysid=2")
    p.add_argument("--log-level", default="INFO")
    p.add_argument("--sd-notify", action="store_true",
                   help="send READY=1 and WATCHDOG=1 to systemd's $NOTIFY_SOCKET (Type=notify units)")
    args = p.parse_args(argv)
    logging.basicConfig(level=getattr(logging, args.log_level.upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        cfg = build_config(args.config, args.set)
        # the one environment read: systemd's notification socket, only when asked to (--sd-notify)
        app = Autopilot(cfg, notify_socket=os.environ.get("NOTIFY_SOCKET") if args.sd_notify else None)
    except (ConfigError, CanBusError) as err:
        print(f"autopilot: {err}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGINT, app.stop)
    signal.signal(signal.SIGTERM, app.stop)
    return run_guarded(app, cfg.controller.rudder)      # an unexpected exception: EXIT_CRASH


if __name__ == "__main__":
    sys.exit(main())
