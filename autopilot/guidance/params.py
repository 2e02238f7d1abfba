"""Guidance configuration (YAML section `controller.guidance`)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from autopilot.configio import ConfigError


@dataclass(frozen=True)
class GuidanceParams:
    """Path-following guidance settings; see docs/controller.md for each choice."""

    law: Literal["backstepping", "ilos"] = "backstepping"
    # planned: steer along a planned track (legs joined by turns the ship can sail,
    # autopilot.guidance.planner); polyline: steer to the legs, switch at each waypoint
    # (the paper's method, and this project's guidance before the planned track)
    track: Literal["planned", "polyline"] = "polyline"
    # Eq. 12 psi_d = -A tanh(g y_E) - beta + theta; the paper's c1 (amplitude) and c0 (gain).
    amplitude_deg: float = 45.0
    gain_per_m: float = 0.003
    weight_present: float = 1.0          # P of Eq. 11
    weight_future: float = 0.1           # Q of Eq. 11
    prediction_steps: int = 40           # n of Eq. 8; 0 disables prediction
    prediction_step_s: float = 2.5       # T1 of Eq. 8
    # leg_aware: each predicted point is judged against the leg it will be on, with that
    # leg's angle (our design); literal: next-leg errors summed with the active leg's theta.
    prediction_mode: Literal["leg_aware", "literal"] = "leg_aware"
    switching: Literal["circle", "normal_line", "either"] = "either"
    acceptance_radius_m: float = 750.0   # circle of acceptance = wheel-over distance
    # The turn radius R (ground-station WP_TURN_RADIUS). planned: > 0 replaces the design
    # radius of every turn (never below the least radius); polyline: > 0 sizes each
    # waypoint's circle by its turn, max(acceptance_radius_m, R tan(|turn|/2)), the
    # wheel-over distance of a turn on a circle of this radius. 0: automatic / fixed circle.
    wheel_over_turn_radius_m: float = 0.0
    # Planned track: turns sized with the design Nomoto model (heading.nomoto_*) in space,
    # c = K/U_d, T_s = T U_d (autopilot.guidance.turns); U_d: the speed K and T hold at.
    turn_design_speed_mps: float = 7.2
    turn_arc_rudder_deg: float = 10.0        # steady rudder on a design arc (design radius)
    turn_peak_rudder_deg: float = 20.0       # the most the design turn's transitions ask for
    turn_least_arc_rudder_deg: float = 15.0  # the least radius (short legs) ...
    turn_least_peak_rudder_deg: float = 25.0  # ... and its transitions' peak rudder
    # Rudder reserve (autopilot.guidance.turn_reserve; docs/controller.md, "Rudder reserve"):
    # the rudder the disturbance takes (observer) and the waves' spread (applied rudder),
    # followed all along; a turn toward the side where less than its peak rudder is left,
    #   limit - margin - sigmas * std - (mean toward the turn's side),
    # is re-planned ahead of the ship, lead_m before its start, with every rudder of its
    # design divided by the shortfall (at most max_scale).
    turn_reserve: bool = False
    turn_reserve_sigmas: float = 2.0
    turn_reserve_margin_deg: float = 2.0
    turn_reserve_settle_s: float = 120.0     # followed this long before any decision
    turn_reserve_filter_s: float = 60.0      # low-pass of the mean and the spread
    turn_reserve_lead_m: float = 3000.0      # decided this far before the turn's planned start
    turn_reserve_max_scale: float = 3.0
    # a decided turn is looked at again every recheck_s of following until RESERVE_HOLD_M
    # before its start, and re-planned gentler again when what has been seen since asks for
    # a scale REPLAN_STEP (5 %) larger; never relaxed (0: decided once, lead_m ahead)
    turn_reserve_recheck_s: float = 30.0
    # the sea takes more in a turn than on a straight at the same heading: the ship loses
    # 30-50 % of its speed and the rudder's force with it (yaw moments of wind, waves and
    # current do not fall as fast): what the straights showed is multiplied by this
    turn_reserve_turn_factor: float = 1.0
    # ... on what the straights showed beyond this many degrees only (0: on all of it):
    # taken_in_turn = taken + (factor - 1) max(taken - from, 0)
    turn_reserve_factor_from_deg: float = 0.0
    # Drift angle in a turn per unit curvature, beta_turn = -D kappa [m] (course = heading +
    # beta; the hull sails crabwise, bow inside the turn). Fed forward on the planned track
    # so the sideslip filter only has to follow the rest (current, wind). 0 = off.
    turn_drift_m: float = 0.0
    # What the sideslip filter is cleared of before it low-passes the measured beta: the
    # plan's drift -D kappa(s) (plan), or the drift of the turn the ship is actually making,
    # -D r / U (yaw_rate). With `plan` a ship turning harder than the plan (a turn into the
    # rudder's stop, a disturbance it cannot hold) reads its own drift angle as current and
    # asks for still more turn: a positive feedback (docs/controller.md, "Sideslip").
    sideslip_drift_from: Literal["plan", "yaw_rate"] = "plan"
    # yaw_rate: r low-passed with this time constant first [s] (the drift builds up behind
    # the yaw rate, with the sway's lag; 0 = the present r)
    sideslip_drift_lag_s: float = 0.0
    # yaw_rate: only the yaw rate beyond the plan's U kappa +- this band counts as the ship's
    # own extra turn [deg/s] (0: all of it; the plan's drift inside the band)
    sideslip_drift_band_deg_s: float = 0.0
    # Euler prediction on the planned track: the applied rudder plus the plan's change
    # ahead (planned) or the applied rudder held (held, the paper's reading).
    prediction_rudder: Literal["planned", "held"] = "planned"
    sideslip_filter_s: float = 90.0      # low-pass time constant of beta (0 = unfiltered)
    use_sideslip: bool = True            # include -beta in Eq. 12
    # ILOS baseline (Fossen): chi_d = theta - atan((y_e + sigma y_int) / Delta)
    ilos_lookahead_m: float = 1000.0
    ilos_integral_gain: float = 0.3      # sigma (kappa in Fossen 2021) [m/s]: integral time Delta/sigma
    ilos_integration_band_m: float = 100.0  # integrate only while |y_e| is below this (anti-windup)

    def __post_init__(self) -> None:
        if not 0.0 < self.amplitude_deg < 90.0:
            raise ConfigError(f"amplitude_deg={self.amplitude_deg}: expected (0, 90)")
        if self.gain_per_m <= 0.0:
            raise ConfigError(f"gain_per_m={self.gain_per_m}: expected > 0")
        if self.weight_present < 0.0 or self.weight_future < 0.0:
            raise ConfigError("weight_present and weight_future must be >= 0")
        if self.weight_present + self.weight_future <= 0.0:
            raise ConfigError("weight_present + weight_future must be > 0")
        if not 0 <= self.prediction_steps <= 1000:
            raise ConfigError(f"prediction_steps={self.prediction_steps}: expected 0..1000")
        if self.prediction_step_s <= 0.0:
            raise ConfigError(f"prediction_step_s={self.prediction_step_s}: expected > 0")
        if self.acceptance_radius_m < 0.0:
            raise ConfigError(f"acceptance_radius_m={self.acceptance_radius_m}: expected >= 0")
        if self.wheel_over_turn_radius_m < 0.0:
            raise ConfigError(f"wheel_over_turn_radius_m={self.wheel_over_turn_radius_m}: expected >= 0")
        if self.sideslip_drift_band_deg_s < 0.0:
            raise ConfigError(f"sideslip_drift_band_deg_s={self.sideslip_drift_band_deg_s}: expected >= 0")
        if self.sideslip_drift_lag_s < 0.0:
            raise ConfigError(f"sideslip_drift_lag_s={self.sideslip_drift_lag_s}: expected >= 0")
        if self.turn_drift_m < 0.0:
            raise ConfigError(f"turn_drift_m={self.turn_drift_m}: expected >= 0")
        if self.turn_design_speed_mps <= 0.0:
            raise ConfigError(f"turn_design_speed_mps={self.turn_design_speed_mps}: expected > 0")
        if not (0.0 < self.turn_arc_rudder_deg < self.turn_peak_rudder_deg <= 45.0
                and self.turn_arc_rudder_deg <= self.turn_least_arc_rudder_deg
                < self.turn_least_peak_rudder_deg <= 45.0
                and self.turn_peak_rudder_deg <= self.turn_least_peak_rudder_deg):
            raise ConfigError("turn rudders: expected 0 < arc < peak <= least peak <= 45 and "
                              "arc <= least arc < least peak [deg]")
        if self.turn_reserve_sigmas < 0.0 or self.turn_reserve_margin_deg < 0.0:
            raise ConfigError("turn_reserve_sigmas and turn_reserve_margin_deg must be >= 0")
        if self.turn_reserve_settle_s <= 0.0 or self.turn_reserve_filter_s <= 0.0:
            raise ConfigError("turn_reserve_settle_s and turn_reserve_filter_s must be > 0")
        if not self.turn_reserve_recheck_s >= 0.0:
            raise ConfigError(f"turn_reserve_recheck_s={self.turn_reserve_recheck_s}: expected >= 0 (0: once)")
        if self.turn_reserve_lead_m <= 0.0:
            raise ConfigError(f"turn_reserve_lead_m={self.turn_reserve_lead_m}: expected > 0")
        if not 1.0 <= self.turn_reserve_turn_factor <= 3.0:
            raise ConfigError(f"turn_reserve_turn_factor={self.turn_reserve_turn_factor}: expected 1..3")
        if not 0.0 <= self.turn_reserve_factor_from_deg <= 35.0:
            raise ConfigError(f"turn_reserve_factor_from_deg={self.turn_reserve_factor_from_deg}: "
                              "expected 0..35")
        if not 1.0 <= self.turn_reserve_max_scale <= 10.0:
            raise ConfigError(f"turn_reserve_max_scale={self.turn_reserve_max_scale}: expected 1..10")
        if self.sideslip_filter_s < 0.0:
            raise ConfigError(f"sideslip_filter_s={self.sideslip_filter_s}: expected >= 0")
        if self.ilos_integration_band_m <= 0.0:
            raise ConfigError("ilos_integration_band_m must be > 0")
        if self.ilos_lookahead_m <= 0.0 or self.ilos_integral_gain < 0.0:
            raise ConfigError("ilos_lookahead_m must be > 0 and ilos_integral_gain >= 0")

    @property
    def amplitude_rad(self) -> float:
        return math.radians(self.amplitude_deg)
