"""The simulator's sensor output over MAVLink: pure formatting, no sockets (docs/sitl.md).

What the autopilot's position input expects (docs/mavlink.md, "Position input"): per
sample, GLOBAL_POSITION_INT + ATTITUDE with the same `time_boot_ms`, which carries the
simulator's time, from the simulator's own system id (250), with no HEARTBEAT (the
simulator is not a vehicle). Positions are the local north/east of the sample turned
into latitude/longitude about the scenario's origin with `autopilot.geo.LocalFrame`,
the exact inverse of the conversion the autopilot applies on receipt.

Quantisation on the wire (what the autopilot can see at best): lat/lon 1e-7 deg
(about 1 cm), ground velocity 1 cm/s, hdg 0.01 deg, time 1 ms; ATTITUDE yaw and
yawspeed are float32.
"""
from __future__ import annotations

import math

from autopilot.mavlink_wire import dialect as mavlink2

from autopilot.geo import LocalFrame
from autopilot.types import NavState
from autopilot.units import wrap_2pi, wrap_pi

NAV_SYSID = 250          # the simulator's system id (docs/mavlink.md convention)
NAV_COMPID = 220         # MAV_COMP_ID_GPS: it plays the navigation sensor
INT16_MAX = 32767


def time_boot_ms(t_s: float) -> int:
    """Simulator time [s] -> MAVLink time_boot_ms (rounded to the millisecond, uint32)."""
    return int(round(t_s * 1000.0)) & 0xFFFFFFFF


def _cm_s(v_mps: float) -> int:
    return max(-INT16_MAX, min(INT16_MAX, int(round(v_mps * 100.0))))


def global_position_int(nav: NavState, frame: LocalFrame) -> mavlink2.MAVLink_global_position_int_message:
    """GLOBAL_POSITION_INT for one sensor sample.

    Args:
        nav: the sample; stamp_s is simulator time [s], position local north/east [m]
            about the frame's origin, sog/cog the ground velocity, heading [rad].
        frame: tangent-plane frame at the scenario's origin.
    Returns:
        The message (alt 0: a ship at sea level; vz 0).
    """
    lat, lon = frame.to_geodetic(nav.north_m, nav.east_m)
    vn = nav.sog_mps * math.cos(nav.cog_rad)
    ve = nav.sog_mps * math.sin(nav.cog_rad)
    hdg = int(round(math.degrees(wrap_2pi(nav.heading_rad)) * 100.0)) % 36000
    return mavlink2.MAVLink_global_position_int_message(
        time_boot_ms(nav.stamp_s), int(round(lat * 1e7)), int(round(lon * 1e7)), 0, 0,
        _cm_s(vn), _cm_s(ve), 0, hdg)


def attitude(nav: NavState) -> mavlink2.MAVLink_attitude_message:
    """ATTITUDE for one sensor sample: yaw = heading [rad, (-pi, pi)], yawspeed = yaw rate.

    Roll and pitch are 0: the simulator is 3-DOF (surge, sway, yaw).
    """
    r = nav.yaw_rate_rad_s if nav.yaw_rate_rad_s is not None else 0.0
    return mavlink2.MAVLink_attitude_message(time_boot_ms(nav.stamp_s), 0.0, 0.0,
                                             wrap_pi(nav.heading_rad), 0.0, 0.0, r)


def nav_messages(nav: NavState, frame: LocalFrame) -> list[mavlink2.MAVLink_message]:
    """Both halves of one sample, in the order they are sent."""
    return [global_position_int(nav, frame), attitude(nav)]
