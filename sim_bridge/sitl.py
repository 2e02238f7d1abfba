"""`sim-bridge sitl`: the simulator process of a cross-process SITL run (docs/sitl.md).

    sim-bridge sitl --scenario FILE.yaml [--speed 12] [--nav-url udpout:127.0.0.1:14660]
        [--can-channel ff01::6472:6f6e:6563:616e --can-port 43200] [--truth truth.csv]
        [--hold] [--duration-s S] [--set dotted.key=value ...]
        [--lockstep [--control-period-s P] [--lockstep-timeout-s 2]] [--servo embedded|external]

One process, one loop:

    scenario --> VesselSimulator (MMG + environment)  <-- rudder = servo node's angle
                   |                                       ^
                   v  sensors (seeded noise)               |  DroneCAN ArrayCommand
    GLOBAL_POSITION_INT + ATTITUDE (UDP, sysid 250)   CanServoNode (embedded)
                   |                                       ^
                   +-----------> autopilot process --------+

Time: the simulator's time advances only by its fixed plant step; it is the time
carried in every frame (time_boot_ms), which the autopilot's control clock follows
(`nav.clock: sim`). The loop paces steps on a wall-clock schedule at `--speed` times
real time; the wall clock is read only in `run_loop`, which also passes wall time to
the servo node for its link timing (Status rate, command timeout: the CAN peers judge
those in real time, as the autopilot's adapter does). The servo's motion is stepped by
the plant step, so the ship's rudder is exactly the node's angle: what went over the
bus, rate- and angle-limited by the vessel's steering gear.

With `--lockstep` (run_lockstep_loop) there is no pacing: after each sample on the
autopilot's control grid the loop waits for the first ArrayCommand after it (the
autopilot's `can_servo.command_timing: on_step`), then steps; a missing one is counted and
stepped over after a wall-clock timeout; the servo node's timing runs on simulated time
(docs/sitl.md, "Lockstep over the links"). With `--servo external` no node is embedded: a
real servo on the bus (socketcan can0) answers the autopilot and its Status is the rudder
(ExternalServo, docs/hil.md).

A scenario file is shared with `hil`; this module reads the sections the simulator
owns (vessel, seed, steps, initial state, sensors, environment, origin, duration) and
skips the sections of the other parts (waypoints, controller, scoring, after_finish_s,
name), so a typo in the simulator's sections is still an error.

Signals: SIGUSR1 releases `--hold` (time stays at 0, the t = 0 sample is sent at 5 Hz,
so the autopilot has a fix while a ground station sets up the mission); SIGINT/SIGTERM
end the run. At the end one JSON line of counters goes to stdout.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import math
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from autopilot.clock import Clock, MonotonicClock
from autopilot.configio import ConfigError, parse_sets
from autopilot import dronecan_wire as wire
from autopilot.dronecan_wire import CanBusError, open_can_bus
from autopilot.geo import LocalFrame
from autopilot.types import NavState
from sim_bridge.can_servo_node import CanServoNode, CanServoNodeConfig
from sim_bridge.scenario import SimScenario, build_simulator, load_sim_scenario, sense
from sim_bridge.mavlink_out import NAV_COMPID, NAV_SYSID, mavlink2, nav_messages
from sim_bridge.servo import RudderServo
from sim_bridge.vessel import load_vessel

log = logging.getLogger(__name__)
_NODE = CanServoNodeConfig()       # the node's defaults are the options' defaults

# The links' defaults: those of configs/autopilot/sitl.yaml (tests/sim_bridge/test_sitl.py checks)
DEFAULT_NAV_URL = "udpout:127.0.0.1:14660"        # the autopilot's nav.url is udpin: of this
DEFAULT_CAN_GROUP = "ff01::6472:6f6e:6563:616e"   # interface-local IPv6 group (docs/can.md)
DEFAULT_CAN_PORT = 43200

TRUTH_COLUMNS = ("t_s", "north_m", "east_m", "psi_rad", "u_mps", "v_mps", "r_rad_s",
                 "rudder_rad", "rudder_cmd_rad", "sog_mps", "cog_rad", "yaw_accel_rad_s2",
                 "can_commands", "servo_timed_out")
HOLD_FRAME_PERIOD_S = 0.2     # wall: the t = 0 sample while held
MAX_LAG_S = 1.0               # wall: further behind the schedule than this, restart it
PROGRESS_EVERY_S = 300.0      # simulated: one INFO line


@dataclass
class ExternalServoStats:
    """Counters of a real servo's traffic as the simulator sees it (hardware in the loop)."""

    rx: wire.RxCounters = dataclasses.field(default_factory=wire.RxCounters)
    status: int = 0              # Status of our actuator with a finite position
    status_rejected: int = 0     # beyond the angle limit + 5 deg, or not finite
    commands: int = 0            # the autopilot's ArrayCommand entries for our actuator
    timeouts: int = 0            # Status silence beyond status_timeout_s entered


