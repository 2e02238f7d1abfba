"""Environment: closed forms for relative wind and drift loads, and physical sign checks."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from autopilot.configio import ConfigError, from_mapping
from sim_bridge.environment import (CurrentConfig, Environment, EnvironmentConfig, Sinusoid,
                                    WaveConfig, WindConfig, relative_wind, wave_drift_coefficients,
                                    wave_drift_loads, wind_loads)
from sim_bridge.mmg import MmgModel, ShipState
from sim_bridge.simulator import VesselSimulator
from sim_bridge.vessel import load_vessel

ROOT = Path(__file__).resolve().parents[2]
YUPENG = load_vessel(ROOT / "configs" / "vessels" / "yupeng.yaml")
U0 = YUPENG.principal.service_speed_mps


@pytest.mark.parametrize("vt, from_deg, psi_deg, u, v, va, gamma_deg", [
    (0.0, 0.0, 0.0, 5.0, 0.0, 5.0, 0.0),           # calm: apparent = -ship velocity, head
    (10.0, 0.0, 0.0, 5.0, 0.0, 15.0, 0.0),         # head wind adds
    (10.0, 180.0, 0.0, 5.0, 0.0, 5.0, 180.0),      # following wind faster than ship
    (10.0, 90.0, 0.0, 0.0, 0.0, 10.0, 90.0),       # from east, heading north: from starboard
    (10.0, 90.0, 0.0, 10.0, 0.0, math.sqrt(200.0), 45.0),
    (10.0, 0.0, 90.0, 0.0, 0.0, 10.0, -90.0),      # from north, heading east: from port
])
def test_relative_wind_closed_form(vt, from_deg, psi_deg, u, v, va, gamma_deg):
    got_va, got_gamma = relative_wind(vt, math.radians(from_deg), math.radians(psi_deg), u, v)
    assert got_va == pytest.approx(va, abs=1e-12)
    assert math.degrees(got_gamma) == pytest.approx(gamma_deg, abs=1e-9)


def test_wind_signs_and_head_magnitude():
    x, y, n = wind_loads(10.0, 0.0, YUPENG)
    w = YUPENG.windage
    assert x == pytest.approx(-0.5 * 1.225 * 100.0 * w.frontal_area_m2 * w.c_dl_bow, rel=1e-12)
    assert abs(y) < 1e-9 and abs(n) < 1e-6
    x, y, n = wind_loads(10.0, math.radians(90.0), YUPENG)
    assert y == pytest.approx(-0.5 * 1.225 * 100.0 * w.lateral_area_m2 * w.c_dt, rel=1e-12)
    _, y_p, n_p = wind_loads(10.0, math.radians(-60.0), YUPENG)
    _, y_s, n_s = wind_loads(10.0, math.radians(60.0), YUPENG)
    assert y_p == pytest.approx(-y_s, rel=1e-12) and n_p == pytest.approx(-n_s, rel=1e-12)
    assert n_s < 0.0                   # wind on the starboard bow turns the bow to port


def test_wave_drift_closed_form():
    """Daidola et al. (1986) polynomials at lam/L = 0.44; beam seas Y = 0.5 rho g L a^2 C_Yw."""
    cx, cy, cn = wave_drift_coefficients(83.0 / 189.0)
    assert (cx, cy, cn) == pytest.approx((0.064, 1.16, 0.054), abs=0.005)
    x, y, n = wave_drift_loads(1.0, 83.0, -math.pi / 2, YUPENG)
    assert y == pytest.approx(-0.5 * 1025 * 9.80665 * 189.0 * cy, rel=1e-12)
    x, _, _ = wave_drift_loads(1.0, 83.0, math.pi, YUPENG)
    assert x < 0.0                     # head seas: added resistance


def test_paper_schedules():
    cfg = EnvironmentConfig()
    assert math.degrees(cfg.wind.direction_from.at(0.0)) == pytest.approx(45.0)
    assert math.degrees(cfg.wind.direction_from.at(math.pi / 2 / 0.02)) == pytest.approx(75.0)
    assert math.degrees(cfg.waves.encounter_angle.at(math.pi / 2 / 0.02)) == pytest.approx(105.0)
    assert math.degrees(cfg.current.direction_to.at(math.pi / 2 / 0.005)) == pytest.approx(55.0)


def _run(env: Environment, seconds: float, dt: float = 0.5) -> VesselSimulator:
    sim = VesselSimulator(YUPENG, env, ShipState(u_mps=U0), dt)
    for _ in range(round(seconds / dt)):
        sim.step(0.0)
    return sim


def test_head_wind_slows_ship():
    env = Environment(EnvironmentConfig(wind=WindConfig(enabled=True, speed_mps=20.0,
                                                        direction_from=Sinusoid(0.0, 0.0, 0.0))))
    sim = _run(env, 1500.0)
    # equilibrium: X_H + X_P + X_wind(u) = 0 with the apparent wind 20 + u from ahead
    model = MmgModel(YUPENG)
    lo, hi = 1.0, U0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        x_w = wind_loads(20.0 + mid, 0.0, YUPENG)[0]
        if model.accel(mid, 0.0, 0.0, 0.0, x_w, 0.0, 0.0)[0] > 0.0:
            lo = mid
        else:
            hi = mid
    assert lo < U0 - 0.5
    assert sim.state.u_mps == pytest.approx(lo, abs=0.01)


def test_beam_wind_from_starboard_pushes_to_port():
    env = Environment(EnvironmentConfig(wind=WindConfig(enabled=True, speed_mps=15.0,
                                                        direction_from=Sinusoid(90.0, 0.0, 0.0))))
    sim = _run(env, 60.0)
    assert sim.state.v_mps < -0.01      # sway to port while heading north
    assert sim.state.east_m < -1.0


def test_current_only_drifts_at_current_speed():
    env = Environment(EnvironmentConfig(current=CurrentConfig(enabled=True, speed_mps=1.0,
                                                              direction_to=Sinusoid(90.0, 0.0, 0.0))))
    sim = _run(env, 200.0)
    assert sim.state.east_m == pytest.approx(200.0, abs=1e-6)
    assert sim.state.north_m == pytest.approx(U0 * 200.0, abs=1e-6)
    assert sim.state.u_mps == pytest.approx(U0, abs=1e-9)   # water-relative state steady
    assert sim.sog_mps == pytest.approx(math.hypot(U0, 1.0), abs=1e-9)
    assert math.degrees(sim.cog_rad) == pytest.approx(math.degrees(math.atan2(1.0, U0)), abs=1e-9)


def test_seeded_gusts_are_reproducible():
    cfg = EnvironmentConfig(wind=WindConfig(enabled=True, gust_std_mps=2.0))
    a, b = Environment(cfg, np.random.default_rng(7)), Environment(cfg, np.random.default_rng(7))
    sa = [(a.advance(0.0, 0.1), a.gust_mps)[1] for _ in range(2000)]
    sb = [(b.advance(0.0, 0.1), b.gust_mps)[1] for _ in range(2000)]
    assert sa == sb
    assert np.std(sa) == pytest.approx(2.0, rel=0.5)


def test_environment_yaml_section_unknown_key():
    with pytest.raises(ConfigError, match="waves.amplitud: unknown key"):
        from_mapping(EnvironmentConfig, {"waves": {"amplitud": 1.0}}, "scenario.yaml: environment")
    cfg = from_mapping(EnvironmentConfig, {"waves": {"enabled": True, "amplitude_m": 0.5,
                                                     "reference": "earth"}}, "x")
    assert cfg.waves == WaveConfig(enabled=True, amplitude_m=0.5, reference="earth")


def _loads_by_the_functions(env: Environment, t_s: float, u: float, v: float, psi: float,
                            params) -> tuple[float, float, float, float, float]:
    """Environment.loads as it was before loads_of: the public functions, composed."""
    cn, ce = env.current_ne(t_s)
    c, s = math.cos(psi), math.sin(psi)
    x = y = n = 0.0
    w = env.cfg.wind
    if w.enabled:
        ug, vg = u + cn * c + ce * s, v - cn * s + ce * c
        va, gam = relative_wind(w.speed_mps + env.gust_mps, w.direction_from.at(t_s), psi, ug, vg)
        wx, wy, wn = wind_loads(va, gam, params)
        x, y, n = x + wx, y + wy, n + wn
    wv = env.cfg.waves
    if wv.enabled:
        dx, dy, dn = wave_drift_loads(wv.amplitude_m, wv.length_m, env.wave_mu(t_s, psi), params)
        x, y, n = x + dx, y + dy, n + dn
    return x, y, n, cn, ce


def test_loads_of_gives_the_functions_numbers_and_follows_config_and_vessel_changes():
    """loads_of inlines the load functions with cached constants: the functions' numbers to
    the last bit or two (the compiled kernel's hypot and x ** 2 are libm's, CPython's own
    differ by an ulp), also after the vessel or the configuration changes (the cache must
    follow: a stale constant would be off by far more)."""
    import dataclasses

    rng = np.random.default_rng(4)
    paper = EnvironmentConfig(wind=WindConfig(enabled=True, gust_std_mps=1.0), waves=WaveConfig(enabled=True),
                              current=CurrentConfig(enabled=True))
    earth = dataclasses.replace(paper, waves=WaveConfig(enabled=True, length_m=120.0, amplitude_m=1.7,
                                                        reference="earth"))
    bigger = dataclasses.replace(YUPENG, windage=dataclasses.replace(YUPENG.windage, lateral_area_m2=1500.0,
                                                                     c_dl_stern=0.9))
    env = Environment(paper, np.random.default_rng(1))
    for cfg, params in [(paper, YUPENG), (paper, bigger), (earth, bigger), (earth, YUPENG),
                        (EnvironmentConfig(), YUPENG), (paper, YUPENG)]:
        env.cfg = cfg
        for _ in range(300):
            t, u, v, psi = rng.uniform(0, 5000), rng.uniform(-2, 9), rng.uniform(-2, 2), rng.uniform(-9, 9)
            env.advance(t, 0.1)
            ld = env.loads_of(t, u, v, psi, params)
            assert (ld.x_n, ld.y_n, ld.n_nm, ld.current_north_mps, ld.current_east_mps) == \
                pytest.approx(_loads_by_the_functions(env, t, u, v, psi, params), rel=1e-14, abs=1e-12)
            assert env.loads(t, ShipState(u, v, 0.0, 0.0, 0.0, psi), params) == ld
