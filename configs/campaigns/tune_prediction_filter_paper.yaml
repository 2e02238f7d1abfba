# Scan of the low-pass on what the Euler prediction holds (controller.guidance.
# prediction_accel_filter_s, prediction_rate_filter_s; docs/results.md "Tuning" step 11) on
# 20 missions of seed 2 (outside the seed-1 evaluation set), the paper condition set.
#   .venv/bin/hil campaign configs/campaigns/tune_prediction_filter_paper.yaml --out out/campaigns/tune_prediction_filter_paper
name: tune_prediction_filter_paper
scenario: ../scenarios/paper_prediction.yaml
missions:
  generated: {count: 20, seed: 2}
sampling: {mode: grid, seed: 1}
variants:
  default: []
  accel 10 s: [controller.guidance.prediction_accel_filter_s=10]
  accel 30 s: [controller.guidance.prediction_accel_filter_s=30]
  accel 10 s, rate 10 s: [controller.guidance.prediction_accel_filter_s=10, controller.guidance.prediction_rate_filter_s=10]
  accel 30 s, rate 30 s: [controller.guidance.prediction_accel_filter_s=30, controller.guidance.prediction_rate_filter_s=30]
report:
  metrics: [track.turn_dev_max_m, track.turn_dev_settled_max_m, track.straight_xte_rms_m, track.straight_xte_max_m,
            track.rudder_at_limit_fraction, track.mission_rudder_rms_deg, track.waypoints_passed, track.mission_time_s,
            track.turn_replans]