class ExternalServo:
    """A real DroneCAN servo on the bus in place of the embedded node (hardware in the
    loop, docs/hil.md): its Status position is the ship's rudder angle; the autopilot's
    ArrayCommand is only recorded (the servo obeys it itself).

    Offers what SitlShip uses of a CanServoNode: angle_rad, servo.command_rad, stats,
    timed_out, service(now_s, dt), advance_servo(now_s, dt), wait(timeout_s), limits, close().

    Args:
        bus: the open WireBus (can0). limits: the vessel's servo limits (plausibility).
        servo_node_id: the servo's node id. autopilot_node_id: the commanding node.
        actuator_id: the servo's actuator. status_timeout_s: wall silence -> timed_out.
        starboard_positive: the wire's sign convention (as the autopilot's can_servo).
        initial_rad: the angle assumed before the first Status.
    """

    def __init__(self, bus: Any, limits: Any, servo_node_id: int = 20, autopilot_node_id: int = 10,
                 actuator_id: int = 0, status_timeout_s: float = 0.5, starboard_positive: bool = True,
                 initial_rad: float = 0.0) -> None:
        self._bus = bus
        self.limits = limits
        self._servo_id, self._ap_id, self._actuator = servo_node_id, autopilot_node_id, actuator_id
        self._timeout_s = status_timeout_s
        self._sign = 1.0 if starboard_positive else -1.0
        self._stats = ExternalServoStats()
        self._rx = wire.Receiver(0, self._accept, self._stats.rx)
        self.servo = RudderServo(limits, initial_rad)      # command_rad: the last command seen
        self._angle_rad = initial_rad
        self._last_status_s: float | None = None
        self._timed_out = False
        self._closed = False

    @property
    def angle_rad(self) -> float:
        """The real servo's last reported angle [rad], positive to starboard."""
        return self._angle_rad

    @property
    def timed_out(self) -> bool:
        return self._timed_out

    @property
    def stats(self) -> ExternalServoStats:
        return dataclasses.replace(self._stats, rx=dataclasses.replace(self._stats.rx))

    @property
    def commands(self) -> int:
        """The autopilot's command entries seen so far (stats.commands without the snapshot)."""
        return self._stats.commands

    def _accept(self, cid: Any) -> bool:
        if cid.service:
            return False
        return (cid.source_node_id == self._servo_id and cid.data_type_id == wire.DTID_ACTUATOR_STATUS) or \
            (cid.source_node_id == self._ap_id and cid.data_type_id == wire.DTID_ARRAY_COMMAND)

    def advance_servo(self, now_s: float, dt: float) -> None:
        """Nothing: the real servo moves in real time (CanServoNode's part of a step)."""

    def wait(self, timeout_s: float) -> bool:
        """Block up to timeout_s [s] until a frame is waiting on the bus."""
        return self._bus.wait(timeout_s)

    def service(self, now_s: float, dt: float) -> None:
        """Drain the bus (dt unused: the real servo moves in real time)."""
        for _ in range(1000):
            msg = self._bus.recv(0.0)
            if msg is None:
                break
            got = self._rx.feed(msg, now_s)
            if got is not None:
                self._handle(got, now_s)
        if self._last_status_s is not None and not self._timed_out and \
                now_s - self._last_status_s > self._timeout_s:
            self._timed_out = True
            self._stats.timeouts += 1
            log.warning("real servo: no Status for %.2f s, keeping %.2f deg", now_s - self._last_status_s,
                        math.degrees(self._angle_rad))

    def _handle(self, got: Any, now_s: float) -> None:
        if got.can_id.data_type_id == wire.DTID_ARRAY_COMMAND:
            for actuator_id, ctype, value in wire.array_command_entries(got.payload):
                if actuator_id == self._actuator and math.isfinite(value):
                    self._stats.commands += 1
                    rad = value * self.limits.angle_max_rad if ctype == wire.COMMAND_TYPE_UNITLESS else value
                    self.servo.command_rad = self._sign * rad
            return
        st = got.payload
        if int(st.actuator_id) != self._actuator:
            return
        pos = self._sign * float(st.position)
        if not math.isfinite(pos) or abs(pos) > self.limits.angle_max_rad + math.radians(5.0):
            self._stats.status_rejected += 1
            return
        self._stats.status += 1
        self._angle_rad = pos
        self._last_status_s = now_s
        if self._timed_out:
            log.info("real servo: Status back")
            self._timed_out = False

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._bus.close()

    def __enter__(self) -> "ExternalServo":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class WarmInverse:
    """LocalFrame.to_geodetic by Newton's method on to_local, warm-started at the last answer.

    The ship moves under a metre per sample, so one or two evaluations of to_local (about
    0.1 ms) replace pymap3d's iterated ned2geodetic (about 1 ms, two or more numpy-heavy
    calls): the simulator's largest cost per sample in a lockstep run. The answer meets
    to_local(lat, lon) == (north, east) within tol_m, as the frame's own inverse does.

    Args:
        frame: the scenario's LocalFrame. tol_m: residual accepted [m].
    """

    def __init__(self, frame: LocalFrame, tol_m: float = 1e-6) -> None:
        self.frame = frame
        self.tol_m = tol_m
        self._last: tuple[float, float] | None = None
        lat0 = math.radians(frame.lat0_deg)
        # metres per degree at the origin (WGS-84 meridian and prime-vertical radii)
        a, e2 = 6378137.0, 6.69437999014e-3
        w = math.sqrt(1.0 - e2 * math.sin(lat0) ** 2)
        self._m_per_deg_lat = math.radians(a * (1.0 - e2) / w ** 3)
        self._m_per_deg_lon = math.radians(a / w * math.cos(lat0))
        self.fallbacks = 0

    def to_geodetic(self, north_m: float, east_m: float) -> tuple[float, float]:
        if self._last is None:
            self._last = self.frame.to_geodetic(north_m, east_m)
            return self._last
        lat, lon = self._last
        for _ in range(6):
            n, e = self.frame.to_local(lat, lon)
            dn, de = north_m - n, east_m - e
            if abs(dn) < self.tol_m and abs(de) < self.tol_m:
                self._last = (lat, lon)
                return lat, lon
            lat += dn / self._m_per_deg_lat
            lon += de / self._m_per_deg_lon
        self.fallbacks += 1                  # (never seen: a jump of kilometres)
        self._last = self.frame.to_geodetic(north_m, east_m)
        return self._last


