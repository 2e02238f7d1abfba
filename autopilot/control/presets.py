"""Controller presets: `paper` (the printed values), `default` (our tuned set) and
`heavy_weather` (the default without the prediction).

A preset is a nested mapping laid under the user's `controller:` section; keys given in
the YAML override the preset. Where the paper is silent, the paper preset takes the
choice named in the comment (docs/controller.md, docs/results.md).
"""
from __future__ import annotations

from typing import Any

from autopilot.configio import deep_merge  # (path_controller takes it from here too)

PAPER: dict[str, Any] = {
    "guidance": {
        "law": "backstepping",
        "track": "polyline",            # the paper steers to the legs of the polyline
        "amplitude_deg": 45.0,          # c1 = pi/4
        "gain_per_m": 0.003,            # c0 = 0.003
        "weight_present": 1.0,          # P
        "weight_future": 0.1,           # Q
        "prediction_steps": 40,         # n
        "prediction_step_s": 1.0,       # T1: not printed; one second
        "prediction_mode": "leg_aware",
        "switching": "circle",          # not specified; circle of acceptance of 2 L
        "acceptance_radius_m": 378.0,
        "sideslip_filter_s": 0.0,       # the paper uses beta unfiltered
    },
    "heading": {
        "law": "adrc",
        "observer": "peso",
        "observer_bandwidth_rad_s": None,
        "k1_per_s": 1.2,
        "k2_per_s2": 0.48,
        "k3_per_s3": 0.64,              # as printed (bandwidth tuning would give 0.064)
        "allow_unstable_observer": True,
        "nomoto_gain_per_s": 0.38,
        "nomoto_time_constant_s": 297.75,
        "kp_per_s2": 0.1,
        "kd_per_s": 5.0,
        "use_psi_d_rate": True,
        "psi_d_rate_filter_s": 0.0,
        "command_filter_s": 0.0,
    },
}

