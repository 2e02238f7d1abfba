import math

import numpy as np
import pytest

from autopilot.configio import ConfigError
from autopilot.control.heading import AdrcHeadingController, PidHeadingController, TransientProfile, fhan
from autopilot.control.params import HeadingParams
from autopilot.control.path_controller import PathController, controller_config
from autopilot.types import NavState, ServoLimits, Waypoint
from autopilot.units import rate_limited_step

LIM = ServoLimits(35.0, 5.0)
K_PER_S, T_S = 0.04, 80.0          # plant (a Yupeng-like first-order Nomoto ship)


def run_heading(ctl, psi_d_deg, duration_s, noise_deg=0.0, f_dist=0.0, seed=3, dt=0.1):
    """Closed loop on a Nomoto plant with a rate/angle-limited servo; returns arrays."""
    rng = np.random.default_rng(seed)
    psi = r = delta = 0.0
    cmds, psis, deltas = [], [], []
    for _ in range(int(duration_s / dt)):
        meas = psi + math.radians(rng.normal(0.0, noise_deg)) if noise_deg else psi
        out = ctl.update(math.radians(psi_d_deg), meas, delta, dt, r)
        cmds.append(out.rudder_cmd_rad)
        delta = rate_limited_step(delta, out.rudder_cmd_rad, LIM.angle_max_rad, LIM.rate_max_rad_s, dt)
        deltas.append(delta)
        for _ in range(5):
            r += dt / 5 * (-r / T_S + K_PER_S / T_S * delta + f_dist)
            psi += dt / 5 * r
        psis.append(psi)
    return np.degrees(cmds), np.degrees(psis), np.degrees(deltas)


def tuned_params(**kw):
    base = dict(observer="leso", observer_bandwidth_rad_s=0.2, nomoto_gain_per_s=K_PER_S,
                nomoto_time_constant_s=T_S, kp_per_s2=0.0025, kd_per_s=0.1, command_filter_s=2.0)
    base.update(kw)
    return HeadingParams(**base)


def test_adrc_heading_step_settles_without_steady_error_under_constant_disturbance():
    ctl = AdrcHeadingController(tuned_params(), LIM, 0.1)
    _, psi, _ = run_heading(ctl, 20.0, 400.0, f_dist=5e-5)
    assert psi[-1] == pytest.approx(20.0, abs=0.3)
    assert psi.max() < 20.0 + 3.0                # little overshoot (critically damped design)


def test_pid_heading_step_settles():
    ctl = PidHeadingController(tuned_params(law="pid"), LIM, 0.1)
    _, psi, _ = run_heading(ctl, 20.0, 600.0, f_dist=5e-5)
    assert psi[-1] == pytest.approx(20.0, abs=0.5)


@pytest.mark.parametrize("law", ["adrc", "pid"])
@pytest.mark.parametrize("psi_d_deg", [170.0, -90.0, 1e9, float("nan"), float("inf")])
def test_rudder_command_never_exceeds_limits(law, psi_d_deg):
    cls = AdrcHeadingController if law == "adrc" else PidHeadingController
    ctl = cls(tuned_params(law=law, command_filter_s=0.0), LIM, 0.1)
    cmd, _, _ = run_heading(ctl, psi_d_deg, 60.0)
    assert np.all(np.isfinite(cmd))
    assert np.abs(cmd).max() <= 35.0 + 1e-9
    assert np.abs(np.diff(cmd)).max() <= 5.0 * 0.1 + 1e-9   # rate limit per step


def rate_limited_fraction(cmd_deg):
    return float(np.mean(np.abs(np.diff(cmd_deg)) >= 0.5 - 1e-6))


def test_heading_noise_does_not_keep_the_rudder_at_its_rate_limit():
    """0.1 deg heading noise: the paper's Kd = 5 (no filter) drives the rudder at its rate limit
    most of the time; the tuned gains with the 2 s command filter almost never."""
    paper = AdrcHeadingController(HeadingParams(
        observer="leso", observer_bandwidth_rad_s=None, k1_per_s=1.2, k2_per_s2=0.48,
        k3_per_s3=0.064, kp_per_s2=0.1, kd_per_s=5.0, command_filter_s=0.0), LIM, 0.1)
    tuned = AdrcHeadingController(tuned_params(), LIM, 0.1)
    cmd_p, _, _ = run_heading(paper, 0.0, 300.0, noise_deg=0.1)
    cmd_t, _, _ = run_heading(tuned, 0.0, 300.0, noise_deg=0.1)
    assert rate_limited_fraction(cmd_p) > 0.5
    assert rate_limited_fraction(cmd_t) < 0.02
    assert np.std(cmd_t) < 1.0


def test_reset_is_bumpless():
    ctl = AdrcHeadingController(tuned_params(), LIM, 0.1)
    ctl.reset(math.radians(10.0), 0.0, math.radians(4.0))
    out = ctl.update(math.radians(10.0), math.radians(10.0), math.radians(4.0), 0.1)
    assert abs(math.degrees(out.rudder_cmd_rad) - 4.0) < 0.5 + 1e-9


