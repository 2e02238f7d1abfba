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
    # > 0: size each waypoint's circle by its turn, max(acceptance_radius_m, R tan(|turn|/2)),
    # the wheel-over distance of a turn on a circle of this radius; 0: one fixed circle.
    wheel_over_turn_radius_m: float = 0.0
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
        if self.sideslip_filter_s < 0.0:
            raise ConfigError(f"sideslip_filter_s={self.sideslip_filter_s}: expected >= 0")
        if self.ilos_integration_band_m <= 0.0:
            raise ConfigError("ilos_integration_band_m must be > 0")
        if self.ilos_lookahead_m <= 0.0 or self.ilos_integral_gain < 0.0:
            raise ConfigError("ilos_lookahead_m must be > 0 and ilos_integral_gain >= 0")

    @property
    def amplitude_rad(self) -> float:
        return math.radians(self.amplitude_deg)