class SitlShip:
    """The simulated ship with its embedded DroneCAN servo node; no clock of its own.

    Args:
        sc: the scenario. node: the servo node on the run's bus (closed by close()).
    """

    def __init__(self, sc: SimScenario, node: CanServoNode) -> None:
        self.sc = sc
        self.rng = np.random.default_rng(sc.seed)
        self.sim = build_simulator(sc, self.rng)     # the environment draws from rng first
        self.node = node
        # the node's servo is the steering gear: start it where the scenario puts the rudder
        # (a real servo, ExternalServo, is where it is: its Status says)
        if isinstance(node, CanServoNode):
            node.servo = RudderServo(node.limits, self.sim.rudder_angle_rad)
        self.frame = WarmInverse(LocalFrame(sc.origin.lat_deg, sc.origin.lon_deg))
        self.steps = 0
        self.node_errors = 0

    @property
    def t_s(self) -> float:
        return self.sim.t_s

    @property
    def at_sample(self) -> bool:
        """True when the present step starts a sensor period."""
        return self.steps % self.sc.substeps == 0

    def sample(self) -> NavState:
        """One sensor sample at the present time (draws noise)."""
        return sense(self.sim, self.sim.t_s, self.sc.sensors, self.rng)

    def service_links(self, link_now_s: float) -> None:
        """Let the servo node drain and answer the bus without moving (held)."""
        self._service_node(link_now_s, 0.0)

    def step(self, link_now_s: float) -> None:
        """One plant step: the node takes what arrived over CAN and moves the servo by the
        plant step, then the hull follows with the node's angle.

        Args:
            link_now_s: wall time [s] for the node's link timing only.
        """
        self._service_node(link_now_s, self.sim.dt_s)
        self.sim.step(self.node.angle_rad)
        self.steps += 1

    def begin_step(self, link_now_s: float) -> None:
        """Start a plant step that the free-running loop cuts where commands arrive: the
        node takes what arrived before the step (no movement), the plant takes the step's
        loads. Then `advance_part` for each part and `end_step`."""
        self._service_node(link_now_s, 0.0)
        self.sim.begin_step()

    def advance_part(self, link_now_s: float, dt: float) -> None:
        """dt [s] of the step: the servo moves toward the command it has, the hull follows."""
        if dt > 0.0:
            self._node_call("advance_servo", self.node.advance_servo, link_now_s, dt)
            self.sim.advance_part(self.node.angle_rad, dt)

    def end_step(self) -> None:
        self.sim.end_step()
        self.steps += 1

    def publish_feedback(self, link_now_s: float) -> None:
        """The servo's Status of the rudder now, just before a sample goes out (free-running):
        the autopilot's control step for the sample then takes the rudder at the sample's
        instant, as in lockstep, where the node's Status schedule runs on simulated time. The
        node's 20 Hz schedule runs on wall time here, which at 25x is one Status every 1.25 s
        of ship time. A real servo (ExternalServo) publishes on its own."""
        publish = getattr(self.node, "publish_status", None)
        if publish is not None:
            self._node_call("publish_status", publish, link_now_s)

    def _service_node(self, link_now_s: float, dt: float) -> None:
        self._node_call("service", self.node.service, link_now_s, dt)

    def _node_call(self, name: str, call: Any, *args: float) -> None:
        """call(*args) on the servo node, an exception counted and logged (the first five, then
        every thousandth), never raised: no CAN input may stop the ship."""
        try:
            call(*args)
        except Exception:   # noqa: BLE001  (counted, logged)
            self.node_errors += 1
            if self.node_errors <= 5 or self.node_errors % 1000 == 0:
                log.exception("servo node %s failed (%d so far)", name, self.node_errors)

    def truth_row(self) -> tuple:
        """The truth at the present time (TRUTH_COLUMNS, SI units)."""
        sim, s = self.sim, self.sim.state
        return (sim.t_s, s.north_m, s.east_m, s.psi_rad, s.u_mps, s.v_mps, s.r_rad_s,
                sim.rudder_angle_rad, self.node.servo.command_rad, sim.sog_mps, sim.cog_rad,
                sim.yaw_accel_rad_s2, self.node.commands, int(self.node.timed_out))


