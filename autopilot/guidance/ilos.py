"""Integral line-of-sight guidance (Fossen), the outside baseline.

chi_d = theta - atan((y_e + sigma y_int) / Delta),
y_int' = Delta y_e / ((y_e + sigma y_int)^2 + Delta^2)
(Fossen, Handbook of Marine Craft Hydrodynamics and Motion Control, 2nd ed., ILOS).
The integral term absorbs the crab angle, so no sideslip measurement enters. The integral
is reset on each new leg and only runs while |y_e| < ilos_integration_band_m (conditional
integration), so the turn transient does not wind it up.
"""
from __future__ import annotations

import math

from autopilot.guidance.backstepping import GuidanceOutput
from autopilot.guidance.params import GuidanceParams
from autopilot.guidance.path import Path
from autopilot.guidance.prediction import PredictionInput
from autopilot.units import wrap_pi


class IlosGuidance:
    """ILOS with lookahead Delta and integral gain sigma; integral reset on leg change."""

    def __init__(self, params: GuidanceParams) -> None:
        self.params = params
        self._y_int_m = 0.0
        self._leg = -1

    def reset(self, sideslip_rad: float | None = None) -> None:
        self._y_int_m = 0.0
        self._leg = -1

    def update(self, path: Path, active_index: int, state: PredictionInput, dt: float) -> GuidanceOutput:
        p = self.params
        leg = path.leg_to(active_index)
        if active_index != self._leg:
            self._leg, self._y_int_m = active_index, 0.0
        _, y_e = leg.errors(state.north_m, state.east_m)
        delta_m, sigma = p.ilos_lookahead_m, p.ilos_integral_gain
        y_eff = y_e + sigma * self._y_int_m
        if abs(y_e) < p.ilos_integration_band_m:   # conditional integration: no windup in turns
            self._y_int_m += dt * delta_m * y_e / (y_eff * y_eff + delta_m * delta_m)
        psi_d = wrap_pi(leg.theta_rad - math.atan2(y_eff, delta_m))
        return GuidanceOutput(psi_d, y_e, leg.theta_rad, 0.0, y_eff)
