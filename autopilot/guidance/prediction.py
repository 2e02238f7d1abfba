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

from autopilot.guidance.frozen import fast_init
from autopilot.guidance.path import Path, SwitchRule
from autopilot.guidance.track import PlannedTrack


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
    return np.array(_predict_track(p, track, s0_m, steps, step_s, planned_rudder, drift_m))


def predict_track_error_sum(p: PredictionInput, track: PlannedTrack, s0_m: float, steps: int,
                            step_s: float, planned_rudder: bool, drift_m: float = 0.0) -> float:
    """sum_j e(k+j) of `predict_track_errors` (what Eq. 11 needs), without building an array."""
    errs = _predict_track(p, track, s0_m, steps, step_s, planned_rudder, drift_m)
    # as Python floats: sum() over numpy scalars is 4x slower, with the same additions in order
    return sum(errs.tolist() if isinstance(errs, np.ndarray) else errs)


def _predict_track(p: PredictionInput, track: PlannedTrack, s0_m: float, steps: int,
                   step_s: float, planned_rudder: bool, drift_m: float) -> np.ndarray | list[float]:
    if steps <= 0:
        return []
    errs = _predict_on_straight(p, track, s0_m, steps, step_s)
    if errs is not None:
        return errs
    speed, beta = p.speed_mps, p.sideslip_rad
    # adv and s0 as 0-d arrays: each is an operand of several array operations below, and
    # numpy 2 is slower with a Python float operand than with a 0-d array (the same values)
    adv = np.array(speed * step_s)
    s0 = np.array(s0_m)
    inv_t = 1.0 / p.time_constant_s
    accel0 = p.b0_per_s2 * p.rudder_rad + p.f_hat_rad_s2
    m = _euler_matrices(1.0 - step_s * inv_t, steps, step_s)
    if planned_rudder:
        kap, dkap = track.kappa_at(s0 + adv * m.j0)           # at s0 + U T1 j, j = 0 .. n-1
        # b0 * delta_ff = (U^2 kappa' + U kappa / T): the yaw acceleration the plan asks for
        accel_ff = (speed * speed) * dkap + (speed * inv_t) * kap
        # psi_j = psi_0 + T1 sum_{i<j} r_i, r_j = q^j r_0 + T1 sum_{i<j} q^(j-1-i) a_i
        psi = (m.psi_a @ (accel_ff - accel_ff[0])) + (p.heading_rad + m.psi_r0 * p.yaw_rate_rad_s
                                                      + m.psi_a_sum * accel0)
        chi = psi + (beta + drift_m * kap[0]) - drift_m * kap
    else:
        chi = (p.heading_rad + beta) + (m.psi_r0 * p.yaw_rate_rad_s + m.psi_a_sum * accel0)
    # position_{j+1} = position_j + T1 U (cos, sin)(psi_j + beta_j)
    ns = np.add.accumulate(np.cos(chi)) * adv + p.north_m
    es = np.add.accumulate(np.sin(chi)) * adv + p.east_m
    return track.project_many(ns, es, s0 + adv * m.j1)


def _predict_on_straight(p: PredictionInput, track: PlannedTrack, s0_m: float, steps: int,
                         step_s: float) -> list[float] | None:
    """The errors where the whole prediction lies on one straight run of the track, else None.

    There the curvature is 0 (the planned rudder and drift are the present ones, held) and
    each point's Newton projection ends at the foot of its perpendicular, so its error is
    the signed distance to the run's line: the same values up to float round-off, in scalar
    arithmetic (for 40 points faster than numpy, whose per-call cost is then all its cost).
    A point whose foot leaves the run sends the whole prediction to the general code.
    """
    adv = p.speed_mps * step_s
    s_end = s0_m + adv * steps
    run = track.straight_run(min(s0_m, s_end), max(s0_m, s_end))
    if run is None:
        return None
    s_a, _, lo_ok, hi_ok, na, ea, c, sn, _ = run
    q = 1.0 - step_s / p.time_constant_s
    t_accel = step_s * (p.b0_per_s2 * p.rudder_rad + p.f_hat_rad_s2)
    beta = p.sideslip_rad
    r = p.yaw_rate_rad_s
    psi = p.heading_rad
    dn = p.north_m - na
    de = p.east_m - ea
    cos, sin = math.cos, math.sin
    errs = []
    lo = hi = dn * c + de * sn              # along-track offsets of the points from s_a
    for _ in range(steps):
        chi = psi + beta
        dn += adv * cos(chi)
        de += adv * sin(chi)
        psi += step_s * r
        r = q * r + t_accel
        errs.append(de * c - dn * sn)
        along = dn * c + de * sn
        if along < lo:
            lo = along
        elif along > hi:
            hi = along
    # every point's Newton path runs between its hint and its foot: both on the run
    if not (lo_ok <= s_a + lo and s_a + hi <= hi_ok):
        return None
    return errs


class _EulerMatrices:
    """The explicit Euler recurrence of the design model as matrices (per q, n, T1).

    j0 = 0 .. n-1, j1 = 1 .. n; psi_j - psi_0 = psi_r0[j] r_0 + (psi_a @ a)[j] for the
    yaw accelerations a_i; psi_a_sum = psi_a's row sums (a held).
    """

    def __init__(self, q: float, steps: int, step_s: float) -> None:
        j = np.arange(steps)
        self.j0 = j.astype(float)
        self.j1 = self.j0 + 1.0
        powers = q ** self.j0                                       # r_j = q^j r_0 + ...
        lower = np.where(j[None, :] < j[:, None],
                         q ** np.maximum(j[:, None] - 1 - j[None, :], 0), 0.0) * step_s
        strict = np.tril(np.ones((steps, steps)), -1) * step_s      # psi_j = psi_0 + T1 sum_{i<j} r_i
        self.psi_r0 = strict @ powers
        self.psi_a = strict @ lower
        self.psi_a_sum = self.psi_a.sum(axis=1)


@lru_cache(maxsize=8)
def _euler_matrices(q: float, steps: int, step_s: float) -> _EulerMatrices:
    return _EulerMatrices(q, steps, step_s)