def test_path_controller_refuses_unstable_observer_and_paper_preset_forces_it():
    with pytest.raises(ConfigError, match="Routh"):
        PathController(controller_config({"preset": "paper",
                                          "heading": {"allow_unstable_observer": False}}))
    ctl = PathController(controller_config({"preset": "paper"}))
    assert ctl.cfg.heading.k3_per_s3 == 0.64


def test_unknown_controller_key_names_the_key():
    with pytest.raises(ConfigError, match="heading.kp_typo"):
        controller_config({"heading": {"kp_typo": 1.0}})


@pytest.mark.parametrize("track", ["planned", "polyline"])
def test_reconfigure_keeps_path_and_leg(track):
    ctl = PathController(controller_config({"guidance": {"track": track}}))
    ctl.set_path([Waypoint(0, 0), Waypoint(1000, 0), Waypoint(1000, 1000)])
    # past the corner on the second leg: inside the 650 m circle, and past the turn's middle
    nav = NavState(0.0, 1000.0, 300.0, math.pi / 2, 7.0, math.pi / 2)
    ctl.update(nav, 0.0, 0.1)
    assert ctl.active_index == 2
    ctl.reconfigure(controller_config({"heading": {"kp_per_s2": 0.004}}), nav, 0.0)
    assert ctl.active_index == 2 and ctl.cfg.heading.kp_per_s2 == 0.004


def run_turn(ctl, rate_deg_s, duration_s, dt=0.1, ff=True):
    """Heading demand ramping at a steady turn rate on the Nomoto plant; returns the
    heading lag behind psi_d [deg] and the rudder [deg] at the end."""
    psi = r = delta = 0.0
    rate = math.radians(rate_deg_s)
    ctl.reset(0.0, 0.0, 0.0)
    for k in range(int(duration_s / dt)):
        psi_d = rate * k * dt
        out = ctl.update(psi_d, psi, delta, dt, r, rate if ff else 0.0, 0.0)
        delta = rate_limited_step(delta, out.rudder_cmd_rad, LIM.angle_max_rad, LIM.rate_max_rad_s, dt)
        for _ in range(5):
            r += dt / 5 * (-r / T_S + K_PER_S / T_S * delta)
            psi += dt / 5 * r
    return math.degrees(rate * duration_s - psi), math.degrees(delta)


@pytest.mark.parametrize("law", ["adrc", "pid"])
def test_turn_feed_forward_removes_the_lag_of_a_steady_turn(law):
    """psi_d ramping at 0.3 deg/s: the design model's rudder (T r' + r)/K = r/K is fed
    forward, so the heading follows with (almost) no lag; without it the loop lags."""
    p = tuned_params(pid_kp=9.42 * 0.04 / 0.048, pid_ki_per_s=0.0, pid_kd_s=248.0, law=law,
                     psi_d_rate_filter_s=10.0)
    ctl = (AdrcHeadingController if law == "adrc" else PidHeadingController)(p, LIM, 0.1)
    lag_ff, rudder_ff = run_turn(ctl, 0.3, 600.0)
    assert rudder_ff == pytest.approx(math.degrees(math.radians(0.3) / K_PER_S), rel=0.05)
    assert abs(lag_ff) < 0.2
    off = (AdrcHeadingController if law == "adrc" else PidHeadingController)(
        HeadingParams(**{**p.__dict__, "turn_feedforward": False}), LIM, 0.1)
    lag, _ = run_turn(off, 0.3, 600.0, ff=False)
    assert abs(lag) > 2.0 * abs(lag_ff) + 0.1


def test_turn_acceleration_feed_forward_is_t_over_k():
    """On the design model with e = 0 and r_hat = r_d, the demand is (T r_d' + r_d) / K."""
    p = tuned_params(command_filter_s=0.0, use_psi_d_rate=False)
    ctl = AdrcHeadingController(p, ServoLimits(45.0, 100.0), 0.1)
    r_d, acc = 0.005, 2e-5
    ctl.reset(0.0, r_d, r_d / K_PER_S)            # observer seeded in the steady turn: f_hat = 0
    out = ctl.update(0.0, 0.0, r_d / K_PER_S, 0.1, None, r_d, acc)
    assert math.degrees(out.rudder_cmd_rad) == pytest.approx(
        math.degrees((T_S * acc + r_d) / K_PER_S), rel=0.02)


def test_command_filter_does_not_wind_up_beyond_the_stop():
    """A demand far past the stop for a minute, then reversed: the command leaves the stop
    at once (the filter state is kept at the limit), rate-limited only."""
    ctl = AdrcHeadingController(tuned_params(command_filter_s=2.0), LIM, 0.1)
    ctl.reset(0.0, 0.0, 0.0)
    delta = 0.0
    for _ in range(600):                          # heading error of -60 deg: full starboard demand
        out = ctl.update(math.radians(60.0), 0.0, delta, 0.1)
        delta = out.rudder_cmd_rad
    assert math.degrees(delta) == pytest.approx(35.0)
    assert ctl._shaper.filtered_rad <= LIM.angle_max_rad + 1e-12
    out = ctl.update(math.radians(-60.0), 0.0, delta, 0.1)   # full port demand now
    assert math.degrees(out.rudder_cmd_rad) < 35.0 - 0.4     # moving after one step (0.5 deg at 5 deg/s)


