"""The path-following controller the boat runs: guidance + heading control + mission legs.

This facade is what the autopilot process, the lockstep runner and the SITL runner all
call: the same code everywhere, with time passed in as `dt`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, Sequence

from autopilot.configio import ConfigError, deep_merge, from_mapping
from autopilot.control.heading import AdrcHeadingController, HeadingOutput, PidHeadingController
from autopilot.control.params import HeadingParams
from autopilot.control.presets import PRESETS
from autopilot.guidance.backstepping import BacksteppingGuidance, GuidanceOutput
from autopilot.guidance.ilos import IlosGuidance
from autopilot.guidance.params import GuidanceParams
from autopilot.guidance.path import Path, passed_waypoint
from autopilot.guidance.prediction import PredictionInput
from autopilot.types import NavState, ServoLimits, Waypoint
from autopilot.units import wrap_pi


@dataclass(frozen=True)
class ControllerConfig:
    """YAML section `controller:`; `preset` names the base values the other keys override."""

    preset: Literal["paper", "default", "none"] = "default"
    sample_s: float = 0.1                        # controller period the gains were tuned for
    guidance: GuidanceParams = field(default_factory=GuidanceParams)
    heading: HeadingParams = field(default_factory=HeadingParams)
    rudder: ServoLimits = field(default_factory=ServoLimits)

    def __post_init__(self) -> None:
        if not 0.0 < self.sample_s <= 2.0:
            raise ConfigError(f"sample_s={self.sample_s}: expected (0, 2]")


def controller_config(data: dict[str, Any] | None = None, where: str = "controller") -> ControllerConfig:
    """Build a ControllerConfig from a `controller:` mapping, laying it over its preset.

    Raises:
        ConfigError: unknown preset, unknown key, or a value out of range.
    """
    data = dict(data or {})
    preset = data.get("preset", "default")
    if preset != "none" and preset not in PRESETS:
        raise ConfigError(f"{where}.preset: {preset!r} is not one of {sorted(PRESETS) + ['none']}")
    merged = deep_merge(PRESETS.get(preset, {}), data)
    merged["preset"] = preset
    return from_mapping(ControllerConfig, merged, where)


def _path(cfg: ControllerConfig, waypoints: Sequence[Waypoint]) -> Path:
    g = cfg.guidance
    return Path(waypoints, g.acceptance_radius_m, g.wheel_over_turn_radius_m)


def acceptance_radii_m(cfg: ControllerConfig, waypoints: Sequence[Waypoint]) -> tuple[float, ...]:
    """The circle of acceptance of each waypoint [m], as PathController sizes them.

    A waypoint's own `acceptance_m`, else the wheel-over distance of its turn when
    `guidance.wheel_over_turn_radius_m` > 0, never less than `guidance.acceptance_radius_m`
    (docs/controller.md). Index i is waypoint i; index 0 (the path start) is never reached.
    For code outside the controller that must agree with it (hil's scoring of straights).

    Raises:
        ValueError: fewer than two waypoints or a zero-length leg.
    """
    return _path(cfg, waypoints).radii_m


@dataclass(frozen=True)
class ControlOutput:
    rudder_cmd_rad: float
    psi_d_rad: float
    cross_track_m: float
    leg_angle_rad: float
    sideslip_rad: float
    active_index: int               # waypoint being steered to
    reached: tuple[int, ...]        # waypoints reached during this step
    finished: bool                  # the last waypoint was reached
    wp_dist_m: float
    target_bearing_rad: float
    r_hat_rad_s: float
    f_hat_rad_s2: float
    saturated: bool


class PathController:
    """Guidance (backstepping with Euler prediction, or ILOS) + heading control (ADRC or PID).

    Args:
        cfg: controller configuration.
    Raises:
        ConfigError: refused configuration (e.g. an unstable observer not forced).
    """

    def __init__(self, cfg: ControllerConfig) -> None:
        self.cfg = cfg
        self._build(cfg)
        self.path: Path | None = None
        self.active_index = 1
        self.finished = False
        self._last_heading: HeadingOutput | None = None

    def _build(self, cfg: ControllerConfig) -> None:
        g = cfg.guidance
        self.guidance = BacksteppingGuidance(g) if g.law == "backstepping" else IlosGuidance(g)
        h = cfg.heading
        ctl = AdrcHeadingController if h.law == "adrc" else PidHeadingController
        self.heading = ctl(h, cfg.rudder, cfg.sample_s)

    def reconfigure(self, cfg: ControllerConfig, nav: NavState | None = None,
                    rudder_rad: float = 0.0) -> None:
        """Apply a new configuration to the running controller (PARAM_SET).

        The path and active leg are kept; guidance and heading objects are rebuilt and,
        when nav is given, re-seeded bumplessly from it.
        """
        self._build(cfg)   # raises ConfigError before anything changes if refused
        self.cfg = cfg
        if self.path is not None:       # circles of acceptance depend on the configuration
            self.path = self._make_path(self.path.waypoints)
        if nav is not None:
            self.reset(nav, rudder_rad)

    def set_path(self, waypoints: Sequence[Waypoint], active_index: int = 1) -> None:
        """Follow the polyline `waypoints`, steering first to waypoint `active_index`."""
        self.path = self._make_path(waypoints)
        self.active_index = max(1, min(active_index, self.path.last_index))
        self.finished = False

    def reset(self, nav: NavState, rudder_rad: float) -> None:
        """Re-seed observers and filters from the present state (mode change, long gap)."""
        r = nav.yaw_rate_rad_s if nav.yaw_rate_rad_s is not None else 0.0
        self.heading.reset(nav.heading_rad, r, rudder_rad)
        self.guidance.reset(nav.sideslip_rad)

    def _make_path(self, waypoints: Sequence[Waypoint]) -> Path:
        return _path(self.cfg, waypoints)

    def _advance(self, nav: NavState) -> tuple[int, ...]:
        assert self.path is not None
        reached = []
        g = self.cfg.guidance
        while not self.finished:
            leg = self.path.leg_to(self.active_index)
            if not passed_waypoint(leg, nav.north_m, nav.east_m, g.switching, self.path.radius(self.active_index)):
                break
            reached.append(self.active_index)
            if self.active_index >= self.path.last_index:
                self.finished = True
            else:
                self.active_index += 1
        return tuple(reached)

    def _heading_step(self, psi_d: float, nav: NavState, rudder_applied_rad: float,
                      dt: float) -> HeadingOutput:
        out = self.heading.update(psi_d, nav.heading_rad, rudder_applied_rad, dt, nav.yaw_rate_rad_s)
        self._last_heading = out
        return out

    def _prediction_input(self, nav: NavState, rudder_applied_rad: float) -> PredictionInput:
        h = self.cfg.heading
        last = self._last_heading
        r = last.r_hat_rad_s if last else (nav.yaw_rate_rad_s or 0.0)
        f = last.f_hat_rad_s2 if last else 0.0
        return PredictionInput(nav.north_m, nav.east_m, nav.heading_rad, r, nav.sog_mps,
                               nav.sideslip_rad, rudder_applied_rad, f, h.b0_per_s2,
                               h.nomoto_time_constant_s)

    def update(self, nav: NavState, rudder_applied_rad: float, dt: float) -> ControlOutput:
        """One step of path following.

        Args:
            nav: present navigation state. rudder_applied_rad: the servo's actual angle.
            dt: time since the previous step [s].
        Returns:
            Rudder command and diagnostics. After the last waypoint, the last leg's course
            is held (the mode decides what to do next).
        Raises:
            RuntimeError: no path set.
        """
        if self.path is None:
            raise RuntimeError("PathController.update called before set_path")
        reached = self._advance(nav)
        if reached:
            self.heading.setpoint_jump()
        gout: GuidanceOutput = self.guidance.update(self.path, self.active_index,
                                                    self._prediction_input(nav, rudder_applied_rad), dt)
        hout = self._heading_step(gout.psi_d_rad, nav, rudder_applied_rad, dt)
        wp = self.path.waypoints[self.active_index]
        dn, de = wp.north_m - nav.north_m, wp.east_m - nav.east_m
        return ControlOutput(hout.rudder_cmd_rad, gout.psi_d_rad, gout.cross_track_m,
                             gout.leg_angle_rad, gout.sideslip_rad, self.active_index, reached,
                             self.finished, math.hypot(dn, de), math.atan2(de, dn),
                             hout.r_hat_rad_s, hout.f_hat_rad_s2, hout.saturated)

    def hold_course(self, psi_d_rad: float, nav: NavState, rudder_applied_rad: float,
                    dt: float) -> ControlOutput:
        """Heading control only, to a fixed desired heading (course hold, MANUAL assist)."""
        hout = self._heading_step(wrap_pi(psi_d_rad), nav, rudder_applied_rad, dt)
        return ControlOutput(hout.rudder_cmd_rad, psi_d_rad, 0.0, psi_d_rad, 0.0,
                             self.active_index, (), self.finished, 0.0, psi_d_rad,
                             hout.r_hat_rad_s, hout.f_hat_rad_s2, hout.saturated)