# -- transports -----------------------------------------------------------------------------

class _UdpWriter:
    """File-like sink for pymavlink's encoder: the packets written between two flush() calls
    go out as one datagram (both halves of a sample: one sendto, and the autopilot reads the
    pair in one wake-up; MAVLink over UDP may carry several packets per datagram, and the
    autopilot's reader parses each datagram whole, autopilot/links/mavlink/datagram.py);
    errors counted."""

    def __init__(self, host: str, port: int) -> None:
        self.addr = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._pending: list[bytes] = []
        self.sent = 0
        self.errors = 0

    def write(self, buf: bytes) -> None:
        self._pending.append(bytes(buf))

    def flush(self) -> None:
        """Send what was written since the last flush as one datagram (nothing: no datagram)."""
        if not self._pending:
            return
        data = b"".join(self._pending)
        self._pending.clear()
        try:
            self.sock.sendto(data, self.addr)
            self.sent += 1
        except OSError as err:      # e.g. ECONNREFUSED while the autopilot is not up yet
            self.errors += 1
            if self.errors <= 3:
                log.warning("nav output to %s:%d: %s", *self.addr, err)


class NavOutput:
    """GLOBAL_POSITION_INT + ATTITUDE to the autopilot's nav input.

    Args:
        url: "udpout:HOST:PORT" (the autopilot listens with udpin on that port).
    Raises:
        ConfigError: another kind of URL.
    """

    def __init__(self, url: str) -> None:
        kind, _, rest = url.partition(":")
        host, _, port = rest.rpartition(":")
        if kind != "udpout" or not host or not port.isdigit():
            raise ConfigError(f"--nav-url {url!r}: expected udpout:HOST:PORT")
        self._out = _UdpWriter(host, int(port))
        self._mav = mavlink2.MAVLink(self._out, srcSystem=NAV_SYSID, srcComponent=NAV_COMPID)
        self.samples = 0

    def send(self, nav: NavState, frame: LocalFrame) -> None:
        """Both halves of one sample, in one datagram."""
        for msg in nav_messages(nav, frame):
            self._mav.send(msg)
        self._out.flush()
        self.samples += 1

    @property
    def send_errors(self) -> int:
        return self._out.errors

    def close(self) -> None:
        self._out.sock.close()


class TruthWriter:
    """The simulator's truth as CSV (TRUTH_COLUMNS), one row per sensor sample."""

    def __init__(self, path: Path | None) -> None:
        self._fh: TextIO | None = None
        self.rows = 0
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = path.open("w", newline="")
            self._w = csv.writer(self._fh)
            self._w.writerow(TRUTH_COLUMNS)

    def write(self, row: tuple) -> None:
        if self._fh is None:
            return
        self._w.writerow([f"{v:.10g}" if isinstance(v, float) else v for v in row])
        self.rows += 1

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


# -- the loop -------------------------------------------------------------------------------

@dataclass
class LoopStats:
    """Counters of the pacing loop (the JSON line at the end)."""

    steps: int = 0
    samples: int = 0
    late_steps: int = 0          # started more than one step period behind the schedule
    resyncs: int = 0             # behind by more than MAX_LAG_S: schedule restarted
    max_lag_s: float = 0.0       # wall, largest delay of a step behind its schedule
    wall_s: float = 0.0          # wall time from release to the end
    sim_s: float = 0.0