def test_rudder_shaper_follows_new_limits():
    """The shaper converts its limits to radians once; replacing them must take effect."""
    from autopilot.control.heading import _RudderShaper

    shaper = _RudderShaper(ServoLimits(35.0, 5.0), 0.0)
    cmd, sat = shaper.shape(math.radians(30.0), 1.0)
    assert math.degrees(cmd) == pytest.approx(5.0) and sat
    shaper.limits = ServoLimits(6.0, 2.0)
    cmd, sat = shaper.shape(math.radians(30.0), 1.0)
    assert math.degrees(cmd) == pytest.approx(6.0) and sat
    cmd, _ = shaper.shape(math.radians(-30.0), 1.0)
    assert math.degrees(cmd) == pytest.approx(4.0)


def test_fhan_brings_a_double_integrator_to_rest_in_about_the_least_time():
    # a 0.1 rad error from rest, at most r of acceleration: the time-optimal transfer takes
    # 2 sqrt(x / r); Han's discrete synthesis gets there within a few samples of it
    r, h = 1e-4, 0.1
    x1, x2, t, peak = 0.1, 0.0, 0.0, 0.0
    while t < 200.0 and not (abs(x1) < 1e-6 and abs(x2) < 1e-7):
        a = fhan(x1, x2, r, h)
        peak = max(peak, abs(a))
        x1, x2, t = x1 + h * x2, x2 + h * a, t + h
    assert t == pytest.approx(2.0 * math.sqrt(0.1 / r), abs=1.0)
    assert peak <= r + 1e-15


def test_transient_profile_passes_a_planned_turn_through_unchanged():
    # psi_d a steady turn whose rate and acceleration are the feed-forward: the reference
    # starts on it and stays on it (the limit only acts on what was not planned)
    prof = TransientProfile(1e-5, 1.0)
    rate = math.radians(0.25)
    prof.reset(0.3, rate)
    for k in range(1, 3001):
        psi_ref, r_ref, _ = prof.step(0.3 + rate * k * 0.1, rate, 0.0, 0.1)
    assert psi_ref == pytest.approx(0.3 + rate * 300.0, abs=1e-9)
    assert r_ref == pytest.approx(rate, abs=1e-12)


def test_transient_profile_holds_on_a_non_finite_setpoint():
    prof = TransientProfile(1e-4, 1.0)
    prof.reset(0.5, 0.0)
    for bad in (float("nan"), float("inf")):
        psi_ref, r_ref, a_ref = prof.step(bad, 0.0, 0.0, 0.1)
        assert (psi_ref, r_ref, a_ref) == (0.5, 0.0, 0.0)


def test_arranged_transient_takes_a_heading_step_with_the_rudder_it_is_given():
    # a 20 deg step asks Kp e / b0 of rudder, far beyond the stop; on the arranged transient
    # the law asks the reference rudder (10 deg) for the yaw acceleration plus the design
    # model's steady rudder r / K for the reference's peak rate sqrt(step * b0 * 10 deg),
    # and settles without overshoot
    peak_rate = math.sqrt(math.radians(20.0) * K_PER_S / T_S * math.radians(10.0))
    bound_deg = 10.0 + math.degrees(peak_rate / K_PER_S)
    plain = AdrcHeadingController(tuned_params(command_filter_s=0.0), LIM, 0.1)
    shaped = AdrcHeadingController(tuned_params(command_filter_s=0.0, reference_rudder_deg=10.0), LIM, 0.1)
    cmd_p, _, _ = run_heading(plain, 20.0, 600.0)
    cmd_s, psi_s, _ = run_heading(shaped, 20.0, 600.0)
    assert np.abs(cmd_p).max() == pytest.approx(35.0)
    assert bound_deg < 20.0 and np.abs(cmd_s).max() < bound_deg + 1.0
    assert psi_s[-1] == pytest.approx(20.0, abs=0.2)
    assert psi_s.max() < 20.5


def test_heavy_weather_preset_is_the_default_without_the_prediction_and_a_stronger_reserve():
    heavy = controller_config({"preset": "heavy_weather"})
    plain = controller_config({"preset": "default", "guidance": {"prediction_steps": 0,
                                                                 "turn_reserve_turn_factor": 1.6}})
    assert heavy.guidance == plain.guidance and heavy.heading == plain.heading
    assert heavy.guidance.prediction_steps == 0 and heavy.guidance.turn_reserve
    default = controller_config({"preset": "default"})
    assert default.guidance.prediction_steps == 40
    assert default.guidance.turn_reserve and default.guidance.turn_reserve_turn_factor == 1.0
