"""A simulated DroneCAN rudder servo node (the steering gear, seen from the CAN bus).

The node follows `uavcan.equipment.actuator.ArrayCommand` entries for its actuator id
(both COMMAND_TYPE_UNITLESS, -1..+1 of the full rudder angle, and COMMAND_TYPE_POSITION,
radians) through `sim_bridge.servo.RudderServo` (rate and angle limits of the vessel
file), and publishes `uavcan.equipment.actuator.Status` (at `status_rate_hz` >= 20 Hz,
and right after each accepted command so the autopilot sees it react without waiting a
period), `uavcan.protocol.NodeStatus` at 1 Hz, and answers `uavcan.protocol.GetNodeInfo`.

Command timeout (docs/can.md): when no valid command arrived for `command_timeout_s`,
the node reports NodeStatus health WARNING with vendor code bit 0 set, until commands
return, and does what `on_command_loss` says:

- "hold" (default): it stops moving where it is, as steering gears do (IMO resolution
  MSC.137(76) asks a steering gear to keep its rudder; a lost link shows in the track
  without a manoeuvre of the simulator's own);
- "centre": it returns to amidships at its rate limit (the servo's own last defence when
  the autopilot dies without a word: SIGKILL, power cut; docs/reliability.md).

Time is passed in: `service(now_s, dt)` drains the bus, applies commands, steps the
servo by dt and publishes what is due, so the full simulator can embed the node and
step it in lockstep; `run()` is the standalone loop (sim-bridge servo).

Fault injection (tests): "stuck" (ignores commands, angle frozen, still reports),
"slow" (rate reduced by `slow_rate_factor`), "silent" (no Status; NodeStatus continues).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import threading
from dataclasses import dataclass, field
from typing import Literal

from autopilot import dronecan_wire as wire
from autopilot.clock import Clock
from autopilot.configio import ConfigError
from autopilot.dronecan_wire import CanBusError, CanId, Received, RxCounters, WireBus
from autopilot.types import ServoLimits
from autopilot.units import clamp
from sim_bridge.servo import RudderServo

log = logging.getLogger(__name__)

Fault = Literal["none", "stuck", "slow", "silent"]
VENDOR_CODE_COMMAND_TIMEOUT = 0x0001


@dataclass(frozen=True)
class CanServoNodeConfig:
    """Simulated servo node parameters."""

    node_id: int = 20
    autopilot_node_id: int | None = 10   # accept commands only from this node (None: any)
    actuator_id: int = 0
    status_rate_hz: float = 20.0          # periodic Status (>= 20 Hz)
    status_on_command: bool = True        # also publish Status right after each command
    status_priority: int = 24             # as AP_Periph
    node_status_priority: int = 31
    command_timeout_s: float = 0.5        # then on_command_loss, health WARNING
    on_command_loss: Literal["hold", "centre"] = "hold"   # keep the angle, or go amidships at the rate
    starboard_positive: bool = True       # wire sign convention (must match the autopilot)
    fault: Fault = "none"
    fault_after_s: float = 0.0            # fault becomes active this long after start
    slow_rate_factor: float = 0.3         # "slow": rate limit times this
    node_name: str = "org.shipautopilot.sim_rudder_servo"

    def __post_init__(self) -> None:
        if not 1 <= self.node_id <= 125:
            raise ConfigError(f"servo node_id={self.node_id}: expected 1..125")
        if not 0 <= self.actuator_id <= 255:
            raise ConfigError(f"servo actuator_id={self.actuator_id}: expected 0..255")
        if not 20.0 <= self.status_rate_hz <= 200.0:
            raise ConfigError(f"status_rate_hz={self.status_rate_hz}: expected 20..200")
        if not self.command_timeout_s > 0.0:
            raise ConfigError(f"command_timeout_s={self.command_timeout_s}: expected > 0")
        if not 0.0 < self.slow_rate_factor < 1.0:
            raise ConfigError(f"slow_rate_factor={self.slow_rate_factor}: expected (0, 1)")
        if self.on_command_loss not in ("hold", "centre"):
            raise ConfigError(f"on_command_loss={self.on_command_loss!r}: expected hold|centre")
        if self.fault not in ("none", "stuck", "slow", "silent"):
            raise ConfigError(f"fault={self.fault!r}: expected none|stuck|slow|silent")


@dataclass
class CanServoNodeStats:
    """Counters of the simulated node."""

    rx: RxCounters = field(default_factory=RxCounters)
    rx_undecodable: int = 0
    commands: int = 0                 # accepted command entries for our actuator
    commands_other_actuator: int = 0
    commands_rejected: int = 0        # non-finite/absurd values, unsupported command types
    rx_safety: int = 0                # SafetyState / ArmingStatus seen
    tx_status: int = 0
    tx_node_status: int = 0
    tx_node_info: int = 0
    tx_errors: int = 0
    timeouts: int = 0                 # command timeouts entered


class CanServoNode:
    """Simulated DroneCAN rudder servo.

    Args:
        bus: an open WireBus (closed by close()).
        cfg: node parameters. limits: the vessel file's servo limits.
    """

    def __init__(self, bus: WireBus, cfg: CanServoNodeConfig, limits: ServoLimits) -> None:
        self._bus = bus
        self.cfg = cfg
        self.limits = limits
        self.servo = RudderServo(limits)
        self._stats = CanServoNodeStats()
        self._rx = wire.Receiver(cfg.node_id, self._accept, self._stats.rx)
        self._tids = wire.TransferIdCounter()
        self._t0_s: float | None = None
        self._next_status_s = 0.0
        self._next_node_status_s = 0.0
        self._last_command_s: float | None = None
        self._timed_out = False
        self._new_command = False
        self._speed_rad_s = 0.0
        self._status_msg = wire.make_status(cfg.actuator_id, 0.0)
        self.safety_off: bool | None = None   # last SafetyState seen (None: none yet)
        self.armed: bool | None = None
        self._closed = False

    # -- public ----------------------------------------------------------------------

    @property
    def angle_rad(self) -> float:
        """Actual rudder angle [rad], positive to starboard."""
        return self.servo.angle_rad

    @property
    def timed_out(self) -> bool:
        """True while holding because commands stopped."""
        return self._timed_out

    @property
    def stats(self) -> CanServoNodeStats:
        """A snapshot of the counters."""
        self._stats.rx_undecodable = self._bus.undecodable
        return dataclasses.replace(self._stats, rx=dataclasses.replace(self._stats.rx))

    @property
    def commands(self) -> int:
        """Accepted command entries so far: stats.commands without the snapshot (the lockstep
        loop asks after every frame; a snapshot copies two dataclasses)."""
        return self._stats.commands

    def fault_active(self, now_s: float) -> Fault:
        """The injected fault in effect at now_s [s]."""
        if self.cfg.fault == "none" or self._t0_s is None:
            return "none"
        return self.cfg.fault if now_s - self._t0_s >= self.cfg.fault_after_s else "none"

    def service(self, now_s: float, dt: float) -> None:
        """Drain the bus, apply commands, step the servo by dt [s], publish what is due.

        Args:
            now_s: clock time [s]. dt: time since the previous call [s], >= 0.
        """
        if self._t0_s is None:
            self._t0_s = now_s
            self._next_status_s = self._next_node_status_s = now_s
        self._drain(now_s)
        self._check_timeout(now_s)
        fault = self.fault_active(now_s)
        self._move(dt, fault)
        self._publish(now_s, fault)

    def advance_servo(self, now_s: float, dt: float) -> None:
        """Step the servo by dt [s] toward its present command, without reading the bus or
        publishing (a part of a plant step before a command that has just arrived).

        Args:
            now_s: clock time [s] (for the injected fault in effect). dt: duration [s], >= 0.
        """
        self._move(dt, self.fault_active(now_s))

    def wait(self, timeout_s: float) -> bool:
        """Block up to timeout_s [s] until a frame is waiting on the bus (then service())."""
        return self._bus.wait(timeout_s)

    def _move(self, dt: float, fault: Fault) -> None:
        before = self.servo.angle_rad
        if fault == "stuck":
            pass
        elif fault == "slow":
            self.servo.step(max(dt, 0.0) * self.cfg.slow_rate_factor)
        else:
            self.servo.step(max(dt, 0.0))
        if dt > 0.0:
            self._speed_rad_s = (self.servo.angle_rad - before) / dt

    def fileno(self) -> int | None:
        """The bus's descriptor, for a loop that waits on it (None: the interface has none);
        a frame arriving there is a command to answer: call service() then (Status at once)."""
        return self._bus.fileno()

    def run(self, clock: Clock, stop: threading.Event | None = None,
            duration_s: float | None = None, tick_hz: float = 200.0) -> None:
        """Standalone loop: wake on every frame or at tick_hz, and service().

        Args:
            clock: time source. stop: set it to end the loop. duration_s: end after this.
            tick_hz: minimum service rate [Hz].
        """
        stop = stop or threading.Event()
        period = 1.0 / tick_hz
        last = clock.now()
        end = None if duration_s is None else last + duration_s
        self.service(last, 0.0)
        while not stop.is_set():
            now = clock.now()
            if end is not None and now >= end:
                break
            try:
                self._bus.wait(period)
            except CanBusError as err:
                log.warning("servo node: %s", err)
                stop.wait(period)
            now = clock.now()
            self.service(now, now - last)
            last = now

    def close(self) -> None:
        """Close the bus; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._bus.close()

    def __enter__(self) -> "CanServoNode":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals -------------------------------------------------------------------

    def _accept(self, cid: CanId) -> bool:
        if cid.service:
            return cid.dest_node_id == self.cfg.node_id and cid.request and \
                cid.data_type_id == wire.STID_GET_NODE_INFO
        if cid.data_type_id == wire.DTID_ARRAY_COMMAND:
            return self.cfg.autopilot_node_id is None or \
                cid.source_node_id == self.cfg.autopilot_node_id
        if cid.data_type_id in (wire.DTID_SAFETY_STATE, wire.DTID_ARMING_STATUS):
            return self.cfg.autopilot_node_id is None or \
                cid.source_node_id == self.cfg.autopilot_node_id
        return False

    def _drain(self, now_s: float, max_frames: int = 1000) -> None:
        for _ in range(max_frames):
            try:
                msg = self._bus.recv(0.0)
            except CanBusError as err:
                log.warning("servo node: %s", err)
                return
            if msg is None:
                return
            got = self._rx.feed(msg, now_s)
            if got is not None:
                self._handle(got, now_s)

    def _handle(self, got: Received, now_s: float) -> None:
        cid = got.can_id
        if cid.service:
            self._answer_node_info(cid, got.transfer_id, now_s)
            return
        if cid.data_type_id == wire.DTID_SAFETY_STATE:
            self._stats.rx_safety += 1
            self.safety_off = int(got.payload.status) == wire.SAFETY_OFF
            return
        if cid.data_type_id == wire.DTID_ARMING_STATUS:
            self._stats.rx_safety += 1
            self.armed = int(got.payload.status) == wire.ARMING_FULLY_ARMED
            return
        for actuator_id, ctype, value in wire.array_command_entries(got.payload):
            if actuator_id != self.cfg.actuator_id:
                self._stats.commands_other_actuator += 1
                continue
            angle = self._command_angle(ctype, value)
            if angle is None:
                self._stats.commands_rejected += 1
                continue
            self._stats.commands += 1
            self._last_command_s = now_s
            self._new_command = True
            if self._timed_out:
                log.info("servo node: commands back")
                self._timed_out = False
            if self.fault_active(now_s) != "stuck":
                self.servo.command(angle)

    def _command_angle(self, ctype: int, value: float) -> float | None:
        """Command entry -> rudder angle [rad], positive starboard; None if unusable."""
        if not math.isfinite(value):
            return None
        if ctype == wire.COMMAND_TYPE_UNITLESS:
            wire_rad = clamp(value, -1.0, 1.0) * self.limits.angle_max_rad
        elif ctype == wire.COMMAND_TYPE_POSITION:
            if abs(value) > math.pi:          # not a rudder angle (pydronecan saturates inf
                return None                   # to float16's 65504): refuse, do not clamp
            wire_rad = value
        else:
            return None
        return wire_rad if self.cfg.starboard_positive else -wire_rad

    def _check_timeout(self, now_s: float) -> None:
        if self._last_command_s is None or self._timed_out:
            return
        if now_s - self._last_command_s > self.cfg.command_timeout_s:
            self._timed_out = True
            self._stats.timeouts += 1
            centre = self.cfg.on_command_loss == "centre"
            self.servo.command(0.0 if centre else self.servo.angle_rad)   # amidships, or hold where it is
            log.warning("servo node: no command for %.2f s, %s %.2f deg", now_s - self._last_command_s,
                        "returning to centre from" if centre else "holding",
                        math.degrees(self.servo.angle_rad))

    def _health(self) -> int:
        return wire.HEALTH_WARNING if self._timed_out else wire.HEALTH_OK

    def _publish(self, now_s: float, fault: Fault) -> None:
        cfg = self.cfg
        status_due = now_s >= self._next_status_s or (self._new_command and cfg.status_on_command)
        self._new_command = False
        if status_due and fault != "silent":
            if now_s >= self._next_status_s:
                nxt = self._next_status_s + 1.0 / cfg.status_rate_hz
                self._next_status_s = nxt if nxt > now_s else now_s + 1.0 / cfg.status_rate_hz
            self._send_status()
        if now_s >= self._next_node_status_s:
            nxt = self._next_node_status_s + 1.0
            self._next_node_status_s = nxt if nxt > now_s else now_s + 1.0
            code = VENDOR_CODE_COMMAND_TIMEOUT if self._timed_out else 0
            msg = wire.make_node_status(now_s - (self._t0_s or now_s), self._health(),
                                        wire.MODE_OPERATIONAL, code)
            self._send(msg, cfg.node_status_priority, ("msg", wire.DTID_NODE_STATUS),
                       "tx_node_status")

    def publish_status(self, now_s: float) -> None:
        """Publish a Status of the present angle now, beside the periodic ones (the SITL
        simulator's free-running loop: one at each sample's instant, docs/sitl.md), unless
        the injected fault is "silent"."""
        if self.fault_active(now_s) != "silent":
            self._send_status()

    def _send_status(self) -> None:
        sign = 1.0 if self.cfg.starboard_positive else -1.0
        # One Status object reused: building a pydronecan message costs more than
        # encoding it (latency, docs/can.md section 8).
        msg = self._status_msg
        msg.position = sign * self.servo.angle_rad
        msg.speed = sign * self._speed_rad_s
        self._send(msg, self.cfg.status_priority, ("msg", wire.DTID_ACTUATOR_STATUS), "tx_status")

    def _answer_node_info(self, cid: CanId, transfer_id: int, now_s: float) -> None:
        resp = wire.make_node_info_response(self.cfg.node_name, now_s - (self._t0_s or now_s),
                                            self._health(), wire.MODE_OPERATIONAL)
        frames = wire.encode_transfer(resp, self.cfg.node_id, transfer_id, cid.priority,
                                      dest_node_id=cid.source_node_id, request=False)
        self._send_frames(frames, "tx_node_info")

    def _send(self, payload: object, priority: int, key: tuple, counter: str) -> None:
        frames = wire.encode_transfer(payload, self.cfg.node_id, self._tids.next(*key), priority)
        self._send_frames(frames, counter)

    def _send_frames(self, frames: list, counter: str) -> None:
        try:
            for f in frames:
                self._bus.send(f)
        except CanBusError as err:
            self._stats.tx_errors += 1
            log.warning("servo node: %s", err)
            return
        setattr(self._stats, counter, getattr(self._stats, counter) + 1)
