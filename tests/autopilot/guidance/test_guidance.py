import math

import pytest

from autopilot.guidance.backstepping import BacksteppingGuidance, virtual_heading
from autopilot.guidance.params import GuidanceParams
from autopilot.guidance.path import Path, passed_waypoint
from autopilot.guidance.prediction import PredictionInput, predict_errors
from autopilot.types import Waypoint

NORTH_THEN_EAST = Path([Waypoint(0, 0), Waypoint(1000, 0), Waypoint(1000, 1000)])


def state(n, e, psi=0.0, speed=7.2, beta=0.0, r=0.0):
    return PredictionInput(n, e, psi, r, speed, beta, 0.0, 0.0, 0.38 / 297.75, 297.75)


@pytest.mark.parametrize("n, e, along, xte", [(500, 30, 500, 30), (500, -30, 500, -30), (0, 0, 0, 0)])
def test_cross_track_sign_positive_right_of_leg(n, e, along, xte):
    leg = NORTH_THEN_EAST.leg_to(1)   # northward: east is to the right
    assert leg.errors(n, e) == pytest.approx((along, xte))
    east_leg = NORTH_THEN_EAST.leg_to(2)  # eastward: south is to the right
    assert east_leg.errors(1000 - xte, 1000 + along)[1] == pytest.approx(xte)


@pytest.mark.parametrize("y_e, expected_deg", [(1e6, -45.0 - 3.0), (-1e6, 45.0 - 3.0), (0.0, -3.0)])
def test_virtual_heading_saturates_at_theta_minus_beta_plus_minus_amplitude(y_e, expected_deg):
    psi_d = virtual_heading(y_e, 0.0, math.radians(3.0), math.radians(45.0), 0.003)
    assert math.degrees(psi_d) == pytest.approx(expected_deg)


def test_prediction_with_n_zero_equals_plain_error():
    p = GuidanceParams(prediction_steps=0, sideslip_filter_s=0.0, weight_present=1.0)
    g = BacksteppingGuidance(p)
    out = g.update(NORTH_THEN_EAST, 1, state(300, 40, beta=0.01), 0.1)
    assert out.weighted_error_m == pytest.approx(40.0)
    assert out.psi_d_rad == pytest.approx(-math.radians(45) * math.tanh(0.003 * 40) - 0.01)


def test_prediction_on_straight_matches_eq_11_exactly():
    """All predicted points on the active leg: y_E = P e0 + Q sum e_j (Eq. 11)."""
    p = GuidanceParams(prediction_steps=10, prediction_step_s=1.0, sideslip_filter_s=0.0)
    s = state(100, 20, psi=math.radians(10))
    pred = predict_errors(s, NORTH_THEN_EAST, 1, 10, 1.0, p.switching, p.acceptance_radius_m)
    assert set(pred.legs) == {1}
    # Euler with r = 0: e_j = e0 + j T1 U sin(psi)
    for j, err in enumerate(pred.errors_m, start=1):
        assert err == pytest.approx(20 + j * 7.2 * math.sin(math.radians(10)))
    out = BacksteppingGuidance(p).update(NORTH_THEN_EAST, 1, s, 0.1)
    assert out.weighted_error_m == pytest.approx(20 + 0.1 * sum(pred.errors_m))


def test_predicted_points_past_switching_point_pull_toward_next_leg():
    """Ship on the leg, heading north, 300 m before a circle of 200 m around a right-angle
    starboard corner. With a horizon reaching past the switching point, the leg-aware design
    turns to starboard early (towards the next, eastward leg); the literal reading, whose
    points inside the circle lie right of the next leg, turns it to port, away from the corner."""
    common = dict(prediction_steps=40, prediction_step_s=2.0, switching="circle",
                  acceptance_radius_m=200.0, sideslip_filter_s=0.0)
    s = state(500, 0.0)
    path = Path(NORTH_THEN_EAST.waypoints, acceptance_radius_m=200.0)
    aware = BacksteppingGuidance(GuidanceParams(prediction_mode="leg_aware", **common)).update(
        path, 1, s, 0.1)
    literal = BacksteppingGuidance(GuidanceParams(prediction_mode="literal", **common)).update(
        path, 1, s, 0.1)
    pred = predict_errors(s, path, 1, 40, 2.0, "circle")
    assert 2 in pred.legs                      # the horizon crosses the switching point
    assert math.degrees(aware.psi_d_rad) > 5.0     # starboard, towards the corner
    assert math.degrees(literal.psi_d_rad) < -5.0  # port, away from it


@pytest.mark.parametrize("rule, n, e, expected", [
    ("circle", 900, 0, True), ("circle", 700, 0, False),
    ("normal_line", 999, 0, False), ("normal_line", 1001, 300, True),
    ("either", 1001, 300, True), ("either", 840, 0, False)])