def run_loop(ship: SitlShip, out: NavOutput, truth: TruthWriter, speed: float,
             duration_s: float, stop: threading.Event, start: threading.Event,
             clock: Clock, hold_clock_runs: bool = False) -> LoopStats:
    """Run the ship on the wall-clock schedule until stop, or duration_s of simulated time.

    Args:
        ship, out, truth: the parts. speed: simulated seconds per wall second, > 0.
        duration_s: simulated end time [s]. stop: set to end. start: set to release the
            hold (set it before calling for no hold). clock: the wall clock (monotonic).
        hold_clock_runs: while held, the frames' time runs in real time with the ship pinned
            at its initial state (one frame per sample period), and once released the frames
            carry simulated time plus the time held (`hil sitl`: a hold of minutes, which
            the vehicle's liveness checks must see as a live position; the truth's t_s stays
            simulated time from the release). Default: time stays 0 while held (hil run).
    Returns:
        The loop's counters.
    """
    st = LoopStats()
    # Two samples at t = 0, as the lockstep runner draws them (one seeds the controller,
    # one is its first step): the autopilot uses the first (the second has the same
    # time_boot_ms), and both runners see the same noise sequence afterwards.
    first = ship.sample()
    next_frame = wall_hold0 = clock.now()
    offset = 0.0
    sample_s = ship.sc.controller_period_s
    while not start.is_set() and not stop.is_set():
        now = clock.now()
        ship.service_links(now)
        if now >= next_frame:
            if hold_clock_runs:
                offset = math.floor((now - wall_hold0) / sample_s) * sample_s
                out.send(dataclasses.replace(first, stamp_s=offset), ship.frame)
                next_frame = now + sample_s
            else:
                out.send(first, ship.frame)
                next_frame = now + HOLD_FRAME_PERIOD_S
        stop.wait(0.01)
    if stop.is_set():
        return st
    if hold_clock_runs:
        offset += sample_s                  # the released t = 0 is the next instant
    log.info("released at t = %.1f s, speed %.1fx (frames stamped +%.1f s)", ship.t_s, speed, offset)
    if not hold_clock_runs:
        out.send(first, ship.frame)
    period = ship.sim.dt_s / speed
    wall0 = wall_start = clock.now()
    k0 = 0
    next_progress = PROGRESS_EVERY_S
    while not stop.is_set() and ship.t_s < duration_s - 1e-9:
        now = clock.now()
        due = wall0 + (ship.steps - k0) * period
        if now < due:
            time.sleep(min(due - now, 0.05))
            continue
        lag = now - due
        st.max_lag_s = max(st.max_lag_s, lag)
        if lag > period:
            st.late_steps += 1
        if lag > MAX_LAG_S:
            st.resyncs += 1
            log.warning("%.2f s behind the schedule at t = %.1f s: restarting it", lag, ship.t_s)
            wall0, k0 = now, ship.steps
        if ship.at_sample:
            nav = ship.sample()
            ship.publish_feedback(now)
            out.send(dataclasses.replace(nav, stamp_s=nav.stamp_s + offset) if offset else nav, ship.frame)
            truth.write(ship.truth_row())
            st.samples += 1
        _paced_step(ship, clock, stop, wall0 + (ship.steps - k0 + 1) * period)
        if ship.t_s >= next_progress:
            next_progress += PROGRESS_EVERY_S
            log.info("t = %.0f s, lag %.3f s, CAN commands %d", ship.t_s, lag, ship.node.commands)
    st.steps = ship.steps
    st.sim_s = ship.t_s
    st.wall_s = clock.now() - wall_start
    return st


def _paced_step(ship: SitlShip, clock: Clock, stop: threading.Event, end_wall_s: float) -> None:
    """One plant step over the wall time from now to end_wall_s, with each command acting
    from the moment it arrives (docs/sitl.md, "Time": "A command acts when it arrives"): the
    step is cut where a frame arrives, at the simulated instant that maps to its wall time,
    so the autopilot's command for the sample just sent acts after the link's latency times
    the speed-up, not a whole step later. Behind the schedule (no wall time left) it is one part, with what
    arrived before it.
    """
    dt = ship.sim.dt_s
    w0 = clock.now()
    ship.begin_step(w0)
    done = 0.0
    if end_wall_s > w0:
        span = end_wall_s - w0
        while not stop.is_set():
            now = clock.now()
            if now >= end_wall_s:
                break
            try:
                got = ship.node.wait(min(end_wall_s - now, 0.05))
            except CanBusError as err:
                log.warning("servo bus: %s", err)
                got = False
                stop.wait(min(max(end_wall_s - clock.now(), 0.0), 0.01))
            if got:
                now = clock.now()
                tau = min(dt * (now - w0) / span, dt)
                ship.advance_part(now, tau - done)
                done = max(done, tau)
                ship.service_links(now)
    ship.advance_part(clock.now(), dt - done)
    ship.end_step()


# -- lockstep over the links ---------------------------------------------------------------

@dataclass
class LockstepStats(LoopStats):
    """Counters of the lockstep loop: LoopStats plus the command matching (docs/sitl.md)."""

    awaited: int = 0             # samples on the control grid: each awaits one ArrayCommand
    answered: int = 0            # ... answered by a command within the timeout
    missed: int = 0              # ... not answered: stepped on the last rudder after the timeout
    unawaited_commands: int = 0  # commands that arrived while no sample awaited one
    wait_wall_s: float = 0.0     # wall time spent waiting for the autopilot, in all
    max_wait_s: float = 0.0      # wall, longest wait for one command


