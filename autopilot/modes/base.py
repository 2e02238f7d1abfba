"""Mode interface and the context the modes share (built by app.py).

Modes are small objects (STYLE.md §7) with ArduPilot Rover numbers. They get their
collaborators from a `ModeContext`; they never touch links. Events for the ground
station (STATUSTEXT, MISSION_ITEM_REACHED) are queued on the context and drained by
the MAVLink vehicle through `ModeManager.drain_events`. Outside the modes, the context's
state is changed only through `ModeManager` (autopilot/modes/manager.py).
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

from autopilot.configio import ConfigError
from autopilot.geo import LocalFrame
from autopilot.mission import MissionStore
from autopilot.types import NavState, RudderCommand, Waypoint

# ArduPilot Rover mode numbers (ROVER_MODE in ardupilotmega.xml).
MANUAL, HOLD, AUTO, RTL, GUIDED = 0, 4, 10, 11, 15

# MAV_SEVERITY
SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 3, 4, 5, 6


@dataclass(frozen=True)
class ModesConfig:
    """YAML section `modes:`."""

    initial_mode: int = HOLD
    guided_arrive_m: float = 50.0         # GUIDED target reached within this distance
    guided_on_arrival: str = "hold_course"  # "hold_course" (keep the last leg's course) or "stop"
    rtl_arrive_m: float = 50.0            # RTL: home reached within this distance
    cruise_speed_mps: float = 5.0         # nominal speed (reported; the boat has no throttle here)
    manual_rudder_max_deg: float = 35.0   # rudder at full MANUAL_CONTROL / RC deflection
    manual_timeout_s: float = 1.0         # manual input older than this: rudder amidships
    require_position_to_arm: bool = True
    # the rudder at its stop too long in AUTO (Auto._watch_stop): "warn" names the two
    # parameters of heavy_weather for the operator to set; "set" also sets them (for a boat
    # nobody watches). Off by default: the operator chooses between the default's tighter
    # track and heavy_weather's longer mission, and lockstep runs (no modes) stay the same.
    heavy_sea: str = "warn"

    def __post_init__(self) -> None:
        if self.initial_mode not in (MANUAL, HOLD):
            raise ConfigError(f"initial_mode={self.initial_mode}: expected 0 (MANUAL) or 4 (HOLD)")
        if self.heavy_sea not in ("warn", "set"):
            raise ConfigError(f"heavy_sea={self.heavy_sea!r}: expected warn or set")
        if self.guided_on_arrival not in ("hold_course", "stop"):
            raise ConfigError("guided_on_arrival: expected hold_course or stop")
        for name in ("guided_arrive_m", "rtl_arrive_m", "manual_timeout_s"):
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"{name}={getattr(self, name)}: expected > 0")
        if self.cruise_speed_mps < 0.0:
            raise ConfigError("cruise_speed_mps must be >= 0")
        if not 0.0 < self.manual_rudder_max_deg <= 45.0:
            raise ConfigError("manual_rudder_max_deg: expected (0, 45]")


class PathFollower(Protocol):
    """What the modes need of autopilot.control.path_controller.PathController."""

    def set_path(self, waypoints: list[Waypoint], active_index: int = 1,
                 start_heading_rad: float | None = None) -> Any: ...

    def check_path(self, waypoints: list[Waypoint]) -> Any: ...

    def reset(self, nav: NavState, rudder_rad: float) -> None: ...

    def update(self, nav: NavState, rudder_applied_rad: float, dt: float) -> Any: ...

    def hold_course(self, psi_d_rad: float, nav: NavState, rudder_applied_rad: float,
                    dt: float) -> Any: ...


@dataclass(frozen=True)
class ManualInput:
    """Latest pilot steering input, normalised -1 (port) .. +1 (starboard)."""

    steer: float
    stamp_s: float


class ModeContext:
    """Collaborators and shared state of the modes (one instance, made by app.py).

    Args:
        controller: the path controller. mission: the mission store.
        config: the modes section. frame: local frame (None until the origin is known).
    """

    def __init__(self, controller: PathFollower, mission: MissionStore, config: ModesConfig,
                 frame: LocalFrame | None = None) -> None:
        self.controller = controller
        self.mission = mission
        self.config = config
        self.frame = frame
        self.rudder_applied_rad = 0.0
        self.manual: ManualInput | None = None
        self.last_output: Any = None            # ControlOutput of the last controller step
        self.target_speed_mps = config.cruise_speed_mps
        self.guided_target: tuple[float, float] | None = None   # lat_deg, lon_deg
        self.mission_complete = False
        self.events: deque[tuple[str, Any]] = deque(maxlen=200)
        self.requested_mode: int | None = None
        self.hold_rudder_rad = 0.0              # HOLD's rudder: amidships unless a failsafe holds it

    def text(self, severity: int, message: str) -> None:
        """Queue a STATUSTEXT."""
        self.events.append(("text", (severity, message[:50])))

    def set_params(self, values: tuple[tuple[str, float], ...]) -> None:
        """Queue parameter changes, applied by the vehicle as PARAM_SETs (and broadcast)."""
        self.events.append(("param_set", values))

    def reached(self, seq: int) -> None:
        """Queue a MISSION_ITEM_REACHED."""
        self.events.append(("reached", seq))

    def request_mode(self, number: int) -> None:
        """Ask the manager to switch after this step (e.g. RTL -> HOLD on arrival)."""
        self.requested_mode = number

    def home_local(self) -> tuple[float, float] | None:
        if self.frame is None or self.mission.home is None:
            return None
        lat, lon, _alt = self.mission.home
        return self.frame.to_local(lat, lon)


class Mode(ABC):
    """One driving mode. `enter` may refuse; `update` returns the rudder demand."""

    number: ClassVar[int]                  # MAVLink custom_mode (ArduPilot Rover)
    name: ClassVar[str]
    requires_position: ClassVar[bool] = True
    autonomous: ClassVar[bool] = True      # sets MAV_MODE_FLAG_GUIDED_ENABLED in HEARTBEAT

    def __init__(self, ctx: ModeContext) -> None:
        self.ctx = ctx
        self.refusal = ""

    def enter(self, nav: NavState | None) -> bool:
        """Return False to refuse (self.refusal says why); the vehicle keeps its mode."""
        return True

    @abstractmethod
    def update(self, nav: NavState | None, now_s: float, dt: float) -> RudderCommand:
        """One control step. nav is None only for modes with requires_position False."""

    def exit(self) -> None:
        pass


class TargetedMode(Mode):
    """A mode that steers to a point the ground station gives (GUIDED).

    The mode manager hands a new target to the current mode when it is one of these
    (`ModeManager.set_target`); other modes keep it in the context for their next entry.
    """

    @abstractmethod
    def set_target(self, nav: NavState, lat_deg: float, lon_deg: float) -> None:
        """Steer to a new point from the present position (the caller checked it is valid)."""


def distance_m(nav: NavState, north_m: float, east_m: float) -> float:
    return math.hypot(north_m - nav.north_m, east_m - nav.east_m)