def test_waypoint_switching_rules(rule, n, e, expected):
    assert passed_waypoint(NORTH_THEN_EAST.leg_to(1), n, e, rule, 150.0) is expected


def test_sideslip_filter_time_constant():
    p = GuidanceParams(sideslip_filter_s=90.0, prediction_steps=0)
    g = BacksteppingGuidance(p)
    g.reset(0.0)
    for _ in range(900):   # 90 s at 0.1 s: one time constant
        beta = g.filtered_sideslip(0.1, 0.1)
    assert beta == pytest.approx(0.1 * (1 - math.exp(-1)), rel=0.01)


def test_path_rejects_repeated_waypoint():
    with pytest.raises(ValueError, match="repeats"):
        Path([Waypoint(0, 0), Waypoint(0, 0)])


@pytest.mark.parametrize("turn_deg, expected_m", [(90.0, 1500.0), (45.0, 1500.0 * math.tan(math.radians(22.5))),
                                                  (10.0, 300.0)])
def test_wheel_over_circle_sized_by_the_turn(turn_deg, expected_m):
    """R tan(|turn|/2) with R = 1500 m, never below the fixed 300 m circle."""
    t = math.radians(turn_deg)
    wps = [Waypoint(0, 0), Waypoint(2000, 0), Waypoint(2000 + 2000 * math.cos(t), 2000 * math.sin(t))]
    path = Path(wps, acceptance_radius_m=300.0, turn_radius_m=1500.0)
    assert math.degrees(path.turn_angle_rad(1)) == pytest.approx(turn_deg)
    assert path.radius(1) == pytest.approx(expected_m)
    assert path.radius(2) == 300.0                     # the last waypoint: the fixed circle
    own = Path([wps[0], Waypoint(2000, 0, acceptance_m=55.0), wps[2]], 300.0, 1500.0)
    assert own.radius(1) == 55.0                      # a mission item's own radius wins


def test_predictor_uses_the_same_per_waypoint_circles_as_the_switching():
    wps = [Waypoint(0, 0), Waypoint(2000, 0), Waypoint(2000, 2000)]
    path = Path(wps, acceptance_radius_m=100.0, turn_radius_m=1000.0)   # 1000 m circle at wp 1
    s = state(500.0, 0.0)               # 7.2 m/s north: 40 x 2 s reaches north 1076 m
    pred = predict_errors(s, path, 1, 40, 2.0, "circle")
    first_next = pred.legs.index(2)
    # switched once the predicted point is 1000 m from the waypoint (north >= 1000 m)
    assert 500.0 + 7.2 * 2.0 * (first_next + 1) >= 1000.0
    assert 500.0 + 7.2 * 2.0 * first_next < 1000.0


def _predict_errors_with_passed_waypoint(p, path, active_index, steps, step_s, rule, radius_m=None):
    """predict_errors as written before passed_waypoint was inlined into its loop."""
    n, e, psi, r = p.north_m, p.east_m, p.heading_rad, p.yaw_rate_rad_s
    a = -1.0 / p.time_constant_s
    bu = p.b0_per_s2 * p.rudder_rad + p.f_hat_rad_s2
    index, last = active_index, path.last_index
    leg = active = path.leg_to(index)
    legs, errs, errs_active = [], [], []
    for _ in range(steps):
        chi = psi + p.sideslip_rad
        n += step_s * p.speed_mps * math.cos(chi)
        e += step_s * p.speed_mps * math.sin(chi)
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
    return tuple(legs), tuple(errs), tuple(errs_active)


@pytest.mark.parametrize("rule", ["circle", "normal_line", "either"])
def test_predict_errors_inlined_switching_gives_the_same_numbers(rule):
    """The switching rule inlined in the prediction loop: bit for bit passed_waypoint's."""
    import random

    rnd = random.Random(5)
    path = Path([Waypoint(0, 0), Waypoint(1000, 0), Waypoint(1400, 500), Waypoint(1300, 1200),
                 Waypoint(2500, 1300)], 300.0, 900.0)
    for _ in range(400):
        s = PredictionInput(rnd.uniform(-200, 2600), rnd.uniform(-300, 1500), rnd.uniform(-4, 4),
                            rnd.uniform(-0.02, 0.02), rnd.uniform(2, 9), rnd.uniform(-0.1, 0.1),
                            rnd.uniform(-0.6, 0.6), rnd.uniform(-0.003, 0.003), 0.0013, 297.75)
        active = rnd.randint(1, path.last_index)
        radius = rnd.choice([None, 250.0])
        got = predict_errors(s, path, active, 40, 1.75, rule, radius)
        assert (got.legs, got.errors_m, got.errors_active_m) == \
            _predict_errors_with_passed_waypoint(s, path, active, 40, 1.75, rule, radius)