def on_control_grid(t_s: float, control_period_s: float) -> bool:
    """True when a sample at t_s [s] triggers a control step of an autopilot stepping every
    control_period_s of the same clock from t = 0 (within 1 us: time_boot_ms is whole ms)."""
    k = round(t_s / control_period_s)
    return k >= 1 and abs(t_s - k * control_period_s) < 1e-6


class LinkTime:
    """The servo node's link clock in lockstep: wall time while held, then simulated time
    (continuing from where the hold ended, so the node's schedules never jump back).

    Args:
        clock: the wall clock.
    """

    def __init__(self, clock: Clock) -> None:
        self._clock = clock
        self._wall0 = clock.now()
        self._released_at: float | None = None

    def release(self) -> None:
        self._released_at = self._clock.now() - self._wall0

    def now(self, sim_t_s: float) -> float:
        if self._released_at is None:
            return self._clock.now() - self._wall0
        return self._released_at + sim_t_s


def await_command(ship: SitlShip, bus: Any, link_now_s: float, before: int, timeout_s: float,
                  stop: threading.Event, clock: Clock) -> float | None:
    """Drain the bus until the servo node has accepted a command beyond `before`.

    Args:
        ship: the ship (its node drains the bus, dt = 0: the rudder does not move).
        bus: the node's WireBus (wait()). link_now_s: the node's link time [s].
        before: the node's command count when the sample went out. timeout_s: wall [s].
        stop: set to give up at once. clock: the wall clock.
    Returns:
        The wall time waited [s], or None on a timeout (or stop).
    """
    t0 = clock.now()
    deadline = t0 + timeout_s
    now = t0
    while True:
        # the bus was drained just before the sample went out: wait first, and serve the
        # node only when a frame is there (one service per frame, not one per look)
        try:
            ready = bus.wait(max(min(deadline - now, 0.05), 0.0))
        except CanBusError as err:
            log.warning("lockstep: %s", err)
            stop.wait(0.01)
            ready = True                                  # look at what the node has anyway
        if ready:
            ship.service_links(link_now_s)
            if ship.node.commands > before:
                return clock.now() - t0
        now = clock.now()
        if now >= deadline or stop.is_set():
            return None


def run_lockstep_loop(ship: SitlShip, out: NavOutput, truth: TruthWriter, bus: Any,
                      duration_s: float, stop: threading.Event, start: threading.Event,
                      clock: Clock, control_period_s: float, timeout_s: float = 2.0,
                      wait_for_autopilot: bool = True) -> LockstepStats:
    """Run the ship in lockstep with the autopilot over the links (docs/sitl.md, "Lockstep").

    Time: held, the t = 0 sample goes out stamped 0 (the autopilot's first fix; a mission's
    AUTO entry seeds its controller from it, as hil.lockstep's reset); released, the sample
    of simulated time t goes out stamped t + control_period_s, so the autopilot's first
    control step takes the sample of t = 0 with dt = one period, as hil.lockstep's first
    update (the autopilot stepped on the held instant already). Telemetry stamps are then
    simulated time + control_period_s (hil.sitl subtracts it).

    Sample k goes out over MAVLink; when it is on the control grid (on_control_grid), the
    loop waits for the first ArrayCommand the node accepts after it (the autopilot, with
    `can_servo.command_timing: on_step`, sends exactly one right after each control step
    and none otherwise), then steps. No command within timeout_s (wall): counted in
    `missed`, the ship steps on the last rudder. The node's link timing (Status rate,
    command timeout) runs on LinkTime: simulated time once released.

    Args:
        ship, out, truth: the parts. bus: the node's WireBus. duration_s: simulated end [s].
        stop: set to end. start: set to release the hold (set before the call for none).
        clock: the wall clock. control_period_s: the autopilot's controller.sample_s [s].
        timeout_s: wall time to wait for one command [s].
        wait_for_autopilot: without a hold, also stay at t = 0 until the autopilot's
            adapter is heard on the bus (its SafetyState), so no sample goes unanswered.
    Returns:
        The loop's counters.
    """
    st = LockstepStats()
    link = LinkTime(clock)
    # no command timeout while held and until the autopilot's first answer: its control
    # clock stands still with the simulator's, so it sends nothing then (on_step)
    node_cfg = ship.node.cfg
    ship.node.cfg = dataclasses.replace(node_cfg, command_timeout_s=math.inf)
    first = ship.sample()            # two samples at t = 0, as run_loop (noise sequence)
    next_frame = clock.now()
    while not stop.is_set() and not (start.is_set() and
                                     (not wait_for_autopilot or ship.node.safety_off is not None)):
        now = clock.now()
        ship.service_links(link.now(0.0))
        if now >= next_frame:
            out.send(first, ship.frame)
            next_frame = now + HOLD_FRAME_PERIOD_S
        try:
            bus.wait(0.01)
        except CanBusError:
            stop.wait(0.01)
    if stop.is_set():
        return st
    link.release()
    log.info("released at t = %.1f s, lockstep, control period %.3f s", ship.t_s, control_period_s)
    wall_start = clock.now()
    next_progress = PROGRESS_EVERY_S
    while not stop.is_set() and ship.t_s < duration_s - 1e-9:
        t = ship.t_s
        link_now = link.now(t)
        if ship.at_sample:
            # stamped one control period on (STAMP_OFFSET): the held t = 0 instant was the
            # autopilot's (reset at AUTO entry), this sample its first step, as lockstep's
            nav = dataclasses.replace(ship.sample(), stamp_s=t + control_period_s)
            awaiting = on_control_grid(t + control_period_s, control_period_s)
            ship.service_links(link_now)             # what arrived unasked is not the answer
            before = ship.node.commands
            out.send(nav, ship.frame)
            st.samples += 1
            if awaiting:
                st.awaited += 1
                waited = await_command(ship, bus, link_now, before, timeout_s, stop, clock)
                if waited is None:
                    if stop.is_set():
                        break
                    st.missed += 1
                    if st.missed <= 5 or st.missed % 100 == 0:
                        log.warning("lockstep: no command for the sample at t = %.1f s within %.1f s "
                                    "wall (%d so far): stepping on the last rudder", t, timeout_s, st.missed)
                else:
                    if st.answered == 0:
                        ship.node.cfg = node_cfg             # simulated time from here on
                    st.answered += 1
                    st.wait_wall_s += waited
                    st.max_wait_s = max(st.max_wait_s, waited)
            truth.write(ship.truth_row())                # with the command computed from it
        ship.step(link_now)
        if ship.t_s >= next_progress:
            next_progress += PROGRESS_EVERY_S
            log.info("t = %.0f s, %d commands awaited, %d missed", ship.t_s, st.awaited, st.missed)
    st.steps = ship.steps
    st.sim_s = ship.t_s
    st.wall_s = clock.now() - wall_start
    st.unawaited_commands = max(ship.node.commands - st.answered, 0)
    return st


