"""Telemetry: one producer function per message, its default rate, and per-link schedules.

A producer turns a `VehicleView` (a frozen snapshot of what telemetry may show) into zero
or more dialect messages, so each is a pure function a test can call; an empty list means
"nothing to say yet" (no position, no home, no controller output). `PRODUCERS` serves
both the streams and REQUEST_MESSAGE; `DEFAULT_RATE_HZ` names the streamed messages and
their rates, which SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM change per link.

Every field is saturated into its wire type on the way out (`sat_int`, `f32`): an integer
field gets the nearest value of its range (NaN: the field's "unknown" or 0), a float field
a finite value beyond float32 becomes +-FLT_MAX, so no value from any source can raise in
an encoder (issue 9, defect 1: SOG 1e308 kn raised OverflowError in `int(vn * 100)` and
ended the process). A producer that raises anyway is counted (`Telemetry.producer_errors`)
and its message skipped.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Callable

from autopilot.failsafe import Health
from autopilot.links.mavlink.link import Link, LinkSet
from autopilot.mavlink_wire import dialect as M
from autopilot.modes.base import AUTO, MANUAL
from autopilot.types import NavState
from autopilot.units import wrap_2pi, wrap_pi

log = logging.getLogger(__name__)

FIRMWARE_VERSION = (0, 1, 0, 0)     # major, minor, patch, FIRMWARE_VERSION_TYPE (0 = DEV)
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
MAX_RATE_HZ = 50.0                  # SET_MESSAGE_INTERVAL asks above this are capped
HEARTBEAT_PERIOD_S = 1.0
NO_MISSION_TOTAL = 65535            # MISSION_CURRENT.total without a mission (UINT16_MAX)
# SYS_STATUS sensors: position fix, heading, path control (armed only), rudder servo, the
# ground-station link (our pilot input comes over it), heading control timing (armed only)
_GPS, _YAW = M.MAV_SYS_STATUS_SENSOR_GPS, M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
_XY, _MOTORS = M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL, M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
_GCS, _TIMING = M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER, M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION


@dataclass(frozen=True)
class VehicleView:
    """What telemetry shows, taken at one instant (built by the vehicle, `MavlinkVehicle.view`)."""

    sysid: int
    time_boot_ms: int                       # control clock since start, wrapped to uint32
    mode: int                               # custom_mode (Rover number)
    autonomous: bool                        # the mode steers by itself (GUIDED_ENABLED)
    armed: bool
    nav: NavState | None                    # None = no position
    position_deg: tuple[float, float] | None  # nav's lat, lon [deg] (None without nav or frame)
    home: tuple[float, float, float] | None   # lat_deg, lon_deg, alt_m
    home_local: tuple[float, float]         # home north_m, east_m in the local frame ((0, 0) unknown)
    control: Any                            # ControlOutput of the last step, or None
    target_speed_mps: float
    rudder_command_rad: float
    rudder_angle_max_rad: float
    rudder_healthy: bool
    mission_seq: int
    mission_total: int                      # real items, home excluded
    mission_state: int                      # MISSION_STATE
    link_bad_data: int = 0                  # summed over links
    link_handler_errors: int = 0
    nav_bad_data: int = 0                   # position input: rejected + transport errors
    nav_stale_events: int = 0
    health: Health | None = None            # the failsafes' view (None: no failsafes)
    signing_rejected: int | None = None     # frames the signing gate refused (None: no key)


Producer = Callable[[VehicleView], list[Any]]

INT16 = (-32768, 32767)
UINT16 = (0, 65535)
INT32 = (-2**31, 2**31 - 1)
UINT32 = (0, 2**32 - 1)
FLT_MAX = 3.4028234663852886e38


def sat_int(x: float, field: tuple[int, int], nan: int = 0) -> int:
    """x rounded and saturated into an integer wire field's (lo, hi); NaN -> `nan`."""
    lo, hi = field
    if x != x:                                  # NaN
        return nan
    if x >= hi:
        return hi
    if x <= lo:
        return lo
    return int(round(x))


def f32(x: float) -> float:
    """x as a float32 field takes it: finite magnitudes beyond FLT_MAX saturate (inf, NaN pass)."""
    if isinstance(x, (int, float)) and math.isfinite(x) and abs(x) > FLT_MAX:
        return math.copysign(FLT_MAX, x)
    return float(x)


def _cdeg(angle_rad: float) -> int:
    """A heading [rad] as uint16 centidegrees 0..35999; NaN -> 65535 (unknown)."""
    if not math.isfinite(angle_rad):
        return 65535
    return int(round(math.degrees(wrap_2pi(angle_rad)) * 100.0)) % 36000


