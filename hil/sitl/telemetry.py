"""What a SITL run records from the vehicle's telemetry (fed every message by the ground
station, hil.gcs.GroundStation's on_message), for hil.sitl.merge to lay onto the truth."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from autopilot.mavlink_wire import dialect as M

VEHICLE_SYSID, VEHICLE_COMPID = 1, 1     # configs/autopilot/sitl.yaml mavlink.sysid, the autopilot
MAX_TEXTS = 500                          # STATUSTEXTs kept per run


@dataclass
class Telemetry:
    """What the run records from the vehicle; stamps are time_boot_ms = simulator time [s]."""

    last_t_s: float = 0.0                       # newest time_boot_ms seen
    nvf: dict[float, dict[str, float]] = field(default_factory=dict)   # t -> name -> value
    # (t, y_e_m, seq): seq is the MISSION_CURRENT received before it. Order, not stamps,
    # tells which leg a sample belongs to: the vehicle sends MISSION_CURRENT before any
    # output of the new leg, and the stamps (the newest time_boot_ms seen) may tie.
    xtrack: list[tuple[float, float, int]] = field(default_factory=list)
    current: list[tuple[float, int]] = field(default_factory=list)     # (t, seq) on change
    reached: dict[int, float] = field(default_factory=dict)            # seq -> t
    # the vehicle's STATUSTEXTs, (t, severity, text), the first MAX_TEXTS (metrics.json sitl)
    texts: list[tuple[float, int, str]] = field(default_factory=list)
    complete_t_s: float | None = None
    armed: bool = False
    mode: int = -1
    heartbeats: int = 0
    last_heartbeat_wall_s: float | None = None
    position_seen: bool = False
    messages: int = 0
    # subtracted from every time_boot_ms: a lockstep simulator stamps its samples one control
    # period on (sim_bridge.sitl.run_lockstep_loop); the held fix stays at 0
    time_offset_s: float = 0.0

    def feed(self, msg: Any, wall_s: float) -> None:
        """Record one received message (others' messages ignored).

        Args:
            msg: a pymavlink message. wall_s: wall monotonic time of receipt [s].
        """
        mtype = msg.get_type()
        if mtype == "BAD_DATA" or msg.get_srcSystem() != VEHICLE_SYSID:
            return
        self.messages += 1
        t_ms = getattr(msg, "time_boot_ms", None)
        if t_ms is not None and mtype in ("GLOBAL_POSITION_INT", "ATTITUDE", "NAMED_VALUE_FLOAT"):
            self.last_t_s = max(self.last_t_s, t_ms * 1e-3 - self.time_offset_s)
        t = self.last_t_s
        if mtype == "HEARTBEAT" and msg.get_srcComponent() == VEHICLE_COMPID:
            self.heartbeats += 1
            self.last_heartbeat_wall_s = wall_s
            self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            self.mode = msg.custom_mode
        elif mtype == "GLOBAL_POSITION_INT":
            self.position_seen = True
        elif mtype == "NAMED_VALUE_FLOAT":
            name = msg.name.rstrip("\x00") if isinstance(msg.name, str) else msg.name.decode().rstrip("\x00")
            self.nvf.setdefault(msg.time_boot_ms * 1e-3 - self.time_offset_s, {})[name] = float(msg.value)
        elif mtype == "NAV_CONTROLLER_OUTPUT":
            self.xtrack.append((t, float(msg.xtrack_error), self.current[-1][1] if self.current else 1))
        elif mtype == "MISSION_CURRENT":
            if not self.current or self.current[-1][1] != msg.seq:
                self.current.append((t, int(msg.seq)))
            if msg.mission_state == M.MISSION_STATE_COMPLETE and self.complete_t_s is None:
                self.complete_t_s = t
        elif mtype == "MISSION_ITEM_REACHED":
            self.reached.setdefault(int(msg.seq), t)
        elif mtype == "STATUSTEXT" and len(self.texts) < MAX_TEXTS:
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self.texts.append((t, int(msg.severity), text.rstrip("\x00")))
