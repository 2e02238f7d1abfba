"""Euler prediction of future positions (paper Eq. 8-11) and the weighted path error.

The design model (Eq. 3) is integrated forward with explicit Euler from the present
state, rudder and disturbance estimate held:
    x' = U cos(psi + beta), y' = U sin(psi + beta), psi' = r, r' = -r/T + b0 delta + f_hat.
Each predicted point is assigned to the leg it would be on by running the same
waypoint-switching rule along the predicted track (docs/controller.md). On a planned track
(`predict_track_errors`) each point is judged against the track at its own nearest point.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from autopilot.guidance.path import Path, SwitchRule, passed_waypoint
from autopilot.guidance.track import PlannedTrack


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


def predict_track_errors(p: PredictionInput, track: PlannedTrack, s0_m: float, steps: int,
                         step_s: float, planned_rudder: bool, drift_m: float = 0.0) -> np.ndarray:
    """Euler prediction (Eq. 8-9) judged against the planned track: errors e(k+j), Eq. 10.

    Each predicted point is measured against the track at its own nearest point, i.e. with
    the track's own direction there (the leg-aware idea of `predict_errors`, generalised to
    a continuous track). The rudder is the one applied now, held (`planned_rudder` False, as
    the paper), or that rudder plus the change of the design model's feed-forward along the
    track ahead, `(T U^2 kappa' + U kappa) / K` at s0 + U j T1 (`planned_rudder` True): the
    ship will be commanded the planned turn, so its prediction sails it too, and what is
    left is the error the present state (disturbance, offset, heading error) would cause.

    Args:
        p: present state (sideslip already filtered). track: the planned track.
        s0_m: arc length of the present nearest point. steps: n (>= 1). step_s: T1 [s].
        planned_rudder: see above; then the sideslip also follows the plan's drift angle,
            beta_j = beta + D (kappa(s0) - kappa(s_j)) with D = drift_m.
    Returns:
        Signed cross-track errors of the n predicted points [m] (positive right of the track).
    """
    speed, beta = p.speed_mps, p.sideslip_rad
    hints = s0_m + speed * step_s * np.arange(1, steps + 1)
    inv_t = 1.0 / p.time_constant_s
    accel0 = p.b0_per_s2 * p.rudder_rad + p.f_hat_rad_s2
    if planned_rudder:
        kap, dkap = track.kappa_at(np.concatenate(([s0_m], hints[:-1])))
        # b0 * delta_ff = (U^2 kappa' + U kappa / T): the yaw acceleration the plan asks for
        accel_ff = speed * speed * dkap + speed * kap * inv_t
        accel = accel0 + (accel_ff - accel_ff[0])
        betas = beta + drift_m * (kap[0] - kap)
    else:
        accel = np.full(steps, accel0)
        betas = np.full(steps, beta)
    # explicit Euler, vectorised: r_{j+1} = q r_j + T1 a_j (q = 1 - T1/T), psi_{j+1} = psi_j + T1 r_j,
    # position_{j+1} = position_j + T1 U (cos, sin)(psi_j + beta_j)
    q = 1.0 - step_s * inv_t
    powers = _powers(q, steps)
    r = powers * p.yaw_rate_rad_s + step_s * (_lower(q, steps) @ accel)   # r_0 .. r_{n-1}
    psi = p.heading_rad + step_s * np.concatenate(([0.0], np.cumsum(r[:-1])))
    chi = psi + betas
    ns = p.north_m + step_s * speed * np.cumsum(np.cos(chi))
    es = p.east_m + step_s * speed * np.cumsum(np.sin(chi))
    return track.project_many(ns, es, hints)


@lru_cache(maxsize=8)
def _powers(q: float, steps: int) -> np.ndarray:
    """q^j for j = 0 .. steps - 1."""
    return q ** np.arange(steps)


@lru_cache(maxsize=8)
def _lower(q: float, steps: int) -> np.ndarray:
    """M[j, i] = q^(j - 1 - i) for i < j (0 elsewhere): r_j = q^j r_0 + T1 sum_i M[j, i] a_i."""
    j = np.arange(steps)[:, None]
    i = np.arange(steps)[None, :]
    return np.where(i < j, q ** np.maximum(j - 1 - i, 0), 0.0)
