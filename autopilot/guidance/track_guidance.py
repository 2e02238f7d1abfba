"""Guidance along the planned track: the paper's law on the track, or ILOS on it.

Backstepping (paper Eq. 11-12) with the error and direction of the track's nearest point,
`psi_d = theta(s) - A tanh(g y_E) - beta`, `y_E = P e(k) + Q sum e(k+j)`, where each
predicted point's error e(k+j) is measured against the track at its own nearest point
(`predict_track_errors`). ILOS (Fossen) likewise uses the track's error and direction.
Both hand the heading controller the turn's feed-forward: the desired yaw rate
`r_d = U kappa(s)` and its rate `U^2 dkappa/ds` at the nearest point (docs/controller.md).
"""
from __future__ import annotations

import math

from autopilot.guidance.backstepping import BacksteppingGuidance, GuidanceOutput
from autopilot.guidance.ilos import IlosGuidance
from autopilot.guidance.params import GuidanceParams
from autopilot.guidance.prediction import PredictionInput, predict_track_error_sum
from autopilot.guidance.track import PlannedTrack, TrackPoint
from autopilot.units import wrap_pi

_MIN_SPEED = 0.5        # [m/s] below it the drift -D r / U is taken at 0.5 m/s (no division by ~0)


def turn_feedforward(point: TrackPoint, speed_mps: float, drift_m: float) -> tuple[float, float]:
    """(r_d [rad/s], r_d' [rad/s^2]) of the track at point for a ship at speed_mps.

    r_d = U kappa + U D kappa': the course turns at U kappa and the heading also follows
    the turn's drift angle -D kappa (drift_m = D); r_d' = U^2 kappa' (the drift's second
    derivative is left out: kappa'' is not sampled).
    """
    u = speed_mps
    return u * point.kappa_per_m + u * drift_m * point.dkappa_per_m2, u * u * point.dkappa_per_m2


class TrackBackstepping(BacksteppingGuidance):
    """Eq. 11-12 on the planned track.

    beta = -D kappa(s) + LPF(beta_measured + D kappa(s)): the turn's drift angle is known
    from the plan, so the low-pass (sideslip_filter_s) only follows the rest (current, wind)
    and does not lag each turn.
    """

    _r_f: float | None = None          # the low-passed yaw rate (sideslip_drift_lag_s)

    def reset(self, sideslip_rad: float | None = None) -> None:
        super().reset(sideslip_rad)
        self._r_f = None

    def update_track(self, track: PlannedTrack, point: TrackPoint, state: PredictionInput,
                     dt: float) -> GuidanceOutput:
        """One guidance step.

        Args:
            track: the planned track. point: the ship's nearest point on it.
            state: present state; its sideslip_rad is the raw measurement (filtered here).
            dt: time since the last update [s].
        """
        p = self.params
        beta_turn = -p.turn_drift_m * point.kappa_per_m
        beta = 0.0
        if p.use_sideslip:
            if p.sideslip_drift_from == "yaw_rate":
                r = state.yaw_rate_rad_s
                if self._r_f is None or p.sideslip_drift_lag_s <= 0.0:
                    self._r_f = r
                else:
                    self._r_f += min(dt / p.sideslip_drift_lag_s, 1.0) * (r - self._r_f)
                u = max(state.speed_mps, _MIN_SPEED)
                band = math.radians(p.sideslip_drift_band_deg_s)
                excess = self._r_f - u * point.kappa_per_m        # beyond the plan's turn rate
                excess = math.copysign(max(abs(excess) - band, 0.0), excess)
                sailed = beta_turn - p.turn_drift_m * excess / u
            else:
                sailed = beta_turn
            beta = beta_turn + self.filtered_sideslip(state.sideslip_rad - sailed, dt)
        y_big = p.weight_present * point.cross_m
        if p.prediction_steps > 0:
            st = state
            pred = PredictionInput(st.north_m, st.east_m, st.heading_rad, st.yaw_rate_rad_s,
                                   st.speed_mps, beta, st.rudder_rad, st.f_hat_rad_s2,
                                   st.b0_per_s2, st.time_constant_s)   # (replace() costs 3x)
            y_big += p.weight_future * predict_track_error_sum(
                pred, track, point.s_m, p.prediction_steps,
                p.prediction_step_s, p.prediction_rudder == "planned",
                p.turn_drift_m if p.use_sideslip else 0.0)
        psi_d = wrap_pi(point.theta_rad - p.amplitude_rad * math.tanh(p.gain_per_m * y_big) - beta)
        rate, accel = turn_feedforward(point, state.speed_mps, p.turn_drift_m if p.use_sideslip else 0.0)
        return GuidanceOutput(psi_d, point.cross_m, point.theta_rad, beta, y_big, rate, accel)


class TrackIlos(IlosGuidance):
    """ILOS on the planned track; the integral restarts when a waypoint is passed."""

    def update_track(self, track: PlannedTrack, point: TrackPoint, state: PredictionInput,
                     dt: float, active_index: int) -> GuidanceOutput:
        """One guidance step (arguments as TrackBackstepping.update_track; active_index:
        the waypoint steered to, whose change restarts the integral)."""
        drift = self.params.turn_drift_m
        chi_d, y_eff = self.steer(point.cross_m, point.theta_rad, active_index, dt)
        beta_turn = -drift * point.kappa_per_m      # the turn's known crab; the integral the rest
        rate, accel = turn_feedforward(point, state.speed_mps, drift)
        return GuidanceOutput(wrap_pi(chi_d - beta_turn), point.cross_m, point.theta_rad, beta_turn,
                              y_eff, rate, accel)


def make_track_guidance(params: GuidanceParams) -> TrackBackstepping | TrackIlos:
    return TrackBackstepping(params) if params.law == "backstepping" else TrackIlos(params)
