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

Bad input is counted in `MavlinkNavStats`, never raised; the plausibility gates of
`autopilot.links.nav.NavGate` (speed, yaw rate, range, jump) and a time gate (a pair more
than `max_time_jump_s` ahead of the last one, which would carry the SITL clock away) reject
values that are finite but impossible. `latest(now_s)` returns None when nothing valid arrived
within `stale_after_s`, judged twice: on the control clock, and on the wall (monotonic) clock,
so that with `nav.clock: sim` a dead simulator, whose time stops with it, still shows as a
lost input (issue 9, defect 5; docs/reliability.md).

The source offers the interface every nav source has (`autopilot.links.nav.NavSource`:
service/latest/frame/stats/close), so NMEA can replace it by configuration.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
from dataclasses import dataclass
from typing import Any, Callable

from autopilot.mavlink_wire import mavutil

from autopilot.clock import Clock
from autopilot.configio import ConfigError
from autopilot.geo import LocalFrame, valid_lat_lon
from autopilot.links.mavlink.datagram import bind_exclusively, connection_fd, per_datagram
from autopilot.links.nav import (Implausible, NavConfig, NavGate, NavStats, ValidityEdge, count_rejected,
                                 is_fresh)
from autopilot.types import NavState

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MavlinkNavConfig(NavConfig):
    """YAML section `nav:` with `source: mavlink`: the shared fields plus these (flat in `nav:`)."""

    # no valid sample for this long, on the control clock and on the wall clock: no position
    stale_after_s: float = 1.0
    max_skew_s: float = 0.2                 # position and attitude must be this close in time
    source_sysid: int | None = None         # accept only this system id (None: any but ours)
    max_time_jump_s: float = 60.0           # a pair this far ahead of the last (time_boot_ms) is rejected

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.stale_after_s <= 0.0 or self.max_skew_s <= 0.0:
            raise ConfigError("nav.stale_after_s and nav.max_skew_s must be > 0")
        if not self.max_time_jump_s > 0.0:
            raise ConfigError(f"nav.max_time_jump_s={self.max_time_jump_s}: expected > 0")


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
    """GLOBAL_POSITION_INT -> position half; None when invalid (range, unset, hdg > 359.99 deg)."""
    lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
    if not valid_lat_lon(lat, lon):
        return None
    if msg.hdg != 65535 and not 0 <= msg.hdg < 36000:
        return None
    hdg = None if msg.hdg == 65535 else math.radians(msg.hdg / 100.0)
    return _Pos(msg.time_boot_ms * 1e-3, lat, lon, msg.vx / 100.0, msg.vy / 100.0, hdg)


def parse_attitude(msg: Any) -> _Att | None:
    """ATTITUDE -> heading half; None when invalid."""
    if not (math.isfinite(msg.yaw) and math.isfinite(msg.yawspeed)) or abs(msg.yaw) > 7.0:
        return None
    return _Att(msg.time_boot_ms * 1e-3, msg.yaw, msg.yawspeed)


def check_pair(pos: _Pos, att: _Att, gate: NavGate) -> None:
    """The gates that need no frame: speed over ground and rate of turn.

    Raises:
        Implausible: a value the vessel cannot have.
    """
    gate.speed(math.hypot(pos.vn_mps, pos.ve_mps))
    gate.yaw_rate(att.yaw_rate_rad_s)


def combine(pos: _Pos, att: _Att, frame: LocalFrame, stamp_s: float) -> NavState:
    """One NavState from the two halves of one instant.

    Raises:
        geo.OutOfRange: the position is beyond the frame's range (the source gates it first).
    """
    north, east = frame.to_local(pos.lat_deg, pos.lon_deg)
    return nav_state(pos, att, north, east, stamp_s)