def _deg_i16(angle_rad: float) -> int:
    """An angle [rad] wrapped to -180..180 as int16 degrees (NaN -> 0)."""
    return sat_int(math.degrees(wrap_pi(angle_rad)) if math.isfinite(angle_rad) else math.nan, INT16)


def heartbeat(v: VehicleView) -> list[Any]:
    """HEARTBEAT: boat, ArduPilot dialect, Rover mode number and flags (docs/mavlink.md)."""
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if v.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    if v.mode == MANUAL:
        base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if v.autonomous:
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if v.mode == AUTO:
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED
    status = M.MAV_STATE_ACTIVE if v.armed else M.MAV_STATE_STANDBY
    return [M.MAVLink_heartbeat_message(M.MAV_TYPE_SURFACE_BOAT, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                        base, v.mode, status, 3)]


def autopilot_version(v: VehicleView) -> list[Any]:
    major, minor, patch, kind = FIRMWARE_VERSION
    sw = (major << 24) | (minor << 16) | (patch << 8) | kind
    return [M.MAVLink_autopilot_version_message(CAPABILITIES, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                0, 0, v.sysid)]


def sys_status(v: VehicleView) -> list[Any]:
    """SYS_STATUS: sensor bits and health; errors_count1..4 = link bad data, handler errors,
    position-input bad data, position-input stale events (a bad link shows as a number).

    Health (docs/mavlink.md): GPS/YAW = a fresh position and heading; XY control = that, and
    no nav failsafe; MOTOR_OUTPUTS = servo feedback and no servo fault; RC_RECEIVER = a GCS
    heard within FS_GCS_TIMEOUT; ATTITUDE_STABILIZATION = no control-loop overrun lately.
    """
    h = v.health or Health()
    present = _GPS | _YAW | _XY | _MOTORS | _GCS | _TIMING
    enabled = present if v.armed else _GPS | _YAW | _MOTORS | _GCS
    health = 0
    if v.nav is not None:
        health |= _GPS
        if v.nav.has_heading:
            health |= _YAW
        if h.nav_ok:
            health |= _XY
    if v.rudder_healthy and h.servo_ok:
        health |= _MOTORS
    if h.gcs_ok:
        health |= _GCS
    if h.timing_ok:
        health |= _TIMING
    return [M.MAVLink_sys_status_message(present, enabled, health, 0, 65535, -1, -1, 0, 0,
                                         sat_int(v.link_bad_data, UINT16), sat_int(v.link_handler_errors, UINT16),
                                         sat_int(v.nav_bad_data, UINT16), sat_int(v.nav_stale_events, UINT16))]


def global_position_int(v: VehicleView) -> list[Any]:
    """GLOBAL_POSITION_INT: lat/lon degE7, ground velocity N/E [cm/s] from SOG/COG, hdg [cdeg]."""
    nav, pos = v.nav, v.position_deg
    if nav is None or pos is None:
        return []
    cog = nav.cog_rad if math.isfinite(nav.cog_rad) else math.nan     # cos(inf) raises
    vn = nav.sog_mps * math.cos(cog)
    ve = nav.sog_mps * math.sin(cog)
    return [M.MAVLink_global_position_int_message(sat_int(v.time_boot_ms, UINT32), sat_int(pos[0] * 1e7, INT32),
                                                  sat_int(pos[1] * 1e7, INT32), 0, 0, sat_int(vn * 100, INT16),
                                                  sat_int(ve * 100, INT16), 0,
                                                  _cdeg(nav.heading_rad) if nav.has_heading else 65535)]


def attitude(v: VehicleView) -> list[Any]:
    """ATTITUDE: yaw = heading [rad, -pi..pi], yawspeed [rad/s]; nothing without a heading."""
    if v.nav is None or not v.nav.has_heading:
        return []
    yaw = wrap_pi(v.nav.heading_rad) if math.isfinite(v.nav.heading_rad) else math.nan
    return [M.MAVLink_attitude_message(v.time_boot_ms, 0.0, 0.0, yaw, 0.0, 0.0,
                                       f32(_finite(v.nav.yaw_rate_rad_s or 0.0)))]


def vfr_hud(v: VehicleView) -> list[Any]:
    """VFR_HUD: speed through water (u) when known, else SOG; heading [deg]."""
    nav = v.nav
    if nav is None:
        return []
    speed = nav.u_mps if nav.u_mps is not None else nav.sog_mps
    heading = _cdeg(nav.heading_rad)
    return [M.MAVLink_vfr_hud_message(f32(speed), f32(nav.sog_mps), 0 if heading == 65535 else heading // 100,
                                      0, 0.0, 0.0)]


