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

import numpy as np
from numba import njit

from autopilot.guidance.frozen import fast_init
from autopilot.guidance.path import Path, SwitchRule
from autopilot.guidance.track import (N_DDK, N_DKA, N_DKAPPA, N_DS, N_KAPPA, N_S, PlannedTrack,
                                      project_point)


@fast_init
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
    radii = path.radii_m
    # passed_waypoint(leg, n, e, rule, radius) inlined with the leg's numbers in locals (the
    # same comparisons and products; this loop is the polyline controller's hot path)
    circle, normal = rule in ("circle", "either"), rule in ("normal_line", "either")
    leg = path.leg_to(index)
    end_n, end_e, lc, ls = leg.end_n_m, leg.end_e_m, leg.cos_t, leg.sin_t
    rad = radii[index] if radius_m is None else radius_m
    act_n, act_e, act_c, act_s = leg.start_n_m, leg.start_e_m, leg.cos_t, leg.sin_t
    start_n, start_e = act_n, act_e
    legs, errs, errs_active = [], [], []
    cos, sin = math.cos, math.sin
    adv = step_s * speed
    for _ in range(steps):
        chi = psi + beta
        n += adv * cos(chi)
        e += adv * sin(chi)
        psi += step_s * r
        r += step_s * (a * r + bu)
        while index < last:
            dn, de = n - end_n, e - end_e
            if not ((circle and dn * dn + de * de <= rad * rad)
                    or (normal and dn * lc + de * ls >= 0.0)):
                break
            index += 1
            leg = path.leg_to(index)
            end_n, end_e, lc, ls = leg.end_n_m, leg.end_e_m, leg.cos_t, leg.sin_t
            start_n, start_e = leg.start_n_m, leg.start_e_m
            rad = radii[index] if radius_m is None else radius_m
        dn, de = n - start_n, e - start_e
        legs.append(index)
        errs.append(-dn * ls + de * lc)
        dn, de = n - act_n, e - act_e
        errs_active.append(-dn * act_s + de * act_c)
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
    out = np.empty(max(steps, 0))
    _predict_track(p, track, s0_m, step_s, planned_rudder, drift_m, out)
    return out


def predict_track_error_sum(p: PredictionInput, track: PlannedTrack, s0_m: float, steps: int,
                            step_s: float, planned_rudder: bool, drift_m: float = 0.0) -> float:
    """sum_j e(k+j) of `predict_track_errors` (what Eq. 11 needs), summed in order j = 1..n."""
    return _predict_track(p, track, s0_m, step_s, planned_rudder, drift_m, np.empty(max(steps, 0)))


def _predict_track(p: PredictionInput, track: PlannedTrack, s0_m: float, step_s: float,
                   planned_rudder: bool, drift_m: float, out: np.ndarray) -> float:
    return _predict_track_kernel(track.nodes, track.inv_ds, track._last_seg, track.length_m,
                                 p.north_m, p.east_m, p.heading_rad, p.yaw_rate_rad_s,
                                 p.speed_mps, p.sideslip_rad, p.b0_per_s2 * p.rudder_rad + p.f_hat_rad_s2,
                                 p.time_constant_s, s0_m, step_s, planned_rudder, drift_m, out)


@njit("float64(float64[:, ::1], float64, int64, float64, float64, float64, float64, float64, float64,"
      " float64, float64, float64, float64, float64, boolean, float64, float64[::1])", cache=True)
def _predict_track_kernel(nodes: np.ndarray, inv_ds: float, last: int, length: float,
                          north: float, east: float, psi: float, r: float, speed: float,
                          beta: float, accel0: float, time_constant_s: float, s0: float,
                          step_s: float, planned: bool, drift: float, out: np.ndarray) -> float:
    """The prediction of `predict_track_errors` into out (len n), compiled; returns the sum.

    Explicit Euler of the design model from the present state (Eq. 8-9):
        chi_j = psi_j + beta_j, position_{j+1} = position_j + T1 U (cos, sin) chi_j,
        psi_{j+1} = psi_j + T1 r_j, r_{j+1} = (1 - T1 / T) r_j + T1 a_j,
    with a_j = b0 delta + f_hat held, plus (planned) the change of the plan's yaw
    acceleration b0 delta_ff = U^2 kappa' + U kappa / T at s0 + U T1 j from j = 0, and
    beta_j = beta + D (kappa_0 - kappa_j). Each point j+1 is projected onto the track from
    the hint s0 + U T1 (j + 1) (`project_point`, two Newton steps).
    """
    adv = speed * step_s
    if not (math.isfinite(s0) and math.isfinite(adv)):
        out[:] = math.nan           # no node index from them (project_point guards the rest)
        return math.nan
    q = 1.0 - step_s / time_constant_s
    inv_t = 1.0 / time_constant_s
    kap0 = 0.0
    ff0 = 0.0
    n, e = north, east
    total = 0.0
    for j in range(out.shape[0]):
        a = accel0
        chi = psi + beta
        if planned:
            sj = min(max(s0 + adv * j, 0.0), length)
            k = min(int(sj * inv_ds), last)
            t = (sj - nodes[N_S, k]) / nodes[N_DS, k]
            kap = nodes[N_KAPPA, k] + t * nodes[N_DKA, k]
            dkap = nodes[N_DKAPPA, k] + t * nodes[N_DDK, k]
            ff = (speed * speed) * dkap + (speed * inv_t) * kap
            if j == 0:
                kap0, ff0 = kap, ff
            a = accel0 + (ff - ff0)
            chi = psi + (beta + drift * kap0) - drift * kap
        n += adv * math.cos(chi)
        e += adv * math.sin(chi)
        psi += step_s * r
        r = q * r + step_s * a
        err = project_point(nodes, inv_ds, last, length, n, e, s0 + adv * (j + 1), 2)
        out[j] = err
        total += err
    return total