# -- command line ---------------------------------------------------------------------------

def add_sitl_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options of `sim-bridge sitl` (defaults: configs/autopilot/sitl.yaml's links)."""
    p.add_argument("--scenario", required=True, help="scenario YAML (configs/scenarios/*.yaml)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value before validation")
    p.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second")
    p.add_argument("--duration-s", type=float, default=None,
                   help="simulated end time (default: the scenario's duration_s)")
    p.add_argument("--nav-url", default=DEFAULT_NAV_URL,
                   help="where the autopilot's nav input listens (udpout:HOST:PORT)")
    p.add_argument("--can-interface", default="udp_multicast",
                   choices=["socketcan", "udp_multicast", "virtual"])
    p.add_argument("--can-channel", default=DEFAULT_CAN_GROUP,
                   help="can0/vcan0, or an IPv6 interface-local group ff01::... (udp_multicast)")
    p.add_argument("--can-port", type=int, default=DEFAULT_CAN_PORT, help="UDP port (udp_multicast)")
    p.add_argument("--can-hop-limit", type=int, default=0)
    p.add_argument("--can-log", default=None, help="CAN log file (.asc or .blf)")
    p.add_argument("--node-id", type=int, default=_NODE.node_id, help="the servo's DroneCAN node id")
    p.add_argument("--autopilot-node-id", type=int, default=_NODE.autopilot_node_id,
                   help="accept commands only from this node (0: any)")
    p.add_argument("--actuator-id", type=int, default=_NODE.actuator_id)
    p.add_argument("--command-timeout-s", type=float, default=_NODE.command_timeout_s,
                   help="seconds without a command before the servo holds its angle (wall; "
                        "simulated with --lockstep)")
    p.add_argument("--truth", default=None, help="write the truth CSV here")
    p.add_argument("--hold", action="store_true",
                   help="keep time at 0 (sending the t = 0 sample) until SIGUSR1")
    p.add_argument("--hold-clock-runs", action="store_true",
                   help="with --hold: the frames' time runs in real time while held, the ship pinned "
                        "at its initial state (hil sitl: a vehicle sees a live position for minutes)")
    p.add_argument("--servo", choices=["embedded", "external"], default="embedded",
                   help="external: no simulated servo node; a real servo on the bus (socketcan can0) "
                        "answers the autopilot and its Status is the ship's rudder (docs/hil.md)")
    p.add_argument("--lockstep", action="store_true",
                   help="step only when the autopilot's command for the sample has arrived over "
                        "CAN (no pacing; docs/sitl.md, 'Lockstep over the links')")
    p.add_argument("--control-period-s", type=float, default=None,
                   help="lockstep: the autopilot's controller.sample_s; samples on its grid await "
                        "a command (default: the scenario's controller_period_s)")
    p.add_argument("--lockstep-timeout-s", type=float, default=2.0,
                   help="lockstep: wall seconds to wait for one command, then step on the last rudder")
    p.add_argument("--log-level", default="INFO")
    return p


def register_sitl(subparsers: Any) -> argparse.ArgumentParser:
    """Register `sitl` on an argparse subparsers object (sim_bridge/cli.py registry)."""
    p = subparsers.add_parser("sitl", help="the simulator process of a SITL run (docs/sitl.md)")
    add_sitl_arguments(p)
    p.set_defaults(func=run_sitl_process)
    return p


def run_sitl_process(args: argparse.Namespace) -> int:
    """The process: set up, run until a signal or the end time, print counters."""
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", force=True)
    stop, start = threading.Event(), threading.Event()
    # handlers first: the orchestrator may signal as soon as frames flow
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: start.set())
    if not args.hold:
        start.set()
    out = node = bus = None
    try:
        if not args.speed > 0.0:
            raise ConfigError(f"--speed {args.speed}: expected > 0")
        sc = load_sim_scenario(args.scenario, parse_sets(args.set))
        limits = load_vessel(sc.vessel_path).servo
        # no extra Status on each command: the autopilot reads the one sent before each
        # sample (lockstep: the node's schedule on simulated time; free-running: run_loop's
        # publish at the sample), which gives the rudder at the sample's instant
        node_cfg = CanServoNodeConfig(node_id=args.node_id,
                                      autopilot_node_id=args.autopilot_node_id or None,
                                      actuator_id=args.actuator_id,
                                      command_timeout_s=args.command_timeout_s,
                                      status_on_command=False)
        control_period = args.control_period_s if args.control_period_s is not None else sc.controller_period_s
        if args.lockstep and not (control_period >= sc.controller_period_s - 1e-9
                                  and args.lockstep_timeout_s > 0.0):
            raise ConfigError(f"--control-period-s {control_period}: expected >= the sample period "
                              f"{sc.controller_period_s}; --lockstep-timeout-s > 0")
        out = NavOutput(args.nav_url)
        bus = open_can_bus(args.can_interface, args.can_channel, args.can_port, args.can_hop_limit,
                           args.can_log)
        if args.servo == "external":
            if args.lockstep or args.speed != 1.0:
                raise ConfigError("--servo external: a real servo turns in real time; use --speed 1, no --lockstep")
            node = ExternalServo(bus, limits, args.node_id, args.autopilot_node_id or 10, args.actuator_id,
                                 initial_rad=math.radians(sc.initial.rudder_deg))
        else:
            node = CanServoNode(bus, node_cfg, limits)
        ship = SitlShip(sc, node)        # builds the environment: its section is checked here
    except (ConfigError, CanBusError) as err:
        print(f"sim-bridge sitl: {err}", file=sys.stderr)
        for part in (node or bus, out):
            if part is not None:
                part.close()
        return 2
    truth = TruthWriter(Path(args.truth) if args.truth else None)
    duration = args.duration_s if args.duration_s is not None else sc.duration_s
    log.info("scenario %s, seed %d, %s, nav to %s, CAN %s %s:%s, origin %.6f %.6f",
             args.scenario, sc.seed, "lockstep" if args.lockstep else f"speed {args.speed:.1f}x", args.nav_url, args.can_interface, args.can_channel,
             args.can_port, sc.origin.lat_deg, sc.origin.lon_deg)
    with node:
        try:
            if args.lockstep:
                stats: LoopStats = run_lockstep_loop(ship, out, truth, bus, duration, stop, start,
                                                     MonotonicClock(), control_period, args.lockstep_timeout_s)
            else:
                stats = run_loop(ship, out, truth, args.speed, duration, stop, start, MonotonicClock(),
                                 hold_clock_runs=args.hold_clock_runs)
        finally:
            truth.close()
            out.close()
        summary = {"loop": dataclasses.asdict(stats), "lockstep": bool(args.lockstep), "nav_samples_sent": out.samples,
                   "nav_send_errors": out.send_errors, "node_errors": ship.node_errors,
                   "truth_rows": truth.rows, "rudder_deg": math.degrees(node.angle_rad),
                   "servo": dataclasses.asdict(node.stats)}
    log.info("stopped at t = %.1f s after %.1f s wall (%d late steps)", stats.sim_s, stats.wall_s,
             stats.late_steps)
    print(json.dumps(summary), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point for `python -m sim_bridge.sitl` (the same options, no subcommand word)."""
    p = add_sitl_arguments(argparse.ArgumentParser(prog="sim-bridge sitl", description=__doc__,
                                                   formatter_class=argparse.RawDescriptionHelpFormatter))
    return run_sitl_process(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
