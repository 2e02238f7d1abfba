"""Guidance along the planned track: Eq. 11-12 with the track's error and direction, the
Euler prediction judged against the track, and the turn's feed-forward."""
import math

import numpy as np
import pytest

from autopilot.guidance.params import GuidanceParams
from autopilot.guidance.planner import plan_track
from autopilot.guidance.prediction import PredictionInput, predict_track_errors
from autopilot.guidance.track_guidance import TrackBackstepping, TrackIlos, turn_feedforward
from autopilot.guidance.turns import TurnDesign
from autopilot.types import Waypoint

K, T, U = 0.048, 92.3, 7.2
DESIGN = TurnDesign.from_nomoto(K, T, U, math.radians(6), math.radians(12), math.radians(10),
                                math.radians(16))
TRACK = plan_track([Waypoint(0, 0), Waypoint(6000, 0), Waypoint(6000, 6000)], DESIGN)
TURN = TRACK.turns[0]


def state(n, e, psi=0.0, r=0.0, rudder=0.0, beta=0.0, f=0.0, speed=U):
    return PredictionInput(n, e, psi, r, speed, beta, rudder, f, K / T, T)


def params(**kw):
    base = dict(sideslip_filter_s=0.0, gain_per_m=0.001, amplitude_deg=45.0, weight_present=1.0,
                weight_future=0.05, prediction_steps=40, prediction_step_s=1.75)
    base.update(kw)
    return GuidanceParams(track="planned", **base)


def test_on_a_straight_with_n_zero_it_is_eq_12_with_the_tracks_error():
    g = TrackBackstepping(params(prediction_steps=0))
    p = TRACK.locate(1000.0, 40.0, 0.0)
    out = g.update_track(TRACK, p, state(1000.0, 40.0, beta=0.02), 0.1)
    assert out.cross_track_m == pytest.approx(40.0)
    assert out.psi_d_rad == pytest.approx(-math.radians(45) * math.tanh(0.001 * 40.0) - 0.02)
    assert (out.rate_ff_rad_s, out.accel_ff_rad_s2) == (0.0, 0.0)


def test_on_a_straight_the_prediction_is_eq_11_exactly():
    """All points on the straight: y_E = P e0 + Q sum e_j with e_j = e0 + j T1 U sin(psi)."""
    p = params()
    s = state(1000.0, 20.0, psi=math.radians(5.0))
    errs = predict_track_errors(s, TRACK, 1000.0, 40, 1.75, planned_rudder=True)
    expected = 20.0 + np.arange(1, 41) * 1.75 * U * math.sin(math.radians(5.0))
    assert errs == pytest.approx(expected, abs=1e-6)
    out = TrackBackstepping(p).update_track(TRACK, TRACK.locate(1000.0, 20.0, 0.0), s, 0.1)
    assert out.weighted_error_m == pytest.approx(20.0 + 0.05 * expected.sum(), abs=1e-6)


def test_a_ship_sailing_the_planned_turn_predicts_it_with_the_planned_rudder():
    """Exactly on the track at the turn's start, with the plan's rudder change fed to the
    predictor (and no disturbance), the predicted points stay near the track; with the rudder
    held (the paper's reading) they run straight on, outside the turn (negative errors)."""
    s0 = TURN.start_s_m - 50.0
    n, e, th, *_ = TRACK.at(s0)
    s = state(n, e, psi=th)
    planned = predict_track_errors(s, TRACK, s0, 40, 1.75, planned_rudder=True)
    held = predict_track_errors(s, TRACK, s0, 40, 1.75, planned_rudder=False)
    assert np.abs(planned).max() < 3.0
    assert held[-1] < -15.0 and np.all(np.diff(held[10:]) < 0.0)


