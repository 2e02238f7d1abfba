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
        leg = path.leg_to(active_index)
        _, y_e = leg.errors(state.north_m, state.east_m)
        psi_d, y_eff = self.steer(y_e, leg.theta_rad, active_index, dt)
        return GuidanceOutput(psi_d, y_e, leg.theta_rad, 0.0, y_eff)

    def steer(self, y_e: float, theta_rad: float, leg_key: int, dt: float) -> tuple[float, float]:
        """ILOS course demand for cross-track error y_e [m] to a path of direction theta.

        Args:
            leg_key: identifies the leg; a change restarts the integral. dt: step [s].
        Returns:
            (chi_d [rad], the effective error y_e + sigma y_int [m]).
        """
        p = self.params
        if leg_key != self._leg:
            self._leg, self._y_int_m = leg_key, 0.0
        delta_m, sigma = p.ilos_lookahead_m, p.ilos_integral_gain
        y_eff = y_e + sigma * self._y_int_m
        if abs(y_e) < p.ilos_integration_band_m:   # conditional integration: no windup in turns
            self._y_int_m += dt * delta_m * y_e / (y_eff * y_eff + delta_m * delta_m)
        return wrap_pi(theta_rad - math.atan2(y_eff, delta_m)), y_eff
