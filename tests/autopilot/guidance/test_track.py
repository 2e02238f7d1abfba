"""The planned track: turn shapes, fitting, continuity, degenerate turns, progress queries."""
import math

import numpy as np
import pytest

from autopilot.guidance.planner import plan_track
from autopilot.guidance.turns import TurnDesign, rudder_profile, turn_shape
from autopilot.types import Waypoint
from autopilot.units import wrap_pi

# Yupeng's design model (K = 0.048 1/s, T = 92.3 s at 7.2 m/s), rudders of the default preset
DESIGN = TurnDesign.from_nomoto(0.048, 92.3, 7.2, math.radians(10), math.radians(20),
                                math.radians(15), math.radians(25))


def wps(*pts, acc=None):
    return [Waypoint(n, e, (acc or {}).get(i)) for i, (n, e) in enumerate(pts)]


def dist_to_track(track, n, e):
    """Distance from (n, e) to the track: nearest node, then the nearest point near it."""
    k = int(np.argmin(np.hypot(track.north - n, track.east - e)))
    return abs(track.locate(n, e, float(track.s[k]), 50.0, 50.0).cross_m)


def assert_continuous(track):
    """Position, direction and curvature continuous between nodes (no jumps)."""
    step = np.hypot(np.diff(track.north), np.diff(track.east))
    assert step.max() <= track.ds_m + 1e-6
    kmax = np.abs(track.kappa).max()
    assert np.abs(np.diff(track.theta)).max() <= kmax * track.ds_m * 1.01 + 1e-9
    dkmax = np.abs(track.dkappa).max()
    assert np.abs(np.diff(track.kappa)).max() <= dkmax * track.ds_m * 1.01 + 1e-12
    # the sampled direction is the direction of travel
    chord = np.arctan2(np.diff(track.east), np.diff(track.north))
    mid = 0.5 * (track.theta[1:] + track.theta[:-1])
    assert np.abs([wrap_pi(a - b) for a, b in zip(chord, mid)]).max() < 1e-3


def test_spatial_nomoto_radius_and_transition_length():
    # c = K/U = 0.00667 1/(m rad): 573 m at 15 deg (the MMG turning test gives 574 m)
    assert DESIGN.radius_at(math.radians(15)) == pytest.approx(572.96, rel=1e-4)
    assert DESIGN.design_radius_m == pytest.approx(859.44, rel=1e-4)
    assert DESIGN.least_radius_m == pytest.approx(572.96, rel=1e-4)
    # rho = 2 at the design radius: T_s ln 2 = 92.3 * 7.2 * 0.693
    assert DESIGN.transition_m(DESIGN.design_radius_m) == pytest.approx(92.3 * 7.2 * math.log(2.0))


@pytest.mark.parametrize("turn_deg", [0.5, 10.0, 30.0, 90.0, -135.0, 179.0, 250.0])
@pytest.mark.parametrize("radius_m", [573.0, 859.0, 1500.0])
def test_turn_shape_turns_by_its_angle_with_continuous_curvature(turn_deg, radius_m):
    sh = turn_shape(math.radians(turn_deg), radius_m, DESIGN)
    assert sum(p.turn_rad for p in sh.pieces) == pytest.approx(math.radians(turn_deg), abs=1e-9)
    # curvature starts and ends at 0 and is continuous at every joint
    assert sh.pieces[0].kappa(0.0) == pytest.approx(0.0, abs=1e-12)
    assert sh.pieces[-1].kappa(sh.pieces[-1].length_m) == pytest.approx(0.0, abs=1e-12)
    for a, b in zip(sh.pieces[:-1], sh.pieces[1:]):
        assert a.kappa(a.length_m) == pytest.approx(b.kappa(0.0), abs=1e-12)
    assert max(abs(p.kappa(np.linspace(0, p.length_m, 50))).max() for p in sh.pieces) <= 1.0 / radius_m + 1e-12


@pytest.mark.parametrize("turn_deg", [5.0, 45.0, 90.0, 150.0])
def test_turn_asks_no_more_rudder_than_the_design_peak(turn_deg):
    """delta = (T_s kappa' + kappa) / c stays within the peak rudder at every radius used."""
    for radius, peak_deg in ((DESIGN.design_radius_m, 20.0), (DESIGN.least_radius_m, 25.0)):
        rud = rudder_profile(turn_shape(math.radians(turn_deg), radius, DESIGN).pieces, DESIGN, 0.5)
        assert np.degrees(np.abs(rud)).max() <= peak_deg + 1e-6