def test_a_predicted_point_is_judged_with_the_tracks_own_direction_there():
    """In the turn the error is measured square to the track at the point's own nearest
    point: a point 30 m right of the track mid-turn has error +30 whatever the leg."""
    s_mid = 0.5 * (TURN.start_s_m + TURN.end_s_m)
    n, e, th, *_ = TRACK.at(s_mid)
    pn, pe = n - 30.0 * math.sin(th), e + 30.0 * math.cos(th)
    err = TRACK.project_many(np.array([pn]), np.array([pe]), np.array([s_mid - 200.0]))
    assert err[0] == pytest.approx(30.0, abs=0.05)


def test_feed_forward_is_the_turns_yaw_rate_and_its_rate():
    s_mid = 0.5 * (TURN.start_s_m + TURN.end_s_m)
    p = TRACK.locate(*TRACK.at(s_mid)[:2], s_mid)
    rate, accel = turn_feedforward(p, 6.0, 0.0)
    assert rate == pytest.approx(6.0 / TURN.radius_m, rel=1e-3)       # on the arc: U / R
    assert accel == pytest.approx(0.0, abs=1e-9)
    s_in = TURN.start_s_m + 100.0                                    # entry: kappa rising
    p = TRACK.locate(*TRACK.at(s_in)[:2], s_in)
    rate, accel = turn_feedforward(p, 6.0, 74.0)
    assert accel == pytest.approx(36.0 * p.dkappa_per_m2) and accel > 0.0
    assert rate == pytest.approx(6.0 * p.kappa_per_m + 6.0 * 74.0 * p.dkappa_per_m2)


def test_the_turns_drift_angle_is_fed_forward_not_filtered():
    """Mid-turn, a ship sailing with exactly the turn's drift angle beta = -D kappa sees it
    at once, although the sideslip filter is 100 s."""
    g = TrackBackstepping(params(prediction_steps=0, sideslip_filter_s=100.0, turn_drift_m=74.0))
    s_mid = 0.5 * (TURN.start_s_m + TURN.end_s_m)
    n, e, th, kap, _ = TRACK.at(s_mid)
    g.reset(0.0)
    out = g.update_track(TRACK, TRACK.locate(n, e, s_mid), state(n, e, beta=-74.0 * kap), 0.1)
    assert out.sideslip_rad == pytest.approx(-74.0 * kap, rel=1e-3)
    assert out.psi_d_rad == pytest.approx(th + 74.0 * kap, abs=1e-4)


@pytest.mark.parametrize("source", ["plan", "yaw_rate"])
def test_a_turn_off_the_plan_is_read_as_its_own_drift_only_from_the_yaw_rate(source):
    """On a straight (kappa = 0) a ship turning at r with its turn's drift beta = -D r / U:
    `plan` takes that drift for current (the filter follows it and psi_d turns with it, the
    positive feedback of docs/controller.md "Sideslip"); `yaw_rate` clears it first."""
    r = math.radians(0.3)
    g = TrackBackstepping(params(prediction_steps=0, sideslip_filter_s=15.0, turn_drift_m=74.0,
                                 sideslip_drift_from=source))
    g.reset(0.0)
    beta = -74.0 * r / U
    for _ in range(600):                        # 60 s: four filter time constants
        out = g.update_track(TRACK, TRACK.locate(2000.0, 0.0, 2000.0),
                             state(2000.0, 0.0, r=r, beta=beta), 0.1)
    if source == "plan":
        assert out.sideslip_rad == pytest.approx(beta, rel=0.03)
        assert out.psi_d_rad == pytest.approx(-beta, rel=0.03)
    else:
        assert out.sideslip_rad == pytest.approx(0.0, abs=1e-9)
        assert out.psi_d_rad == pytest.approx(0.0, abs=1e-9)


