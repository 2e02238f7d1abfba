# The scan behind the `heavy_weather` preset (docs/results.md, "Tuning" step 8): the harder
# sea (current 1.5 m/s, wind 15 m/s) on 20 missions of seed 2, outside the seed-1 evaluation
# set, four variants of what the sideslip filter is cleared of and of the prediction.
#   .venv/bin/hil campaign configs/campaigns/tune_heavy_weather.yaml --out out/campaigns/tune_heavy
name: tune_heavy_weather
scenario: ../scenarios/track_hard.yaml
missions:
  generated: {count: 20, seed: 2}
sampling: {mode: grid, seed: 1}
variants:
  default: []
  n=0 (plan drift): [controller.guidance.prediction_steps=0]
  yaw-rate drift: [controller.guidance.sideslip_drift_from=yaw_rate]
  yaw-rate drift lag 20 s: [controller.guidance.sideslip_drift_from=yaw_rate, controller.guidance.sideslip_drift_lag_s=20]
report:
  metrics: [track.turn_dev_max_m, track.turn_dev_settled_max_m, track.straight_xte_rms_m, track.straight_xte_max_m,
            track.rudder_at_limit_fraction, track.mission_rudder_rms_deg, track.waypoints_passed, track.mission_time_s]