DEFAULT: dict[str, Any] = {
    # Tuned on the calibrated Yupeng model with the scan of docs/results.md ("Tuning").
    "guidance": {
        "law": "backstepping",
        "track": "planned",             # legs joined by turns the ship can sail (docs)
        "turn_design_speed_mps": 7.2,   # K, T below were identified at 7.2 m/s
        "turn_drift_m": 74.0,           # steady turns: drift 5.6 deg at R 776 m ... 8.9 at 455 m
        "amplitude_deg": 45.0,
        "gain_per_m": 0.001,            # guidance slower than the heading loop (see docs)
        "weight_present": 1.0,
        # Q = 0.05 (W = P + n Q = 3): with 0.1 a large error (the paper's 100 m start) runs
        # into a rudder-saturated limit cycle on the planned track (docs/results.md)
        "weight_future": 0.05,
        "prediction_steps": 40,
        "prediction_step_s": 1.75,      # 70 s horizon, about 2.6 L at 7 m/s
        "prediction_mode": "leg_aware",
        "prediction_rudder": "planned",
        "switching": "either",
        "acceptance_radius_m": 650.0,   # about 3.4 L wheel-over distance (polyline only)
        # the turn's drift angle is fed forward, so the filter follows only current and
        # wind: 15 s (the polyline variant used 30 s, see guidance.track below)
        "sideslip_filter_s": 15.0,
        # the filter is cleared of the drift of the yaw rate beyond the plan's +-0.15 deg/s
        # (docs/controller.md "Sideslip"; docs/results.md "Tuning" step 8): a ship turning
        # harder than the plan no longer reads its own drift as current. Chosen on 20 missions
        # of seed 2: in the paper's sea the same turns and straights as without; in the
        # harder sea the rudder at its stop less on 16 of 20 missions (worst 7.1 vs 11 %)
        "sideslip_drift_from": "yaw_rate",
        "sideslip_drift_band_deg_s": 0.15,
        # Turns (docs/controller.md, "Planned track"): on the paper's disturbances the wave
        # drift moment takes 5-27 deg of starboard rudder, depending on the heading, so the
        # turns ask at most 9 deg: design radius 1719 m (5 deg on the arc), least 1432 m
        # (6 deg). Measured on the generated mission set (docs/results.md, "Mission set"):
        # 12 deg peaks (arc 6 / least 8 deg, R 1432 / 1074 m) ran starboard turns into the
        # stop on 7 of 50 missions; 9 deg peaks on none.
        "turn_arc_rudder_deg": 5.0,
        "turn_peak_rudder_deg": 9.0,
        "turn_least_arc_rudder_deg": 6.0,
        "turn_least_peak_rudder_deg": 9.0,
        # Rudder reserve (docs/controller.md, "Rudder reserve"; docs/results.md "Tuning" step
        # 9): a turn toward the side where the sea leaves less than its 9 deg peak (2 deg
        # margin, 2 spreads of the waves) is re-planned gentler, first 3000 m before it, then
        # on a re-check every 30 s while the ship learns the sea at more headings (a fitted
        # turn is not re-checked into an overshooting one). Chosen on 20 harder missions of
        # seed 2: within 2 % on 11 of 20 without re-checks, 16 with them. In the paper's sea
        # no turn of the Table 2/3 missions is re-planned. A turn factor above 1
        # (heavy_weather) buys more at a longer mission.
        "turn_reserve": True,
        "turn_reserve_sigmas": 2.0,
        "turn_reserve_margin_deg": 2.0,
        "turn_reserve_settle_s": 120.0,
        "turn_reserve_filter_s": 60.0,
        "turn_reserve_lead_m": 3000.0,
        "turn_reserve_max_scale": 3.0,
        "turn_reserve_turn_factor": 1.0,
        "turn_reserve_recheck_s": 30.0,
        # ILOS baseline (guidance.law: ilos), tuned by the scan in docs/results.md
        "ilos_lookahead_m": 600.0,
        "ilos_integral_gain": 2.5,
        "ilos_integration_band_m": 150.0,
    },
    "heading": {
        "law": "adrc",
        "observer": "leso",
        "observer_bandwidth_rad_s": 0.2,
        "allow_unstable_observer": False,
        # identified from the simulated 10/10 zigzag (`sim-bridge identify`, docs/vessels.md)
        "nomoto_gain_per_s": 0.048,
        "nomoto_time_constant_s": 92.3,
        # heading loop natural frequency sqrt(Kp) = 0.1 rad/s, damping 1 (Kd = 2 sqrt(Kp));
        # 0.07 rad/s (Kp 0.005) before: on the mission set 0.1 follows the planned turns
        # closer (straights p50 2.1 vs 2.4 m) with the gentler turn design above
        "kp_per_s2": 0.01,
        "kd_per_s": 0.2,
        "use_psi_d_rate": True,
        "psi_d_rate_filter_s": 10.0,
        "command_filter_s": 2.0,
        # Arranged transient (ADRC's TD): the PD law follows a reference that reaches psi_d
        # with at most the yaw acceleration of 20 deg of rudder in the design model, on top
        # of the planned turn (fed through), so a start off the track, a start inside a
        # turn or a go-to's first turn ask for a turn the ship can make instead of the stop.
        # Chosen by a scan on 20 missions of seed 2 (configs/campaigns/tune_transient_*.yaml,
        # docs/results.md "Tuning" step 6): 10-30 deg; 20 gave the lowest deviation in turns
        # after the start-up with straights p50 1.8 m; 30 costs a metre on straights.
        "reference_rudder_deg": 20.0,
        "reference_filter_s": 1.0,
        # PID baseline (heading.law: pid): pole placement on the identified Nomoto model,
        # natural frequency 0.07 rad/s, damping 1, integral time 60 s (docs/results.md)
        "pid_kp": 9.42,
        "pid_kd_s": 248.4,
        "pid_ki_per_s": 0.157,
    },
}

# The default without the Euler prediction (n = 0) and with a stronger rudder reserve, for
# heavy weather: measured on the harder condition set (current 1.5 m/s, wind 15 m/s;
# docs/results.md "Mission set") n = 0 alone keeps the rudder within 2 % of the mission on
# 37 of 50 missions instead of 26, at twice the cross-track on straights (p50 6.1 vs
# 3.1 m); with the reserve's turn factor 1.6 (the sea taking 1.6 times in a turn what it
# takes on a straight: the ship loses speed and rudder force there) and its re-checks on
# 50 of 50, at a longer mission (p50 9470 vs 4530 s: gentler, wider turns). Factor chosen
# on 20 missions of seed 2 (1.0 / 1.3 / 1.6: 15 / 18 / 20 of 20, decided once; re-checked
# with fitted turns kept fitted, 20 of 20, the worst 0.8 % instead of 1.8 %). In the
# paper's sea the default is better.
HEAVY_WEATHER_CHANGES: dict[str, Any] = {"guidance": {"prediction_steps": 0, "turn_reserve_turn_factor": 1.6}}
HEAVY_WEATHER: dict[str, Any] = deep_merge(DEFAULT, HEAVY_WEATHER_CHANGES)

PRESETS: dict[str, dict[str, Any]] = {"paper": PAPER, "default": DEFAULT, "heavy_weather": HEAVY_WEATHER}