def test_small_turn_is_gentle_not_bang_bang():
    rud = rudder_profile(turn_shape(math.radians(2.0), DESIGN.design_radius_m, DESIGN).pieces, DESIGN)
    # 2 deg over two transitions: kappa_m = 2 deg / sigma_t, peak rudder rho delta_m < 2 deg
    assert np.degrees(np.abs(rud)).max() < 2.0


def test_fitted_turn_leaves_and_joins_the_legs_tangentially():
    track = plan_track(wps((0, 0), (5000, 0), (5000, 5000)), DESIGN)
    assert_continuous(track)
    (turn,) = track.turns
    assert turn.fitted and turn.radius_m == pytest.approx(DESIGN.design_radius_m)
    n0, e0, th0, k0, _ = track.at(turn.start_s_m)
    n1, e1, th1, k1, _ = track.at(turn.end_s_m)
    assert e0 == pytest.approx(0.0, abs=1e-3) and th0 == pytest.approx(0.0, abs=1e-5)
    assert n1 == pytest.approx(5000.0, abs=1e-3) and th1 == pytest.approx(math.pi / 2, abs=1e-5)
    assert k0 == pytest.approx(0.0, abs=2e-5) and k1 == pytest.approx(0.0, abs=2e-5)
    sh = turn_shape(math.pi / 2, DESIGN.design_radius_m, DESIGN)
    t_in, t_out = sh.tangent_lengths()
    assert n0 == pytest.approx(5000.0 - t_in, abs=1e-3)
    assert e1 == pytest.approx(t_out, abs=1e-3)
    # the waypoint is passed at the middle of the turn, where the track is nearest to it
    s_wp = track.waypoint_s[1]
    assert turn.start_s_m < s_wp < turn.end_s_m
    n, e, *_ = track.at(s_wp)
    assert math.hypot(n - 5000.0, e) == pytest.approx(dist_to_track(track, 5000.0, 0.0), abs=0.5)


def test_final_waypoint_is_on_the_track_and_passed_on_its_normal_line():
    track = plan_track(wps((0, 0), (3000, 0), (3000, 4000)), DESIGN)
    n, e, th, *_ = track.at(track.end_s_m)
    assert (n, e) == pytest.approx((3000.0, 4000.0), abs=1e-3)
    assert th == pytest.approx(math.pi / 2, abs=1e-9)
    assert track.length_m > track.end_s_m + 5000.0          # run-out along the last leg
    n, e, th, *_ = track.at(track.end_s_m + 1000.0)
    assert (n, e) == pytest.approx((3000.0, 5000.0), abs=1e-3)


def test_short_middle_leg_reduces_both_radii_within_the_least():
    # two 90 deg turns joined by a 2 km leg: at the design radius they need 2.2 km
    track = plan_track(wps((0, 0), (4000, 0), (4000, 2000), (0, 2000)), DESIGN)
    assert_continuous(track)
    assert not track.warnings
    t1, t2 = track.turns
    assert DESIGN.least_radius_m <= t1.radius_m < DESIGN.design_radius_m
    assert DESIGN.least_radius_m <= t2.radius_m < DESIGN.design_radius_m
    assert t1.end_s_m <= t2.start_s_m                     # they share the leg, no overlap
    t_out = turn_shape(math.pi / 2, t1.radius_m, DESIGN).tangent_lengths()[1]
    t_in = turn_shape(math.pi / 2, t2.radius_m, DESIGN).tangent_lengths()[0]
    assert t_out + t_in <= 2000.0 + 1e-6
    assert t_out + t_in > 1990.0                          # the largest radii that fit


def test_turn_that_cannot_fit_overshoots_rejoins_and_warns():
    # a 135 deg turn after a 1 km leg cannot start early enough even at the least radius
    pts = ((0, 0), (1000, 0), (1000 + 3000 * math.cos(math.radians(135)), 3000 * math.sin(math.radians(135))))
    track = plan_track(wps(*pts), DESIGN)
    assert_continuous(track)
    (warn,) = track.warnings
    assert warn.index == 1 and warn.needed_radius_m is not None
    assert warn.needed_radius_m < DESIGN.least_radius_m
    assert warn.text() == f"WP1 turn needs R<={warn.needed_radius_m:.0f}m (least 573m)"
    assert len(warn.text("WP 17")) <= 50
    (turn,) = track.turns
    assert not turn.fitted
    # it overshoots: part of the track lies outside (left of) the outgoing leg ...
    th = math.radians(135.0)
    cross = -(track.north - 1000.0) * math.sin(th) + track.east * math.cos(th)
    assert cross[track.s < track.end_s_m].min() < -50.0
    # ... then rejoins it: the final waypoint is on the track, passed last
    assert dist_to_track(track, *pts[2]) < 1e-3
    assert list(track.waypoint_s) == sorted(track.waypoint_s)


