import math

import pytest

from autopilot.configio import ConfigError
from autopilot.control.eso import (EsoGains, HeadingObserver, auto_linear_zone, check_observer,
                                   routh_stable, signed_power)

T_S, K_PER_S = 100.0, 0.05
B0 = K_PER_S / T_S


def nomoto_run(observer, f_true, rudder_rad, duration_s, dt=0.1):
    """Exact-enough Nomoto plant r' = -r/T + b0 delta + f, integrated at dt/10."""
    psi = r = 0.0
    for _ in range(int(duration_s / dt)):
        for _ in range(10):
            r += dt / 10 * (-r / T_S + B0 * rudder_rad + f_true)
            psi += dt / 10 * r
        observer.update(psi, rudder_rad, dt)
    return psi, r


@pytest.mark.parametrize("power", [1.0, 1.0 / 3.0])
def test_observer_converges_to_constant_disturbance(power):
    w0 = 0.4
    gains = EsoGains(3 * w0, 3 * w0 ** 2, w0 ** 3, B0, T_S, power, auto_linear_zone(3 * w0, 0.1))
    obs = HeadingObserver(gains)
    f_true = 2e-4
    _, r = nomoto_run(obs, f_true, math.radians(5.0), 200.0)
    assert obs.estimate.disturbance_rad_s2 == pytest.approx(f_true, rel=0.02)
    assert obs.estimate.yaw_rate_rad_s == pytest.approx(r, abs=1e-4)


@pytest.mark.parametrize("k, stable", [((1.2, 0.48, 0.64), False), ((1.2, 0.48, 0.064), True),
                                       ((0.3, 0.03, 0.001), True)])
def test_routh_check(k, stable):
    assert routh_stable(*k, time_constant_s=297.75) is stable


def test_unstable_observer_refused_unless_forced():
    gains = EsoGains(1.2, 0.48, 0.64, B0, 297.75)
    with pytest.raises(ConfigError, match="unstable"):
        check_observer(gains, allow_unstable=False)
    check_observer(gains, allow_unstable=True)


def test_paper_k3_diverges_and_bandwidth_k3_does_not():
    """The printed k3 = 0.64 makes the LESO error grow; k3 = w0^3 = 0.064 converges."""
    errs = {}
    for k3 in (0.64, 0.064):
        obs = HeadingObserver(EsoGains(1.2, 0.48, k3, B0, 297.75))
        obs.reset(0.1)  # 0.1 rad initial heading error, plant at rest
        for _ in range(1200):
            obs.update(0.0, 0.0, 0.1)
        errs[k3] = abs(obs.estimate.heading_rad)
    assert errs[0.64] > 0.1
    assert errs[0.064] < 1e-3


@pytest.mark.parametrize("e", [1e-4, 0.01, 0.05, 0.3])
def test_signed_power_is_odd_continuous_and_linear_in_zone(e):
    zone = 0.05
    assert signed_power(-e, 1 / 3, zone) == pytest.approx(-signed_power(e, 1 / 3, zone))
    if e < zone:
        assert signed_power(e, 1 / 3, zone) == pytest.approx(e * zone ** (-2 / 3))
    else:
        assert signed_power(e, 1 / 3, zone) == pytest.approx(e ** (1 / 3))
    assert signed_power(zone * (1 - 1e-9), 1 / 3, zone) == pytest.approx(zone ** (1 / 3), rel=1e-6)


def test_auto_linear_zone_meets_the_chatter_bound():
    h, k1 = 0.1, 1.2
    dz = auto_linear_zone(k1, h)
    assert h * k1 * dz ** (-2 / 3) < 1.0


def test_reset_is_steady_state_seed():
    obs = HeadingObserver(EsoGains(1.2, 0.48, 0.064, B0, T_S))
    obs.reset(0.5, yaw_rate_rad_s=0.002, rudder_rad=0.1)
    assert obs.estimate.heading_rad == 0.5
    # r' = 0 at the seed: -r/T + b0 delta + f_hat = 0
    assert -0.002 / T_S + B0 * 0.1 + obs.estimate.disturbance_rad_s2 == pytest.approx(0.0, abs=1e-12)


# --- the physical envelope (issue 9, defect 4) ------------------------------------------------
def _bounded_observer():
    from autopilot.control.eso import physical_envelope
    w0 = 0.2
    gains = EsoGains(3 * w0, 3 * w0 ** 2, w0 ** 3, B0, T_S)
    return HeadingObserver(gains, physical_envelope(gains, math.radians(35.0)))


def test_envelope_follows_the_design_model():
    from autopilot.control.eso import physical_envelope
    gains = EsoGains(0.6, 0.12, 0.008, B0, T_S)
    env = physical_envelope(gains, math.radians(35.0), factor=4.0)
    k_delta = K_PER_S * math.radians(35.0)                    # steady yaw rate at full rudder
    assert env.yaw_rate_max_rad_s == pytest.approx(4.0 * k_delta)
    assert env.disturbance_max_rad_s2 == pytest.approx(4.0 * (2.0 * 4.0 * k_delta / T_S + B0 * math.radians(35.0)))


def test_implausible_rudder_feedback_re_seeds_instead_of_running_away():
    # a forged servo Status of 65504 rad drove r_hat to 7,000 deg/s, still > 3,000 deg/s 43 s later
    obs = _bounded_observer()
    for _ in range(100):
        obs.update(0.0, 0.0, 0.1)
    assert obs.envelope_resets == 0
    for _ in range(50):
        est = obs.update(0.0, 65504.0, 0.1)
        assert abs(est.yaw_rate_rad_s) <= obs.envelope.yaw_rate_max_rad_s
        assert abs(est.disturbance_rad_s2) <= obs.envelope.disturbance_max_rad_s2
    assert obs.envelope_resets >= 1
    for _ in range(10):                                        # the forgery stops: back at once
        est = obs.update(0.0, 0.0, 0.1)
    assert abs(math.degrees(est.yaw_rate_rad_s)) < 1.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_re_seeds(bad):
    obs = _bounded_observer()
    est = obs.update(0.3, bad, 0.1)
    assert math.isfinite(est.yaw_rate_rad_s) and math.isfinite(est.disturbance_rad_s2)
    assert est.heading_rad == pytest.approx(0.3) and obs.envelope_resets == 1


def test_a_normal_turn_stays_inside_the_envelope():
    obs = _bounded_observer()
    nomoto_run(obs, 2e-4, math.radians(35.0), 600.0)           # full rudder for 10 min, with a disturbance
    assert obs.envelope_resets == 0
