"""sense draws all sensors' noise in one call: the same numbers as one rng.normal per sensor."""
from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np

from autopilot.units import wrap_pi
from sim_bridge.scenario import SensorNoise, build_simulator, load_sim_scenario, sense

PAPER = Path(__file__).resolve().parents[2] / "configs" / "scenarios" / "paper_prediction.yaml"


def _sense_per_sensor(sim, stamp_s, noise, rng):
    """sense as it was: one rng.normal(0, sd) per sensor with noise, in this order."""
    s = sim.state
    n_m, e_m, psi, r = s.north_m, s.east_m, s.psi_rad, s.r_rad_s
    sog, cog = sim.sog_mps, sim.cog_rad
    if noise.position_m > 0.0:
        n_m += rng.normal(0.0, noise.position_m)
        e_m += rng.normal(0.0, noise.position_m)
    if noise.heading_deg > 0.0:
        psi += math.radians(rng.normal(0.0, noise.heading_deg))
    if noise.yaw_rate_deg_s > 0.0:
        r += math.radians(rng.normal(0.0, noise.yaw_rate_deg_s))
    if noise.sog_mps > 0.0:
        sog = abs(sog + rng.normal(0.0, noise.sog_mps))
    if noise.cog_deg > 0.0:
        cog += math.radians(rng.normal(0.0, noise.cog_deg))
    return (stamp_s, n_m, e_m, wrap_pi(psi), sog, wrap_pi(cog), r)


def test_one_draw_gives_the_per_sensor_numbers_for_every_sensor_set():
    sim = build_simulator(load_sim_scenario(PAPER), np.random.default_rng(1))
    sds = (0.5, 0.05, 0.01, 0.2, 0.3)            # position, heading, yaw rate, sog, cog
    rng_a, rng_b = np.random.default_rng(11), np.random.default_rng(11)
    # every subset of sensors, each used twice in a row then replaced (sense's cache)
    for on in itertools.product((False, True), repeat=5):
        noise = SensorNoise(*(sd if o else 0.0 for sd, o in zip(sds, on)))
        for _ in range(2):
            sim.step(0.05)
            got = sense(sim, sim.t_s, noise, rng_a)
            want = _sense_per_sensor(sim, sim.t_s, noise, rng_b)
            assert (got.stamp_s, got.north_m, got.east_m, got.heading_rad, got.sog_mps, got.cog_rad,
                    got.yaw_rate_rad_s) == want
            # the generators stay in step: the environment's gusts draw from the same one
            assert rng_a.standard_normal() == rng_b.standard_normal()
    # an equal but new SensorNoise object, and back to no noise at all
    for noise in (SensorNoise(heading_deg=0.05, position_m=0.5), SensorNoise()):
        got = sense(sim, sim.t_s, noise, rng_a)
        assert (got.north_m, got.heading_rad) == _sense_per_sensor(sim, sim.t_s, noise, rng_b)[1:4:2]
