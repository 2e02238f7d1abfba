"""Backstepping virtual heading with Euler-predicted path error (paper Eq. 6, 11, 12).

`psi_d = -A tanh(g y_E) - beta + theta` (Eq. 12) with amplitude A [rad] and gain g [1/m]
named by role (the paper's c1 and c0, whose names it swaps between Eq. 6 and Eq. 12).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from autopilot.guidance.frozen import fast_init
from autopilot.guidance.params import GuidanceParams
from autopilot.guidance.path import Path
from autopilot.guidance.prediction import PredictionInput, predict_errors
from autopilot.units import wrap_pi


@fast_init
@dataclass(frozen=True)
class GuidanceOutput:
    psi_d_rad: float            # virtual (desired) heading
    cross_track_m: float        # y_e to the active leg (planned track: to the track)
    leg_angle_rad: float        # theta of the active leg (planned track: of the track here)
    sideslip_rad: float         # beta used (filtered), course = psi + beta
    weighted_error_m: float     # y_E of Eq. 11 for the active leg (diagnostic)
    rate_ff_rad_s: float = 0.0  # planned track: desired yaw rate U kappa of the turn
    accel_ff_rad_s2: float = 0.0  # planned track: its rate U^2 dkappa/ds


def virtual_heading(weighted_error_m: float, leg_angle_rad: float, sideslip_rad: float,
                    amplitude_rad: float, gain_per_m: float) -> float:
    """Paper Eq. 12: psi_d = theta - A tanh(g y_E) - beta, wrapped to [-pi, pi).

    Args:
        weighted_error_m: y_E [m]. leg_angle_rad: theta. sideslip_rad: beta.
        amplitude_rad: A. gain_per_m: g [1/m].
    """
    return wrap_pi(leg_angle_rad - amplitude_rad * math.tanh(gain_per_m * weighted_error_m)
                   - sideslip_rad)


def combine_leg_aware(present_error_m: float, active_index: int, legs: tuple[int, ...],
                      errors_m: tuple[float, ...], path: Path, p: GuidanceParams) -> tuple[float, float]:
    """Combine present and predicted errors, each against the leg it belongs to.

    Points are grouped by leg. Each group l gets the weighted mean of its errors scaled to
    the full weight W = P + n Q, so that with every point on the active leg the result is
    exactly Eq. 11-12; its course demand is chi_l = theta_l - A tanh(g y_E,l). The groups'
    course demands are averaged on the circle with their total weights. A point past the
    switching point therefore pulls toward the next leg, with that leg's angle.

    Returns:
        (course demand chi = psi_d + beta [rad], y_E of the active group [m]).
    """
    total_w = p.weight_present + p.weight_future * len(errors_m)
    groups: dict[int, list[float]] = {active_index: [p.weight_present, p.weight_present * present_error_m]}
    for leg_index, err in zip(legs, errors_m):
        g = groups.setdefault(leg_index, [0.0, 0.0])
        g[0] += p.weight_future
        g[1] += p.weight_future * err
    a, gain = p.amplitude_rad, p.gain_per_m
    s = c = 0.0
    y_e_active = 0.0
    for leg_index, (w, wsum) in groups.items():
        if w <= 0.0:
            continue
        y_e_group = total_w * wsum / w
        if leg_index == active_index:
            y_e_active = y_e_group
        chi = path.leg_to(leg_index).theta_rad - a * math.tanh(gain * y_e_group)
        s += w * math.sin(chi)
        c += w * math.cos(chi)
    return math.atan2(s, c), y_e_active


class BacksteppingGuidance:
    """Virtual heading from the active leg with Euler-predicted future errors.

    Holds one piece of state: the low-passed sideslip angle (unfiltered, -beta in Eq. 12
    is positive feedback through rudder -> drift -> psi_d; docs/controller.md).
    """

    def __init__(self, params: GuidanceParams) -> None:
        self.params = params
        self._beta_f: float | None = None

    def reset(self, sideslip_rad: float | None = None) -> None:
        """Re-seed the sideslip filter (None: from the next measurement)."""
        self._beta_f = sideslip_rad

    def filtered_sideslip(self, sideslip_rad: float, dt: float) -> float:
        """First-order low-pass of beta with time constant sideslip_filter_s."""
        tau = self.params.sideslip_filter_s
        if self._beta_f is None or tau <= 0.0:
            self._beta_f = sideslip_rad
        else:
            self._beta_f += min(dt / tau, 1.0) * wrap_pi(sideslip_rad - self._beta_f)
        return self._beta_f

    def update(self, path: Path, active_index: int, state: PredictionInput, dt: float) -> GuidanceOutput:
        """One guidance step.

        Args:
            path: the mission path. active_index: waypoint steered to (>= 1).
            state: present state; its sideslip_rad is the raw measurement (filtered here).
            dt: time since the last update [s].
        Returns:
            The virtual heading and diagnostics.
        """
        p = self.params
        beta = self.filtered_sideslip(state.sideslip_rad, dt) if p.use_sideslip else 0.0
        leg = path.leg_to(active_index)
        _, y_e = leg.errors(state.north_m, state.east_m)
        if p.prediction_steps > 0:
            pred = predict_errors(replace(state, sideslip_rad=beta), path, active_index, p.prediction_steps,
                                  p.prediction_step_s, p.switching)
            if p.prediction_mode == "leg_aware":
                chi, y_big = combine_leg_aware(y_e, active_index, pred.legs, pred.errors_m, path, p)
                psi_d = wrap_pi(chi - beta)
            else:
                # literal Eq. 10-12: every point's error against its own leg, summed, with
                # the active leg's theta.
                y_big = p.weight_present * y_e + p.weight_future * sum(pred.errors_m)
                psi_d = virtual_heading(y_big, leg.theta_rad, beta, p.amplitude_rad, p.gain_per_m)
        else:
            y_big = p.weight_present * y_e
            psi_d = virtual_heading(y_big, leg.theta_rad, beta, p.amplitude_rad, p.gain_per_m)
        return GuidanceOutput(psi_d, y_e, leg.theta_rad, beta, y_big)