def nav_controller_output(v: VehicleView) -> list[Any]:
    """NAV_CONTROLLER_OUTPUT while armed in an autonomous mode: psi_d, bearing, distance, xte."""
    out = v.control
    if out is None or not (v.armed and v.autonomous):
        return []
    speed_err = v.target_speed_mps - (v.nav.sog_mps if v.nav else 0.0)
    return [M.MAVLink_nav_controller_output_message(
        0.0, 0.0, _deg_i16(out.psi_d_rad), _deg_i16(out.target_bearing_rad),
        sat_int(out.wp_dist_m, UINT16), 0.0, f32(speed_err), f32(out.cross_track_m))]


def servo_output_raw(v: VehicleView) -> list[Any]:
    """SERVO_OUTPUT_RAW: servo1 = 1500 +- 500 us over +- the rudder limit (ArduPilot steering)."""
    frac = v.rudder_command_rad / v.rudder_angle_max_rad if v.rudder_angle_max_rad > 0 else 0.0
    pwm = sat_int(1500 + 500 * frac, (1000, 2000), nan=1500)
    return [M.MAVLink_servo_output_raw_message((v.time_boot_ms * 1000) & 0xFFFFFFFF, 0, pwm, 0, 0, 0, 0, 0, 0, 0)]


def home_position(v: VehicleView) -> list[Any]:
    """HOME_POSITION once home is known (first fix or DO_SET_HOME)."""
    if v.home is None:
        return []
    lat, lon, alt = v.home
    x, y = v.home_local
    return [M.MAVLink_home_position_message(sat_int(lat * 1e7, INT32), sat_int(lon * 1e7, INT32),
                                            sat_int(alt * 1000, INT32), f32(x), f32(y), 0.0,
                                            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)]


def mission_current(v: VehicleView) -> list[Any]:
    """MISSION_CURRENT: seq, total (65535 = no mission), mission_state, mission_mode."""
    total = v.mission_total if v.mission_total else NO_MISSION_TOTAL
    return [M.MAVLink_mission_current_message(sat_int(v.mission_seq, UINT16), sat_int(total, UINT16),
                                              v.mission_state, 1 if v.mode == AUTO else 2)]


def named_value_float(v: VehicleView) -> list[Any]:
    """Controller internals for plotting [deg, deg/s, deg/s^2]: psi_d, r_hat, f_hat."""
    out = v.control
    if out is None:
        return []
    t = v.time_boot_ms
    return [M.MAVLink_named_value_float_message(t, b"psi_d_deg", f32(math.degrees(out.psi_d_rad))),
            M.MAVLink_named_value_float_message(t, b"r_hat_dps", f32(math.degrees(out.r_hat_rad_s))),
            M.MAVLink_named_value_float_message(t, b"f_hat_dps2", f32(math.degrees(out.f_hat_rad_s2)))]


def named_value_int(v: VehicleView) -> list[Any]:
    """Counters a ground station can plot: `ctl_ovrun` (control-loop overruns), `sig_rej`
    (frames the signing gate refused, with a key only)."""
    out = []
    if v.health is not None:
        out.append(M.MAVLink_named_value_int_message(v.time_boot_ms, b"ctl_ovrun",
                                                     min(v.health.overruns, 2 ** 31 - 1)))
    if v.signing_rejected is not None:
        out.append(M.MAVLink_named_value_int_message(v.time_boot_ms, b"sig_rej",
                                                     min(v.signing_rejected, 2 ** 31 - 1)))
    return out


def system_time(v: VehicleView) -> list[Any]:
    return [M.MAVLink_system_time_message(0, v.time_boot_ms)]


# Every message we can send on request (REQUEST_MESSAGE) or on a schedule.
PRODUCERS: dict[int, Producer] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
    M.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    M.MAVLINK_MSG_ID_ATTITUDE: attitude,
    M.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: nav_controller_output,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: servo_output_raw,
    M.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: mission_current,
    M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: named_value_float,
    M.MAVLINK_MSG_ID_NAMED_VALUE_INT: named_value_int,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
}
# Streamed messages and their default rates [Hz] per link (0 = only on request); the
# heartbeat has its own 1 Hz broadcast. Halve for a radio.
DEFAULT_RATE_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 4.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 4.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 2.0,
    M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: 2.0,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 2.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: 2.0,
    M.MAVLINK_MSG_ID_NAMED_VALUE_INT: 1.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 0.0,
}
# REQUEST_DATA_STREAM groups (ArduPilot SRn_ contents, restricted to what we produce).
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_MISSION_CURRENT,
                                        M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT,
                                        M.MAVLINK_MSG_ID_NAMED_VALUE_INT),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_RC_CHANNELS: (M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,),
    M.MAV_DATA_STREAM_EXTRA3: (M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_SYSTEM_TIME),
}


def _finite(v: float, default: float = 0.0) -> float:
    return v if isinstance(v, (int, float)) and math.isfinite(v) else default