def nav_state(pos: _Pos, att: _Att, north: float, east: float, stamp_s: float) -> NavState:
    """One NavState from the two halves of one instant, the position already local [m]."""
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
        wall_clock: the monotonic clock that judges liveness (None: the control clock,
            right when that is the monotonic clock; app.py always passes its wall clock).
    """

    def __init__(self, cfg: MavlinkNavConfig, clock: Clock,
                 observe_sim_time: Callable[[float], None] | None = None,
                 own_sysid: int = 1, conn: Any = None, wall_clock: Clock | None = None) -> None:
        self.cfg = cfg
        self._clock = clock
        self._wall = wall_clock if wall_clock is not None else clock
        self._last_wall_s: float | None = None          # wall time of the newest NavState
        self._gate = NavGate(cfg)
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
            conn = per_datagram(bind_exclusively(conn, f"nav.url {cfg.url}"))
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
                count_rejected(self.stats, "GLOBAL_POSITION_INT invalid")
                return
            self._pos = pos
        elif mtype == "ATTITUDE":
            self.stats.received += 1
            att = parse_attitude(msg)
            if att is None:
                count_rejected(self.stats, "ATTITUDE invalid")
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
        try:
            if math.isfinite(self._last_t_s) and t - self._last_t_s > self.cfg.max_time_jump_s:
                raise Implausible("time jump", f"{t - self._last_t_s:.0f} s ahead")
            check_pair(pos, att, self._gate)
            frame = self._frame or self.cfg.first_fix_frame(pos.lat_deg, pos.lon_deg)
            stamp = self._clock.now() if self._observe is None else max(self._clock.now(), t)
            north, east = self._gate.position(frame, pos.lat_deg, pos.lon_deg, stamp)
        except Implausible as bad:
            count_rejected(self.stats, bad.reason)
            self._pos = self._att = None            # both halves of a bad instant go
            return
        if self._observe is not None:
            self._observe(t)
        self._frame = frame
        self._last = nav_state(pos, att, north, east, self._clock.now())
        self._last_t_s = t
        self._last_wall_s = self._wall.now()
        self.last_fix = (pos.lat_deg, pos.lon_deg)
        self.stats.accepted += 1

    def fix_of(self, nav: NavState) -> tuple[float, float] | None:
        """The received (lat_deg, lon_deg) that `nav` was made from, when `nav` is the newest
        NavState; None otherwise. Telemetry shows the position as lat/lon: this is the exact
        point `frame.to_geodetic(nav.north_m, nav.east_m)` would find again (its inverse) at
        a fraction of the cost (about 0.5 ms of pymap3d iterations per view)."""
        return self.last_fix if nav is self._last else None

    def filenos(self) -> list[int] | None:
        """The connection's descriptor (NavSource.filenos)."""
        fd = connection_fd(self._conn)
        return None if fd is None else [fd]

    def latest(self, now_s: float) -> NavState | None:
        """The newest NavState, or None when there is none or it is older than stale_after_s
        on the control clock (now_s) or on the wall clock (module doc)."""
        nav = self._last
        valid = (nav is not None and is_fresh(nav.stamp_s, now_s, self.cfg.stale_after_s)
                 and is_fresh(self._last_wall_s, self._wall.now(), self.cfg.stale_after_s))
        if self._edge.update(valid):
            self.stats.stale_events += 1
        return nav if valid else None

    def close(self) -> None:
        """Close the connection and log the counters (one JSON line)."""
        try:
            self._conn.close()
        except OSError:
            pass
        log.info("mavlink nav stats: %s", json.dumps(dataclasses.asdict(self.stats), sort_keys=True))


class AttitudeHeading:
    """ATTITUDE.yaw from one MAVLink connection as the heading input of another source
    (`nav.nmea.heading_mavlink_url`: an NMEA GPS without heading plus a flight controller's
    or compass's attitude; docs/nmea.md). Non-blocking; bad input counted, never raised.

    Args:
        url: pymavlink connection string (udpin:HOST:PORT, DEVICE,BAUD).
        own_sysid: our system id (its messages are ignored). conn: an open connection (tests).
    Raises:
        ConfigError: the connection cannot be opened.
    """

    def __init__(self, url: str, own_sysid: int = 1, conn: Any = None) -> None:
        if conn is None:
            try:
                conn = mavutil.mavlink_connection(url, source_system=own_sysid, source_component=220,
                                                  dialect="ardupilotmega")
            except (OSError, ValueError) as err:
                raise ConfigError(f"nav.nmea.heading_mavlink_url {url!r}: {err}") from err
            conn = per_datagram(bind_exclusively(conn, f"nav.nmea.heading_mavlink_url {url}"))
        self._conn = conn
        self._own = own_sysid
        self.received = self.rejected = self.bad_data = 0

    def filenos(self) -> list[int] | None:
        """The connection's descriptor, None without one (datagram.connection_fd)."""
        fd = connection_fd(self._conn)
        return None if fd is None else [fd]

    def read(self, max_messages: int = 200) -> list[float]:
        """The headings [rad, 0..2 pi) of the valid ATTITUDEs that arrived since the last call."""
        out: list[float] = []
        for _ in range(max_messages):
            try:
                msg = self._conn.recv_msg()
            except Exception:   # noqa: BLE001  (parser/socket trouble is counted)
                self.bad_data += 1
                break
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                self.bad_data += 1
            elif msg.get_type() == "ATTITUDE" and msg.get_srcSystem() != self._own:
                self.received += 1
                att = parse_attitude(msg)
                if att is None:
                    self.rejected += 1
                else:
                    out.append(att.yaw_rad % (2.0 * math.pi))
        return out

    def close(self) -> None:
        try:
            self._conn.close()
        except OSError:
            pass
