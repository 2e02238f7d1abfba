"""Position and heading input over MAVLink: GLOBAL_POSITION_INT + ATTITUDE (docs/mavlink.md).

The simulator (or an external navigation computer) sends, per step and from its own
system id (not the vehicle's; 250 by convention), with no vehicle HEARTBEAT:

- GLOBAL_POSITION_INT: lat/lon degE7, vx/vy cm/s (NED ground velocity), hdg cdeg;
- ATTITUDE: yaw rad (heading, true north), yawspeed rad/s;

both with the same `time_boot_ms`, which carries the simulator's time. In SITL the
autopilot's control clock follows it (SimFollowerClock), so a run may go faster than
real time. A sample becomes a NavState only when both halves of one instant have
arrived (time_boot_ms within `max_skew_s`); it is stamped with the control clock at
receipt. Positions are converted to local north/east about the origin with pymap3d.

Bad input is counted in `MavlinkNavStats`, never raised. `latest(now_s)` returns None when
nothing valid arrived within `stale_after_s`.

The source offers the interface every nav source has (`autopilot.links.nav.NavSource`:
service/latest/frame/stats/close), so NMEA can replace it by configuration.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Callable

from autopilot.mavlink_wire import mavutil

from autopilot.clock import Clock
from autopilot.configio import ConfigError
from autopilot.geo import LocalFrame, valid_lat_lon
from autopilot.links.nav import NavConfig, NavStats, ValidityEdge, is_fresh
from autopilot.types import NavState

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MavlinkNavConfig(NavConfig):
    """YAML section `nav:` with `source: mavlink`: the shared fields plus these (flat in `nav:`)."""

    stale_after_s: float = 1.0              # no valid sample for this long: no position
    max_skew_s: float = 0.2                 # position and attitude must be this close in time
    source_sysid: int | None = None         # accept only this system id (None: any but ours)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.stale_after_s <= 0.0 or self.max_skew_s <= 0.0:
            raise ConfigError("nav.stale_after_s and nav.max_skew_s must be > 0")


@dataclass
class MavlinkNavStats(NavStats):
    """NavStats of the MAVLink source: `received` counts GLOBAL_POSITION_INT and ATTITUDE
    messages, `accepted` the NavStates made from pairs, `rejected` invalid values."""

    unpaired: int = 0          # halves that never met their partner
    out_of_order: int = 0      # time_boot_ms went backwards


@dataclass(frozen=True)
class _Pos:
    t_s: float
    lat_deg: float
    lon_deg: float
    vn_mps: float
    ve_mps: float
    hdg_rad: float | None


@dataclass(frozen=True)
class _Att:
    t_s: float
    yaw_rad: float
    yaw_rate_rad_s: float


def parse_global_position_int(msg: Any) -> _Pos | None:
    """GLOBAL_POSITION_INT -> position half; None when invalid."""
    lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
    if not valid_lat_lon(lat, lon):
        return None
    hdg = None if msg.hdg == 65535 else math.radians(msg.hdg / 100.0)
    return _Pos(msg.time_boot_ms * 1e-3, lat, lon, msg.vx / 100.0, msg.vy / 100.0, hdg)


def parse_attitude(msg: Any) -> _Att | None:
    """ATTITUDE -> heading half; None when invalid."""
    if not (math.isfinite(msg.yaw) and math.isfinite(msg.yawspeed)) or abs(msg.yaw) > 7.0:
        return None
    return _Att(msg.time_boot_ms * 1e-3, msg.yaw, msg.yawspeed)


def combine(pos: _Pos, att: _Att, frame: LocalFrame, stamp_s: float) -> NavState:
    """One NavState from the two halves of one instant."""
    north, east = frame.to_local(pos.lat_deg, pos.lon_deg)
    sog = math.hypot(pos.vn_mps, pos.ve_mps)
    cog = math.atan2(pos.ve_mps, pos.vn_mps) if sog > 1e-3 else att.yaw_rad
    return NavState(stamp_s=stamp_s, north_m=north, east_m=east, heading_rad=att.yaw_rad,
                    sog_mps=sog, cog_rad=cog, yaw_rate_rad_s=att.yaw_rate_rad_s)


class MavlinkNavSource:
    """Reads GLOBAL_POSITION_INT + ATTITUDE from one MAVLink connection (non-blocking).

    Args:
        cfg: the `nav:` section. clock: the control clock (receipt stamps).
        observe_sim_time: SimFollowerClock.observe in SITL (called with time_boot_ms [s]
            before stamping), None on the boat.
        own_sysid: the vehicle's system id (its own messages are ignored).
        conn: an open pymavlink connection (tests), else one is opened from cfg.url.
    """

    def __init__(self, cfg: MavlinkNavConfig, clock: Clock,
                 observe_sim_time: Callable[[float], None] | None = None,
                 own_sysid: int = 1, conn: Any = None) -> None:
        self.cfg = cfg
        self._clock = clock
        self._observe = observe_sim_time
        self._own_sysid = own_sysid
        if conn is None:
            url, kw = cfg.url, {}
            if "," in url and not url.startswith(("udp", "tcp")):     # /dev/ttyX,115200
                url, baud = url.split(",", 1)
                kw["baud"] = int(baud)
            try:
                conn = mavutil.mavlink_connection(url, source_system=own_sysid, source_component=220,
                                                  dialect="ardupilotmega", **kw)
            except (OSError, ValueError) as err:
                raise ConfigError(f"nav.url {cfg.url!r}: {err}") from err
        self._conn = conn
        self._frame = cfg.origin_frame()
        self._pos: _Pos | None = None
        self._att: _Att | None = None
        self._last: NavState | None = None
        self._last_t_s = -math.inf
        self._edge = ValidityEdge()
        self.last_fix: tuple[float, float] | None = None    # lat_deg, lon_deg of the newest sample
        self.stats = MavlinkNavStats()

    @property
    def frame(self) -> LocalFrame | None:
        return self._frame

    def service(self, max_messages: int = 500) -> None:
        """Read what has arrived; never blocks."""
        for _ in range(max_messages):
            try:
                msg = self._conn.recv_msg()
            except Exception as err:   # noqa: BLE001  (parser/socket trouble is counted)
                self.stats.bad_data += 1
                log.debug("nav recv: %s", err)
                return
            if msg is None:
                return
            self._handle(msg)

    def _handle(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.stats.bad_data += 1
            return
        src = msg.get_srcSystem()
        if src == self._own_sysid or (self.cfg.source_sysid is not None and src != self.cfg.source_sysid):
            self.stats.ignored += 1
            return
        if mtype == "GLOBAL_POSITION_INT":
            self.stats.received += 1
            pos = parse_global_position_int(msg)
            if pos is None:
                self.stats.rejected += 1
                return
            self._pos = pos
        elif mtype == "ATTITUDE":
            self.stats.received += 1
            att = parse_attitude(msg)
            if att is None:
                self.stats.rejected += 1
                return
            self._att = att
        else:
            self.stats.ignored += 1
            return
        self._try_pair()

    def _try_pair(self) -> None:
        pos, att = self._pos, self._att
        if pos is None or att is None:
            return
        if abs(pos.t_s - att.t_s) > self.cfg.max_skew_s:
            if max(pos.t_s, att.t_s) - min(pos.t_s, att.t_s) > 10 * self.cfg.max_skew_s:
                self.stats.unpaired += 1
            return
        t = max(pos.t_s, att.t_s)
        if t < self._last_t_s:
            self.stats.out_of_order += 1
            self._pos = self._att = None
            return
        if t == self._last_t_s:
            return                                  # this instant was already used
        if self._observe is not None:
            self._observe(t)
        if self._frame is None:
            self._frame = LocalFrame(pos.lat_deg, pos.lon_deg)
        self._last = combine(pos, att, self._frame, self._clock.now())
        self._last_t_s = t
        self.last_fix = (pos.lat_deg, pos.lon_deg)
        self.stats.accepted += 1

    def latest(self, now_s: float) -> NavState | None:
        """The newest NavState, or None when there is none or it is older than stale_after_s."""
        nav = self._last
        valid = nav is not None and is_fresh(nav.stamp_s, now_s, self.cfg.stale_after_s)
        if self._edge.update(valid):
            self.stats.stale_events += 1
        return nav if valid else None

    def close(self) -> None:
        try:
            self._conn.close()
        except OSError:
            pass