class Telemetry:
    """Per-link stream schedules on the link clock, the heartbeat, and REQUEST_MESSAGE.

    Args:
        links: the link set. view: builds a VehicleView of the present instant.
    """

    def __init__(self, links: LinkSet, view: Callable[[], VehicleView]) -> None:
        self._links = links
        self._view = view
        self._rates_hz = [dict(DEFAULT_RATE_HZ) for _ in links]
        self._next_due_s: list[dict[int, float]] = [{} for _ in links]
        self._next_heartbeat_s = 0.0
        self._next_any_s = 0.0              # min of the above and every stream's (next_due_s)
        self.producer_errors = 0            # producers that raised (their message skipped)

    def handlers(self) -> dict[int, Callable[[Link, Any], None]]:
        return {M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: self.on_request_data_stream}

    @staticmethod
    def producible(msg_id: int) -> bool:
        return msg_id in PRODUCERS

    def produce(self, msg_id: int) -> list[Any]:
        """Messages for one id now (empty when there is nothing to send or no producer)."""
        producer = PRODUCERS.get(msg_id)
        return self._run(producer, self._view()) if producer is not None else []

    def _run(self, producer: Producer, view: VehicleView) -> list[Any]:
        """A producer's messages; one that raises is counted and logged, never propagated."""
        try:
            return producer(view)
        except Exception:   # noqa: BLE001  (telemetry must not end the process: counted)
            self.producer_errors += 1
            if self.producer_errors == 1 or self.producer_errors % 100 == 0:
                log.exception("telemetry producer %s failed (%d so far)", producer.__name__,
                              self.producer_errors)
            return []

    def send_due(self, now_s: float) -> None:
        """Heartbeat at 1 Hz, then every stream whose time has come, per link (link clock [s])."""
        view: VehicleView | None = None
        if now_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = now_s + HEARTBEAT_PERIOD_S
            view = self._view()
            for msg in self._run(heartbeat, view):
                self._links.broadcast(msg)
        soonest = self._next_heartbeat_s
        for link in self._links:
            next_due = self._next_due_s[link.index]
            for msg_id, rate in self._rates_hz[link.index].items():
                if rate <= 0.0:
                    continue
                due = next_due.get(msg_id, 0.0)
                if now_s < due:
                    soonest = min(soonest, due)
                    continue
                # keep the phase; after a stall, restart from now rather than bursting
                next_due[msg_id] = max(due + 1.0 / rate, now_s) if due else now_s + 1.0 / rate
                soonest = min(soonest, next_due[msg_id])
                view = view or self._view()
                for msg in self._run(PRODUCERS[msg_id], view):
                    self._links.send(link, msg)
        self._next_any_s = soonest

    def next_due_s(self) -> float:
        """The earliest time [s, link clock] send_due() has something to send (the heartbeat
        or a stream), as of its last call; a rate change makes it due now. Kept, not searched:
        the loop asks for it twice per pass."""
        return self._next_any_s

    # -- rates -----------------------------------------------------------------------------
    def set_interval(self, link: Link, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL on one link: >0 us, 0 = default, <0 = off; False if not streamed."""
        if msg_id not in DEFAULT_RATE_HZ:
            return False
        if interval_us < 0:
            rate = 0.0
        elif interval_us == 0:
            rate = DEFAULT_RATE_HZ[msg_id]
        else:
            rate = min(1e6 / interval_us, MAX_RATE_HZ)
        self._set_rate(link, msg_id, rate)
        return True

    def interval_us(self, link: Link, msg_id: int) -> int | None:
        """GET_MESSAGE_INTERVAL: the interval [us] on this link, -1 = off, None if not streamed."""
        if msg_id not in DEFAULT_RATE_HZ:
            return None
        rate = self._rates_hz[link.index].get(msg_id, 0.0)
        return int(1e6 / rate) if rate > 0 else -1

    def on_request_data_stream(self, link: Link, msg: Any) -> None:
        """REQUEST_DATA_STREAM: set the rate of one ArduPilot stream group (or all)."""
        if msg.req_stream_id == M.MAV_DATA_STREAM_ALL:
            ids = tuple(i for group in STREAM_GROUPS.values() for i in group)
        else:
            ids = STREAM_GROUPS.get(msg.req_stream_id, ())
        rate = float(msg.req_message_rate) if msg.start_stop else 0.0
        for i in ids:
            self._set_rate(link, i, rate)

    def _set_rate(self, link: Link, msg_id: int, rate_hz: float) -> None:
        self._rates_hz[link.index][msg_id] = rate_hz
        self._next_due_s[link.index].pop(msg_id, None)
        self._next_any_s = 0.0              # send_due() now, which finds the new schedule
