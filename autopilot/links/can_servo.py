"""Rudder servo over CAN: the autopilot's DroneCAN actuator adapter.

Wire protocol (docs/can.md): the adapter is DroneCAN node `node_id` (default 10). It
sends `uavcan.equipment.actuator.ArrayCommand` with one entry for `actuator_id` at
`command_rate_hz` (ArduPilot: 50 Hz, priority 8), broadcasts `uavcan.protocol.NodeStatus`
at 1 Hz, `ardupilot.indication.SafetyState` and `uavcan.equipment.safety.ArmingStatus`
at 2 Hz as ArduPilot does (AP_Periph servo nodes keep outputs off without them), and
answers `uavcan.protocol.GetNodeInfo`. It reads `uavcan.equipment.actuator.Status`
from the servo node into a `RudderFeedback` stamped with the receipt time and watches
the servo's NodeStatus.

Non-blocking: the main loop calls `service(now_s)` at 50-100 Hz; it drains received
frames and sends what is due. `start()` runs the same in a background thread instead.

The command is clamped to the configured rudder limits right before encoding, whatever
the caller passed (a non-finite command keeps the last finite one).

CAN has no authentication, so the servo's Status is checked for plausibility before it is
taken as feedback (issue 9, defect 4; docs/can.md): an angle beyond the limit plus
`feedback_angle_margin_deg`, or one farther from the last plausible feedback than the servo
could have turned since (`feedback_rate_factor` x the rate limit x the time between their
receipts, plus `feedback_jump_margin_deg`), is counted in `rx_status_implausible` and raises
FEEDBACK_IMPLAUSIBLE for `implausible_hold_s`; meanwhile `control_feedback` is a rate-limited
model of the command instead, so the heading observer is never fed the forgery.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import threading
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Literal

from autopilot import dronecan_wire as wire
from autopilot.clock import Clock
from autopilot.configio import ConfigError
from autopilot.dronecan_wire import CanBusError, CanId, Received, RxCounters, WireBus
from autopilot.types import RudderFeedback, ServoLimits
from autopilot.units import clamp

log = logging.getLogger(__name__)


class CanServoFault(Enum):
    """Named faults of the CAN rudder link (the reliability layer decides reactions)."""

    FEEDBACK_TIMEOUT = "feedback_timeout"   # no valid Status for feedback_timeout_s
    TRACKING_ERROR = "tracking_error"       # feedback behind what the servo could do, too long
    SERVO_UNHEALTHY = "servo_unhealthy"     # servo NodeStatus health WARNING/ERROR/CRITICAL
    SERVO_OFFLINE = "servo_offline"         # no servo NodeStatus for 3 s, or mode OFFLINE
    BUS_ERROR = "bus_error"                 # send/receive failure or CAN error frames
    FEEDBACK_IMPLAUSIBLE = "feedback_implausible"  # a Status beyond the angle or rate the servo has


@dataclass(frozen=True)
class CanServoConfig:
    """DroneCAN servo link parameters (YAML section `can_servo:`); defaults follow ArduPilot."""

    node_id: int = 10                 # our DroneCAN node ID
    servo_node_id: int = 20           # the rudder servo's node ID
    actuator_id: int = 0              # Command.actuator_id (ArduPilot: servo channel + 1)
    command_type: Literal["unitless", "position"] = "unitless"  # unitless: -1..1 of angle_max
    command_rate_hz: float = 50.0     # ArduPilot CAN_Dx_UC_SRV_RT default
    # periodic: ArrayCommand at command_rate_hz (the boat); on_step: one right after each
    # control step and none otherwise (lockstep SITL: the simulator takes the first command
    # after a sample as the answer to it, so no periodic repeat may come between; docs/sitl.md)
    command_timing: Literal["periodic", "on_step"] = "periodic"
    command_priority: int = 8         # CANARD_TRANSFER_PRIORITY_HIGH, as ArduPilot
    node_status_priority: int = 31
    safety_rate_hz: float = 2.0       # SafetyState + ArmingStatus, as ArduPilot
    safety_priority: int = 24
    service_priority: int = 30        # GetNodeInfo requests/responses
    starboard_positive: bool = True   # wire angle sign: True = positive is starboard rudder
    feedback_timeout_s: float = 0.5   # no Status this long -> FEEDBACK_TIMEOUT
    servo_offline_timeout_s: float = 3.0  # NodeStatus OFFLINE_TIMEOUT_MS
    tracking_tolerance_deg: float = 2.0   # allowed lag behind a rate-limited servo model
    tracking_slack_s: float = 1.0     # ...for this long before TRACKING_ERROR
    bus_error_hold_s: float = 1.0     # BUS_ERROR stays this long after the last error
    feedback_angle_margin_deg: float = 2.0   # a Status beyond the angle limit + this is implausible
    feedback_rate_factor: float = 1.5        # ... or moving faster than this x the rate limit
    feedback_jump_margin_deg: float = 1.0    # ... plus this (receipt jitter, quantisation)
    implausible_hold_s: float = 2.0   # FEEDBACK_IMPLAUSIBLE stays this long after the last one
    node_name: str = "org.shipautopilot.autopilot"

    def __post_init__(self) -> None:
        for name in ("node_id", "servo_node_id"):
            if not 1 <= getattr(self, name) <= 125:
                raise ConfigError(f"can_servo.{name}={getattr(self, name)}: expected 1..125")
        if self.node_id == self.servo_node_id:
            raise ConfigError("can_servo.node_id and servo_node_id must differ")
        if not 0 <= self.actuator_id <= 255:
            raise ConfigError(f"can_servo.actuator_id={self.actuator_id}: expected 0..255")
        for name in ("command_priority", "node_status_priority", "safety_priority",
                     "service_priority"):
            if not 0 <= getattr(self, name) <= 31:
                raise ConfigError(f"can_servo.{name}={getattr(self, name)}: expected 0..31")
        if self.command_timing not in ("periodic", "on_step"):
            raise ConfigError(f"can_servo.command_timing={self.command_timing!r}: expected periodic|on_step")
        if not 1.0 <= self.command_rate_hz <= 200.0:
            raise ConfigError(f"can_servo.command_rate_hz={self.command_rate_hz}: expected 1..200")
        if not 0.1 <= self.safety_rate_hz <= 10.0:
            raise ConfigError(f"can_servo.safety_rate_hz={self.safety_rate_hz}: expected 0.1..10")
        if not 1.0 <= self.feedback_rate_factor <= 10.0:
            raise ConfigError(f"can_servo.feedback_rate_factor={self.feedback_rate_factor}: expected 1..10")
        for name in ("feedback_timeout_s", "servo_offline_timeout_s", "tracking_slack_s",
                     "bus_error_hold_s", "tracking_tolerance_deg", "feedback_angle_margin_deg",
                     "feedback_jump_margin_deg", "implausible_hold_s"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"can_servo.{name}={getattr(self, name)}: expected > 0")


@dataclass
class CanServoStats:
    """Counters of the link (telemetry); `rx` counts every received frame."""

    rx: RxCounters = field(default_factory=RxCounters)
    rx_undecodable: int = 0           # datagrams the interface could not unpack
    rx_status: int = 0                # Status of our actuator with a position
    rx_status_other: int = 0          # Status of another actuator, or position NaN
    rx_status_implausible: int = 0    # Status of our actuator beyond the servo's angle or rate
    rx_servo_node_status: int = 0
    tx_commands: int = 0
    tx_node_status: int = 0
    tx_safety: int = 0                # SafetyState + ArmingStatus
    tx_node_info: int = 0             # GetNodeInfo responses and requests
    tx_errors: int = 0
    bus_errors: int = 0               # tx/rx failures and error frames
    handler_errors: int = 0           # decoded transfers whose handling raised (dropped)
    commands_nonfinite: int = 0       # upstream commands replaced by the last finite one
    commands_clamped: int = 0         # encodings the limit clamp changed
    faults_raised: int = 0            # faults that became active (each raise once)
    last_command_tx_s: float | None = None   # clock time of the last ArrayCommand sent
    last_command_wire: float | None = None   # its value as encoded (unitless or rad)


def angle_to_wire(angle_rad: float, limits: ServoLimits, command_type: str,
                  starboard_positive: bool) -> float:
    """Clamp a rudder angle to the limits and convert to the ArrayCommand value (pure).

    Args:
        angle_rad: demanded rudder angle [rad], positive to starboard; any float.
        limits: the rudder's angle limit. command_type: "unitless" or "position".
        starboard_positive: wire sign convention.
    Returns:
        A finite value within [-1, 1] (unitless) or [-angle_max_rad, angle_max_rad].
    """
    a_max = limits.angle_max_rad
    angle = clamp(angle_rad, -a_max, a_max)          # NaN -> 0, +-inf -> the limit
    value = angle if starboard_positive else -angle
    if command_type == "unitless":
        return clamp(value / a_max, -1.0, 1.0)
    return clamp(value, -a_max, a_max)


def wire_to_angle(position_rad: float, starboard_positive: bool) -> float:
    """Status.position [rad] in the wire convention -> rudder angle [rad], positive starboard."""
    return position_rad if starboard_positive else -position_rad


class CanServoAdapter:
    """Autopilot side of the DroneCAN rudder link (one servo, one actuator).

    Args:
        bus: an open WireBus (see autopilot.links.can_bus.open_bus); closed by close().
        cfg: link parameters. limits: the rudder limits the command is clamped to (and
            the servo model the tracking check uses). clock: time source for `start()`
            and `command()` bookkeeping; `service(now_s)` takes time as an argument.
        servo_clock: the clock the servo's motion is physical in, for the rate plausibility
            of its feedback (None: the wall time given to service(); in SITL the simulated
            servo turns at its rate in simulator time, so app.py passes the control clock).
    """

    def __init__(self, bus: WireBus, cfg: CanServoConfig, limits: ServoLimits,
                 clock: Clock, servo_clock: Clock | None = None) -> None:
        self._bus = bus
        self.cfg = cfg
        self.limits = limits
        self._clock = clock
        self._servo_clock = servo_clock
        self._last_plausible_servo_s: float | None = None   # servo_clock time of the last plausible Status
        self._last_plausible_wall_s: float | None = None    # ... and the time given to service() then
        # servo clock seconds per second of service() time, measured over >= 0.25 s windows (SITL
        # free-running: the simulator's speed-up; 1 until measured, and on the boat)
        self._speedup = 1.0
        self._speedup_anchor: tuple[float, float] | None = None
        self._lock = threading.RLock()
        self._stats = CanServoStats()
        self._rx = wire.Receiver(cfg.node_id, self._accept, self._stats.rx)
        self._tids = wire.TransferIdCounter()
        self._closed = False
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        # command
        self._desired_rad = 0.0
        self._commanding = False
        self._cmd_msg: Any = None         # the ArrayCommand, built once (_send_command)
        # timing
        self._t0_s: float | None = None
        self._next_cmd_s = 0.0
        self._next_node_status_s = 0.0
        self._next_safety_s = 0.0
        self._last_model_s: float | None = None
        # servo
        self._feedback: RudderFeedback | None = None
        self._expected_rad: float | None = None   # rate-limited model of the servo
        self._servo_health: int | None = None
        self._servo_mode: int | None = None
        self._servo_uptime_s: int | None = None
        self._last_servo_status_s: float | None = None
        self.servo_name: str | None = None
        self._node_info_requested = False
        # faults
        self._faults: frozenset[CanServoFault] = frozenset()
        self._track_bad_since_s: float | None = None
        self._last_bus_error_s: float | None = None
        self._last_implausible_s: float | None = None
        self._last_implausible_log_s = -math.inf
        self._model_rad: float | None = None      # rate-limited model of the command (control_feedback)
        self._model_stamp_s = 0.0

    # -- public API ----------------------------------------------------------------------

    def command(self, angle_rad: float) -> None:
        """Set the rudder demand [rad], positive to starboard; sent at the command rate, or
        at once with `command_timing: on_step` (the control step calls this once per step).

        Any float is accepted: it is clamped to the limits before encoding; a NaN keeps
        the last finite demand (counted in stats.commands_nonfinite).
        """
        with self._lock:
            if math.isnan(angle_rad):
                self._stats.commands_nonfinite += 1
            else:
                if math.isinf(angle_rad):
                    self._stats.commands_nonfinite += 1
                self._desired_rad = float(angle_rad)
            self._commanding = True
            if self.cfg.command_timing == "on_step" and not self._closed:
                self._send_command(self._clock.now())

    def release(self) -> None:
        """Stop sending ArrayCommand (deliberately); the servo's own timeout then applies."""
        with self._lock:
            self._commanding = False

    @property
    def commanded_rad(self) -> float:
        """The demand as it goes on the wire, clamped [rad], positive to starboard."""
        a_max = self.limits.angle_max_rad
        return clamp(self._desired_rad, -a_max, a_max)

    @property
    def feedback(self) -> RudderFeedback | None:
        """The servo's last reported angle with its receipt stamp, or None before any."""
        return self._feedback

    @property
    def control_feedback(self) -> RudderFeedback | None:
        """The rudder applied as the controller should take it (module doc): the servo's
        feedback, or while FEEDBACK_IMPLAUSIBLE the rate-limited model of the command with
        healthy False; None before any feedback."""
        fb = self._feedback
        if fb is None or CanServoFault.FEEDBACK_IMPLAUSIBLE not in self._faults or self._model_rad is None:
            return fb
        return RudderFeedback(self._model_rad, self._model_stamp_s, healthy=False)

    @property
    def faults(self) -> frozenset[CanServoFault]:
        """The faults active at the last service()/poll()."""
        return self._faults

    @property
    def stats(self) -> CanServoStats:
        """A snapshot of the counters."""
        with self._lock:
            self._stats.rx_undecodable = self._bus.undecodable
            return dataclasses.replace(self._stats, rx=dataclasses.replace(self._stats.rx))

    @property
    def servo_health(self) -> int | None:
        """The servo's NodeStatus health (0 OK .. 3 CRITICAL), None before any."""
        return self._servo_health

    def poll(self, now_s: float) -> None:
        """Drain received frames (non-blocking) and update feedback and faults.

        Args:
            now_s: clock time [s]; receipt stamp of whatever arrives now.
        """
        with self._lock:
            self._begin(now_s)
            self._drain(now_s)
            self._update_faults(now_s)

    def service(self, now_s: float) -> None:
        """One non-blocking cycle for the main loop (call at 50-100 Hz).

        Drains received frames, sends what is due (command, NodeStatus, SafetyState,
        ArmingStatus, GetNodeInfo answers) and updates the faults.

        Args:
            now_s: clock time [s].
        """
        with self._lock:
            self._begin(now_s)
            self._drain(now_s)
            self._send_due(now_s)
            self._update_faults(now_s)

    def wait(self, timeout_s: float) -> bool:
        """Block up to timeout_s [s] for a received frame (tools and tests; not for the
        main loop). Returns True if one is waiting."""
        try:
            return self._bus.wait(timeout_s)
        except CanBusError as err:
            with self._lock:
                self._bus_error(self._clock.now(), err)
            return False

    def start(self, rate_hz: float = 100.0) -> None:
        """Run service() in a background thread at rate_hz, timed by the clock."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(1.0 / rate_hz,),
                                        name="can-servo", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the background thread (if running)."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._thread = None

    def close(self) -> None:
        """Stop the thread, close the bus and log the counters; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self.stop()
        stats = dataclasses.asdict(self.stats)
        self._bus.close()
        log.info("can servo stats: %s", json.dumps(stats, sort_keys=True))

    def __enter__(self) -> "CanServoAdapter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals -----------------------------------------------------------------------

    def _run(self, period_s: float) -> None:
        next_s = self._clock.now()
        while not self._stop.is_set():
            self.service(self._clock.now())
            next_s += period_s
            now = self._clock.now()
            if next_s < now:
                next_s = now
            self.wait(min(next_s - now, period_s))

    def _begin(self, now_s: float) -> None:
        if self._t0_s is None:
            self._t0_s = now_s
            self._next_cmd_s = self._next_node_status_s = self._next_safety_s = now_s

    def _accept(self, cid: CanId) -> bool:
        if cid.service:
            return cid.dest_node_id == self.cfg.node_id and \
                cid.data_type_id == wire.STID_GET_NODE_INFO and \
                (cid.request or cid.source_node_id == self.cfg.servo_node_id)
        return cid.source_node_id == self.cfg.servo_node_id and \
            cid.data_type_id in (wire.DTID_ACTUATOR_STATUS, wire.DTID_NODE_STATUS)

    def _drain(self, now_s: float, max_frames: int = 1000) -> None:
        for _ in range(max_frames):
            try:
                msg = self._bus.recv(0.0)
            except CanBusError as err:
                self._bus_error(now_s, err)
                return
            if msg is None:
                return
            if msg.is_error_frame:
                self._stats.bus_errors += 1
                self._last_bus_error_s = now_s
            got = self._rx.feed(msg, now_s)
            if got is None:
                continue
            try:
                self._handle(got, now_s)
            except Exception:   # noqa: BLE001  (a decoded payload we cannot read: counted)
                self._stats.handler_errors += 1
                if self._stats.handler_errors == 1 or self._stats.handler_errors % 100 == 0:
                    log.exception("CAN transfer from node %d not handled (%d so far)",
                                  got.can_id.source_node_id, self._stats.handler_errors)

    def _handle(self, got: Received, now_s: float) -> None:
        cid = got.can_id
        if cid.service:
            if cid.request:
                self._answer_node_info(cid, got.transfer_id, now_s)
            else:
                self.servo_name = str(got.payload.name)
            return
        if cid.data_type_id == wire.DTID_ACTUATOR_STATUS:
            st = got.payload
            pos = float(st.position)
            if int(st.actuator_id) != self.cfg.actuator_id or not math.isfinite(pos):
                self._stats.rx_status_other += 1
                return
            angle = wire_to_angle(pos, self.cfg.starboard_positive)
            why = self._implausible(angle, now_s)
            if why:
                self._stats.rx_status_implausible += 1
                self._last_implausible_s = now_s
                if now_s - self._last_implausible_log_s >= 5.0:
                    self._last_implausible_log_s = now_s
                    log.warning("servo Status %.4g rad rejected: %s (%d so far)", angle, why,
                                self._stats.rx_status_implausible)
                return
            self._stats.rx_status += 1
            healthy = self._servo_health in (None, wire.HEALTH_OK)
            self._feedback = RudderFeedback(angle, now_s, healthy)
        elif cid.data_type_id == wire.DTID_NODE_STATUS:
            ns = got.payload
            self._stats.rx_servo_node_status += 1
            self._servo_health = int(ns.health)
            self._servo_mode = int(ns.mode)
            self._servo_uptime_s = int(ns.uptime_sec)
            self._last_servo_status_s = now_s
            if not self._node_info_requested:
                self._node_info_requested = True
                self._send(wire.make_node_info_request(), self.cfg.service_priority,
                           ("req", wire.STID_GET_NODE_INFO, self.cfg.servo_node_id), now_s,
                           dest=self.cfg.servo_node_id, request=True, counter="tx_node_info")

    def _implausible(self, angle_rad: float, now_s: float) -> str:
        """Why a Status angle [rad] cannot be the servo's (module doc), or "" when it can."""
        cfg, lim = self.cfg, self.limits
        if abs(angle_rad) > lim.angle_max_rad + math.radians(cfg.feedback_angle_margin_deg):
            return f"beyond the {lim.angle_max_deg:g} deg limit"
        fb = self._feedback
        t = self._servo_clock.now() if self._servo_clock is not None else now_s
        # a servo clock of its own that has not moved since the last plausible Status (SITL: the
        # control clock follows the simulator's position frames, and Status arrives between
        # them) cannot time the motion alone: judging it with dt = 0 called a real servo 'faster
        # than it can' (seen at the start of SITL runs); the wall time between the receipts at
        # the measured speed-up times it then
        standing = self._servo_clock is not None and t == self._last_plausible_servo_s
        if fb is not None and self._last_plausible_servo_s is not None:
            dt = 0.0 if standing else max(t - self._last_plausible_servo_s, 0.0)
            if self._servo_clock is not None and self._last_plausible_wall_s is not None:
                # the servo clock (the newest position frame) may lag the servo's own time by
                # the frames not yet read, and more so under load: a free-running simulator's
                # Status is of its newest instant. Time the motion by the wall time between the
                # receipts at the measured speed-up too (a loaded host put AUTO to HOLD on
                # 'moved 2.0 deg in 0.100 s'; docs/sitl.md, "Limits")
                dt = max(dt, (now_s - self._last_plausible_wall_s) * self._speedup)
            allowed = cfg.feedback_rate_factor * lim.rate_max_rad_s * dt + math.radians(cfg.feedback_jump_margin_deg)
            if abs(angle_rad - fb.angle_rad) > allowed:
                return (f"moved {math.degrees(angle_rad - fb.angle_rad):.1f} deg in {dt:.3f} s, "
                        f"faster than the {lim.rate_max_deg_s:g} deg/s servo")
        self._last_plausible_servo_s = t
        self._last_plausible_wall_s = now_s
        if self._servo_clock is not None:
            anchor = self._speedup_anchor
            if anchor is None or now_s < anchor[0]:
                self._speedup_anchor = (now_s, t)
            elif now_s - anchor[0] >= 0.25:
                self._speedup = max((t - anchor[1]) / (now_s - anchor[0]), 1.0)
                self._speedup_anchor = (now_s, t)
        return ""

    def _answer_node_info(self, cid: CanId, transfer_id: int, now_s: float) -> None:
        health = wire.HEALTH_WARNING if self._faults else wire.HEALTH_OK
        resp = wire.make_node_info_response(self.cfg.node_name, now_s - (self._t0_s or now_s),
                                            health, wire.MODE_OPERATIONAL)
        # A response reuses the request's transfer ID.
        frames = wire.encode_transfer(resp, self.cfg.node_id, transfer_id, cid.priority,
                                      dest_node_id=cid.source_node_id, request=False)
        self._send_frames(frames, now_s, "tx_node_info")

    def _send(self, payload: object, priority: int, key: tuple, now_s: float,
              dest: int | None = None, request: bool = False, counter: str = "") -> bool:
        frames = wire.encode_transfer(payload, self.cfg.node_id, self._tids.next(*key),
                                      priority, dest_node_id=dest, request=request)
        return self._send_frames(frames, now_s, counter)

    def _send_frames(self, frames: list, now_s: float, counter: str) -> bool:
        try:
            for f in frames:
                self._bus.send(f)
        except CanBusError as err:
            self._stats.tx_errors += 1
            self._bus_error(now_s, err)
            return False
        if counter:
            setattr(self._stats, counter, getattr(self._stats, counter) + 1)
        return True

    def _bus_error(self, now_s: float, err: Exception) -> None:
        self._stats.bus_errors += 1
        if self._last_bus_error_s is None or now_s - self._last_bus_error_s > 5.0:
            log.warning("CAN bus error: %s", err)
        self._last_bus_error_s = now_s

    def _send_due(self, now_s: float) -> None:
        cfg = self.cfg
        if self._commanding and cfg.command_timing == "periodic" and now_s >= self._next_cmd_s:
            self._next_cmd_s = _next_due(self._next_cmd_s, 1.0 / cfg.command_rate_hz, now_s)
            self._send_command(now_s)
        if now_s >= self._next_node_status_s:
            self._next_node_status_s = _next_due(self._next_node_status_s, 1.0, now_s)
            health = wire.HEALTH_WARNING if self._faults else wire.HEALTH_OK
            msg = wire.make_node_status(now_s - (self._t0_s or now_s), health,
                                        wire.MODE_OPERATIONAL)
            self._send(msg, cfg.node_status_priority, ("msg", wire.DTID_NODE_STATUS), now_s,
                       counter="tx_node_status")
        if now_s >= self._next_safety_s:
            self._next_safety_s = _next_due(self._next_safety_s, 1.0 / cfg.safety_rate_hz, now_s)
            # ArduPilot forces SAFETY_OFF while outputs are active; we are "armed" while
            # commanding, so an AP_Periph servo node will drive its output.
            active = self._commanding
            self._send(wire.make_safety_state(wire.SAFETY_OFF if active else wire.SAFETY_ON),
                       cfg.safety_priority, ("msg", wire.DTID_SAFETY_STATE), now_s,
                       counter="tx_safety")
            self._send(wire.make_arming_status(wire.ARMING_FULLY_ARMED if active
                                               else wire.ARMING_DISARMED),
                       cfg.safety_priority, ("msg", wire.DTID_ARMING_STATUS), now_s,
                       counter="tx_safety")

    def _send_command(self, now_s: float) -> None:
        """One ArrayCommand with the present demand, clamped (module doc)."""
        cfg = self.cfg
        value = angle_to_wire(self._desired_rad, self.limits, cfg.command_type, cfg.starboard_positive)
        if abs(self.commanded_rad - self._desired_rad) > 0.0:
            self._stats.commands_clamped += 1
        ctype = wire.COMMAND_TYPE_UNITLESS if cfg.command_type == "unitless" else wire.COMMAND_TYPE_POSITION
        # One ArrayCommand reused, its one entry set in place: building a pydronecan message
        # costs 3-4x setting its fields (as the servo node's Status, docs/can.md section 8)
        msg = self._cmd_msg
        if msg is None:
            msg = self._cmd_msg = wire.make_array_command([(cfg.actuator_id, ctype, value)])
        else:
            entry = msg.commands[0]
            entry.actuator_id = cfg.actuator_id
            entry.command_type = ctype
            entry.command_value = value
        if self._send(msg, cfg.command_priority, ("msg", wire.DTID_ARRAY_COMMAND), now_s,
                      counter="tx_commands"):
            self._stats.last_command_tx_s = now_s
            self._stats.last_command_wire = value

    def _update_faults(self, now_s: float) -> None:
        cfg = self.cfg
        t0 = self._t0_s if self._t0_s is not None else now_s
        faults: set[CanServoFault] = set()
        fb = self._feedback
        fb_stamp = fb.stamp_s if fb is not None else t0
        stale = now_s - fb_stamp > cfg.feedback_timeout_s
        if stale:
            faults.add(CanServoFault.FEEDBACK_TIMEOUT)
        ns_stamp = self._last_servo_status_s if self._last_servo_status_s is not None else t0
        if now_s - ns_stamp > cfg.servo_offline_timeout_s or self._servo_mode == wire.MODE_OFFLINE:
            faults.add(CanServoFault.SERVO_OFFLINE)
        elif self._servo_health not in (None, wire.HEALTH_OK):
            faults.add(CanServoFault.SERVO_UNHEALTHY)
        if self._last_bus_error_s is not None and \
                now_s - self._last_bus_error_s <= cfg.bus_error_hold_s:
            faults.add(CanServoFault.BUS_ERROR)
        if self._tracking_bad(now_s, fb, stale):
            faults.add(CanServoFault.TRACKING_ERROR)
        if self._last_implausible_s is not None and \
                now_s - self._last_implausible_s <= cfg.implausible_hold_s:
            faults.add(CanServoFault.FEEDBACK_IMPLAUSIBLE)
        self._step_model(now_s, fb, CanServoFault.FEEDBACK_IMPLAUSIBLE in faults)
        new = frozenset(faults)
        if new != self._faults:
            self._stats.faults_raised += len(new - self._faults)
            for f in new - self._faults:
                log.warning("CAN servo fault raised: %s", f.value)
            for f in self._faults - new:
                log.info("CAN servo fault cleared: %s", f.value)
            self._faults = new

    def _step_model(self, now_s: float, fb: RudderFeedback | None, implausible: bool) -> None:
        """Advance the command model: anchored at the feedback while it is trusted, else
        slewing toward the command at the rate limit (what a healthy servo would do)."""
        dt = max(now_s - self._model_stamp_s, 0.0)
        self._model_stamp_s = now_s
        if fb is None:
            return
        if not implausible or self._model_rad is None:
            self._model_rad = fb.angle_rad
            return
        lim = self.limits
        step = lim.rate_max_rad_s * dt
        target = self.commanded_rad if self._commanding else self._model_rad
        self._model_rad = clamp(self._model_rad + clamp(target - self._model_rad, -step, step),
                                -lim.angle_max_rad, lim.angle_max_rad)

    def _tracking_bad(self, now_s: float, fb: RudderFeedback | None, stale: bool) -> bool:
        """Feedback farther from the command than a rate-limited servo model (started
        from the feedback) would be, by more than the tolerance, for longer than the slack.
        A faster servo than the model never trips it."""
        dt = 0.0 if self._last_model_s is None else max(now_s - self._last_model_s, 0.0)
        self._last_model_s = now_s
        if fb is None or stale:
            self._expected_rad = None
            self._track_bad_since_s = None
            return False
        if self._expected_rad is None or not self._commanding:
            self._expected_rad = fb.angle_rad
            self._track_bad_since_s = None
            return False
        cmd = self.commanded_rad
        lim = self.limits
        step = clamp(cmd - self._expected_rad, -lim.rate_max_rad_s * dt, lim.rate_max_rad_s * dt)
        self._expected_rad += step
        lag = abs(cmd - fb.angle_rad) - abs(cmd - self._expected_rad)
        if lag <= math.radians(self.cfg.tracking_tolerance_deg):
            self._track_bad_since_s = None
            return False
        if self._track_bad_since_s is None:
            self._track_bad_since_s = now_s
        return now_s - self._track_bad_since_s >= self.cfg.tracking_slack_s


def _next_due(prev_due_s: float, period_s: float, now_s: float) -> float:
    """Next deadline on a fixed grid; after a long stall, restart from now (no bursts)."""
    nxt = prev_due_s + period_s
    return nxt if nxt > now_s else now_s + period_s