def test_the_drift_lag_follows_the_yaw_rate_with_its_time_constant():
    """sideslip_drift_lag_s = 20: after one time constant of a constant r, 63 % of its drift
    is cleared from the filter's input (the filter itself unfiltered here)."""
    r = math.radians(0.3)
    g = TrackBackstepping(params(prediction_steps=0, sideslip_filter_s=0.0, turn_drift_m=74.0,
                                 sideslip_drift_from="yaw_rate", sideslip_drift_lag_s=20.0))
    g.reset(0.0)
    point = TRACK.locate(2000.0, 0.0, 2000.0)
    g.update_track(TRACK, point, state(2000.0, 0.0, r=0.0), 0.1)      # seeds r_f = 0
    for _ in range(200):
        out = g.update_track(TRACK, point, state(2000.0, 0.0, r=r), 0.1)
    cleared = -74.0 * r / U
    assert out.sideslip_rad == pytest.approx(-cleared * (1.0 - math.exp(-1.0)), rel=0.01)


@pytest.mark.parametrize("band_deg_s, cleared_deg_s", [(0.5, 0.0), (0.1, 0.2), (0.0, 0.3)])
def test_only_the_yaw_rate_beyond_the_band_counts_as_the_ships_own_turn(band_deg_s, cleared_deg_s):
    """On a straight at r = 0.3 deg/s with its drift measured: a band of 0.5 deg/s leaves it
    all to the filter (as `plan`), 0.1 clears the drift of 0.2 deg/s, 0 all of it."""
    r = math.radians(0.3)
    g = TrackBackstepping(params(prediction_steps=0, sideslip_filter_s=0.0, turn_drift_m=74.0,
                                 sideslip_drift_from="yaw_rate",
                                 sideslip_drift_band_deg_s=band_deg_s))
    g.reset(0.0)
    out = g.update_track(TRACK, TRACK.locate(2000.0, 0.0, 2000.0),
                         state(2000.0, 0.0, r=r, beta=-74.0 * r / U), 0.1)
    assert out.sideslip_rad == pytest.approx(-74.0 * (r - math.radians(cleared_deg_s)) / U, abs=1e-9)


def test_a_current_is_filtered_whatever_the_drift_source():
    """Sideslip that is not the turn's (a cross current, r = 0) is followed in both modes."""
    for source in ("plan", "yaw_rate"):
        g = TrackBackstepping(params(prediction_steps=0, sideslip_filter_s=15.0, turn_drift_m=74.0,
                                     sideslip_drift_from=source))
        g.reset(0.0)
        for _ in range(900):
            out = g.update_track(TRACK, TRACK.locate(2000.0, 0.0, 2000.0),
                                 state(2000.0, 0.0, beta=0.1), 0.1)
        assert out.sideslip_rad == pytest.approx(0.1, rel=0.01)


def test_ilos_on_the_track_uses_its_direction_and_restarts_at_a_waypoint():
    g = TrackIlos(params(ilos_lookahead_m=600.0, ilos_integral_gain=2.5))
    s_mid = 0.5 * (TURN.start_s_m + TURN.end_s_m)
    n, e, th, *_ = TRACK.at(s_mid)
    p = TRACK.locate(n - 20.0 * math.sin(th), e + 20.0 * math.cos(th), s_mid)
    out = g.update_track(TRACK, p, state(n, e), 0.1, active_index=1)
    assert out.psi_d_rad == pytest.approx(th - math.atan2(20.0, 600.0), abs=1e-4)
    for _ in range(100):
        g.update_track(TRACK, p, state(n, e), 1.0, active_index=1)
    assert g._y_int_m > 0.0
    g.update_track(TRACK, p, state(n, e), 0.1, active_index=2)
    assert g._y_int_m == pytest.approx(0.1 * 600.0 * 20.0 / (20.0 ** 2 + 600.0 ** 2))


@pytest.mark.parametrize("bad", ["position", "s0", "speed"])
def test_a_nan_in_the_prediction_gives_nan_errors_not_a_wrong_number(bad):
    s = state(math.nan if bad == "position" else 1000.0, 20.0,
              speed=math.nan if bad == "speed" else U)
    errs = predict_track_errors(s, TRACK, math.nan if bad == "s0" else 1000.0, 40, 1.75,
                                planned_rudder=True)
    assert np.isnan(errs).all()