@pytest.mark.parametrize("turn_deg", [0.0, 1e-4, 0.01, 0.5])
def test_turns_near_zero_are_continuous_and_pass_the_waypoint(turn_deg):
    th = math.radians(turn_deg)
    track = plan_track(wps((0, 0), (3000, 0), (3000 + 3000 * math.cos(th), 3000 * math.sin(th))), DESIGN)
    assert_continuous(track)
    assert not track.warnings
    # the turn's two transitions pass inside the corner by about turn * sigma_t / 4
    assert dist_to_track(track, 3000.0, 0.0) <= math.radians(turn_deg) * 461.0 / 4.0 + 0.01
    assert track.waypoint_s[0] < track.waypoint_s[1] < track.waypoint_s[2]


@pytest.mark.parametrize("turn_deg", [170.0, 179.0, 179.99, 180.0, -180.0])
def test_turns_near_180_are_continuous_loops_with_a_warning(turn_deg):
    th = math.radians(turn_deg)
    end = (4000 + 10000 * math.cos(th), 10000 * math.sin(th))
    track = plan_track(wps((0, 0), (4000, 0), end), DESIGN)
    assert_continuous(track)
    assert len(track.warnings) == 1 and track.warnings[0].index == 1
    assert track.warnings[0].needed_radius_m is None or track.warnings[0].needed_radius_m < 573.0
    assert track.waypoint_s[0] < track.waypoint_s[1] < track.waypoint_s[2]
    # the loop comes back onto the reverse leg and ends at the final waypoint
    n, e, *_ = track.at(track.end_s_m)
    assert math.hypot(n - end[0], e - end[1]) < 0.01


def test_very_short_legs_never_skip_a_waypoint():
    # a zig-zag of 50 m legs: far shorter than any turn; the track stays continuous
    pts = [(0.0, 0.0), (2000.0, 0.0), (2050.0, 50.0), (2100.0, 0.0), (2150.0, 50.0), (5000.0, 50.0)]
    track = plan_track(wps(*pts), DESIGN)
    assert_continuous(track)
    s = track.waypoint_s
    assert len(s) == len(pts) and all(a < b for a, b in zip(s, s[1:]))
    assert len(track.warnings) == 3                       # the three 50 m legs' turns
    # each waypoint has its passing point (where the track is nearest to it after the
    # previous turn); the last loop rejoins the final leg near the final waypoint
    for (n, e), s_wp in zip(pts[1:], s[1:]):
        pn, pe, *_ = track.at(s_wp)
        assert math.hypot(pn - n, pe - e) < 2.0 * (DESIGN.least_radius_m + 609.0)
    assert dist_to_track(track, *pts[-1]) < 20.0


def test_acceptance_radius_sets_the_wheel_over_distance_and_override_the_radius():
    track = plan_track(wps((0, 0), (6000, 0), (6000, 6000), acc={1: 1500.0}), DESIGN)
    (turn,) = track.turns
    assert 6000.0 - track.at(turn.start_s_m)[0] == pytest.approx(1500.0, abs=0.5)
    assert turn.radius_m > DESIGN.design_radius_m
    big = TurnDesign.from_nomoto(0.048, 92.3, 7.2, math.radians(10), math.radians(20),
                                 math.radians(15), math.radians(25), radius_override_m=1200.0)
    assert plan_track(wps((0, 0), (6000, 0), (6000, 6000)), big).turns[0].radius_m == pytest.approx(1200.0)
    tiny = TurnDesign.from_nomoto(0.048, 92.3, 7.2, math.radians(10), math.radians(20),
                                  math.radians(15), math.radians(25), radius_override_m=100.0)
    assert tiny.design_radius_m == pytest.approx(DESIGN.least_radius_m)   # never below the least


