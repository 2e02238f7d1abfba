"""Euler prediction of future positions (paper Eq. 8-11) and the weighted path error.

The design model (Eq. 3) is integrated forward with explicit Euler from the present
state, rudder and disturbance estimate held:
    x' = U cos(psi + beta), y' = U sin(psi + beta), psi' = r, r' = -r/T + b0 delta + f_hat.
Each predicted point is assigned to the leg it would be on by running the same
waypoint-switching rule along the predicted track (docs/controller.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.guidance.path import Path, SwitchRule, passed_waypoint


@dataclass(frozen=True)
class PredictionInput:
    """Present state for the predictor (local frame; see autopilot.types)."""

    north_m: float
    east_m: float
    heading_rad: float
    yaw_rate_rad_s: float
    speed_mps: float            # speed through the design model, held
    sideslip_rad: float         # beta (course = psi + beta), held
    rudder_rad: float           # held
    f_hat_rad_s2: float         # held
    b0_per_s2: float            # K/T
    time_constant_s: float      # T


@dataclass(frozen=True)
class PredictedErrors:
    """Cross-track errors of the predicted points, grouped by the leg they belong to."""

    legs: tuple[int, ...]           # leg end index of each predicted point j = 1..n
    errors_m: tuple[float, ...]     # y_e of each predicted point against its own leg
    errors_active_m: tuple[float, ...]  # y_e of each point against the active leg's line


def predict_errors(p: PredictionInput, path: Path, active_index: int, steps: int,
                   step_s: float, rule: SwitchRule, radius_m: float | None = None) -> PredictedErrors:
    """Predict `steps` future positions with step `step_s` and their cross-track errors.

    Args:
        p: present state. path: the mission path. active_index: the waypoint steered to.
        steps: n (>= 0). step_s: T1 [s]. rule: waypoint switching rule.
        radius_m: one circle of acceptance for every waypoint; None (the controller's way)
            uses the path's own per-waypoint radii, i.e. exactly the real switching rule.
    Returns:
        Per-point leg index and cross-track errors (Eq. 10).
    """
    n, e, psi, r = p.north_m, p.east_m, p.heading_rad, p.yaw_rate_rad_s
    a = -1.0 / p.time_constant_s
    bu = p.b0_per_s2 * p.rudder_rad + p.f_hat_rad_s2
    speed, beta = p.speed_mps, p.sideslip_rad
    index = active_index
    last = path.last_index
    leg = path.leg_to(index)
    active = leg
    legs, errs, errs_active = [], [], []
    cos, sin = math.cos, math.sin
    for _ in range(steps):
        chi = psi + beta
        n += step_s * speed * cos(chi)
        e += step_s * speed * sin(chi)
        psi += step_s * r
        r += step_s * (a * r + bu)
        while index < last and passed_waypoint(leg, n, e, rule,
                                               path.radii_m[index] if radius_m is None else radius_m):
            index += 1
            leg = path.leg_to(index)
        dn, de = n - leg.start_n_m, e - leg.start_e_m
        legs.append(index)
        errs.append(-dn * leg.sin_t + de * leg.cos_t)
        dn, de = n - active.start_n_m, e - active.start_e_m
        errs_active.append(-dn * active.sin_t + de * active.cos_t)
    return PredictedErrors(tuple(legs), tuple(errs), tuple(errs_active))