@pytest.mark.parametrize("heading_deg", [90.0, -60.0, 180.0])
def test_start_heading_begins_with_a_turn_onto_the_line_to_the_first_waypoint(heading_deg):
    track = plan_track(wps((0, 0), (3000, 500)), DESIGN, start_heading_rad=math.radians(heading_deg))
    assert_continuous(track)
    assert wrap_pi(track.at(0.0)[2] - math.radians(heading_deg)) == pytest.approx(0.0, abs=1e-9)
    (join,) = track.turns
    n, e, th, k, _ = track.at(join.end_s_m)
    assert k == pytest.approx(0.0, abs=2e-5)
    assert th == pytest.approx(math.atan2(500.0 - e, 3000.0 - n), abs=1e-5)   # on the line to it
    assert dist_to_track(track, 3000.0, 500.0) < 1e-3


def test_locate_gives_signed_error_direction_and_continuous_progress():
    track = plan_track(wps((0, 0), (5000, 0), (5000, 5000)), DESIGN)
    p = track.locate(1000.0, 30.0, 0.0)
    assert (p.s_m, p.cross_m, p.theta_rad, p.kappa_per_m) == pytest.approx((1000.0, 30.0, 0.0, 0.0), abs=1e-9)
    assert track.locate(1000.0, -30.0, 0.0).cross_m == pytest.approx(-30.0)
    # a ship sailing the track 40 m to its right: progress grows, error stays 40 m
    s = 0.0
    prev = -1.0
    for s_true in np.arange(0.0, track.end_s_m, 20.0):
        n, e, th, *_ = track.at(s_true)
        q = track.locate(n - 40.0 * math.sin(th), e + 40.0 * math.cos(th), s)
        s = q.s_m
        assert s > prev and q.cross_m == pytest.approx(40.0, abs=0.05)
        assert q.theta_rad == pytest.approx(th, abs=1e-3)
        prev = s
    # the vectorised projection agrees with locate
    pts = [(4500.0, 600.0), (4200.0, 200.0), (5100.0, 3000.0)]
    hints = [track.locate(n, e, 4000.0, 5000.0, 5000.0).s_m for n, e in pts]
    proj = track.project_many(np.array([a for a, _ in pts]), np.array([b for _, b in pts]),
                              np.array(hints) + 150.0)
    ref = [track.locate(n, e, h).cross_m for (n, e), h in zip(pts, hints)]
    assert proj == pytest.approx(ref, abs=0.01)


def test_bad_polylines_are_refused():
    with pytest.raises(ValueError, match="at least two"):
        plan_track(wps((0, 0)), DESIGN)
    with pytest.raises(ValueError, match="repeats"):
        plan_track(wps((0, 0), (100, 0), (100, 0)), DESIGN)


def test_segment_index_is_the_clamped_quotient():
    """_index (written without min/max for speed) is int(min(max(s / ds, 0), len(s) - 2))."""
    track = plan_track([Waypoint(0, 0), Waypoint(1000, 0), Waypoint(3000, 2000)], DESIGN)
    rng = np.random.default_rng(2)
    values = list(rng.uniform(-100.0, track.length_m + 100.0, 20000)) + list(track.s[:200]) + \
        [0.0, -0.0, -1e-300, track.length_m, float(track.s[-2]), math.inf, -math.inf]
    for s in values:
        assert track._index(float(s)) == int(min(max(float(s) / track.ds_m, 0.0), len(track.s) - 2))
    with pytest.raises(ValueError):
        track._index(math.nan)


def test_the_compiled_queries_take_any_float_input_and_pass_nan_on():
    """The kernels (compiled with fixed signatures) get read-only, strided and integer input
    converted, a scalar hint broadcast, and a NaN position gives NaN, never a wrong point."""
    track = plan_track(wps((0, 0), (5000, 0), (5000, 5000)), DESIGN)
    north = np.array([1000.0, 2000.0, 3000.0, 4000.0])[::2]        # strided
    east = np.array([30.0, 30.0])
    east.flags.writeable = False                                     # read-only
    assert track.project_many(north, east, 0.0) == pytest.approx([30.0, 30.0])
    assert track.project_many(np.array([1000, 2000]), np.array([30, 30]), np.array([900, 1900])) \
        == pytest.approx([30.0, 30.0])
    assert math.isnan(track.project_many(np.array([math.nan]), np.array([0.0]), 0.0)[0])
    # on the turn (not the straight's closed form): the nearest-segment search itself
    turn = track.turns[0]
    n, e, *_ = track.at(0.5 * (turn.start_s_m + turn.end_s_m))
    assert track.locate(n, e, turn.start_s_m).cross_m == pytest.approx(0.0, abs=1e-6)
    assert math.isnan(track.locate(math.nan, e, turn.start_s_m).cross_m)
